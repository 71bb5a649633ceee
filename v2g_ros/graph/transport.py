"""Fast DDS transport of the graph's processes: UDP only, never shared memory, in one of three settings.

- `localhost` (the default): every process on this machine, discovery on 127.0.0.1 (below).
- `network`: the processes spread over hosts; each announces its host's address on the graph's
  network (`address`) and looks for peers by unicast at every host's address (`peers`, Fast DDS
  initial peers): no multicast, which routers and many clouds drop. Every process sends its
  discovery announcements to every peer address for MAX_PARTICIPANTS_PER_DOMAIN participant ids:
  with H hosts and P processes the discovery traffic grows as P x H x 32 datagrams per period and
  every participant learns every other (P x P matches): fine for tens of processes.
- `discovery-server`: Fast DDS Discovery Server (the ROS 2 way for large graphs): each process is a
  CLIENT of the servers (`servers`, "address:port") and announces itself to them only; a server
  tells each client of the endpoints it has matching ones for. Discovery traffic grows with P, not
  P x H, and needs no peer list; but a server is one more process to run (and to keep reachable:
  clients that lose every server discover nothing new, matched endpoints keep talking).
  `discovery_server_command` starts one (bringup does for a plan or when none is given).

network and discovery-server pin the announced unicast locators (discovery and user data) to
`address`, so peers never get a loopback or other interface's address; an interface whitelist
instead kept processes in different network namespaces from ever matching. No setting uses shared
memory: /dev/shm is one for every network namespace of a machine, so SHM would even join "hosts"
that no network link joins (graph/netns.py).

localhost, and why no shared memory (docs/graph.md, "The start-up stall"): with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, this
rmw_fastrtps always adds Fast DDS's shared-memory (SHM) transport, even under
FASTDDS_BUILTIN_TRANSPORTS=UDPv4 or an XML profile without it (checked: /proc/<pid>/maps still maps
/dev/shm/fastdds_port*). Its port segments, port locks and semaphores live in /dev/shm, are shared by
every ROS process on the machine whatever its domain (the LOCALHOST metatraffic ports are numbered
7000, 7001, ... machine-wide), and stay behind when a process is SIGKILLed or crashes. A graph
process opening such a stale port crashed with SIGSEGV while creating its first node, or came up
but never heard a peer, and the graph waited out its start-up timeout before slot 0.

The graph's processes therefore run with discovery range SUBNET (which leaves the transports to the
profile) and the default participant profile below: one UDPv4 transport, the metatraffic unicast
locator on 127.0.0.1 (an explicit unicast list means no multicast locator) and initial peers
127.0.0.1 for the participant ids 0 .. MAX_PARTICIPANTS_PER_DOMAIN - 1 (Fast DDS's default range
is 4, too few for 13 processes). Discovery thus stays on this machine as with LOCALHOST; user data
goes to the host's own addresses, which the kernel delivers locally. UDP sockets vanish with their
process: nothing can go stale. The transport is not restricted to the loopback interface: a
process with the default LOCALHOST settings (a probe or recorder in a test process) announces the
host's own non-loopback address, which a loopback-only transport may not send to (its messages
then reached the graph seconds late). Such a process discovers the graph and talks to it over UDP.

The UDP socket buffers are 4 MB (SOCKET_BUFFER_BYTES): with the default ones the kernel dropped
datagrams of every slot's bursts and the lost samples waited for their writers' heartbeats.
`python -m v2g_ros.graph.transport [--transport KIND --address A --peers A,B --discovery-servers A:P]`
writes the profile of a setting and prints the variables for running the nodes by hand;
`--serve ADDRESS:PORT` runs a discovery server.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from v2g_ros.core.errors import ConfigError

PROFILES_FILE_ENV = "FASTDDS_DEFAULT_PROFILES_FILE"
DISCOVERY_RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCALHOST, NETWORK, DISCOVERY_SERVER = "localhost", "network", "discovery-server"
KINDS = (LOCALHOST, NETWORK, DISCOVERY_SERVER)
DEFAULT_SERVER_PORT = 11811  # Fast DDS's default discovery server port
LOOPBACK_ADDRESS = "127.0.0.1"
PROFILE_FILE_PREFIX = "v2g_ros_fastdds_"  # <tempdir>/<prefix><kind>_<digest>.xml
# Participant ids probed at each initial peer: a graph has 13 processes, plus probes, recorders, restarts.
MAX_PARTICIPANTS_PER_DOMAIN = 32
# UDP socket buffers: a slot's bursts (an allocator receives one EvState from each of its EVs at
# once, every EV writer's acknowledgements) overflowed the kernel's default 208 kB receive buffer
# (/proc/net/snmp RcvbufErrors: ~145,000 datagrams dropped in one 509-EV day); a dropped sample
# waits for the writer's next heartbeat to be resent. 4 MB is this machine's net.core.rmem_max
# (the kernel caps a larger request there).
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024
# The discovery server executable of the Fast DDS wheel (beside this interpreter); its first
# argument 42 selects the server mode (what `fastdds discovery` passes it).
DISCOVERY_SERVER_EXECUTABLE = "fast-discovery-server"
DISCOVERY_SERVER_MODE = "42"


@dataclass(frozen=True)
class Transport:
    """A transport setting. address: this host's IPv4 address on the graph's network (network,
    discovery-server; empty with discovery-server: any of the host's); peers: every host's address
    (network); servers: "address:port" of every discovery server (discovery-server)."""

    kind: str = LOCALHOST
    address: str = ""
    peers: tuple[str, ...] = ()
    servers: tuple[str, ...] = ()

    def check(self, where: str = "transport") -> None:
        """ConfigError (one line naming where, the field and the rule) for an incomplete setting."""
        if self.kind not in KINDS:
            raise ConfigError(f"{where}: kind {self.kind!r} is not one of {', '.join(KINDS)}")
        for value in (self.address, *self.peers):
            if value:
                check_ipv4(value, where)
        if self.kind == NETWORK and not self.address:
            raise ConfigError(f"{where}: network needs this host's address (--address)")
        if self.kind == NETWORK and not self.peers:
            raise ConfigError(f"{where}: network needs the peers' addresses (--peers ADDR,ADDR...)")
        if self.kind == DISCOVERY_SERVER:
            if not self.servers:
                raise ConfigError(f"{where}: discovery-server needs at least one server (ADDRESS:PORT)")
            for server in self.servers:
                parse_locator(server, where)


def check_ipv4(address: str, where: str) -> str:
    parts = address.split(".")
    if len(parts) != 4 or not all(p.isdigit() and int(p) <= 255 for p in parts):
        raise ConfigError(f"{where}: {address!r} is not an IPv4 address (a.b.c.d)")
    return address


def parse_locator(locator: str, where: str = "discovery server") -> tuple[str, int]:
    """("a.b.c.d", port) of "a.b.c.d:port" (the port defaults to DEFAULT_SERVER_PORT)."""
    address, _, port = locator.partition(":")
    check_ipv4(address, where)
    if port and not (port.isdigit() and 0 < int(port) < 65536):
        raise ConfigError(f"{where}: port {port!r} of {locator!r} is not in 1..65535")
    return address, int(port) if port else DEFAULT_SERVER_PORT


def split_list(text: str) -> tuple[str, ...]:
    """The items of a comma-separated option ("10.0.0.1, 10.0.0.2")."""
    return tuple(item.strip() for item in (text or "").split(",") if item.strip())


def _locators(addresses, indent: str) -> str:
    return "\n".join(f"{indent}<locator><udpv4><address>{a}</address></udpv4></locator>" for a in addresses)


def profile_xml(transport: Transport = Transport()) -> str:
    """The default participant profile of the graph's processes for a setting."""
    if transport.kind == LOCALHOST:
        unicast, peers = [LOOPBACK_ADDRESS], [LOOPBACK_ADDRESS]
    else:  # announce only this host's address: a loopback or other interface's is no use to a peer
        unicast = [transport.address] if transport.address else []
        peers = list(dict.fromkeys(transport.peers)) if transport.kind == NETWORK else []
    discovery = ""
    if transport.kind == DISCOVERY_SERVER:
        servers = "\n".join(f"              <locator><udpv4><address>{a}</address><port>{p}</port></udpv4></locator>"
                            for a, p in (parse_locator(s) for s in transport.servers))
        discovery = ("          <discovery_config>\n            <discoveryProtocol>CLIENT</discoveryProtocol>\n"
                     f"            <discoveryServersList>\n{servers}\n            </discoveryServersList>\n"
                     "          </discovery_config>\n")
    builtin = discovery
    if unicast:
        builtin += (f"          <metatrafficUnicastLocatorList>\n{_locators(unicast, '            ')}\n"
                    "          </metatrafficUnicastLocatorList>\n")
    if peers:
        builtin += f"          <initialPeersList>\n{_locators(peers, '            ')}\n          </initialPeersList>\n"
    default_unicast = ""
    if transport.kind != LOCALHOST and unicast:
        default_unicast = (f"        <defaultUnicastLocatorList>\n{_locators(unicast, '          ')}\n"
                           "        </defaultUnicastLocatorList>\n")
    return _profile_document(f"v2g_ros graph processes, transport {transport.kind}: UDPv4 only, no shared memory",
                             "v2g_graph_udp", builtin, default_unicast,
                             f"        <maxInitialPeersRange>{MAX_PARTICIPANTS_PER_DOMAIN}</maxInitialPeersRange>\n")


def server_profile_xml(address: str, port: int) -> str:
    """A discovery server's profile: SERVER listening on address:port, UDPv4 only (no shared memory,
    which would reach processes of other network namespaces on this machine)."""
    builtin = ("          <discovery_config><discoveryProtocol>SERVER</discoveryProtocol></discovery_config>\n"
               "          <metatrafficUnicastLocatorList>\n"
               f"            <locator><udpv4><address>{address}</address><port>{port}</port></udpv4></locator>\n"
               "          </metatrafficUnicastLocatorList>\n")
    return _profile_document(f"v2g_ros discovery server on {address}:{port}", "v2g_discovery_server", builtin)


def _profile_document(comment: str, profile_name: str, builtin: str, after_builtin: str = "",
                      transport_extra: str = "") -> str:
    """A Fast DDS profiles file: one UDPv4 transport (4 MB socket buffers) and a default participant
    profile using only it (useBuiltinTransports false: no shared memory)."""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- {comment} (v2g_ros/graph/transport.py) -->
<dds>
  <profiles xmlns="http://www.eprosima.com">
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>v2g_udp</transport_id>
        <type>UDPv4</type>
{transport_extra}        <sendBufferSize>{SOCKET_BUFFER_BYTES}</sendBufferSize>
        <receiveBufferSize>{SOCKET_BUFFER_BYTES}</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="{profile_name}" is_default_profile="true">
      <rtps>
        <builtin>
{builtin}        </builtin>
{after_builtin}        <userTransports><transport_id>v2g_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def _written(name: str, text: str) -> Path:
    """A profile file in the temporary directory, named by its content, (re)written when missing or
    different; atomic, so concurrent bringups agree."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"{PROFILE_FILE_PREFIX}{name}_{digest}.xml"
    if not path.is_file() or path.read_text() != text:
        with tempfile.NamedTemporaryFile("w", dir=path.parent, prefix=path.name, delete=False) as staged:
            staged.write(text)
        os.replace(staged.name, path)
    return path


def profile_path(transport: Transport = Transport()) -> Path:
    return _written(transport.kind, profile_xml(transport))


def transport_environment(transport: Transport = Transport()) -> dict[str, str]:
    """The environment variables that give a process the setting: the profile, and discovery range
    SUBNET, under which rmw_fastrtps leaves the transports to the profile (LOCALHOST adds SHM)."""
    return {PROFILES_FILE_ENV: str(profile_path(transport)), DISCOVERY_RANGE_ENV: "SUBNET"}


def loopback_udp_environment() -> dict[str, str]:
    """The environment variables of the default (localhost) setting."""
    return transport_environment(Transport())


def apply_graph_transport(env: dict[str, str], transport: Transport = Transport()) -> None:
    """Give a graph process's environment the setting. A Fast DDS profile of the user's own (not one
    of these files) wins; with localhost, discovery then stays on this machine (LOCALHOST)."""
    own_profile = env.get(PROFILES_FILE_ENV, "")
    if own_profile and not Path(own_profile).name.startswith(PROFILE_FILE_PREFIX):
        if transport.kind == LOCALHOST:
            env[DISCOVERY_RANGE_ENV] = "LOCALHOST"
    else:
        env.update(transport_environment(transport))


def discovery_server_command(locator: str) -> list[str]:
    """The command line of a discovery server listening on locator ("address:port")."""
    address, port = parse_locator(locator)
    executable = Path(sys.executable).parent / DISCOVERY_SERVER_EXECUTABLE
    return [str(executable), DISCOVERY_SERVER_MODE, "-x", str(_written("server", server_profile_xml(address, port)))]


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="print the environment of a graph transport setting")
    parser.add_argument("--transport", default=LOCALHOST, choices=KINDS)
    parser.add_argument("--address", default="", help="this host's IPv4 address on the graph's network")
    parser.add_argument("--peers", default="", help="network: every host's address, comma-separated")
    parser.add_argument("--discovery-servers", default="", help="discovery-server: ADDRESS:PORT, comma-separated")
    parser.add_argument("--serve", default="", metavar="ADDRESS:PORT",
                        help="instead: run a discovery server listening there (until Ctrl-C)")
    options = parser.parse_args(argv)
    if options.serve:
        try:
            command = discovery_server_command(options.serve)
        except ConfigError as error:
            print(error, file=sys.stderr)
            return 1
        os.execv(command[0], command)  # this interpreter's environment holds the wheel's library path
    setting = Transport(options.transport, options.address, split_list(options.peers),
                        split_list(options.discovery_servers))
    try:
        setting.check("transport")
    except ConfigError as error:
        print(error, file=sys.stderr)
        return 1
    for name, value in transport_environment(setting).items():
        print(f"export {name}={value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
