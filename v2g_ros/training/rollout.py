"""The agent side of training over topics: exploration and RolloutTransition contents from the graph.

Two pieces, both without rclpy (the eva_agent node, v2g_ros/graph/agent_node.py, wires them):

- ``ExplorationPolicy``: one agent's Gaussian MACPO policy of a PolicyUpdate (v2g_ros.rl.networks
  GaussianPolicy, its row of the observation normaliser) sampling actions and log-probabilities
  as `v2g train`'s run_episode does (v2g_ros.rl.train): the normaliser row is updated with the
  agent's raw observation before normalising, and the noise is the agent's element of the shared
  exploration stream: torch.Generator(seed) drawing one (B, 1) block per agent per slot, agents
  in index order, days one after the other. With one graph (B = 1) an agent thus draws exactly
  the noise the in-process run draws for it, so a day over topics is the in-process day.
- ``GraphRollout``: the global state, the shared reward and the agent's cost of every slot, derived
  only from what the graph already publishes: every EVA's ledger (EvStateArray, slot k), every
  EVA's setpoint (EvaSetpoint), the DSO's GridState windows and the DsoIndices' F3. The formulas
  are core env.py's (V2GVecEnv.global_state: the 24 loads, sigma^2, c^k, k/K, per EVA E^k,
  |E^k - E^{k-1}|, eq. (7) limits, the safety layer's interval, the energy still needed), the
  dense training reward of core objective.py (training_reward_step per slot plus
  training_reward_terminal at the last slot, so the day's rewards sum to -(F1+F2+F3)/scale), and
  the cost c^i = 1 when the DSO's joint projection (core safety.py, eqs. 5-7) marked agent i's
  proposal as a violation, recomputed here from the same proposals and intervals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2g_ros.core import objective
from v2g_ros.core.time_axis import HISTORY_SLOTS  # loads in GridState.grid_load_history_kw
from v2g_ros.core.days import DayModel
from v2g_ros.graph import slot_steps

REALISED_PREVIOUS = HISTORY_SLOTS - 2  # index of P^{k-1} in the window of slot k (the last entry is exogenous)


def noise_draws_before(day: int, n_slots: int, n_agents: int) -> int:
    """(B, 1) blocks the shared exploration stream drew before slot 0 of ``day``."""
    return day * n_slots * n_agents


class ExplorationPolicy:
    """Agent ``agent_id``'s stochastic policy of one released version (checkpoint dict)."""

    def __init__(self, checkpoint: dict, agent_id: int, n_graphs: int = 1, graph_index: int = 0):
        import torch

        from v2g_ros.core.env import OBS_DIM
        from v2g_ros.rl.networks import GaussianPolicy
        from v2g_ros.rl.normalizer import RunningNormalizer

        if checkpoint.get("algo") != "macpo":
            raise ValueError(f"PolicyUpdate checkpoint algo {checkpoint.get('algo')!r}: the agents explore with "
                             "per-agent MACPO policies only")
        if not 0 <= graph_index < n_graphs:
            raise ValueError(f"graph_index {graph_index} outside 0..{n_graphs - 1} (n_graphs)")
        self.n_agents, self.obs_dim = int(checkpoint["n_agents"]), int(checkpoint["obs_dim"])
        if self.obs_dim != OBS_DIM:
            raise ValueError(f"PolicyUpdate checkpoint obs_dim {self.obs_dim}: an agent observes {OBS_DIM} features")
        if not 0 <= agent_id < self.n_agents:
            raise ValueError(f"agent {agent_id} outside the checkpoint's {self.n_agents} agents")
        self.agent_id, self.n_graphs, self.graph_index = agent_id, n_graphs, graph_index
        self.version = int(checkpoint.get("metadata", {}).get("version", 0))
        self.policy = GaussianPolicy(self.obs_dim, 1, tuple(checkpoint["config"]["hidden_sizes"]), 0.0)
        self.policy.load_state_dict(checkpoint["policies"][agent_id])
        state = checkpoint["obs_normalizer"]
        self.normalizer = RunningNormalizer.from_state_dict({
            "mean": np.asarray(state["mean"]), "var": np.asarray(state["var"]),
            "count": state["count"], "clip": state["clip"]})
        self._torch = torch
        self.generator: torch.Generator | None = None

    def start_day(self, seed: int, day: int, n_slots: int) -> None:
        """Position the exploration stream at slot 0 of ``day`` (the normaliser is the version's)."""
        torch = self._torch
        self.generator = torch.Generator().manual_seed(int(seed))
        for _ in range(noise_draws_before(day, n_slots, self.n_agents)):
            torch.randn((self.n_graphs, 1), generator=self.generator)

    def act(self, raw_obs: np.ndarray) -> tuple[float, float]:
        """(unclipped sampled action, its log-probability) for this slot's raw observation (28,)."""
        torch = self._torch
        if self.generator is None:
            raise RuntimeError("ExplorationPolicy.act before start_day")
        rows = np.tile(np.asarray(raw_obs, dtype=np.float32), (1, self.n_agents, 1))  # (B=1, N, 28)
        self.normalizer.update(rows)  # per element: row agent_id holds this agent's statistics only
        obs = torch.as_tensor(self.normalizer.normalize(rows)[:, self.agent_id])
        with torch.no_grad():
            dist = self.policy.distribution(obs)
            noise = None
            for agent in range(self.n_agents):  # every agent's block, in order: the shared stream
                block = torch.randn((self.n_graphs, 1), generator=self.generator)
                if agent == self.agent_id:
                    noise = block[self.graph_index:self.graph_index + 1]
            action = dist.mean + dist.stddev * noise
            log_prob = dist.log_prob(action).sum(-1)
        return float(action[0, 0]), float(log_prob[0])


@dataclass(frozen=True)
class EvaSlot:
    """One EVA's numbers of slot k from its ledger."""

    aggregate: slot_steps.EvaAggregate | None  # None in the day report (k = K): no slot left to act in
    total_energy_kwh: float  # every EV of the EVA, plugged or not: differences are the energy moved
    deficit_kwh: float  # battery energy its present EVs still need for their departure targets


class GraphRollout:
    """Collects one day's published messages and answers global state, reward and cost per slot."""

    def __init__(self, day: DayModel, reward_scale: float):
        scenario = day.scenario
        fleet, profiles = scenario.fleet, scenario.profiles
        self.day, self.reward_scale = day, float(reward_scale)
        self.n_slots, self.n_eva = day.n_slots, day.n_eva
        if self.n_slots > HISTORY_SLOTS:
            raise ValueError(f"{self.n_slots} slots a day: the day-end window of {HISTORY_SLOTS} loads must hold them all")
        self.exogenous_kw = profiles.net_exogenous_kw()
        self.renewable_kw = profiles.pv_kw + profiles.wind_kw
        self.tariff = profiles.tariff_per_kwh
        target = fleet.soc_departure_target * fleet.capacity_kwh
        self.target_kwh = dict(zip(fleet.ev_id.tolist(), target.tolist()))
        # core env.py's reference load R: the day's mean exogenous load plus the charging all EVs need
        required_kwh = np.maximum(target - day.arrival_energy_kwh, 0.0).sum() / scenario.eta_charge
        self.reference_kw = objective.reference_load_kw(profiles, required_kwh, self.n_slots, day.dt_h)
        self.slots: dict[tuple[int, int], EvaSlot] = {}
        self.windows: dict[int, np.ndarray] = {}
        self.loads_kw: dict[int, float] = {}
        self.proposals_kw: dict[tuple[int, int], float] = {}
        self.f3_cost: float | None = None

    # ---- inputs ------------------------------------------------------------------------------
    def add_ledger(self, eva_id: int, k: int, ledger: dict[str, np.ndarray]) -> None:
        if (eva_id, k) in self.slots:
            return
        in_day = k < self.n_slots
        aggregate = slot_steps.eva_aggregate(self.day, ledger) if in_day else None
        present = slot_steps.participating(ledger) if in_day else np.zeros(ledger["ev_id"].size, dtype=bool)
        target = np.array([self.target_kwh.get(int(e), 0.0) for e in ledger["ev_id"]])
        deficit = float(np.sum(np.where(present, np.maximum(target - ledger["energy_kwh"], 0.0), 0.0)))
        self.slots[(eva_id, k)] = EvaSlot(aggregate, float(np.sum(ledger["energy_kwh"])), deficit)

    def add_window(self, k: int, window_kw) -> None:
        """GridState(k) loads: opening slot k (k < K) or the day end (k = K)."""
        window = np.asarray(window_kw, dtype=float)
        self.windows.setdefault(k, window)
        if k == self.n_slots:
            for slot, load in zip(range(self.n_slots), window[HISTORY_SLOTS - self.n_slots:]):
                self.loads_kw.setdefault(slot, float(load))
        elif k >= 1:
            self.loads_kw.setdefault(k - 1, float(window[REALISED_PREVIOUS]))

    def add_proposal(self, eva_id: int, k: int, power_kw: float) -> None:
        self.proposals_kw.setdefault((eva_id, k), float(power_kw))

    def add_day_indices(self, f3_cost: float) -> None:
        self.f3_cost = float(f3_cost)

    # ---- outputs (None while a message they need is missing) ----------------------------------
    def global_state(self, k: int) -> np.ndarray | None:
        window = self.windows.get(k)
        slots = [self.slots.get((g, k)) for g in range(self.n_eva)]
        before = [self.slots.get((g, k - 1)) for g in range(self.n_eva)] if k else slots
        if window is None or None in slots or None in before:
            return None
        done = k >= self.n_slots
        per_agent = []
        for now, previous in zip(slots, before):
            a = now.aggregate
            moved = abs(now.total_energy_kwh - previous.total_energy_kwh) if k else 0.0
            limits = [0.0] * 4 if done else [a.power_min_kw, a.power_max_kw, a.feasible_low_kw, a.feasible_high_kw]
            per_agent += [0.0 if done else a.energy_kwh, moved, *limits, now.deficit_kwh]
        fixed = [*window, window.var(), float(self.tariff[min(k, self.n_slots - 1)]), k / self.n_slots]
        return np.asarray(fixed + per_agent, dtype=np.float32)

    def cost(self, k: int, eva_id: int) -> float | None:
        proposed = [self.proposals_kw.get((g, k)) for g in range(self.n_eva)]
        slots = [self.slots.get((g, k)) for g in range(self.n_eva)]
        if None in proposed or None in slots or k >= self.n_slots:
            return None
        low = np.array([s.aggregate.feasible_low_kw for s in slots])
        high = np.array([s.aggregate.feasible_high_kw for s in slots])
        projection = slot_steps.project_eva_power(self.day, k, np.array(proposed), low, high)
        return float(projection.cost[0, eva_id])

    def reward(self, k: int) -> float | None:
        load = self.loads_kw.get(k)
        last = k == self.n_slots - 1
        if load is None or (last and (self.f3_cost is None or len(self.loads_kw) < self.n_slots)):
            return None
        costs, dt_h = self.day.scenario.costs, self.day.dt_h
        total_eva_kw = load - float(self.exogenous_kw[k])
        reward = objective.training_reward_step(np.array(load), self.reference_kw, float(self.renewable_kw[k]),
                                                np.array(total_eva_kw), float(self.tariff[k]), costs,
                                                self.n_slots, dt_h, self.reward_scale)
        if last:
            day_loads = np.array([self.loads_kw[s] for s in range(self.n_slots)])
            reward = reward + objective.training_reward_terminal(day_loads, self.reference_kw, np.array(self.f3_cost),
                                                                 costs, self.reward_scale)
        return float(reward)
