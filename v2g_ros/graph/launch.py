"""The graph's launch plan: which processes make one day's graph, their ROS parameters, the ROS
domain they share, and how they start and stop. `v2g bringup` (one day), its multi-day session
(v2g_ros.commands.session: recorder and trainer helpers, parameters per day), the graph tests, the
benchmarks and the probe all launch through this module.

The graph: dso_grid, and per EVA one ev_battery host (its per-EV nodes, or one batched node), one
pos_allocator and one eva_agent, each an OS process with its own log file (`python -m
v2g_ros.nodes NODE`, the installed executables' entry points). The day is built once (prepare) and
handed to every node as a day file. The processes talk UDP within this machine by default
(v2g_ros/graph/transport.py; graph/deployment.py spreads them over hosts) on a ROS domain claimed
with a lock file (claim_domain_id). stop sends SIGINT, then SIGTERM and SIGKILL, each after a timeout.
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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from v2g_ros.core.errors import ConfigError
from v2g_ros.graph import signing, transport
from v2g_ros.graph.ocpp.mapping import OCPP21

DAY_FILE = "day.npz"  # the day built once by prepare, read by every node (no config or field-library imports there)
NODES_MODULE = "v2g_ros.nodes"  # `python -m v2g_ros.nodes NODE` runs one graph executable
_HELD_DOMAIN_LOCKS = []  # lock files of claimed domains, open (locked) for the life of the process
# Domain ids 0..101 work everywhere with the default port mapping (DDS: 7400 + 250 * id + ...).
MAX_DOMAIN_ID = 101
DOMAIN_LOCK_PREFIX = "v2g_ros_test_domain_"  # /tmp/<prefix><id>.lock: held by whoever uses domain id


@dataclass
class NodeProcess:
    name: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen | None = None


def ros_parameter_text(value: Any) -> str:
    """A value as a `-p name:=value` override spells it (YAML: true/false for booleans)."""
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


@dataclass(frozen=True)
class PlannedNode:
    """One node process of the graph: its name (and log file), executable and own parameters."""

    name: str
    executable: str
    parameters: dict[str, Any]


def graph_nodes(n_eva: int, batched: bool = False, policy: str = "checkpoint", checkpoint: str = "",
                chargers: str = "nodes", ocpp_evas: list[int] | None = None) -> list[PlannedNode]:
    """The graph's node processes, dso_grid first, then per EVA its EV host, allocator and agent.
    checkpoint: the agents' MACPO checkpoint (empty: their default). chargers "ocpp": one
    ocpp_gateway process hosts the EVs of the EVAs ocpp_evas (None: every EVA) instead of their EV
    hosts (docs/chargers.md); the other EVAs keep theirs."""
    nodes = [PlannedNode("dso_grid", "dso_grid", {})]
    behind_ocpp = set(range(n_eva) if ocpp_evas is None else ocpp_evas) if chargers == "ocpp" else set()
    if behind_ocpp:
        nodes.append(PlannedNode("ocpp_gateway", "ocpp_gateway", {"eva_ids": sorted(behind_ocpp)}))
    for g in range(n_eva):
        if g not in behind_ocpp:
            nodes.append(PlannedNode(f"ev_host_{g}", "ev_battery", {"eva_id": g, "batched": batched}))
        nodes.append(PlannedNode(f"pos_allocator_{g}", "pos_allocator", {"eva_id": g, "batched": batched}))
        agent = {"eva_id": g, "policy": policy} | ({"checkpoint": checkpoint} if checkpoint else {})
        nodes.append(PlannedNode(f"eva_agent_{g}", "eva_agent", agent))
    return nodes


def ocpp_eva_ids(text: str, n_eva: int) -> list[int] | None:
    """--ocpp-evas "0,2" as EVA ids (empty: None, every EVA); ConfigError naming a bad id."""
    if not text.strip():
        return None
    try:
        ids = sorted({int(item) for item in text.split(",")})
    except ValueError:
        raise ConfigError(f"--ocpp-evas {text!r}: expected EVA ids separated by commas, e.g. 0,2") from None
    if ids[0] < 0 or ids[-1] >= n_eva:
        raise ConfigError(f"--ocpp-evas {text!r}: EVA ids must be in 0..{n_eva - 1}")
    return ids


def result_path(node: PlannedNode, log_dir: Path) -> Path:
    """Where a node of bringup's run writes its result (dso_result.json, eva_<g>.npz, ev_host_<g>.json)."""
    if node.executable == "dso_grid":
        return log_dir / "dso_result.json"
    eva_id = node.parameters["eva_id"]
    return log_dir / (f"eva_{eva_id}.npz" if node.executable == "pos_allocator" else f"ev_host_{eva_id}.json")


def graph_processes(args: argparse.Namespace, n_eva: int, log_dir: Path,
                    parameters: Mapping[str, Mapping[str, Any]] | None = None) -> list[NodeProcess]:
    """The command line of every node process of the graph (graph_nodes), dso_grid first.

    args: the bringup options (config, seed, policy, checkpoint, batched, params_file).
    parameters: extra ROS parameters by executable name (e.g. {"dso_grid": {"day": 3}}), given to
    every process of that executable after the plan's own.
    """
    parameters = parameters or {}
    python = [sys.executable, "-m", NODES_MODULE]
    common = ["-p", f"seed:={args.seed}", "-p", f"day_file:={log_dir / DAY_FILE}"]
    if args.config:  # an empty value is not a valid -p override; the node's default is the default config
        common += ["-p", f"config:={Path(args.config).resolve()}"]
    for params_file in args.params_file:
        common += ["--params-file", str(params_file)]
    # After the params files (a later source wins in rcl): a file's keys or security cannot undo the run's.
    security = getattr(args, "security", "on")
    common += ["-p", f"security:={ros_parameter_text(security == 'on')}"]
    if security == "on":
        common += ["-p", f"keys:={run_keys(args, log_dir)}"]
    checkpoint = str(Path(args.checkpoint).resolve()) if args.checkpoint else ""
    processes = []
    chargers = getattr(args, "chargers", "nodes")
    ocpp_evas = ocpp_eva_ids(getattr(args, "ocpp_evas", ""), n_eva)
    if ocpp_evas is not None and chargers != "ocpp":
        raise ConfigError("--ocpp-evas: only with --chargers ocpp")
    for planned in graph_nodes(n_eva, bool(args.batched), args.policy, checkpoint, chargers, ocpp_evas):
        own = dict(planned.parameters)
        if planned.executable == "ocpp_gateway":
            own["result_dir"] = log_dir  # ev_host_<g>.json, as the EV hosts write them
        elif planned.executable != "eva_agent":
            own["result_path"] = result_path(planned, log_dir)
        own.update(parameters.get(planned.executable, {}))
        overrides = [item for key, value in own.items() for item in ("-p", f"{key}:={ros_parameter_text(value)}")]
        processes.append(NodeProcess(planned.name, [*python, planned.executable, "--ros-args", *common, *overrides],
                                     log_dir / f"{planned.name}.log"))
    if chargers == "ocpp":  # the chargers themselves: simulated stations for the day's EVs
        gateway = parameters.get("ocpp_gateway", {})
        processes.append(helper_process("ocpp_station_sim", f"{NODES_MODULE}.ocpp_station_sim", [
            "--day-file", str(log_dir / DAY_FILE), "--url", f"ws://127.0.0.1:{gateway['port']}/ocpp",
            "--time-scale", str(gateway.get("time_scale", 1.0)), "--version", getattr(args, "ocpp_version", OCPP21),
            *(["--eva-ids", *map(str, ocpp_evas)] if ocpp_evas is not None else [])], log_dir))
    return processes


def ros_launch_file(n_eva: int) -> str:
    """launch/v2g_graph.launch.py for a full ROS install (ros2 launch): the graph_nodes of n_eva EVAs,
    each building the day from the launch arguments config and seed (typed: a node's config is a
    string, its seed an integer), with the key set of launch argument keys. No launch package on
    this machine runs it; a test checks that the file is this text."""
    first, *per_eva = graph_nodes(1)  # dso_grid, then EVA 0's nodes: the loop body for every EVA

    def node_lines(planned: PlannedNode, indent: str) -> list[str]:
        # No name=: a launch name would rename every node of the process (the EV nodes, the agent),
        # and the nodes check each other's names.
        own = ", ".join(f"{json.dumps(key)}: "
                        f"{'eva_id' if key == 'eva_id' else json.dumps(value) if isinstance(value, str) else value}"
                        for key, value in planned.parameters.items())
        return [f'{indent}Node(package="v2g_ros", executable={json.dumps(planned.executable)},',
                f"{indent}     parameters=[common{', {' + own + '}' if own else ''}]),"]

    lines = [
        '"""The v2g_ros graph for `ros2 launch` on a full ROS install: the processes of',
        "v2g_ros.graph.launch.graph_nodes (written by `python -m v2g_ros.graph.launch`; test/graph checks",
        'that it matches the plan). Every node builds the day from the launch arguments config and seed."""',
        "",
        "from launch import LaunchDescription",
        "from launch.actions import DeclareLaunchArgument",
        "from launch.substitutions import LaunchConfiguration",
        "from launch_ros.actions import Node",
        "from launch_ros.parameter_descriptions import ParameterValue",
        "",
        f"N_EVA = {n_eva}  # the EVAs of config/scenario_default.yaml",
        "",
        "",
        "def generate_launch_description():",
        '    common = {"config": ParameterValue(LaunchConfiguration("config"), value_type=str),',
        '              "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int),',
        '              "keys": ParameterValue(LaunchConfiguration("keys"), value_type=str)}',
        "    nodes = [",
        *node_lines(first, "        "),
        "    ]",
        "    for eva_id in range(N_EVA):",
        "        nodes += [",
    ]
    for planned in per_eva:
        lines += node_lines(planned, "            ")
    lines += [
        "        ]",
        "    return LaunchDescription([",
        '        DeclareLaunchArgument("config", default_value="", description="scenario YAML (empty: the default)"),',
        '        DeclareLaunchArgument("seed", default_value="-1", description="day seed (-1: the config seed)"),',
        '        DeclareLaunchArgument("keys", description="the run\'s key set: v2g keys init DIR (docs/security.md)"),',
        "        *nodes,",
        "    ])",
        "",
    ]
    return "\n".join(lines)


def helper_process(name: str, module: str, options: list[str], log_dir: Path) -> NodeProcess:
    """A process beside the graph (recorder, trainer): `python -m module options...`."""
    return NodeProcess(name, [sys.executable, "-m", module, *options], log_dir / f"{name}.log")


def run_keys(args: argparse.Namespace, log_dir: Path) -> Path:
    """The run's key set: --keys, else the fresh one prepare made in log_dir."""
    given = getattr(args, "keys", "")
    return Path(given).resolve() if given else (log_dir / signing.KEYS_DIR).resolve()


def prepare(config, seed: int, log_dir: Path, keys: str | Path = "", also_trusted=None) -> int:
    """Build the day of (config, seed) once and write it for the nodes into log_dir; the number of EVAs.
    config: a loaded V2GConfig (core.config.load_config). Unless `keys` names the run's key set, a
    fresh one goes to log_dir/keys (replacing an earlier run's), trusting also the public keys of
    also_trusted (name -> hex: a session's trainer)."""
    import shutil

    from v2g_ros.core.days import build_day, save_day

    log_dir.mkdir(parents=True, exist_ok=True)
    day = build_day(config, seed)
    save_day(day, log_dir / DAY_FILE)
    if not keys:
        shutil.rmtree(log_dir / signing.KEYS_DIR, ignore_errors=True)
        signing.make_key_set(log_dir / signing.KEYS_DIR, day, also_trusted)
    return day.n_eva


def claim_domain_id() -> int:
    """A ROS domain no other graph or test process on this machine holds: an exclusive lock on
    /tmp/v2g_ros_test_domain_<id>.lock, kept until this process exits."""
    first = random.randint(1, MAX_DOMAIN_ID - 1)
    for offset in range(MAX_DOMAIN_ID - 1):
        domain_id = 1 + (first - 1 + offset) % (MAX_DOMAIN_ID - 1)
        lock_file = open(Path(tempfile.gettempdir()) / f"{DOMAIN_LOCK_PREFIX}{domain_id}.lock", "w")
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_file.close()
            continue
        _HELD_DOMAIN_LOCKS.append(lock_file)
        atexit.register(lock_file.close)
        return domain_id
    raise RuntimeError(f"every ROS domain id in 1..{MAX_DOMAIN_ID - 1} is held by another process; pass --domain-id")


def graph_environment(domain_id: int | None, setting: transport.Transport = transport.Transport()) -> dict[str, str]:
    """The environment of the graph's processes: this process's, on domain_id (None: a claimed one),
    with the transport setting (default: localhost)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else claim_domain_id())
    # UDP, no shared memory: stale /dev/shm state stalled graphs (graph/transport.py).
    transport.apply_graph_transport(env, setting)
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


def wait_for_line(process: NodeProcess, needle: str, timeout_s: float) -> str | None:
    """Wait until the process's log holds needle; an error text if it exits or times out first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.process.poll() is not None:
            return f"{process.name} exited with {process.process.returncode} (log: {process.log_path})"
        if process.log_path.is_file() and needle in process.log_path.read_text(errors="replace"):
            return None
        time.sleep(0.2)
    return f"{process.name} did not start within {timeout_s} s (log: {process.log_path})"


def wait_for_exit(processes: list[NodeProcess], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(p.process.poll() is None for p in processes):
        time.sleep(0.2)


if __name__ == "__main__":
    from v2g_ros.core.config import load_config

    print(ros_launch_file(load_config().n_eva), end="")
