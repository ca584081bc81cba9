"""Free ports on this host, for carriers that must stay on it (Zenoh on loopback TCP)."""

from __future__ import annotations

import socket


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nothing listens on right now (the kernel's pick)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A Zenoh endpoint ``tcp/<host>:<free port>``."""
    return f"tcp/{host}:{free_tcp_port(host)}"


def is_host_port(text: str) -> bool:
    """Whether ``text`` is ``HOST:PORT`` (an IPv6 host in brackets, ``[::1]:7447``) with a port
    1..65535."""
    host, colon, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:  # an IPv6 address without brackets: its port cannot be told apart
        return False
    return bool(colon and host) and port.isdigit() and 1 <= int(port) <= 65535
