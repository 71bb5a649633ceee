"""Day distribution: sampling speed and what the drawn days hold.

- warm-up: the first sample_days call of a fresh process (imports, demandlib's BDEW years, the
  year-long PV and wind arrays), measured in a child process;
- per day: sample_days(config, distribution, seed, 5) as training resets it, best of 3 rounds of
  40 calls, divided by the 200 days;
- per split over 200 days (40 calls x 5 days): the share of days on which uncontrolled charging
  (BL1) overloads the transformer, the share of EV sessions whose target is unreachable at full
  power (BL1's departure energy below the target), the share of days with a negative price and the
  share of days whose PV and wind were scaled down to keep the net load above the tie-line floor
  and the share of days drawn again because the EVs' needs did not fit the transformer;
- history: the shipped MHVCS checkpoint's DSO cost (charging + degradation + load fluctuation) on
  days whose 24 history slots are replaced by profiles.derived_history_kw of the day (what a
  profiles CSV without history rows gets), relative to the day's true history: the paper's day and
  10 training days of the distribution.

Run: .venv/bin/python bench/bench_days.py (through scripts/env).
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the repo, when v2g_ros is not installed
from v2g_ros.core.baselines.uncontrolled import simulate_full_power_charging  # noqa: E402
from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.core.day_distribution import SPLITS, load_day_distribution, paper_day, sample_days  # noqa: E402
from v2g_ros.core.evaluation import evaluate_day, initial_aging  # noqa: E402
from v2g_ros.rl.strategies import learned_strategy  # noqa: E402
from v2g_ros.core.profiles import derived_history_kw  # noqa: E402

COMMAND = ".venv/bin/python bench/bench_days.py"
# The paper-day checkpoint (paper observation: the 24 raw history loads) and the distribution's
# (scale-free observation: the history enters as the window's mean and spread only).
CHECKPOINTS = {"macpo_default.pt": REPO / "checkpoints" / "macpo_default.pt",
               "macpo_days.pt": REPO / "checkpoints" / "macpo_days.pt"}
CALLS, DAYS_PER_CALL = 40, 5
WARM_UP = ("import time; start = time.perf_counter(); "
           "from v2g_ros.core.config import load_config; "
           "from v2g_ros.core.day_distribution import load_day_distribution, sample_days; "
           "sample_days(load_config(), load_day_distribution(), 0, 5); print(time.perf_counter() - start)")


def _day_shares(config, distribution, split: str) -> dict[str, float]:
    overloaded, unreachable, negative, capped, redrawn = [], [], [], [], []
    for seed in range(CALLS):
        for day in sample_days(config, distribution, seed, DAYS_PER_CALL, split):
            power, energy = simulate_full_power_charging(day, config.battery_params)
            fleet = day.fleet
            overloaded.append((day.profiles.net_exogenous_kw() + power.sum(axis=0)).max() > day.grid.transformer_limit_kw)
            departure_kwh = energy[np.arange(fleet.n_ev), fleet.departure_slot]
            unreachable.extend(departure_kwh < fleet.soc_departure_target * fleet.capacity_kwh - 1e-6)
            negative.append(bool(np.any(day.profiles.tariff_per_kwh < 0)))
            capped.append(day.profiles.source["renewable_scale"] < 1.0)
            redrawn.append(day.profiles.source["redraws"] > 0)
    return {"overload": float(np.mean(overloaded)), "unreachable": float(np.mean(unreachable)),
            "negative": float(np.mean(negative)), "capped": float(np.mean(capped)), "redrawn": float(np.mean(redrawn))}


def _history_change(config, strategy, day) -> float:
    """Relative change of the strategy's DSO cost when the day's history is derived from the day."""
    def cost(scenario):
        state, soh = initial_aging(scenario.fleet.n_ev, config.battery_params)
        indices, _ = evaluate_day(scenario, "MHVCS", strategy(scenario), state, soh, config.battery_params)
        return indices.dso_cost

    derived = replace(day, profiles=replace(day.profiles,
                                            history_grid_load_kw=derived_history_kw(day.time, day.profiles.net_exogenous_kw())))
    true_cost = cost(day)
    return (cost(derived) - true_cost) / abs(true_cost)


def run() -> list[dict]:
    warm_up_s = float(subprocess.run([sys.executable, "-c", WARM_UP], cwd=REPO, check=True, capture_output=True,
                                     text=True).stdout.split()[-1])
    config, distribution = load_config(), load_day_distribution()
    sample_days(config, distribution, 0, DAYS_PER_CALL)
    best_s = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for seed in range(CALLS):
            sample_days(config, distribution, seed, DAYS_PER_CALL)
        best_s = min(best_s, time.perf_counter() - start)
    rows = [
        {"benchmark": "days", "figure": "first sample_days call of a process (imports, BDEW years, year-long PV/wind)",
         "value": warm_up_s, "unit": "s", "command": COMMAND},
        {"benchmark": "days", "figure": "sample_days(..., 5) after the warm-up, per day",
         "value": best_s / (CALLS * DAYS_PER_CALL) * 1e3, "unit": "ms", "command": COMMAND},
    ]
    for name, path in CHECKPOINTS.items():
        strategy = learned_strategy(path, config)
        distribution_changes = [_history_change(config, strategy, day) for seed in range(5)
                                for day in sample_days(config, distribution, seed, 2)]
        rows += [
            {"benchmark": "days", "figure": f"MHVCS ({name}) DSO cost change with derived history: the paper's day",
             "value": 100 * _history_change(config, strategy, paper_day(config)), "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"... ({name}) 10 training days: median |change|",
             "value": 100 * float(np.median(np.abs(distribution_changes))), "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"... ({name}) 10 training days: largest |change|",
             "value": 100 * float(np.max(np.abs(distribution_changes))), "unit": "%", "command": COMMAND},
        ]
    for split in SPLITS:
        shares = _day_shares(config, distribution, split)
        rows += [
            {"benchmark": "days",
             "figure": f"{split}: days on which BL1 overloads the transformer ({CALLS * DAYS_PER_CALL} days)",
             "value": 100 * shares["overload"], "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"{split}: sessions with a target unreachable at full power",
             "value": 100 * shares["unreachable"], "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"{split}: days with a negative price",
             "value": 100 * shares["negative"], "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"{split}: days with PV and wind scaled down to the net-load floor",
             "value": 100 * shares["capped"], "unit": "%", "command": COMMAND},
            {"benchmark": "days", "figure": f"{split}: days redrawn because the EVs' needs did not fit the transformer",
             "value": 100 * shares["redrawn"], "unit": "%", "command": COMMAND},
        ]
    return rows


if __name__ == "__main__":
    for row in run():
        print(f"{row['figure']}: {row['value']:.4g} {row['unit']}")
