"""The day through OCPP chargers (ocpp_gateway + ocpp_station_sim, the DSO on the wall clock)
against the day through ev_battery nodes, and a station that drops its link or rejects profiles."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from graph_harness import bringup_args, day_results, running_graph, small_config, wait_for_dso  # noqa: E402
from test_graph_parity import scale_free_checkpoint  # noqa: E402

from v2g_ros.commands import bringup  # noqa: E402
from v2g_ros.core.days import load_day  # noqa: E402

SEED = 3
N_EVA = 4  # the scale-free checkpoint's agents
EVA_SIZES = (2, 2, 2, 2)
TIME_SCALE = 3600.0  # an hourly slot in 1 s
METER_PRECISION_KWH = 1e-6


def ocpp_graph(args, sim_options: tuple = ()):
    """bringup's ocpp launch plan (running_graph), the simulator given sim_options."""
    args.chargers, args.time_scale = "ocpp", TIME_SCALE
    return running_graph(args, bringup.ocpp_parameters(args), {"ocpp_station_sim": sim_options})


def gateway_counters(log_dir: Path) -> dict:
    return json.loads((log_dir / "ev_host_0.json").read_text())


def assert_same_day(dso, evas, nodes_dso, nodes_evas) -> None:
    """The day's ledgers to the meters' precision, its indices to 0.5 %, no slot timed out."""
    for ours, theirs in zip(evas, nodes_evas):
        np.testing.assert_allclose(ours["energy_kwh"], theirs["energy_kwh"], rtol=0, atol=METER_PRECISION_KWH)
        np.testing.assert_array_equal(ours["available"], theirs["available"])
    for index in ("load_variance_kw2", "F1", "F2", "F3", "total_cost", "peak_load_kw"):
        assert dso[index] == pytest.approx(nodes_dso[index], rel=5e-3), index
    assert dso["timed_out_slots"] == [] and dso["violations"] == nodes_dso["violations"]


def run_nodes_day(tmp_path, config, policy, checkpoint=None):
    args = bringup_args(config, tmp_path / "nodes", SEED, policy=policy, checkpoint=checkpoint)
    with running_graph(args) as processes:
        assert wait_for_dso(processes, 240) == 0
    return day_results(tmp_path / "nodes", N_EVA)


def test_the_day_through_ocpp_equals_the_day_through_ev_nodes(tmp_path):
    config = small_config(tmp_path, eva_sizes=EVA_SIZES)
    checkpoint = scale_free_checkpoint(tmp_path / "scale_free.pt")  # actions that move, discharge included
    nodes_dso, nodes_evas = run_nodes_day(tmp_path, config, "checkpoint", checkpoint)
    args = bringup_args(config, tmp_path / "ocpp", SEED, policy="checkpoint", checkpoint=checkpoint)
    with ocpp_graph(args) as processes:
        assert wait_for_dso(processes, 240) == 0
    dso, evas = day_results(tmp_path / "ocpp", N_EVA)
    assert_same_day(dso, evas, nodes_dso, nodes_evas)
    assert any(np.any(theirs["power_kw"] < 0) for theirs in nodes_evas)  # the day discharges: V2X profiles
    counters = gateway_counters(tmp_path / "ocpp")
    assert counters["profiles_sent"] == counters["profiles_accepted"] > 0
    assert counters["stations_lost"] == counters["profiles_rejected"] == counters["soc_from_model"] == 0
    opened = np.array(dso["slot_opened_after_s"])
    assert np.all(opened >= np.arange(opened.size) * 3600.0 / TIME_SCALE - 1e-3)  # the wall clock


def test_a_lost_station_resumes_a_rejected_profile_counts_what_the_ev_draws_and_wrong_readings_are_skipped(tmp_path):
    config = small_config(tmp_path, eva_sizes=EVA_SIZES)
    args = bringup_args(config, tmp_path / "ocpp", SEED, policy="zero")
    lost_ev, rejecting_ev = 1, 2  # EV 1 (EVA 0) is plugged in over slots 1-15, EV 2 (EVA 1) over 4-16
    wrong_ev = 6  # EVA 3, plugged in over slots 1-14: three readings that make no sense in slot 6
    sim_options = ("--disconnect-after-slot", f"{lost_ev}:5", "--reject-profiles", str(rejecting_ev),
                   "--wrong-readings", f"{wrong_ev}:6")
    with ocpp_graph(args, sim_options) as procs:
        assert wait_for_dso(procs, 240) == 0
    dso, evas = day_results(tmp_path / "ocpp", N_EVA)
    counters = gateway_counters(tmp_path / "ocpp")
    gateway_log = (tmp_path / "ocpp" / "ocpp_gateway.log").read_text()
    # Only the station told to drop its link lost it (the others keep theirs up past their last slot).
    lost = re.findall(r"(cs_\d+): station disconnected at slot \d+", gateway_log)
    assert lost == ["cs_0001"] and counters["stations_lost"] == 1 and counters["stations_resumed"] >= 1
    assert counters["profiles_rejected"] >= 1
    row = list(evas[0]["ev_ids"]).index(lost_ev)
    available = evas[0]["available"][row]
    # unavailable while away, then back before the day's last boundary (where the links may close)
    away = np.flatnonzero(~available)
    assert away.size > 0 and available[away[0]:-1].any()
    assert "cs_0001: station disconnected at slot 6" in gateway_log
    # The wrong readings are rejected by name and logged; the EV's slot closes with its true report.
    assert counters["meter_soc_out_of_range"] == counters["meter_register_backwards"] == 1
    assert counters["meter_power_above_limit"] == 1
    assert "meter_soc_out_of_range" in gateway_log
    row = list(evas[3]["ev_ids"]).index(wrong_ev)
    energy = evas[3]["energy_kwh"][row]
    capacity_kwh = load_day(tmp_path / "ocpp" / "day.npz").scenario.fleet.capacity_kwh[wrong_ev]
    assert evas[3]["available"][row].all() and np.all((energy >= 0) & (energy <= capacity_kwh))  # never SoC 150 %
    # The rejecting station charges at its limit: its EVA delivered what it drew, above the setpoints.
    delivered = np.array(dso["eva_power_kw"])[1]
    assert np.any(delivered > evas[1]["power_kw"].sum(axis=0) + 1e-6)


def test_a_mixed_day_one_eva_behind_ocpp_one_on_ev_battery_equals_the_all_ev_battery_day(tmp_path):
    config = small_config(tmp_path, eva_sizes=(2, 2))
    args = bringup_args(config, tmp_path / "nodes", SEED, policy="flat_load")
    with running_graph(args) as processes:
        assert wait_for_dso(processes, 240) == 0
    nodes_dso, nodes_evas = day_results(tmp_path / "nodes", 2)
    args = bringup_args(config, tmp_path / "mixed", SEED, policy="flat_load")
    args.ocpp_evas = "1"
    with ocpp_graph(args) as processes:
        names = [p.name for p in processes]
        assert "ev_host_0" in names and "ev_host_1" not in names and "ocpp_gateway" in names
        assert wait_for_dso(processes, 240) == 0
    dso, evas = day_results(tmp_path / "mixed", 2)
    assert_same_day(dso, evas, nodes_dso, nodes_evas)
    counters = json.loads((tmp_path / "mixed" / "ev_host_1.json").read_text())  # the gateway's EVA
    assert counters["profiles_sent"] == counters["profiles_accepted"] > 0
    assert "profiles_sent" not in json.loads((tmp_path / "mixed" / "ev_host_0.json").read_text())  # ev_battery's


def test_a_day_through_one_point_six_stations_charges_only_and_equals_the_day_through_2_0_1_stations(tmp_path):
    """1.6J and 2.0.1 both charge only: their EVs' contracts have no discharge, so the checkpoint (which
    discharges on the day's EVs) is never given discharge to commit, and the day goes the same way through
    either version; 1.6 tells no needs and no SoC at the plug-in, so the gateway uses the day's and counts it."""
    config = small_config(tmp_path, eva_sizes=EVA_SIZES)
    checkpoint = scale_free_checkpoint(tmp_path / "scale_free.pt")  # actions that discharge on the day's EVs
    days = {}
    for version in ("ocpp1.6", "ocpp2.0.1"):
        args = bringup_args(config, tmp_path / version, SEED, policy="checkpoint", checkpoint=checkpoint)
        args.ocpp_version = version
        with ocpp_graph(args) as processes:
            assert wait_for_dso(processes, 240) == 0
        days[version] = (*day_results(tmp_path / version, N_EVA), gateway_counters(tmp_path / version))
    (dso, evas, counters), (dso_201, evas_201, counters_201) = days["ocpp1.6"], days["ocpp2.0.1"]
    assert "stations (ocpp1.6)" in (tmp_path / "ocpp1.6" / "ocpp_station_sim.log").read_text()
    for ours in (counters, counters_201):
        assert ours["profiles_sent"] == ours["profiles_accepted"] > 0 and ours["setpoints_clipped_to_charging"] == 0
    assert all(np.all(eva["power_kw"] >= 0.0) for eva in evas)  # no discharge ever committed, so none clipped
    assert all(np.isfinite(dso[index]) for index in ("load_variance_kw2", "F1", "F2", "F3", "total_cost"))
    assert_same_day(dso, evas, dso_201, evas_201)
    # 1.6: every departure is the day's, every plug-in energy the model's (StartTransaction has no SoC)
    assert counters["departure_from_day"] == counters["transactions_ended"] > 0 and counters_201["departure_from_day"] == 0
    assert counters["soc_from_model"] == counters["transactions_started"] > 0 and counters_201["soc_from_model"] == 0
