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
