"""An EVA without EVs (a sessions CSV that assigns none to it) completes every slot at once with
power 0, so the day does not wait out the allocator's startup timeout for EV reports that cannot come."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

SEED = 5
EMPTY_EVA = 3
EVS_PER_EVA = 6


def empty_eva_config(tmp_path):
    from graph_harness import small_config

    sessions = tmp_path / "sessions.csv"
    rows = [f"{ev},{ev // EVS_PER_EVA},18,8,0.5,0.8,24,6,6" for ev in range(3 * EVS_PER_EVA)]  # EVAs 0-2 only
    sessions.write_text("ev_id,eva,arrival,departure,soc_arrival,soc_departure,capacity_kwh,p_charge_max_kw,"
                        "p_discharge_max_kw\n" + "\n".join(rows) + "\n")
    path = small_config(tmp_path)
    raw = yaml.safe_load(path.read_text())
    raw["fleet"]["sessions_csv"] = str(sessions)
    path.write_text(yaml.safe_dump(raw))
    return path


def test_an_eva_without_evs_completes_its_slots_at_once_with_power_zero(tmp_path):
    from graph_harness import bringup_args, day_results, running_graph, write_params

    from v2g_ros.graph import launch

    log_dir = tmp_path / "logs"
    # A startup wait far beyond the day's timeout: waiting it out for the empty EVA fails the day.
    params = write_params(tmp_path, "long_startup.yaml", {"startup_timeout_s": 3600.0})
    args = bringup_args(empty_eva_config(tmp_path), log_dir, SEED, params_files=[params])
    with running_graph(args) as processes:
        error = launch.wait_for_day(processes, args.day_timeout_s)
    assert error is None, error
    dso, evas = day_results(log_dir)
    n_slots = len(dso["grid_load_kw"])
    assert dso["timed_out_slots"] == [] and dso["counters"]["missing_eva_reports"] == 0
    assert dso["eva_energy_kwh"][EMPTY_EVA] == 0.0 and dso["eva_violations"][EMPTY_EVA] == 0
    assert dso["eva_power_kw"][EMPTY_EVA] == [0.0] * n_slots
    empty = evas[EMPTY_EVA]
    assert empty["ev_ids"].size == 0 and empty["power_kw"].shape == (0, n_slots)
    np.testing.assert_array_equal(empty["eva_power_kw"], np.zeros(n_slots))
    np.testing.assert_array_equal(empty["budget_kw"], np.zeros(n_slots))
    counters = dict(zip(empty["counter_names"].tolist(), empty["counter_values"].tolist()))
    assert counters["slots_allocated"] == n_slots and counters["ev_timeouts"] == 0
    # The EVAs with EVs charged as usual (uncontrolled: every EV from arrival).
    assert all(dso["eva_energy_kwh"][g] > 0 for g in range(3))
