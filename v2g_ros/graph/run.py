"""What the graph's executables (v2g_ros/nodes/: dso_grid, eva_agent, pos_allocator, ev_battery)
share: run_node and its one spin loop, the common and timeout parameters.

Each reads its ROS parameters (`--ros-args -p name:=value` or `--params-file config/nodes_*.yaml`),
builds the day model from (config, seed) and spins its nodes with an EventsExecutor until the day
ends (GridState PHASE_DAY_END) or SIGINT/SIGTERM. Exit code 0 after a completed day or a signal,
1 when a node failed.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from v2g_ros.graph.entry import NodeParameter, lean_node_options, parse_node_args

COMMON_PARAMETERS = (
    NodeParameter("config", "", "scenario YAML (empty: the package's config/scenario_default.yaml)"),
    NodeParameter("seed", -1, "day seed for sample_scenario (-1: the config's seed)", minimum=-1),
    NodeParameter("day_file", "", "the day as .npz (core days.save_day, written by v2g bringup); empty: build it "
                                  "from config and seed"),
    NodeParameter("keys", "", "the run's key set directory (v2g keys init; docs/security.md): peers' public keys "
                              "and this process's private ones"),
    NodeParameter("security", True, "on (true): sign and check messages with the key set; off (false): neither "
                                  "(replaying old bags), said in the log"),
)
# The waits that must nest (lockstep.check_timeout_nesting): the DSO and every allocator declare all
# of them and check them at start-up, each with the values it is given (one `/**` params file gives
# every node the same).
TIMEOUT_PARAMETERS = (
    NodeParameter("slot_timeout_s", 40.0, "the DSO's longest wait for the EVAs' reports of one slot phase, s",
                  minimum=0.0, above_minimum=True),
    NodeParameter("ev_timeout_s", 5.0, "wait for a slot's EV states before marking the silent ones unavailable, s",
                  minimum=0.0, above_minimum=True),
    NodeParameter("agent_timeout_s", 10.0, "wait for the agent's setpoint before holding the last one, s",
                  minimum=0.0, above_minimum=True),
    NodeParameter("pos_round_timeout_s", 5.0, "wait for a round's proposal and votes, s", minimum=0.0, above_minimum=True),
    NodeParameter("consensus", "topics", "PoS rounds with the EV nodes over topics, or local (rule allocation)"),
    NodeParameter("batched", False, "talk to the EVs through EvStateArray / EvSetpointArray"),
)
# When set, every node process profiles its spinning (cProfile) into <dir>/<first node name>.prof:
# how bench/bench_graph.py --profile finds where a slot's time goes (no py-spy on this machine).
PROFILE_DIR_ENV = "V2G_GRAPH_PROFILE_DIR"
# Seconds a process keeps spinning after the day so its last messages reach every subscriber: at
# least the first, longer (up to the second) while a node's day-end messages are unacknowledged.
FLUSH_AFTER_DAY_S = 1.0
FLUSH_MAX_AFTER_DAY_S = 10.0
DONE_CHECK_S = 0.05
# The start-up stage a node logs once its nodes exist and it spins (graph/supervision.py reads it).
SPINNING_STAGE = "nodes created, spinning"


def _read_parameters(node, parameters: Sequence[NodeParameter]) -> dict[str, Any]:
    return {p.name: p.declare(node) for p in parameters}


def _build_day(values: dict[str, Any]):
    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day, load_day

    if values["day_file"]:
        return load_day(values["day_file"])
    config = load_config(values["config"] or None)
    return build_day(config, int(values["seed"] if values["seed"] >= 0 else config.seed))


def _dump_node_states(nodes: list) -> None:
    """SIGUSR2: one line per node with its lockstep state (the nodes' describe()), into the log."""
    for node in nodes:
        describe = getattr(node, "describe", None)
        if describe is not None:
            print(f"state {node.get_fully_qualified_name()}: {describe()}", flush=True)


def _day_end_delivered(nodes: list) -> bool:
    """Whether every matched subscriber acknowledged the messages of the publishers a node lists in
    day_end_publishers (the DSO's indices: a recorder or user that is slow to take them still gets
    them before the DSO's writer goes away)."""
    from rclpy.duration import Duration

    return all(publisher.wait_for_all_acked(Duration(seconds=0))
               for node in nodes for publisher in getattr(node, "day_end_publishers", ()))


def _spin(nodes: list, done: Callable[[], bool], context, on_done: Callable[[], None] | None = None,
          delivered: Callable[[], bool] = lambda: True) -> int:
    """Spin until done() (then flush briefly) or a signal; destroy the nodes and shut down.
    on_done runs once when done() first holds (the published counts; the profile's thread report,
    while DDS still runs); the flush lasts until delivered() holds (at most FLUSH_MAX_AFTER_DAY_S)."""
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    stop = {"signal": False}

    def on_signal(signum, _frame):
        stop["signal"] = True

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    # Runs between callbacks (spin_once returns every 0.1 s), so the state it prints is consistent.
    previous[signal.SIGUSR2] = signal.signal(signal.SIGUSR2, lambda _signum, _frame: _dump_node_states(nodes))
    finished_at = None
    checked_at = 0.0
    try:
        while context.ok() and not stop["signal"]:
            executor.spin_once(timeout_sec=0.1)  # one callback (or none within the timeout)
            # done() asks every node (129 in an EV host): at most every DONE_CHECK_S, not per callback.
            now = time.monotonic()
            if finished_at is None and now - checked_at > DONE_CHECK_S:
                checked_at = now
                if done():
                    finished_at = now
                    if on_done is not None:
                        on_done()
            if finished_at is not None:
                flushed_s = time.monotonic() - finished_at
                if flushed_s > FLUSH_MAX_AFTER_DAY_S or (flushed_s > FLUSH_AFTER_DAY_S and _day_end_delivered(nodes)
                                                         and delivered()):
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        context.try_shutdown()
    return 0


def _startup_log(prog: str, started: float, stage: str) -> None:
    """One line per start-up stage on stdout (the node's log): a node stuck before its first slot
    shows in its log where it stopped."""
    print(f"{prog}: {stage} after {time.monotonic() - started:.2f} s", flush=True)


def run_node(argv, description: str, prog: str, parameters: Sequence[NodeParameter], make_nodes) -> int:
    """Parse the command line, read the parameters (COMMON_PARAMETERS + parameters), build the day,
    make_nodes(day, values, node_options) -> nodes, spin them until the day ends or a signal.
    argv: the arguments after the program name (None: sys.argv[1:]), as parse_node_args takes them."""
    # A crash (SIGSEGV, SIGABRT, ...) leaves its Python stack in the node's log; SIGUSR1 dumps every
    # thread's stack on demand (test/graph/graph_harness.py sends it to the nodes of a stalled graph).
    faulthandler.enable(all_threads=True)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    started = time.monotonic()
    import rclpy
    from rclpy.node import Node

    all_parameters = tuple(COMMON_PARAMETERS) + tuple(parameters)
    args = parse_node_args(argv, description, all_parameters, prog=prog)
    context = rclpy.Context()
    rclpy.init(args=args.ros_args, context=context)
    _startup_log(prog, started, "rclpy initialised")
    # The parameter reader lives as long as the process: the process's DDS participant is created
    # with its first node and deleted with its last, and destroying this node before the others
    # existed deleted the participant while the graph's other processes were discovering it. That
    # crashed the process now and then (SIGSEGV in destroy_node) and, with shared memory, left peers
    # writing to the deleted participant's port: the start-up stall of docs/graph.md.
    reader = Node(f"{prog}_parameters", context=context, **lean_node_options())
    options = dict(lean_node_options(), context=context)
    from v2g_interfaces.msg import NodeDiagnostics

    from v2g_ros.graph import topics
    from v2g_ros.graph.publications import PublicationCounter

    publications = PublicationCounter()
    publications.install()
    counts_pub = reader.create_publisher(NodeDiagnostics, topics.DIAGNOSTICS, topics.ROUND_WRITER_QOS)
    try:
        values = _read_parameters(reader, all_parameters)
        day = _build_day(values)
        _startup_log(prog, started, "day loaded")
        nodes = make_nodes(day, values, options)
    except Exception as error:  # a bad parameter or config: say which and exit non-zero
        print(f"{prog}: {type(error).__name__}: {error}", file=sys.stderr)
        context.try_shutdown()
        return 1
    _startup_log(prog, started, f"{len(nodes)} {SPINNING_STAGE}")
    done = lambda: all(getattr(n, "finished", True) for n in nodes)  # noqa: E731

    def publish_counts() -> None:
        counts_pub.publish(publications.diagnostics_message(reader.get_fully_qualified_name(), day.n_slots))

    profile_dir = os.environ.get(PROFILE_DIR_ENV)
    if not profile_dir:
        return _spin([*nodes, reader], done, context, publish_counts, publications.all_acknowledged)
    import cProfile

    stats_path = Path(profile_dir) / f"{nodes[0].get_fully_qualified_name().strip('/').replace('/', '.')}.prof"
    profiler = cProfile.Profile(time.process_time)  # CPU time: idle waits in spin_once do not count
    stats_path.parent.mkdir(parents=True, exist_ok=True)

    def write_thread_report() -> None:  # the process CPU includes the DDS threads' work: per thread here
        publish_counts()
        stats_path.with_suffix(".threads").write_text(_thread_cpu_report())

    try:
        return profiler.runcall(_spin, [*nodes, reader], done, context, write_thread_report,
                                publications.all_acknowledged)
    finally:
        profiler.dump_stats(stats_path)


def cpu_seconds(stat_path: Path) -> float:
    """User + system CPU seconds of a process or thread from its /proc/.../stat file (OSError if gone)."""
    fields = stat_path.read_text().rsplit(")", 1)[1].split()  # the name in parentheses may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _thread_cpu_report() -> str:
    """One line per thread of this process: name and user + system CPU seconds (/proc)."""
    lines = []
    for task in sorted(Path("/proc/self/task").iterdir()):
        try:
            name = (task / "comm").read_text().strip()
            lines.append(f"{name} {cpu_seconds(task / 'stat'):.2f}")
        except OSError:
            continue
    return "\n".join(lines) + "\n"


def check_timeouts(day, values: dict[str, Any]) -> None:
    """The timeout nesting of the values a node was given (ValueError naming the parameters)."""
    from v2g_ros.graph.lockstep import check_timeout_nesting

    check_timeout_nesting(float(values["slot_timeout_s"]), float(values["ev_timeout_s"]),
                          float(values["agent_timeout_s"]), float(values["pos_round_timeout_s"]),
                          day.pos_params.max_rounds, values["consensus"] == "topics" and not values["batched"])
