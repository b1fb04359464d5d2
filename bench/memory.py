"""Memory of the Atari buffers (issue 14 item 3): bytes per stored transition and resident memory when full.

Fills the replay and the danger/safe buffers (with their held-out buffers) at the sizes of
``config/seaquest.yaml`` (replay 400k; danger and safe 100k, k_r 5, FIFO, 2 % held out) with synthetic
84x84 uint8 frames stacked by gymnasium's own ``FrameStackObservation`` (4 frames, reset padding),
Seaquest-like: 4 lives of ``--life-steps`` steps an episode, a catastrophe at each life lost (no
training). Each fill runs in a fresh process that reports its resident memory (VmRSS) before and
after; the difference over the stored items is the bytes per stored transition (replay) or state
(danger/safe).

Two layouts of the same classes: ``stacked`` (``share_frames=False``: every s and s' as a whole
(4, 84, 84) array, the layout before frame sharing) and ``shared`` (each frame once, the default for
image stacks). A full stacked replay needs ~22.6 GB, more than this machine has, so both layouts are
measured side by side at a small size (interleaved rounds) and the stacked figure is scaled to the
full size; the shared layout is also measured at full size. The full shared replay and the full fear
buffers are then saved with ``fear_ros.core.checkpoint.save_checkpoint`` and loaded back, to time both
and measure the peak memory of each.

    python bench/memory.py                   # full sizes: about 5 minutes on 2 cores
    python bench/memory.py --quick           # small sizes only (the smoke test)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script

_common.use_checkout()

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.wrappers import FrameStackObservation  # noqa: E402

GIB = 2**30
FRAME_SHAPE = (84, 84)
STACK = 4
LIVES = 4
LAYOUTS = ("stacked", "shared")


class SyntheticAtari(gym.Env):
    """Random 84x84 frames; a life is lost every ``life_steps`` steps, the episode ends with the last life."""

    def __init__(self, life_steps: int) -> None:
        self.observation_space = gym.spaces.Box(0, 255, FRAME_SHAPE, np.uint8)
        self.action_space = gym.spaces.Discrete(18)
        self.life_steps = life_steps

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.steps = 0
        return self.np_random.integers(0, 256, FRAME_SHAPE, dtype=np.uint8), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.steps += 1
        life_lost = self.steps % self.life_steps == 0
        terminated = self.steps == LIVES * self.life_steps
        frame = self.np_random.integers(0, 256, FRAME_SHAPE, dtype=np.uint8)
        return frame, 0.0, terminated, False, {"life_lost": life_lost}


def synthetic_steps(life_steps: int, seed: int) -> Iterator[tuple[np.ndarray, int, np.ndarray, bool, bool]]:
    """Endless (s, a, s', life lost, terminated) of stacked synthetic frames; s is a reset stack after an end."""
    env = FrameStackObservation(SyntheticAtari(life_steps), STACK)
    observation, _ = env.reset(seed=seed)
    step = 0
    while True:
        action = step % 18
        following, _, terminated, _, info = env.step(action)
        yield observation, action, following, bool(info["life_lost"]), bool(terminated)
        observation = env.reset()[0] if terminated else following
        step += 1


def resident_bytes(field: str = "VmRSS") -> int:
    """This process's resident memory (``VmHWM``: its peak) from /proc/self/status."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def reset_peak() -> None:
    """Start ``VmHWM`` afresh from the current resident memory (Linux ``clear_refs`` 5): the next peak read is
    the next step's own, not the fill's or the save's before it."""
    Path("/proc/self/clear_refs").write_text("5")


def fill_replay(job: dict[str, Any]) -> dict[str, Any]:
    """A replay of ``capacity`` filled (and wrapped by 2 %) with synthetic transitions."""
    import torch

    from fear_ros.core.buffers import ReplayBuffer
    from fear_ros.records import Transition

    capacity = job["capacity"]
    before = resident_bytes()
    replay = ReplayBuffer(capacity, (STACK, *FRAME_SHAPE), "uint8", 0, share_frames=job["layout"] == "shared")
    count = capacity + capacity // 50
    steps = synthetic_steps(job["life_steps"], 0)
    started = time.perf_counter()
    for _, (s, a, s_next, life_lost, terminated) in zip(range(count), steps, strict=False):
        replay.add(Transition(s, a, 0.0, s_next, terminated, False, life_lost))
    add_s = time.perf_counter() - started
    after = resident_bytes()
    # Adds into a full replay (pages touched already, each add frees what it replaces).
    more = [
        Transition(s, a, 0.0, s_next, t, False, c) for _, (s, a, s_next, c, t) in zip(range(2000), steps, strict=False)
    ]
    started = time.perf_counter()
    for transition in more:
        replay.add(transition)
    full_add_s = time.perf_counter() - started
    del more
    started = time.perf_counter()
    for _ in range(200):
        replay.sample(32, torch.device("cpu"))
    result = {
        "stored": len(replay),
        "rss_before": before,
        "rss_after": after,
        "add_us": add_s / count * 1e6,
        "full_add_us": full_add_s / 2000 * 1e6,
        "sample_us": (time.perf_counter() - started) / 200 * 1e6,
        "checkpoint_bytes": replay.filled_bytes(),
        "frames": None if replay.frame_store is None else replay.frame_store.in_use(),
    }
    if job.get("checkpoint"):
        result.update(measure_checkpoint(replay.state_dict, job["out"]))
    return result


def measure_checkpoint(state_dict: Callable[[], dict[str, Any]], out: str) -> dict[str, Any]:
    """Save ``state_dict()`` with save_checkpoint and read it back: the file's size, the times and the peak memory.

    The save's peak counts building the state as well: the stacked layout's ``state_dict`` copies its arrays
    (the shared layout's hands over views of its frames).
    """
    from fear_ros.core.checkpoint import load_checkpoint, save_checkpoint

    with tempfile.TemporaryDirectory(dir=out) as directory:
        path = Path(directory) / "buffers.pt"
        reset_peak()
        rss, started = resident_bytes(), time.perf_counter()
        state = state_dict()
        save_checkpoint(path, state)
        del state
        save_s, peak = time.perf_counter() - started, resident_bytes("VmHWM")
        size = path.stat().st_size
        reset_peak()
        load_rss, started = resident_bytes(), time.perf_counter()
        loaded = load_checkpoint(path)
        load_s, load_peak = time.perf_counter() - started, resident_bytes("VmHWM")
        del loaded
    return {
        "checkpoint_file_bytes": size,
        "checkpoint_save_s": save_s,
        "checkpoint_load_s": load_s,
        "checkpoint_rss": rss,
        "checkpoint_save_peak": peak,
        "checkpoint_load_rss": load_rss,
        "checkpoint_load_peak": load_peak,
    }


def fill_fear_buffers(job: dict[str, Any]) -> dict[str, Any]:
    """D_D, D_S and their held-out buffers labelled from synthetic records until D_D and D_S are full."""
    from fear_ros.core.buffers import FearBuffers

    before = resident_bytes()
    buffers = FearBuffers(
        job["fear_radius"],
        job["danger_capacity"],
        job["safe_capacity"],
        (STACK, *FRAME_SHAPE),
        "uint8",
        job["policy"],
        seed=0,
        holdout_fraction=job["holdout_fraction"],
        share_frames=job["layout"] == "shared",
    )
    records, started = 0, time.perf_counter()
    first = True
    for s, _, s_next, life_lost, terminated in synthetic_steps(job["life_steps"], 1):
        if first:  # the reset record that opens an episode
            buffers.record(s, False, False, False)
        buffers.record(s_next, life_lost, terminated, False)
        first, records = terminated, records + 1 + first
        if len(buffers.danger) == buffers.danger.capacity and len(buffers.safe) == buffers.safe.capacity:
            break
    fill_s = time.perf_counter() - started
    parts = (buffers.danger, buffers.safe, buffers.danger_holdout, buffers.safe_holdout)
    result = {
        "stored": sum(len(part) for part in parts),
        "rss_before": before,
        "rss_after": resident_bytes(),
        "add_us": fill_s / records * 1e6,
        "records": records,
        "frames": None
        if isinstance(buffers.danger.states, np.ndarray)
        else sum(p.states.store.in_use() for p in parts),
        "danger_frames_per_state": None
        if isinstance(buffers.danger.states, np.ndarray)
        else buffers.danger.states.store.in_use() / len(buffers.danger),
        "safe_frames_per_state": None
        if isinstance(buffers.safe.states, np.ndarray)
        else buffers.safe.states.store.in_use() / len(buffers.safe),
    }
    if job.get("checkpoint"):
        result.update(measure_checkpoint(buffers.state_dict, job["out"]))
    return result


def run_worker(job: dict[str, Any]) -> dict[str, Any]:
    """One fill in a fresh process (so that no other buffer's pages count), its report as JSON."""
    command = [sys.executable, __file__, "--worker", json.dumps(job)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"worker {job} failed:\n{result.stderr[-3000:]}")
    report = json.loads(result.stdout.strip().splitlines()[-1])
    report.update(job)
    report["bytes_per_stored"] = (report["rss_after"] - report["rss_before"]) / report["stored"]
    grown = (report["rss_after"] - report["rss_before"]) / GIB
    print(
        f"  {job['what']:6} {job['layout']:7} stored {report['stored']:>7}: "
        f"{report['bytes_per_stored'] / 1e3:8.1f} kB each, RSS +{grown:.2f} GiB",
        flush=True,
    )
    return report


def structural_bytes(what: str) -> float:
    """Bytes per stored item the stacked layout implies (its arrays, no measurement)."""
    stack = STACK * FRAME_SHAPE[0] * FRAME_SHAPE[1]
    return 2 * stack + 8 + 4 + 3 if what == "replay" else stack


def median(reports: list[dict[str, Any]], key: str) -> float:
    return float(np.median([report[key] for report in reports]))


def per_item(report: dict[str, Any], key: str, base: str) -> float:
    """``report[key] - report[base]`` bytes over the stored items."""
    return (report[key] - report[base]) / report["stored"]


def summarise(reports: list[dict[str, Any]], full: dict[str, int]) -> dict[str, Any]:
    """Memory and checkpoint tables (rows per buffer and layout) and the full-size totals.

    Full size: measured where a full fill ran (the shared layout), else the small fills' bytes per
    item times the full item count.
    """
    memory_rows, checkpoint_rows, totals = [], [], {}
    for what in ("replay", "fear"):
        for layout in LAYOUTS:
            small = [r for r in reports if r["what"] == what and r["layout"] == layout and not r["full"]]
            measured = next((r for r in reports if r["what"] == what and r["layout"] == layout and r["full"]), None)
            bytes_each = median(small, "bytes_per_stored")
            if measured is not None:
                rss, how = measured["rss_after"] - measured["rss_before"], f"measured, {measured['stored']} stored"
                bytes_each_full = f"{measured['bytes_per_stored'] / 1e3:.2f}"
            else:
                rss, how, bytes_each_full = bytes_each * full[what], f"scaled from {small[0]['stored']}", ""
            totals[(what, layout)] = rss
            full_add = f"{median(small, 'full_add_us'):.0f}" if "full_add_us" in small[0] else ""
            memory_rows.append(
                [what, layout, f"{bytes_each / 1e3:.2f}", bytes_each_full, f"{rss / GIB:.2f}", how]
                + [f"{median(small, 'add_us'):.0f}", full_add]
            )
            file_each = median(small, "checkpoint_file_bytes") / small[0]["stored"]
            save_each = float(np.median([per_item(r, "checkpoint_save_peak", "checkpoint_rss") for r in small]))
            load_each = float(np.median([per_item(r, "checkpoint_load_peak", "checkpoint_load_rss") for r in small]))
            row = [
                what,
                layout,
                f"{file_each / 1e3:.2f}",
                f"{save_each / 1e3:.2f}",
                f"{load_each / 1e3:.2f}",
                f"{file_each * full[what] / GIB:.2f}",
                f"{save_each * full[what] / GIB:.2f}",
                f"{load_each * full[what] / GIB:.2f}",
            ]
            if measured is not None and "checkpoint_file_bytes" in measured:
                row += [
                    f"{measured['checkpoint_file_bytes'] / GIB:.2f}",
                    f"{(measured['checkpoint_save_peak'] - measured['checkpoint_rss']) / GIB:.2f}",
                    f"{(measured['checkpoint_load_peak'] - measured['checkpoint_load_rss']) / GIB:.2f}",
                    f"{measured['checkpoint_save_s']:.0f} / {measured['checkpoint_load_s']:.0f}",
                ]
            else:
                row += ["", "", "", ""]
            checkpoint_rows.append(row)
    summary = {
        layout: {"replay_gib": totals[("replay", layout)] / GIB, "fear_gib": totals[("fear", layout)] / GIB}
        for layout in LAYOUTS
    }
    for values in summary.values():
        values["total_gib"] = values["replay_gib"] + values["fear_gib"]
        values["spare_of_24_gib"] = 24 - values["total_gib"]
    memory_header = [
        "buffer",
        "layout",
        "kB per item (small)",
        "kB per item (full)",
        "RSS full size (GiB)",
        "full size",
        "µs per add, filling",
        "µs per add, full",
    ]
    checkpoint_header = [
        "buffer",
        "layout",
        "file kB per item",
        "save peak kB per item",
        "load peak kB per item",
        "file at full size (GiB, scaled)",
        "save peak at full size (GiB, scaled)",
        "load peak at full size (GiB, scaled)",
        "file (GiB, measured)",
        "save peak (GiB, measured)",
        "load peak (GiB, measured)",
        "save / load s",
    ]
    return {
        "memory_table": _common.markdown_table(memory_header, memory_rows),
        "checkpoint_table": _common.markdown_table(checkpoint_header, checkpoint_rows),
        "totals": summary,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=str(_common.CONFIG_DIR / "seaquest.yaml"), help="sizes from this file")
    parser.add_argument("--small-replay", type=int, default=20_000, help="replay capacity of the side-by-side fills")
    parser.add_argument("--small-states", type=int, default=5_000, help="danger and safe capacity of those fills")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the small fills")
    parser.add_argument("--life-steps", type=int, default=20, help="steps per life (an episode has 4)")
    parser.add_argument("--quick", action="store_true", help="small fills only, tiny sizes (smoke test)")
    parser.add_argument("--out", type=Path, default=_common.RESULTS_DIR / "memory")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        job = json.loads(args.worker)
        print(json.dumps((fill_replay if job["what"] == "replay" else fill_fear_buffers)(job)))
        return 0

    from fear_ros.config.parameter_file import load_experiment

    config = load_experiment(args.config)
    if args.quick:
        args.small_replay, args.small_states, args.rounds = 2_000, 500, 1
    args.out.mkdir(parents=True, exist_ok=True)
    fear_job = {
        "what": "fear",
        "fear_radius": config.fear.fear_radius,
        "policy": config.fear.buffer_policy,
        "holdout_fraction": config.fear.holdout_fraction,
        "life_steps": args.life_steps,
    }
    replay_job = {"what": "replay", "life_steps": args.life_steps}
    small_fear = {**fear_job, "danger_capacity": args.small_states, "safe_capacity": args.small_states, "full": False}
    small_replay = {**replay_job, "capacity": args.small_replay, "full": False}
    for job in (small_fear, small_replay):
        job.update(checkpoint=True, out=str(args.out))
    print(f"side by side, {args.rounds} interleaved rounds:", flush=True)
    reports = [
        run_worker({**job, "layout": layout})
        for _ in range(args.rounds)
        for job in (small_replay, small_fear)
        for layout in LAYOUTS
    ]
    full_fear = {**fear_job, "danger_capacity": config.fear.danger_capacity, "safe_capacity": config.fear.safe_capacity}
    full_items = {
        "replay": config.agent.replay_capacity,
        "fear": full_fear["danger_capacity"] + full_fear["safe_capacity"],
    }
    holdouts = 2 * 2_000 if config.fear.holdout_fraction > 0 else 0  # FearBuffers' holdout_capacity
    full_items["fear"] += holdouts
    if not args.quick:
        print("full size, shared layout:", flush=True)
        full_replay = {**replay_job, "capacity": config.agent.replay_capacity, "full": True}
        reports.append(run_worker({**full_replay, "layout": "shared", "checkpoint": True, "out": str(args.out)}))
        reports.append(
            run_worker({**full_fear, "layout": "shared", "full": True, "checkpoint": True, "out": str(args.out)})
        )
    summary = summarise(reports, full_items)
    results = {
        "command": "python bench/" + " ".join([Path(__file__).name, *(argv if argv is not None else sys.argv[1:])]),
        "machine": _common.machine_info(),
        "load_average": os.getloadavg(),
        "stacked_bytes_per_item": {what: structural_bytes(what) for what in ("replay", "fear")},
        "full_items": full_items,
        "reports": reports,
        "summary": summary["totals"],
    }
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    tables = summary["memory_table"] + "\n\n" + summary["checkpoint_table"] + "\n"
    (args.out / "memory.md").write_text(tables)
    print(tables)
    for layout, values in summary["totals"].items():
        print(
            f"{layout}: replay {values['replay_gib']:.2f} + fear buffers {values['fear_gib']:.2f} = "
            f"{values['total_gib']:.2f} GiB, {values['spare_of_24_gib']:.2f} GiB spare of 24 GiB"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
