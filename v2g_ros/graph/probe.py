"""A probe for tests and benchmarks: a node on a running graph's domain that records when the DSO
opens each slot and publishes injected messages (transient-local, so nodes that start later still
get them).

The node runs in a child process started with the graph's own environment
(launch.graph_environment): the same transport and discovery settings as the graph's nodes
(graph/transport.py). A probe inside the test process would carry that process's settings instead
(LOCALHOST discovery, which sends its announcements to 4 participant ids only); graph nodes then met
it up to one announcement period (3 s) late and missed injected messages of slot 0. The parent
talks to the child over its stdin/stdout, one line per command or event:
  parent -> child: `publish <module>.<Type> <topic> <serialized message, hex>`, `quit`
  child -> parent: `ready`, `published`, `open <timeslot> <monotonic s>`, `day_end <monotonic s>`,
  and with phases (GraphProbe(..., phase_evas=G)) `phase <name> <eva> <timeslot> <monotonic s>` for
  the first message of each slot on the lockstep topics between two openings (bench_graph --phases)
CLOCK_MONOTONIC is one clock for every process of the machine, so the times compare with the
parent's time.monotonic().

    python -m v2g_ros.graph.probe [--phases G]    (the child; started by GraphProbe)
"""

from __future__ import annotations

import importlib
import os
import select
import subprocess
import sys
import time

READY_TIMEOUT_S = 60.0


class GraphProbe:
    """The parent's handle on the probe node of domain `domain_id`."""

    def __init__(self, domain_id: int, phase_evas: int = 0, setting=None, command_prefix: tuple[str, ...] = ()):
        """setting: the graph's transport (graph/transport.py; None: localhost); command_prefix runs
        the child elsewhere (netns.LabNetwork.host_command's `ip netns exec NS`)."""
        from v2g_ros.graph import launch, transport

        self.open_slot = -1
        self.opened_at: dict[int, float] = {}  # slot -> monotonic time its opening was received
        self.day_ended_at: float | None = None
        # (phase name, eva, timeslot) -> monotonic time of its first message (phase_evas > 0 only)
        self.phase_at: dict[tuple[str, int, int], float] = {}
        command = [*command_prefix, sys.executable, "-m", "v2g_ros.graph.probe"]
        command += ["--phases", str(phase_evas)] if phase_evas else []
        env = launch.graph_environment(domain_id, setting or transport.Transport())
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True,
                                        bufsize=1)
        self._await("ready", READY_TIMEOUT_S)

    def _handle(self, line: str) -> str:
        word, *rest = line.split() or [""]  # other output (a library's log line) is skipped
        if word == "open":
            timeslot, stamp = int(rest[0]), float(rest[1])
            self.open_slot = max(self.open_slot, timeslot)
            self.opened_at.setdefault(timeslot, stamp)
        elif word == "day_end" and self.day_ended_at is None:
            self.day_ended_at = float(rest[0])
        elif word == "phase":
            self.phase_at.setdefault((rest[0], int(rest[1]), int(rest[2])), float(rest[3]))
        return word

    def _read_lines(self, timeout_s: float) -> list[str]:
        """The child's lines that arrive within timeout_s (at least one wait of timeout_s)."""
        words = []
        ready, _, _ = select.select([self.process.stdout], [], [], timeout_s)
        while ready:
            line = self.process.stdout.readline()
            if not line:
                raise RuntimeError(f"the probe process exited with {self.process.wait()}")
            words.append(self._handle(line))
            ready, _, _ = select.select([self.process.stdout], [], [], 0.0)
        return words

    def _await(self, word: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while word not in self._read_lines(0.1):
            if time.monotonic() > deadline:
                raise TimeoutError(f"the probe process did not answer {word!r} within {timeout_s} s")

    def publish(self, msg_type, topic: str, msg) -> None:
        import warnings

        from rclpy.serialization import serialize_message

        with warnings.catch_warnings():  # lark (rosidl's parser, loaded with the type support) uses sre_parse
            warnings.simplefilter("ignore", DeprecationWarning)
            payload = serialize_message(msg).hex()
        type_name = f"{msg_type.__module__}.{msg_type.__name__}"
        self.process.stdin.write(f"publish {type_name} {topic} {payload}\n")
        self.process.stdin.flush()
        self._await("published", READY_TIMEOUT_S)

    def wait_for_slot(self, timeslot: int, timeout_s: float = 120.0, processes=()) -> None:
        """Wait until the DSO opens `timeslot`; fail at once when one of `processes` (bringup
        NodeProcess) has exited with an error, instead of waiting out the timeout."""
        deadline = time.monotonic() + timeout_s
        while self.open_slot < timeslot:
            failed = [f"{p.name} exited {p.process.returncode}" for p in processes
                      if p.process is not None and p.process.poll() not in (None, 0)]
            if failed:
                raise RuntimeError(f"waiting for slot {timeslot} (last open slot {self.open_slot}): {failed}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"the graph did not open slot {timeslot} within {timeout_s} s "
                                   f"(last open slot {self.open_slot})")
            self._read_lines(0.1)

    def spin_once(self, timeout_s: float = 0.05) -> None:
        self._read_lines(timeout_s)

    def close(self) -> None:
        if self.process.poll() is None:
            try:
                self.process.stdin.write("quit\n")
                self.process.stdin.flush()
                self.process.wait(timeout=10)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait()
        self.process.stdout.close()
        self.process.stdin.close()



def _phase_topics(eva_id: int) -> list[tuple[str, str, str]]:
    """(phase name, message type, topic) of one EVA in slot order: the agent's setpoint, the
    allocator's first round call (PoS started), its commit (the EV setpoints leave) and its ledger
    (every EV state of the next slot in)."""
    from v2g_ros.graph import topics

    return [("setpoint", "EvaSetpoint", topics.eva_setpoint(eva_id)), ("round", "PosProposal", topics.pos_round(eva_id)),
            ("commit", "PosCommit", topics.pos_commit(eva_id)), ("ledger", "EvStateArray", topics.eva_ledger(eva_id))]


def _raw_timeslot(raw: bytes) -> int:
    """The timeslot of a serialized graph message: its first field (int32 after the 4-byte CDR
    encapsulation header, little endian as this rmw writes it)."""
    return int.from_bytes(raw[4:8], "little", signed=True)


def _child() -> int:
    """The probe node: reports slot openings on stdout, publishes what stdin asks for."""
    import threading
    import warnings
    from queue import Empty, Queue

    import rclpy
    from rclpy.experimental import EventsExecutor
    from v2g_interfaces.msg import GridState

    from v2g_ros.graph import topics
    from v2g_ros.graph.entry import lean_node_options

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    with warnings.catch_warnings():  # lark (rosidl's parser, imported by rclpy) uses sre_parse
        warnings.simplefilter("ignore", DeprecationWarning)
        node = rclpy.create_node("graph_probe", context=context, **lean_node_options())
    executor = EventsExecutor(context=context)
    executor.add_node(node)

    def say(text: str) -> None:
        print(text, flush=True)

    def on_grid(msg):
        if msg.phase == GridState.PHASE_OPEN and len(msg.eva_power_budget_kw) == 0:
            say(f"open {msg.timeslot} {time.monotonic()!r}")
        elif msg.phase == GridState.PHASE_OPEN:
            say(f"phase budget 0 {msg.timeslot} {time.monotonic()!r}")
        elif msg.phase == GridState.PHASE_DAY_END:
            say(f"day_end {time.monotonic()!r}")

    node.create_subscription(GridState, topics.GRID_STATE, on_grid, topics.LOCKSTEP_READER_QOS)
    phase_evas = int(sys.argv[sys.argv.index("--phases") + 1]) if "--phases" in sys.argv else 0
    import v2g_interfaces.msg as graph_messages

    for eva_id in range(phase_evas):
        for name, type_name, topic in _phase_topics(eva_id):
            qos = topics.LOCKSTEP_READER_QOS if name in ("setpoint", "ledger") else topics.ROUND_QOS
            node.create_subscription(  # raw: the probe must not add a decode to what it measures
                getattr(graph_messages, type_name), topic,
                lambda raw, name=name, eva_id=eva_id: say(f"phase {name} {eva_id} {_raw_timeslot(raw)} "
                                                          f"{time.monotonic()!r}"), qos, raw=True)
    commands: Queue[str] = Queue()
    threading.Thread(target=lambda: [commands.put(line) for line in sys.stdin] + [commands.put("quit")],
                     daemon=True).start()
    publishers = []
    say("ready")
    try:
        while True:
            executor.spin_once(timeout_sec=0.05)
            try:
                command = commands.get_nowait().split()
            except Empty:
                continue
            if command[0] == "quit":
                break
            _, type_name, topic, payload = command
            module, _, name = type_name.rpartition(".")
            publisher = node.create_publisher(getattr(importlib.import_module(module), name), topic,
                                              topics.LOCKSTEP_QOS)
            publisher.publish(bytes.fromhex(payload))
            publishers.append(publisher)
            say("published")
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(_child())
