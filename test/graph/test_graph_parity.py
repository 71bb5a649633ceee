"""The graph's day equals the in-process day (core env.run_policy_day) for the same scenario, seed
and policy: every EV's SOC trajectory and every EVA's power to 1e-9."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces not built (scripts/bootstrap)")

from graph_harness import bringup_args, day_results, running_graph  # noqa: E402

from v2g_ros.graph import launch  # noqa: E402
from v2g_ros.core.config import load_config  # noqa: E402
from v2g_ros.core.env import run_policy_day  # noqa: E402
from v2g_ros.core.observation import observation_dim  # noqa: E402
from v2g_ros.rl.checkpoint import load_policy, save_policy_checkpoint  # noqa: E402
from v2g_ros.rl.normalizer import RunningNormalizer  # noqa: E402
from v2g_ros.core.scenario import sample_scenario  # noqa: E402
from v2g_ros.graph.agent_node import FALLBACK_ACTIONS, RULE_POLICIES  # noqa: E402
from graph_harness import small_config  # noqa: E402

SEED = 3


def in_process_day(config_path, policy: str, checkpoint: Path | None = None):
    config = load_config(config_path)
    scenario = sample_scenario(config, SEED)
    if checkpoint is not None:
        return scenario, run_policy_day(scenario, load_policy(checkpoint), config)
    if policy in RULE_POLICIES:  # the rules: FLAT / FLAT_DEADLINE in the evaluation, policy:=flat_load / flat_deadline
        return scenario, run_policy_day(scenario, RULE_POLICIES[policy](), config)
    action = FALLBACK_ACTIONS[policy]
    return scenario, run_policy_day(scenario, lambda obs: np.full(obs.shape[0], action), config)


def scale_free_checkpoint(path: Path, action_reference: str = "none") -> Path:
    """An untrained MACPO on the scale-free observation with a normaliser that makes its actions move
    with the observation: the graph's agents must compute that observation (and, with an action
    reference, the reference's action) as the env does."""
    import torch

    from v2g_ros.rl.config import TrainConfig
    from v2g_ros.rl.macpo import MACPO

    torch.manual_seed(7)
    cfg = TrainConfig(observation="scale_free", action_range="feasible", action_reference=action_reference)
    dim = observation_dim("scale_free")
    algorithm = MACPO(4, dim, 1, cfg)
    normalizer = RunningNormalizer(np.zeros((4, dim)), np.full((4, dim), 0.01), 1.0, 10.0)  # inputs x 10
    return save_policy_checkpoint(path, "macpo", 4, dim, cfg.to_dict(), algorithm.policy_state(), normalizer)


@pytest.mark.parametrize("policy, batched", [("uncontrolled", False), ("zero", True), ("flat_load", True),
                                             ("flat_deadline", True), ("checkpoint:none", True),
                                             ("checkpoint:flat_load", True), ("checkpoint:deadline_flat", True)],
                         ids=["per-ev-pos-rounds-uncontrolled", "batched-zero", "batched-flat-load-rule",
                              "batched-flat-deadline-rule", "batched-scale-free-checkpoint",
                              "batched-flat-load-reference-checkpoint", "batched-deadline-flat-reference-checkpoint"])
def test_graph_day_equals_in_process_day(tmp_path, policy, batched):
    config_path = small_config(tmp_path)
    checkpoint = (scale_free_checkpoint(tmp_path / "scale_free.pt", action_reference=policy.partition(":")[2])
                  if policy.startswith("checkpoint:") else None)
    args = bringup_args(config_path, tmp_path / "logs", SEED, policy="checkpoint" if checkpoint else policy,
                        batched=batched, checkpoint=checkpoint)
    with running_graph(args) as processes:
        error = launch.wait_for_day(processes, args.day_timeout_s)
    assert error is None, error
    dso, evas = day_results(tmp_path / "logs")
    scenario, expected = in_process_day(config_path, policy, checkpoint)
    if checkpoint is not None or policy in RULE_POLICIES:  # the policy's actions vary with what it observes
        assert np.ptp(expected.eva_power_kw) > 1.0
    fleet = scenario.fleet

    assert dso["timed_out_slots"] == []
    np.testing.assert_allclose(np.array(dso["eva_power_kw"]), expected.eva_power_kw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(dso["grid_load_kw"]), expected.grid_load_kw, rtol=0, atol=1e-9)
    boundary = np.arange(scenario.time.n_slots + 1)[None, :]
    for eva in evas:
        ids = eva["ev_ids"]
        present = (boundary >= fleet.arrival_slot[ids, None]) & (boundary <= fleet.departure_slot[ids, None])
        graph_soc = eva["energy_kwh"] / fleet.capacity_kwh[ids, None]
        env_soc = expected.energy_kwh[ids] / fleet.capacity_kwh[ids, None]
        np.testing.assert_allclose(graph_soc[present], env_soc[present], rtol=0, atol=1e-9)
        np.testing.assert_allclose(eva["power_kw"], expected.ev_power_kw[ids], rtol=0, atol=1e-9)
        assert not eva["fallback"].any()
        # The EVA state reports what the DSO's budget message says it projected, whichever of the
        # agent's setpoint and the budget reached the allocator first: its violations are the DSO's,
        # slot by slot the env's CMDP cost, and no setpoint came twice.
        counters = dict(zip(eva["counter_names"], eva["counter_values"]))
        g = int(fleet.eva_index[ids[0]])
        assert int(eva["violation"].sum()) == dso["eva_violations"][g]
        np.testing.assert_array_equal(eva["violation"], expected.cost[:, g] > 0)
        assert counters["rejected_duplicate_timeslot"] == 0 and not eva["held"].any()
        if not batched:  # honest EVs: every PoS round commits at the first proposal
            assert counters["pos_rounds_rejected"] == 0 and counters["pos_votes_against"] == 0
    # The day's indices agree too (F3 from the EV nodes' own SOH after the day).
    for key in ("F1", "F2", "F3"):
        assert dso[key] == pytest.approx(expected.indices[key], abs=1e-6)
    assert dso["violations"] == int(expected.indices["violation_steps"])
    # The uncontrolled policy asks for more than the envelopes allow: the projection must have acted.
    if policy == "uncontrolled":
        assert dso["violations"] > 0
