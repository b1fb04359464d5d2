"""bench/shield.py and bench/shield_latency.py in a tiny budget: they run the real nodes and report what they claim."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench(script: str, *args: str, timeout: float = 420) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "bench" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=ROOT,
    )


@pytest.mark.slow
def test_shield_bench_smoke(tmp_path: Path) -> None:
    """Phase 1 learns from wander_node's crashes; phase 2's shield acts only when on, and the numbers add up."""
    out = tmp_path / "shield"
    done = _bench(
        "shield.py",
        *("--phase1-ticks", "1200", "--ticks", "300", "--seeds", "0", "--jobs", "1"),
        *("--threshold", "0.3", "--out", str(out)),
    )
    assert done.returncode == 0, done.stderr[-3000:]
    document = json.loads((out / "results.json").read_text())
    phase1 = document["phase1"]
    assert phase1["collisions"] > 0 and phase1["observe"]["catastrophes"] > 0  # wander ignores obstacles
    assert phase1["observe"]["ticks"] == 1200
    assert document["shield"]["on_threshold"] == 0.3 and document["shield"]["off_threshold"] == pytest.approx(0.24)
    runs = {r["condition"]: r for r in document["results"]}
    assert set(runs) == {"off", "on"}
    for run in runs.values():
        shield = run["shield"]
        # The sampled robot ticks track fear_node's clock, and every decision is counted once. Under heavy load the
        # simulator's own sim-time steps go on while the other nodes' timers skip one (1.55x seen at load 9).
        assert 300 <= run["robot_steps"] <= 540
        assert shield["decisions"] >= shield["passes"] + shield["interventions"]
        assert shield["interventions"] == shield["replaced"] + shield["fallbacks"] + shield["stops"]
        assert shield["model_step"] > 0  # started from phase 1's fear.pt, never without a model
        assert sum(run["curve"]["collisions"][-1:]) <= run["collisions"]
        assert run["distance_m"] > 0.0
        # Every sampled tick is one kind of motion, and the kinds' path lengths add up to the whole.
        motion = run["motion"]
        assert sum(kind["ticks"] for kind in motion.values()) == run["sampled_steps"]
        assert sum(kind["distance_m"] for kind in motion.values()) == pytest.approx(run["distance_m"], abs=0.01)
    # Off (observe mode) sends every request unchanged: the robot is never held still on the shield's word.
    assert runs["off"]["shield"]["safe_commands_sent"] == 0
    assert runs["off"]["stuck_ticks"] <= 0.05 * runs["off"]["robot_steps"]
    # On, the shield replaced commands (facing obstacles with a trained F(s, u) it must).
    assert runs["on"]["shield"]["interventions"] > 0
    assert "| mean ± std | on |" in document["table"]
    assert (out / "shield_wander.png").stat().st_size > 0

    latency_out = tmp_path / "latency"
    done = _bench(
        "shield_latency.py",
        *("--fear", str(out / "phase1" / "fear.pt"), "--requests", "40", "--out", str(latency_out)),
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    latency = json.loads((latency_out / "results.json").read_text())
    by_name = {r["deployment"]: r for r in latency["results"]}
    composed_apart = "composed, robot in its own process"
    assert set(by_name) == {"decision only", "composed", composed_apart, "multi-process"}
    for result in by_name.values():
        assert result["requests_timed"] == 40 and len(result["latencies_ms"]) == 40
        assert 0.0 < result["p50_ms"] <= result["p99_ms"] <= result["max_ms"]
    for name in ("composed", composed_apart, "multi-process"):
        split, result = by_name[name]["by_state_tick"], by_name[name]
        # A 10 Hz state ticks at most 100 ms before a request's reply, and not after the reply (a scan from
        # another process may come late or, best effort, not at all: a looser bound there).
        earliest = -250 if name == composed_apart else -101
        pairs = list(zip(result["state_offset_ms"], result["latencies_ms"], strict=True))
        assert len(pairs) == 40 and all(earliest <= offset <= reply for offset, reply in pairs)
        # The split is the offsets' (on a tick: the state at most 1 ms before the request, or while it was in flight).
        on_tick = [reply for offset, reply in pairs if offset > -1.0]
        between = [reply for offset, reply in pairs if offset <= -1.0]
        assert split["on_tick_share"] == pytest.approx(len(on_tick) / 40)
        for part, chosen in ((split["on_tick"], on_tick), (split["between_ticks"], between)):
            assert (part is None) == (not chosen)
            if chosen:
                assert part["max_ms"] == pytest.approx(max(chosen), abs=1e-3)
    # Over DDS a reply cannot come faster than the decision that makes it.
    assert by_name["composed"]["p50_ms"] > by_name["decision only"]["p50_ms"]
    assert set(latency["targets_met"]) == {"composed", composed_apart, "multi-process"}


def test_the_probes_restamped_state_is_its_state_message_with_the_new_stamp(monkeypatch) -> None:
    """The latency probe publishes its scan and odometry serialized once, restamped in the bytes per tick."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message

    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    import shield_latency

    messages = shield_latency.fixed_state(Time(sec=1, nanosec=2))
    assert set(messages) == {"scan", "odom"}
    for msg in messages.values():
        serialized = bytearray(serialize_message(msg))
        received = deserialize_message(shield_latency.restamped(serialized, 7_000_000_123), type(msg))
        assert (received.header.stamp.sec, received.header.stamp.nanosec) == (7, 123)
        msg.header.stamp = Time(sec=7, nanosec=123)
        # Compared as bytes: == fails on float32 fields, which hold unrounded floats until serialized.
        assert serialize_message(received) == serialize_message(msg)
    with pytest.raises(ValueError, match="little-endian"):
        shield_latency.restamped(bytearray(b"\x00\x00" + bytes(serialized[2:])), 0)
