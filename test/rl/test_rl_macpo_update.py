"""MACPO's update: the joint ratio M handed on, the line-search acceptance rules, KL bound, the critics' thread
(same weights as inline, always awaited, MACPO still copyable) and the reward critic's value normalisation
(and its logged loss in return units)."""

import copy
import io
import threading
from concurrent.futures import Future

import numpy as np
import pytest
import torch

from v2g_ros.rl.buffer import EpisodeBatch, generalized_advantages
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.cpo import CPOCase
from v2g_ros.rl.macpo import MACPO


def make_model(**overrides) -> MACPO:
    torch.manual_seed(0)
    return MACPO(n_agents=2, obs_dim=5, state_dim=3, config=TrainConfig(hidden_sizes=(8,), max_kl=0.02, **overrides))


def agent_data(model: MACPO, n: int = 64, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 5, generator=generator)
    with torch.no_grad():
        actions, _ = model.policies[0].sample(obs, generator)
    advantages = torch.randn(n, generator=generator, dtype=torch.float64)
    cost_advantages = 0.1 * torch.randn(n, generator=generator, dtype=torch.float64)
    return obs, actions, advantages, cost_advantages


def test_joint_ratio_is_multiplied_by_the_updated_agents_ratio():
    model = make_model()
    obs, actions, advantages, cost_advantages = agent_data(model)
    policy = model.policies[0]
    with torch.no_grad():
        old_log_prob = policy.distribution(obs).log_prob(actions).sum(-1).double()
    incoming = torch.linspace(0.8, 1.2, obs.shape[0], dtype=torch.float64)
    update, outgoing = model._update_agent(0, obs, actions, advantages, cost_advantages, -0.05, incoming)
    with torch.no_grad():
        new_log_prob = policy.distribution(obs).log_prob(actions).sum(-1).double()
    torch.testing.assert_close(outgoing, incoming * torch.exp(new_log_prob - old_log_prob))
    assert update.accepted and 0 < update.kl <= 0.02
    assert not torch.allclose(outgoing, incoming)  # the policy moved


def test_feasible_step_raises_the_weighted_reward_surrogate():
    model = make_model()
    obs, actions, advantages, cost_advantages = agent_data(model, seed=1)
    policy = model.policies[0]
    weight = torch.full((obs.shape[0],), 1.1, dtype=torch.float64)

    with torch.no_grad():
        old = policy.distribution(obs).log_prob(actions).sum(-1).double()
    update, _ = model._update_agent(0, obs, actions, advantages, cost_advantages, -0.05, weight)
    with torch.no_grad():
        new = policy.distribution(obs).log_prob(actions).sum(-1).double()
    assert update.accepted
    assert float((torch.exp(new - old) * weight * advantages).mean()) > float((weight * advantages).mean())


@pytest.mark.parametrize("case, c, kl, reward_gain, cost_change, expected", [
    (CPOCase.CONSTRAINT_ACTIVE, -0.05, 0.01, 0.1, 0.04, True),  # stays feasible, reward up
    (CPOCase.CONSTRAINT_ACTIVE, -0.05, 0.01, 0.1, 0.06, False),  # crosses the limit
    (CPOCase.CONSTRAINT_INACTIVE, -0.05, 0.01, -0.1, 0.0, False),  # reward did not improve
    (CPOCase.CONSTRAINT_INACTIVE, -0.05, 0.03, 0.1, 0.0, False),  # KL above delta = 0.02
    (CPOCase.INFEASIBLE_RECOVERY, 0.3, 0.01, -1.0, -0.01, True),  # recovery: cost down is enough
    (CPOCase.INFEASIBLE_RECOVERY, 0.3, 0.01, 1.0, 0.01, False),  # recovery must lower the cost
    (CPOCase.CONSTRAINT_ACTIVE, 0.05, 0.01, -1.0, -0.01, True),  # infeasible start: cost improves
    (CPOCase.CONSTRAINT_ACTIVE, 0.05, float("nan"), 1.0, -0.01, False),
])
def test_line_search_acceptance(case, c, kl, reward_gain, cost_change, expected):
    assert make_model()._acceptable(case, c, kl, reward_gain, cost_change) is expected


def random_batch(rng: np.random.Generator, k: int = 4, b: int = 3) -> EpisodeBatch:
    return EpisodeBatch(
        obs=rng.normal(size=(k, b, 2, 5)).astype(np.float32),
        global_state=rng.normal(size=(k + 1, b, 3)).astype(np.float32),
        actions=rng.normal(size=(k, b, 2)).astype(np.float32) * 0.3,
        log_probs=np.zeros((k, b, 2), dtype=np.float32),
        rewards=rng.normal(size=(k, b)),
        costs=(rng.uniform(size=(k, b, 2)) < 0.3).astype(float),
    )


def test_update_permutes_agents_and_counts_one_case_each():
    model = make_model()
    rng = np.random.default_rng(0)
    batch = random_batch(rng)
    orders = set()
    for _ in range(6):
        stats = model.update(batch, rng)
        assert sum(stats[f"n_case_{case.name.lower()}"] for case in CPOCase) == 2
        assert all(stats[f"kl_agent{i}"] <= 0.02 for i in range(2))
        orders.add(stats["update_order"])
    assert orders == {"0-1", "1-0"}


class InlineExecutor:
    """Runs a submitted job at once in the calling thread (the critics' update without the thread)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        return False

    def submit(self, job, *args):
        future = Future()
        future.set_result(job(*args))
        return future


@pytest.mark.parametrize("value_normalization", [False, True])
def test_critics_in_their_thread_give_the_same_weights_as_in_sequence(value_normalization):
    threaded, inline = make_model(value_normalization=value_normalization), make_model(value_normalization=value_normalization)
    inline.critic_executor = InlineExecutor
    rng_threaded, rng_inline = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(4):
        batch = random_batch(np.random.default_rng(int(rng_threaded.integers(1 << 30))))
        rng_inline.integers(1 << 30)
        assert threaded.update(batch, rng_threaded) == inline.update(batch, rng_inline)
    for (name, x), (_, y) in zip(threaded.state_dict().items(), inline.state_dict().items()):
        assert torch.equal(x, y), name


def test_value_normalization_fits_normalised_returns_and_reads_them_denormalised():
    model = make_model(value_normalization=True)
    rng = np.random.default_rng(1)
    first, second = random_batch(rng), random_batch(rng)
    returns = []
    for batch in (first, second):
        values = model.critic_values(batch.states_tensor())[0]
        if returns:  # from the second batch on the critic's outputs are denormalised
            with torch.no_grad():
                raw = model.value(batch.states_tensor()).double().numpy()
            np.testing.assert_allclose(values, raw * np.sqrt(model.return_var.numpy() + 1e-8) + model.return_mean.numpy())
        values[-1] = 0.0  # the end of the day (bootstrap_final_value false)
        rewards = np.repeat(batch.rewards[..., None], 2, axis=-1)
        returns.append(generalized_advantages(rewards, values, 0.99, 0.95)[1].reshape(-1, 2))
        model.update(batch, rng)
    seen = np.concatenate(returns)
    np.testing.assert_allclose(model.return_mean.numpy(), seen.mean(axis=0))
    np.testing.assert_allclose(model.return_var.numpy(), seen.var(axis=0))
    assert float(model.return_count) == seen.shape[0]
    assert "return_mean" not in make_model(value_normalization=False).state_dict()  # off: no return statistics


def assert_same_state(a: MACPO, b: MACPO) -> None:
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), name
    for optimizer in ("value_optimizer", "cost_optimizer"):
        state_a, state_b = getattr(a, optimizer).state_dict()["state"], getattr(b, optimizer).state_dict()["state"]
        assert state_a.keys() == state_b.keys()
        for key in state_a:
            assert all(torch.equal(torch.as_tensor(state_a[key][k]), torch.as_tensor(state_b[key][k]))
                       for k in state_a[key]), (optimizer, key)


@pytest.mark.parametrize("value_normalization", [False, True])
def test_macpo_deep_copies_and_pickles_whole_and_the_copies_train_alike(value_normalization):
    model = make_model(value_normalization=value_normalization)
    model.update(random_batch(np.random.default_rng(5)), np.random.default_rng(6))  # Adam states exist
    copied = copy.deepcopy(model)
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    reloaded = torch.load(buffer, weights_only=False)
    for other in (copied, reloaded):
        assert_same_state(model, other)
    batch = random_batch(np.random.default_rng(7))
    stats = [m.update(batch, np.random.default_rng(8)) for m in (model, copied, reloaded)]
    assert stats[0] == stats[1] == stats[2]
    assert_same_state(model, copied)
    assert_same_state(model, reloaded)


def test_update_waits_for_the_critics_when_an_agent_step_raises(monkeypatch):
    model = make_model()
    agent_failed, critics_done = threading.Event(), threading.Event()
    update_critics = model._update_critics

    def critics_still_running_at_the_failure(*args):
        agent_failed.wait(timeout=60)  # start only once the agent's step has raised
        result = update_critics(*args)
        critics_done.set()
        return result

    def failing_agent_step(*args):
        agent_failed.set()
        raise RuntimeError("forced failure in an agent's CPO step")

    monkeypatch.setattr(model, "_update_critics", critics_still_running_at_the_failure)
    monkeypatch.setattr(model, "_update_agent", failing_agent_step)
    critic_before = copy.deepcopy(model.value.state_dict())
    with pytest.raises(RuntimeError, match="forced failure"):
        model.update(random_batch(np.random.default_rng(2)), np.random.default_rng(2))
    assert critics_done.is_set()  # the critics' job had finished when update() raised
    after_raise = copy.deepcopy(model.value.state_dict())
    assert any(not torch.equal(after_raise[k], critic_before[k]) for k in after_raise)  # it did run
    assert len(model.value_optimizer.state) == len(list(model.value.parameters()))


@pytest.mark.parametrize("value_normalization", [False, True])
def test_logged_value_loss_is_in_return_units(value_normalization):
    """With one critic epoch the logged loss is that of the critic before the update: the mean squared
    difference between its (denormalised) values and the raw GAE returns, under either setting."""
    model = make_model(value_normalization=value_normalization, critic_epochs=1)
    rng = np.random.default_rng(4)
    model.update(random_batch(rng), rng)  # value normalisation: running statistics from one batch on
    batch = random_batch(rng)
    states = batch.states_tensor()
    values = model.critic_values(states)[0]
    values[-1] = 0.0  # the end of the day (bootstrap_final_value false)
    returns = generalized_advantages(np.repeat(batch.rewards[..., None], 2, axis=-1), values, 0.99, 0.95)[1]
    critic_before = copy.deepcopy(model.value)
    stats = model.update(batch, rng)
    with torch.no_grad():
        predicted = critic_before(states[:-1].reshape(-1, 3)).double().numpy()
    if value_normalization:  # read with the statistics the update merged this batch into
        predicted = predicted * np.sqrt(model.return_var.numpy() + 1e-8) + model.return_mean.numpy()
    expected = np.mean((predicted - returns.reshape(-1, 2)) ** 2)
    np.testing.assert_allclose(stats["value_loss"], expected, rtol=1e-5)
