"""Smoke test of the sustained-load benchmark (``bench/load.py --quick``): it runs and writes well-formed results.

Schema only: the speed, memory and accounting figures of a real run belong to RELIABILITY.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_bench import assert_machine, assert_png, run_bench

pytestmark = pytest.mark.slow  # make test-fast skips this module


def test_load_quick(tmp_path: Path) -> None:
    out = tmp_path / "load"
    run_bench("load.py", "--quick", "--duration-s", "8", "--out", str(out), timeout=150)
    results = json.loads((out / "load.json").read_text())
    assert_machine(results)
    assert results["benchmark"] == "load" and results["quick"] is True and results["robots"] == 2
    assert results["error"] is None and results["load_s"] >= 8
    assert results["steps_per_second"] > 0 and len(results["steps_per_second_by_third"]) == 3
    assert set(results["env"]) == {"robot1", "robot2"}
    for consumer in ("agent_node", "fear_node"):
        account = results["accounting"][consumer]
        assert {"env_steps_published", "steps_used", "lost_records", "duplicates_dropped", "unaccounted"} <= set(
            account
        )
        assert isinstance(account["every_step_used_or_counted"], bool)
    assert {"first_third_mean", "last_third_mean", "max"} <= set(results["fear_node_behind_agent"])
    roles = set(results["processes"])
    assert {"env_node@robot1", "env_node@robot2", "fear_node", "agent_node", "launcher"} <= roles
    for process in results["processes"].values():
        assert process["peak_rss_mib"] > 0 and process["cpu_s"] >= 0
        assert {"rss_first_third_mib", "rss_last_third_mib", "rss_slope_mib_per_min_after_warmup"} <= set(process)
    assert set(results["series"]) == roles
    assert "| agent_node |" in (out / "load.md").read_text()
    assert_png(out / "load.png")
