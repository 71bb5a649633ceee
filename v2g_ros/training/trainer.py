"""Training over topics: RolloutTransition messages from one or several graphs in, PolicyUpdate out.

Each running graph is one parallel environment (its ``graph_id``); its eva_agent nodes publish
one RolloutTransition per agent per slot, and one *day-end record* per agent: timeslot = K, the
global_state after the last step (the critics' time-limit bootstrap V(s_K), as in
v2g_ros.rl.buffer) and ignored action, reward and cost fields. When every expected graph has
sent a complete day (K slots x n_agents, plus the day-end record) the trainer assembles the same
EpisodeBatch layout `v2g train` builds in v2g_ros.rl.train.run_episode, (K, B, N, ...) with the
graphs in sorted graph_id order as the B axis, and calls the same ``MACPO.update(batch, rng)``.
It normalises the day the way run_episode does while it rolls out: slot by slot, the running
normalisers first take the slot's raw observations and global states, then normalise them (the
final global state with the statistics after the last slot), so after the day they hold what the
in-process normalisers hold. It then publishes policy version v + 1: the bytes of a
v2g_ros.rl.checkpoint policy file (weights, config, observation normaliser, version in its
metadata) with their SHA-256. Agents verify the hash (integrity only: the sender computes it), read
the payload as tensors only (load_release: a pickle naming anything but the tensor machinery is
refused before it runs, every tensor's name, shape and dtype checked against the policy) and swap
to the new version at their next day boundary; each transition reports the version that acted.

With one graph (B = 1) the agents reproduce the in-process rollout exactly (v2g_ros.training.rollout:
each agent updates its own row of the version's observation normaliser slot by slot, which is what
the in-process normaliser does to that row, and draws its element of the in-process noise stream),
so training over topics follows `v2g train` for the same seeds up to float32 rounding of the
rewards in RolloutTransition (measured in docs/bags.md). With B > 1 an agent cannot see the other
graphs' observations, so its in-day normaliser differs from the one the trainer rebuilds over all
B graphs; the update then starts with importance ratios slightly off 1 (a valid but different run).
Given the same transitions and normaliser state, the update itself is the same function and gives
the same weights (tested).
"""

from __future__ import annotations

import hashlib
import math
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import torch

from v2g_ros.rl.buffer import EpisodeBatch
from v2g_ros.rl.checkpoint import POLICY_FORMAT, read_policy_bytes, save_policy_checkpoint
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.normalizer import RunningNormalizer

WEIGHTS_FORMAT = POLICY_FORMAT  # PolicyUpdate.format: the bytes are a v2g_ros policy checkpoint file


@dataclass(frozen=True)
class Transition:
    """The fields of one RolloutTransition message the trainer uses."""

    graph_id: str
    day: int
    timeslot: int
    agent_id: int
    obs: np.ndarray
    action: float
    log_prob: float
    reward: float
    cost: float
    done: bool
    policy_version: int
    global_state: np.ndarray

    @classmethod
    def from_message(cls, message) -> Transition:
        return cls(str(message.graph_id), int(message.day), int(message.timeslot), int(message.agent_id),
                   np.asarray(message.obs, dtype=np.float32), float(message.action), float(message.log_prob),
                   float(message.reward), float(message.cost), bool(message.done), int(message.policy_version),
                   np.asarray(message.global_state, dtype=np.float32))


@dataclass
class DayRollout:
    """The raw arrays of one graph's day: (K, N, ...) per field, global states (K + 1, S)."""

    obs: np.ndarray
    actions: np.ndarray
    log_probs: np.ndarray
    rewards: np.ndarray  # (K,) the shared team reward
    costs: np.ndarray
    global_state: np.ndarray
    policy_versions: set[int]


@dataclass
class RolloutAssembler:
    """Collects transitions per (graph, day) and hands out complete days; rejects bad input."""

    n_agents: int
    n_slots: int
    obs_dim: int
    state_dim: int
    pending: dict[tuple[str, int], dict[tuple[int, int], Transition]] = field(default_factory=dict)
    learned: set[tuple[str, int]] = field(default_factory=set)
    rejected: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def add(self, t: Transition) -> tuple[str, int] | None:
        """Store ``t``; returns (graph_id, day) when that day just became complete."""
        reason = "day already learned from" if (t.graph_id, t.day) in self.learned else self._problem(t)
        if reason:
            self.rejected[reason] += 1
            return None
        day = self.pending.setdefault((t.graph_id, t.day), {})
        key = (t.timeslot, t.agent_id)
        if key in day:
            self.rejected["duplicate"] += 1
            return None
        day[key] = t
        return (t.graph_id, t.day) if len(day) == (self.n_slots + 1) * self.n_agents else None

    def _problem(self, t: Transition) -> str:
        if not 0 <= t.agent_id < self.n_agents:
            return "agent_id out of range"
        if not 0 <= t.timeslot <= self.n_slots:
            return "timeslot out of range"
        if t.global_state.shape != (self.state_dim,):
            return "global_state length"
        if t.timeslot == self.n_slots:
            return "" if np.all(np.isfinite(t.global_state)) else "not finite"
        if t.obs.shape != (self.obs_dim,):
            return "obs length"
        values = np.concatenate([t.obs, t.global_state, [t.action, t.log_prob, t.reward, t.cost]])
        return "" if np.all(np.isfinite(values)) else "not finite"

    def pop(self, graph_id: str, day: int) -> DayRollout:
        records = self.pending.pop((graph_id, day))
        self.learned.add((graph_id, day))
        K, N = self.n_slots, self.n_agents

        def grid(attribute, shape, dtype):
            out = np.zeros((K, N) + shape, dtype=dtype)
            for k in range(K):
                for i in range(N):
                    out[k, i] = getattr(records[(k, i)], attribute)
            return out

        global_state = np.stack([records[(k, 0)].global_state for k in range(K + 1)])
        return DayRollout(
            obs=grid("obs", (self.obs_dim,), np.float32),
            actions=grid("action", (), np.float32),
            log_probs=grid("log_prob", (), np.float32),
            rewards=np.array([records[(k, 0)].reward for k in range(K)], dtype=np.float64),
            costs=grid("cost", (), np.float64),
            global_state=global_state.astype(np.float32),
            policy_versions={r.policy_version for key, r in records.items() if key[0] < K},
        )


@dataclass
class PolicyRelease:
    version: int
    weights: bytes
    sha256: str


class TopicTrainer:
    """MACPO learner fed by complete days from ``graph_ids`` (one batch = one day of each graph)."""

    def __init__(self, cfg: TrainConfig, n_agents: int, obs_dim: int, state_dim: int, n_slots: int,
                 graph_ids: tuple[str, ...]):
        if not graph_ids:
            raise ValueError("the trainer needs at least one graph_id (parallel environment)")
        torch.set_num_threads(1)
        torch.manual_seed(cfg.seed)  # network initialisation, as v2g_ros.rl.train.make_algorithm
        self.cfg = cfg
        self.algorithm = MACPO(n_agents, obs_dim, state_dim, cfg)
        self.obs_normalizer = RunningNormalizer.zeros((n_agents, obs_dim), clip=cfg.obs_clip)
        self.state_normalizer = RunningNormalizer.zeros((state_dim,), clip=cfg.obs_clip)
        self.rng = np.random.default_rng(cfg.seed)
        self.graph_ids = tuple(sorted(graph_ids))
        self.assembler = RolloutAssembler(n_agents, n_slots, obs_dim, state_dim)
        self.complete: dict[str, list[int]] = {g: [] for g in self.graph_ids}
        self.version = 0
        self.episodes = 0
        self.stale_batches = 0

    def batch_of(self, days: list[DayRollout]) -> EpisodeBatch:
        """(K, B, N, ...) arrays, B in sorted graph order, normalised slot by slot as run_episode does
        (each slot's raw inputs join the running statistics, then are normalised with them)."""
        def stack(name):
            return np.stack([getattr(d, name) for d in days], axis=1)

        raw_obs, raw_states = stack("obs"), stack("global_state")
        obs = np.empty_like(raw_obs)
        states = np.empty_like(raw_states)
        for k in range(raw_obs.shape[0]):
            self.obs_normalizer.update(raw_obs[k])
            self.state_normalizer.update(raw_states[k])
            obs[k] = self.obs_normalizer.normalize(raw_obs[k])
            states[k] = self.state_normalizer.normalize(raw_states[k])
        states[-1] = self.state_normalizer.normalize(raw_states[-1])
        return EpisodeBatch(
            obs=obs,
            global_state=states,
            actions=stack("actions"),
            log_probs=stack("log_probs"),
            rewards=stack("rewards"),
            costs=stack("costs"),
        )

    def add(self, transition: Transition) -> dict | None:
        """Take one transition; after the last one of an episode, update and return the metrics."""
        if transition.graph_id not in self.complete:
            self.assembler.rejected["unknown graph_id"] += 1
            return None
        finished = self.assembler.add(transition)
        if finished is None:
            return None
        self.complete[finished[0]].append(finished[1])
        if not all(self.complete[g] for g in self.graph_ids):
            return None
        days = [self.assembler.pop(g, self.complete[g].pop(0)) for g in self.graph_ids]
        return self.update(days)

    def update(self, days: list[DayRollout]) -> dict:
        versions = set().union(*(d.policy_versions for d in days))
        self.stale_batches += int(versions != {self.version})
        batch = self.batch_of(days)
        stats = self.algorithm.update(batch, self.rng)
        self.episodes += 1
        self.version += 1
        rewards = np.stack([d.rewards for d in days], axis=1)
        costs = np.stack([d.costs for d in days], axis=1)
        return {"episode": self.episodes - 1, "version": self.version, "reward": float(rewards.sum(axis=0).mean()),
                "cost": float(costs.mean()), "acting_versions": sorted(versions),
                **{k: v for k, v in stats.items() if isinstance(v, float) and math.isfinite(v)}}

    def release(self) -> PolicyRelease:
        """The current policy as checkpoint bytes, the payload of a PolicyUpdate."""
        import tempfile
        from pathlib import Path

        with tempfile.TemporaryDirectory() as tmp:
            path = save_policy_checkpoint(
                Path(tmp) / "policy.pt", "macpo", self.algorithm.n_agents, self.algorithm.obs_dim,
                self.cfg.to_dict(), self.algorithm.policy_state(), self.obs_normalizer,
                metadata={"version": self.version, "episodes": self.episodes, "source": "trainer node"},
            )
            weights = path.read_bytes()
        return PolicyRelease(self.version, weights, hashlib.sha256(weights).hexdigest())


def load_release(weights: bytes, sha256: str, n_agents: int | None = None, obs_dim: int | None = None) -> dict:
    """What an agent does with a PolicyUpdate: check the hash, read the payload as tensors only, check them.

    The SHA-256 comes from the sender: it detects a damaged payload, not a forged one. A forged one is
    made harmless by the reader: v2g_ros.rl.checkpoint.read_policy_bytes, whose restricted unpickler
    refuses any global outside the tensor machinery before anything in the pickle runs, then checks
    every tensor's name, shape and dtype against the policy (check_policy_tensors; n_agents and obs_dim
    where the caller knows them). Returns the checkpoint dict with the policies' tensors as torch
    tensors, ready for load_state_dict; a refused payload raises ValueError with a one-line reason.
    """
    if hashlib.sha256(weights).hexdigest() != sha256:
        raise ValueError("PolicyUpdate weights do not match their sha256; update rejected")
    data = read_policy_bytes(bytes(weights), "PolicyUpdate weights", n_agents, obs_dim)
    data["policies"] = [{name: torch.from_numpy(array) for name, array in state.items()} for state in data["policies"]]
    return data
