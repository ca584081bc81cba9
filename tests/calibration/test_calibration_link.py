"""Opening the link to a rig for a calibration (calibration.session.RigLink)."""

from __future__ import annotations

import time

import pytest

import rig.connection.backends
from calibration.session import RigConnection, RigLink
from drivers.errors import BackendError, LeaseError


def test_a_rig_leased_to_another_loop_is_refused_at_once_and_every_attempt_closed(monkeypatch):
    """rig calibrate --connect on a rig an experiment was running on retried for 20 s, each
    attempt a new backend left open: their heartbeats, refused by the rig as foreign frames,
    stopped the experiment (foreign limit). A lease held by another is refused at once, as
    rig run refuses it, and the backend that tried is closed; a rig not up yet is still
    retried, each failed attempt closed before the next."""
    made = []

    class Fake:
        def __init__(self, fail: Exception | None) -> None:
            self.fail, self.closed = fail, False

        def open(self) -> None:
            if self.fail is not None:
                raise self.fail

        def close(self) -> None:
            self.closed = True

        def zero_outputs(self) -> None:
            pass

        def maintenance(self, op: str, **kw):
            return {}

    failures: list[Exception | None] = [LeaseError("the rig is leased to session dedb")]

    def load(name: str, **options) -> Fake:
        made.append(Fake(failures.pop(0)))
        return made[-1]

    monkeypatch.setattr(rig.connection.backends, "load_backend", load)
    conn = RigConnection(backend="can", connect=True, can_channel="239.1.1.1", can_port=40000)
    t0 = time.monotonic()
    with pytest.raises(LeaseError, match="leased to session dedb"):
        RigLink(conn).open()
    assert time.monotonic() - t0 < 5.0 and len(made) == 1 and made[0].closed
    made.clear()
    failures[:] = [BackendError("not up yet"), BackendError("not up yet"), None]
    link = RigLink(conn).open()
    assert len(made) == 3 and made[0].closed and made[1].closed and not made[2].closed
    link.close()
    # anything but a BackendError is not a rig coming up: raised at once, as rig run raises it
    made.clear()
    failures[:] = [ValueError("a plug-in's bug"), None]
    with pytest.raises(ValueError, match="plug-in's bug"):
        RigLink(conn).open()
    assert len(made) == 1 and made[0].closed
