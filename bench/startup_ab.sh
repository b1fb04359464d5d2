#!/usr/bin/env bash
# Start-up cost, two source trees alternated: `fear-ros launch CONFIG --steps 40` as processes (40 steps: almost
# all of the run is start-up and shutdown); prints wall and CPU (user + sys of the launcher and its nodes) per run.
#
#   git worktree add /tmp/base 995cad8
#   bash bench/startup_ab.sh /tmp/base "$PWD" 5
#
# Each tree runs with PYTHONPATH pointing at it, from a scratch folder (python -m puts the working directory
# first on sys.path, so running from inside a checkout would import that checkout instead).
set -euo pipefail
base=$(realpath "$1") head=$(realpath "$2") rounds=${3:-5} config=${CONFIG:-config/adventure_seeker.yaml}
python=${PYTHON:-$head/.venv/bin/python}
scratch=$(mktemp -d)
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-88}
unset FASTRTPS_DEFAULT_PROFILES_FILE FASTDDS_DEFAULT_PROFILES_FILE  # each tree chooses its own
cd "$scratch"
for round in $(seq "$rounds"); do
    for side in base head; do
        src=${!side}
        rm -rf "$scratch/run"
        /usr/bin/time -f "$side round $round: wall %e s, cpu %U + %S s" -o "$scratch/time" \
            env PYTHONPATH="$src" "$python" -m fear_ros.cli launch "$src/$config" --steps 40 --out "$scratch/run" \
            --no-progress >"$scratch/log" 2>&1
        cat "$scratch/time"
    done
done
rm -rf "$scratch"
