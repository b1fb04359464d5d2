#!/usr/bin/env bash
# Create (or bring up to date) the project's virtual environment, .venv by default.
#
# Idempotent: a stamp file records a hash of everything that decides the venv's contents
# (requirements.txt, setup.py, setup.cfg, this script, the interpreter's version); when it
# matches, the script does nothing, so `make test` twice installs once.
#
# torch is installed on its own first, from a CPU-only source, because the PyPI torch wheel
# for Linux pulls several GB of CUDA libraries: a local CPU wheel when pip's find-links has
# one (these machines do), otherwise the PyTorch CPU index ($TORCH_INDEX_URL to override,
# e.g. https://download.pytorch.org/whl/cu128 on a GPU workstation). Once torch is in, the
# pinned `torch==...` line of requirements.txt is already satisfied and pip leaves it alone.
#
# Environment: VENV (target folder), PYTHON (interpreter to build it from), TORCH_INDEX_URL.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
self="$root/scripts/$(basename "${BASH_SOURCE[0]}")"
cd "$root"
venv="${VENV:-$root/.venv}"
python="${PYTHON:-python3}"
stamp="$venv/.fear_ros-bootstrap"

key="$( { cat requirements.txt setup.py setup.cfg "$self"; "$python" -VV; } | sha256sum | cut -d' ' -f1)"
# The working tree is what the venv imports (an install into the venv, e.g. `pip install .`, would shadow it).
imports_checkout() {
    "$venv/bin/python" -I -c 'import sys, fear_ros; sys.exit(not fear_ros.__file__.startswith(sys.argv[1]))' \
        "$root/fear_ros/" 2>/dev/null
}
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$key" ]] && imports_checkout; then
    echo "bootstrap: $venv is up to date"
    exit 0
fi

if [[ ! -x "$venv/bin/python" ]]; then
    echo "bootstrap: creating $venv with $("$python" -V)"
    "$python" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip)

torch_req="$(grep -E '^torch==' requirements.txt | head -n1 | tr -d '[:space:]')"
if [[ -n "$torch_req" ]] && ! "${pip[@]}" show --quiet torch >/dev/null 2>&1; then
    # --no-index: only find-links (local wheel folders) are consulted.
    if "${pip[@]}" install --quiet --dry-run --no-index --no-deps "$torch_req" >/dev/null 2>&1; then
        echo "bootstrap: installing $torch_req from a local wheel"
        "${pip[@]}" install --no-index --no-deps "$torch_req"
    else
        index="${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}"
        echo "bootstrap: no local torch wheel; installing $torch_req from $index"
        "${pip[@]}" install --index-url "$index" "$torch_req"
    fi
fi

echo "bootstrap: installing requirements.txt"
"${pip[@]}" install -r requirements.txt

# The working tree itself, editable: fear_ros and msg_adapters import from the checkout and the
# console scripts (fear-ros, env_node, ...) land in $venv/bin. Editable installs skip data_files;
# the ament layout (lib/fear_ros/, share/fear_ros/) is produced by colcon, see tests/test_package_layout.py.
echo "bootstrap: installing fear_ros (editable, no dependencies)"
"${pip[@]}" install --no-deps --no-build-isolation -e .

echo "$key" >"$stamp"
echo "bootstrap: $venv ready"
