"""The shipped checkpoints/macpo_imitation.pt (MACPO started from DAgger's imitation of MPC): it records what
it observes, which rule it corrects and its imitation rounds, and on the paper's day (in process, 509 EVs)
it keeps every constraint, brings every EV to its target and costs less than the rule it corrects."""

from __future__ import annotations

from pathlib import Path

from v2g_ros.core.config import load_config
from v2g_ros.core.env import run_policy_day
from v2g_ros.core.evaluation import DeadlineFlatRule
from v2g_ros.core.scenario import sample_scenario
from v2g_ros.rl.checkpoint import load_policy

CHECKPOINT = Path(__file__).resolve().parents[2] / "checkpoints" / "macpo_imitation.pt"


def day_cost(indices: dict) -> float:
    return indices["F1"] + indices["F2"] + indices["F3"]


def test_the_imitation_checkpoint_records_its_rounds():
    policy = load_policy(str(CHECKPOINT))
    assert (policy.observation_kind, policy.action_range, policy.action_reference) == (
        "scale_free", "feasible", "deadline_flat")
    rounds = policy.metadata["imitation"]
    assert [row["days"] for row in rounds] == [100, 200, 300]
    # each round's fit beats the rule alone on its held-back days (the labels are MPC's, not the rule's)
    assert all(row["fitted_loss"] < row["rule_loss"] for row in rounds)


def test_the_imitation_checkpoint_beats_its_rule_on_the_papers_day():
    policy = load_policy(str(CHECKPOINT))
    config = load_config()
    scenario = sample_scenario(config, config.seed)
    learned = run_policy_day(scenario, policy, config)
    rule = run_policy_day(scenario, DeadlineFlatRule(), config)
    assert learned.indices["violation_steps"] == 0
    assert learned.indices["departure_short_count"] == 0
    assert learned.indices["overload_kwh"] == 0.0
    # 351.8 $ against the rule's 394.2 on this day (F1 + F2 + F3; docs/results.md)
    assert day_cost(learned.indices) < day_cost(rule.indices) - 30.0
