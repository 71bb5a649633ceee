"""The DSO's wall clock: slot k opens no sooner than slot 0's opening + k dt / time_scale, and the
day it computes is the lockstep day (the clock changes when slots open, never what they hold)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from graph_harness import bringup_args, day_results, running_graph, small_config, wait_for_dso, write_params  # noqa: E402

SEED = 3
TIME_SCALE = 7200.0  # an hourly slot in 0.5 s


def run_day(tmp_path, name: str, params: dict) -> dict:
    config = small_config(tmp_path, eva_sizes=(3, 3))
    params_file = write_params(tmp_path, f"{name}.yaml", params)
    args = bringup_args(config, tmp_path / name, SEED, batched=True, params_files=(params_file,))
    with running_graph(args) as processes:
        assert wait_for_dso(processes, 240) == 0
    return day_results(tmp_path / name, n_eva=2)[0]


def test_wall_clock_opens_slots_on_schedule_and_computes_the_lockstep_day(tmp_path):
    lockstep = run_day(tmp_path, "lockstep", {"clock": "lockstep"})
    wall = run_day(tmp_path, "wall", {"clock": "wall", "time_scale": TIME_SCALE})
    slot_s = 3600.0 / TIME_SCALE
    opened = np.array(wall["slot_opened_after_s"])
    assert opened.size == 20
    assert np.all(opened >= np.arange(20) * slot_s - 1e-3)  # never before its time
    assert lockstep["slot_waited_for_clock_s"] == [0.0] * 20  # lockstep: as soon as the graph answers
    assert max(wall["slot_waited_for_clock_s"]) > 0.0  # the graph answers faster than the clock
    np.testing.assert_allclose(wall["eva_power_kw"], lockstep["eva_power_kw"], rtol=0, atol=1e-9)
    assert wall["total_cost"] == pytest.approx(lockstep["total_cost"], abs=1e-9)
    assert wall["timed_out_slots"] == [] == lockstep["timed_out_slots"]
