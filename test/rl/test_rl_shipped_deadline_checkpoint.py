"""The shipped checkpoints/macpo_deadline.pt: it records what it observes and which rule it corrects,
and on the paper's day (in process, 509 EVs) it keeps every constraint, brings every EV to its
target, moves the day away from its rule and costs less than the plain flat-load rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from v2g_ros.core.config import load_config
from v2g_ros.core.env import run_policy_day
from v2g_ros.core.evaluation import DeadlineFlatRule, FlatLoadRule
from v2g_ros.core.scenario import sample_scenario
from v2g_ros.rl.checkpoint import load_policy

CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "macpo_deadline.pt"


def day_cost(indices: dict) -> float:
    return indices["F1"] + indices["F2"] + indices["F3"]


def test_the_deadline_checkpoint_corrects_its_rule_on_the_papers_day():
    policy = load_policy(str(CHECKPOINT))
    assert (policy.observation_kind, policy.action_range, policy.action_reference) == (
        "scale_free", "feasible", "deadline_flat")
    config = load_config()
    scenario = sample_scenario(config, config.seed)
    learned = run_policy_day(scenario, policy, config)
    rule = run_policy_day(scenario, DeadlineFlatRule(), config)
    flat = run_policy_day(scenario, FlatLoadRule(), config)
    assert learned.indices["violation_steps"] == 0
    assert learned.indices["departure_short_count"] == 0
    assert learned.indices["overload_kwh"] == 0.0
    # the corrections move the day (they are not all zero) ...
    assert np.max(np.abs(learned.eva_power_kw - rule.eva_power_kw)) > 1.0
    # ... and keep it below the flat-load rule, which ignores tariff and departures (1,088 $ on this
    # day; the deadline rule 395, the checkpoint 445)
    assert day_cost(learned.indices) < day_cost(flat.indices)
