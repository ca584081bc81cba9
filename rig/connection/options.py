"""The command-line options that say how to reach a rig, declared once for every command that
reaches one (``rig run``, ``rig calibrate``, ``rig tui``). Each is a Typer ``Annotated`` type;
the command gives the default in its signature.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = [
    "BackendOpt",
    "CanChannelOpt",
    "CanInterfaceOpt",
    "CanPortOpt",
    "ConnectOpt",
    "EndpointOpt",
    "SeedOpt",
    "TransportOpt",
    "VirtualConfigOpt",
]

BackendOpt = Annotated[
    str | None, typer.Option("--backend", help="I/O backend: can | sim | an installed NAME.")
]
ConnectOpt = Annotated[
    bool, typer.Option("--connect", help="Use a rig that is already running (else start one).")
]
TransportOpt = Annotated[
    str | None, typer.Option("--transport", help="Carrier of the can backend: can | zenoh.")
]
CanInterfaceOpt = Annotated[
    str | None, typer.Option("--can-interface", help="python-can interface (udp_multicast, ...).")
]
CanChannelOpt = Annotated[
    str | None, typer.Option("--can-channel", help="python-can channel (default: a free one).")
]
CanPortOpt = Annotated[
    int | None, typer.Option("--can-port", help="udp_multicast port (default: a free one).")
]
EndpointOpt = Annotated[
    str | None, typer.Option("--endpoint", help="Zenoh endpoint of the rig (tcp/HOST:PORT).")
]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Seed of a virtual rig started here.")]
VirtualConfigOpt = Annotated[
    Path | None,
    typer.Option("--virtual-config", help="virtual-hw --config TOML for the virtual rig."),
]
