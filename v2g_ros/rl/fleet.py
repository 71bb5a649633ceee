"""BL5's fleet observation: the 28 EVA features of the paper (Sec. III-A) for the whole fleet.

Kept free of torch so that acting with a loaded BL5 policy (`checkpoint.load_policy`) needs numpy
only, like the MACPO agents: the 24 grid loads, sigma^2_k and c^k are common to all agents; E^k and
|E^k - E^{k-1}| are summed over the EVAs.
"""

from __future__ import annotations

import numpy as np

# indices of the EVA observation (paper Sec. III-A state: P^{k-23..k}, E^k, sigma^2_k, c^k, |dE|)
ENERGY_FEATURE = 24
ENERGY_CHANGE_FEATURE = 27
SUMMED_FEATURES = (ENERGY_FEATURE, ENERGY_CHANGE_FEATURE)


def fleet_observation(agent_obs: np.ndarray) -> np.ndarray:
    """(..., n_agents, 28) -> (..., 1, 28): common features from agent 0, E and |dE| summed."""
    obs = np.asarray(agent_obs, dtype=np.float64)
    fleet = obs[..., :1, :].copy()
    for feature in SUMMED_FEATURES:
        fleet[..., 0, feature] = obs[..., feature].sum(axis=-1)
    return fleet
