"""The day's time axis (K slots from start_hour, and HISTORY_SLOTS slots of history before slot 0
that the observations and the grid state carry) and the exogenous series on it (Profiles; built by
v2g_ros.core.profiles). Conventions in v2g_ros/core/scenario.py. numpy only: every process imports
this, the field libraries behind the profile builder stay out of the graph's nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

HISTORY_SLOTS = 24  # grid-load history before slot 0: the agents' 24 observed loads P^{k-23..k}


@dataclass(frozen=True)
class TimeAxis:
    start_hour: int = 15
    n_slots: int = 20
    slot_hours: float = 1.0

    def slot_labels(self) -> list[str]:
        """Clock labels of the slots' start times, e.g. '15:00'."""
        return [f"{int(self.start_hour + k * self.slot_hours) % 24:02d}:00" for k in range(self.n_slots)]


@dataclass
class Profiles:
    """Exogenous per-slot series, each of shape (K,), plus the 24 h before the day for observations."""

    base_load_kw: np.ndarray
    pv_kw: np.ndarray  # generation, >= 0
    wind_kw: np.ndarray  # generation, >= 0
    tariff_per_kwh: np.ndarray  # TOU tariff c^k ($/kWh)
    history_grid_load_kw: np.ndarray  # (24,) grid load P before slot 0, oldest first
    source: dict = field(default_factory=dict)  # provenance: library, file, site, date, scaling

    def net_exogenous_kw(self) -> np.ndarray:
        """P_base - P_pv - P_wt: the grid load without any EV."""
        return self.base_load_kw - self.pv_kw - self.wind_kw
