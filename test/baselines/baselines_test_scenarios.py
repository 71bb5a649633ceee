"""Small hand-built Scenario objects for the baseline and evaluation tests (no config needed)."""

from __future__ import annotations

import numpy as np

from v2g_ros.core.scenario import CostParams, Fleet, GridParams, Scenario
from v2g_ros.core.time_axis import Profiles, TimeAxis


def make_scenario(
    arrival_slot, departure_slot, soc_arrival, soc_target, capacity_kwh, p_max_kw,
    base_load_kw, pv_kw=None, wind_kw=None, tariff=None, transformer_kva=4000.0, tie_line_min_kw=0.0,
    eta=0.95, soc_min=0.2, soc_max=0.9, seed=7,
) -> Scenario:
    n_slots = len(base_load_kw)
    n_ev = len(arrival_slot)

    def as_array(value):
        return np.broadcast_to(np.asarray(value, dtype=float), (n_ev,)).copy()

    fleet = Fleet(
        ev_id=np.arange(n_ev, dtype=np.int64) + 100,
        eva_index=np.arange(n_ev, dtype=np.int64) % 2,
        arrival_slot=np.asarray(arrival_slot, dtype=np.int64),
        departure_slot=np.asarray(departure_slot, dtype=np.int64),
        soc_arrival=as_array(soc_arrival),
        soc_departure_target=as_array(soc_target),
        capacity_kwh=as_array(capacity_kwh),
        p_charge_max_kw=as_array(p_max_kw),
        p_discharge_max_kw=as_array(p_max_kw),
        soc_min=as_array(soc_min),
        soc_max=as_array(soc_max),
    )
    zeros = np.zeros(n_slots)
    profiles = Profiles(
        base_load_kw=np.asarray(base_load_kw, dtype=float),
        pv_kw=zeros if pv_kw is None else np.asarray(pv_kw, dtype=float),
        wind_kw=zeros if wind_kw is None else np.asarray(wind_kw, dtype=float),
        tariff_per_kwh=np.linspace(1.0, 0.3, n_slots) if tariff is None else np.asarray(tariff, dtype=float),
        history_grid_load_kw=np.full(24, float(np.mean(base_load_kw))),
    )
    return Scenario(
        time=TimeAxis(start_hour=15, n_slots=n_slots, slot_hours=1.0),
        fleet=fleet,
        profiles=profiles,
        grid=GridParams(transformer_kva=transformer_kva, power_factor=0.8, tie_line_min_kw=tie_line_min_kw),
        costs=CostParams(),
        n_eva=2,
        eta_charge=eta,
        eta_discharge=eta,
        seed=seed,
    )


def random_scenario(seed: int, n_ev: int = 12, n_slots: int = 10) -> Scenario:
    """A random evening-to-morning day with reachable targets and a non-binding-but-present grid limit."""
    rng = np.random.default_rng(seed)
    arrival = rng.integers(0, n_slots // 2, n_ev)
    departure = np.minimum(arrival + rng.integers(n_slots // 2, n_slots, n_ev), n_slots)
    hours = np.arange(n_slots)
    base = 40.0 + 25.0 * np.exp(-0.5 * ((hours - 2.0) / 1.5) ** 2) + rng.uniform(0, 5, n_slots)
    pv = np.maximum(0.0, 10.0 * np.cos((hours - 0.0) / 3.0)) * (hours < 4)
    tariff = np.where((hours >= 1) & (hours <= 5), 1.0, 0.3) + rng.uniform(0, 0.05, n_slots)
    return make_scenario(
        arrival, departure, rng.uniform(0.3, 0.6, n_ev), rng.uniform(0.8, 0.85, n_ev), 24.0, 6.0,
        base, pv_kw=pv, tariff=tariff, transformer_kva=(base.max() + 6.0 * n_ev) / 0.8, seed=seed,
    )


def sample_random_day(config, seed: int) -> Scenario:
    """random_scenario as a sample_scenario(config, seed) stand-in; module-level so worker processes can load it."""
    return random_scenario(seed)


class FailingOnSeed:
    """A strategy (picklable) that charges nothing, except on `seed`, where it fails like a solver would."""

    def __init__(self, seed: int):
        self.seed = seed

    def __call__(self, scenario: Scenario):
        from v2g_ros.core.baselines import StrategyError
        from v2g_ros.core.evaluation import StrategyDay

        if scenario.seed == self.seed:
            raise StrategyError("failing", scenario.seed, "solver returned status 'infeasible'")
        return StrategyDay(np.zeros((scenario.fleet.n_ev, scenario.time.n_slots)))
