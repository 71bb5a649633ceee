"""Run one day through the full ROS 2 graph (DSO, agents, allocators, EV hosts as OS processes).

Starts dso_grid, one eva_agent and one pos_allocator per EVA and one ev_battery host process per
EVA (hosting that EVA's per-EV nodes, or one batched node with --batched), each with its own log
file in --log-dir, on a fresh ROS_DOMAIN_ID (unless --domain-id), talking UDP within this machine
(v2g_ros/graph/transport.py). Waits for the DSO to finish the day, prints the day's
indices, then stops every process: SIGINT, then SIGTERM and SIGKILL after --shutdown-timeout-s
(also on Ctrl-C). Exits 1 if any node exited with an error or the day did not complete.
"""

from __future__ import annotations

import argparse
import atexit
import fcntl
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from v2g_ros.graph import transport

DAY_FILE = "day.npz"  # the day built once here, read by every node (no config or field-library imports there)
_HELD_DOMAIN_LOCKS = []  # lock files of claimed domains, open (locked) for the life of the process
# Domain ids 0..101 work everywhere with the default port mapping (DDS: 7400 + 250 * id + ...).
MAX_DOMAIN_ID = 101


@dataclass
class NodeProcess:
    name: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen | None = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=-1, help="day seed (default: the config's seed)")
    parser.add_argument("--policy", default="checkpoint", choices=["checkpoint", "zero", "uncontrolled"],
                        help="agent policy: the MACPO checkpoint, or a documented fallback")
    parser.add_argument("--checkpoint", default="", help="MACPO checkpoint (default: checkpoints/macpo_default.pt)")
    parser.add_argument("--batched", action="store_true", help="EV hosts use the batched array messages")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a random free-looking one)")
    parser.add_argument("--log-dir", default="", help="directory for one log per node and the results "
                        "(default: a new temporary directory)")
    parser.add_argument("--params-file", action="append", default=[],
                        help="extra ROS parameter YAML passed to every node (e.g. config/nodes_timeouts.yaml)")
    parser.add_argument("--day-timeout-s", type=float, default=600.0, help="give up on the day after this long")
    parser.add_argument("--shutdown-timeout-s", type=float, default=10.0,
                        help="wait this long after SIGINT (then SIGTERM, then SIGKILL)")
    parser.add_argument("--json", action="store_true", help="print the indices as JSON")
    # Several days, recording and training over topics (v2g_ros.commands.session, docs/bags.md; engineer BAGS).
    parser.add_argument("--days", type=int, default=1, help="run this many days in sequence (day d: seed + d)")
    parser.add_argument("--record", default="", metavar="BAG_DIR",
                        help="record every v2g_interfaces topic into this new bag (recorder started first)")
    parser.add_argument("--train", action="store_true",
                        help="train over topics: a trainer node learns from the agents, one update per day")
    parser.add_argument("--train-config", default="", help="with --train: training YAML (default config/train_default.yaml)")
    parser.add_argument("--trainer-bag", default="", help="with --train: bag the transitions, policies and metrics here")
    parser.add_argument("--graph-id", default="graph_0", help="with --train: this graph's id in the transitions")
    parser.add_argument("--n-graphs", type=int, default=1, help="with --train: parallel graphs B sharing the trainer")
    parser.add_argument("--graph-index", type=int, default=0, help="with --train: this graph's row b of the B days")
    parser.add_argument("--external-trainer", action="store_true",
                        help="with --train: do not start a trainer; one runs already (several graphs share it)")


def graph_processes(args: argparse.Namespace, n_eva: int, log_dir: Path) -> list[NodeProcess]:
    """The command line of every node process of the graph."""
    python = [sys.executable, "-m", "v2g_ros.graph"]
    common = ["-p", f"seed:={args.seed}", "-p", f"day_file:={log_dir / DAY_FILE}"]
    if args.config:  # an empty value is not a valid -p override; the node's default is the default config
        common += ["-p", f"config:={Path(args.config).resolve()}"]
    for params_file in args.params_file:
        common += ["--params-file", str(params_file)]
    batched = ["-p", f"batched:={'true' if args.batched else 'false'}"]

    def node(name: str, executable: str, extra: list[str]) -> NodeProcess:
        return NodeProcess(name, [*python, executable, "--ros-args", *common, *extra], log_dir / f"{name}.log")

    processes = [node("dso_grid", "dso_grid", ["-p", f"result_path:={log_dir / 'dso_result.json'}"])]
    for g in range(n_eva):
        processes.append(node(f"ev_host_{g}", "ev_battery", ["-p", f"eva_id:={g}", *batched,
                                                             "-p", f"result_path:={log_dir / f'ev_host_{g}.json'}"]))
        processes.append(node(f"pos_allocator_{g}", "pos_allocator",
                              ["-p", f"eva_id:={g}", *batched, "-p", f"result_path:={log_dir / f'eva_{g}.npz'}"]))
        checkpoint = ["-p", f"checkpoint:={Path(args.checkpoint).resolve()}"] if args.checkpoint else []
        processes.append(node(f"eva_agent_{g}", "eva_agent",
                              ["-p", f"eva_id:={g}", "-p", f"policy:={args.policy}", *checkpoint]))
    return processes


def claim_domain_id() -> int:
    """A ROS domain no other bringup or test session on this machine holds: an exclusive lock on
    /tmp/v2g_ros_test_domain_<id>.lock (the convention of test/conftest.py), kept until exit."""
    first = random.randint(1, MAX_DOMAIN_ID - 1)
    for offset in range(MAX_DOMAIN_ID - 1):
        domain_id = 1 + (first - 1 + offset) % (MAX_DOMAIN_ID - 1)
        lock_file = open(Path(tempfile.gettempdir()) / f"v2g_ros_test_domain_{domain_id}.lock", "w")
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_file.close()
            continue
        _HELD_DOMAIN_LOCKS.append(lock_file)
        atexit.register(lock_file.close)
        return domain_id
    raise RuntimeError(f"every ROS domain id in 1..{MAX_DOMAIN_ID - 1} is held by another session; pass --domain-id")


def graph_environment(domain_id: int | None) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else claim_domain_id())
    # UDP, discovery on 127.0.0.1, no shared memory: stale /dev/shm state stalled graphs (graph/transport.py).
    transport.apply_graph_transport(env)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start(processes: list[NodeProcess], env: dict[str, str]) -> None:
    for p in processes:
        p.log_path.parent.mkdir(parents=True, exist_ok=True)
        log = open(p.log_path, "w")
        p.process = subprocess.Popen(p.argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True)  # Ctrl-C reaches us, we forward it
        log.close()


def stop(processes: list[NodeProcess], timeout_s: float) -> None:
    """SIGINT every running process, then SIGTERM, then SIGKILL, each after timeout_s."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        running = [p for p in processes if p.process is not None and p.process.poll() is None]
        if not running:
            return
        for p in running:
            p.process.send_signal(sig)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(p.process.poll() is None for p in running):
            time.sleep(0.1)


def failed_processes(processes: list[NodeProcess]) -> list[NodeProcess]:
    """The processes that exited with an error (stopping them with SIGINT or SIGTERM is none)."""
    return [p for p in processes if p.process is not None and p.process.returncode not in (0, None)
            and p.process.returncode not in (-signal.SIGINT, -signal.SIGTERM)]


def wait_for_day(processes: list[NodeProcess], timeout_s: float) -> str | None:
    """Wait until the DSO exits; return an error text if it or any other node failed first."""
    dso = processes[0]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if dso.process.poll() is not None:
            return None if dso.process.returncode == 0 else f"dso_grid exited with {dso.process.returncode}"
        for p in processes[1:]:
            code = p.process.poll()
            if code is not None and code != 0:
                return f"{p.name} exited with {code} (log: {p.log_path})"
        time.sleep(0.2)
    return f"the day did not finish within {timeout_s} s"


def format_indices(indices: dict) -> str:
    lines = [
        f"load variance sigma^2   {indices['load_variance_kw2']:14.1f} kW^2",
        f"F1 grid cost            {indices['F1']:14.2f}",
        f"F2 charging cost        {indices['F2']:14.2f}",
        f"F3 degradation cost     {indices['F3']:14.2f}",
        f"total F1 + F2 + F3      {indices['total_cost']:14.2f}",
        f"peak grid load          {indices['peak_load_kw']:14.1f} kW",
        f"overload energy         {indices['overload_kwh']:14.1f} kWh",
        f"raw violations          {indices['violations']:14d} (EVA, slot) proposals the safety layer projected",
    ]
    if indices.get("timed_out_slots"):
        lines.append(f"slots closed by timeout {indices['timed_out_slots']}")
    return "\n".join(lines)


def prepare(args: argparse.Namespace, log_dir: Path) -> int:
    """Build the day once and write it for the nodes into log_dir; the number of EVAs."""
    from v2g_ros.core.config import load_config
    from v2g_ros.graph.slot_steps import build_day, save_day

    config = load_config(args.config or None)
    log_dir.mkdir(parents=True, exist_ok=True)
    day = build_day(args.config or None, args.seed if args.seed >= 0 else config.seed)
    save_day(day, log_dir / DAY_FILE)
    return day.n_eva


def run(args: argparse.Namespace) -> int:
    if getattr(args, "days", 1) != 1 or getattr(args, "record", "") or getattr(args, "train", False):
        from v2g_ros.commands.session import run_session

        return run_session(args)
    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="v2g_bringup_"))
    n_eva = prepare(args, log_dir)
    processes = graph_processes(args, n_eva, log_dir)
    env = graph_environment(args.domain_id)
    started = time.monotonic()
    print(f"v2g bringup: {len(processes)} processes, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, logs in {log_dir}",
          flush=True)
    error = None
    try:
        start(processes, env)
        error = wait_for_day(processes, args.day_timeout_s)
    except KeyboardInterrupt:
        error = "interrupted (Ctrl-C)"
    finally:
        stop(processes, args.shutdown_timeout_s)
    failed = failed_processes(processes)
    result_path = log_dir / "dso_result.json"
    if error is None and result_path.is_file():
        indices = json.loads(result_path.read_text())
        print(json.dumps(indices, indent=1) if args.json else format_indices(indices))
        print(f"day completed in {time.monotonic() - started:.1f} s")
    elif error is None:
        error = "dso_grid finished without writing its result"
    for p in failed:
        print(f"node {p.name} failed with exit code {p.process.returncode}; log: {p.log_path}", file=sys.stderr)
    if error:
        print(f"v2g bringup: {error}", file=sys.stderr)
    return 1 if (error or failed) else 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
