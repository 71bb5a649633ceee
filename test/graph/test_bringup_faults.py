"""The default day through `v2g bringup` itself survives an EV host and an agent killed mid-day:
exit 0, the indices, each fault reported and counted in `degraded`, the lost agent restarted
(--restart-agents), the lost EVs metered at their worst case.

One run of the default scenario (509 EVs, 13 processes; about a minute): marked default_day, in
the normal suite (deselect with -m "not default_day").
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from v2g_ros.graph import launch

REPO = Path(__file__).resolve().parents[2]
# Paced (a slot opens at least 0.5 s after the previous one) so a kill sent when the probe sees slot
# k lands near k; short EV and agent waits so the faults cost seconds, not the defaults' 5 and 10 s.
FAULT_PARAMETERS = {"slot_period_s": 0.5, "ev_timeout_s": 2.0, "agent_timeout_s": 2.0}
EV_HOST_KILL_SLOT, AGENT_KILL_SLOT = 4, 7


def child_process(parent_pid: int, *needles: str) -> int:
    """The pid of the child of parent_pid whose command line holds every needle."""
    children = Path(f"/proc/{parent_pid}/task/{parent_pid}/children").read_text().split()
    for pid in children:
        command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        if all(n in command for n in needles):
            return int(pid)
    raise AssertionError(f"no child of {parent_pid} runs {needles}")


@pytest.mark.default_day
def test_the_default_day_survives_an_ev_host_and_an_agent_kill_under_bringup(tmp_path):
    pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")
    from graph_harness import GraphProbe, write_params

    domain_id = launch.claim_domain_id()
    log_dir = tmp_path / "logs"
    params = write_params(tmp_path, "faults.yaml", FAULT_PARAMETERS)
    command = [sys.executable, "-m", "v2g_ros.cli", "bringup", "--policy", "uncontrolled", "--json",
               "--restart-agents", "--domain-id", str(domain_id), "--log-dir", str(log_dir),
               "--params-file", str(params), "--shutdown-timeout-s", "5", "--day-timeout-s", "400"]
    bringup = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
                               env=dict(os.environ), start_new_session=True)
    probe = GraphProbe(domain_id)
    try:
        probe.wait_for_slot(EV_HOST_KILL_SLOT, timeout_s=300.0)
        os.kill(child_process(bringup.pid, "ev_battery", "eva_id:=1"), signal.SIGKILL)
        probe.wait_for_slot(AGENT_KILL_SLOT, timeout_s=120.0)
        os.kill(child_process(bringup.pid, "eva_agent", "eva_id:=2"), signal.SIGKILL)
        output, _ = bringup.communicate(timeout=400)
    finally:
        probe.close()
        if bringup.poll() is None:
            os.killpg(bringup.pid, signal.SIGINT)
            bringup.wait(timeout=60)
    assert bringup.returncode == 0, output
    assert "fault: ev_host_1 lost" in output and "fault: eva_agent_2 lost" in output, output
    indices = json.loads(output[output.index("\n{") + 1:output.rindex("\n}") + 2])
    assert indices["degraded"] >= 2
    faults = {f["process"]: f for f in indices["faults"]}
    assert faults["ev_host_1"]["exit_code"] == -signal.SIGKILL and not faults["ev_host_1"]["restarted"]
    assert faults["eva_agent_2"]["restarted"]
    assert len(indices["eva_power_kw"][0]) == 20 and indices["timed_out_slots"] == []
    # EVA 1's EVs went unavailable and were counted at their worst case while plugged in.
    assert indices["eva_unavailable_evs"][1] > 0
    assert indices["lost_ev_slots"] > 0 and indices["unmetered_energy_kwh"] > 0.0
    eva_1 = dict(np.load(log_dir / "eva_1.npz"))
    assert len(eva_1["lost"]) == len(eva_1["ev_ids"])
    # The restarted agent ran again (its own log) and EVA 2's last slots ran on its setpoints, not on holds
    # (it may be back before its allocator's hold is due: then no slot was held at all).
    assert "nodes created, spinning" in (log_dir / "eva_agent_2.restart_1.log").read_text()
    assert not dict(np.load(log_dir / "eva_2.npz"))["held"][-3:].any()
