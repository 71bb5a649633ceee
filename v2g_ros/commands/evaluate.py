"""Compare strategies on the paper's indices: Tables I and II, extra indices, Figs. 4 and 7-10.

Runs zero (every EVA asks 0 kW), BL1-BL4 and the perfect-foresight optimum (OPT), plus MHVCS (MACPO)
and BL5 (PPO) when their policy checkpoints exist, and MPC and the FLAT rules when asked for (--strategies), over the
same sampled days (one-year SOH over --days days; the one-day
indices on the first day, seed --seed), prints the tables beside the paper's numbers, J = F1 + F2 + F3,
its ratio to OPT and the share of the gap closed G (when zero and OPT run), and writes CSV, Markdown
and PNG files into --out. Strategy names are those of `v2g simulate` (v2g_ros.core.evaluation).
The days are planned by --workers processes (default one per
usable core); the SOH chain is applied in day order afterwards, so the tables do not depend on it.

With --sessions and --profiles (the user's own multi-day data, docs/days.md) the strategies run on
the user's days instead (all of them, or one chronological split with --split), each from the
initial ageing state: per day J, its parts, G and J / J_OPT, and a summary per strategy
(user_days.csv, user_days_summary.csv / .md); no paper columns, no one-year SOH (--days and --seed
do not apply).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# The paper-day checkpoints of Tables I-II (docs/results.md); others by --mhvcs-checkpoint / --bl5-checkpoint.
LEARNED_CHECKPOINTS = {"MHVCS": "macpo_default.pt", "BL5": "ppo_bl5_default.pt"}
# MPC re-solves every slot (tens of seconds per day at 509 EVs); FLAT and FLAT_DEADLINE are reference
# rules, not columns of the paper's tables: they run on request only.
ON_REQUEST = ("MPC", "FLAT", "FLAT_DEADLINE")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="scenario YAML (default: config/scenario_default.yaml)")
    parser.add_argument("--strategies", default=None,
                        help="comma-separated subset of MHVCS,BL5 and the registry's zero,BL1,BL2,BL3,BL4,OPT,MPC,FLAT,"
                             "FLAT_DEADLINE (uncontrolled = BL1; default: all available but MPC and the FLAT rules)")
    parser.add_argument("--days", type=int, default=365, help="days of the one-year SOH loop (default 365)")
    parser.add_argument("--seed", type=int, default=None, help="seed of day 1; day d uses seed + d (default: config seed)")
    parser.add_argument("--out", default="results", help="output directory for CSV, Markdown and PNG (default results/)")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes planning the days in parallel (default: one per usable CPU core, "
                             "2 on the lab machine; 1 = no process pool). The results do not depend on it")
    parser.add_argument("--mhvcs-checkpoint", default=None,
                        help="MACPO policy file (default: checkpoints/macpo_default.pt)")
    parser.add_argument("--bl5-checkpoint", default=None, help="PPO policy file (default: checkpoints/ppo_bl5_default.pt)")
    parser.add_argument("--figure-strategy", default=None,
                        help="strategy shown in Figs. 9 and 10 (default: MHVCS if present, else OPT)")
    parser.add_argument("--sessions", default=None, help="the user's sessions CSV spanning many days (with --profiles)")
    parser.add_argument("--profiles", default=None, help="the user's profiles time series (with --sessions)")
    parser.add_argument("--split", choices=("all", "train", "validation", "test"), default="all",
                        help="with --sessions: all the user's days (default) or one chronological split")
    parser.add_argument("--figure-ev", type=int, default=None,
                        help="EV index for Fig. 10 (default: the EV that discharges most under that strategy)")


def _repo_checkpoint(name: str) -> Path:
    return Path(__file__).resolve().parents[2] / "checkpoints" / name


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console

    from v2g_ros.core import battery, report
    from v2g_ros.core.baselines import StrategyError
    from v2g_ros.core.config import ConfigError, load_config
    from v2g_ros.core.evaluation import default_workers, evaluate_year
    from v2g_ros.core.strategies import STRATEGY_ALIASES, STRATEGY_NAMES, canonical_strategy_name, strategy_by_name
    from v2g_ros.rl.strategies import learned_strategy
    from v2g_ros.core.scenario import sample_scenario

    console = Console()
    if not console.is_terminal:  # piped or logged: do not squeeze the wide tables into 80 columns
        console = Console(width=220)
    try:
        config = load_config(args.config)
    except (ConfigError, OSError) as error:
        console.print(f"[red]error:[/red] {error}")
        return 2
    battery_params = battery.BatteryParams.from_dict(dict(config.battery), source=f"{config.path}: battery")
    seed = config.seed if args.seed is None else args.seed
    wanted = None if args.strategies is None else [s.strip() for s in args.strategies.split(",") if s.strip()]
    known = set(STRATEGY_NAMES) | set(STRATEGY_ALIASES) | set(LEARNED_CHECKPOINTS)
    if wanted is not None and (unknown := sorted(set(wanted) - known)):
        console.print(f"[red]error:[/red] --strategies: unknown {unknown}; known: {sorted(known)}")
        return 2
    if args.days < 1:
        console.print(f"[red]error:[/red] --days = {args.days}: must be at least 1")
        return 2
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        console.print(f"[red]error:[/red] --workers = {workers}: must be at least 1")
        return 2

    strategies = {}
    notes = []
    paths = {"MHVCS": args.mhvcs_checkpoint, "BL5": args.bl5_checkpoint}
    for name, file_name in LEARNED_CHECKPOINTS.items():
        if wanted is not None and name not in wanted:
            continue
        path = Path(paths[name]) if paths[name] else _repo_checkpoint(file_name)
        if not path.is_file():
            notes.append(f"{name}: no policy checkpoint (looked for {path}); column absent")
            continue
        try:
            strategies[name] = learned_strategy(path, config)
        except (ImportError, OSError, KeyError, ValueError, RuntimeError) as error:
            notes.append(f"{name}: checkpoint {path} could not be loaded ({error}); column absent")
    if wanted is not None:
        wanted = [canonical_strategy_name(name) for name in wanted]
    for name in STRATEGY_NAMES:
        if (wanted is None and name not in ON_REQUEST) or (wanted is not None and name in wanted):
            strategies[name] = strategy_by_name(name, config, battery_params)

    if args.sessions or args.profiles:
        return _run_user_days(args, console, config, strategies, battery_params, workers, notes)
    started = time.perf_counter()
    with console.status("evaluating") as status:
        def progress(day: int) -> None:
            status.update(f"day {day + 1}/{args.days} ({time.perf_counter() - started:.0f} s)")

        try:
            result = evaluate_year(config, strategies, args.days, seed, battery_params, sample_scenario, progress,
                                   workers)
        except StrategyError as error:
            console.print(f"[red]error:[/red] {error}")
            return 1
    elapsed = time.perf_counter() - started

    scenario = sample_scenario(config, seed=seed)
    tables = {
        "table_i": report.table_i(result),
        "table_ii": report.table_ii(result),
        "extra_indices": report.extra_indices(result),
    }
    gap = report.gap_closed_table(result)
    if gap is not None:
        tables["gap_closed"] = gap
    else:
        notes.append("G and the ratio to OPT need zero and OPT among the strategies: not reported")
    tables["table_i_with_paper"] = report.with_paper(tables["table_i"], report.PAPER_TABLE_I)
    tables["table_ii_with_paper"] = report.with_paper(tables["table_ii"], report.PAPER_TABLE_II)
    both = {**report.PAPER_TABLE_I, **report.PAPER_TABLE_II}
    combined = report.pd.concat([tables["table_i"], tables["table_ii"]])
    tables["ratios_to_bl1"] = report.ratios_to_bl1(combined, both)
    tables["orderings"] = report.orderings(combined, both)
    out_dir = Path(args.out)
    written = report.write_tables(tables, out_dir)

    figure_name = args.figure_strategy or next((name for name in ("MHVCS", "OPT") if name in result.days),
                                               next(iter(result.days)))
    if figure_name not in result.days:
        console.print(f"[red]error:[/red] --figure-strategy {figure_name!r} was not evaluated")
        return 2
    figure_day = result.days[figure_name]
    ev = args.figure_ev if args.figure_ev is not None else int(np.argmax(np.maximum(-figure_day.power_kw, 0).sum(axis=1)))
    if "BL1" in result.days:
        written.append(report.figure_base_load(scenario, result.days["BL1"], out_dir / "fig4_daily_load_profiles.png"))
    else:
        notes.append("Fig. 4 needs BL1 (the uncontrolled load): not drawn")
    written.append(report.figure_load_per_strategy(scenario, result, out_dir / "fig8_load_per_strategy.png"))
    written.append(report.figure_soc_distribution(scenario, figure_day, out_dir / "fig9_soc_distribution.png"))
    written.append(report.figure_power_vs_sop(scenario, figure_day, ev, out_dir / "fig10_power_vs_sop.png"))
    written.append(report.figure_soh_over_year(result, out_dir / "fig7_soh_over_year.png"))

    for key, title in (("table_i_with_paper", "Table I: one-year SOH, one-day load variance, one-day EV cost"),
                       ("table_ii_with_paper", "Table II: one-day DSO cost decomposition"),
                       ("extra_indices", "Further indices (day 1)"), ("ratios_to_bl1", "Ratios to BL1"),
                       ("gap_closed", "J = F1 + F2 + F3, its ratio to OPT and the share of the gap closed G (day 1)")):
        if key in tables:
            _print_frame(console, tables[key], title)
    console.print(f"{len(strategies)} strategies x {args.days} day(s), seed {seed}, {workers} worker(s): {elapsed:.1f} s")
    _print_notes_and_files(console, notes, written, out_dir)
    return 0


def _print_frame(console, frame, title: str) -> None:
    from rich.table import Table

    table = Table(title=title)
    table.add_column("")
    for column in frame.columns:
        table.add_column(str(column), justify="right")
    for index, row in zip(frame.index, frame.values):
        table.add_row(str(index), *[_format(v, str(index)) for v in row])
    console.print(table)


def _print_notes_and_files(console, notes: list[str], written: list[Path], out_dir: Path) -> None:
    for note in notes:
        console.print(f"[yellow]note:[/yellow] {note}")
    console.print(f"wrote {len(written)} files to {out_dir}/")


USER_DAY_COLUMNS = ("dso_cost", "charging_cost", "degradation_cost", "load_fluctuation_cost", "gap_closed",
                    "ratio_to_opt", "violations", "departures_short", "ev_energy_delivered_kwh")
USER_SUMMARY_ROWS = {"days": "days", "dso_cost_mean": "mean J ($/day)", "gap_median": "median G",
                     "gap_p5": "5th percentile G", "gap_min": "min G", "days_worse_than_zero": "days G < 0",
                     "ratio_to_opt_median": "median J / J_OPT", "violations_total": "violations",
                     "departures_short_total": "EVs short"}


def _run_user_days(args, console, config, strategies: dict, battery_params, workers: int, notes: list[str]) -> int:
    """The strategies on the user's own days (module docstring)."""
    from v2g_ros.core import report
    from v2g_ros.core.config import ConfigError
    from v2g_ros.core.user_days import load_user_days, user_split
    from v2g_ros.rl import heldout

    if not (args.sessions and args.profiles):
        console.print("[red]error:[/red] the user's days need both --sessions CSV and --profiles CSV")
        return 2
    try:
        days = (load_user_days(args.sessions, args.profiles, config) if args.split == "all" else
                user_split(args.sessions, args.profiles, config, args.split))
    except (ConfigError, OSError, ValueError) as error:
        console.print(f"[red]error:[/red] {error}")
        return 2
    if not days:
        console.print(f"[red]error:[/red] --split {args.split}: no day of the user's data falls in it")
        return 2
    started = time.perf_counter()
    with console.status(f"evaluating {len(days)} user day(s)"):
        results = heldout.evaluate_days([(str(date), scenario) for date, scenario in days], strategies, battery_params,
                                        workers)
    table = heldout.per_day_table(results)
    rows = [{"date": label, "strategy": name, **{key: values.get(key, float("nan")) for key in USER_DAY_COLUMNS}}
            for name, by_day in table.items() for label, values in by_day.items()]
    summary = report.pd.DataFrame({name: {title: heldout.summarize(table[name], exclude=()).get(key, float("nan"))
                                          for key, title in USER_SUMMARY_ROWS.items()} for name in table})
    out_dir = Path(args.out)
    written = report.write_tables({"user_days_summary": summary}, out_dir)
    report.pd.DataFrame(rows).to_csv(out_dir / "user_days.csv", index=False)
    written.append(out_dir / "user_days.csv")
    if not {"zero", "OPT"} <= set(strategies):
        notes.append("G and the ratio to OPT need zero and OPT among the strategies: not reported")
    _print_frame(console, summary, f"The user's days ({args.split}: {days[0][0]} .. {days[-1][0]}, {len(days)} days)")
    console.print(f"{len(strategies)} strategies x {len(days)} user day(s), {workers} worker(s): "
                  f"{time.perf_counter() - started:.1f} s")
    _print_notes_and_files(console, notes, written, out_dir)
    return 0


def _format(value, row: str) -> str:
    if isinstance(value, str):
        return value
    if value != value:  # NaN
        return "-"
    if "SOH" in row:
        return f"{value:.3f}"
    if float(value).is_integer() and abs(value) < 1e6:
        return f"{int(value)}"
    return f"{value:,.1f}" if abs(value) >= 10 else f"{value:.3f}"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m v2g_ros.commands.evaluate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
