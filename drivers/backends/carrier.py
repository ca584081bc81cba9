"""What is particular to a CAN carrier, for the loop's backend and ``virtual-hw`` alike: the checks
before anything opens it (python-can itself says only "could not create or configure socket"),
and python-can's udp_multicast kept to this host and to its own group (hop limit 0, no unicast
datagrams, no other groups on the port, no frames of the ids the node sends itself, a send's
wait bounded by the kernel rather than by a poll per frame) with a free group and port for a new
bus, and the group and port a bus opened without them serves on."""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
from collections.abc import Callable, Iterable
from typing import Any

import can

__all__ = [
    "UDP_MULTICAST_HOP_LIMIT",
    "UDP_MULTICAST_LAN_OPTION",
    "bus_description",
    "check_carrier",
    "free_udp_multicast_config",
    "group_only",
    "host_only",
    "send_timeout",
    "udp_multicast_defaults",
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


def udp_multicast_defaults(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` with an udp_multicast bus's group and port filled in where not given: python-can's
    IPv4 default group (``UdpMulticastBus.DEFAULT_GROUP_IPv4``, 239.74.163.2) and its default
    port (43113), so that a rig started without them can say where it serves (python-can's own
    default group is IPv6, where this module's socket filter does not apply)."""
    if cfg.get("interface") != "udp_multicast":
        return cfg
    import inspect

    from can.interfaces.udp_multicast import UdpMulticastBus

    out = dict(cfg)
    if out.get("channel") is None:
        out["channel"] = UdpMulticastBus.DEFAULT_GROUP_IPv4
    if out.get("port") is None:
        out["port"] = inspect.signature(UdpMulticastBus).parameters["port"].default
    return out


def bus_description(cfg: dict[str, Any]) -> str:
    """A python-can bus named for a message: ``"udp_multicast channel 239.74.163.7 port 43113"``
    (interface, channel, and the udp_multicast port when given)."""
    text = f"{cfg.get('interface') or 'CAN'} channel {cfg.get('channel') or '(default)'}"
    if cfg.get("port"):
        text += f" port {cfg['port']}"
    return text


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


# classic BPF (linux/filter.h); offsets are from the UDP header, SKF_NET_OFF reaches the IP header
_SKF_NET_OFF = -0x100000
_LD_W, _LD_H, _LD_B, _LD_LEN = 0x20, 0x28, 0x30, 0x80
_AND, _JEQ, _JGE, _RET = 0x54, 0x15, 0x35, 0x06
_UDP_HEADER = 8
#: python-can's udp_multicast datagram (``pack_message``: msgpack of an 11-key map in a fixed key
#: order, a float timestamp) as far as the frame id and id type: payload offset -> bytes. A
#: datagram that differs anywhere here (another python-can packing) is never dropped.
_PACKED_PREFIX = (
    (0, b"\x8b"),  # fixmap of 11 keys
    (1, b"\xa9tim"),  # "timestamp"
    (11, b"\xcb"),  # its float64
    (20, b"\xaearb"),  # "arbitration_id"
    (35, b"\xcd"),  # a uint16 id (0x100..0x7ff: every id of rig.dbc) in 36..37
    (38, b"\xaeis_"),  # "is_extended_id"
    (53, b"\xc2"),  # false: a standard id
)
_PACKED_ID_AT = 36
_PACKED_PREFIX_LEN = 54
_SO_ATTACH_FILTER = 26
_IP_MULTICAST_ALL = 49


def _acceptance_filter(drop_ids: Iterable[int]) -> list[tuple[int, int, int, int]]:
    """The socket filter of :func:`group_only`: drop a datagram not sent to a multicast address
    (224.0.0.0/4), then one that is a standard frame with an id of ``drop_ids`` (the
    acceptance filter of a CAN controller); accept every other datagram."""
    ids = sorted({int(i) for i in drop_ids if 0x100 <= int(i) <= 0x7FF})
    checks: list[tuple[int, int, int]] = []  # (load opcode, offset, value): a mismatch accepts
    if ids:
        checks.append((_LD_LEN, 0, _UDP_HEADER + _PACKED_PREFIX_LEN))
        for off, raw in _PACKED_PREFIX:
            load = {1: _LD_B, 2: _LD_H, 4: _LD_W}[len(raw)]
            checks.append((load, _UDP_HEADER + off, int.from_bytes(raw, "big")))
    # layout: [multicast test] [checks: 2 each] [ldh id] [jeq per id] accept drop
    n_after_checks = (1 + len(ids)) if ids else 0
    prog: list[tuple[int, int, int, int]] = [
        (_LD_W, 0, 0, (_SKF_NET_OFF + 16) & 0xFFFFFFFF),  # the destination address
        (_AND, 0, 0, 0xF0000000),
    ]
    to_accept = 2 * len(checks) + n_after_checks  # from after the multicast jump
    prog.append((_JEQ, 0, to_accept + 1, 0xE0000000))  # not multicast: to drop
    for k, (load, off, value) in enumerate(checks):
        skip = 2 * (len(checks) - k - 1) + n_after_checks  # to accept from after this jump
        prog.append((load, 0, 0, off if load != _LD_LEN else 0))
        prog.append((_JGE if load == _LD_LEN else _JEQ, 0, skip, value))
    if ids:
        prog.append((_LD_H, 0, 0, _UDP_HEADER + _PACKED_ID_AT))
        for k, i in enumerate(ids):
            prog.append((_JEQ, len(ids) - k, 0, i))  # an own id: to drop
    prog.append((_RET, 0, 0, 0xFFFFFFFF))  # accept
    prog.append((_RET, 0, 0, 0))  # drop
    return prog


def group_only(bus: can.BusABC, drop_ids: Iterable[int] = ()) -> bool:
    """Make an udp_multicast bus hear only its own group: unicast datagrams to its port are
    dropped by a socket filter, and other groups on the same port are not delivered
    (IP_MULTICAST_ALL off). Linux, IPv4; returns False (and logs) where that is not possible.
    python-can binds ``("", port)``, so without this a plain datagram to 127.0.0.1:<port> is
    served like a frame of the bus.

    ``drop_ids``: standard frame ids this node sends and never reads. Multicast loopback gives
    every node its own frames back (python-can has no ``receive_own_messages=False`` for
    udp_multicast); the filter drops them in the kernel, as a CAN controller's acceptance
    filter would, so that they neither wake this process nor cost it a receive and an unpack
    on the real-time path. Frames of those ids from another node are dropped alike: this node
    never reads them either."""
    import ctypes
    import struct

    def attach(sock: socket.socket) -> bool:
        if sock.family != socket.AF_INET:
            return False
        filt = _acceptance_filter(drop_ids)
        prog = b"".join(struct.pack("HBBI", *ins) for ins in filt)
        buf = ctypes.create_string_buffer(prog)
        fprog = struct.pack("HL", len(filt), ctypes.addressof(buf))
        sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
        return True

    return _on_socket(bus, "filter unicast datagrams", attach)


def _on_socket(bus: can.BusABC, what: str, apply: Callable[[socket.socket], bool]) -> bool:
    """``apply`` (socket options) to the bus's socket through a duplicate of its descriptor:
    the options belong to the socket, which the bus keeps; its result, or False (logged as what
    could not be done) on an ``OSError``."""
    try:
        sock = socket.socket(fileno=os.dup(bus.fileno()))
    except OSError as exc:
        log.warning("udp_multicast: cannot %s (%s)", what, exc)
        return False
    try:
        return apply(sock)
    except OSError as exc:
        log.warning("udp_multicast: cannot %s (%s)", what, exc)
        return False
    finally:
        sock.close()  # the duplicate only


def send_timeout(bus: can.BusABC, timeout_s: float) -> float | None:
    """The ``timeout`` to give ``bus.send`` for a send that may wait at most ``timeout_s`` [s].

    udp_multicast: python-can's ``send(msg, timeout=x)`` makes its socket a CPython timeout
    socket, and CPython then calls ``poll()`` before every ``sendto`` and ``recvmsg`` of it: a
    system call more per frame, in every node, every frame (python-can's ``recv`` has already
    waited in ``select()``). Here the kernel bounds a blocked send instead (``SO_SNDTIMEO``:
    after ``timeout_s`` it fails, as the timeout did) and the sends are given ``None``, so the
    socket stays a plain blocking one. ``SO_RCVTIMEO`` bounds a receive alike, which never
    waits after ``select()`` said a datagram is there. Any other bus, or where the options
    cannot be set: ``timeout_s``."""
    import struct

    from can.interfaces.udp_multicast import UdpMulticastBus

    if not isinstance(bus, UdpMulticastBus):
        return timeout_s
    whole = int(timeout_s)
    tv = struct.pack("ll", whole, round((timeout_s - whole) * 1e6))

    def bound(sock: socket.socket) -> bool:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, tv)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, tv)
        return True

    return None if _on_socket(bus, "set the kernel's send timeout", bound) else timeout_s
