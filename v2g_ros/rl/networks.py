"""The three network types of the paper's Fig. 5 (Section III-A, last paragraphs).

- GaussianPolicy (one per agent): fully connected ReLU layers -> tanh mean in [-1, 1] (the paper's
  "sigmoid layer with bounded continuous actions within [-1, 1]": tanh(x) = 2 sigmoid(2x) - 1),
  Gaussian exploration with a learnable, state-independent log standard deviation, optionally
  bounded below (min_log_std: the trust-region steps otherwise shrink the std towards 0 long before
  the mean has converged, docs/training.md "Exploration floor"). Samples are
  clipped to [-1, 1] when applied to the environment; the log-probability is that of the unclipped
  sample (the usual TRPO/PPO treatment of box actions).
- CentralValue: V(s) on the environment's global state with one output per agent (the team reward
  is shared, each head is the critic of one agent's advantage).
- a per-agent cost value network V_C^i(s): the same MLP with one output, also on the global state.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import nn
from torch.func import functional_call, jacrev, vmap


def mlp(in_dim: int, hidden_sizes: Sequence[int], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = in_dim
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], log_std_init: float,
                 min_log_std: float | None = None):
        super().__init__()
        if min_log_std is not None and log_std_init < min_log_std:
            raise ValueError(f"log_std_init = {log_std_init} is below min_log_std = {min_log_std}")
        self.min_log_std = min_log_std
        self.mean_net = mlp(obs_dim, hidden_sizes, act_dim)
        # small last layer: the initial policy is close to a = 0 with the configured spread
        with torch.no_grad():
            self.mean_net[-1].weight.mul_(0.01)
            self.mean_net[-1].bias.zero_()
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    @torch.no_grad()
    def project_log_std_(self) -> None:
        """Clamp log sigma onto [min_log_std, inf) in place (the projection after a parameter step)."""
        if self.min_log_std is not None:
            self.log_std.clamp_(min=self.min_log_std)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mean_net(obs))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        # no argument validation: a line-search trial point with an underflowed std must give an
        # infinite KL (and be rejected), not an exception
        return torch.distributions.Normal(self.mean_action(obs), self.log_std.exp().expand(obs.shape[0], -1),
                                          validate_args=False)

    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, log-prob) with the noise drawn from the given generator (reproducible rollouts)."""
        dist = self.distribution(obs)
        noise = torch.randn(dist.mean.shape, generator=generator)
        action = dist.mean + dist.stddev * noise
        return action, dist.log_prob(action).sum(-1)


    def fisher_vector_product(self, obs: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """v -> F v with F the Hessian of mean_t KL(pi_theta0(.|o_t) || pi_theta(.|o_t)) at theta0 (exact).

        For a Gaussian with mean mu_theta(o) and state-independent log std u, at theta = theta0 the
        Hessian is block diagonal: (1/T) sum_t J_t^T diag(1/sigma^2) J_t for the mean network's
        parameters (J_t = d mu(o_t) / d theta; the term with d^2 mu vanishes because dKL/dmu = 0
        there) and 2 I for u. The per-sample Jacobian is computed once (torch.func), so each product
        costs two small matrix products instead of a double backward pass; v may be a matrix
        (P, m) of m vectors at once.
        """
        names = [name for name, _ in self.mean_net.named_parameters()]
        params = {name: p.detach() for name, p in self.mean_net.named_parameters()}

        def mean_of_one(parameters, single_obs):
            return torch.tanh(functional_call(self.mean_net, parameters, (single_obs[None],)))[0]

        jacobians = vmap(jacrev(mean_of_one), in_dims=(None, 0))(params, obs.detach())
        n_samples = obs.shape[0]
        jacobian = torch.cat([jacobians[n].reshape(n_samples, self.log_std.numel(), -1) for n in names], dim=-1)
        jacobian = jacobian.double().reshape(n_samples * self.log_std.numel(), -1)  # rows (sample, action dim)
        inverse_variance = torch.exp(-2.0 * self.log_std.detach()).double().repeat(n_samples)
        # self.parameters() yields log_std (registered on this module) before the mean network's
        n_std = self.log_std.numel()
        assert next(iter(self.named_parameters()))[0] == "log_std"

        def product(v: torch.Tensor) -> torch.Tensor:  # v: (P,) or (P, m)
            v = v.double()
            if v.ndim == 1:
                weighted = (jacobian @ v[n_std:]) * inverse_variance
                return torch.cat([2.0 * v[:n_std], (jacobian.T @ weighted) / n_samples])
            weighted = (jacobian @ v[n_std:]) * inverse_variance[:, None]
            # (w^T J)^T is J^T w, the same sums to the last bit (the 60-episode training is identical),
            # and MKL computes it in half the time (0.21 vs 0.43 ms for J of 100 x 6,081)
            return torch.cat([2.0 * v[:n_std], (weighted.T @ jacobian).T / n_samples])

        return product


class ValueNet(nn.Module):
    """MLP critic with `n_outputs` heads (n_agents for the central reward critic, 1 for a cost critic)."""

    def __init__(self, state_dim: int, n_outputs: int, hidden_sizes: Sequence[int]):
        super().__init__()
        self.net = mlp(state_dim, hidden_sizes, n_outputs)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


def flat_parameters(module: nn.Module) -> torch.Tensor:
    return torch.cat([p.data.reshape(-1) for p in module.parameters()])


def set_flat_parameters(module: nn.Module, flat: torch.Tensor) -> None:
    offset = 0
    for p in module.parameters():
        n = p.numel()
        p.data.copy_(flat[offset : offset + n].view_as(p))
        offset += n


def flat_grad(output: torch.Tensor, module: nn.Module, create_graph: bool = False,
              retain_graph: bool | None = None) -> torch.Tensor:
    grads = torch.autograd.grad(output, list(module.parameters()), create_graph=create_graph,
                                retain_graph=retain_graph, allow_unused=True)
    return torch.cat([
        (g if g is not None else torch.zeros_like(p)).reshape(-1) for g, p in zip(grads, module.parameters())
    ])
