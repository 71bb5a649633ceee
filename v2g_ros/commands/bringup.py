"""Run one day through the full ROS 2 graph (DSO, agents, allocators, EV hosts as OS processes).

Starts dso_grid, one eva_agent and one pos_allocator per EVA and one ev_battery host process per
EVA (hosting that EVA's per-EV nodes, or one batched node with --batched), each with its own log
file in --log-dir, on a fresh ROS_DOMAIN_ID (unless --domain-id), talking UDP within this machine
(v2g_ros/graph/transport.py; --transport network or discovery-server for several machines, and
--plan FILE --host NAME to start one host's share: docs/deployment.md): the launch plan of
v2g_ros.graph.launch. Waits for the DSO to finish the day (v2g_ros.graph.supervision; a host
without dso_grid: for its own processes to see the day's end), prints the day's indices, then stops
every process: SIGINT, then SIGTERM and SIGKILL after --shutdown-timeout-s (also on Ctrl-C, and for
a DSO that wrote its result but hangs in its shutdown). A process lost during the day (an EV host,
agent or allocator killed or crashed) is a fault the graph tolerates: reported when it happens, the
day goes on (with --restart-agents a lost agent is started again), and the indices carry
`degraded`, the number of faults and of processes that had to be killed at shutdown, and `faults`,
one entry each. Exits 0 when the day completed, degraded or not; 1 when it did not (the DSO failed
or timed out, or a node refused its input at start-up).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

from v2g_ros.commands.day_indices import format_indices
from v2g_ros.core.errors import ConfigError
from v2g_ros.graph import deployment, launch, supervision
from v2g_ros.graph.ocpp import mapping


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="", help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--seed", type=int, default=-1, help="day seed (default: the config's seed)")
    parser.add_argument("--policy", default="checkpoint",
                        choices=["checkpoint", "flat_load", "flat_deadline", "zero", "uncontrolled"],
                        help="agent policy: the MACPO checkpoint, a flat-load rule, or a documented fallback")
    parser.add_argument("--checkpoint", default="", help="MACPO checkpoint (default: checkpoints/macpo_default.pt)")
    parser.add_argument("--batched", action="store_true", help="EV hosts use the batched array messages")
    parser.add_argument("--chargers", default="nodes", choices=["nodes", "ocpp"],
                        help="the EVs: ev_battery nodes, or simulated OCPP stations behind the ocpp_gateway "
                             "(wall clock, --time-scale; docs/chargers.md)")
    parser.add_argument("--ocpp-evas", default="", metavar="IDS",
                        help="with --chargers ocpp: only these EVAs' EVs behind OCPP, e.g. 0,2; the others on "
                             "ev_battery nodes (default: every EVA)")
    parser.add_argument("--ocpp-version", default=mapping.OCPP21, choices=mapping.SUBPROTOCOLS,
                        help="with --chargers ocpp: the version the simulated stations speak (2.0.1 and 1.6 charge only)")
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
    parser.add_argument("--keys", default="", metavar="DIR",
                        help="the run's key set (v2g keys init DIR; default: a fresh one in the log dir)")
    parser.add_argument("--security", default="on", choices=["on", "off"],
                        help="off: nodes neither sign nor check messages (replaying old bags; docs/security.md)")
    parser.add_argument("--restart-agents", action="store_true",
                        help="start a lost eva_agent again (it rejoins the day from the next slot)")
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
    # Several machines (v2g_ros.graph.deployment, docs/deployment.md).
    parser.add_argument("--transport", default="localhost", choices=["localhost", "network", "discovery-server"],
                        help="DDS discovery: this machine only, unicast to --peers, or Fast DDS discovery servers")
    parser.add_argument("--address", default="", help="this host's IPv4 address on the graph's network")
    parser.add_argument("--peers", default="", help="network: every host's address, comma-separated")
    parser.add_argument("--discovery-servers", default="",
                        help="discovery-server: running servers' ADDRESS:PORT, comma-separated (none: start one here)")
    parser.add_argument("--plan", default="", help="deployment plan YAML (host -> address, processes); with --host")
    parser.add_argument("--host", default="", help="with --plan: start this host's share of the graph")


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
        if getattr(args, "plan", "") or getattr(args, "transport", "localhost") != "localhost":
            print("v2g bringup: --plan and --transport run one day on this machine's share; "
                  "--days, --record and --train run on localhost only", file=sys.stderr)
            return 1
        from v2g_ros.commands.session import run_session

        return run_session(args, config)
    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="v2g_bringup_"))
    n_eva = launch.prepare(config, args.seed if args.seed >= 0 else config.seed, log_dir, args.keys)
    try:
        share = deployment.host_share(args, launch.graph_processes(args, n_eva, log_dir, ocpp_parameters(args)), log_dir)
    except ConfigError as error:
        print(f"v2g bringup: {error}", file=sys.stderr)
        return 1
    if args.plan and args.security == "on" and not args.keys:
        # a fresh key set per host would sign with keys no other host trusts
        print("v2g bringup: --plan needs --keys DIR, one key set copied to every host (v2g keys init DIR; "
              "docs/deployment.md)", file=sys.stderr)
        return 1
    processes = share.processes
    env = launch.graph_environment(share.domain_id, share.transport)
    started = time.monotonic()
    print(f"v2g bringup: {len(processes)} processes, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, "
          f"transport {share.transport.kind}, logs in {log_dir}", flush=True)
    result_path = log_dir / "dso_result.json"
    outcome = supervision.DayOutcome("interrupted (Ctrl-C)", [])
    try:
        launch.start(share.helpers, env)  # a discovery server, before its clients
        launch.start(processes, env)
        if share.runs_dso:
            outcome = supervision.supervise_day(
                processes, env, args.day_timeout_s, result_path, restart_agents=args.restart_agents,
                on_fault=lambda fault: print(f"v2g bringup: fault: {fault.describe()}; the day goes on", flush=True))
        else:  # another host runs the DSO: this share ends when its nodes see the day's end
            launch.wait_for_exit(processes, args.day_timeout_s)
            unfinished = any(p.process.poll() is None for p in processes)
            outcome = supervision.DayOutcome(
                f"this host's share did not finish within {args.day_timeout_s} s" if unfinished else None, [])
    except KeyboardInterrupt:
        pass
    finally:
        launch.stop(processes, args.shutdown_timeout_s)
        launch.stop(share.helpers, args.shutdown_timeout_s)
    if not share.runs_dso:
        failed = launch.failed_processes(processes)
        for p in failed:
            print(f"node {p.name} failed with exit code {p.process.returncode}; log: {p.log_path}", file=sys.stderr)
        if outcome.error:
            print(f"v2g bringup: {outcome.error}", file=sys.stderr)
        else:
            print(f"this host's share completed in {time.monotonic() - started:.1f} s")
        return 1 if (outcome.error or failed) else 0
    return report_day(outcome, processes, result_path, args.json, started)


def report_day(outcome: supervision.DayOutcome, processes: list[launch.NodeProcess], result_path: Path,
               as_json: bool, started: float) -> int:
    """Print the day's indices with its faults (or why it did not complete); the exit code."""
    faulted = {f.name for f in outcome.faults if not f.restarted}
    # Exits at or after the stop that are not the stop's SIGINT / SIGTERM: a process killed because it
    # did not stop in time, or one that failed on its way out.
    at_shutdown = [p for p in processes if p.name not in faulted and p.process is not None
                   and p.process.returncode == -signal.SIGKILL] + \
                  [p for p in launch.failed_processes(processes) if p.name not in faulted
                   and p.process.returncode != -signal.SIGKILL]
    for p in at_shutdown:
        how = ("did not stop within the shutdown timeouts: killed" if p.process.returncode == -signal.SIGKILL
               else f"failed with exit code {p.process.returncode}")
        print(f"v2g bringup: {p.name} {how} (log: {p.log_path})", file=sys.stderr)
    error = outcome.error
    if error is None and not result_path.is_file():
        error = "dso_grid finished without writing its result"
    if error is None:
        indices = json.loads(result_path.read_text())
        indices["degraded"] = len(outcome.faults) + len(at_shutdown)
        indices["faults"] = [f.as_dict() for f in outcome.faults] + [
            {"process": p.name, "exit_code": p.process.returncode, "at_s": None, "log": str(p.log_path),
             "restarted": False, "at_shutdown": True} for p in at_shutdown]
        print(json.dumps(indices, indent=1) if as_json else format_indices(indices))
        print(f"day completed in {time.monotonic() - started:.1f} s")
    if error:
        print(f"v2g bringup: {error}", file=sys.stderr)
    return 1 if error else 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
