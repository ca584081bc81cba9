"""Checks of a CAN carrier before anything opens it (python-can itself says only "could not
create or configure socket"): the ``rig run`` configuration and ``virtual-hw`` use the same."""

from __future__ import annotations

import ipaddress

import can

__all__ = ["check_carrier"]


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
