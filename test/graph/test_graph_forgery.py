"""Forged and replayed messages against a running small graph (docs/security.md): a forger process
(test/graph/forger.py) publishes, in the names of the DSO, EVA 0's allocator, agent and EVs, a
budget at EVA 0's charger total, DAY_END, a setpoint array at every EV's charger limit, an agent
setpoint, a PoS proposal and votes in every member's name, all signed with an attacker's key set,
and replays genuine budgets and setpoint arrays of earlier slots (as recorded, and relabelled as
the current slot). The day must come out exactly as the in-process day, every forgery counted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

SEED = 3
FORGER = Path(__file__).with_name("forger.py")
ALL_KINDS = "budget,day_end,setpoints,eva_setpoint,proposal,votes,replay"


def _forged_day(tmp_path, kinds: str, rate: float):
    """Run a paced small day with the forger; (dso result, per-EVA results, host 0 counters, forger's line)."""
    from graph_harness import bringup_args, day_results, running_graph, small_config, write_params

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph import launch
    from v2g_ros.graph.signing import make_key_set

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    args = bringup_args(config_path, log_dir, SEED,
                        params_files=[write_params(tmp_path, "paced.yaml", {"slot_period_s": 0.5})])
    attacker_keys = make_key_set(tmp_path / "attacker_keys", build_day(load_config(config_path), SEED))
    with running_graph(args) as processes:
        forger = subprocess.Popen([sys.executable, str(FORGER), "--attacker-keys", str(attacker_keys),
                                   "--run-keys", str(log_dir / "keys"), "--day-file", str(log_dir / launch.DAY_FILE),
                                   "--rate", str(rate), "--kinds", kinds],
                                  stdout=subprocess.PIPE, text=True, env=launch.graph_environment(args.domain_id))
        try:
            assert forger.stdout.readline().strip() == "ready"
            error = launch.wait_for_day(processes, args.day_timeout_s)
        finally:
            forger.send_signal(2)
            report = forger.communicate(timeout=30)[0].strip().splitlines()[-1]
    assert error is None, error
    dso, evas = day_results(log_dir)
    host_0 = json.loads((log_dir / "ev_host_0.json").read_text())
    return config_path, dso, evas, host_0, report


def _assert_in_process_day(config_path, dso, evas):
    from test_graph_parity import in_process_day

    _, expected = in_process_day(config_path, "uncontrolled")
    np.testing.assert_allclose(np.array(dso["eva_power_kw"]), expected.eva_power_kw, rtol=0, atol=1e-9)
    for eva in evas:
        np.testing.assert_allclose(eva["power_kw"], expected.ev_power_kw[eva["ev_ids"]], rtol=0, atol=1e-9)


def test_every_forgery_and_replay_is_refused_counted_and_changes_nothing(tmp_path):
    config_path, dso, evas, host_0, report = _forged_day(tmp_path, ALL_KINDS, rate=100.0)
    print(f"forger: {report}")
    _assert_in_process_day(config_path, dso, evas)  # no forged budget, DAY_END, setpoint, vote took effect
    allocator_0 = dict(zip(evas[0]["counter_names"], evas[0]["counter_values"]))
    # Budgets and DAY_END in the DSO's name, the agent's setpoint in the agent's name.
    assert allocator_0["rejected_bad_signature/dso_grid"] >= 1
    assert allocator_0["rejected_bad_signature/eva_0/eva_agent"] >= 1
    # The replayed genuine budget of an earlier slot is stale (or a duplicate of the accepted one).
    assert allocator_0["rejected_stale_timeslot"] + allocator_0["rejected_duplicate_timeslot"] >= 1
    assert dso["counters"]["rejected_bad_signature/eva_0/eva_agent"] >= 1
    # EV host 0: the setpoint arrays, DAY_END, the relabelled replay, the forged block of EV 0.
    assert host_0["rejected_bad_signature/eva_0/pos_allocator"] >= 1
    assert host_0["rejected_bad_signature/dso_grid"] >= 1
    assert host_0["rejected_bad_signature/eva_0/ev_0000"] >= 1
    assert host_0["rejected_stale_timeslot"] + host_0["rejected_duplicate_timeslot"] >= 1


def test_a_flood_of_forged_budgets_does_not_take_the_real_ones_place(tmp_path):
    """~7,000 forged budgets a second (random signature bytes: nothing to cache) on the topic every
    agent, allocator and EV host reads; the measured rate is printed (pytest -s)."""
    config_path, dso, evas, host_0, report = _forged_day(tmp_path, "flood", rate=7000.0)
    _, sent, seconds = report.split()
    print(f"flood: {int(sent)} forged budgets in {float(seconds):.1f} s = {int(sent) / float(seconds):.0f} msg/s; "
          f"DSO timed-out slots {dso['timed_out_slots']}")
    allocator_0 = dict(zip(evas[0]["counter_names"], evas[0]["counter_values"]))
    assert allocator_0["rejected_bad_signature/dso_grid"] > 0
    _assert_in_process_day(config_path, dso, evas)
