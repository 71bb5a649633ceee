"""Training over topics against `v2g train`: read a trainer bag, rerun the same episodes in process.

``read_trainer_bag`` decodes what the trainer node bagged (v2g_ros.training.trainer_node: the
transitions as received, every PolicyUpdate, the metrics); ``in_process_run`` runs the loop of
v2g_ros.rl.train.train (run_episode, then MACPO.update) for the same training config and returns,
per episode, the rollout batch's raw ingredients and the policy weights after the update;
``compare`` gives the largest differences between the two runs, the figures docs/bags.md reports.
It reruns the training config's own days, so it checks a run of ``v2g bringup --train`` with one
graph (B = 1, graph_index 0) and the same training config.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from v2g_ros.training.trainer import Transition, load_release
from v2g_ros.graph import topics


@dataclass
class TrainerBag:
    transitions: list[Transition]
    policies: dict[int, dict]  # version -> checkpoint dict
    metrics: list[dict]


def read_trainer_bag(path: str | Path, transitions_topic: str = topics.TRAINER_TRANSITIONS,
                     policy_topic: str = topics.TRAINER_POLICY, metrics_topic: str = topics.TRAINER_METRICS) -> TrainerBag:
    from v2g_ros.bag.reader import decode_cdr, open_bag

    bag = open_bag(path)
    store = bag.typestore()
    out = TrainerBag([], {}, [])
    for topic, type_name, message in bag.iter_raw():
        decoded = decode_cdr(store, message.data, type_name)
        if topic == transitions_topic:
            out.transitions.append(Transition.from_message(decoded))
        elif topic == policy_topic:
            out.policies[int(decoded.version)] = load_release(bytes(decoded.weights), decoded.sha256)
        elif topic == metrics_topic:
            out.metrics.append(json.loads(decoded.message))
    return out


def day_arrays(transitions: list[Transition], graph_id: str, day: int, n_slots: int, n_agents: int) -> dict:
    """(K, N) actions, log-probs, costs, policy versions; (K,) rewards; (K + 1, S) global states; (K, N, 28) obs."""
    records = {(t.timeslot, t.agent_id): t for t in transitions if t.graph_id == graph_id and t.day == day}
    K, N = n_slots, n_agents

    def grid(name):
        return np.array([[getattr(records[(k, i)], name) for i in range(N)] for k in range(K)])

    return {"actions": grid("action"), "log_probs": grid("log_prob"), "costs": grid("cost"),
            "versions": grid("policy_version"), "obs": np.array([[records[(k, i)].obs for i in range(N)]
                                                                  for k in range(K)]),
            "rewards": np.array([records[(k, 0)].reward for k in range(K)]),
            "global_state": np.array([records[(k, 0)].global_state for k in range(K + 1)])}


@dataclass
class InProcessEpisode:
    raw_obs: np.ndarray  # (K, B, N, 28)
    raw_global_state: np.ndarray  # (K + 1, B, S)
    actions: np.ndarray  # (K, B, N) unclipped samples
    log_probs: np.ndarray
    rewards: np.ndarray  # (K, B)
    costs: np.ndarray  # (K, B, N)
    policies_after: list = field(default_factory=list)  # state_dicts after the episode's update


class _RecordingEnv:
    """Passes everything to the environment and keeps the raw observations and global states."""

    def __init__(self, env):
        self.env = env
        self.n_agents, self.obs_dim, self.global_state_dim = env.n_agents, env.obs_dim, env.global_state_dim
        self.observations: list[np.ndarray] = []
        self.states: list[np.ndarray] = []

    def reset(self, seed=None):
        self.observations, self.states = [], []
        obs = self.env.reset(seed=seed)
        self.observations.append(obs)
        return obs

    def step(self, actions):
        result = self.env.step(actions)
        self.observations.append(result[0])
        return result

    def global_state(self):
        state = self.env.global_state()
        self.states.append(state)
        return state


def in_process_run(train_config, n_episodes: int) -> list[InProcessEpisode]:
    """v2g_ros.rl.train's episodes (its run_episode, then MACPO.update) for n_episodes, with the raw rollouts."""
    import torch

    from v2g_ros.rl.normalizer import RunningNormalizer
    from v2g_ros.rl.train import TrainingState, default_env_factory, make_algorithm, run_episode

    torch.set_num_threads(1)
    cfg = train_config
    env = _RecordingEnv(default_env_factory(cfg))
    algorithm = make_algorithm(cfg, env)
    state = TrainingState(algorithm, RunningNormalizer.zeros((algorithm.n_policies, env.obs_dim), clip=cfg.obs_clip),
                          RunningNormalizer.zeros((env.global_state_dim,), clip=cfg.obs_clip),
                          np.random.default_rng(cfg.seed), torch.Generator().manual_seed(cfg.seed))
    episodes = []
    for episode in range(n_episodes):
        batch, _ = run_episode(env, state, cfg.day_seed(episode))
        algorithm.update(batch, state.rng)
        episodes.append(InProcessEpisode(np.stack(env.observations[:-1]), np.stack(env.states), batch.actions,
                                         batch.log_probs, batch.rewards, batch.costs,
                                         [{k: v.clone() for k, v in p.items()} for p in algorithm.policy_state()]))
    return episodes


def compare(trainer_bag: TrainerBag, reference: list[InProcessEpisode], graph_id: str, graph_index: int = 0) -> dict:
    """Largest differences per quantity over the episodes both runs have: relative to max(|value|, 1)
    for the rollout arrays (the loads are kW in the thousands, float32 in the messages), absolute
    for the released policy weights."""
    n_slots, _, n_agents = reference[0].actions.shape
    worst = {"obs": 0.0, "global_state": 0.0, "actions": 0.0, "log_probs": 0.0, "rewards": 0.0, "costs": 0.0,
             "weights": 0.0}
    days = sorted({t.day for t in trainer_bag.transitions if t.graph_id == graph_id})
    for day in days:
        if day >= len(reference):
            break
        ours, theirs = day_arrays(trainer_bag.transitions, graph_id, day, n_slots, n_agents), reference[day]
        b = graph_index
        pairs = {"obs": (ours["obs"], theirs.raw_obs[:, b]), "global_state": (ours["global_state"],
                                                                              theirs.raw_global_state[:, b]),
                 "actions": (ours["actions"], theirs.actions[:, b]), "log_probs": (ours["log_probs"],
                                                                                theirs.log_probs[:, b]),
                 "rewards": (ours["rewards"], theirs.rewards[:, b]), "costs": (ours["costs"], theirs.costs[:, b])}
        for name, (a, c) in pairs.items():
            a, c = np.asarray(a, float), np.asarray(c, float)
            worst[name] = max(worst[name], float(np.max(np.abs(a - c) / np.maximum(np.abs(c), 1.0))))
        released = trainer_bag.policies.get(day + 1)
        if released is not None:
            for ours_state, theirs_state in zip(released["policies"], theirs.policies_after):
                for key in theirs_state:
                    difference = (ours_state[key].double() - theirs_state[key].double()).abs().max()
                    worst["weights"] = max(worst["weights"], float(difference))
    worst["days_compared"] = float(min(len(days), len(reference)))
    return worst
