"""Transport settings and deployment plans, without DDS: the Fast DDS profile each setting writes,
and the one-line errors of a bad setting or plan (graph/transport.py, graph/deployment.py)."""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest
import yaml

from v2g_ros.commands import bringup
from v2g_ros.core.errors import ConfigError
from v2g_ros.graph import deployment, launch, transport
from v2g_ros.graph.transport import DISCOVERY_SERVER, LOCALHOST, NETWORK, Transport

NS = {"dds": "http://www.eprosima.com"}
N_EVA = 2
ADDRESSES = {"control": "10.1.0.1", "site_0": "10.1.0.2", "site_1": "10.1.0.3"}


def participant(xml: str):
    root = ElementTree.fromstring(xml)
    return root, root.find("dds:profiles/dds:participant/dds:rtps", NS)


def addresses(element, path: str) -> list[str]:
    return [a.text for a in element.findall(f"{path}/dds:locator/dds:udpv4/dds:address", NS)]


@pytest.mark.parametrize("setting", [Transport(), Transport(NETWORK, "10.1.0.2", ("10.1.0.1", "10.1.0.2")),
                                     Transport(DISCOVERY_SERVER, "10.1.0.2", servers=("10.1.0.1:11888",))],
                         ids=[LOCALHOST, NETWORK, DISCOVERY_SERVER])
def test_every_setting_is_udp_only_without_shared_memory(setting):
    root, rtps = participant(transport.profile_xml(setting))
    assert [t.text for t in root.findall("dds:profiles/dds:transport_descriptors/dds:transport_descriptor/dds:type",
                                         NS)] == ["UDPv4"]
    assert rtps.find("dds:useBuiltinTransports", NS).text == "false"  # no SHM beside our UDPv4
    assert transport.transport_environment(setting)[transport.DISCOVERY_RANGE_ENV] == "SUBNET"


def test_localhost_keeps_discovery_on_the_loopback():
    _, rtps = participant(transport.profile_xml(Transport()))
    assert addresses(rtps, "dds:builtin/dds:metatrafficUnicastLocatorList") == ["127.0.0.1"]
    assert addresses(rtps, "dds:builtin/dds:initialPeersList") == ["127.0.0.1"]
    assert rtps.find("dds:builtin/dds:discovery_config", NS) is None


def test_network_announces_the_host_address_and_probes_every_peer():
    _, rtps = participant(transport.profile_xml(Transport(NETWORK, "10.1.0.2", ("10.1.0.1", "10.1.0.2", "10.1.0.1"))))
    assert addresses(rtps, "dds:builtin/dds:metatrafficUnicastLocatorList") == ["10.1.0.2"]
    assert addresses(rtps, "dds:defaultUnicastLocatorList") == ["10.1.0.2"]
    assert addresses(rtps, "dds:builtin/dds:initialPeersList") == ["10.1.0.1", "10.1.0.2"]


def test_discovery_server_clients_name_every_server():
    setting = Transport(DISCOVERY_SERVER, "10.1.0.2", servers=("10.1.0.1:11888", "10.1.0.9"))
    _, rtps = participant(transport.profile_xml(setting))
    config = rtps.find("dds:builtin/dds:discovery_config", NS)
    assert config.find("dds:discoveryProtocol", NS).text == "CLIENT"
    servers = config.findall("dds:discoveryServersList/dds:locator/dds:udpv4", NS)
    assert [(s.find("dds:address", NS).text, int(s.find("dds:port", NS).text)) for s in servers] == [
        ("10.1.0.1", 11888), ("10.1.0.9", transport.DEFAULT_SERVER_PORT)]
    assert addresses(rtps, "dds:builtin/dds:initialPeersList") == []
    server_root, server_rtps = participant(transport.server_profile_xml("10.1.0.1", 11888))
    assert server_rtps.find("dds:builtin/dds:discovery_config/dds:discoveryProtocol", NS).text == "SERVER"
    assert server_rtps.find("dds:useBuiltinTransports", NS).text == "false"


def test_a_users_own_profile_wins():
    env = {transport.PROFILES_FILE_ENV: "/etc/my_fastdds.xml"}
    transport.apply_graph_transport(env)
    assert env == {transport.PROFILES_FILE_ENV: "/etc/my_fastdds.xml", transport.DISCOVERY_RANGE_ENV: "LOCALHOST"}
    env = dict(transport.loopback_udp_environment())  # a profile of ours is replaced by the setting's
    transport.apply_graph_transport(env, Transport(NETWORK, "10.1.0.2", ("10.1.0.1",)))
    assert env[transport.PROFILES_FILE_ENV] == str(transport.profile_path(Transport(NETWORK, "10.1.0.2", ("10.1.0.1",))))


@pytest.mark.parametrize("setting, words", [
    (Transport("multicast"), "kind 'multicast' is not one of"),
    (Transport(NETWORK, "", ("10.1.0.1",)), "network needs this host's address"),
    (Transport(NETWORK, "10.1.0.2"), "network needs the peers' addresses"),
    (Transport(NETWORK, "10.1.0.2", ("10.1.0.300",)), "'10.1.0.300' is not an IPv4 address"),
    (Transport(DISCOVERY_SERVER, "10.1.0.2"), "discovery-server needs at least one server"),
    (Transport(DISCOVERY_SERVER, servers=("10.1.0.1:70000",)), "port '70000' of '10.1.0.1:70000' is not in 1..65535"),
])
def test_an_incomplete_setting_is_one_line(setting, words):
    with pytest.raises(ConfigError, match=words) as error:
        setting.check()
    assert "\n" not in str(error.value)


def graph_names() -> list[str]:
    return [node.name for node in launch.graph_nodes(N_EVA)]


def plan_dict(kind: str = NETWORK) -> dict:
    hosts = {"control": {"address": ADDRESSES["control"], "processes": ["dso_grid", "eva_agent_0", "eva_agent_1"]}}
    for g in range(N_EVA):
        hosts[f"site_{g}"] = {"address": ADDRESSES[f"site_{g}"], "processes": [f"ev_host_{g}", f"pos_allocator_{g}"]}
    plan = {"transport": kind, "domain_id": 17, "hosts": hosts}
    return plan | ({"discovery_server": "control"} if kind == DISCOVERY_SERVER else {})


def write(tmp_path: Path, plan: dict) -> Path:
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(plan))
    return path


def args_for(plan_path: Path, host: str, domain_id=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    argv = ["--plan", str(plan_path), "--host", host] + (["--domain-id", str(domain_id)] if domain_id is not None else [])
    return parser.parse_args(argv)


def processes(tmp_path: Path) -> list[launch.NodeProcess]:
    return [launch.NodeProcess(name, ["true"], tmp_path / f"{name}.log") for name in graph_names()]


def test_a_host_starts_its_share_in_the_graphs_order(tmp_path):
    path = write(tmp_path, plan_dict())
    share = deployment.host_share(args_for(path, "control"), processes(tmp_path), tmp_path)
    assert [p.name for p in share.processes] == ["dso_grid", "eva_agent_0", "eva_agent_1"] and share.runs_dso
    assert share.transport == Transport(NETWORK, ADDRESSES["control"], tuple(ADDRESSES.values()))
    assert share.domain_id == 17 and share.helpers == []
    site = deployment.host_share(args_for(path, "site_1", domain_id=23), processes(tmp_path), tmp_path)
    assert [p.name for p in site.processes] == ["ev_host_1", "pos_allocator_1"] and not site.runs_dso
    assert site.domain_id == 23  # --domain-id wins over the plan's


def test_the_discovery_server_host_starts_the_server(tmp_path):
    path = write(tmp_path, plan_dict(DISCOVERY_SERVER))
    control = deployment.host_share(args_for(path, "control"), processes(tmp_path), tmp_path)
    site = deployment.host_share(args_for(path, "site_0"), processes(tmp_path), tmp_path)
    locator = f"{ADDRESSES['control']}:{transport.DEFAULT_SERVER_PORT}"
    assert [h.argv for h in control.helpers] == [transport.discovery_server_command(locator)]
    assert site.helpers == [] and site.transport.servers == (locator,) and control.transport.servers == (locator,)


def broken(change):
    plan = plan_dict()
    change(plan)
    return plan


@pytest.mark.parametrize("plan, host, words", [
    (plan_dict(), "site_7", "--host 'site_7' is not a host of the plan (control, site_0, site_1)"),
    (broken(lambda p: p["hosts"]["site_1"]["processes"].append("ev_host_0")), "control",
     "process 'ev_host_0' is listed twice (hosts site_0 and site_1)"),
    (broken(lambda p: p["hosts"]["site_1"]["processes"].remove("pos_allocator_1")), "control",
     "process 'pos_allocator_1' is on no host"),
    (broken(lambda p: p["hosts"]["site_1"]["processes"].append("eva_agent_5")), "control",
     "hosts.site_1 lists 'eva_agent_5', not a process of this graph"),
    (broken(lambda p: p.pop("domain_id")), "control", "domain_id is missing"),
    (broken(lambda p: p.update(transport="localhost")), "control", "transport 'localhost' must be network or"),
    (broken(lambda p: p["hosts"]["site_0"].update(address="site0.local")), "control",
     "hosts.site_0.address: 'site0.local' is not an IPv4 address"),
    (broken(lambda p: p["hosts"]["site_1"].update(address=ADDRESSES["site_0"])), "control",
     "hosts.site_1.address 10.1.0.2 is hosts.site_0's too"),
    (broken(lambda p: p.update(transport=DISCOVERY_SERVER)), "control", "discovery-server needs either discovery_server"),
    (broken(lambda p: p.update(hosts_typo=1)), "control", "unknown key 'hosts_typo'"),
], ids=["unknown-host", "listed-twice", "never-listed", "not-in-graph", "no-domain", "localhost", "bad-address",
        "shared-address", "no-server", "unknown-key"])
def test_a_bad_plan_is_one_line_naming_the_file(tmp_path, plan, host, words):
    path = write(tmp_path, plan)
    with pytest.raises(ConfigError) as error:
        deployment.host_share(args_for(path, host), processes(tmp_path), tmp_path)
    assert str(error.value).startswith(f"plan {path}: ") and words in str(error.value)
    assert "\n" not in str(error.value)


def test_bringup_reports_a_bad_plan_in_one_line_without_starting_anything(tmp_path, capsys):
    from graph_harness import small_config

    path = write(tmp_path, plan_dict())
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    args = parser.parse_args(["--config", str(small_config(tmp_path, (3, 3))), "--plan", str(path), "--host", "nowhere",
                              "--log-dir", str(tmp_path / "logs")])
    assert bringup.run(args) == 1
    error_lines = capsys.readouterr().err.strip().splitlines()
    assert error_lines == [f"v2g bringup: plan {path}: --host 'nowhere' is not a host of the plan "
                           "(control, site_0, site_1)"]
    assert not list((tmp_path / "logs").glob("*.log"))


def test_the_lab_says_why_it_cannot_be_made(monkeypatch):
    from v2g_ros.graph import netns

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert netns.available() == "network namespaces need root"
    monkeypatch.setattr(netns.shutil, "which", lambda name: None)
    assert netns.available() == "no `ip` (iproute2) on PATH"


def test_bringup_refuses_a_plan_for_a_multi_day_session(tmp_path, capsys):
    path = write(tmp_path, plan_dict())
    parser = argparse.ArgumentParser()
    bringup.add_arguments(parser)
    args = parser.parse_args(["--plan", str(path), "--host", "control", "--days", "2", "--log-dir", str(tmp_path / "logs")])
    assert bringup.run(args) == 1
    assert capsys.readouterr().err.strip().splitlines() == [
        "v2g bringup: --plan and --transport run one day on this machine's share; --days, --record and --train "
        "run on localhost only"]
