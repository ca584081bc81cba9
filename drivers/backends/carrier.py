"""What is particular to a CAN carrier, for the loop's backend and ``virtual-hw`` alike: the checks
before anything opens it (python-can itself says only "could not create or configure socket"),
and python-can's udp_multicast kept to this host and to its own group (hop limit 0, no unicast
datagrams, no other groups on the port) with a free group and port for a new bus."""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
from typing import Any

import can

__all__ = [
    "UDP_MULTICAST_HOP_LIMIT",
    "UDP_MULTICAST_LAN_OPTION",
    "check_carrier",
    "free_udp_multicast_config",
    "group_only",
    "host_only",
]

log = logging.getLogger("drivers.backends.can_backend")  # the carrier's messages, as before


def check_carrier(interface: str, channel: str | None = None) -> None:
    """``ValueError`` unless ``interface`` is a python-can interface (``VALID_INTERFACES``, with
    plug-ins) and a udp_multicast ``channel`` is None or a multicast group (before any process
    starts: python-can says only "could not create or configure socket")."""
    known = can.interfaces.VALID_INTERFACES
    if interface not in known:
        raise ValueError(
            f"can_interface = {interface!r} is not a python-can interface (installed: "
            f"{', '.join(sorted(known))})"
        )
    if interface == "udp_multicast" and channel is not None:
        try:
            multicast = ipaddress.ip_address(channel).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise ValueError(
                f"can_channel = {channel!r} is not a multicast group (udp_multicast: an IPv4 "
                "address in 224.0.0.0/4, e.g. 239.74.163.2, or an IPv6 one in ff00::/8)"
            )


def free_udp_multicast_config(group_prefix: str = "239.74.163") -> dict[str, Any]:
    """An udp_multicast configuration no other test/rig on this host uses right now.

    Picks a free UDP port from the kernel (bind to port 0) and derives a group in
    ``<group_prefix>.2..251`` from it; returns ``{"interface", "channel", "port"}`` for
    ``can.Bus(**cfg)``, ``load_backend("can", **cfg)`` or ``python -m can.logger -i udp_multicast
    -c <channel> --bus-kwargs port=<port>``.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("", 0))
        port = s.getsockname()[1]
    finally:
        s.close()
    return {
        "interface": "udp_multicast",
        "channel": f"{group_prefix}.{port % 250 + 2}",
        "port": port,
    }


#: udp_multicast frames stay on this host unless a hop limit is given: python-can's default of 1
#: puts every frame on the LAN segment; 0 keeps them on the host (multicast loopback delivers
#: them to every local bus of the group and port)
UDP_MULTICAST_HOP_LIMIT = 0


#: the named option that opens udp_multicast to the LAN segment (hop limit 1)
UDP_MULTICAST_LAN_OPTION = "lan"


def host_only(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` (python-can bus keywords) with udp_multicast's hop limit defaulted to 0; the named
    option ``lan=True`` opens it to the LAN segment (hop limit 1), an explicit ``hop_limit``
    wins."""
    if cfg.get("interface") != "udp_multicast":
        return cfg
    out = dict(cfg)
    lan = out.pop(UDP_MULTICAST_LAN_OPTION, False)
    if lan not in (True, False):
        raise ValueError(f"udp_multicast option lan = {lan!r} must be true or false")
    out.setdefault("hop_limit", 1 if lan else UDP_MULTICAST_HOP_LIMIT)
    return out


# classic BPF (linux/filter.h): accept a datagram only if its IPv4 destination is a multicast
# address (224.0.0.0/4), i.e. drop unicast datagrams sent to the bus's port
_SKF_NET_OFF = -0x100000
_MULTICAST_ONLY_BPF = (
    (0x20, 0, 0, (_SKF_NET_OFF + 16) & 0xFFFFFFFF),  # ld [net + 16]: the destination address
    (0x54, 0, 0, 0xF0000000),  # and #0xf0000000
    (0x15, 0, 1, 0xE0000000),  # jeq #0xe0000000, accept, drop
    (0x06, 0, 0, 0xFFFFFFFF),  # accept: ret #-1
    (0x06, 0, 0, 0),  # drop: ret #0
)
_SO_ATTACH_FILTER = 26
_IP_MULTICAST_ALL = 49


def group_only(bus: can.BusABC) -> bool:
    """Make an udp_multicast bus hear only its own group: unicast datagrams to its port are
    dropped by a socket filter, and other groups on the same port are not delivered
    (IP_MULTICAST_ALL off). Linux, IPv4; returns False (and logs) where that is not possible.
    python-can binds ``("", port)``, so without this a plain datagram to 127.0.0.1:<port> is
    served like a frame of the bus."""
    import ctypes
    import struct

    fd = bus.fileno()
    try:
        sock = socket.socket(fileno=os.dup(fd))
    except OSError as exc:
        log.warning("udp_multicast: cannot filter unicast datagrams (%s)", exc)
        return False
    try:
        if sock.family != socket.AF_INET:
            return False
        prog = b"".join(struct.pack("HBBI", *ins) for ins in _MULTICAST_ONLY_BPF)
        buf = ctypes.create_string_buffer(prog)
        fprog = struct.pack("HL", len(_MULTICAST_ONLY_BPF), ctypes.addressof(buf))
        sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
        return True
    except OSError as exc:
        log.warning("udp_multicast: cannot filter unicast datagrams (%s)", exc)
        return False
    finally:
        sock.close()  # the duplicate only; the bus keeps its socket (and the filter)
