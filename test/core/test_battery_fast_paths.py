"""Fast paths of battery.py against the general ones, bit for bit: the SOP from a precomputed cell count
and an SOC already clipped to [0, 1]; and the energy step equal to its plain formula for every slot
length (a shortcut for one-hour slots must not change a bit)."""

import numpy as np
import pytest

from v2g_ros.core.battery import BatteryParams, apply_power_kwh, pack_cells, sop_limits_kw, sop_limits_of_pack_kw

PARAMS = BatteryParams()


@pytest.mark.parametrize("horizon_h", [1.0, 0.5, 2.0])
def test_sop_of_a_pack_with_a_clipped_soc_equals_sop_limits_kw(horizon_h):
    rng = np.random.default_rng(7)
    soc = np.concatenate([rng.uniform(0.0, 1.0, 500), [0.0, -0.0, 1.0, 0.0033, 0.2972, 0.9833]])
    capacity = rng.choice([24.0, 40.0, 60.0], soc.shape)
    soc_min, soc_max = np.full(soc.shape, 0.2), 0.9
    expected = sop_limits_kw(soc, capacity, PARAMS, horizon_h, soc_min, soc_max)
    for clipped in (False, True):
        got = sop_limits_of_pack_kw(soc, pack_cells(capacity, PARAMS), PARAMS, horizon_h, soc_min, soc_max,
                                    soc_in_unit_interval=clipped)
        for mine, reference in zip(got, expected):
            assert mine.tobytes() == reference.tobytes()


def test_sop_outside_the_table_keeps_the_end_voltage():
    charge, discharge = sop_limits_kw(np.array([1.5, np.inf]), np.array([24.0, 24.0]), PARAMS, 1.0, 0.2, 0.9)
    assert np.all(np.isfinite(charge)) and np.all(np.isfinite(discharge))


@pytest.mark.parametrize("dt_h", [1.0, 0.25])
def test_energy_step_equals_the_plain_formula_bit_for_bit(dt_h):
    rng = np.random.default_rng(9)
    energy = rng.uniform(4.0, 22.0, (4, 50))
    power = rng.normal(0.0, 5.0, energy.shape)
    power[0, :5] = [0.0, -0.0, np.inf, -np.inf, np.nan]
    plain = energy + np.where(power > 0, 0.95 * power * dt_h, power * dt_h / 0.9)
    got = apply_power_kwh(energy, power, dt_h, 0.95, 0.9)
    assert got.tobytes() == plain.tobytes()
