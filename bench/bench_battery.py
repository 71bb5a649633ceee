"""Battery SOX and profile-building speed: SOP + SOC updates for 10,000 EVs, daily ageing, the env-sized
SOP and end-of-day ageing (5 days x 509 EVs, what every training step / episode calls), one day's profiles."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo, when v2g_ros is not installed
from v2g_ros.core.battery import (  # noqa: E402
    BatteryParams,
    age_over_trajectory,
    apply_power_kwh,
    initial_aging_state,
    sop_limits_kw,
)
from v2g_ros.core.profiles import ProfileSpec, build_profiles  # noqa: E402
from v2g_ros.core.time_axis import TimeAxis  # noqa: E402

COMMAND = ".venv/bin/python bench/bench_battery.py"
N_EV = 10_000


def _best_seconds(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def run() -> list[dict]:
    params = BatteryParams()
    rng = np.random.default_rng(0)
    capacity_kwh = np.full(N_EV, 24.0)
    energy_kwh = rng.uniform(0.2, 0.9, N_EV) * capacity_kwh
    power_kw = rng.uniform(-6.0, 6.0, N_EV)

    def sox_step():
        charge_kw, discharge_kw = sop_limits_kw(energy_kwh / capacity_kwh, capacity_kwh, params, 1.0, 0.2, 0.9)
        apply_power_kwh(energy_kwh, np.clip(power_kw, -discharge_kw, charge_kw), 1.0, 0.95, 0.95)

    step_s = _best_seconds(sox_step, 20)
    day = np.clip(0.5 + np.cumsum(rng.uniform(-0.1, 0.15, (N_EV, 21)), axis=1), 0.2, 0.9)
    state = initial_aging_state(N_EV, params)
    ageing_s = _best_seconds(lambda: age_over_trajectory(day, state, params), 3)
    # Env-sized: B = 5 days x 509 EVs, SOC with NaN outside each EV's plugged window (as the env hands it).
    env_rows, env_points = 5 * 509, 21
    env_day = np.clip(0.5 + np.cumsum(rng.choice([-0.25, 0.0, 0.25, 0.2, -0.1], (env_rows, env_points)), axis=1), 0.2, 0.9)
    arrival, departure = rng.integers(0, 10, env_rows), rng.integers(10, env_points + 1, env_rows)
    slot = np.arange(env_points)
    env_day[(slot < arrival[:, None]) | (slot > departure[:, None])] = np.nan
    env_state = initial_aging_state(env_rows, params)
    env_ageing_s = _best_seconds(lambda: age_over_trajectory(env_day, env_state, params), 20)
    env_soc, env_capacity = rng.uniform(0.2, 0.9, (5, 509)), np.full((5, 509), 24.0)
    env_soc_min, env_soc_max = np.full((5, 509), 0.2), np.full((5, 509), 0.9)
    env_sop_s = _best_seconds(lambda: sop_limits_kw(env_soc, env_capacity, params, 1.0, env_soc_min, env_soc_max), 200)
    spec, axis = ProfileSpec(), TimeAxis()
    build_profiles(axis, spec)  # first call reads the TRY file and builds the BDEW year (cached)
    profiles_s = _best_seconds(lambda: build_profiles(axis, spec), 3)
    return [
        {"benchmark": "battery", "figure": f"SOP + SOC updates per second ({N_EV} EVs, one slot)",
         "value": N_EV / step_s, "unit": "EV updates/s", "command": COMMAND},
        {"benchmark": "battery", "figure": f"daily ageing (rainflow + Saxena) of {N_EV} EVs, 21 points each",
         "value": ageing_s, "unit": "s", "command": COMMAND},
        {"benchmark": "battery",
         "figure": "end-of-day ageing at env size (5 x 509 EVs, 21 points, NaN outside the plugged window)",
         "value": env_ageing_s * 1e3, "unit": "ms", "command": COMMAND},
        {"benchmark": "battery", "figure": "sop_limits_kw at env size (5 x 509 EVs), one call",
         "value": env_sop_s * 1e6, "unit": "us", "command": COMMAND},
        {"benchmark": "profiles", "figure": "build_profiles for one day (cached TRY and BDEW year)",
         "value": profiles_s, "unit": "s", "command": COMMAND},
    ]


if __name__ == "__main__":
    for row in run():
        print(f"{row['figure']}: {row['value']:.4g} {row['unit']}")
