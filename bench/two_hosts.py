"""Two hosts on one machine: env nodes in one network namespace, fear_node and agent_node in another.

The namespaces ``fr_envs`` (10.77.0.1/24) and ``fr_learn`` (10.77.0.2/24) are joined by a veth pair,
so every record and action crosses a network link, found by DDS discovery as between two
machines: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, the other side in ``ROS_STATIC_PEERS``, one
shared private ``ROS_DOMAIN_ID``. The veth counters before and after show what crossed: network
namespaces share ``/dev/shm``, yet Fast DDS (2.14) does not use its shared-memory transport between
them, the same megabytes cross the link as with ``--transport udp`` (UDPv4 only, via
``FASTDDS_BUILTIN_TRANSPORTS``).

The nodes are started as the launcher would start them (``fear_ros.run_plan.plan_run`` writes
the parameter files); this process joins ``fr_learn`` to listen to the diagnostics, samples every
node's RSS, waits for the agent to finish ``--steps``, stops the env nodes and fear_node with SIGINT
and prints steps/s, lost records and peak RSS per node. The namespaces and the link are removed on
any exit (end, error, Ctrl-C, SIGTERM).

Needs root (``ip netns add``); otherwise, or where the kernel or container refuses network
namespaces, it exits with 77 (skipped) and says why. Usage::

    sudo .venv/bin/python bench/two_hosts.py                       # 2 robots, 3000 steps of CartPole-v0
    sudo .venv/bin/python bench/two_hosts.py --robots 4 --steps 5000 --config config/adventure_seeker.yaml
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script

_common.use_checkout()

from load import (  # noqa: E402  (after use_checkout)
    PipelineObserver,
    ProcessMonitor,
    fear_behind_agent,
    final_fear_steps,
    memory_report,
    pipeline_accounting,
)

#: Exit status of a run that could not be attempted here (the automake/pytest convention for "skipped").
SKIPPED = 77
ENV_NS, LEARN_NS = "fr_envs", "fr_learn"
ENV_VETH, LEARN_VETH = "fr_veth_e", "fr_veth_l"
ENV_ADDR, LEARN_ADDR = "10.77.0.1", "10.77.0.2"
PREFIX = 24
CLONE_NEWNET = 0x40000000  # <sched.h>; os.setns arrived only in Python 3.12
STOP_GRACE_S = 30.0  # generous: ten processes with torch loaded take seconds each to finalise on a busy machine


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=_common.CONFIG_DIR / "cartpole.yaml")
    parser.add_argument("--robots", type=int, default=2, help="env nodes in the env namespace (default 2)")
    parser.add_argument("--steps", type=int, default=3000, help="env steps the agent trains for (default 3000)")
    parser.add_argument("--out", type=Path, default=_common.RESULTS_DIR / "two_hosts")
    parser.add_argument(
        "--transport",
        choices=("udp", "default"),
        default="default",
        help="default: Fast DDS's own transports; udp: UDPv4 only (no shared memory even within a namespace)",
    )
    parser.add_argument("--timeout-s", type=float, default=600.0, help="limit for the whole run")
    parser.add_argument("--sample-interval-s", type=float, default=1.0)
    return parser.parse_args(argv)


class Skipped(Exception):
    """This machine cannot run the two-namespace test (not root, no ``ip``, namespaces refused)."""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if check and result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed ({result.returncode}): {result.stderr.strip()}")
    return result


def in_namespace(namespace: str, command: list[str]) -> list[str]:
    return ["ip", "netns", "exec", namespace, *command]


class Network:
    """The two namespaces and the veth pair between them; :meth:`remove` undoes whatever was made."""

    def __init__(self) -> None:
        self.made: list[str] = []

    def create(self) -> None:
        if os.geteuid() != 0:
            raise Skipped(f"needs root for 'ip netns add' (running as uid {os.geteuid()})")
        if shutil.which("ip") is None:
            raise Skipped("the 'ip' command (iproute2) is not installed")
        for namespace in (ENV_NS, LEARN_NS):  # left over by a run that was SIGKILLed
            if namespace in ip("netns", "list").stdout.split():
                print(f"removing a leftover namespace {namespace}", flush=True)
                ip("netns", "del", namespace, check=False)
        ip("link", "del", ENV_VETH, check=False)
        probe = ip("netns", "add", ENV_NS, check=False)
        if probe.returncode != 0:
            raise Skipped(f"network namespaces are not permitted here: 'ip netns add' said {probe.stderr.strip()!r}")
        self.made.append(ENV_NS)
        ip("netns", "add", LEARN_NS)
        self.made.append(LEARN_NS)
        ip("link", "add", ENV_VETH, "type", "veth", "peer", "name", LEARN_VETH)
        self.made.append(ENV_VETH)
        for namespace, veth, address in ((ENV_NS, ENV_VETH, ENV_ADDR), (LEARN_NS, LEARN_VETH, LEARN_ADDR)):
            ip("link", "set", veth, "netns", namespace)
            ip("-n", namespace, "addr", "add", f"{address}/{PREFIX}", "dev", veth)
            ip("-n", namespace, "link", "set", "lo", "up")
            ip("-n", namespace, "link", "set", veth, "up")
            # DDS discovery multicasts (239.255.0.1): route it over the link, there is no default route.
            ip("-n", namespace, "route", "add", "224.0.0.0/4", "dev", veth)

    def counters(self) -> dict[str, dict[str, int]]:
        """Bytes and packets each veth end has sent and received."""
        out = {}
        for namespace, veth in ((ENV_NS, ENV_VETH), (LEARN_NS, LEARN_VETH)):
            stats = json.loads(ip("-n", namespace, "-s", "-j", "link", "show", veth).stdout)[0]["stats64"]
            out[f"{namespace}/{veth}"] = {
                "tx_bytes": stats["tx"]["bytes"],
                "tx_packets": stats["tx"]["packets"],
                "rx_bytes": stats["rx"]["bytes"],
                "rx_packets": stats["rx"]["packets"],
            }
        return out

    def remove(self) -> None:
        for name in reversed(self.made):
            if name in (ENV_NS, LEARN_NS):
                ip("netns", "del", name, check=False)  # takes the veth end inside it along
            else:
                ip("link", "del", name, check=False)
        self.made.clear()


def enter_namespace(namespace: str) -> int:
    """Move this process (its main thread, and threads started from now on) into ``namespace``.

    Returns a descriptor of the namespace it was in, for :func:`return_to_namespace`.
    """
    libc = ctypes.CDLL(None, use_errno=True)
    original = os.open("/proc/self/ns/net", os.O_RDONLY)
    target = os.open(f"/var/run/netns/{namespace}", os.O_RDONLY)
    try:
        if libc.setns(target, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into {namespace} failed")
    finally:
        os.close(target)
    return original


def return_to_namespace(original: int) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    libc.setns(original, CLONE_NEWNET)
    os.close(original)


def ros_environment(domain_id: int, peer: str, transport: str) -> dict[str, str]:
    """The environment of one side: the shared domain, subnet discovery, the other side as a static peer."""
    environ = dict(os.environ)
    environ.pop("ROS_LOCALHOST_ONLY", None)
    environ.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
        ROS_STATIC_PEERS=peer,
    )
    if transport == "udp":
        environ["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    else:
        environ.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
    return environ


def stop(processes: dict[str, subprocess.Popen], grace_s: float = STOP_GRACE_S) -> dict[str, int]:
    """SIGINT every live process (nodes checkpoint on the way out), SIGKILL what outlives the grace."""
    from fear_ros.launcher import stop_processes

    return stop_processes(processes, grace_s)


def run(args: argparse.Namespace, network: Network) -> dict[str, Any]:
    from fear_ros.launcher import node_commands
    from fear_ros.ros_domain import claim_private_domain_id
    from fear_ros.run_plan import RunRequest, plan_run

    network.create()
    print(f"namespaces {ENV_NS} ({ENV_ADDR}) and {LEARN_NS} ({LEARN_ADDR}) joined by {ENV_VETH}/{LEARN_VETH}")
    domain_id = claim_private_domain_id()
    env_side = ros_environment(domain_id, LEARN_ADDR, args.transport)
    learn_side = ros_environment(domain_id, ENV_ADDR, args.transport)
    run_dir = args.out / "run"
    shutil.rmtree(run_dir, ignore_errors=True)
    plan = plan_run(RunRequest(str(args.config), str(run_dir), steps=args.steps, robots=args.robots))
    plan.write()
    commands = node_commands(plan)
    sources = [name.split("@", 1)[1] for name in commands if name.startswith("env_node@")] or [""]
    before = network.counters()
    processes: dict[str, subprocess.Popen] = {}
    log_files = []
    logs = args.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    original_namespace = None
    observer = None
    try:
        for name, command in commands.items():
            namespace, environ = (ENV_NS, env_side) if name.startswith("env_node") else (LEARN_NS, learn_side)
            log = (logs / f"{name}.log").open("w")
            log_files.append(log)
            processes[name] = subprocess.Popen(
                in_namespace(namespace, command), stdout=log, stderr=subprocess.STDOUT, env=environ
            )
            print(f"{namespace}: {name} pid {processes[name].pid}", flush=True)
        monitor = ProcessMonitor(os.getpid())
        # The observer is one more participant on the learner's host; ROS reads its settings at init.
        original_namespace = enter_namespace(LEARN_NS)
        os.environ.update({k: v for k, v in learn_side.items() if k.startswith(("ROS_", "FASTDDS_"))})
        if args.transport == "default":
            os.environ.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
        observer = PipelineObserver(sources, clock)
        next_sample = 0.0
        error = None
        while processes["agent_node"].poll() is None:
            if clock() >= next_sample:
                monitor.sample(clock())
                next_sample += args.sample_interval_s
            crashed = [n for n, p in processes.items() if p.poll() is not None]
            if crashed:
                error = f"{crashed} exited early: {[processes[n].returncode for n in crashed]}; see {logs}"
                break
            if clock() > args.timeout_s:
                error = f"the agent did not finish {args.steps} steps within {args.timeout_s} s"
                break
            observer.spin(0.2)
        agent_done = clock()
        observer.spin(1.5)  # the last diagnostics of fear_node and the env nodes
        codes = stop(processes)
        stopped = clock()
    finally:
        if processes:
            stop(processes)
        if observer is not None:
            observer.close()
        if original_namespace is not None:
            return_to_namespace(original_namespace)
        for log in log_files:
            log.close()
    after = network.counters()
    link = {end: {key: after[end][key] - before[end][key] for key in after[end]} for end in after}
    return report(args, commands, observer, monitor, codes, error, link, agent_done, stopped)


def report(
    args: argparse.Namespace,
    commands: dict[str, list[str]],
    observer: PipelineObserver,
    monitor: ProcessMonitor,
    codes: dict[str, int],
    error: str | None,
    link: dict[str, dict[str, int]],
    agent_done: float,
    stopped: float,
) -> dict[str, Any]:
    """two_hosts.json: steps/s, accounting, peak RSS per node, what crossed the link."""
    run_dir = args.out / "run"
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    start = observer.first_step_time if observer.first_step_time is not None else agent_done
    fear_values = observer.latest.get("/fear_node", {})
    exact = all(observer.seen[s] == observer.records[s] for s in observer.records)
    behind = fear_behind_agent(
        observer.history.get("agent_node", []), observer.history.get("fear_node", []), start, agent_done
    )
    results = {
        "benchmark": "two_hosts",
        "machine": _common.machine_info(),
        "command": "python bench/two_hosts.py " + shlex.join(sys.argv[1:]),
        "namespaces": {ENV_NS: f"{ENV_ADDR}/{PREFIX}", LEARN_NS: f"{LEARN_ADDR}/{PREFIX}"},
        "transport": "UDPv4 only" if args.transport == "udp" else "Fast DDS default",
        "nodes": {name: (ENV_NS if name.startswith("env_node") else LEARN_NS) for name in commands},
        "config": str(args.config),
        "robots": args.robots,
        "steps_requested": args.steps,
        "error": error,
        "exit_codes": codes,
        "startup_s": start,
        "stepping_s": agent_done - start,
        "stop_s": stopped - agent_done,
        "steps_per_second": summary.get("steps", 0) / (agent_done - start) if agent_done > start else None,
        "agent_summary": summary,
        "accounting": pipeline_accounting(
            observer.env_steps(),
            summary,
            final_fear_steps(run_dir) or 0,
            fear_values,
            args.robots,
            int(behind.get("last_third_max") or 0),
            exact,
        ),
        "fear_node_behind_agent": behind,
        "fear_last_diagnostics": fear_values,
        "env": {
            source or "/": {"records_published": observer.records[source], "steps": observer.steps[source]}
            for source in observer.records
        },
        "link": link,
        "processes": {
            role: memory_report(series, start, agent_done, stopped) for role, series in sorted(monitor.series.items())
        },
    }
    return results


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    network = Network()

    def terminate(signum, frame) -> None:
        print("two_hosts: SIGTERM; stopping the nodes, removing the namespaces", file=sys.stderr)
        raise SystemExit(128 + signum)  # through the finally blocks: nodes stopped, namespaces removed

    signal.signal(signal.SIGTERM, terminate)
    try:
        results = run(args, network)
    except Skipped as why:
        print(f"two_hosts: SKIPPED: {why}", file=sys.stderr)
        return SKIPPED
    except KeyboardInterrupt:
        print("two_hosts: interrupted; the nodes were stopped, the namespaces are removed", file=sys.stderr)
        return 130
    finally:
        network.remove()
    (args.out / "two_hosts.json").write_text(json.dumps(results, indent=2) + "\n")
    account, fear = results["accounting"]["agent_node"], results["accounting"]["fear_node"]
    print(
        f"{results['robots']} env node(s) in {ENV_NS} -> fear_node + agent_node in {LEARN_NS} "
        f"({results['transport']}): {results['agent_summary'].get('steps')} steps in {results['stepping_s']:.1f} s "
        f"= {results['steps_per_second'] or 0:.0f} steps/s"
    )
    for entry in (account, fear):
        print(
            f"env steps published {entry['env_steps_published']}, used by {entry['consumer']} {entry['steps_used']}, "
            f"lost {entry['lost_records']}, duplicates {entry['duplicates_dropped']}, unaccounted "
            f"{entry['unaccounted']} (in flight at the stop): accounted {entry['every_step_used_or_counted']}"
        )
    for end, traffic in results["link"].items():
        print(f"link {end}: sent {traffic['tx_bytes'] / 2**20:.1f} MiB, received {traffic['rx_bytes'] / 2**20:.1f} MiB")
    for role, process in results["processes"].items():
        print(
            f"peak RSS {role}: {process['peak_rss_while_stepping_mib'] or 0:.0f} MiB while stepping, "
            f"{process['peak_rss_hwm_mib'] or 0:.0f} MiB over its life (VmHWM)"
        )
    print(f"exit codes: {results['exit_codes']}; results: {args.out / 'two_hosts.json'}")
    if results["error"]:
        print(f"ERROR: {results['error']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
