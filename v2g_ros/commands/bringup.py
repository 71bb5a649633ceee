"""Run one day through the full ROS 2 graph (DSO, agents, allocators, EV hosts as OS processes).

Starts dso_grid, one eva_agent and one pos_allocator per EVA and one ev_battery host process per
EVA (hosting that EVA's per-EV nodes, or one batched node with --batched), each with its own log
file in --log-dir, on a fresh ROS_DOMAIN_ID (unless --domain-id), talking UDP within this machine
(v2g_ros/graph/transport.py): the launch plan of v2g_ros.graph.launch. Waits for the DSO to finish
the day, prints the day's indices, then stops every process: SIGINT, then SIGTERM and SIGKILL after
--shutdown-timeout-s (also on Ctrl-C). Exits 1 if any node exited with an error or the day did not complete.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from v2g_ros.commands.day_indices import format_indices
from v2g_ros.graph import launch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=-1, help="day seed (default: the config's seed)")
    parser.add_argument("--policy", default="checkpoint", choices=["checkpoint", "zero", "uncontrolled"],
                        help="agent policy: the MACPO checkpoint, or a documented fallback")
    parser.add_argument("--checkpoint", default="", help="MACPO checkpoint (default: checkpoints/macpo_default.pt)")
    parser.add_argument("--batched", action="store_true", help="EV hosts use the batched array messages")
    parser.add_argument("--chargers", default="nodes", choices=["nodes", "ocpp"],
                        help="the EVs: ev_battery nodes, or simulated OCPP stations behind the ocpp_gateway "
                             "(wall clock, --time-scale; docs/chargers.md)")
    parser.add_argument("--time-scale", type=float, default=1800.0,
                        help="with --chargers ocpp: simulated seconds per wall-clock second (1800: a 1 h slot in 2 s)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a random free-looking one)")
    parser.add_argument("--log-dir", default="", help="directory for one log per node and the results "
                        "(default: a new temporary directory)")
    parser.add_argument("--params-file", action="append", default=[],
                        help="extra ROS parameter YAML passed to every node (e.g. config/nodes_default.yaml)")
    parser.add_argument("--day-timeout-s", type=float, default=600.0, help="give up on the day after this long")
    parser.add_argument("--shutdown-timeout-s", type=float, default=10.0,
                        help="wait this long after SIGINT (then SIGTERM, then SIGKILL)")
    parser.add_argument("--json", action="store_true", help="print the indices as JSON")
    # Several days, recording and training over topics (v2g_ros.commands.session, docs/bags.md).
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


def ocpp_parameters(args: argparse.Namespace) -> dict:
    """With --chargers ocpp: the DSO on the wall clock, the gateway on a free port, both on one time scale."""
    if getattr(args, "chargers", "nodes") != "ocpp":
        return {}
    import socket

    with socket.socket() as probe:  # a free port now; the gateway binds it a moment later
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return {"dso_grid": {"clock": "wall", "time_scale": args.time_scale},
            "ocpp_gateway": {"port": port, "time_scale": args.time_scale}}


def run(args: argparse.Namespace) -> int:
    from v2g_ros.core.config import load_config

    config = load_config(args.config or None)
    if getattr(args, "days", 1) != 1 or getattr(args, "record", "") or getattr(args, "train", False):
        from v2g_ros.commands.session import run_session

        return run_session(args, config)
    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="v2g_bringup_"))
    n_eva = launch.prepare(config, args.seed if args.seed >= 0 else config.seed, log_dir)
    processes = launch.graph_processes(args, n_eva, log_dir, ocpp_parameters(args))
    env = launch.graph_environment(args.domain_id)
    started = time.monotonic()
    print(f"v2g bringup: {len(processes)} processes, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, logs in {log_dir}",
          flush=True)
    error = None
    try:
        launch.start(processes, env)
        error = launch.wait_for_day(processes, args.day_timeout_s)
    except KeyboardInterrupt:
        error = "interrupted (Ctrl-C)"
    finally:
        launch.stop(processes, args.shutdown_timeout_s)
    failed = launch.failed_processes(processes)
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
