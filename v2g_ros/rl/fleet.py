"""BL5's fleet observation: what one agent controlling the whole fleet observes.

Kept free of torch so that acting with a loaded BL5 policy (`checkpoint.load_policy`) needs numpy
only, like the MACPO agents. Paper observation (Sec. III-A, 28 features): the 24 grid loads,
sigma^2_k and c^k are common to all agents; E^k and |E^k - E^{k-1}| are summed over the EVAs.
Scale-free observation: core/observation.fleet_observation (the fleet's sums, ratios recomputed).
"""

from __future__ import annotations

import numpy as np

from v2g_ros.core import observation

# indices of the paper's EVA observation (P^{k-23..k}, E^k, sigma^2_k, c^k, |dE|)
ENERGY_FEATURE = 24
ENERGY_CHANGE_FEATURE = 27
SUMMED_FEATURES = (ENERGY_FEATURE, ENERGY_CHANGE_FEATURE)


def fleet_observation(agent_obs: np.ndarray, kind: str = "paper") -> np.ndarray:
    """(..., n_agents, obs_dim) -> (..., 1, obs_dim): the fleet as one agent, for observation `kind`."""
    if kind == "scale_free":
        return observation.fleet_observation(agent_obs)
    observation.check_kind(kind)
    obs = np.asarray(agent_obs, dtype=np.float64)
    fleet = obs[..., :1, :].copy()
    for feature in SUMMED_FEATURES:
        fleet[..., 0, feature] = obs[..., feature].sum(axis=-1)
    return fleet
