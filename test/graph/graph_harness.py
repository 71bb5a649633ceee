"""Helpers for the graph tests: a reduced-fleet config, a distinct ROS domain per graph, and a
graph run (the launch plan of v2g_ros.graph.launch) that always stops its processes."""

from __future__ import annotations

import argparse
import json
import signal
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import yaml

from v2g_ros.commands import bringup
from v2g_ros.core.config import load_config
from v2g_ros.graph import launch
from v2g_ros.graph.probe import GraphProbe  # noqa: F401 (re-exported for the tests)

REPO = Path(__file__).resolve().parents[2]


def next_domain_id() -> int:
    """A fresh domain per graph, locked for the test process (launch.claim_domain_id, as
    test/conftest.py claims its own): no graph meets the leftovers of an earlier one."""
    return launch.claim_domain_id()


def small_config(directory: Path, eva_sizes=(6, 6, 6, 6)) -> Path:
    """The default scenario with a reduced fleet (keeps graph tests within CI time)."""
    raw = yaml.safe_load((REPO / "config" / "scenario_default.yaml").read_text())
    raw["fleet"]["n_ev"] = int(sum(eva_sizes))
    raw["fleet"]["eva_sizes"] = list(eva_sizes)
    path = directory / "scenario_small.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def bringup_args(config: Path, log_dir: Path, seed: int, policy: str = "uncontrolled", batched: bool = False,
                 params_files: tuple = (), checkpoint: Path | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    argv = ["--config", str(config), "--seed", str(seed), "--policy", policy, "--log-dir", str(log_dir),
            "--domain-id", str(next_domain_id()), "--day-timeout-s", "240", "--shutdown-timeout-s", "5"]
    if batched:
        argv.append("--batched")
    if checkpoint is not None:
        argv += ["--checkpoint", str(checkpoint)]
    for path in params_files:
        argv += ["--params-file", str(path)]
    return parser.parse_args(argv)


def write_params(directory: Path, name: str, values: dict) -> Path:
    path = directory / name
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}))
    return path


LOG_TAIL_LINES = 20
STACK_DUMP_WAIT_S = 1.0


def stall_report(processes) -> str:
    """What every node was doing: SIGUSR1 makes each running node dump its threads' Python stacks
    into its log (faulthandler), SIGUSR2 its nodes' lockstep state (graph/run.py); then each log's
    tail and each process's state."""
    running = [p for p in processes if p.process is not None and p.process.poll() is None]
    for sig in (signal.SIGUSR1, signal.SIGUSR2):
        for p in running:
            p.process.send_signal(sig)
        time.sleep(STACK_DUMP_WAIT_S)
    parts = []
    for p in processes:
        code = None if p.process is None else p.process.poll()
        state = "running" if code is None else f"exited {code}"
        lines = p.log_path.read_text(errors="replace").splitlines() if p.log_path.is_file() else []
        parts.append(f"---- {p.name} ({state}), last {LOG_TAIL_LINES} of {len(lines)} log lines:")
        parts += lines[-LOG_TAIL_LINES:]
    return "\n".join(parts)


@contextmanager
def running_graph(args: argparse.Namespace, parameters: dict | None = None, extra_argv: dict | None = None):
    """Start the graph's processes; always stop them on the way out. When the DSO has not finished
    its day by then (a stall, a failure), print stall_report first (pytest shows it on failure).
    parameters: ROS parameters by executable (launch.graph_processes); extra_argv: arguments
    appended to the named processes' command lines."""
    log_dir = Path(args.log_dir)
    n_eva = launch.prepare(load_config(args.config), args.seed, log_dir)
    processes = launch.graph_processes(args, n_eva, log_dir, parameters)
    for name, argv in (extra_argv or {}).items():
        by_name(processes, name).argv += list(argv)
    env = launch.graph_environment(args.domain_id)
    try:
        launch.start(processes, env)
        yield processes
    finally:
        if by_name(processes, "dso_grid").process.poll() != 0:
            print(stall_report(processes))
        launch.stop(processes, args.shutdown_timeout_s)


def by_name(processes, name: str):
    return next(p for p in processes if p.name == name)


def day_results(log_dir: Path, n_eva: int = 4) -> tuple[dict, list]:
    dso = json.loads((log_dir / "dso_result.json").read_text())
    evas = [dict(np.load(log_dir / f"eva_{g}.npz")) for g in range(n_eva)]
    return dso, evas


def wait_for_dso(processes, timeout_s: float) -> int:
    """Wait for dso_grid's exit (other nodes may have been killed on purpose); its exit code."""
    dso = by_name(processes, "dso_grid")
    return dso.process.wait(timeout=timeout_s)


def restart(process, env: dict) -> None:
    import subprocess

    log = open(process.log_path, "a")
    process.process = subprocess.Popen(process.argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                       start_new_session=True)
    log.close()
