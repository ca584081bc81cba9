"""The command-line options that say how to reach a rig, declared once for every command that
reaches one (``rig run``, ``rig calibrate``, ``rig tui``). Each is a Typer ``Annotated`` type;
the command gives the default in its signature. ``virtual-hw`` spells the options it shares with
these the same way, with the same meaning (``--transport``, ``--can-*``, ``--endpoint``,
``--seed``, ``--virtual-config``; :mod:`drivers.host.cli` holds the default seed both use).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = [
    "AuthKeyOpt",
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
    str | None,
    typer.Option("--backend", metavar="NAME", help="I/O backend: can | sim | an installed NAME."),
]
ConnectOpt = Annotated[
    bool,
    typer.Option(
        "--connect",
        help="Use a rig that is already running, at --can-channel/--can-port or --endpoint "
        "(else start a virtual rig).",
    ),
]
TransportOpt = Annotated[
    str | None,
    typer.Option(
        "--transport", metavar="[can|zenoh]", help="Carrier of the can backend: can | zenoh."
    ),
]
CanInterfaceOpt = Annotated[
    str | None,
    typer.Option(
        "--can-interface", metavar="NAME", help="python-can interface (udp_multicast, ...)."
    ),
]
CanChannelOpt = Annotated[
    str | None,
    typer.Option(
        "--can-channel", metavar="CHANNEL", help="python-can channel (default: a free one)."
    ),
]
CanPortOpt = Annotated[
    int | None,
    typer.Option("--can-port", metavar="PORT", help="udp_multicast port (default: a free one)."),
]
EndpointOpt = Annotated[
    str | None,
    typer.Option(
        "--endpoint",
        metavar="ENDPOINT",
        help="Zenoh endpoint of the rig, tcp/HOST:PORT (virtual-hw --endpoint; default: a free "
        "loopback port).",
    ),
]
SeedOpt = Annotated[
    int | None,
    typer.Option(
        "--seed", metavar="N", help="Seed of a virtual rig started here (virtual-hw --seed)."
    ),
]
VirtualConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--virtual-config",
        metavar="FILE",
        help="The virtual rig's TOML for a virtual rig started here (virtual-hw "
        "--virtual-config; virtual_hw/rig_default.toml lists every key).",
    ),
]
ModeOpt = Annotated[
    str | None,
    typer.Option(
        "--mode",
        metavar="[realtime|lockstep]",
        help="Timing: realtime (deadlines) or lockstep (the rig advances one period per cycle).",
    ),
]
AuthKeyOpt = Annotated[
    Path | None,
    typer.Option(
        "--auth-key",
        metavar="FILE",
        help="Message authentication key file (hex, mode 600) shared with the rig: command "
        "frames carry a MAC (a virtual rig started here gets it too).",
    ),
]
CalibrationOpt = Annotated[
    Path | None,
    typer.Option(
        "--calibration", metavar="FILE", help="Calibration TOML to start from (its hash is logged)."
    ),
]
