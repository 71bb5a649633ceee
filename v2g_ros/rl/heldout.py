"""Held-out evaluation: strategies on days no training ever used, and the share of the gap each closes.

The days: `--days N` days of the day distribution's held-out split (core/day_distribution.py:
its own seed stream and the profile types, months, tariff shapes and fleet mixes that training
never draws; docs/days.md), labelled heldout-<seed>, plus the paper's day (day_distribution.paper_day,
labelled "paper"). `--source scenario` instead takes the configured scenario's days with sessions of
seeds first_seed.. (seeds below the training offset, so never training days); `--source user` the
test (or validation) split by date of the user's own multi-day data (--sessions, --profiles;
core/user_days.py), labelled by date, which training on `days: user` never sees.

Every day starts from the paper's initial aging state (w = 50) and every schedule is measured by
core.evaluation.evaluate_day (the physics, constraint checks and prices of `v2g evaluate`); learned
policies and MPC run online through the env's safety layer and allocator.

Per day and strategy: the DSO cost J of Table II (charging F2 + degradation F3 + load fluctuation
alpha sigma^2, the J of `v2g evaluate`'s gap table), F1 + F2 + F3 with psi f1 included
(DayIndices.objective_total), violations after the safety layer and EVs leaving short of their
target; with `zero` and `OPT` among the strategies also G = (J_zero - J_X) / (J_zero - J_OPT)
(core.evaluation.gap_closed: 1 = optimal, 0 = no better than doing nothing, < 0 = worse) and J_X / J_OPT.

Run: v2g heldout (or python -m v2g_ros.rl.heldout) --policy MHVCS=checkpoints/macpo_default.pt
         --policy BL5=checkpoints/ppo_bl5_default.pt --strategies zero,OPT,MPC --days 100
         --json heldout.json --figure heldout_gap.png [--workers 2] [--reuse earlier.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from v2g_ros.rl.config import TrainConfig

ZERO, OPTIMUM = "zero", "OPT"
PAPER_DAY_LABEL = "paper"
ROW_KEYS = ("objective", "dso_cost", "charging_cost", "degradation_cost", "load_fluctuation_cost",
            "load_variance_kw2", "violations", "departures_short", "ev_energy_delivered_kwh")


@dataclass(frozen=True)
class DayRow:
    """One strategy's indices on one day."""

    objective: float  # F1 + F2 + F3 (F1 with psi f1)
    dso_cost: float  # J: charging + degradation + load fluctuation (Table II)
    charging_cost: float
    degradation_cost: float
    load_fluctuation_cost: float
    load_variance_kw2: float
    violations: int  # constraint violations after the safety layer (evaluate_day's count)
    departures_short: int  # EVs leaving below their (reachable) departure target
    ev_energy_delivered_kwh: float


def heldout_seeds(n_days: int, first_seed: int = 0, day_seed_offset: int = TrainConfig.day_seed_offset) -> np.ndarray:
    """Seeds of the configured scenario's held-out days; refuses any seed a training run could use (>= day_seed_offset)."""
    if n_days < 1:
        raise ValueError(f"n_days = {n_days}: must be at least 1")
    seeds = np.arange(first_seed, first_seed + n_days)
    if first_seed < 0 or seeds[-1] >= day_seed_offset:
        raise ValueError(f"held-out seeds {first_seed}..{seeds[-1]} must lie in [0, {day_seed_offset}) "
                         "(training days use seeds >= day_seed_offset)")
    return seeds


def distribution_days(config, distribution, n_days: int, first_seed: int = 0, paper_day: bool = True) -> list[tuple[str, object]]:
    """(label, Scenario) of n_days held-out days of the distribution, after the paper's day when asked."""
    from v2g_ros.core import day_distribution

    days = [(PAPER_DAY_LABEL, day_distribution.paper_day(config))] if paper_day else []
    for seed in range(first_seed, first_seed + n_days):
        days.append((f"heldout-{seed}", day_distribution.sample_day(config, distribution, seed, split="heldout")))
    return days


def scenario_days(config, seeds: np.ndarray) -> list[tuple[str, object]]:
    """(label, Scenario) of the configured scenario's days with the sessions of `seeds`."""
    from v2g_ros.core.scenario import sample_scenario

    return [(f"seed-{int(seed)}", sample_scenario(config, seed=int(seed))) for seed in seeds]


def evaluate_one_day(scenario, strategies: dict[str, Callable], battery_params) -> dict[str, DayRow]:
    """Every strategy on one day, each from the initial aging state; a strategy whose solver fails on
    the day gets a row of NaN (counted as failed_days in the summary)."""
    from v2g_ros.core.baselines import StrategyError
    from v2g_ros.core.evaluation import evaluate_day, initial_aging

    rows = {}
    for name, strategy in strategies.items():
        state, soh = initial_aging(scenario.fleet.n_ev, battery_params)
        try:
            day = strategy(scenario)
        except StrategyError as error:
            print(f"heldout: {name} on day seed {scenario.seed}: {error}", file=sys.stderr)
            rows[name] = DayRow(*([float("nan")] * 6), 0, 0, float("nan"))
            continue
        indices, _ = evaluate_day(scenario, name, day, state, soh, battery_params)
        rows[name] = DayRow(indices.objective_total, indices.dso_cost, indices.charging_cost, indices.degradation_cost,
                            indices.load_fluctuation_cost, indices.load_variance_kw2, indices.total_violations,
                            int(indices.violations["departure_short"]), indices.ev_energy_delivered_kwh)
    return rows


_WORKER: dict = {}


def _install(strategies, battery_params) -> None:
    _WORKER.update(strategies=strategies, battery_params=battery_params)


def _evaluate_in_worker(scenario) -> dict[str, DayRow]:
    return evaluate_one_day(scenario, _WORKER["strategies"], _WORKER["battery_params"])


def evaluate_days(days: list[tuple[str, object]], strategies: dict[str, Callable], battery_params,
                  workers: int = 1) -> dict[str, dict[str, DayRow]]:
    """{label: {strategy: DayRow}} over the days, in a pool of `workers` processes (the same numbers for any count)."""
    if not strategies:
        return {label: {} for label, _ in days}
    scenarios = [scenario for _, scenario in days]
    if workers <= 1:
        rows = [evaluate_one_day(s, strategies, battery_params) for s in scenarios]
    else:
        import multiprocessing

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_install,
                                 initargs=(strategies, battery_params)) as pool:
            rows = list(pool.map(_evaluate_in_worker, scenarios))
    return {label: row for (label, _), row in zip(days, rows)}


def per_day_table(results: dict[str, dict[str, DayRow]]) -> dict[str, dict[str, dict[str, float]]]:
    """{strategy: {label: {index: value}}} with G and J / J_OPT added where zero and OPT were evaluated."""
    from v2g_ros.core.evaluation import gap_closed

    table: dict[str, dict[str, dict[str, float]]] = {}
    for label, by_strategy in results.items():
        zero, optimum = by_strategy.get(ZERO), by_strategy.get(OPTIMUM)
        for name, row in by_strategy.items():
            values = asdict(row)
            if zero is not None and optimum is not None:
                values["gap_closed"] = gap_closed(zero.dso_cost, row.dso_cost, optimum.dso_cost)
                values["ratio_to_opt"] = row.dso_cost / optimum.dso_cost if optimum.dso_cost != 0 else float("nan")
            table.setdefault(name, {})[label] = values
    return table


def summarize(per_day: dict[str, dict[str, float]], exclude: tuple[str, ...] = (PAPER_DAY_LABEL,)) -> dict[str, float]:
    """One strategy's summary over its held-out days (the paper's day reported on its own)."""
    labels = [label for label in per_day if label not in exclude]
    column = ({key: np.array([per_day[label][key] for label in labels], dtype=float) for key in per_day[labels[0]]}
              if labels else {})
    out: dict[str, float] = {"days": len(labels)}
    if labels:
        out["failed_days"] = int(np.isnan(column["dso_cost"]).sum())
        out.update(objective_mean=float(np.nanmean(column["objective"])), dso_cost_mean=float(np.nanmean(column["dso_cost"])),
                   load_variance_kw2_mean=float(np.nanmean(column["load_variance_kw2"])),
                   violations_total=int(column["violations"].sum()),
                   departures_short_total=int(column["departures_short"].sum()))
        if "gap_closed" in column:
            gap = column["gap_closed"]
            finite = gap[np.isfinite(gap)]
            out.update(gap_days=int(finite.size), gap_undefined_days=int(gap.size - finite.size))
            if finite.size:
                out.update(gap_median=float(np.median(finite)), gap_p5=float(np.percentile(finite, 5)),
                           gap_min=float(finite.min()), gap_mean=float(finite.mean()),
                           days_worse_than_zero=int((finite < 0).sum()),
                           ratio_to_opt_median=float(np.nanmedian(column["ratio_to_opt"])))
    if PAPER_DAY_LABEL in per_day:
        paper = per_day[PAPER_DAY_LABEL]
        out.update(paper_day_objective=paper["objective"], paper_day_dso_cost=paper["dso_cost"])
        if "gap_closed" in paper:
            out.update(paper_day_gap_closed=paper["gap_closed"], paper_day_ratio_to_opt=paper["ratio_to_opt"])
    return out


def plot_gap(table: dict[str, dict[str, dict[str, float]]], path: Path, strategies: list[str]) -> None:
    """G per held-out day for each strategy, days ordered by the first strategy's G."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [label for label in table[strategies[0]] if label != PAPER_DAY_LABEL]
    order = sorted(labels, key=lambda label: table[strategies[0]][label]["gap_closed"])
    fig, ax = plt.subplots(figsize=(9, 4))
    for name in strategies:
        ax.plot(range(len(order)), [table[name][label]["gap_closed"] for label in order], ".", label=name)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.axhline(0.0, color="r", lw=0.8)
    ax.set_xlabel(f"held-out day (ordered by {strategies[0]}'s G)")
    ax.set_ylabel("G = (J_zero - J) / (J_zero - J_OPT)")
    ax.set_title("Share of the gap between doing nothing and the optimum closed, per held-out day")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", action="append", default=[], metavar="NAME=PATH",
                        help="a checkpoint to evaluate under a name (repeatable)")
    parser.add_argument("--strategies", default="zero,OPT",
                        help="comma-separated strategies of `v2g evaluate` (zero, BL1-BL4, OPT, MPC, FLAT, "
                             "FLAT_DEADLINE; default zero,OPT)")
    parser.add_argument("--source", choices=("distribution", "scenario", "user"), default="distribution",
                        help="held-out days of the day distribution (default), the scenario's sessions or the user's data")
    parser.add_argument("--sessions", default=None, help="--source user: sessions CSV spanning many days")
    parser.add_argument("--profiles", default=None, help="--source user: profiles time series")
    parser.add_argument("--split", choices=("test", "validation"), default="test", help="--source user: which split")
    parser.add_argument("--days", type=int, default=100, help="held-out days (default 100)")
    parser.add_argument("--first-seed", type=int, default=0, help="first held-out seed (default 0)")
    parser.add_argument("--no-paper-day", action="store_true", help="leave out the paper's day (distribution source)")
    parser.add_argument("--config", default=None, help="scenario YAML (default scenario)")
    parser.add_argument("--days-config", default=None, help="day distribution YAML (default config/days_default.yaml)")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--reuse", default=None,
                        help="a --json of an earlier run: its rows of the same days and strategies are kept")
    parser.add_argument("--json", default=None, help="write per-day rows and summaries here")
    parser.add_argument("--figure", default=None, help="write the per-day G figure here (PNG)")


def run(args: argparse.Namespace) -> int:
    from v2g_ros.core.config import load_config
    from v2g_ros.core.strategies import strategy_by_name
    from v2g_ros.rl.strategies import learned_strategy

    config = load_config(args.config)
    params = config.battery_params
    if args.source == "distribution":
        from v2g_ros.core.day_distribution import load_day_distribution

        days = distribution_days(config, load_day_distribution(args.days_config), args.days, args.first_seed,
                                 paper_day=not args.no_paper_day)
    elif args.source == "user":
        from v2g_ros.core.config import ConfigError
        from v2g_ros.core.user_days import user_split

        if not (args.sessions and args.profiles):
            print("heldout: --source user needs --sessions CSV and --profiles CSV", file=sys.stderr)
            return 2
        try:
            days = [(str(date), scenario) for date, scenario in user_split(args.sessions, args.profiles, config, args.split)]
        except (ConfigError, ValueError) as error:
            print(f"heldout: {error}", file=sys.stderr)
            return 2
    else:
        days = scenario_days(config, heldout_seeds(args.days, args.first_seed))
    strategies: dict[str, Callable] = {}
    for name in filter(None, args.strategies.split(",")):
        try:
            strategies[name] = strategy_by_name(name, config, params)
        except KeyError as error:
            print(f"heldout: --strategies: {error.args[0]}", file=sys.stderr)
            return 2
    for item in args.policy:
        name, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            print(f"heldout: --policy {item!r}: expected NAME=PATH of an existing checkpoint", file=sys.stderr)
            return 2
        strategies[name] = learned_strategy(path, config)
    reused: dict[str, dict[str, dict]] = json.loads(Path(args.reuse).read_text())["per_day"] if args.reuse else {}
    labels = [label for label, _ in days]
    kept = {name for name in strategies if name in reused and all(label in reused[name] for label in labels)}
    results = evaluate_days(days, {n: s for n, s in strategies.items() if n not in kept}, params, args.workers)
    for name in kept:
        for label in labels:
            results[label][name] = DayRow(**{key: reused[name][label][key] for key in ROW_KEYS})
    table = per_day_table(results)
    summaries = {name: summarize(table[name]) for name in strategies}
    for name, summary in summaries.items():
        print(name, json.dumps(summary))
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summaries, "per_day": table,
                                               "days": {label: dict(s.profiles.source) for label, s in days}},
                                              indent=1, default=str))
    if args.figure:
        online = [n for n in strategies if n in ("MPC", "FLAT", "FLAT_DEADLINE")]
        learned = [item.partition("=")[0] for item in args.policy] + online
        if learned and ZERO in strategies and OPTIMUM in strategies:
            plot_gap(table, Path(args.figure), learned)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m v2g_ros.rl.heldout", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
