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


def _forged_day(tmp_path, kinds: str, rate: float, parameters: dict | None = None, duration_s: float = 0.0):
    """Run a paced small day with the forger; (dso result, per-EVA results, host 0 counters, forger's line)."""
    from graph_harness import bringup_args, day_results, running_graph, small_config, write_params

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph import launch
    from v2g_ros.graph.signing import make_key_set

    config_path = small_config(tmp_path)
    log_dir = tmp_path / "logs"
    args = bringup_args(config_path, log_dir, SEED,
                        params_files=[write_params(tmp_path, "paced.yaml", {"slot_period_s": 0.5, **(parameters or {})})])
    args.day_timeout_s = 900.0  # a flooded day is slow: every reader checks every forged message
    attacker_keys = make_key_set(tmp_path / "attacker_keys", build_day(load_config(config_path), SEED))
    with running_graph(args) as processes:
        forger = subprocess.Popen([sys.executable, str(FORGER), "--attacker-keys", str(attacker_keys),
                                   "--run-keys", str(log_dir / "keys"), "--day-file", str(log_dir / launch.DAY_FILE),
                                   "--rate", str(rate), "--kinds", kinds, "--duration-s", str(duration_s)],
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
    """~7,000 forged budgets a second asked for over 20 s (random signature bytes: nothing to cache)
    on the topic every agent, allocator and EV host reads; the rate reached is printed (pytest -s).
    The flood slows every reader down (each checks every forged budget), so the waits are far longer
    than the defaults: a real message that comes late but comes keeps the day the in-process day,
    one pushed out would time a wait out."""
    slow_readers = {"ev_timeout_s": 60.0, "agent_timeout_s": 60.0, "pos_round_timeout_s": 30.0,
                    "slot_timeout_s": 240.0}
    config_path, dso, evas, host_0, report = _forged_day(tmp_path, "flood", rate=7000.0, parameters=slow_readers,
                                                         duration_s=20.0)
    _, sent, seconds = report.split()
    print(f"flood: {int(sent)} forged budgets in {float(seconds):.1f} s = {int(sent) / float(seconds):.0f} msg/s; "
          f"DSO timed-out slots {dso['timed_out_slots']}")
    allocator_0 = dict(zip(evas[0]["counter_names"], evas[0]["counter_values"]))
    assert allocator_0["rejected_bad_signature/dso_grid"] > 0
    _assert_in_process_day(config_path, dso, evas)


def test_the_default_day_through_bringup_keeps_its_bounds_under_every_forgery(tmp_path):
    """`v2g bringup` (509 EVs, per-EV nodes, PoS rounds) while the forger sends every kind of forgery
    and replay against EVA 0 (its 128 EVs' votes in their names included): the day completes, the
    grid stays within the transformer limit, every EV within its SOC range, and the day is the
    in-process day."""
    from graph_harness import REPO, next_domain_id

    from v2g_ros.core.config import load_config
    from v2g_ros.core.days import build_day
    from v2g_ros.graph import launch
    from v2g_ros.graph.signing import make_key_set

    log_dir, domain_id = tmp_path / "logs", next_domain_id()
    config_path = REPO / "config" / "scenario_default.yaml"
    day = build_day(load_config(config_path), SEED)
    attacker_keys = make_key_set(tmp_path / "attacker_keys", day)
    bringup = subprocess.Popen([sys.executable, "-m", "v2g_ros.commands.bringup", "--policy", "uncontrolled",
                                "--seed", str(SEED),
                                "--log-dir", str(log_dir), "--domain-id", str(domain_id), "--day-timeout-s", "600",
                                "--shutdown-timeout-s", "5"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    forger = None
    try:
        while not (log_dir / "keys" / "public_keys.json").is_file() or not (log_dir / launch.DAY_FILE).is_file():
            assert bringup.poll() is None, bringup.stdout.read()
            subprocess.run(["sleep", "0.2"], check=True)
        forger = subprocess.Popen([sys.executable, str(FORGER), "--attacker-keys", str(attacker_keys),
                                   "--run-keys", str(log_dir / "keys"), "--day-file", str(log_dir / launch.DAY_FILE),
                                   "--rate", "20", "--kinds", ALL_KINDS],
                                  stdout=subprocess.PIPE, text=True, env=launch.graph_environment(domain_id))
        output = bringup.communicate(timeout=900)[0]
    finally:
        if forger is not None:
            forger.send_signal(2)
            try:
                forger.communicate(timeout=30)
            except subprocess.TimeoutExpired:  # the attacker's own rclpy shutdown is not under test
                forger.kill()
                forger.communicate()
        if bringup.poll() is None:
            bringup.send_signal(2)
            bringup.wait(timeout=60)
    assert bringup.returncode == 0, output
    dso = json.loads((log_dir / "dso_result.json").read_text())
    assert 0.0 <= dso["peak_load_kw"] <= day.scenario.grid.transformer_limit_kw + 1e-6
    assert dso["overload_kwh"] == 0.0
    fleet = day.scenario.fleet
    evas = [dict(np.load(log_dir / f"eva_{g}.npz")) for g in range(day.n_eva)]
    for eva in evas:
        ev = eva["ev_ids"]  # EV ids are fleet positions
        soc = eva["energy_kwh"] / fleet.capacity_kwh[ev][:, None]
        # An EV that arrived above soc_max may only fall towards it (ev_logic.EvBatteries.apply).
        upper = np.maximum(fleet.soc_max[ev], day.arrival_energy_kwh[ev] / fleet.capacity_kwh[ev])
        low_ok = soc >= fleet.soc_min[ev][:, None] - 1e-6
        high_ok = soc <= upper[:, None] + 1e-6
        assert np.all(low_ok | np.isnan(soc)) and np.all(high_ok | np.isnan(soc))
    allocator_0 = dict(zip(evas[0]["counter_names"], evas[0]["counter_values"]))
    assert allocator_0["rejected_bad_signature/dso_grid"] > 0
    assert allocator_0["rejected_bad_signature/eva_0/eva_agent"] > 0
    host_0 = json.loads((log_dir / "ev_host_0.json").read_text())
    assert host_0["rejected_bad_signature/eva_0/pos_allocator"] > 0 and host_0["rejected_bad_signature/dso_grid"] > 0
    _assert_in_process_day(config_path, dso, evas)
