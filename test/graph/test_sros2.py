"""The generated SROS2 policy (graph/sros2.py): each process may publish only its own topics, and
the plan is closed (every topic a process reads, another may write)."""

from __future__ import annotations

from fnmatch import fnmatch
from xml.etree import ElementTree

from v2g_ros.graph.sros2 import enclave_topics, write_policy


def granted(path, kind: str) -> list[str]:
    return [topic.text for topic in ElementTree.parse(path).getroot().find(f"permissions/grant/allow_rule/{kind}/topics")]


def test_an_ev_host_may_write_its_evs_topics_only(tmp_path):
    write_policy(tmp_path, 4)
    published = granted(tmp_path / "ev_host_1" / "permissions.xml", "publish")

    def allowed(topic: str) -> bool:
        return any(fnmatch(topic, pattern) for pattern in published)

    assert allowed("rt/eva_1/ev_0133/state") and allowed("rt/eva_1/pos/vote")
    assert not allowed("rt/grid/state") and not allowed("rt/eva_0/ev_0003/state")
    assert not allowed("rt/eva_1/ev_setpoints") and not allowed("rt/trainer/policy")
    assert ElementTree.parse(tmp_path / "governance.xml").getroot().find(
        "domain_access_rules/domain_rule/allow_unauthenticated_participants").text == "false"


def test_every_topic_a_process_reads_another_may_write():
    plan = enclave_topics(4)
    written = [topic for published, _ in plan.values() for topic in published]
    for enclave, (_, subscribed) in plan.items():
        if enclave == "recorder":
            continue  # reads everything
        for topic in subscribed:
            assert any(fnmatch(topic, pattern) or fnmatch(pattern, topic) for pattern in written), (enclave, topic)
