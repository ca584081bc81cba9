"""Child processes of a run: :mod:`drivers.host.processes`, which every rig process uses (own
session, dying with the parent, own signal mask, stopped with a timeout)."""

from __future__ import annotations

from drivers.host.processes import ManagedProcess, stop_process

__all__ = ["ManagedProcess", "stop_process"]
