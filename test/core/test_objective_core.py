"""Objective terms (eqs. 1-4, 8-13) and the training reward against hand-computed cases."""

import numpy as np
import pytest

from v2g_ros.core import objective
from v2g_ros.core.scenario import CostParams
from v2g_ros.core.time_axis import Profiles


def profiles_3():
    return Profiles(base_load_kw=np.array([100.0, 200.0, 300.0]), pv_kw=np.array([0.0, 50.0, 0.0]),
                    wind_kw=np.array([10.0, 0.0, 20.0]), tariff_per_kwh=np.array([0.5, 1.0, 0.2]),
                    history_grid_load_kw=np.zeros(24))


def test_hand_computed_terms():
    profiles = profiles_3()
    costs = CostParams(alpha_per_kw2=0.01, psi_per_kw=0.1, battery_cost_per_kwh=300, replacement_labour=240, soh_end_of_life=0.8)
    eva_power = np.array([[10.0, -20.0, 30.0], [0.0, 20.0, 0.0]])  # (G=2, K=3), total [10, 0, 30]
    # P = [90, 150, 280] + [10, 0, 30] = [100, 150, 310]; mean 186.667
    load = np.array([100.0, 150.0, 310.0])
    sigma2 = np.mean((load - load.mean()) ** 2)
    f1 = np.mean([-10 + 10, -50 + 0, -20 + 30])  # = -13.333
    soh_before = np.array([97.0, 97.0, 97.0])
    soh_after = np.array([96.9, 97.0, 96.95])
    eva_index = np.array([0, 1, 1])
    terms = objective.objective_terms(profiles, eva_power, soh_before, soh_after, np.full(3, 24.0), eva_index, costs, 2.0)
    assert terms.sigma2 == pytest.approx(sigma2)
    assert terms.f1 == pytest.approx(f1)
    assert terms.F1 == pytest.approx(0.01 * sigma2 + 0.1 * f1)
    np.testing.assert_allclose(terms.F2_per_eva, [(0.5 * 10 - 1.0 * 20 + 0.2 * 30) * 2, 1.0 * 20 * 2])
    price = 300 * 24 + 240 / 0.2  # 8400 per unit SOH
    np.testing.assert_allclose(terms.F3_per_eva, [price * 0.001, price * 0.0005])
    assert terms.total == pytest.approx(terms.F1 + terms.F2 + terms.F3)
    assert objective.paper_reward(terms) == pytest.approx(1.0 / terms.total)


def test_training_rewards_sum_to_minus_objective_over_scale():
    profiles = profiles_3()
    costs = CostParams(psi_per_kw=0.05)
    rng = np.random.default_rng(0)
    eva_power = rng.normal(0, 50, size=(5, 4, 3))  # B=5 days, G=4, K=3
    F3 = rng.uniform(0, 100, size=5)
    reference = rng.uniform(100, 300, size=5)
    rewards = objective.training_reward_steps(profiles, eva_power, F3, reference, costs, 1.0, 1000.0)
    total = eva_power.sum(axis=-2)
    F1 = (costs.alpha_per_kw2 * objective.load_variance_kw2(objective.grid_load_kw(profiles, total))
          + costs.psi_per_kw * objective.mean_net_load_kw(profiles, total))
    F2 = objective.charging_cost(profiles.tariff_per_kwh, total, 1.0)
    np.testing.assert_allclose(rewards.sum(axis=-1), -(F1 + F2 + F3) / 1000.0)
