"""One day of the model as every graph node holds it: the sampled scenario plus the constants and
envelopes its per-slot steps need (DayModel), built from (config, seed) or read from a day file.

The scenario sampling is deterministic (scenario.sample_scenario), so every process that builds the
day of (config, seed) gets the same EV population, sessions and profiles without shipping them over
topics. Loading a config imports the field libraries behind the profiles (pandas, pvlib, demandlib:
~3 s and ~120 MB per process), so `v2g bringup` builds the day once and hands every node a day file
(save_day / load_day: numpy .npz plus JSON of the scalar parameters).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from v2g_ros.core import battery, envelopes
from v2g_ros.core.pos.params import PosParams
from v2g_ros.core.scenario import CostParams, Fleet, GridParams, Scenario, sample_scenario
from v2g_ros.core.time_axis import Profiles, TimeAxis

if TYPE_CHECKING:  # a node reading a day file imports no config (nor the profile builder behind it)
    from v2g_ros.core.config import V2GConfig

PROFILE_ARRAYS = ("base_load_kw", "pv_kw", "wind_kw", "tariff_per_kwh", "history_grid_load_kw")
FLEET_ARRAYS = ("ev_id", "eva_index", "arrival_slot", "departure_slot", "soc_arrival", "soc_departure_target",
                "capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw", "soc_min", "soc_max")
DAY_ARRAYS = ("e_min_kwh", "e_max_kwh", "arrival_energy_kwh", "initial_soh_pct", "initial_equivalent_full_cycles")


@dataclass
class DayModel:
    """One sampled day plus the model constants every node needs."""

    scenario: Scenario
    battery_params: battery.BatteryParams
    pos_params: PosParams
    e_min_kwh: np.ndarray  # (N, K+1) safety envelopes, NaN outside [arrival, departure]
    e_max_kwh: np.ndarray
    arrival_energy_kwh: np.ndarray  # (N,)
    initial_soh_pct: np.ndarray  # (N,)
    initial_equivalent_full_cycles: np.ndarray  # (N,)

    @property
    def n_slots(self) -> int:
        return self.scenario.time.n_slots

    @property
    def dt_h(self) -> float:
        return self.scenario.time.slot_hours

    @property
    def n_eva(self) -> int:
        return self.scenario.n_eva

    def ev_index_of_eva(self, eva_id: int) -> np.ndarray:
        return np.flatnonzero(self.scenario.fleet.eva_index == eva_id)

    # Per-day lookups the agents read every slot, computed at the first.
    @cached_property
    def ev_id_order(self) -> np.ndarray:
        """np.argsort of the fleet's ev_id: the sorter for finding EVs by id (np.searchsorted)."""
        return np.argsort(self.scenario.fleet.ev_id)

    @cached_property
    def enrolled_per_eva(self) -> np.ndarray:
        """(n_eva,) the EVs enrolled in each EVA."""
        return np.bincount(self.scenario.fleet.eva_index, minlength=self.n_eva)


def save_day(day: DayModel, path: str | Path) -> None:
    """Write a DayModel as .npz: the arrays, and the scalar parameters as JSON text."""
    scenario = day.scenario
    meta = {"time": asdict(scenario.time), "grid": asdict(scenario.grid), "costs": asdict(scenario.costs),
            "n_eva": scenario.n_eva, "eta_charge": scenario.eta_charge, "eta_discharge": scenario.eta_discharge,
            "seed": scenario.seed, "battery": asdict(day.battery_params), "pos": asdict(day.pos_params),
            "profiles_source": scenario.profiles.source}
    arrays = {f"fleet_{name}": getattr(scenario.fleet, name) for name in FLEET_ARRAYS}
    arrays.update({f"profiles_{name}": getattr(scenario.profiles, name) for name in PROFILE_ARRAYS})
    arrays.update({name: getattr(day, name) for name in DAY_ARRAYS})
    np.savez(path, meta_json=np.array(json.dumps(meta, default=str)), **arrays)


def load_day(path: str | Path) -> DayModel:
    """Read a day file of save_day (no config, hence no field-library imports)."""
    with np.load(path) as data:
        expected = [f"fleet_{n}" for n in FLEET_ARRAYS] + [f"profiles_{n}" for n in PROFILE_ARRAYS] + list(DAY_ARRAYS)
        missing = [name for name in expected + ["meta_json"] if name not in data]
        if missing:
            raise ValueError(f"day file {path}: arrays {missing} missing (not written by slot_steps.save_day?)")
        meta = json.loads(str(data["meta_json"]))
        fleet = Fleet(**{name: data[f"fleet_{name}"] for name in FLEET_ARRAYS})
        profiles = Profiles(**{name: data[f"profiles_{name}"] for name in PROFILE_ARRAYS},
                            source=meta["profiles_source"])
        day_arrays = {name: data[name] for name in DAY_ARRAYS}
    scenario = Scenario(time=TimeAxis(**meta["time"]), fleet=fleet, profiles=profiles, grid=GridParams(**meta["grid"]),
                        costs=CostParams(**meta["costs"]), n_eva=meta["n_eva"], eta_charge=meta["eta_charge"],
                        eta_discharge=meta["eta_discharge"], seed=meta["seed"])
    return DayModel(scenario=scenario,
                    battery_params=battery.BatteryParams.from_dict(meta["battery"], source=f"day file {path}: battery"),
                    pos_params=PosParams.from_dict(meta["pos"]), **day_arrays)


def build_day(config: V2GConfig, seed: int) -> DayModel:
    """The day of (config, seed): sample_scenario plus the envelopes and initial battery ages."""
    scenario = sample_scenario(config, seed)
    fleet = scenario.fleet
    params = config.battery_params
    # The envelopes the online safety layer enforces (env.py uses the same): the lower one is
    # raised so the fleet's forced charging fits the transformer headroom, so it needs the whole fleet.
    e_min, e_max = envelopes.safety_envelopes_kwh(fleet, scenario.time, scenario.profiles.net_exogenous_kw(),
                                                  scenario.grid.transformer_limit_kw, scenario.eta_charge,
                                                  scenario.eta_discharge)
    aging = battery.initial_aging_state(fleet.n_ev, params)
    initial_soh = battery.saxena_soh_pct(aging.soc_average, aging.soc_swing, aging.equivalent_full_cycles)
    return DayModel(scenario=scenario, battery_params=params, pos_params=config.pos_params,
                    e_min_kwh=e_min, e_max_kwh=e_max,
                    arrival_energy_kwh=fleet.soc_arrival * fleet.capacity_kwh,
                    initial_soh_pct=initial_soh,
                    initial_equivalent_full_cycles=aging.equivalent_full_cycles.copy())
