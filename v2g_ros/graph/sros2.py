"""SROS2 policy files for the graph on a full ROS 2 install with DDS-Security (docs/security.md):
per process of the launch plan (its enclave) a DDS-Security permissions document that lets it
publish and subscribe exactly the topics of its row in the topic map (docs/graph.md), and the
domain's governance document (authenticated participants, signed and encrypted traffic,
permissions enforced). The files are XML; signing them into governance.p7s / permissions.p7s
with the keystore's permissions CA is SROS2's job (`ros2 security create_enclave` makes the
enclave, these files replace its default policy). DDS topic names are the ROS names with rt/.
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree

from v2g_ros.graph import topics

# Every ROS 2 node's own traffic (parameter events, rosout, the rmw's discovery information).
ROS_TOPICS = ("/parameter_events", "/rosout")
DISCOVERY_TOPIC = "ros_discovery_info"
VALID_FROM, VALID_TO = "2026-01-01T00:00:00", "2036-01-01T00:00:00"


def enclave_topics(n_eva: int) -> dict[str, tuple[list[str], list[str]]]:
    """Per enclave (process name of graph/launch.py, plus trainer and recorder) its
    (published, subscribed) ROS topic names, `*` where a name takes any EV."""
    every_eva = [f"/eva_{g}" for g in range(n_eva)]
    plan = {
        "dso_grid": ([topics.GRID_STATE, topics.DSO_INDICES, topics.DIAGNOSTICS],
                     [name for ns in every_eva for name in (f"{ns}/ledger", f"{ns}/state", f"{ns}/setpoint")]),
        "trainer": ([topics.TRAINER_POLICY, topics.TRAINER_METRICS], [topics.TRAINER_TRANSITIONS]),
        "recorder": ([], ["/*"]),
    }
    for g in range(n_eva):
        ev_states = topics.ev_state(g, 0).replace(topics.ev_node_name(0), "ev_*")
        plan[f"ev_host_{g}"] = ([ev_states, topics.ev_states_batched(g), topics.pos_proposal(g), topics.pos_vote(g),
                                 topics.DIAGNOSTICS],
                                [topics.GRID_STATE, topics.ev_setpoints(g), topics.pos_context(g), topics.pos_round(g)])
        plan[f"pos_allocator_{g}"] = (
            [topics.eva_state(g), topics.eva_ledger(g), topics.eva_setpoint(g), topics.ev_setpoints(g),
             topics.pos_context(g), topics.pos_round(g), topics.pos_commit(g), topics.DIAGNOSTICS],
            [topics.eva_setpoint(g), topics.GRID_STATE, ev_states, topics.ev_states_batched(g), topics.pos_proposal(g),
             topics.pos_vote(g)])
        # With trainer:=true an agent also reads every EVA's ledger and setpoint and the indices.
        plan[f"eva_agent_{g}"] = (
            [topics.eva_setpoint(g), topics.TRAINER_TRANSITIONS],
            [topics.GRID_STATE, topics.DSO_INDICES, topics.TRAINER_POLICY,
             *[name for ns in every_eva for name in (f"{ns}/ledger", f"{ns}/setpoint")]])
    return plan


def _topic_list(parent, tag: str, names: list[str]) -> None:
    element = ElementTree.SubElement(ElementTree.SubElement(parent, tag), "topics")
    for name in names:
        ElementTree.SubElement(element, "topic").text = name if name == DISCOVERY_TOPIC else "rt" + name


def permissions_xml(enclave: str, published: list[str], subscribed: list[str], domain_id: int | None) -> str:
    root = ElementTree.Element("dds")
    grant = ElementTree.SubElement(ElementTree.SubElement(root, "permissions"), "grant", name=enclave)
    ElementTree.SubElement(grant, "subject_name").text = f"CN=/{enclave}"
    validity = ElementTree.SubElement(grant, "validity")
    ElementTree.SubElement(validity, "not_before").text = VALID_FROM
    ElementTree.SubElement(validity, "not_after").text = VALID_TO
    rule = ElementTree.SubElement(grant, "allow_rule")
    _domains(rule, domain_id)
    _topic_list(rule, "publish", [*published, *ROS_TOPICS, DISCOVERY_TOPIC])
    _topic_list(rule, "subscribe", [*subscribed, "/parameter_events", DISCOVERY_TOPIC])
    ElementTree.SubElement(grant, "default").text = "DENY"
    ElementTree.indent(root)
    return ElementTree.tostring(root, encoding="unicode") + "\n"


def _domains(parent, domain_id: int | None) -> None:
    domains = ElementTree.SubElement(parent, "domains")
    if domain_id is None:  # any domain: a run claims one when it starts (graph/launch.py)
        ElementTree.SubElement(ElementTree.SubElement(domains, "id_range"), "min").text = "0"
    else:
        ElementTree.SubElement(domains, "id").text = str(domain_id)


def governance_xml(domain_id: int | None) -> str:
    root = ElementTree.Element("dds")
    domain_rule = ElementTree.SubElement(ElementTree.SubElement(root, "domain_access_rules"), "domain_rule")
    _domains(domain_rule, domain_id)
    for tag, value in (("allow_unauthenticated_participants", "false"), ("enable_join_access_control", "true"),
                       ("discovery_protection_kind", "ENCRYPT"), ("liveliness_protection_kind", "ENCRYPT"),
                       ("rtps_protection_kind", "SIGN")):
        ElementTree.SubElement(domain_rule, tag).text = value
    topic_rule = ElementTree.SubElement(ElementTree.SubElement(domain_rule, "topic_access_rules"), "topic_rule")
    for tag, value in (("topic_expression", "*"), ("enable_discovery_protection", "true"),
                       ("enable_liveliness_protection", "true"), ("enable_read_access_control", "true"),
                       ("enable_write_access_control", "true"), ("metadata_protection_kind", "ENCRYPT"),
                       ("data_protection_kind", "ENCRYPT")):
        ElementTree.SubElement(topic_rule, tag).text = value
    ElementTree.indent(root)
    return ElementTree.tostring(root, encoding="unicode") + "\n"


def write_policy(directory: str | Path, n_eva: int, domain_id: int | None = None) -> list[Path]:
    """governance.xml and <enclave>/permissions.xml for every enclave of the graph; the files written."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = [directory / "governance.xml"]
    written[0].write_text(governance_xml(domain_id))
    for enclave, (published, subscribed) in enclave_topics(n_eva).items():
        path = directory / enclave / "permissions.xml"
        path.parent.mkdir(exist_ok=True)
        path.write_text(permissions_xml(enclave, published, subscribed, domain_id))
        written.append(path)
    return written
