"""Where the graph's processes run: a transport setting (graph/transport.py) and, for several
machines, a deployment plan (a YAML: host -> address and processes) of which `v2g bringup --plan
FILE --host NAME` starts one host's share.

A plan (docs/deployment.md):

    transport: network            # or discovery-server
    domain_id: 17                 # every host's ROS_DOMAIN_ID (or pass --domain-id to every bringup)
    discovery_server: control     # discovery-server: that host's bringup starts the server ...
    discovery_server_port: 11811
    # discovery_servers: ["10.0.0.1:11811"]   # ... or servers that run already
    hosts:
      control: {address: 10.0.0.1, processes: [dso_grid, eva_agent_0, eva_agent_1]}
      site_0: {address: 10.0.0.2, processes: [ev_host_0, pos_allocator_0]}
      site_1: {address: 10.0.0.3, processes: [ev_host_1, pos_allocator_1]}

Every process of the graph (launch.graph_nodes: dso_grid, ev_host_<g>, pos_allocator_<g>,
eva_agent_<g>) is listed on exactly one host. Each host builds the day from the same config and
seed; the DSO waits for every EVA's first ledger (startup_timeout_s), so the hosts may start in any
order within that time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from v2g_ros.core.errors import ConfigError
from v2g_ros.graph import transport
from v2g_ros.graph.launch import NodeProcess

PLAN_KEYS = ("transport", "domain_id", "discovery_server", "discovery_server_port", "discovery_servers", "hosts")
HOST_KEYS = ("address", "processes")
SERVER_PROCESS = "discovery_server"  # the log name of a discovery server bringup starts


@dataclass(frozen=True)
class Plan:
    path: Path
    kind: str
    domain_id: int | None
    addresses: dict[str, str]  # host -> address
    processes: dict[str, tuple[str, ...]]  # host -> process names
    server_host: str  # the host whose bringup starts the discovery server ("" : none)
    server_port: int
    servers: tuple[str, ...]  # locators of running servers


def _fail(path: Path, rule: str):
    raise ConfigError(f"plan {path}: {rule}")


def load_plan(path: Path) -> Plan:
    """The plan in path; ConfigError (one line: file, key, value, rule) for a bad one."""
    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as error:
        _fail(path, f"cannot be read ({str(error).splitlines()[0]})")
    if not isinstance(raw, dict) or not isinstance(raw.get("hosts"), dict) or not raw["hosts"]:
        _fail(path, "must be a mapping with `hosts`: host name -> {address, processes}")
    unknown = sorted(set(raw) - set(PLAN_KEYS))
    if unknown:
        _fail(path, f"unknown key {unknown[0]!r} (keys: {', '.join(PLAN_KEYS)})")
    kind = raw.get("transport", transport.NETWORK)
    if kind not in (transport.NETWORK, transport.DISCOVERY_SERVER):
        _fail(path, f"transport {kind!r} must be {transport.NETWORK} or {transport.DISCOVERY_SERVER}")
    domain_id = raw.get("domain_id")
    if domain_id is not None and not (isinstance(domain_id, int) and 0 <= domain_id <= 232):
        _fail(path, f"domain_id {domain_id!r} must be an integer in 0..232")
    addresses, processes, seen = {}, {}, {}
    for host, entry in raw["hosts"].items():
        if not isinstance(entry, dict) or set(entry) != set(HOST_KEYS):
            _fail(path, f"hosts.{host} must have exactly {' and '.join(HOST_KEYS)}")
        address = transport.check_ipv4(str(entry["address"]), f"plan {path}: hosts.{host}.address")
        twin = next((other for other, known in addresses.items() if known == address), None)
        if twin is not None:
            _fail(path, f"hosts.{host}.address {address} is hosts.{twin}'s too; each host needs its own address")
        addresses[host] = address
        names = entry["processes"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            _fail(path, f"hosts.{host}.processes must be a list of process names")
        for name in names:
            if name in seen:
                _fail(path, f"process {name!r} is listed twice (hosts {seen[name]} and {host}); run each on one host")
            seen[name] = host
        processes[host] = tuple(names)
    server_host = str(raw.get("discovery_server", ""))
    servers = tuple(str(s) for s in raw.get("discovery_servers", ()))
    port = raw.get("discovery_server_port", transport.DEFAULT_SERVER_PORT)
    if kind == transport.DISCOVERY_SERVER:
        if bool(server_host) == bool(servers):
            _fail(path, "transport discovery-server needs either discovery_server (the host that starts it) "
                        "or discovery_servers (running servers' ADDRESS:PORT)")
        if server_host and server_host not in addresses:
            _fail(path, f"discovery_server {server_host!r} is not a host of the plan ({', '.join(addresses)})")
        for server in servers:
            transport.parse_locator(server, f"plan {path}: discovery_servers")
    if not (isinstance(port, int) and 0 < port < 65536):
        _fail(path, f"discovery_server_port {port!r} must be an integer in 1..65535")
    return Plan(Path(path), kind, domain_id, addresses, processes, server_host, port, servers)


def check_processes(plan: Plan, graph_names: list[str]) -> None:
    """Every process of the graph on exactly one host, and no name the graph does not have."""
    listed = {name for names in plan.processes.values() for name in names}
    for name in sorted(listed - set(graph_names)):
        host = next(h for h, names in plan.processes.items() if name in names)
        _fail(plan.path, f"hosts.{host} lists {name!r}, not a process of this graph ({len(graph_names)} processes: "
                         f"{graph_names[0]} .. {graph_names[-1]})")
    missing = [name for name in graph_names if name not in listed]
    if missing:
        _fail(plan.path, f"process {missing[0]!r} is on no host" + (f" (and {len(missing) - 1} more)" if missing[1:] else ""))


def server_locators(plan: Plan) -> tuple[str, ...]:
    if plan.server_host:
        return (f"{plan.addresses[plan.server_host]}:{plan.server_port}",)
    return plan.servers


def host_transport(plan: Plan, host: str) -> transport.Transport:
    if host not in plan.addresses:
        _fail(plan.path, f"--host {host!r} is not a host of the plan ({', '.join(plan.addresses)})")
    if plan.kind == transport.NETWORK:
        return transport.Transport(transport.NETWORK, plan.addresses[host], tuple(plan.addresses.values()))
    return transport.Transport(transport.DISCOVERY_SERVER, plan.addresses[host], servers=server_locators(plan))


@dataclass
class HostShare:
    """What one bringup starts: the graph's processes of this host (in the plan's order of the graph,
    dso_grid first if here), helpers to start first (a discovery server), the transport and domain."""

    processes: list[NodeProcess]
    helpers: list[NodeProcess]
    transport: transport.Transport
    domain_id: int | None

    @property
    def runs_dso(self) -> bool:
        return bool(self.processes) and self.processes[0].name == "dso_grid"


def _server_helper(locator: str, log_dir: Path) -> NodeProcess:
    command = transport.discovery_server_command(locator)
    return NodeProcess(SERVER_PROCESS, command, log_dir / f"{SERVER_PROCESS}.log")


def host_share(args, processes: list[NodeProcess], log_dir: Path) -> HostShare:
    """This bringup's share of the graph from its options (--plan/--host, or --transport with
    --address, --peers, --discovery-servers); ConfigError for a bad plan or setting."""
    if not getattr(args, "plan", ""):
        if getattr(args, "host", ""):
            raise ConfigError("--host needs --plan FILE (the deployment plan naming the hosts)")
        setting = transport.Transport(args.transport, args.address, transport.split_list(args.peers),
                                      transport.split_list(args.discovery_servers))
        helpers = []
        if setting.kind == transport.DISCOVERY_SERVER and not setting.servers:  # none given: start one here
            locator = f"{setting.address or transport.LOOPBACK_ADDRESS}:{transport.DEFAULT_SERVER_PORT}"
            setting = transport.Transport(setting.kind, setting.address, servers=(locator,))
            helpers.append(_server_helper(locator, log_dir))
        setting.check("bringup --transport")
        return HostShare(processes, helpers, setting, args.domain_id)
    plan = load_plan(Path(args.plan))
    if not args.host:
        _fail(plan.path, f"--host NAME is needed with --plan (hosts: {', '.join(plan.addresses)})")
    setting = host_transport(plan, args.host)
    check_processes(plan, [p.name for p in processes])
    domain_id = args.domain_id if args.domain_id is not None else plan.domain_id
    if domain_id is None:
        _fail(plan.path, "domain_id is missing: every host must use the same ROS domain (set it or pass --domain-id)")
    helpers = [_server_helper(server_locators(plan)[0], log_dir)] if plan.server_host == args.host else []
    mine = set(plan.processes[args.host])
    return HostShare([p for p in processes if p.name in mine], helpers, setting, domain_id)

