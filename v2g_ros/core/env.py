"""The multi-agent CMDP of the paper (Section III-A) vectorised over B parallel days.

Agents are the EVAs. One step is one slot k (K = 20 per day); per step and day:
1. Observation of agent g, of the kind given at construction (core/observation.py): `paper`, the 28
   raw numbers of Sec. III-A (the 24 grid loads P^{k-23..k}: the 23 realised ones before slot k and,
   for slot k itself, the exogenous load P_base - P_pv - P_wt the slot will see before the EVAs act;
   E^k_g, sigma^2_k of those 24 loads, c^k and |E^k_g - E^{k-1}_g|, with E^k_g the battery energy
   (kWh) of EVA g's EVs plugged in during slot k and |E^k - E^{k-1}| the energy EVA g moved during
   slot k-1; docs/model.md), or `scale_free`, the dimensionless vector of observation.py.
2. Action a_g in [-1, 1] maps linearly onto an interval of the action range given at construction:
   `sop` (the paper's), eq. (7)'s limits [P_min_g, P_max_g] = the sums of the plugged-in EVs'
   grid-side SOP limits (battery.sop_limits_kw over one slot, divided by eta_ch / times eta_dis to
   the grid side, capped by the charger); `feasible`, the safety layer's interval of step 3 (every
   action in [-1, 1] then keeps the envelopes and eqs. 5 and 7; only eq. 6 may still cut).
   Out-of-range actions map past the interval's ends. With the action reference `flat_load` (a
   scale-free observation only) the action applied is clip(a_ref + a_g, -1, 1), a_ref the flat-load
   rule's action (observation.reference_action): the policy learns a correction to that rule.
3. Safety layer (v2g_ros.core.safety): projection onto the feasible set of eqs. (5)-(7) and every
   EV's envelope (lower envelopes raised by envelopes.grid_aware_lower_envelope_kwh so later forced
   charging fits the transformer); the cost is that of the unprojected power.
4. Allocation of each EVA's power over its EVs by the PoS engineer's allocator (eqs. 18-24):
   allocate_grouped_from_intervals on the intervals of step 3, allocate_grouped's result bit for bit.
5. Energies by battery.apply_power_kwh; at the end of the day the SOH by battery.age_over_trajectory.
Reward (B,): the dense training reward of objective.py (per-step share of -(F1+F2+F3)/scale, the
day's sum exact), scale = config reward.scale, or with reward_scale "zero_day" each day's own
|F1 + F2 + F3| of doing nothing (every EVA asking 0 kW; at least MIN_DAY_SCALE_FRACTION of alpha
P_lim^2), so doing nothing returns -1 on every day and days of any size weigh alike; info carries
F1, F2, F3, sigma^2 and the paper's 1/(F1+F2+F3) at the last step.
done is True after the K-th step (a time limit); step() after that raises until reset().
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np

from v2g_ros.core import battery, objective, observation
from v2g_ros.core import scenario as scenario_module
from v2g_ros.core.envelopes import ev_power_intervals_kw, safety_envelopes_by_boundary_kwh
from v2g_ros.core.observation import row_variance
from v2g_ros.core.pos.allocation import allocate_grouped_from_intervals
from v2g_ros.core.safety import eva_power_interval_kw, project_eva_power
from v2g_ros.core.scenario import Scenario
from v2g_ros.core.time_axis import HISTORY_SLOTS

OBS_DIM = observation.PAPER_OBS_DIM
# paper global state: 24 loads, sigma^2, c^k, k/K, then per agent 7 numbers (see global_state)
GLOBAL_FIXED_DIM = HISTORY_SLOTS + 3
GLOBAL_PER_AGENT = 7
# scale-free global state: the common block, then every agent's extensive and derived blocks
SCALE_FREE_GLOBAL_PER_AGENT = observation.SCALE_FREE_OBS_DIM - len(observation.COMMON_FEATURES)

DaySampler = Callable[[int, int], Sequence[Scenario]]  # (seed, n_days) -> days sharing one EV population
ACTION_RANGES = ("sop", "feasible")
REWARD_SCALES = ("fixed", "zero_day")
# Floor of a day's reward scale as a fraction of alpha P_lim^2 (102 $ on the paper's feeder, where
# alpha P_lim^2 = 0.01 * 3200^2): a day whose doing-nothing cost is near 0 (negative prices) keeps a finite scale.
MIN_DAY_SCALE_FRACTION = 1e-3


class EnvError(RuntimeError):
    """Misuse of the environment (wrong action shape, step after the day ended)."""


def _stack(scenarios: Sequence[Scenario], get) -> np.ndarray:
    return np.stack([np.asarray(get(s), dtype=float) for s in scenarios])


def draw_day_seeds(rng: np.random.Generator, n_days: int) -> np.ndarray:
    """The scenario seeds of one reset's B days, drawn from the env's generator (reset uses this)."""
    return rng.integers(0, 2**63 - 1, size=n_days)


class V2GVecEnv:
    """B parallel days of the 4-EVA CMDP (contract in the helper brief and docs/model.md)."""

    def __init__(self, config, n_days: int = 1, seed: int = 0, scenarios: Sequence[Scenario] | None = None,
                 observation_kind: str = "paper", day_sampler: DaySampler | None = None, action_range: str = "sop",
                 reward_scale: str = "fixed", action_reference: str = "none"):
        """n_days days per reset: from `day_sampler(seed, n_days)` when given (seeds drawn from `seed`),
        else sampled from config (sample_scenario); or, when `scenarios` is given, always those days
        (B = len(scenarios)). Agents observe `observation_kind` (core/observation.py); actions map onto
        `action_range`, as corrections to `action_reference` (observation.reference_action; a scale-free
        observation only); rewards are scaled by `reward_scale` (module docstring)."""
        from v2g_ros.core.scenario import sample_scenario

        observation.check_kind(observation_kind)
        if action_range not in ACTION_RANGES:
            raise EnvError(f"action_range = {action_range!r}: must be one of {', '.join(ACTION_RANGES)}")
        if reward_scale not in REWARD_SCALES:
            raise EnvError(f"reward_scale = {reward_scale!r}: must be one of {', '.join(REWARD_SCALES)}")
        if action_reference not in observation.ACTION_REFERENCES:
            raise EnvError(f"action_reference = {action_reference!r}: must be one of "
                           f"{', '.join(observation.ACTION_REFERENCES)}")
        if action_reference != "none" and observation_kind != "scale_free":
            raise EnvError(f"action_reference = {action_reference!r} reads the scale-free observation: "
                           f"observation = {observation_kind!r} has no forecast to read")
        self.action_range = action_range
        self.action_reference = action_reference
        self._reference_action = None  # (B, G) a_ref of the slot just observed
        self.reward_scale_kind = reward_scale
        self.config = config
        self.battery_params = config.battery_params
        self.reward_scale = config.reward.scale
        self.observation_kind = observation_kind
        self.obs_dim = observation.observation_dim(observation_kind)
        self._fixed_scenarios = list(scenarios) if scenarios is not None else None
        self._sample = sample_scenario
        self._day_sampler = day_sampler
        self._profiles = None
        self.n_days = len(self._fixed_scenarios) if self._fixed_scenarios is not None else int(n_days)
        if self.n_days < 1:
            raise EnvError(f"n_days = {n_days!r}: must be >= 1")
        self.n_agents = config.n_eva
        if observation_kind == "paper":
            self.global_state_dim = GLOBAL_FIXED_DIM + GLOBAL_PER_AGENT * self.n_agents
        else:
            self.global_state_dim = len(observation.COMMON_FEATURES) + SCALE_FREE_GLOBAL_PER_AGENT * self.n_agents
        self._rng = np.random.default_rng(seed)
        self._k = None
        self.scenarios: list[Scenario] = []

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if self._fixed_scenarios is not None:
            scenarios = self._fixed_scenarios
        elif self._day_sampler is not None:
            scenarios = self._day_sampler(int(draw_day_seeds(self._rng, 1)[0]), self.n_days)
        else:
            day_seeds = draw_day_seeds(self._rng, self.n_days)
            if self._profiles is None:  # the configured day's profiles, looked up once (sample_scenario's default)
                self._profiles = scenario_module.scenario_profiles(self.config)
            scenarios = [self._sample(self.config, int(s), profiles=self._profiles) for s in day_seeds]
        self._load_days(scenarios)
        if self.reward_scale_kind == "zero_day":
            self.reward_scale = self._zero_power_day_scale(scenarios)
        return self._observe()

    def _zero_power_day_scale(self, scenarios: Sequence[Scenario]) -> np.ndarray:
        """(B,) each day's |F1 + F2 + F3| with every EVA asking 0 kW, floored (module docstring)."""
        zero = V2GVecEnv(self.config, scenarios=scenarios)
        zero.reset()
        info = {}
        for _ in range(zero.n_slots):
            *_, info = zero.step_power_kw(np.zeros((zero.n_days, zero.n_agents)))
        floor = MIN_DAY_SCALE_FRACTION * self.costs.alpha_per_kw2 * self.grid.transformer_limit_kw ** 2
        return np.maximum(np.abs(np.asarray(info["objective_total"], dtype=float)), floor)

    def _load_days(self, scenarios: Sequence[Scenario]):
        first = scenarios[0]
        n_ev = first.fleet.n_ev
        for s in scenarios:
            if s.fleet.n_ev != n_ev or not np.array_equal(s.fleet.eva_index, first.fleet.eva_index) or s.n_eva != self.n_agents:
                raise EnvError("all parallel days must share the EV population (N and EVA assignment)")
        self.scenarios = list(scenarios)
        self.time = first.time
        self.dt_h = first.time.slot_hours
        self.n_slots = first.time.n_slots
        self.eta_charge, self.eta_discharge = first.eta_charge, first.eta_discharge
        self.grid = first.grid
        self.costs = first.costs
        if getattr(self, "eva_index", None) is None or not np.array_equal(self.eva_index, first.fleet.eva_index):
            self.eva_index = first.fleet.eva_index
            self.eva_one_hot = (self.eva_index[:, None] == np.arange(self.n_agents)[None, :]).astype(float)
        fleets = [s.fleet for s in scenarios]
        # One (name, B, N) block per dtype: each [i] is a C-ordered (B, N) array, as np.stack gives.
        self.arrival_slot, self.departure_slot = np.array([[f.arrival_slot for f in fleets], [f.departure_slot for f in fleets]])
        (self.capacity_kwh, self.charger_charge_kw, self.charger_discharge_kw, self.soc_min, self.soc_max, soc_arrival,
         soc_departure_target) = np.array([[np.asarray(getattr(f, name), dtype=float) for f in fleets] for name in (
             "capacity_kwh", "p_charge_max_kw", "p_discharge_max_kw", "soc_min", "soc_max", "soc_arrival",
             "soc_departure_target")])
        self.target_kwh = soc_departure_target * self.capacity_kwh
        self._pack_cells = battery.pack_cells(self.capacity_kwh, self.battery_params)  # fixed per day: once per reset
        stacked = SimpleNamespace(arrival_slot=self.arrival_slot, departure_slot=self.departure_slot,
                                  capacity_kwh=self.capacity_kwh, p_charge_max_kw=self.charger_charge_kw,
                                  p_discharge_max_kw=self.charger_discharge_kw, soc_min=self.soc_min, soc_max=self.soc_max,
                                  soc_arrival=soc_arrival, soc_departure_target=soc_departure_target)
        self.exogenous_kw = _stack(scenarios, lambda s: s.profiles.net_exogenous_kw())  # (B, K)
        # Per-day constants of every slot, laid out slot-major so each step reads contiguous blocks:
        # the envelope at each boundary (K+1, 2, B, N; the lower bound raised so later forced charging
        # fits the transformer, eq. 6) and the plugged-in mask of each slot (K, B, N).
        self._envelope_by_boundary = np.empty((first.time.n_slots + 1, 2) + self.arrival_slot.shape)
        safety_envelopes_by_boundary_kwh(stacked, first.time, self.exogenous_kw, self.grid.transformer_limit_kw,
                                         self.eta_charge, self.eta_discharge, out=self._envelope_by_boundary)
        self.e_min, self.e_max = np.moveaxis(self._envelope_by_boundary, 0, -1)  # (B, N, K+1) views
        slots = np.arange(first.time.n_slots)[:, None, None]
        self._plugged_by_slot = (slots >= self.arrival_slot) & (slots < self.departure_slot)
        self.renewable_kw = _stack(scenarios, lambda s: s.profiles.pv_kw + s.profiles.wind_kw)
        self.tariff = _stack(scenarios, lambda s: s.profiles.tariff_per_kwh)
        self.day_context = observation.DayContext(
            exogenous_kw=self.exogenous_kw, tariff_per_kwh=self.tariff,
            transformer_limit_kw=self.grid.transformer_limit_kw, alpha_per_kw2=self.costs.alpha_per_kw2,
            start_hour=first.time.start_hour, slot_hours=self.dt_h, fleet_size=np.full(self.n_days, n_ev),
            round_trip_efficiency=np.array([s.eta_charge * s.eta_discharge for s in scenarios]))
        self._tariff_tilt = observation.tariff_tilt(self.day_context)
        self._discharge_band = observation.discharge_band(self.day_context)
        self.enrolled_count = np.broadcast_to(self.eva_one_hot.sum(axis=0), (self.n_days, self.n_agents))
        arrival_energy = soc_arrival * self.capacity_kwh
        self.energy_kwh = arrival_energy.copy()
        b, n, k_slots = self.n_days, n_ev, self.n_slots
        # Stored slot-major, (K+1, B, N) and (K, B, N), so each step writes one contiguous block;
        # energy_trajectory (B, N, K+1) and ev_power_kw (B, N, K) are views in the documented layout.
        self._energy_by_boundary = np.empty((k_slots + 1, b, n))
        self._energy_by_boundary[0] = arrival_energy
        self._ev_power_by_slot = np.zeros((k_slots, b, n))
        self.energy_trajectory = np.moveaxis(self._energy_by_boundary, 0, -1)
        self.ev_power_kw = np.moveaxis(self._ev_power_by_slot, 0, -1)
        self.eva_power_kw = np.zeros((b, self.n_agents, k_slots))
        self.eva_battery_power_kw = np.zeros((b, self.n_agents, k_slots))
        self.costs_history = np.zeros((b, k_slots, self.n_agents))
        self.tracking_error_history = np.zeros((b, k_slots, self.n_agents))
        self.load_history = np.concatenate([_stack(scenarios, lambda s: s.profiles.history_grid_load_kw),
                                            np.zeros((b, k_slots))], axis=1)  # (B, 24 + K)
        self.eva_energy_moved_kwh = np.zeros((b, self.n_agents))
        required = np.maximum(self.target_kwh - arrival_energy, 0.0).sum(axis=1) / self.eta_charge
        self.reference_load_kw = self.exogenous_kw.mean(axis=1) + required / (k_slots * self.dt_h)
        if getattr(self, "_initial_aging_shape", None) != (b, n):
            # Every day starts from the paper's initial state (w = 50): build it once per shape.
            self.aging_state = battery.initial_aging_state(b * n, self.battery_params)
            self.soh_before_pct = battery.saxena_soh_pct(self.aging_state.soc_average, self.aging_state.soc_swing,
                                                         self.aging_state.equivalent_full_cycles).reshape(b, n)
            self._initial_aging_shape = (b, n)
        self._k = 0
        self._prepare_slot()

    # ------------------------------------------------------------------ per-slot limits
    def _prepare_slot(self):
        """Plugged mask, SOP/charger limits and the per-EV/per-EVA feasible intervals of slot k."""
        k = self._k
        if k >= self.n_slots:
            return
        self.plugged = self._plugged_by_slot[k]
        any_plugged = bool(self.plugged.any())
        if not any_plugged:  # no EV plugged in (the last slot): every limit and interval is 0
            self.p_charge_kw = np.zeros(self.plugged.shape)
            self.p_discharge_kw = np.zeros(self.plugged.shape)
        else:
            soc = (self.energy_kwh / self.capacity_kwh).clip(0.0, 1.0)
            sop_charge, sop_discharge = battery.sop_limits_of_pack_kw(soc, self._pack_cells, self.battery_params,
                                                                      self.dt_h, self.soc_min, self.soc_max,
                                                                      soc_in_unit_interval=True)
            # battery-side SOP to grid side: charging p gives eta_ch p to the battery; discharging takes |p| / eta_dis.
            self.p_charge_kw = np.where(self.plugged, np.minimum(self.charger_charge_kw, sop_charge / self.eta_charge), 0.0)
            self.p_discharge_kw = np.where(self.plugged,
                                           np.minimum(self.charger_discharge_kw, sop_discharge * self.eta_discharge), 0.0)
        self.sop_low_kw = -(self.p_discharge_kw @ self.eva_one_hot)  # eq. (7)
        self.sop_high_kw = self.p_charge_kw @ self.eva_one_hot
        # Per-EV [low, high] with the SOP limits and with infinite ones (rows 2-3), computed once for
        # the safety layer and the allocator.
        if any_plugged:
            self._ev_intervals_kw = ev_power_intervals_kw(self.energy_kwh, self._envelope_by_boundary[k + 1], self.p_charge_kw,
                                                          self.p_discharge_kw, self.plugged, self.eta_charge, self.eta_discharge,
                                                          self.dt_h)
        else:
            self._ev_intervals_kw = np.zeros((4,) + self.plugged.shape)
        self.eva_low_kw, self.eva_high_kw = eva_power_interval_kw(self._ev_intervals_kw[0], self._ev_intervals_kw[1],
                                                                  self.eva_one_hot)

    # ------------------------------------------------------------------ observations
    def _eva_energy_kwh(self) -> np.ndarray:
        present = self.plugged if self._k < self.n_slots else np.zeros_like(self.energy_kwh, dtype=bool)
        return (self.energy_kwh * present) @ self.eva_one_hot

    def _load_window(self) -> np.ndarray:
        k = self._k
        if k < self.n_slots:
            past = self.load_history[:, k + 1:k + HISTORY_SLOTS]
            return np.concatenate([past, self.exogenous_kw[:, k:k + 1]], axis=1)
        return self.load_history[:, k:k + HISTORY_SLOTS]

    def _observe(self) -> np.ndarray:
        window = self._load_window()  # (B, 24)
        if self.observation_kind == "paper":
            tariff = self.tariff[:, min(self._k, self.n_slots - 1)]
            return observation.paper_observation(window, tariff, self._eva_energy_kwh(), self.eva_energy_moved_kwh)
        obs = observation.scale_free_observation(self.day_context, self._k, window, self._group_state())
        deadline = self._deadline_inputs() if self.action_reference == "deadline_flat" else None
        self._reference_action = observation.reference_action(obs, self.action_reference, self.action_range, deadline)
        return obs

    def _group_state(self) -> observation.GroupState:
        """Each EVA's sums for the scale-free observation (zeros once the day is over)."""
        done = self._k >= self.n_slots
        present = self.plugged if not done else np.zeros_like(self.energy_kwh, dtype=bool)
        zeros = np.zeros((self.n_days, self.n_agents))
        return observation.GroupState(
            sop_low_kw=zeros if done else self.sop_low_kw, sop_high_kw=zeros if done else self.sop_high_kw,
            feasible_low_kw=zeros if done else self.eva_low_kw, feasible_high_kw=zeros if done else self.eva_high_kw,
            energy_kwh=self._eva_energy_kwh(), plugged_capacity_kwh=(self.capacity_kwh * present) @ self.eva_one_hot,
            energy_needed_kwh=self._energy_needed_kwh(present), energy_moved_kwh=self.eva_energy_moved_kwh,
            plugged_count=present.astype(float) @ self.eva_one_hot, enrolled_count=self.enrolled_count)

    def _deadline_inputs(self) -> observation.DeadlineInputs:
        """Each EVA's plugged EVs' needs by departure and horizon, and the day's tariff tilt (observation.deadline_inputs)."""
        present = self.plugged if self._k < self.n_slots else np.zeros_like(self.energy_kwh, dtype=bool)
        return observation.deadline_inputs(self._ev_need_kwh(present), present, self.departure_slot, self._k, self.eva_one_hot,
                                           self.grid.transformer_limit_kw * self.dt_h, self._tariff_tilt,
                                           self._discharge_band)

    def _ev_need_kwh(self, present: np.ndarray) -> np.ndarray:
        """(B, N) battery energy each present EV still needs for its departure target (kWh; 0 when absent)."""
        return np.maximum(self.target_kwh - self.energy_kwh, 0.0) * present

    def _energy_needed_kwh(self, present: np.ndarray) -> np.ndarray:
        """(B, G) battery energy the present EVs still need for their departure targets (kWh)."""
        return self._ev_need_kwh(present) @ self.eva_one_hot

    def global_state(self) -> np.ndarray:
        """(B, global_state_dim) float32 for the critics. Paper observation: the 24 loads, sigma^2, c^k,
        k/K, then per agent E^k, |E^k - E^(k-1)|, eq. (7) limits (2), the feasible interval of the
        safety layer (2) and the battery energy its present EVs still need for their targets (kWh).
        Scale-free: the common block, then every agent's extensive and derived blocks."""
        window = self._load_window()
        k = self._k
        if self.observation_kind == "scale_free":
            obs = observation.scale_free_observation(self.day_context, k, window, self._group_state())
            common = len(observation.COMMON_FEATURES)
            return np.concatenate([obs[:, 0, :common], obs[:, :, common:].reshape(self.n_days, -1)], axis=1)
        done = k >= self.n_slots
        tariff = self.tariff[:, min(k, self.n_slots - 1)]
        zeros = np.zeros((self.n_days, self.n_agents))
        present = self.plugged if not done else np.zeros_like(self.energy_kwh, dtype=bool)
        per_agent = np.stack([
            self._eva_energy_kwh(), np.abs(self.eva_energy_moved_kwh),
            zeros if done else self.sop_low_kw, zeros if done else self.sop_high_kw,
            zeros if done else self.eva_low_kw, zeros if done else self.eva_high_kw, self._energy_needed_kwh(present),
        ], axis=-1)  # (B, G, 7)
        fixed = np.concatenate([window, row_variance(window)[:, None], tariff[:, None],
                                np.full((self.n_days, 1), k / self.n_slots)], axis=1)
        return np.concatenate([fixed, per_agent.reshape(self.n_days, -1)], axis=1).astype(np.float32)

    # ------------------------------------------------------------------ step
    @property
    def reference_action(self) -> np.ndarray:
        """(B, G) the action of the rule the policy corrects, at the slot just observed (0 without a reference)."""
        if self.action_reference == "none":
            return np.zeros((self.n_days, self.n_agents))
        return self._reference_action

    def action_interval_kw(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), each (B, G): the current slot's powers of the actions -1 and 1 (the action range's interval)."""
        if self.action_range == "sop":
            return self.sop_low_kw, self.sop_high_kw
        return self.eva_low_kw, self.eva_high_kw

    def action_to_power_kw(self, actions: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] linearly onto the current slot's interval of the action range: eq. (7)'s
        [P_min, P_max] (`sop`) or the safety layer's feasible interval (`feasible`); with an action
        reference the action applied is clip(a_ref + a, -1, 1)."""
        low, high = self.action_interval_kw()
        actions = np.asarray(actions, dtype=float)
        if self.action_reference != "none":
            actions = np.clip(self._reference_action + actions, -1.0, 1.0)
        return low + 0.5 * (actions + 1.0) * (high - low)

    def step(self, actions: np.ndarray):
        if self._k is None or self._k >= self.n_slots:
            raise EnvError("step() called before reset() or after the day ended (done); call reset()")
        actions = np.asarray(actions, dtype=float)
        if actions.shape == (self.n_days, self.n_agents, 1):  # per-agent action vectors of length 1
            actions = actions[..., 0]
        if actions.shape != (self.n_days, self.n_agents):
            raise EnvError(f"actions shape {actions.shape}: expected (B, n_agents) = {(self.n_days, self.n_agents)}")
        return self._apply_power(self.action_to_power_kw(actions))

    def step_power_kw(self, proposed_kw: np.ndarray):
        """Step with EVA powers (B, n_agents) in kW instead of actions (same safety layer)."""
        if self._k is None or self._k >= self.n_slots:
            raise EnvError("step_power_kw() called before reset() or after the day ended (done); call reset()")
        return self._apply_power(np.asarray(proposed_kw, dtype=float).reshape(self.n_days, self.n_agents))

    def _apply_power(self, proposed_kw: np.ndarray):
        k = self._k
        projection = project_eva_power(proposed_kw, self.eva_low_kw, self.eva_high_kw, self.exogenous_kw[:, k],
                                       self.grid.tie_line_min_kw, self.grid.transformer_limit_kw)
        allocation = allocate_grouped_from_intervals(projection.power_kw, self.eva_index, self._ev_intervals_kw,
                                                     feasible_sums=False)  # the safety layer's EVA intervals stand
        power = allocation.power_kw
        new_energy = battery.apply_power_kwh(self.energy_kwh, power, self.dt_h, self.eta_charge, self.eta_discharge)
        # battery-side power (new - old) / dt per EVA, and the energy it moved (that power times dt)
        self.eva_energy_moved_kwh = (((new_energy - self.energy_kwh) / self.dt_h) @ self.eva_one_hot) * self.dt_h
        self.energy_kwh = new_energy
        self._energy_by_boundary[k + 1] = new_energy
        self._ev_power_by_slot[k] = power
        delivered = allocation.delivered_kw
        self.eva_power_kw[:, :, k] = delivered
        self.eva_battery_power_kw[:, :, k] = self.eva_energy_moved_kwh / self.dt_h
        self.costs_history[:, k, :] = projection.cost
        self.tracking_error_history[:, k, :] = allocation.tracking_error_kw
        total = delivered.sum(axis=1)
        load = self.exogenous_kw[:, k] + total
        self.load_history[:, HISTORY_SLOTS + k] = load
        reward = objective.training_reward_step(load, self.reference_load_kw, self.renewable_kw[:, k], total,
                                                self.tariff[:, k], self.costs, self.n_slots, self.dt_h, self.reward_scale)
        info = {
            "raw_violation": projection.raw_violation,
            "outside_eva_interval": projection.outside_eva_interval,
            "cut_by_grid_limit": projection.cut_by_grid_limit,
            "grid_infeasible": projection.grid_infeasible,
            "proposed_power_kw": proposed_kw,
            "applied_power_kw": delivered,
            "tracking_error_kw": allocation.tracking_error_kw,
            "grid_load_kw": load,
            "slot": k,
        }
        self._k = k + 1
        done = np.full(self.n_days, self._k >= self.n_slots)
        if self._k >= self.n_slots:
            terms = self._day_terms()
            reward = reward + objective.training_reward_terminal(self.load_history[:, HISTORY_SLOTS:], self.reference_load_kw,
                                                                 terms.F3, self.costs, self.reward_scale)
            info.update(self._day_info(terms))
        else:
            self._prepare_slot()
        return self._observe(), reward, projection.cost, done, info

    # ------------------------------------------------------------------ end of day
    def _soc_trajectory(self) -> np.ndarray:
        """(B * N, K+1) SOC at the boundaries clipped to [0, 1], NaN where the EV is not plugged in
        (outside [a, d]: exactly where the envelope is NaN), one row per EV as age_over_trajectory reads it."""
        soc = np.clip(self._energy_by_boundary / self.capacity_kwh, 0.0, 1.0)
        np.copyto(soc, np.nan, where=np.isnan(self._envelope_by_boundary[:, 1]))
        # C order matters: age_over_trajectory's sums along a row are pairwise only on contiguous rows.
        return np.ascontiguousarray(np.moveaxis(soc, 0, -1)).reshape(-1, self.n_slots + 1)

    def _day_terms(self) -> objective.ObjectiveTerms:
        b, n = self.energy_kwh.shape
        soh_after, self.final_aging_state = battery.age_over_trajectory(self._soc_trajectory(), self.aging_state,
                                                                        self.battery_params, self.dt_h)
        self.soh_after_pct = soh_after.reshape(b, n)
        profiles = _BatchProfiles(self)
        return objective.objective_terms(profiles, self.eva_power_kw, self.soh_before_pct, self.soh_after_pct,
                                         self.capacity_kwh, self.eva_index, self.costs, self.dt_h)

    def _day_info(self, terms: objective.ObjectiveTerms) -> dict:
        departure = np.clip(self.departure_slot, 0, self.n_slots)
        departure_energy = np.take_along_axis(self._energy_by_boundary, departure[None], axis=0)[0]
        departure_soc = departure_energy / self.capacity_kwh
        load = self.load_history[:, HISTORY_SLOTS:]
        limit = self.grid.transformer_limit_kw
        return {
            "F1": terms.F1, "F2": terms.F2, "F3": terms.F3, "load_variance_kw2": terms.sigma2,
            "f1": terms.f1, "load_fluctuation_cost": terms.load_fluctuation_cost,
            "F2_per_eva": terms.F2_per_eva, "F3_per_eva": terms.F3_per_eva,
            "paper_reward": objective.paper_reward(terms), "objective_total": terms.total,
            "peak_load_kw": load.max(axis=1),
            "overload_kwh": np.maximum(load - limit, 0.0).sum(axis=1) * self.dt_h,
            "departure_soc_min": departure_soc.min(axis=1), "departure_soc_mean": departure_soc.mean(axis=1),
            "departure_short_count": (departure_energy < self.target_kwh - 1e-6).sum(axis=1),
            "violation_steps": self.costs_history.sum(axis=(1, 2)),
            "tracking_error_kw": np.abs(self.tracking_error_history).mean(axis=(1, 2)),
            "soh_after_pct": self.soh_after_pct,
        }


class _BatchProfiles:
    """Stacked (B, K) profile arrays with the Profiles interface objective.py uses."""

    def __init__(self, env: V2GVecEnv):
        self.pv_kw = np.stack([s.profiles.pv_kw for s in env.scenarios])
        self.wind_kw = np.stack([s.profiles.wind_kw for s in env.scenarios])
        self.base_load_kw = np.stack([s.profiles.base_load_kw for s in env.scenarios])
        self.tariff_per_kwh = env.tariff[:, None, :]  # broadcast over the EVA axis of F2

    def net_exogenous_kw(self) -> np.ndarray:
        return self.base_load_kw - self.pv_kw - self.wind_kw


@dataclass
class DayResult:
    """One evaluated day of a policy."""

    ev_power_kw: np.ndarray  # (N, K)
    eva_power_kw: np.ndarray  # (G, K)
    energy_kwh: np.ndarray  # (N, K+1)
    grid_load_kw: np.ndarray  # (K,)
    cost: np.ndarray  # (K, G) CMDP costs
    indices: dict  # F1, F2, F3, load variance, peak, overload, departure SOC, violations (floats)


def run_policy_day(scenario: Scenario, policy_fn: Callable[[np.ndarray], np.ndarray], config=None,
                   observation_kind: str | None = None) -> DayResult:
    """Run policy_fn(obs (n_agents, obs_dim)) -> actions (n_agents,) through one day of the env.

    The agents observe `observation_kind`, by default the policy's own (its `observation_kind`
    attribute, as checkpoints carry it) or else the paper's; actions map onto the policy's
    `action_range` (default the paper's eq. 7 range) as corrections to its `action_reference` (default none)."""
    from v2g_ros.core.config import load_config

    kind = observation_kind or getattr(policy_fn, "observation_kind", "paper")
    env = V2GVecEnv(config if config is not None else load_config(), scenarios=[scenario], observation_kind=kind,
                    action_range=getattr(policy_fn, "action_range", "sop"),
                    action_reference=getattr(policy_fn, "action_reference", "none"))
    obs = env.reset()
    info = {}
    for _ in range(env.n_slots):
        actions = np.asarray(policy_fn(obs[0]), dtype=float).reshape(1, env.n_agents)
        obs, _, _, _, info = env.step(actions)
    return day_result(env, info)


DAY_INDEX_KEYS = ("F1", "F2", "F3", "load_variance_kw2", "f1", "load_fluctuation_cost", "paper_reward", "objective_total",
                  "peak_load_kw", "overload_kwh", "departure_soc_min", "departure_soc_mean", "departure_short_count",
                  "violation_steps", "tracking_error_kw")


def day_result(env: V2GVecEnv, last_info: dict, day: int = 0) -> DayResult:
    """Day `day` of an env that has just finished its K-th step, with last_info that step's info."""
    indices = {key: float(np.asarray(last_info[key])[day]) for key in DAY_INDEX_KEYS}
    return DayResult(env.ev_power_kw[day].copy(), env.eva_power_kw[day].copy(), env.energy_trajectory[day].copy(),
                     env.load_history[day, HISTORY_SLOTS:].copy(), env.costs_history[day].copy(), indices)
