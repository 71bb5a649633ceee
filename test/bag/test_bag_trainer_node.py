"""The trainer node over real topics: an in-test publisher (bag_test_nodes.py transitions) sends
two graphs' days of RolloutTransitions; the node learns once, publishes policy version 1, bags
transitions, policy updates and metrics, and its weights equal the in-process TopicTrainer's
for the same transitions. (GRAPH's eva_agent does not publish transitions yet: this publisher
stands in for it.)"""

from __future__ import annotations

import json

import pytest
import torch
import yaml

pytest.importorskip("v2g_interfaces.msg", reason="v2g_interfaces is not built (scripts/bootstrap)")

from bag_test_support import (GRAPHS, TRAINER_DIMS, Processes, fresh_domain_id, random_days,  # noqa: E402
                              rollout_transitions, small_train_config)

from v2g_ros.bag.reader import decode_cdr, open_bag  # noqa: E402
from v2g_ros.training.trainer import TopicTrainer, load_release  # noqa: E402


@pytest.fixture
def procs():
    processes = Processes(domain_id=fresh_domain_id())
    yield processes
    processes.stop_all()


def test_bag_trainer_node_learns_from_topics_like_in_process(procs, tmp_path):
    cfg = small_train_config()
    config_path = tmp_path / "train.yaml"
    config_path.write_text(yaml.safe_dump({k: list(v) if isinstance(v, tuple) else v
                                           for k, v in cfg.to_dict().items()}))
    bag_dir = tmp_path / "training"
    trainer = procs.start("-m", "v2g_ros.training.trainer_node", "--graph-ids", *GRAPHS,
                          "--state-dim", str(TRAINER_DIMS["state_dim"]), "--n-agents", str(TRAINER_DIMS["n_agents"]),
                          "--n-slots", str(TRAINER_DIMS["n_slots"]), "--episodes", "1",
                          "--train-config", str(config_path), "--bag", str(bag_dir))
    code, output = procs.finish(procs.node("transitions", "21"))
    assert code == 0, output
    assert "format v2g_ros.policy" in output
    code, trainer_output = procs.finish(trainer)
    assert code == 0, trainer_output

    bag = open_bag(bag_dir)
    counts = {t.name: t.message_count for t in bag.topics}
    n_transitions = len(GRAPHS) * (TRAINER_DIMS["n_slots"] + 1) * TRAINER_DIMS["n_agents"]
    assert counts == {"/trainer/transitions": n_transitions, "/trainer/policy": 2, "/trainer/metrics": 1}
    store = bag.typestore()
    updates = [decode_cdr(store, m.data, t) for _, t, m in bag.iter_raw(["/trainer/policy"])]
    assert [u.version for u in updates] == [0, 1]
    assert updates[1].sha256 in output
    metrics = [decode_cdr(store, m.data, t) for _, t, m in bag.iter_raw(["/trainer/metrics"])]
    assert json.loads(metrics[0].message)["version"] == 1

    reference = TopicTrainer(cfg, TRAINER_DIMS["n_agents"], TRAINER_DIMS["obs_dim"], TRAINER_DIMS["state_dim"],
                             TRAINER_DIMS["n_slots"], GRAPHS)
    days = random_days(21, **TRAINER_DIMS)
    for transition in rollout_transitions(days):
        reference.add(transition)
    over_topics = load_release(bytes(updates[1].weights), updates[1].sha256)["policies"]
    in_process = reference.algorithm.policy_state()
    for ours, theirs in zip(over_topics, in_process):
        for name in theirs:
            assert torch.equal(ours[name], theirs[name]), name
