"""The trainer's core: complete days from several graphs assembled into the batch `v2g train`
builds and learned from with the same MACPO update (bit-identical weights for the same inputs);
bad transitions rejected and counted; the PolicyUpdate payload is a loadable checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bag_test_support import GRAPHS, random_days, rollout_transitions, small_train_config

from v2g_ros.training.trainer import Transition, TopicTrainer, load_release
from v2g_ros.rl.buffer import EpisodeBatch
from v2g_ros.rl.checkpoint import load_policy
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.normalizer import RunningNormalizer

N_AGENTS, OBS_DIM, STATE_DIM, K = 2, 28, 6, 4


def small_config() -> TrainConfig:
    return small_train_config()


def test_bag_trainer_update_equals_in_process_macpo_update():
    cfg = small_config()
    days = random_days(seed=11)
    trainer = TopicTrainer(cfg, N_AGENTS, OBS_DIM, STATE_DIM, K, GRAPHS)
    shuffled = rollout_transitions(days)
    np.random.default_rng(0).shuffle(shuffled)  # arrival order over topics is arbitrary
    results = [trainer.add(t) for t in shuffled]
    metrics = [r for r in results if r is not None]
    assert len(metrics) == 1 and results[-1] is metrics[0] and metrics[0]["version"] == 1

    torch.manual_seed(cfg.seed)  # the in-process path: v2g_ros.rl.train builds exactly this
    reference = MACPO(N_AGENTS, OBS_DIM, STATE_DIM, cfg)
    order = sorted(GRAPHS)
    raw_obs = np.stack([days[g]["obs"] for g in order], axis=1)
    raw_states = np.stack([days[g]["states"] for g in order], axis=1)
    # run_episode's normalisation: each slot joins the running statistics, then is normalised
    obs_norm = RunningNormalizer.zeros((N_AGENTS, OBS_DIM), clip=cfg.obs_clip)
    state_norm = RunningNormalizer.zeros((STATE_DIM,), clip=cfg.obs_clip)
    obs, states = [], []
    for k in range(K):
        obs_norm.update(raw_obs[k])
        state_norm.update(raw_states[k])
        obs.append(obs_norm.normalize(raw_obs[k]))
        states.append(state_norm.normalize(raw_states[k]))
    states.append(state_norm.normalize(raw_states[K]))
    batch = EpisodeBatch(
        obs=np.stack(obs),
        global_state=np.stack(states),
        actions=np.stack([days[g]["actions"] for g in order], axis=1),
        log_probs=np.stack([days[g]["log_probs"] for g in order], axis=1),
        rewards=np.stack([days[g]["rewards"] for g in order], axis=1),
        costs=np.stack([days[g]["costs"] for g in order], axis=1),
    )
    stats = reference.update(batch, np.random.default_rng(cfg.seed))
    assert stats["update_order"] and metrics[0]["line_search_accepts"] == stats["line_search_accepts"]
    for ours, theirs in zip(trainer.algorithm.state_dict().values(), reference.state_dict().values()):
        assert torch.equal(ours, theirs)
    # the normalisers now hold what the in-process ones hold after the day (both graphs, K slots)
    np.testing.assert_array_equal(trainer.obs_normalizer.mean, obs_norm.mean)
    np.testing.assert_array_equal(trainer.state_normalizer.var, state_norm.var)
    np.testing.assert_allclose(trainer.obs_normalizer.mean, raw_obs.reshape(-1, N_AGENTS, OBS_DIM).mean(axis=0),
                               atol=1e-5)


def test_bag_trainer_waits_for_every_graph_and_rejects_bad_input():
    trainer = TopicTrainer(small_config(), N_AGENTS, OBS_DIM, STATE_DIM, K, GRAPHS)
    days = random_days(seed=5)
    only_a = [t for t in rollout_transitions(days) if t.graph_id == "graph_a"]
    assert all(trainer.add(t) is None for t in only_a)  # graph_b's day is still missing
    good = only_a[0]
    bad_obs = good.obs.copy()
    bad_obs[3] = np.nan
    for bad in (Transition(**{**good.__dict__, "obs": bad_obs}),
                Transition(**{**good.__dict__, "graph_id": "graph_z"}),
                Transition(**{**good.__dict__, "agent_id": 7}),
                Transition(**{**good.__dict__, "day": 1, "obs": good.obs[:5]})):
        assert trainer.add(bad) is None
    assert trainer.add(only_a[1]) is None  # duplicate of a stored record (day 0 of graph_a is complete)
    assert dict(trainer.assembler.rejected) == {"not finite": 1, "unknown graph_id": 1, "duplicate": 1,
                                                "agent_id out of range": 1, "obs length": 1}
    assert trainer.version == 0
    results = [trainer.add(t) for t in rollout_transitions(days) if t.graph_id == "graph_b"]
    assert results[-1] is not None and trainer.version == 1
    assert trainer.add(only_a[2]) is None and trainer.assembler.rejected["day already learned from"] == 1


def test_bag_trainer_release_is_a_loadable_checkpoint(tmp_path):
    trainer = TopicTrainer(small_config(), N_AGENTS, OBS_DIM, STATE_DIM, K, GRAPHS)
    for t in rollout_transitions(random_days(seed=8), version=0):
        trainer.add(t)
    release = trainer.release()
    assert release.version == 1 and len(release.sha256) == 64
    data = load_release(release.weights, release.sha256)
    assert data["metadata"]["version"] == 1 and data["n_agents"] == N_AGENTS
    with pytest.raises(ValueError, match="sha256"):
        load_release(release.weights[:-1] + b"x", release.sha256)
    path = tmp_path / "policy.pt"
    path.write_bytes(release.weights)
    actions = load_policy(path)(np.zeros((N_AGENTS, OBS_DIM)))
    assert actions.shape == (N_AGENTS,) and np.all(np.abs(actions) <= 1.0)


class WriteMarkerOnLoad:
    """Unpickling this runs code (builtins.exec writes a marker file): a forged PolicyUpdate payload."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('code ran')",))


def test_bag_trainer_pickle_payload_is_refused_without_running(tmp_path):
    import hashlib
    import io
    import pickle

    trainer = TopicTrainer(small_config(), N_AGENTS, OBS_DIM, STATE_DIM, K, GRAPHS)
    valid = torch.load(io.BytesIO(trainer.release().weights), weights_only=True)
    marker = tmp_path / "marker"
    for place in ("metadata", "policy"):  # code beside valid tensors, and in place of a tensor
        forged = dict(valid, metadata={"version": 1, "x": WriteMarkerOnLoad(marker)}) if place == "metadata" else \
            dict(valid, policies=[{**valid["policies"][0], "log_std": WriteMarkerOnLoad(marker)}, valid["policies"][1]])
        buffer = io.BytesIO()
        torch.save(forged, buffer)
        payload = buffer.getvalue()  # the sender computes the hash, so it matches
        with pytest.raises(pickle.UnpicklingError, match=r"^PolicyUpdate weights: refusing global builtins\.exec"):
            load_release(payload, hashlib.sha256(payload).hexdigest())
        assert not marker.exists()


def test_bag_trainer_released_policy_acts_as_the_trainer_to_the_last_bit():
    from v2g_ros.training.rollout import ExplorationPolicy

    trainer = TopicTrainer(small_config(), N_AGENTS, OBS_DIM, STATE_DIM, K, GRAPHS)
    for t in rollout_transitions(random_days(seed=8), version=0):
        trainer.add(t)
    release = trainer.release()
    received = load_release(release.weights, release.sha256)
    direct = {"algo": "macpo", "n_agents": N_AGENTS, "obs_dim": OBS_DIM, "config": trainer.cfg.to_dict(),
              "policies": trainer.algorithm.policy_state(), "obs_normalizer": trainer.obs_normalizer.state_dict(),
              "metadata": {"version": trainer.version}}
    for sent, got in zip(direct["policies"], received["policies"]):
        assert sent.keys() == got.keys() and all(torch.equal(sent[k], got[k]) for k in sent)
    raw_obs = np.random.default_rng(5).normal(10.0, 3.0, size=(K, OBS_DIM)).astype(np.float32)
    for agent in range(N_AGENTS):
        over_topic, in_trainer = ExplorationPolicy(received, agent), ExplorationPolicy(direct, agent)
        over_topic.start_day(seed=7, day=1, n_slots=K)
        in_trainer.start_day(seed=7, day=1, n_slots=K)
        for obs in raw_obs:
            sampled = np.array(over_topic.act(obs))
            assert sampled.view(np.uint64).tolist() == np.array(in_trainer.act(obs)).view(np.uint64).tolist()


def test_bag_trainer_payload_for_another_observation_is_refused():
    from v2g_ros.training.rollout import ExplorationPolicy

    trainer = TopicTrainer(small_config(), N_AGENTS, 30, STATE_DIM, K, GRAPHS)
    release = trainer.release()
    with pytest.raises(ValueError, match=r"obs_dim 30: an agent observes 28 features"):
        ExplorationPolicy(load_release(release.weights, release.sha256), 0)
    with pytest.raises(ValueError, match=r"PolicyUpdate weights: key 'obs_dim' = 30, this policy needs 28"):
        load_release(release.weights, release.sha256, obs_dim=OBS_DIM)
