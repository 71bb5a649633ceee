"""Tables I and II of the paper beside ours, extra indices, and the figures (Figs. 4, 7, 8, 9, 10).

Tables are pandas DataFrames (index = row label, columns = strategies); write_tables saves each as
CSV and Markdown. Figures are PNG files written with matplotlib's Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from v2g_ros.core.evaluation import DayIndices, YearResult, gap_closed  # noqa: E402
from v2g_ros.core.scenario import Scenario  # noqa: E402

STRATEGY_ORDER = ("MHVCS", "zero", "BL1", "BL2", "BL3", "BL4", "BL5", "MPC", "OPT")

# The paper's Table I (one-year SOH %, one-day load variance kW^2, one-day EV cost) and Table II.
PAPER_TABLE_I = {
    "one-year SOH (%)": {"MHVCS": 97.15, "BL1": 97.20, "BL2": 97.22, "BL3": 96.93, "BL4": 96.76, "BL5": 97.13},
    "one-day load variance (kW^2)": {"MHVCS": 62693.3, "BL1": 508479.1, "BL2": 85010.7, "BL3": 67074.3,
                                     "BL4": 485071.2, "BL5": 71312.8},
    "one-day EV cost": {"MHVCS": 1628.4, "BL1": 5524.9, "BL2": 2271.4, "BL3": 2085.6, "BL4": -708.6, "BL5": 2023.1},
}
PAPER_TABLE_II = {
    "charging": {"MHVCS": 1294.6, "BL1": 5196.9, "BL2": 1945.7, "BL3": 1726.0, "BL4": -1088.1, "BL5": 1686.9},
    "degradation": {"MHVCS": 333.8, "BL1": 328.0, "BL2": 325.7, "BL3": 359.6, "BL4": 379.5, "BL5": 336.2},
    "load fluctuation": {"MHVCS": 626.9, "BL1": 5084.8, "BL2": 850.1, "BL3": 670.7, "BL4": 4850.7, "BL5": 713.1},
    "DSO": {"MHVCS": 2255.3, "BL1": 10609.7, "BL2": 3121.5, "BL3": 2756.3, "BL4": 4142.1, "BL5": 2736.2},
}
# Lower is better for every index except SOH.
HIGHER_IS_BETTER = {"one-year SOH (%)"}


def ordered(names) -> list[str]:
    return [name for name in STRATEGY_ORDER if name in names] + sorted(set(names) - set(STRATEGY_ORDER))


def table_i(result: YearResult) -> pd.DataFrame:
    names = ordered(result.days)
    rows = {
        "one-year SOH (%)": [float(result.soh_mean_pct[n][-1]) for n in names],
        "one-day load variance (kW^2)": [result.days[n].load_variance_kw2 for n in names],
        "one-day EV cost": [result.days[n].ev_cost for n in names],
    }
    return pd.DataFrame(rows, index=names).T


def table_ii(result: YearResult) -> pd.DataFrame:
    names = ordered(result.days)
    days = [result.days[n] for n in names]
    rows = {
        "charging": [d.charging_cost for d in days],
        "degradation": [d.degradation_cost for d in days],
        "load fluctuation": [d.load_fluctuation_cost for d in days],
        "DSO": [d.dso_cost for d in days],
    }
    return pd.DataFrame(rows, index=names).T


def extra_indices(result: YearResult) -> pd.DataFrame:
    names = ordered(result.days)
    days = [result.days[n] for n in names]
    rows = {
        "peak grid load (kW)": [d.peak_load_kw for d in days],
        "transformer overload (kWh)": [d.overload_kwh for d in days],
        "renewable energy absorbed (kWh)": [d.renewable_absorbed_kwh for d in days],
        "reverse flow (kWh)": [d.reverse_flow_kwh for d in days],
        "EV energy delivered, battery side (kWh)": [d.ev_energy_delivered_kwh for d in days],
        "EV energy charged, grid side (kWh)": [float(np.maximum(d.power_kw, 0).sum()) for d in days],
        "EV energy discharged, grid side (kWh)": [float(np.maximum(-d.power_kw, 0).sum()) for d in days],
        "departure SOC min": [float(d.departure_soc.min()) for d in days],
        "departure SOC mean": [float(d.departure_soc.mean()) for d in days],
        "constraint violations (day 1)": [d.total_violations for d in days],
        "transformer violations (slots, day 1)": [d.violations["transformer"] for d in days],
        "other violations (day 1)": [d.total_violations - d.violations["transformer"] for d in days],
        "EVs with unreachable target (day 1)": [len(d.unreachable) for d in days],
        "days with an unreachable target": [result.unreachable_days[n] for n in names],
        "tracking error (kW, online only)": [d.tracking_error_kw for d in days],
        "solve time day 1 (s)": [d.solve_time_s for d in days],
    }
    return pd.DataFrame(rows, index=names).T


def gap_closed_table(result: YearResult) -> pd.DataFrame | None:
    """Day 1's J (the DSO cost, F1 + F2 + F3), J / J_OPT and G per strategy; None without zero and OPT."""
    if "zero" not in result.days or "OPT" not in result.days:
        return None
    names = ordered(result.days)
    j = {name: result.days[name].dso_cost for name in names}
    rows = {
        "J = F1 + F2 + F3 (DSO cost)": [j[n] for n in names],
        "J / J_OPT": [j[n] / j["OPT"] for n in names],
        "G, share of the gap closed": [gap_closed(j["zero"], j[n], j["OPT"]) for n in names],
    }
    return pd.DataFrame(rows, index=names).T


def with_paper(ours: pd.DataFrame, paper: dict[str, dict[str, float]]) -> pd.DataFrame:
    """Interleave our column and the paper's for every strategy: 'BL1', 'BL1 (paper)', ..."""
    columns = {}
    for name in ours.columns:
        columns[name] = ours[name]
        paper_values = [paper.get(row, {}).get(name, np.nan) for row in ours.index]
        if not all(np.isnan(paper_values)):
            columns[f"{name} (paper)"] = pd.Series(paper_values, index=ours.index)
    return pd.DataFrame(columns)


def ratios_to_bl1(table: pd.DataFrame, paper: dict[str, dict[str, float]]) -> pd.DataFrame:
    """index / BL1's index per strategy, ours and the paper's (SOH excluded: a ratio of ~1 says nothing)."""
    rows = {}
    for row in table.index:
        if row in HIGHER_IS_BETTER or "BL1" not in table.columns:
            continue
        for name in table.columns:
            rows.setdefault(f"{row} / BL1", {})[name] = table.loc[row, name] / table.loc[row, "BL1"]
            if name in paper.get(row, {}):
                rows[f"{row} / BL1"][f"{name} (paper)"] = paper[row][name] / paper[row]["BL1"]
    return pd.DataFrame(rows).T


def ordering(table: pd.DataFrame, row: str) -> str:
    """'A < B < C' from best to worst on one index."""
    values = table.loc[row].dropna()
    values = values.sort_values(ascending=row not in HIGHER_IS_BETTER)
    return " < ".join(values.index) if row not in HIGHER_IS_BETTER else " > ".join(values.index)


def orderings(ours: pd.DataFrame, paper: dict[str, dict[str, float]]) -> pd.DataFrame:
    """Best-to-worst order per index, ours (strategies the paper also has) and the paper's."""
    shared = [c for c in ours.columns if c in next(iter(paper.values()))]
    paper_frame = pd.DataFrame(paper).T[shared] if shared else pd.DataFrame()
    rows = []
    for row in ours.index:
        rows.append({"index": row, "ours (all)": ordering(ours, row),
                     "ours (paper's strategies)": ordering(ours[shared], row) if shared else "",
                     "paper": ordering(paper_frame, row) if shared else ""})
    return pd.DataFrame(rows).set_index("index")


def markdown_table(frame: pd.DataFrame, digits: int = 1) -> str:
    """Markdown of a table: SOH rows with 3 decimals, whole numbers without, small values with 3."""
    def cell(value, row: str) -> str:
        if isinstance(value, str):
            return value
        if value is None or (isinstance(value, float) and np.isnan(value)):
            return "-"
        if "SOH" in row:
            return f"{value:.3f}"
        if float(value).is_integer():
            return f"{int(value):,}"
        return f"{value:,.{digits}f}" if abs(value) >= 10 else f"{value:.{max(digits, 3)}f}"

    header = "| | " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "| --- " * (len(frame.columns) + 1) + "|"
    body = ["| " + str(index) + " | " + " | ".join(cell(v, str(index)) for v in row) + " |"
            for index, row in zip(frame.index, frame.values)]
    return "\n".join([header, rule, *body])


def write_tables(tables: dict[str, pd.DataFrame], out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, frame in tables.items():
        csv_path, md_path = out_dir / f"{name}.csv", out_dir / f"{name}.md"
        frame.to_csv(csv_path)
        md_path.write_text(markdown_table(frame, 2 if "ratio" in name else 1) + "\n")
        written += [csv_path, md_path]
    return written


# ---------------------------------------------------------------- figures
def _hours_axis(ax, scenario: Scenario) -> np.ndarray:
    """Slot edges 0..K on the x axis, labelled with clock times; returns the edges for ax.stairs."""
    time_axis = scenario.time
    edges = np.arange(time_axis.n_slots + 1)
    labels = [f"{int(time_axis.start_hour + k * time_axis.slot_hours) % 24:02d}:00" for k in edges]
    ax.set_xticks(edges[::2], labels[::2], rotation=45)
    ax.set_xlim(0, time_axis.n_slots)
    ax.set_xlabel(f"time (slots of {time_axis.slot_hours:g} h from {labels[0]} to {labels[-1]} next day)")
    ax.grid(alpha=0.3)
    return edges


def figure_base_load(scenario: Scenario, uncontrolled: DayIndices, path: Path) -> Path:
    """Fig. 4: base load, base - RES, uncontrolled totals with and without RES, transformer limit."""
    profiles = scenario.profiles
    fleet_power = uncontrolled.power_kw.sum(axis=0)
    fig, ax = plt.subplots(figsize=(9, 5.8))
    edges = _hours_axis(ax, scenario)
    ax.stairs(profiles.base_load_kw, edges, baseline=None, label="base load")
    ax.stairs(profiles.net_exogenous_kw(), edges, baseline=None, label="base load - PV - wind")
    ax.stairs(profiles.base_load_kw + fleet_power, edges, baseline=None, label="base + uncontrolled EV load (no RES)")
    ax.stairs(profiles.net_exogenous_kw() + fleet_power, edges, baseline=None, lw=2, label="base - RES + uncontrolled EV load")
    ax.stairs(fleet_power, edges, baseline=None, ls=":", label="uncontrolled EV load (BL1)")
    ax.stairs(profiles.pv_kw + profiles.wind_kw, edges, baseline=None, ls="-.", label="PV + wind")
    limit_kw = scenario.grid.transformer_limit_kw
    ax.axhline(limit_kw, color="black", ls="--", label=f"transformer limit {limit_kw:.0f} kW")
    ax.set_ylabel("power (kW)")
    ax.set_title("Daily load profiles (Fig. 4)")
    _legend_below(ax)
    return _save(fig, path)


def figure_load_per_strategy(scenario: Scenario, result: YearResult, path: Path) -> Path:
    """Fig. 8: the grid load P^k of every strategy on day 1."""
    fig, ax = plt.subplots(figsize=(9, 5.8))
    edges = _hours_axis(ax, scenario)
    ax.stairs(scenario.profiles.net_exogenous_kw(), edges, baseline=None, color="grey", ls=":", label="no EVs (base - RES)")
    for name in ordered(result.days):
        day = result.days[name]
        ax.stairs(day.grid_load_kw, edges, baseline=None, lw=2.2 if name in ("MHVCS", "OPT") else 1.3,
                  label=f"{name} (sigma^2 = {day.load_variance_kw2:,.0f} kW^2)")
    ax.axhline(scenario.grid.transformer_limit_kw, color="black", ls="--", label="transformer limit")
    ax.set_ylabel("grid load P^k (kW)")
    ax.set_title("Grid load per strategy, day 1 (Fig. 8)")
    _legend_below(ax)
    return _save(fig, path)


def figure_soc_distribution(scenario: Scenario, day: DayIndices, path: Path) -> Path:
    """Fig. 9: distribution of the plugged-in EVs' SOC at each slot boundary (percentile bands)."""
    fleet = scenario.fleet
    boundary = np.arange(scenario.time.n_slots + 1)
    plugged = (boundary[None, :] >= fleet.arrival_slot[:, None]) & (boundary[None, :] <= fleet.departure_slot[:, None])
    soc = np.where(plugged, day.soc, np.nan)
    has_any = plugged.any(axis=0)
    percentiles = np.full((5, boundary.size), np.nan)
    percentiles[:, has_any] = np.nanpercentile(soc[:, has_any], [0, 10, 50, 90, 100], axis=0)
    fig, ax = plt.subplots(figsize=(9, 4.8))
    ax.fill_between(boundary, percentiles[0], percentiles[4], alpha=0.2, label="min - max")
    ax.fill_between(boundary, percentiles[1], percentiles[3], alpha=0.4, label="10th - 90th percentile")
    ax.plot(boundary, percentiles[2], lw=2, label="median")
    ax.axhline(float(fleet.soc_min.min()), color="red", ls="--", label="SOC bounds")
    ax.axhline(float(fleet.soc_max.max()), color="red", ls="--")
    ax.axhline(float(fleet.soc_departure_target.min()), color="green", ls=":", label="departure target")
    labels = [f"{int(scenario.time.start_hour + k * scenario.time.slot_hours) % 24:02d}:00" for k in boundary]
    ax.set_xticks(boundary[::2], labels[::2], rotation=45)
    ax.set_xlabel("time (start of slot; plugged-in EVs only)")
    ax.set_ylabel("SOC (fraction of capacity)")
    ax.set_ylim(0.0, 1.0)
    ax.grid(alpha=0.3)
    ax.set_title(f"SOC distribution of the EVs over the night under {day.strategy} (Fig. 9)")
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, path)


def figure_power_vs_sop(scenario: Scenario, day: DayIndices, ev_index: int, path: Path) -> Path:
    """Fig. 10: one EV's grid-side power against its charge/discharge limits (charger and SOP)."""
    fleet = scenario.fleet
    plugged = fleet.plugged_mask(scenario.time.n_slots)[ev_index]
    fig, ax = plt.subplots(figsize=(9, 5.8))
    edges = _hours_axis(ax, scenario)
    upper = np.where(plugged, day.sop_charge_kw[ev_index], 0.0)
    lower = np.where(plugged, -day.sop_discharge_kw[ev_index], 0.0)
    ax.stairs(upper, edges, baseline=lower, fill=True, alpha=0.2, label="feasible power (SOP, charger-capped)")
    ax.stairs(upper, edges, baseline=None, color="tab:green", label="charge limit")
    ax.stairs(lower, edges, baseline=None, color="tab:red", label="discharge limit")
    ax.stairs(day.power_kw[ev_index], edges, baseline=None, lw=2, color="black", label="power")
    ax.axhline(0.0, color="grey", lw=0.8)
    limit_kw = 1.15 * max(float(fleet.p_charge_max_kw[ev_index]), float(fleet.p_discharge_max_kw[ev_index]))
    ax.set_ylim(-limit_kw, limit_kw)
    ax.set_ylabel("grid-side power (kW, + = charging)")
    twin = ax.twinx()
    twin.plot(edges, day.soc[ev_index], color="tab:purple", ls=":", marker=".", label="SOC (slot boundaries)")
    twin.set_ylabel("SOC (fraction)")
    twin.set_ylim(0.0, 1.0)
    handles, labels = ax.get_legend_handles_labels()
    twin_handles, twin_labels = twin.get_legend_handles_labels()
    _legend_below(ax, handles + twin_handles, labels + twin_labels)
    ax.set_title(f"EV {int(fleet.ev_id[ev_index])} under {day.strategy}: power and SOP limits (Fig. 10)")
    return _save(fig, path)


def figure_soh_over_year(result: YearResult, path: Path) -> Path:
    """Fig. 7: fleet-mean SOH per day for every strategy."""
    fig, ax = plt.subplots(figsize=(9, 4.8))
    for name in ordered(result.soh_mean_pct):
        curve = result.soh_mean_pct[name]
        ax.plot(np.arange(curve.size), curve, label=f"{name} ({curve[-1]:.3f} %)")
    ax.set_xlabel("day")
    ax.set_ylabel("fleet-mean SOH (%)")
    ax.set_title(f"SOH over {result.n_days} days per strategy (Fig. 7)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _legend_below(ax, handles=None, labels=None) -> None:
    """Legend under the axes, so it never hides a curve."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, frameon=False)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
