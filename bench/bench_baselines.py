"""Benchmark of the offline strategies: time per day for BL1-BL4 and OPT, and the one-year evaluation.

    .venv/bin/python bench/bench_baselines.py            # 509 and 5,000 EVs, year extrapolated from 16 days
    .venv/bin/python bench/bench_baselines.py --year     # time the full 365-day evaluation instead

Per strategy and fleet size: the first day (cvxpy compiles the DPP problem once per fleet size) and
the mean of the next days (parameters re-set, re-solved). At 5,000 EVs the transformer rating is
scaled by 1.5 x 5000 / 509 so the day stays feasible; the profiles are the default day's.
The one-year loop of the offline strategies runs as `v2g evaluate` does, its days planned by the
default number of worker processes (evaluation.default_workers); without --year it times two blocks
of days (evaluation.SOLVER_BLOCK_DAYS each, one per worker on 2 cores) and extrapolates to 365.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from v2g_ros.core import battery  # noqa: E402
from v2g_ros.core.baselines import BASELINE_SCHEDULES, StrategyError  # noqa: E402
from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.core.evaluation import SOLVER_BLOCK_DAYS, baseline_strategy, default_workers, evaluate_year  # noqa: E402
from v2g_ros.core.scenario import sample_scenario  # noqa: E402

COMMAND = ".venv/bin/python bench/bench_baselines.py"


def scaled_config(config, n_ev: int):
    """The default config with n_ev EVs over the same number of EVAs and a proportionally larger transformer."""
    if n_ev == config.fleet.n_ev:
        return config
    n_eva = config.fleet.n_eva
    sizes = tuple(n_ev // n_eva + (1 if i < n_ev % n_eva else 0) for i in range(n_eva))
    fleet = dataclasses.replace(config.fleet, n_ev=n_ev, eva_sizes=sizes)
    # 1.5 x the proportional rating: the base load is not scaled, and "until full" EVs that can just
    # get full need full power in the same evening slots.
    grid = dataclasses.replace(config.grid, transformer_kva=1.5 * config.grid.transformer_kva * n_ev / config.fleet.n_ev)
    return dataclasses.replace(config, fleet=fleet, grid=grid)


def time_strategies(config, params, n_days: int) -> list[dict]:
    """Per strategy: the first day's time and the mean of n_days re-solves; a failed solve is a NaN row."""
    rows = []
    scenarios = [sample_scenario(config, seed=1000 + d) for d in range(n_days + 1)]
    n_ev = config.fleet.n_ev
    for name, schedule in BASELINE_SCHEDULES.items():
        label = f"baseline {name}, {n_ev} EVs"
        try:
            started = time.perf_counter()
            schedule(scenarios[0], params)
            rows.append(_emit(_row(label, "first day (incl. DPP compile)", time.perf_counter() - started, "s")))
            started = time.perf_counter()
            for scenario in scenarios[1:]:
                schedule(scenario, params)
            per_day_s = (time.perf_counter() - started) / n_days
            rows.append(_emit(_row(label, f"per day (mean of {n_days} re-solves)", per_day_s, "s")))
        except StrategyError as error:
            rows.append(_emit(_row(label, f"FAILED: {error}", float("nan"), "s")))
    return rows


def _emit(row: dict) -> dict:
    """Print a row as soon as it is measured (a long benchmark shows progress) and return it."""
    if __name__ == "__main__":
        print(f"{row['benchmark']:<55} {row['figure']:<42} {row['value']:10.2f} {row['unit']}", flush=True)
    return row


def time_year(config, params, n_days: int) -> list[dict]:
    """The year loop as `v2g evaluate` runs it (worker start-up and their DPP compiles included)."""
    strategies = {name: baseline_strategy(name, params) for name in BASELINE_SCHEDULES}
    workers = default_workers()
    started = time.perf_counter()
    evaluate_year(config, strategies, n_days, 0, params, sample_scenario, workers=workers)
    elapsed = time.perf_counter() - started
    label = f"one-year evaluation, all offline strategies, 509 EVs, {workers} worker(s)"
    if n_days == 365:
        return [_emit(_row(label, "365 days, measured", elapsed, "s"))]
    return [_emit(_row(label, f"per day (mean of {n_days} days)", elapsed / n_days, "s")),
            _emit(_row(label, f"365 days, extrapolated from {n_days} days", elapsed / n_days * 365, "s"))]


def _row(benchmark: str, figure: str, value: float, unit: str) -> dict:
    return {"benchmark": benchmark, "figure": figure, "value": float(value), "unit": unit, "command": COMMAND}


def run(full_year: bool = False, days: int = 3) -> list[dict]:
    warnings.simplefilter("ignore", UserWarning)  # unreachable-target notices are not timed output
    config = load_config()
    params = battery.BatteryParams.from_dict(dict(config.battery))
    rows = time_strategies(config, params, days)
    rows += time_year(config, params, 365 if full_year else 2 * SOLVER_BLOCK_DAYS)
    rows += time_strategies(scaled_config(config, 5000), params, 1)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--year", action="store_true", help="time the full 365-day evaluation")
    parser.add_argument("--days", type=int, default=3, help="days to average the per-day figures over")
    args = parser.parse_args()
    run(args.year, args.days)
    return 0


if __name__ == "__main__":
    sys.exit(main())
