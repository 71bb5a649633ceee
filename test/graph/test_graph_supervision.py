"""`v2g bringup`'s watch over the day (graph/supervision.py): a lost process is a fault the day goes
on through, a node refusing its input ends it, a DSO hung after its result is stopped in time.

Stand-in processes (small Python programs) play the nodes here, so each case takes seconds; the
real graph's faults under `v2g bringup` are test_bringup_faults.py.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

from v2g_ros.commands import bringup
from v2g_ros.graph import launch, supervision
from v2g_ros.graph.run import SPINNING_STAGE


def stand_in(tmp_path: Path, name: str, program: str) -> launch.NodeProcess:
    return launch.NodeProcess(name, [sys.executable, "-c", program], tmp_path / f"{name}.log")


def dso_writing(result: Path, after_s: float, then: str = "") -> str:
    """A DSO stand-in: spins, writes its result after after_s, then runs `then` (default: exits 0)."""
    return (f"import json, pathlib, time\nprint({SPINNING_STAGE!r}, flush=True)\ntime.sleep({after_s})\n"
            f"pathlib.Path({str(result)!r}).write_text(json.dumps({{'violations': 0}}))\n{then}")


def test_a_lost_agent_is_a_fault_reported_once_and_restarted_and_the_day_completes(tmp_path):
    result = tmp_path / "dso_result.json"
    marker = tmp_path / "agent_runs"
    # The agent dies by SIGKILL on its first run, and runs on after a restart.
    agent = (f"import os, pathlib, signal, time\nprint({SPINNING_STAGE!r}, flush=True)\n"
             f"m = pathlib.Path({str(marker)!r})\nfirst = not m.exists()\nm.write_text('x')\ntime.sleep(0.5)\n"
             "if first: os.kill(os.getpid(), signal.SIGKILL)\ntime.sleep(4)\n")
    processes = [stand_in(tmp_path, "dso_grid", dso_writing(result, 3.0)),
                 stand_in(tmp_path, "eva_agent_0", agent),
                 stand_in(tmp_path, "ev_host_0", f"import os, signal, time\nprint({SPINNING_STAGE!r}, flush=True)\n"
                                                 "time.sleep(1.0)\nos.kill(os.getpid(), signal.SIGKILL)\n")]
    reported = []
    try:
        launch.start(processes, {})
        outcome = supervision.supervise_day(processes, {}, 30.0, result, restart_agents=True, on_fault=reported.append)
    finally:
        launch.stop(processes, 1.0)
    assert outcome.error is None and not outcome.dso_hung
    assert [(f.name, f.exit_code, f.restarted) for f in outcome.faults] == [
        ("eva_agent_0", -signal.SIGKILL, True), ("ev_host_0", -signal.SIGKILL, False)]
    assert reported == outcome.faults
    assert (tmp_path / "eva_agent_0.restart_1.log").is_file()  # the restart logs apart


def test_a_node_refusing_its_input_at_start_up_ends_the_day_with_an_error(tmp_path):
    processes = [stand_in(tmp_path, "dso_grid", f"import time\nprint({SPINNING_STAGE!r}, flush=True)\ntime.sleep(30)"),
                 stand_in(tmp_path, "eva_agent_0", "import sys\nprint('checkpoint missing')\nsys.exit(1)")]
    try:
        launch.start(processes, {})
        outcome = supervision.supervise_day(processes, {}, 30.0, tmp_path / "dso_result.json")
    finally:
        launch.stop(processes, 1.0)
    assert outcome.error is not None and "eva_agent_0 exited with 1 before it started" in outcome.error


def test_a_dso_hung_after_its_result_is_killed_within_the_shutdown_timeouts(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(supervision, "RESULT_GRACE_S", 1.0)
    result = tmp_path / "dso_result.json"
    # Writes its result, then ignores SIGINT and SIGTERM (as a process stuck in a C call does).
    hang = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n" \
           "time.sleep(600)\n"
    processes = [stand_in(tmp_path, "dso_grid", dso_writing(result, 0.5, hang))]
    started = time.monotonic()
    launch.start(processes, {})
    outcome = supervision.supervise_day(processes, {}, 600.0, result)
    launch.stop(processes, 1.0)
    assert time.monotonic() - started < 15.0  # not the 600 s it would sleep
    assert outcome.error is None and outcome.dso_hung
    assert processes[0].process.returncode == -signal.SIGKILL
    assert bringup.report_day(outcome, processes, result, True, started) == 0
    printed = capsys.readouterr()
    indices = json.loads(printed.out[:printed.out.rindex("}") + 1])
    assert indices["degraded"] == 1 and indices["faults"][0]["at_shutdown"]
    assert "dso_grid did not stop within the shutdown timeouts" in printed.err
