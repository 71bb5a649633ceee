"""BL5: one PPO agent (Schulman et al. 2017, clipped surrogate) controlling the whole fleet.

The single action a in [-1, 1] is broadcast to every EVA. Each EVA maps [-1, 1] linearly onto its
own SOP limits [P_min^i, P_max^i] (eq. 7), so every EVA gets P^i = P_min^i + (a + 1)/2 (P_max^i -
P_min^i) and the fleet total is sum_i P^i = P_min + (a + 1)/2 (P_max - P_min) with the aggregate
limits P_min = sum_i P_min^i, P_max = sum_i P_max^i: broadcasting one action is exactly a linear
map of the fleet's aggregate power onto the aggregate limits, the single-agent control of BL5.

Observation: the fleet-level version of the 28 EVA features, built from the agents' observations
(rl.fleet.fleet_observation, torch-free for the evaluation and agent processes): the 24 grid loads,
sigma^2_k and c^k are common to all agents; E^k and |E^k - E^{k-1}| are summed over the EVAs (the
latter equals |E_fleet^k - E_fleet^{k-1}| whenever the EVAs move in the same direction, which the
broadcast action makes the rule).

Same reward, cost signal and safety layer as MACPO (the environment's); the cost is logged but, as
in the paper's BL5, PPO does not constrain it. Update per episode: GAE (gamma 0.99, lambda 0.95),
normalised advantages, clipped surrogate
    L = mean_t min(rho_t A_t, clip(rho_t, 1 - eps, 1 + eps) A_t)
for up to ppo_epochs epochs of shuffled minibatches, stopped early once the batch KL(old || new)
exceeds 1.5 x ppo_target_kl (Spinning Up), and the value network on the GAE returns.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from v2g_ros.rl.buffer import EpisodeBatch, generalized_advantages, normalize_advantages, with_final_value
from v2g_ros.rl.config import TrainConfig
from v2g_ros.rl.fleet import fleet_observation
from v2g_ros.rl.networks import GaussianPolicy, ValueNet

class PPO(nn.Module):
    n_policies = 1

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, config: TrainConfig):
        super().__init__()
        self.n_agents, self.obs_dim, self.state_dim, self.config = n_agents, obs_dim, state_dim, config
        self.policy = GaussianPolicy(obs_dim, 1, config.hidden_sizes, config.log_std_init, config.ppo_min_log_std)
        self.value = ValueNet(state_dim, 1, config.hidden_sizes)
        self.policy_optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.ppo_lr)
        self.value_optimizer = torch.optim.Adam(self.value.parameters(), lr=config.critic_lr)

    def policy_inputs(self, agent_obs: np.ndarray) -> np.ndarray:
        return fleet_observation(agent_obs, self.config.observation)

    @torch.no_grad()
    def act(self, obs: np.ndarray, generator: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
        action, log_prob = self.policy.sample(torch.as_tensor(obs)[:, 0], generator)
        return action.numpy(), log_prob[:, None].numpy()

    def env_actions(self, actions: np.ndarray) -> np.ndarray:
        """The one fleet action (B, 1), clipped to [-1, 1], broadcast to every EVA (B, n_agents)."""
        return np.repeat(np.clip(actions, -1.0, 1.0), self.n_agents, axis=1)

    def update(self, batch: EpisodeBatch, rng: np.random.Generator) -> dict[str, float | str]:
        cfg = self.config
        n_steps, n_days = batch.rewards.shape
        n_samples = n_steps * n_days
        states = batch.states_tensor()
        with torch.no_grad():
            values = with_final_value(self.value(states).double().numpy(), cfg.bootstrap_final_value)
        advantages, returns = generalized_advantages(batch.rewards[..., None], values, cfg.gamma, cfg.gae_lambda)
        advantages = torch.as_tensor(normalize_advantages(advantages.reshape(n_samples, 1))[:, 0]).float()
        returns = torch.as_tensor(returns.reshape(n_samples, 1)).float()
        obs = torch.as_tensor(batch.obs[:, :, 0].reshape(n_samples, self.obs_dim))
        actions = torch.as_tensor(batch.actions.reshape(n_samples, 1))
        old_log_prob = torch.as_tensor(batch.log_probs.reshape(n_samples))
        flat_states = states[:-1].reshape(n_samples, -1)
        minibatch = max(1, n_samples // cfg.ppo_minibatches)

        def batch_kl() -> float:
            """k3 estimator of KL(old || current) on the whole batch (Schulman 2020): (rho - 1) - log rho."""
            with torch.no_grad():
                log_ratio = self.policy.distribution(obs).log_prob(actions).sum(-1) - old_log_prob
                return float(((log_ratio.exp() - 1.0) - log_ratio).mean())

        clip_fractions = []
        epochs_run = 0
        for _ in range(cfg.ppo_epochs):
            if batch_kl() > 1.5 * cfg.ppo_target_kl:  # Spinning Up's early stop of the policy epochs
                break
            epochs_run += 1
            permutation = torch.as_tensor(rng.permutation(n_samples))
            for start in range(0, n_samples, minibatch):
                index = permutation[start : start + minibatch]
                log_prob = self.policy.distribution(obs[index]).log_prob(actions[index]).sum(-1)
                ratio = (log_prob - old_log_prob[index]).exp()
                clipped = ratio.clamp(1.0 - cfg.ppo_clip, 1.0 + cfg.ppo_clip)
                policy_loss = -torch.min(ratio * advantages[index], clipped * advantages[index]).mean()
                self.policy_optimizer.zero_grad()
                policy_loss.backward()
                nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.ppo_max_grad_norm)
                self.policy_optimizer.step()
                self.policy.project_log_std_()
                clip_fractions.append(float(((ratio.detach() - 1.0).abs() > cfg.ppo_clip).float().mean()))
        for _ in range(cfg.ppo_epochs):  # the critic always gets all its epochs
            permutation = torch.as_tensor(rng.permutation(n_samples))
            for start in range(0, n_samples, minibatch):
                index = permutation[start : start + minibatch]
                value_loss = ((self.value(flat_states[index]) - returns[index]) ** 2).mean()
                self.value_optimizer.zero_grad()
                value_loss.backward()
                self.value_optimizer.step()
        return {"kl_agent0": batch_kl(), "ppo_epochs_run": float(epochs_run),
                "std_agent0": float(self.policy.log_std.detach().exp().mean()),
                "clip_fraction": float(np.mean(clip_fractions)), "value_loss": float(value_loss.detach()),
                "policy_loss": float(policy_loss.detach())}

    def policy_state(self) -> list[dict[str, torch.Tensor]]:
        return [self.policy.state_dict()]
