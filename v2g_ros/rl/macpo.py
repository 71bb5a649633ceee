"""MACPO: sequential per-agent CPO steps on the HATRPO joint-ratio surrogate (paper Sec. III-A, App. A).

Each iteration (one episode of B parallel days, K steps), with T = K * B samples per agent:

1. Critics give V^i(s_k) (central reward critic, one head per agent) and V_C^i(s_k) (per-agent
   cost critics) for k = 0..K; GAE gives the reward advantages A^i (normalised) and the cost
   advantages A_C^i (centred only), see buffer.py.
2. A fresh random permutation i_1..i_N of the agents. M = 1 (per sample). For m = 1..N, agent
   i = i_m with old parameters theta_0 and ratio rho(theta) = pi_theta(a^i|o^i) / pi_theta_0(a^i|o^i):
     reward surrogate  L(theta)   = mean_t[ rho_t(theta) M_t A^i_t ]              (HATRPO, eq. in App. A)
     cost surrogate    L_C(theta) = mean_t[ rho_t(theta) M_t A_C^i_t ]            (same expectation over
                                                                                  the earlier agents' new policies)
     constraint value  c = J_C^i - d, J_C^i = mean_t C^i_t (the per-step average cost: the
                       fraction of steps in which agent i's proposal violated (5)-(7))
     g = grad L(theta_0), b = grad L_C(theta_0), H = Fisher of mean_t KL(pi_0 || pi_theta)
   and cpo.cpo_step gives the direction x. Backtracking line search theta = theta_0 + beta^j x,
   j = 0..J-1, accepts the first point with
     mean KL <= delta and
       - recovery case, or c > 0: L_C(theta) - L_C(theta_0) < 0 (the cost surrogate improves);
       - otherwise: c + L_C(theta) - L_C(theta_0) <= 0 and L(theta) - L(theta_0) > 0;
   if none qualifies the agent keeps theta_0. Then M <- M * rho(theta_new) (detached).
3. Critics: Adam (lr 5e-4, paper Sec. IV-B) on the mean squared error to the GAE returns for a
   few full-batch epochs (with value_normalization the reward critic's targets are the returns
   normalised by their running mean / std, and its outputs are denormalised in step 1), in a
   second thread while step 2 runs; update() returns (or raises) only after they are done. The
   logged value_loss is in return units squared under either setting (residuals denormalised).
"""

from __future__ import annotations

import functools
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from v2g_ros.rl.buffer import (EpisodeBatch, center_advantages, generalized_advantages, normalize_advantages,
                               with_final_value)
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.cpo import CPOCase, cpo_step, damped
from v2g_ros.rl.networks import GaussianPolicy, ValueNet, flat_grad, flat_parameters, set_flat_parameters
from v2g_ros.rl.normalizer import RunningNormalizer


def gaussian_kl(old_mean, old_std, new_dist: torch.distributions.Normal) -> torch.Tensor:
    """mean_t KL(pi_old(.|o_t) || pi_new(.|o_t)) for diagonal Gaussians, summed over action dims."""
    old = torch.distributions.Normal(old_mean, old_std, validate_args=False)
    return torch.distributions.kl_divergence(old, new_dist).sum(-1).mean()


@dataclass
class AgentUpdate:
    case: CPOCase
    rescaled: bool  # the CPO step was scaled back onto the KL ball (cpo.cpo_step safeguard)
    accepted: bool
    kl: float  # achieved mean KL (0 when no step was taken)
    constraint_value: float


class MACPO(nn.Module):
    """N per-agent Gaussian policies, a central reward critic with N heads and N cost critics."""

    # The critics' thread, a new one per update (~0.1 ms against an update's ~100 ms): a factory on
    # the class, not an executor in the instance's state, so MACPO deep-copies and pickles whole.
    critic_executor = functools.partial(ThreadPoolExecutor, max_workers=1, thread_name_prefix="macpo-critics")

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, config: TrainConfig):
        super().__init__()
        self.n_agents, self.obs_dim, self.state_dim, self.config = n_agents, obs_dim, state_dim, config
        hidden = config.hidden_sizes
        self.policies = nn.ModuleList(
            [GaussianPolicy(obs_dim, 1, hidden, config.log_std_init, config.min_log_std) for _ in range(n_agents)]
        )
        self.value = ValueNet(state_dim, n_agents, hidden)
        if config.value_normalization:
            # running mean / variance of every head's returns over all batches so far (saved with the
            # weights): the reward critic is fitted to the normalised returns and read denormalised
            self.register_buffer("return_mean", torch.zeros(n_agents, dtype=torch.float64))
            self.register_buffer("return_var", torch.ones(n_agents, dtype=torch.float64))
            self.register_buffer("return_count", torch.zeros((), dtype=torch.float64))
        self.cost_values = nn.ModuleList([ValueNet(state_dim, 1, hidden) for _ in range(n_agents)])
        # foreach: the same per-element Adam arithmetic as the per-tensor loop, fewer Python calls
        self.value_optimizer = torch.optim.Adam(self.value.parameters(), lr=config.critic_lr, foreach=True)
        self.cost_optimizer = torch.optim.Adam(self.cost_values.parameters(), lr=config.critic_lr, foreach=True)

    @property
    def n_policies(self) -> int:
        return self.n_agents

    def policy_inputs(self, agent_obs: np.ndarray) -> np.ndarray:
        """Each agent acts on its own 28 features (decentralised execution)."""
        return agent_obs

    # --- acting -------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray, generator: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Sampled actions and log-probs, (B, N) each, for normalised observations (B, N, obs_dim)."""
        obs_t = torch.as_tensor(obs)
        actions, log_probs = zip(*(policy.sample(obs_t[:, i], generator) for i, policy in enumerate(self.policies)))
        return torch.cat(actions, dim=1).numpy(), torch.stack(log_probs, dim=1).numpy()

    def env_actions(self, actions: np.ndarray) -> np.ndarray:
        """Policy samples -> environment actions (B, N): clipped to the action box [-1, 1]."""
        return np.clip(actions, -1.0, 1.0)

    # --- learning -----------------------------------------------------------------------------
    @torch.no_grad()
    def critic_values(self, states: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        values = self.value(states).double().numpy()
        if self.config.value_normalization and float(self.return_count) > 0:
            values = self._return_statistics().denormalize(values)
        cost_values = torch.cat([critic(states) for critic in self.cost_values], dim=-1).double().numpy()
        return values, cost_values

    def update(self, batch: EpisodeBatch, rng: np.random.Generator) -> dict[str, float | str]:
        cfg = self.config
        n_steps, n_days = batch.rewards.shape
        n_samples = n_steps * n_days
        states = batch.states_tensor()
        values, cost_values = self.critic_values(states)
        values = with_final_value(values, cfg.bootstrap_final_value)
        cost_values = with_final_value(cost_values, cfg.bootstrap_final_value)
        rewards = np.repeat(batch.rewards[..., None], self.n_agents, axis=-1)  # shared team reward
        advantages, returns = generalized_advantages(rewards, values, cfg.gamma, cfg.gae_lambda)
        cost_advantages, cost_returns = generalized_advantages(batch.costs, cost_values, cfg.gamma, cfg.gae_lambda)
        advantages = normalize_advantages(advantages.reshape(n_samples, self.n_agents))
        cost_advantages = center_advantages(cost_advantages.reshape(n_samples, self.n_agents))
        constraint_values = batch.costs.reshape(n_samples, self.n_agents).mean(axis=0) - cfg.cost_limit

        # The critics' regression (step 3) reads only the returns above and shares no tensor with the
        # agents' steps (step 2), so it runs in a second thread meanwhile (torch releases the GIL in
        # its kernels): the same arithmetic in the same order per thread, hence the same weights.
        # Leaving the executor's block waits for the critics' job, also when an agent's step raises:
        # the critics and their Adam states never change after update() has returned or raised.
        returns = returns.reshape(n_samples, self.n_agents)
        return_scale = np.ones(self.n_agents)  # return units per critic output unit, for the logged loss
        if cfg.value_normalization:
            returns, statistics = self._merge_and_normalize_returns(returns)
            return_scale = np.sqrt(statistics.var + statistics.eps)  # denormalize's factor
        with self.critic_executor() as critic_worker:
            critic_job = critic_worker.submit(
                self._update_critics, states[:-1].reshape(n_samples, -1), torch.as_tensor(returns),
                torch.as_tensor(cost_returns.reshape(n_samples, self.n_agents)), torch.as_tensor(return_scale))
            stats = self._update_agents(batch, rng, advantages, cost_advantages, constraint_values)
        stats.update(critic_job.result())
        return stats

    def _update_agents(self, batch: EpisodeBatch, rng: np.random.Generator, advantages: np.ndarray,
                       cost_advantages: np.ndarray, constraint_values: np.ndarray) -> dict[str, float | str]:
        """Step 2: every agent's CPO step in a random order, the joint ratio M handed on; their log columns."""
        n_samples = advantages.shape[0]
        order = rng.permutation(self.n_agents)
        joint_ratio = torch.ones(n_samples, dtype=torch.float64)
        stats: dict[str, float | str] = {f"n_case_{case.name.lower()}": 0.0 for case in CPOCase}
        stats["line_search_accepts"] = 0.0
        stats["steps_rescaled"] = 0.0
        for agent in range(self.n_agents):
            stats[f"kl_agent{agent}"] = 0.0
            stats[f"constraint_agent{agent}"] = float(constraint_values[agent])
        for agent in order:
            update, joint_ratio = self._update_agent(
                int(agent),
                torch.as_tensor(batch.obs[:, :, agent].reshape(n_samples, self.obs_dim)),
                torch.as_tensor(batch.actions[:, :, agent].reshape(n_samples, 1)),
                torch.as_tensor(advantages[:, agent]),
                torch.as_tensor(cost_advantages[:, agent]),
                float(constraint_values[agent]),
                joint_ratio,
            )
            stats[f"n_case_{update.case.name.lower()}"] += 1
            stats["line_search_accepts"] += float(update.accepted)
            stats["steps_rescaled"] += float(update.rescaled)
            stats[f"kl_agent{agent}"] = update.kl
            stats[f"constraint_agent{agent}"] = update.constraint_value
        for agent, policy in enumerate(self.policies):
            stats[f"std_agent{agent}"] = float(policy.log_std.detach().exp().mean())  # exploration left
        stats["update_order"] = "-".join(str(int(a)) for a in order)
        return stats

    def _update_agent(self, agent: int, obs: torch.Tensor, actions: torch.Tensor, advantages: torch.Tensor,
                      cost_advantages: torch.Tensor, constraint_value: float,
                      joint_ratio: torch.Tensor) -> tuple[AgentUpdate, torch.Tensor]:
        """One agent's CPO step and line search; returns its result and the updated joint ratio M."""
        cfg = self.config
        policy = self.policies[agent]
        with torch.no_grad():
            old_dist = policy.distribution(obs)
            old_mean, old_std = old_dist.mean.clone(), old_dist.stddev.clone()
            old_log_prob = old_dist.log_prob(actions).sum(-1).double()

        def surrogates(dist: torch.distributions.Normal) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            """(reward surrogate, cost surrogate, ratio rho_t) at the policy that gave dist."""
            ratio = torch.exp(dist.log_prob(actions).sum(-1).double() - old_log_prob)
            weighted_ratio = ratio * joint_ratio
            return (weighted_ratio * advantages).mean(), (weighted_ratio * cost_advantages).mean(), ratio

        reward_surrogate, cost_surrogate, _ = surrogates(policy.distribution(obs))
        g = flat_grad(reward_surrogate, policy, retain_graph=True).double()
        b = flat_grad(cost_surrogate, policy).double()
        reward_surrogate_0, cost_surrogate_0 = float(reward_surrogate.detach()), float(cost_surrogate.detach())

        step = cpo_step(g, b, constraint_value, damped(policy.fisher_vector_product(obs), cfg.cg_damping),
                        cfg.max_kl, cfg.cg_iterations)
        theta_0 = flat_parameters(policy)
        accepted, achieved_kl = False, 0.0
        ratio = torch.ones_like(old_log_prob)  # no step: pi = pi_0, rho = exp(0) exactly
        if step.case != CPOCase.NONFINITE and bool(torch.any(step.direction != 0)):
            for backtracks in range(cfg.line_search_steps):
                fraction = cfg.line_search_backtrack**backtracks
                set_flat_parameters(policy, theta_0 + fraction * step.direction.to(theta_0.dtype))
                policy.project_log_std_()  # the trial point is the projected one (KL and surrogates measured there)
                with torch.no_grad():
                    trial_dist = policy.distribution(obs)
                    new_reward, new_cost, trial_ratio = surrogates(trial_dist)
                    new_kl = float(gaussian_kl(old_mean, old_std, trial_dist))
                reward_gain = float(new_reward) - reward_surrogate_0
                cost_change = float(new_cost) - cost_surrogate_0
                if self._acceptable(step.case, constraint_value, new_kl, reward_gain, cost_change):
                    accepted, achieved_kl, ratio = True, new_kl, trial_ratio
                    break
            if not accepted:
                set_flat_parameters(policy, theta_0)
        update = AgentUpdate(step.case, step.rescaled, accepted, achieved_kl, constraint_value)
        return update, joint_ratio * ratio

    def _return_statistics(self) -> RunningNormalizer:
        return RunningNormalizer(self.return_mean.numpy(), self.return_var.numpy(), float(self.return_count),
                                 clip=math.inf)

    @torch.no_grad()
    def _merge_and_normalize_returns(self, returns: np.ndarray) -> tuple[np.ndarray, RunningNormalizer]:
        """Add the batch's reward returns (n_samples, N) to the running statistics; return them normalised
        and the updated statistics."""
        statistics = self._return_statistics()
        statistics.update(returns)
        self.return_mean.copy_(torch.as_tensor(statistics.mean))
        self.return_var.copy_(torch.as_tensor(statistics.var))
        self.return_count.fill_(statistics.count)
        return statistics.normalize(returns), statistics

    def _acceptable(self, case: CPOCase, constraint_value: float, kl: float, reward_gain: float,
                    cost_change: float) -> bool:
        if not np.isfinite(kl) or kl > self.config.max_kl:
            return False
        if case == CPOCase.INFEASIBLE_RECOVERY or constraint_value > 0:
            return cost_change < 0.0
        return constraint_value + cost_change <= 0.0 and reward_gain > 0.0

    def _update_critics(self, states: torch.Tensor, returns: torch.Tensor, cost_returns: torch.Tensor,
                        return_scale: torch.Tensor) -> dict[str, float]:
        """Step 3. The logged value_loss is in return units squared whatever value_normalization says:
        the last epoch's residuals (critic output - target) times return_scale (N,), the std of the
        normalisation (ones without it)."""
        states = states.float()
        returns, cost_returns = returns.float(), cost_returns.float()
        for _ in range(self.config.critic_epochs):
            residuals = self.value(states) - returns
            value_loss = (residuals**2).mean()
            predicted_costs = torch.cat([critic(states) for critic in self.cost_values], dim=-1)
            cost_value_loss = ((predicted_costs - cost_returns) ** 2).mean()
            self.value_optimizer.zero_grad()
            self.cost_optimizer.zero_grad()
            # one backward pass for both losses: the critics share no parameters, so each one's
            # gradient is that of its own loss (the sum passes the gradient 1 on unchanged)
            (value_loss + cost_value_loss).backward()
            self.value_optimizer.step()
            self.cost_optimizer.step()
        value_loss_return_units = float(((residuals.detach().double() * return_scale) ** 2).mean())
        return {"value_loss": value_loss_return_units, "cost_value_loss": float(cost_value_loss.detach())}

    # --- export -------------------------------------------------------------------------------
    def policy_state(self) -> list[dict[str, torch.Tensor]]:
        return [policy.state_dict() for policy in self.policies]
