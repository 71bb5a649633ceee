"""Fast DDS transport of the graph's processes: UDP within this machine, no shared memory.

Why (docs/graph.md, "The start-up stall"): with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, this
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
`python -m v2g_ros.graph.transport` writes the profile and prints the variables for running the
nodes by hand.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

PROFILES_FILE_ENV = "FASTDDS_DEFAULT_PROFILES_FILE"
DISCOVERY_RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
# Participant ids probed on 127.0.0.1: a graph has 13 processes, plus probes, recorders, restarts.
MAX_PARTICIPANTS_PER_DOMAIN = 32
# UDP socket buffers: a slot's bursts (an allocator receives one EvState from each of its EVs at
# once, every EV writer's acknowledgements) overflowed the kernel's default 208 kB receive buffer
# (/proc/net/snmp RcvbufErrors: ~145,000 datagrams dropped in one 509-EV day); a dropped sample
# waits for the writer's next heartbeat to be resent. 4 MB is this machine's net.core.rmem_max
# (the kernel caps a larger request there).
SOCKET_BUFFER_BYTES = 4 * 1024 * 1024

PROFILE_XML = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- v2g_ros graph processes: UDPv4, discovery on 127.0.0.1 only, no shared memory (v2g_ros/graph/transport.py) -->
<dds>
  <profiles xmlns="http://www.eprosima.com">
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>v2g_udp_loopback</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>{MAX_PARTICIPANTS_PER_DOMAIN}</maxInitialPeersRange>
        <sendBufferSize>{SOCKET_BUFFER_BYTES}</sendBufferSize>
        <receiveBufferSize>{SOCKET_BUFFER_BYTES}</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="v2g_graph_udp_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports><transport_id>v2g_udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def profile_path() -> Path:
    """The profile file, (re)written when missing or different; atomic, so concurrent bringups agree."""
    path = Path(tempfile.gettempdir()) / "v2g_ros_fastdds_udp_loopback.xml"
    if not path.is_file() or path.read_text() != PROFILE_XML:
        with tempfile.NamedTemporaryFile("w", dir=path.parent, prefix=path.name, delete=False) as staged:
            staged.write(PROFILE_XML)
        os.replace(staged.name, path)
    return path


def loopback_udp_environment() -> dict[str, str]:
    """The environment variables that give a process the graph's transport."""
    return {PROFILES_FILE_ENV: str(profile_path()), DISCOVERY_RANGE_ENV: "SUBNET"}


def apply_graph_transport(env: dict[str, str]) -> None:
    """Give a graph process's environment the loopback UDP transport, unless it names a Fast DDS
    profile of its own: then that profile decides, with discovery kept on this machine (LOCALHOST)."""
    own_profile = env.get(PROFILES_FILE_ENV)
    if own_profile and Path(own_profile) != profile_path():
        env[DISCOVERY_RANGE_ENV] = "LOCALHOST"
    else:
        env.update(loopback_udp_environment())


if __name__ == "__main__":
    for name, value in loopback_udp_environment().items():
        print(f"export {name}={value}")
