"""Bags and training against the REAL graph (`v2g bringup` on a small scenario, its own ROS domain):

1. `v2g bringup --record BAG` records the day; `v2g bag info` / `export` read it; a lockstep replay
   of the recorded day into a fresh real eva_agent process (GRAPH's node, the shipped checkpoint)
   reproduces every recorded setpoint of that agent exactly.
2. `v2g bringup --train --days 2`: the agents publish RolloutTransitions, the trainer node learns
   once per day, versions advance, every agent acts with version d on day d (setpoints and
   transitions report it) and swaps only between days, everything is bagged; and the run equals
   `v2g train`'s in-process episodes for the same seeds (day 0 bit for bit but for the float32
   rewards; both days to 1e-5 relative, the released weights to 1e-5).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from bag_test_support import REPO, Processes, fresh_domain_id  # noqa: E402

from v2g_ros.bag.reader import decode_cdr, open_bag  # noqa: E402
from v2g_ros.graph import launch  # noqa: E402

N_SLOTS, N_AGENTS = 20, 4
DAYS = 2


def small_scenario(directory) -> str:
    raw = yaml.safe_load((REPO / "config" / "scenario_default.yaml").read_text())
    raw["fleet"]["n_ev"], raw["fleet"]["eva_sizes"] = 8, [2, 2, 2, 2]
    path = directory / "scenario_small.yaml"
    path.write_text(yaml.safe_dump(raw))
    return str(path)


def small_training(directory, scenario: str) -> str:
    raw = yaml.safe_load((REPO / "config" / "train_default.yaml").read_text())
    raw.update(episodes=DAYS, n_parallel_days=1, scenario_config=scenario, hidden_sizes=[16, 16], critic_epochs=2,
               cg_iterations=3, line_search_steps=3)
    path = directory / "train_small.yaml"
    path.write_text(yaml.safe_dump(raw))
    return str(path)


@pytest.fixture
def procs():
    processes = Processes(domain_id=fresh_domain_id())
    yield processes
    processes.stop_all()


def bringup_command(procs, *args: str) -> tuple[int, str]:
    process = procs.start("-m", "v2g_ros.commands.bringup", "--domain-id", str(launch.claim_domain_id()),
                          "--shutdown-timeout-s", "5", "--day-timeout-s", "300", *args)
    return procs.finish(process, timeout_s=900)


def messages(bag_dir, topic: str) -> list:
    bag = open_bag(bag_dir)
    store = bag.typestore()
    return [decode_cdr(store, m.data, type_name) for _, type_name, m in bag.iter_raw(topics=[topic])]


def test_bag_bringup_record_info_export_and_lockstep_replay_into_eva_agent(procs, tmp_path):
    scenario, bag_dir, logs = small_scenario(tmp_path), tmp_path / "day_bag", tmp_path / "logs"
    code, output = bringup_command(procs, "--config", scenario, "--seed", "3", "--log-dir", str(logs),
                                   "--record", str(bag_dir))
    assert code == 0, output
    assert "1 day(s) completed" in output

    code, info = procs.finish(procs.bag("info", str(bag_dir), "--json"))
    assert code == 0, info
    setpoints = messages(bag_dir, "/eva_0/setpoint")
    assert [m.timeslot for m in setpoints] == list(range(N_SLOTS))  # every slot's setpoint, once
    assert len(messages(bag_dir, "/grid/indices")) == 1
    csv_path = tmp_path / "setpoints.csv"
    code, output = procs.finish(procs.bag("export", str(bag_dir), "--topic", "/eva_0/setpoint", "-o", str(csv_path)))
    assert code == 0, output
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [float(r["power_kw"]) for r in rows] == [m.power_kw for m in setpoints]

    # A fresh real eva_agent for EVA 0 on the recorded day; the player stands in for the rest of the graph.
    # With the recorded run's key set the replayed messages verify (docs/security.md).
    agent = procs.start("-m", "v2g_ros.nodes", "eva_agent", "--ros-args", "-p", "eva_id:=0",
                        "-p", f"day_file:={logs / launch.DAY_FILE}", "-p", f"config:={scenario}",
                        "-p", f"keys:={logs / 'keys'}")
    procs.wait_for_lines(agent, ["policy checkpoint"])
    report = tmp_path / "replay.csv"
    code, output = procs.finish(procs.bag("replay", str(bag_dir), "--lockstep", "--wait-for", "/eva_0/setpoint",
                                          "--slot-timeout-s", "60", "--report-csv", str(report)), timeout_s=600)
    assert code == 0, output
    assert f"{N_SLOTS}/{N_SLOTS} outputs equal the recording" in output


def test_bag_bringup_train_over_topics_equals_in_process_training(procs, tmp_path):
    from v2g_ros.training.training_check import compare, in_process_run, read_trainer_bag
    from v2g_ros.rl.config import load_train_config

    scenario = small_scenario(tmp_path)
    training = small_training(tmp_path, scenario)
    trainer_bag, day_bag = tmp_path / "trainer_bag", tmp_path / "graph_bag"
    code, output = bringup_command(procs, "--config", scenario, "--train", "--train-config", training,
                                   "--days", str(DAYS), "--log-dir", str(tmp_path / "logs"),
                                   "--trainer-bag", str(trainer_bag), "--record", str(day_bag))
    assert code == 0, output
    assert f"{DAYS} day(s) completed" in output

    run = read_trainer_bag(trainer_bag)
    assert sorted(run.policies) == list(range(DAYS + 1))  # version 0, then one per learned day
    assert [m["version"] for m in run.metrics] == list(range(1, DAYS + 1))
    assert len(run.transitions) == DAYS * (N_SLOTS + 1) * N_AGENTS
    for t in run.transitions:  # day d acts with version d: swaps only at day boundaries
        assert t.policy_version == t.day
    for g in range(N_AGENTS):
        for m in messages(day_bag, f"/eva_{g}/setpoint"):
            assert m.policy_version == m.day
    assert len(messages(day_bag, "/trainer/transitions")) == len(run.transitions)  # the graph bag has them too

    reference = in_process_run(load_train_config(training), DAYS)
    worst = compare(run, reference, "graph_0")
    assert worst["days_compared"] == DAYS
    for name in ("obs", "global_state", "actions", "log_probs", "costs"):
        assert worst[name] <= 1e-5, (name, worst)
    assert worst["rewards"] <= 1e-6 and worst["weights"] <= 1e-5, worst
    np.testing.assert_allclose([m["reward"] for m in run.metrics],
                               [float(e.rewards.sum()) for e in reference], rtol=1e-6)
