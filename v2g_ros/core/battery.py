"""Battery SOX of one EV pack (paper Appendix B): SOC by energy counting, SOP, SOH (Saxena) and cycle ageing.

Plain numpy, vectorised over any leading shape (EVs, parallel days). Conventions are those of
``v2g_ros.core.scenario``: grid-side power in kW, positive when charging; battery energy moves by
``eta_charge * p * dt`` when charging and by ``p * dt / eta_discharge`` when discharging.

Pack model (reading of the paper's 39s4p module, see docs/battery.md): 39 LFP cells in series set
the voltage; the number of parallel strings is scaled, non-integer, so the pack holds exactly the
capacity it is given, ``n_parallel = capacity_kwh / (39 * 3.3 V * 2.3 Ah)`` (81.08 for 24 kWh).
Every string carries the same current, so the pack current is ``n_parallel`` times the cell current
and the pack voltage ``39`` times the cell voltage.

SOP (Appendix B, "SOP Model"): the peak cell current over the horizon ``n * k_s`` (``horizon_h``) is
the minimum of
  - the SOC limit:   I_SOC,dis = Q (SOC - SOC_min) / (n k_s),   I_SOC,ch = Q (SOC_max - SOC) / (n k_s);
  - the terminal-voltage limit:
        I_UT,dis = (U_oc(SOC) - U_min) / (R0 + n k_s / Q * dU_oc/dSOC),
        I_UT,ch  = (U_max - U_oc(SOC)) / (R0 + n k_s / Q * dU_oc/dSOC);
  - the design (datasheet) current limits;
and the power is the terminal voltage at that current times the current,
U_T = U_oc - I R0 (discharge), U_oc + I R0 (charge). Q is the cell capacity in Ah.

SOH (Appendix B, "SOH Model", Saxena et al. 2016):
    SOH % = 100 - 3.25 SOC_ave (1 + 3.25 dSOC - 2.25 dSOC^2) (w / 100)^0.453.
Equivalent full cycles w: the paper's recursion w(m) = w(m-1) + eps(m-1) M1 adds M1 times the
ageing factor eps, a damage fraction built from the cycle life M = H (DOD/100)^-kappa I_dis^-gamma1
I_ch^-gamma2. We count the cycles with rainflow (ASTM E1049, the 4-point form so that cycle history
carries across days exactly) instead of the paper's DOD-sequence recursion (which adds nothing for a
constant DOD sequence), and accumulate Miner damage 1/M per full cycle: w += M1 / M per cycle.
All EVs are counted at once (rainflow_rows: the reversals of every row first, in one loop over time
with numpy over the EVs, then the stacks, the j-th reversal of every row at once), with results
bit-identical to the rainflow package's reversals followed by count_full_cycles per EV.
The SOC window of the Saxena formula is the w-weighted mean of the counted cycles' mean SOC and
swing, starting from the paper's initial window [0.2, 0.8] at w = 50 (SOH 97.4596).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

# Pseudo-OCV (C/32, room temperature) of the Lithium Werks (ex-A123) APR18650M1-B LFP cell, the
# 18650 sibling of the ANR26650M1-B with the same nanophosphate chemistry: the 10-breakpoint table
# of Sunil, Pattipati, Balasingam, "Piecewise Linear Approximation of Battery Open-Circuit Voltage
# Characteristics Using Dynamic Programming", IEEE Trans. Instrum. Meas. 2025
# (github.com/soorajsunil/Piecewise-Battery-OCV, README).
LFP_OCV_SOC = (0.0, 0.0033, 0.0117, 0.0267, 0.0534, 0.0885, 0.2972, 0.9833, 0.9950, 1.0)
LFP_OCV_VOLTAGE_V = (2.0102, 2.4177, 2.7405, 2.9299, 3.0872, 3.1942, 3.2772, 3.3511, 3.4180, 3.5981)


@dataclass(frozen=True)
class BatteryParams:
    """Cell, pack and ageing constants; every value's source is in docs/battery.md."""

    # Cell: A123 ANR26650M1 class LFP 26650 at the paper's 3.3 V / 2.3 Ah (paper Sec. IV-A).
    cell_nominal_voltage_v: float = 3.3
    cell_capacity_ah: float = 2.3
    cells_in_series: int = 39  # paper Sec. IV-A: 39 in series
    ocv_soc: tuple[float, ...] = LFP_OCV_SOC
    ocv_voltage_v: tuple[float, ...] = LFP_OCV_VOLTAGE_V
    # DC ohmic resistance of an A123 26650 LFP cell at 25 C, mid SOC (Lin et al., J. Power Sources
    # 257, 2014: R_s about 10 mOhm; the datasheet's 1 kHz AC impedance, 6-8 mOhm, is a lower bound).
    cell_r0_ohm: float = 0.010
    # A123 ANR26650M1-B datasheet: discharge cut-off 2.0 V, charge voltage 3.6 V,
    # max continuous discharge 50 A, recommended fast charge 10 A (CC-CV to 3.6 V).
    cell_voltage_min_v: float = 2.0
    cell_voltage_max_v: float = 3.6
    cell_discharge_current_max_a: float = 50.0
    cell_charge_current_max_a: float = 10.0
    # Ageing. Paper: initial w = 50, M1 = 1500; initial SOC window [0.2, 0.8] gives SOH 97.46.
    initial_equivalent_full_cycles: float = 50.0
    initial_soc_window: tuple[float, float] = (0.2, 0.8)
    cycle_constant_m1: float = 1500.0
    # Cycle life at 100 % DOD and the reference C-rate (to 80 % capacity): Wang et al., "Cycle-life
    # model for graphite-LiFePO4 cells", J. Power Sources 196 (2011) 3942, A123 2.2 Ah 26650 cells:
    # Q_loss % = B exp((-31700 + 370.3 C)/(R T)) Ah^0.55 with B = 31630 at C/2, 25 C -> 20 % loss
    # after 16693 Ah = 7588 full cycles of 2.2 Ah.
    cycle_life_h: float = 7588.0
    # Wang et al. 2011 found the fade a function of Ah throughput, independent of DOD: kappa = 1.
    dod_exponent_kappa: float = 1.0
    # Elasticity of Wang's rate term exp(370.3 C/(R T)) at C = 0.5, 25 C: 370.3 * 0.5 / (8.314 *
    # 298.15) = 0.0747. Wang varied the discharge rate only; the charge exponent takes the same value.
    discharge_rate_exponent_gamma1: float = 0.0747
    charge_rate_exponent_gamma2: float = 0.0747
    reference_c_rate: float = 0.5  # C-rate at which cycle_life_h holds (Wang's C/2 fit)

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "battery config") -> "BatteryParams":
        """Build from a mapping (e.g. a YAML block); unknown keys and bad values raise ValueError."""
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a mapping of battery parameters, got {type(values).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"{source}: unknown battery key(s) {unknown}; allowed keys: {sorted(known)}")
        converted: dict[str, Any] = {}
        for key, value in values.items():
            default = getattr(cls, key)
            try:
                if isinstance(default, tuple):
                    converted[key] = tuple(float(v) for v in value)
                elif isinstance(default, int) and not isinstance(default, bool):
                    if float(value) != int(value):
                        raise ValueError
                    converted[key] = int(value)
                else:
                    converted[key] = float(value)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"{source}: key '{key}' = {value!r} must be a number"
                                 f"{' list' if isinstance(default, tuple) else ''}") from None
            if not np.all(np.isfinite(converted[key])):
                raise ValueError(f"{source}: key '{key}' = {value!r} must be finite (no NaN or inf)")
        params = cls(**converted)
        params.validate(source)
        return params

    def validate(self, source: str = "battery config") -> None:
        """Raise ValueError naming the key, the value and the rule it breaks."""
        def fail(key: str, rule: str) -> None:
            raise ValueError(f"{source}: key '{key}' = {getattr(self, key)!r} {rule}")

        positive = ("cell_nominal_voltage_v", "cell_capacity_ah", "cells_in_series", "cell_r0_ohm",
                    "cell_voltage_max_v", "cell_discharge_current_max_a", "cell_charge_current_max_a",
                    "cycle_constant_m1", "cycle_life_h", "reference_c_rate")
        for key in positive:
            if not np.isfinite(getattr(self, key)) or getattr(self, key) <= 0:
                fail(key, "must be a finite number > 0")
        non_negative = ("cell_voltage_min_v", "initial_equivalent_full_cycles", "dod_exponent_kappa",
                        "discharge_rate_exponent_gamma1", "charge_rate_exponent_gamma2")
        for key in non_negative:
            if not np.isfinite(getattr(self, key)) or getattr(self, key) < 0:
                fail(key, "must be a finite number >= 0")
        if self.cell_voltage_min_v >= self.cell_voltage_max_v:
            fail("cell_voltage_min_v", f"must be below cell_voltage_max_v = {self.cell_voltage_max_v}")
        soc, volt = np.asarray(self.ocv_soc), np.asarray(self.ocv_voltage_v)
        if soc.size < 2 or soc.size != volt.size:
            fail("ocv_soc", f"must hold >= 2 points, as many as ocv_voltage_v ({volt.size})")
        if not (np.all(np.isfinite(soc)) and np.all(np.diff(soc) > 0) and soc[0] == 0.0 and soc[-1] == 1.0):
            fail("ocv_soc", "must rise strictly from 0.0 to 1.0")
        if not (np.all(np.isfinite(volt)) and np.all(np.diff(volt) >= 0)):
            fail("ocv_voltage_v", "must be finite and non-decreasing with SOC")
        low, high = self.initial_soc_window
        if not 0.0 <= low < high <= 1.0:
            fail("initial_soc_window", "must be [low, high] with 0 <= low < high <= 1")


@functools.lru_cache(maxsize=8)
def _ocv_table(ocv_soc: tuple[float, ...], ocv_voltage_v: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(SOC breakpoints, voltages, segment slopes) of an OCV table as read-only arrays, built once."""
    table_soc, table_voltage = np.asarray(ocv_soc, dtype=float), np.asarray(ocv_voltage_v, dtype=float)
    slopes = np.diff(table_voltage) / np.diff(table_soc)
    for array in (table_soc, table_voltage, slopes):
        array.flags.writeable = False
    return table_soc, table_voltage, slopes


def open_circuit_voltage_v(soc: np.ndarray, params: BatteryParams) -> np.ndarray:
    """Cell OCV U_oc(SOC), linear interpolation of the OCV table."""
    table_soc, table_voltage, _ = _ocv_table(params.ocv_soc, params.ocv_voltage_v)
    return np.interp(soc, table_soc, table_voltage)


def ocv_slope_v(soc: np.ndarray, params: BatteryParams) -> np.ndarray:
    """dU_oc/dSOC (V per unit SOC): the slope of the OCV table segment holding SOC."""
    table_soc, _, slopes = _ocv_table(params.ocv_soc, params.ocv_voltage_v)
    segment = np.minimum(np.maximum(np.searchsorted(table_soc, soc, side="right") - 1, 0), slopes.size - 1)
    return slopes[segment]


@functools.lru_cache(maxsize=8)
def _ocv_by_insertion_index(ocv_soc: tuple[float, ...], ocv_voltage_v: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """The OCV table indexed by i = np.searchsorted(table SOC, soc, side="right") (0 to n), built once.

    (table SOC, segment start SOC, segment start voltage, interpolation slope, segment slope): with
    them U_oc = slope_i (soc - soc_i) + U_i is bit for bit np.interp (whose formula it is; 0 slope
    below and above the table, where np.interp returns the end values), and the segment slope is
    ocv_slope_v's (the first / last segment outside the table). One search serves both.
    """
    table_soc, table_voltage, slopes = _ocv_table(ocv_soc, ocv_voltage_v)
    start_soc = np.concatenate([table_soc[:1], table_soc[:-1], table_soc[-1:]])
    start_voltage = np.concatenate([table_voltage[:1], table_voltage[:-1], table_voltage[-1:]])
    interpolation_slope = np.concatenate([[0.0], slopes, [0.0]])
    segment_slope = np.concatenate([slopes[:1], slopes, slopes[-1:]])
    arrays = (table_soc, start_soc, start_voltage, interpolation_slope, segment_slope)
    for array in arrays:
        array.flags.writeable = False
    return arrays


@functools.lru_cache(maxsize=32)
def _sop_table(params: BatteryParams, horizon_h: float) -> tuple[np.ndarray, np.ndarray]:
    """(table SOC, rows (4, n + 1)): per insertion index i of _ocv_by_insertion_index the
    interpolation slope, segment start SOC, segment start voltage and the SOP resistance
    R0 + horizon_h / Q * segment slope (computed on the table, the same operations per value as on
    an SOC array), stacked so that one take looks all four up."""
    table_soc, start_soc, start_voltage, interpolation_slope, segment_slope = _ocv_by_insertion_index(
        params.ocv_soc, params.ocv_voltage_v)
    resistance_ohm = params.cell_r0_ohm + horizon_h / params.cell_capacity_ah * segment_slope
    rows = np.stack([interpolation_slope, start_soc, start_voltage, resistance_ohm])
    rows.flags.writeable = False
    return table_soc, rows


def _ocv_and_resistance(soc: np.ndarray, params: BatteryParams, horizon_h: float,
                        soc_in_unit_interval: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """U_oc(SOC) (= open_circuit_voltage_v) and the SOP resistance R0 + horizon_h / Q dU_oc/dSOC
    (with ocv_slope_v's slope), from one table search and one lookup of _sop_table's rows."""
    table_soc, rows = _sop_table(params, float(horizon_h))
    at = np.searchsorted(table_soc, soc, side="right")
    interpolation_slope, start_soc, start_voltage, resistance_ohm = rows.take(at, axis=1)
    # Clipping to the table changes no SOC inside it; outside, the slope is 0 and an infinite SOC
    # would otherwise give 0 * inf = NaN where np.interp gives the end voltage. The table spans
    # [0, 1] (validated), so an SOC the caller clipped there skips it (at -0.0 the clip only turns
    # the 0 SOC offset into +0, which the voltage sum absorbs).
    inside = soc if soc_in_unit_interval else np.minimum(np.maximum(soc, table_soc[0]), table_soc[-1])
    uoc_v = interpolation_slope * (inside - start_soc) + start_voltage
    return uoc_v, resistance_ohm


def parallel_strings(capacity_kwh: np.ndarray, params: BatteryParams) -> np.ndarray:
    """Non-integer number of parallel strings that makes the 39s pack hold capacity_kwh."""
    cell_kwh = params.cell_nominal_voltage_v * params.cell_capacity_ah / 1000.0
    return np.asarray(capacity_kwh, dtype=float) / (params.cells_in_series * cell_kwh)


def apply_power_kwh(energy_kwh, power_kw, dt_h: float, eta_charge: float, eta_discharge: float) -> np.ndarray:
    """Battery energy after one slot of grid-side power (SOC by energy counting with efficiency)."""
    power_kw = np.asarray(power_kw, dtype=float)
    delta_kwh = np.where(power_kw > 0, eta_charge * power_kw * dt_h, power_kw * dt_h / eta_discharge)
    return np.asarray(energy_kwh, dtype=float) + delta_kwh


def _sop_limits_a(soc: np.ndarray, params: BatteryParams, horizon_h: float, soc_min, soc_max,
                  soc_in_unit_interval: bool = False):
    """(SOC limits, terminal-voltage limits, U_oc): the first two as (discharge, charge) in A."""
    q_ah = params.cell_capacity_ah
    soc_limit = tuple(np.maximum(limit / horizon_h, 0.0) for limit in (q_ah * (soc - soc_min), q_ah * (soc_max - soc)))
    uoc_v, resistance_ohm = _ocv_and_resistance(soc, params, horizon_h, soc_in_unit_interval)
    # The paper's |.| would allow charging when U_oc is already above U_max: clip at 0 instead.
    voltage_limit = (np.maximum((uoc_v - params.cell_voltage_min_v) / resistance_ohm, 0.0),
                     np.maximum((params.cell_voltage_max_v - uoc_v) / resistance_ohm, 0.0))
    return soc_limit, voltage_limit, uoc_v


def sop_cell_currents_a(soc, params: BatteryParams, horizon_h: float, soc_min, soc_max
                        ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The three (discharge, charge) cell current limits of Appendix B, each >= 0, in A."""
    soc = np.asarray(soc, dtype=float)
    soc_limit, voltage_limit, _ = _sop_limits_a(soc, params, horizon_h, soc_min, soc_max)
    design_limit = (np.full_like(soc, params.cell_discharge_current_max_a),
                    np.full_like(soc, params.cell_charge_current_max_a))
    return {"soc": soc_limit, "terminal_voltage": voltage_limit, "design": design_limit}


def sop_limits_kw(soc, capacity_kwh, params: BatteryParams, horizon_h: float, soc_min, soc_max) -> tuple[np.ndarray, np.ndarray]:
    """Battery-side SOP (charge_kw, discharge_kw), both >= 0, pack level, over horizon_h.

    Peak current = min of the SOC, terminal-voltage and design limits (Appendix B); power = terminal
    voltage at that current (U_oc + I R0 charging, U_oc - I R0 discharging) times the current. The
    caller caps the result with the charger limits.
    """
    return sop_limits_of_pack_kw(soc, pack_cells(capacity_kwh, params), params, horizon_h, soc_min, soc_max)


def pack_cells(capacity_kwh, params: BatteryParams) -> np.ndarray:
    """Cells in the pack of capacity_kwh: cells_in_series times the parallel strings (fixed per EV)."""
    return params.cells_in_series * parallel_strings(capacity_kwh, params)


def sop_limits_of_pack_kw(soc, cells, params: BatteryParams, horizon_h: float, soc_min, soc_max,
                          soc_in_unit_interval: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """sop_limits_kw with the pack given by its cell count (pack_cells(capacity_kwh, params)), bit for
    bit: a caller that steps the same packs every slot computes the count once. soc_in_unit_interval:
    the caller has clipped soc to [0, 1] (one clip fewer, the same result)."""
    if not horizon_h > 0:
        raise ValueError(f"sop_limits_kw: horizon_h = {horizon_h!r} must be > 0")
    soc = np.asarray(soc, dtype=float)
    soc_limit, voltage_limit, uoc_v = _sop_limits_a(soc, params, horizon_h, soc_min, soc_max, soc_in_unit_interval)
    discharge_a = np.minimum(np.minimum(soc_limit[0], voltage_limit[0]), params.cell_discharge_current_max_a)
    charge_a = np.minimum(np.minimum(soc_limit[1], voltage_limit[1]), params.cell_charge_current_max_a)
    charge_kw = cells * (uoc_v + charge_a * params.cell_r0_ohm) * charge_a / 1000.0
    discharge_kw = cells * np.maximum(uoc_v - discharge_a * params.cell_r0_ohm, 0.0) * discharge_a / 1000.0
    return charge_kw, discharge_kw


def saxena_soh_pct(soc_avg, delta_soc, equivalent_full_cycles) -> np.ndarray:
    """SOH % = 100 - 3.25 SOC_ave (1 + 3.25 dSOC - 2.25 dSOC^2) (w/100)^0.453 (Saxena et al. 2016)."""
    soc_avg, delta_soc = np.asarray(soc_avg, dtype=float), np.asarray(delta_soc, dtype=float)
    fade = 3.25 * soc_avg * (1.0 + 3.25 * delta_soc - 2.25 * delta_soc**2)
    return 100.0 - fade * (np.asarray(equivalent_full_cycles, dtype=float) / 100.0) ** 0.453


class ResidueRows(Sequence):
    """Per-EV open reversal points held as one NaN-padded array: row n is values[n, :lengths[n]].

    Reads like a tuple of N 1-D arrays (len, indexing, iteration), so callers see the rainflow
    residue per EV; age_over_trajectory works on the padded array directly, with no per-EV loop.
    """

    def __init__(self, values: np.ndarray, lengths: np.ndarray):
        values = np.array(values, dtype=float)
        lengths = np.array(lengths, dtype=np.int64)
        if values.ndim != 2 or lengths.shape != values.shape[:1]:
            raise ValueError(f"ResidueRows: values shape {values.shape} must be (N, W) and lengths shape "
                             f"{lengths.shape} must be (N,)")
        values.flags.writeable = False
        lengths.flags.writeable = False
        self.values, self.lengths = values, lengths

    @classmethod
    def from_rows(cls, rows) -> "ResidueRows":
        """Pad a sequence of 1-D arrays (one per EV) with NaN."""
        rows = [np.asarray(row, dtype=float).reshape(-1) for row in rows]
        lengths = np.array([row.size for row in rows], dtype=np.int64)
        values = np.full((len(rows), int(lengths.max(initial=0))), np.nan)
        for n, row in enumerate(rows):
            values[n, :row.size] = row
        return cls(values, lengths)

    def __len__(self) -> int:
        return self.values.shape[0]

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(self[n] for n in range(*index.indices(len(self))))
        return self.values[index, :self.lengths[index]]

    def __repr__(self) -> str:
        return f"ResidueRows({list(self)!r})"


@dataclass(frozen=True)
class AgingState:
    """Cycle history of N packs carried from day to day.

    equivalent_full_cycles: w of the closed (full) cycles so far, (N,).
    soc_average, soc_swing: the w-weighted SOC window (mean, width) of those cycles, (N,).
    residue: per EV the reversal points not yet closed into a full cycle (rainflow residue): a
        ResidueRows, or any sequence of N 1-D arrays.
    """

    equivalent_full_cycles: np.ndarray
    soc_average: np.ndarray
    soc_swing: np.ndarray
    residue: Sequence[np.ndarray]

    @property
    def n_ev(self) -> int:
        return int(self.equivalent_full_cycles.shape[0])


def initial_aging_state(n_ev: int, params: BatteryParams) -> AgingState:
    """Paper's initial state: w = 50 over the window [0.2, 0.8] (SOH 97.4596), no open cycle."""
    low, high = params.initial_soc_window
    return AgingState(
        equivalent_full_cycles=np.full(n_ev, params.initial_equivalent_full_cycles),
        soc_average=np.full(n_ev, 0.5 * (low + high)),
        soc_swing=np.full(n_ev, high - low),
        residue=ResidueRows(np.empty((n_ev, 0)), np.zeros(n_ev, dtype=np.int64)),
    )


def count_full_cycles(reversal_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """4-point rainflow (ASTM E1049 equivalent) on a reversal sequence.

    Returns (ranges, means, residue): the closed full cycles and the reversals left open. Feeding
    residue + later reversals gives the same cycles as counting the whole series at once.
    """
    stack: list[float] = []
    ranges: list[float] = []
    means: list[float] = []
    for point in reversal_points:
        stack.append(float(point))
        while len(stack) >= 4:
            a, b, c, d = stack[-4:]
            inner = abs(b - c)
            if inner <= abs(a - b) and inner <= abs(c - d):
                ranges.append(inner)
                means.append(0.5 * (b + c))
                del stack[-3:-1]
            else:
                break
    return np.asarray(ranges), np.asarray(means), np.asarray(stack)


def _reversals_by_slot(series: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every row's rainflow reversals (rainflow 3.2's reversals on the row's non-NaN values), slot-major.

    Returns (reversals (C, N), counts (N,)): row n's reversals are reversals[:counts[n], n]. One pass
    over the C columns with numpy over the rows (columns of N values stay in cache): a run of equal
    values counts once; a value is a reversal when the slopes before and after it have opposite
    signs; the first value, and the last one of three or more, count too.
    """
    n_rows, n_cols = series.shape
    reversals = np.empty((n_cols, n_rows))
    flat = reversals.reshape(-1)
    present = ~np.isnan(series)
    n_present = np.count_nonzero(present, axis=1)
    # rainflow's x: the last value that differed from its predecessor, starting at the row's first
    # value (a reversal by rule); d_last: x minus the value before it (NaN: none yet)
    current = series[np.arange(n_rows), np.argmax(present, axis=1)] if n_cols else np.full(n_rows, np.nan)
    reversals[:1] = current
    counts = (n_present > 0).astype(np.int64)
    slope = np.full(n_rows, np.nan)
    for column, present_now in zip(np.ascontiguousarray(series.T), np.ascontiguousarray(present.T)):
        moved = np.not_equal(column, current)
        moved &= present_now  # a value (not NaN) that is not a repeat
        step = column - current
        turned = np.multiply(slope, step) < 0
        turned &= moved
        rows = np.flatnonzero(turned)  # x turned out a reversal
        if rows.size:
            flat[counts[rows] * n_rows + rows] = current[rows]
            counts[rows] += 1
        np.copyto(current, column, where=moved)
        np.copyto(slope, step, where=moved)
    rows = np.flatnonzero(n_present >= 3)
    if rows.size:  # rainflow's last value
        flat[counts[rows] * n_rows + rows] = series[rows, n_cols - 1 - np.argmax(present[rows, ::-1], axis=1)]
        counts[rows] += 1
    return reversals, counts


def rainflow_rows(series: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, ResidueRows]:
    """Full cycles and residue of every row of series (N, C), NaN entries skipped, all rows at once.

    Row n gives exactly what rainflow.reversals (rainflow 3.2) then count_full_cycles give on the
    row's non-NaN values. The reversals of all rows come first (_reversals_by_slot); then each
    row's stack takes them one by one, the j-th reversal of every row that has one at once. With
    a, b, c the top three of a stack and d the new reversal, b and c close a full cycle when
    |b - c| <= |a - b| and |b - c| <= |c - d|, and the check repeats on the shortened stack.
    Returns (cycle_row, ranges, means) with each row's cycles in closing order (rows interleaved),
    and the residue.
    """
    n_rows = series.shape[0]
    reversals, counts = _reversals_by_slot(series)
    order = np.argsort(-counts, kind="stable")  # longest first: the rows still taking reversals are a prefix
    counts_sorted = counts[order]
    longest = int(counts_sorted[0]) if n_rows else 0
    # Stacks, slot-major in that row order: element i at slot 3 + i above three NaN slots, so a
    # stack of fewer than three reads NaN for a, b or c and closes nothing.
    stack = np.empty((3 + longest, n_rows))
    stack[:3] = np.nan
    np.take(reversals[:longest], order, axis=1, out=stack[3:])
    flat = stack.reshape(-1)
    depth = np.minimum(counts_sorted, 3)
    taking = n_rows - np.cumsum(np.bincount(counts_sorted, minlength=longest + 1))  # rows with more than j reversals
    cycle_rows, ranges, means = [], [], []
    if longest > 3:
        # The top of each stack held as b, c, |a - b|, |b - c|: shifted on a push, re-read on a close.
        n = taking[3]
        b, c = stack[4, :n].copy(), stack[5, :n].copy()
        ab, bc = np.abs(stack[3, :n] - b), np.abs(b - c)
        column = np.arange(n)
    for j in range(3, longest):
        n = taking[j]
        d = stack[3 + j, :n]  # the pushes below rewrite only its own values in place
        cd = np.abs(c[:n] - d)
        rows = np.flatnonzero((bc[:n] <= ab[:n]) & (bc[:n] <= cd))
        while rows.size:
            cycle_rows.append(rows)
            ranges.append(bc[rows])
            means.append(0.5 * (b[rows] + c[rows]))
            depth[rows] -= 2
            top = depth[rows] * n_rows + rows
            new_a, new_b, new_c = flat[top], flat[top + n_rows], flat[top + 2 * n_rows]
            ab[rows] = new_ab = np.abs(new_a - new_b)
            bc[rows] = inner = np.abs(new_b - new_c)
            b[rows], c[rows] = new_b, new_c
            cd[rows] = outer = np.abs(new_c - d[rows])
            closing = inner <= new_ab
            closing &= inner <= outer
            rows = rows[closing]
        flat[(depth[:n] + 3) * n_rows + column[:n]] = d
        depth[:n] += 1
        ab[:n] = bc[:n]
        bc[:n] = cd
        b[:n] = c[:n]
        c[:n] = d

    rank = np.empty(n_rows, dtype=np.int64)
    rank[order] = np.arange(n_rows)
    residue_width = int(depth.max(initial=0))
    open_values = np.where(np.arange(residue_width)[:, None] < depth, stack[3:3 + residue_width], np.nan)

    def joined(parts, dtype):
        return np.concatenate(parts) if parts else np.empty(0, dtype=dtype)

    return (order[joined(cycle_rows, np.int64)], joined(ranges, float), joined(means, float),
            ResidueRows(open_values.T[rank], depth[rank]))


def _mean_c_rates(soc_trajectory: np.ndarray, dt_h: float, reference: float) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the mean charging and the mean discharging C-rate (|dSOC/dt| over the steps that
    move that way); the reference C-rate where there is none. NaN steps (unplugged) move neither way.

    The steps are taken on the flattened trajectory (one fast 1-D pass; the step across two rows is
    dropped) and summed along each row, so every row sum adds the same numbers in the same order as
    a sum over np.diff(soc_trajectory, axis=1) would.
    """
    n_rows, n_points = soc_trajectory.shape
    if n_rows * n_points == 0:
        return np.full(n_rows, reference), np.full(n_rows, reference)
    flat = np.ascontiguousarray(soc_trajectory).reshape(-1)
    rate = np.empty(flat.size)
    np.subtract(flat[1:], flat[:-1], out=rate[:-1])
    rate[-1] = np.nan
    rate /= dt_h
    in_row = np.ones(n_points)
    in_row[-1] = 0.0  # the last step of a row runs into the next row
    means = []
    for moving_rate in (np.fmax(rate, 0.0), np.fmax(-rate, 0.0)):  # fmax: NaN steps count as 0
        count = (moving_rate > 0).astype(float).reshape(n_rows, n_points) @ in_row  # exact integer counts
        total = moving_rate.reshape(n_rows, n_points)[:, :-1].sum(axis=-1)
        means.append(np.where(count > 0, total / np.maximum(count, 1.0), reference))
    return means[0], means[1]


def age_over_trajectory(soc_trajectory, state: AgingState, params: BatteryParams, dt_h: float = 1.0
                        ) -> tuple[np.ndarray, AgingState]:
    """SOH % after a SOC trajectory (N, T) and the cycle history to carry into the next one.

    NaN entries (EV unplugged, SOC unknown) are skipped, so the driving discharge between two days
    shows as the step from one day's last SOC to the next day's first. Cycles are counted by rainflow
    on the residue of earlier days plus this trajectory; each full cycle of depth DOD adds
    M1 / M(DOD, I_dis, I_ch) to w with M = H DOD^-kappa (I_dis/I_ref)^-gamma1 (I_ch/I_ref)^-gamma2,
    currents as C-rates averaged over this trajectory's charging / discharging steps. The returned SOH
    also counts the still-open residue as half cycles; the returned state keeps them open.
    All EVs are counted at once (rainflow_rows); the result equals rainflow.reversals then
    count_full_cycles on each EV's residue + trajectory.
    """
    soc_trajectory = np.asarray(soc_trajectory, dtype=float)
    if soc_trajectory.ndim != 2 or soc_trajectory.shape[0] != state.n_ev:
        raise ValueError(f"age_over_trajectory: soc_trajectory shape {soc_trajectory.shape} must be "
                         f"(N, T) with N = {state.n_ev} EVs of the ageing state")
    # fmin/fmax skip NaN in one pass; only when they leave [0, 1] are the finite values looked at
    # (infinite entries are not checked, as before).
    if soc_trajectory.size and not (np.fmin.reduce(soc_trajectory, axis=None) >= 0.0
                                    and np.fmax.reduce(soc_trajectory, axis=None) <= 1.0):
        finite = soc_trajectory[np.isfinite(soc_trajectory)]
        if finite.size and (finite.min() < 0.0 or finite.max() > 1.0):
            raise ValueError(f"age_over_trajectory: SOC values must lie in [0, 1], got [{finite.min()}, {finite.max()}]")

    charge_rate, discharge_rate = _mean_c_rates(soc_trajectory, dt_h, params.reference_c_rate)
    current_factor = ((discharge_rate / params.reference_c_rate) ** params.discharge_rate_exponent_gamma1
                      * (charge_rate / params.reference_c_rate) ** params.charge_rate_exponent_gamma2)
    efc_per_depth = params.cycle_constant_m1 * current_factor / params.cycle_life_h

    previous_residue = state.residue if isinstance(state.residue, ResidueRows) else ResidueRows.from_rows(state.residue)
    # The residue's NaN padding is skipped like unplugged slots: each row reads residue, then the day.
    series = (np.concatenate([previous_residue.values, soc_trajectory], axis=1) if previous_residue.values.shape[1]
              else soc_trajectory)  # no open reversals (the initial state): the day alone, uncopied
    closed_ev, closed_range, closed_mean, residue = rainflow_rows(series)
    # The residue read as half cycles, EV by EV in order (as bincount sums them).
    # Pairs of neighbours on the flattened residue (1-D passes); a row's last pair runs into the next row.
    width = residue.values.shape[1]
    open_pair = (np.arange(width)[None, :] + 1 < residue.lengths[:, None]).reshape(-1)[:-1]
    flat_residue = residue.values.reshape(-1)
    open_ev = np.flatnonzero(open_pair) // width
    later, earlier = flat_residue[1:][open_pair], flat_residue[:-1][open_pair]
    open_range = np.abs(later - earlier)
    open_mean = 0.5 * (later + earlier)

    def efc_sums(ev, depth, mean, weight):
        efc = weight * efc_per_depth[ev] * depth**params.dod_exponent_kappa
        return tuple(np.bincount(ev, weights=values, minlength=state.n_ev) for values in (efc, efc * mean, efc * depth))

    w_new, average_new, swing_new = efc_sums(closed_ev, closed_range, closed_mean, 1.0)
    w_open, open_average, open_swing = efc_sums(open_ev, open_range, open_mean, 0.5)  # half cycles
    w_previous = state.equivalent_full_cycles.astype(float)
    w_closed = w_previous + w_new
    weighted_average = w_previous * state.soc_average + average_new
    weighted_swing = w_previous * state.soc_swing + swing_new

    new_state = AgingState(
        equivalent_full_cycles=w_closed,
        soc_average=np.divide(weighted_average, w_closed, out=state.soc_average.astype(float).copy(), where=w_closed > 0),
        soc_swing=np.divide(weighted_swing, w_closed, out=state.soc_swing.astype(float).copy(), where=w_closed > 0),
        residue=residue,
    )
    w_total = w_closed + w_open
    safe_total = np.where(w_total > 0, w_total, 1.0)
    soc_average = np.where(w_total > 0, (weighted_average + open_average) / safe_total, new_state.soc_average)
    soc_swing = np.where(w_total > 0, (weighted_swing + open_swing) / safe_total, new_state.soc_swing)
    return saxena_soh_pct(soc_average, soc_swing, w_total), new_state
