"""A lab network of hosts on this machine: Linux network namespaces joined by veth pairs on a bridge.

Each host is a namespace with its own IP stack: a loopback and one interface `eth0` with a
link-local address (169.254.LAB_SUBNET.n/24), no other route. The bridge lives in a namespace of
its own, with the other end of every host's veth pair, so nothing is added to this machine's
interfaces or routes and nothing in the lab can reach another network. Processes run in a host
with `host_command` (`ip netns exec`). Shared memory is not a network: /dev/shm is the same in every
namespace, so the graph's processes must run without Fast DDS's SHM transport (graph/transport.py
never enables it).

Used by test/graph/test_graph_multihost.py and bench/bench_multihost.py; needs root and `ip`
(iproute2). `available()` says why not where the lab cannot be made.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path

LAB_SUBNET = "169.254.10"  # link-local: never routed, and only ever configured inside the lab's namespaces
HOST_INTERFACE = "eth0"
BRIDGE = "br0"
BRINGUP_MODULE = "v2g_ros.commands.bringup"  # `v2g bringup`, run per host by start_bringups


def _ip(*args: str) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


def available() -> str | None:
    """None when this process can build a lab; else the reason it cannot (for a test's skip)."""
    if shutil.which("ip") is None:
        return "no `ip` (iproute2) on PATH"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"v2gprobe{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", probe)
    except RuntimeError as error:
        return f"cannot create a network namespace ({error})"
    _ip("netns", "del", probe)
    return None


@dataclass
class LabNetwork:
    """Hosts by name, each with its namespace and address; `create` builds them, `remove` deletes
    every namespace (and with them the veth pairs and the bridge) whatever state they are in."""

    host_names: list[str]  # graph_plan's: "control", "site_0", ... "site_<n_eva - 1>"
    prefix: str = field(default_factory=lambda: f"v2g{uuid.uuid4().hex[:6]}")
    addresses: dict[str, str] = field(default_factory=dict)
    _created: list[str] = field(default_factory=list)

    @property
    def bridge_namespace(self) -> str:
        return f"{self.prefix}-bridge"

    def namespace(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def bridge_port(self, host: str) -> str:
        return f"p{self.host_names.index(host)}"

    def create(self) -> LabNetwork:
        bridge_ns = self.bridge_namespace
        _ip("netns", "add", bridge_ns)
        self._created.append(bridge_ns)
        _ip("-n", bridge_ns, "link", "add", BRIDGE, "type", "bridge")
        _ip("-n", bridge_ns, "link", "set", BRIDGE, "up")
        for n, host in enumerate(self.host_names):
            ns = self.namespace(host)
            _ip("netns", "add", ns)
            self._created.append(ns)
            port = self.bridge_port(host)
            _ip("-n", bridge_ns, "link", "add", port, "type", "veth", "peer", "name", HOST_INTERFACE, "netns", ns)
            _ip("-n", bridge_ns, "link", "set", port, "master", BRIDGE, "up")
            address = f"{LAB_SUBNET}.{n + 1}"
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", HOST_INTERFACE)
            _ip("-n", ns, "link", "set", HOST_INTERFACE, "up")
            _ip("-n", ns, "link", "set", "lo", "up")  # a host reaches its own address through its loopback
            self.addresses[host] = address
        return self

    def host_command(self, host: str, argv: list[str]) -> list[str]:
        """argv run inside host's namespace (ip netns exec execs it: the pid is the command's)."""
        return ["ip", "netns", "exec", self.namespace(host), *argv]

    def set_link(self, host: str, up: bool) -> None:
        """Take host off the bridge (its link down) or put it back."""
        _ip("-n", self.bridge_namespace, "link", "set", self.bridge_port(host), "up" if up else "down")

    def link_counters(self, host: str) -> dict[str, int]:
        """The packets and bytes host's bridge port has carried: rx is what host sent, tx what it got."""
        (link,) = json.loads(_ip("-n", self.bridge_namespace, "-s", "-j", "link", "show", self.bridge_port(host)))
        stats = link["stats64"]
        return {"sent_packets": stats["rx"]["packets"], "sent_bytes": stats["rx"]["bytes"],
                "received_packets": stats["tx"]["packets"], "received_bytes": stats["tx"]["bytes"]}

    def graph_plan(self, kind: str, domain_id: int, n_eva: int) -> dict:
        """A deployment plan (graph/deployment.py) on this lab: the DSO and every agent (and the
        discovery server) on host "control", EVA g's EV host and allocator on host "site_<g>"."""
        control = ["dso_grid", *(f"eva_agent_{g}" for g in range(n_eva))]
        hosts = {"control": {"address": self.addresses["control"], "processes": control}}
        for g in range(n_eva):
            hosts[f"site_{g}"] = {"address": self.addresses[f"site_{g}"],
                                  "processes": [f"ev_host_{g}", f"pos_allocator_{g}"]}
        plan = {"transport": kind, "domain_id": domain_id, "hosts": hosts}
        return plan | ({"discovery_server": "control"} if kind == "discovery-server" else {})

    def start_bringups(self, plan_path: Path, options: list[str], log_root: Path) -> dict[str, subprocess.Popen]:
        """One `v2g bringup --plan plan_path --host H options...` per host, inside its namespace,
        its output in log_root/H.log and its nodes' logs in log_root/H/ (the hosts' own machines)."""
        started = {}
        for host in self.host_names:
            argv = [sys.executable, "-m", BRINGUP_MODULE, "--plan", str(plan_path), "--host", host,
                    "--log-dir", str(log_root / host), *options]
            log_root.mkdir(parents=True, exist_ok=True)
            with open(log_root / f"{host}.log", "w") as log:
                started[host] = subprocess.Popen(self.host_command(host, argv), stdout=log, stderr=subprocess.STDOUT,
                                                 start_new_session=True)
        return started

    def remove(self) -> None:
        """Kill what still runs in the lab's namespaces, then delete them (the links go with them)."""
        for ns in reversed(self._created):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except ProcessLookupError:
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        self._created.clear()
