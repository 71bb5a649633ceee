"""Watching a running day's processes (launch plan, v2g_ros.graph.launch): which losses the graph
survives, and when the day is over.

The day is the DSO's: it ends when dso_grid exits, or once it has written its result and not exited
within a grace period after that (a process hung in its shutdown, e.g. in destroy_publisher: the
caller then stops it with launch.stop, SIGINT, SIGTERM, SIGKILL). Any other process that exits
during the day is a fault the graph tolerates (docs/graph.md, "Faults": a lost EV host's EVs go
unavailable, a lost agent is held by its allocator, a lost allocator's EVA is closed without it),
reported once, and the day goes on; with restart_agents a lost eva_agent is started again with its
own command line (it rejoins from the transient-local grid state and ledger). A node that exits
with an error before it started spinning refused its input (a bad parameter, a missing
checkpoint): that ends the day with an error, as does the DSO exiting with one.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from v2g_ros.graph import launch
from v2g_ros.graph.run import FLUSH_MAX_AFTER_DAY_S, SPINNING_STAGE

POLL_S = 0.2
# After its result file appears the DSO only flushes (graph/run.py: at most FLUSH_MAX_AFTER_DAY_S)
# and destroys its nodes: this much longer and it counts as hung. After the DSO's exit the other
# processes get as long to finish their own day end.
RESULT_GRACE_S = FLUSH_MAX_AFTER_DAY_S + 5.0


@dataclass
class Fault:
    """A process lost during the day."""

    name: str
    exit_code: int
    at_s: float  # since the supervision started
    log_path: Path
    restarted: bool = False

    def describe(self) -> str:
        how = f"killed by {signal.Signals(-self.exit_code).name}" if self.exit_code < 0 else f"exit code {self.exit_code}"
        return (f"{self.name} lost at {self.at_s:.1f} s ({how}; log: {self.log_path})"
                f"{', restarted' if self.restarted else ''}")

    def as_dict(self) -> dict:
        return {"process": self.name, "exit_code": self.exit_code, "at_s": round(self.at_s, 3),
                "log": str(self.log_path), "restarted": self.restarted}


@dataclass
class DayOutcome:
    error: str | None  # the day did not complete: why
    faults: list[Fault]
    dso_hung: bool = False  # the DSO wrote its result but did not exit within RESULT_GRACE_S


def started_spinning(process: launch.NodeProcess) -> bool:
    """Whether the node's log shows it got past its start-up (graph/run.py's stage lines)."""
    return process.log_path.is_file() and SPINNING_STAGE in process.log_path.read_text(errors="replace")


def restart_process(process: launch.NodeProcess, env: dict[str, str], attempt: int) -> None:
    """Start the process's command line again, logging into <name>.restart_<attempt>.log."""
    process.log_path = process.log_path.with_name(f"{process.name}.restart_{attempt}.log")
    launch.start([process], env)


def supervise_day(processes: list[launch.NodeProcess], env: dict[str, str], timeout_s: float, result_path: Path,
                  restart_agents: bool = False, on_fault: Callable[[Fault], None] | None = None) -> DayOutcome:
    """Watch processes (dso_grid first, as launch.graph_processes lists them) until the day ends."""
    dso, others = processes[0], processes[1:]
    started = time.monotonic()
    deadline = started + timeout_s
    faults: list[Fault] = []
    restarts: dict[str, int] = {}
    reported: set[int] = set()  # the Popen objects whose exit is a reported fault
    result_seen_at = None
    while time.monotonic() < deadline:
        code = dso.process.poll()
        if code is not None and code != 0:
            return DayOutcome(f"dso_grid exited with {code} (log: {dso.log_path})", faults)
        if code == 0:
            # The others end their day on the DSO's day end and exit once their last messages (their
            # publication counts among them) are acknowledged: let them, rather than stop them mid-flush.
            launch.wait_for_exit(others, RESULT_GRACE_S)
            return DayOutcome(None, faults)
        now = time.monotonic()
        if result_seen_at is None and result_path.is_file():
            result_seen_at = now
        if result_seen_at is not None and now - result_seen_at > RESULT_GRACE_S:
            return DayOutcome(None, faults, dso_hung=True)
        for p in others:
            code = p.process.poll()
            if code is None or code == 0 or id(p.process) in reported:  # running, done with its day, or known
                continue
            if code > 0 and not started_spinning(p):
                return DayOutcome(f"{p.name} exited with {code} before it started (log: {p.log_path})", faults)
            reported.add(id(p.process))
            fault = Fault(p.name, code, now - started, p.log_path)
            if restart_agents and p.name.startswith("eva_agent_"):
                restarts[p.name] = restarts.get(p.name, 0) + 1
                restart_process(p, env, restarts[p.name])
                fault.restarted = True
            faults.append(fault)
            if on_fault is not None:
                on_fault(fault)
        time.sleep(POLL_S)
    return DayOutcome(f"the day did not finish within {timeout_s} s", faults)
