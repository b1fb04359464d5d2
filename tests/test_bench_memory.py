"""Smoke test of ``bench/memory.py``: a ``--quick`` run fills both layouts and writes its table and results.

Schema only (the memory figures themselves belong to BENCHMARKS.md, not to a test).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.slow
def test_memory_quick(tmp_path: Path) -> None:
    out = tmp_path / "memory"
    result = subprocess.run(
        [sys.executable, str(BENCH / "memory.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert results["command"].startswith("python bench/memory.py")
    assert {(r["what"], r["layout"]) for r in results["reports"]} == {
        (what, layout) for what in ("replay", "fear") for layout in ("stacked", "shared")
    }
    for report in results["reports"]:
        assert report["stored"] > 0 and report["rss_after"] > report["rss_before"]
    assert set(results["summary"]) == {"stacked", "shared"}
    memory, checkpoints = (out / "memory.md").read_text().strip().split("\n\n")
    for table in (memory, checkpoints):
        lines = table.splitlines()
        assert lines[0].startswith("| buffer | layout |") and len(lines) == 2 + 4  # header, rule, 2 buffers x 2 layouts
