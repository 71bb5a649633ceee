"""Held-out evaluation of trained checkpoints: one-day indices on days the training never saw.

A checkpoint is judged on 100 held-out days and on the default day (seed 0). Day d is
sample_scenario(config, seed=d) for d = first_seed .. first_seed + n - 1; training days are drawn
from seeds >= day_seed_offset (rl/config.py), so any seed below it is held out. Every day starts
from the paper's initial aging state (w = 50), so each day's figures are the one-day columns of
Tables I and II: DSO cost = charging F2 (eq. 3) + degradation F3 (eq. 4) + load fluctuation
alpha sigma^2 (eqs. 2, 12). Schedules go through v2g_ros.core.evaluation (the physics, constraint
checks and prices of `v2g evaluate`); learned policies run online through the env's safety layer and
allocator (rl.strategies.learned_strategy).

Run: python -m v2g_ros.rl.heldout --policy MHVCS=checkpoints/macpo_default.pt
         --policy BL5=checkpoints/ppo_bl5_default.pt --baselines OPT,BL2 --days 100 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from v2g_ros.rl.config import TrainConfig

REFERENCE_STRATEGY = "OPT"


@dataclass
class HeldoutResult:
    """One strategy's per-day indices over the held-out seeds."""

    seeds: np.ndarray  # (n,)
    dso_cost: np.ndarray  # (n,) charging + degradation + load fluctuation
    charging_cost: np.ndarray
    degradation_cost: np.ndarray
    load_variance_kw2: np.ndarray
    violations: np.ndarray  # (n,) constraint violations after the safety layer (evaluation's count)
    departures_short: np.ndarray  # (n,) EVs leaving below their (reachable) departure target

    def summary(self, reference: "HeldoutResult | None" = None) -> dict[str, float]:
        out = {
            "days": int(self.seeds.size), "dso_cost_mean": float(self.dso_cost.mean()),
            "load_variance_kw2_mean": float(self.load_variance_kw2.mean()),
            "charging_cost_mean": float(self.charging_cost.mean()),
            "degradation_cost_mean": float(self.degradation_cost.mean()),
            "violations_total": int(self.violations.sum()), "departures_short_total": int(self.departures_short.sum()),
        }
        if self.seeds[0] == 0:
            out.update(default_day_dso_cost=float(self.dso_cost[0]),
                       default_day_load_variance_kw2=float(self.load_variance_kw2[0]))
        if reference is not None:
            if not np.array_equal(reference.seeds, self.seeds):
                raise ValueError("the reference strategy was evaluated on other seeds")
            out["dso_cost_gap_to_reference_pct"] = float(100.0 * (self.dso_cost.mean() / reference.dso_cost.mean() - 1.0))
        return out


def heldout_seeds(n_days: int, first_seed: int = 0, day_seed_offset: int = TrainConfig.day_seed_offset) -> np.ndarray:
    """The evaluation seeds; refuses any seed a training run could have used (>= day_seed_offset)."""
    if n_days < 1:
        raise ValueError(f"n_days = {n_days}: must be at least 1")
    seeds = np.arange(first_seed, first_seed + n_days)
    if first_seed < 0 or seeds[-1] >= day_seed_offset:
        raise ValueError(f"held-out seeds {first_seed}..{seeds[-1]} must lie in [0, {day_seed_offset}) "
                         "(training days use seeds >= day_seed_offset)")
    return seeds


def evaluate_heldout(config, strategies: dict[str, Callable], seeds: np.ndarray, battery_params,
                     sample_scenario: Callable) -> dict[str, HeldoutResult]:
    """Every strategy on every seed's day, each day from the initial aging state."""
    from v2g_ros.core.evaluation import evaluate_day, initial_aging

    rows: dict[str, list] = {name: [] for name in strategies}
    for seed in seeds:
        scenario = sample_scenario(config, seed=int(seed))
        state, soh = initial_aging(scenario.fleet.n_ev, battery_params)  # evaluate_day leaves both unchanged
        for name, strategy in strategies.items():
            indices, _ = evaluate_day(scenario, name, strategy(scenario), state, soh, battery_params)
            rows[name].append((indices.dso_cost, indices.charging_cost, indices.degradation_cost,
                               indices.load_variance_kw2, indices.total_violations,
                               indices.violations["departure_short"]))
    results = {}
    for name, values in rows.items():
        columns = np.array(values, dtype=float).T
        results[name] = HeldoutResult(np.asarray(seeds), *columns[:4], columns[4].astype(int), columns[5].astype(int))
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", action="append", default=[], metavar="NAME=PATH",
                        help="a checkpoint to evaluate under a name (repeatable)")
    parser.add_argument("--baselines", default=REFERENCE_STRATEGY, help="comma-separated BL1..BL4/OPT (default OPT)")
    parser.add_argument("--days", type=int, default=100, help="held-out days (default 100)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed (default 0, the default day)")
    parser.add_argument("--config", default=None, help="scenario YAML (default scenario)")
    parser.add_argument("--json", default=None, help="write the summaries here")


def run(args: argparse.Namespace) -> int:
    from v2g_ros.core import battery
    from v2g_ros.core.config import load_config
    from v2g_ros.core.evaluation import baseline_strategy
    from v2g_ros.rl.strategies import learned_strategy
    from v2g_ros.core.scenario import sample_scenario

    config = load_config(args.config)
    params = battery.BatteryParams.from_dict(dict(config.battery), source=f"{config.path}: battery")
    strategies: dict[str, Callable] = {}
    for name in filter(None, args.baselines.split(",")):
        strategies[name] = baseline_strategy(name, params)
    for item in args.policy:
        name, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            print(f"heldout: --policy {item!r}: expected NAME=PATH of an existing checkpoint", file=sys.stderr)
            return 2
        strategies[name] = learned_strategy(path, config)
    results = evaluate_heldout(config, strategies, heldout_seeds(args.days, args.first_seed), params, sample_scenario)
    reference = results.get(REFERENCE_STRATEGY)
    summaries = {name: result.summary(reference) for name, result in results.items()}
    for name, summary in summaries.items():
        print(name, json.dumps(summary))
    if args.json:
        Path(args.json).write_text(json.dumps(summaries, indent=2))
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m v2g_ros.rl.heldout", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
