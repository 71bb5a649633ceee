"""Policy bounds, normaliser statistics and the config validation."""

import numpy as np
import pytest
import torch

from v2g_ros.rl.config import TrainConfigError, load_train_config, train_config_from_dict
from v2g_ros.rl.networks import GaussianPolicy, ValueNet, flat_parameters, set_flat_parameters
from v2g_ros.rl.normalizer import RunningNormalizer


def test_policy_mean_is_bounded_and_sampling_is_reproducible():
    torch.manual_seed(0)
    policy = GaussianPolicy(28, 1, (16, 16), log_std_init=-0.5)
    with torch.no_grad():
        policy.mean_net[-1].weight.mul_(1e4)  # drive the pre-activation far out
    obs = torch.randn(256, 28) * 100
    mean = policy.mean_action(obs)
    assert float(mean.detach().abs().max()) <= 1.0
    a1, lp1 = policy.sample(obs, torch.Generator().manual_seed(3))
    a2, lp2 = policy.sample(obs, torch.Generator().manual_seed(3))
    assert torch.equal(a1, a2) and torch.equal(lp1, lp2)
    expected = torch.distributions.Normal(mean, np.exp(-0.5)).log_prob(a1).sum(-1)
    torch.testing.assert_close(lp1, expected)


def test_central_value_has_one_head_per_agent():
    assert ValueNet(55, 4, (8,))(torch.zeros(3, 55)).shape == (3, 4)


def test_flat_parameter_round_trip():
    policy = GaussianPolicy(5, 1, (4,), 0.0)
    flat = flat_parameters(policy)
    set_flat_parameters(policy, flat * 2)
    torch.testing.assert_close(flat_parameters(policy), flat * 2)


def test_normalizer_matches_batch_statistics_across_updates():
    rng = np.random.default_rng(0)
    data = rng.normal([1.0, -5.0], [2.0, 0.1], size=(3, 50, 2))
    normalizer = RunningNormalizer.zeros((2,))
    for chunk in data:
        normalizer.update(chunk)
    flat = data.reshape(-1, 2)
    np.testing.assert_allclose(normalizer.mean, flat.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(normalizer.var, flat.var(axis=0), rtol=1e-12)
    z = normalizer.normalize(flat)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-4)
    restored = RunningNormalizer.from_state_dict(normalizer.state_dict())
    np.testing.assert_array_equal(restored.normalize(flat), z)


def test_normalizer_clips():
    normalizer = RunningNormalizer(np.zeros(1), np.ones(1), 10.0, clip=3.0)
    assert normalizer.normalize(np.array([100.0]))[0] == 3.0


def test_default_config_is_the_paper_budget():
    cfg = load_train_config()
    assert (cfg.episodes, cfg.n_parallel_days, cfg.gamma, cfg.gae_lambda) == (3500, 5, 0.99, 0.95)
    assert (cfg.cost_limit, cfg.critic_lr, cfg.cg_iterations, cfg.line_search_steps) == (0.1, 5e-4, 10, 10)


@pytest.mark.parametrize("key, value, rule", [
    ("episodes", 0, "positive integer"), ("gamma", 1.5, "(0, 1]"), ("algo", "sac", "one of"),
    ("hidden_sizes", [], "non-empty"), ("max_kl", -1, "positive"), ("bogus", 1, "unknown key"),
    ("value_normalization", "yes", "true or false"),
])
def test_config_errors_name_key_value_and_rule(key, value, rule):
    with pytest.raises(TrainConfigError) as error:
        train_config_from_dict({key: value}, source="x.yaml")
    assert "x.yaml" in str(error.value) and key in str(error.value) and rule in str(error.value)


def test_fisher_vector_product_equals_autograd_hessian_of_kl():
    torch.manual_seed(1)
    policy = GaussianPolicy(6, 1, (5, 4), log_std_init=-0.3)
    with torch.no_grad():
        policy.mean_net[-1].weight.normal_()  # a non-trivial mean
    obs = torch.randn(30, 6)
    with torch.no_grad():
        old = policy.distribution(obs)
        old_mean, old_std = old.mean.clone(), old.stddev.clone()
    kl = torch.distributions.kl_divergence(torch.distributions.Normal(old_mean, old_std),
                                           policy.distribution(obs)).sum(-1).mean()
    params = list(policy.parameters())
    kl_grad = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])
    product = policy.fisher_vector_product(obs)
    for seed in range(3):
        v = torch.randn(kl_grad.numel(), generator=torch.Generator().manual_seed(seed))
        expected = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl_grad @ v, params, retain_graph=True)])
        torch.testing.assert_close(product(v), expected.double(), rtol=1e-4, atol=1e-6)
    matrix = torch.randn(kl_grad.numel(), 2, dtype=torch.float64)
    torch.testing.assert_close(product(matrix), torch.stack([product(matrix[:, 0]), product(matrix[:, 1])], 1))


def test_denormalize_inverts_normalize():
    normalizer = RunningNormalizer.zeros((3,), clip=np.inf)
    normalizer.update(np.random.default_rng(0).normal(5.0, 2.0, size=(40, 3)))
    x = np.random.default_rng(1).normal(5.0, 2.0, size=(10, 3))
    np.testing.assert_allclose(normalizer.denormalize(normalizer.normalize(x)), x, rtol=1e-6)
