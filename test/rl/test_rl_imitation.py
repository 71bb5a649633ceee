"""Imitation of MPC (rl/imitation.py): the teacher's action, the loss on the applied action, the fit, the
config rules, and one labelled day of the real environment and teacher."""

import dataclasses

import numpy as np
import pytest
import torch

from v2g_ros.core.config import load_config
from v2g_ros.core.env import V2GVecEnv
from v2g_ros.rl.checkpoint import load_policy_checkpoint
from v2g_ros.rl.config import TrainConfig, TrainConfigError, load_train_config, train_config_from_dict
from v2g_ros.rl.imitation import (LabelledDay, applied_action_loss, fit_policies, imitation_day_seed, label_day,
                                  teacher_action)
from v2g_ros.rl.macpo import MACPO
from v2g_ros.rl.train import default_env_factory, train


def test_teacher_action_is_where_the_power_lies_in_the_interval():
    # interval [-100, 300] kW: 100 kW is its middle (0), 300 its top (1), -100 its bottom (-1), 0 kW a quarter up
    # (-0.5); 400 kW lies above it and is clipped (1); [50, 50.5] is narrower than 1 kW: no label
    low = np.array([-100.0, -100.0, -100.0, -100.0, -100.0, 50.0])
    high = np.array([300.0, 300.0, 300.0, 300.0, 300.0, 50.5])
    power = np.array([100.0, 300.0, -100.0, 0.0, 400.0, 50.2])
    action, weight = teacher_action(power, low, high)
    np.testing.assert_allclose(action, [0.0, 1.0, -1.0, -0.5, 1.0, 0.0])
    np.testing.assert_array_equal(weight, [1, 1, 1, 1, 1, 0])


def test_the_loss_compares_the_applied_action_clipped_to_the_box():
    # a_ref 0.8 + mu 0.5 applies 1 (clipped): against a* = 1 no loss; a_ref -0.2 + mu 0.1 = -0.1 against
    # a* = 0.3 loses 0.16; the unlabelled slot (weight 0) does not count: mean 0.08
    mean = torch.tensor([0.5, 0.1, 0.9])
    reference = torch.tensor([0.8, -0.2, 0.0])
    teacher = torch.tensor([1.0, 0.3, -1.0])
    weight = torch.tensor([1.0, 1.0, 0.0])
    assert float(applied_action_loss(mean, reference, teacher, weight)) == pytest.approx(0.08)


def _synthetic_days(n_days: int, n_slots: int = 20, n_agents: int = 4, obs_dim: int = 6) -> list[LabelledDay]:
    """Days whose teacher asks the rule plus 0.4 where the first feature is positive and minus 0.4 elsewhere."""
    rng = np.random.default_rng(3)
    days = []
    for seed in range(n_days):
        obs = rng.normal(size=(n_slots, n_agents, obs_dim)).astype(np.float32)
        reference = rng.uniform(-0.5, 0.5, size=(n_slots, n_agents))
        teacher = np.clip(reference + np.where(obs[..., 0] > 0, 0.4, -0.4), -1, 1)
        days.append(LabelledDay(seed, obs, reference, teacher, np.ones((n_slots, n_agents))))
    return days


def test_the_fit_learns_the_teachers_correction_and_every_agent_starts_from_it():
    torch.manual_seed(0)
    cfg = TrainConfig(observation="scale_free", hidden_sizes=(32, 32))
    algorithm = MACPO(4, 6, 10, cfg)
    days = _synthetic_days(20)
    normalizer, report = fit_policies(algorithm.policies, days, epochs=300, lr=3e-3, obs_clip=10.0)
    # the rule alone misses by 0.4 everywhere: loss 0.16 on the held-back days (days 9 and 19)
    assert report.rule_loss == pytest.approx(0.16, abs=1e-6)
    assert report.fitted_loss < 0.25 * report.rule_loss
    assert report.labelled_slots == 18 * 20 * 4 and report.held_back_days == 2
    np.testing.assert_allclose(normalizer.mean, np.concatenate([d.obs for d in days]).mean(axis=0), atol=1e-6)
    states = [policy.mean_net.state_dict() for policy in algorithm.policies]
    for state in states[1:]:
        assert all(torch.equal(state[name], states[0][name]) for name in state)


def test_imitation_needs_macpo_and_the_scale_free_observation():
    base = {"observation": "scale_free", "imitation_rounds": 2}
    assert train_config_from_dict(base).imitation_rounds == 2
    with pytest.raises(TrainConfigError, match="imitation_rounds.*needs algo: macpo"):
        train_config_from_dict({**base, "algo": "ppo"}, source="t.yaml")
    with pytest.raises(TrainConfigError, match="t.yaml: key 'imitation_rounds' = 2: .*needs observation: scale_free"):
        train_config_from_dict({"imitation_rounds": 2}, source="t.yaml")
    with pytest.raises(TrainConfigError, match="imitation_rounds' = -1: must be a non-negative integer"):
        train_config_from_dict({"imitation_rounds": -1})


def test_imitation_days_are_neither_training_nor_evaluation_days():
    cfg = load_train_config("config/train_imitation.yaml")
    seeds = [imitation_day_seed(cfg, r, d) for r in range(cfg.imitation_rounds) for d in range(cfg.imitation_days)]
    assert len(set(seeds)) == len(seeds)
    # above every episode's seed and below the next training seed's block (1,000,000 x (seed + 2))
    assert cfg.day_seed(cfg.episodes) < min(seeds) and max(seeds) < cfg.day_seed_offset * (cfg.seed + 2)
    base = {"observation": "scale_free", "imitation_rounds": 2}
    with pytest.raises(TrainConfigError, match="key 'episodes' = 500001: .*<= 500000"):
        train_config_from_dict({**base, "episodes": 500_001})
    many = {**base, "imitation_rounds": 10}
    with pytest.raises(TrainConfigError, match="key 'imitation_days' = 50001: .*<= day_seed_offset - 500000 = 500000"):
        train_config_from_dict({**many, "imitation_days": 50_001})
    assert train_config_from_dict({**many, "imitation_days": 50_000}).imitation_days == 50_000


def small_env_factory(cfg: TrainConfig) -> V2GVecEnv:
    """The scenario's day with 8 EVs (2 per EVA): MPC labels it in well under a second."""
    config = load_config()
    config = dataclasses.replace(config, fleet=dataclasses.replace(config.fleet, n_ev=8, eva_sizes=(2, 2, 2, 2)))
    return V2GVecEnv(config, n_days=cfg.n_parallel_days, seed=cfg.seed, observation_kind=cfg.observation,
                     action_range=cfg.action_range, reward_scale=cfg.reward_normalization,
                     action_reference=cfg.action_reference)


def test_a_training_run_starts_from_the_imitation_and_resumes_exactly(tmp_path):
    cfg = TrainConfig(observation="scale_free", action_range="feasible", action_reference="deadline_flat",
                      reward_normalization="zero_day", hidden_sizes=(16, 16), n_parallel_days=1, episodes=2,
                      imitation_rounds=2, imitation_days=2, imitation_epochs=20)
    whole = train(cfg, tmp_path / "whole", env_factory=small_env_factory, progress=False, make_figures=False,
                  workers=1)
    assert [row["days"] for row in whole.summary["imitation"]] == [2, 4]
    assert all(row["held_back_days"] == 0 for row in whole.summary["imitation"])
    split = tmp_path / "split"
    train(dataclasses.replace(cfg, episodes=1), split, env_factory=small_env_factory, progress=False,
          make_figures=False, workers=1)
    resumed = train(cfg, split, env_factory=small_env_factory, resume=split / "training_state.pt", progress=False,
                    make_figures=False, workers=1)
    assert resumed.summary["imitation"] == whole.summary["imitation"]
    first, second = (load_policy_checkpoint(result.policy_path) for result in (whole, resumed))
    for a, b in zip(first["policies"], second["policies"]):
        assert all(torch.equal(a[name], b[name]) for name in a)
    # the same run without imitation starts elsewhere and reports no rounds
    plain = train(dataclasses.replace(cfg, imitation_rounds=0), tmp_path / "whole", env_factory=small_env_factory,
                  progress=False, make_figures=False)
    assert "imitation" not in plain.summary
    assert not torch.equal(load_policy_checkpoint(plain.policy_path)["policies"][0]["mean_net.0.weight"],
                           first["policies"][0]["mean_net.0.weight"])


def test_a_labelled_day_holds_mpcs_actions_in_the_action_range():
    cfg = dataclasses.replace(load_train_config("config/train_imitation.yaml"), n_parallel_days=1)
    day = label_day(cfg, imitation_day_seed(cfg, 0, 0), default_env_factory, learner_path=None)
    n_slots, n_agents = day.reference.shape
    assert day.obs.shape[:2] == (n_slots, n_agents)
    assert np.all(np.abs(day.teacher_action) <= 1.0) and np.all(np.abs(day.reference) <= 1.0)
    # a label wherever the EVA has room, and the teacher does not simply repeat the rule
    assert day.weight.sum() >= 0.5 * day.weight.size
    labelled = day.weight > 0
    assert np.abs(day.teacher_action - day.reference)[labelled].mean() > 0.01
