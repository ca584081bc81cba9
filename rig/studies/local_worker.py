"""Set-up of the worker processes of ``rig sweep``'s local cluster (a Dask preload module).

Closing a ``LocalCluster`` while a worker is busy races with that worker's heartbeat: the
scheduler drops its comms to the worker while a heartbeat is on the wire, and the worker logs
"Failed to communicate with scheduler during heartbeat." at ERROR with two tracebacks
(dask/distributed#7105). A local cluster's scheduler lives in the ``rig sweep`` process itself,
so that message never tells its user anything the study's rows do not (a worker that dies is
a row with ``stop_reason = "error"``); it only puts tracebacks on the terminal when a study
ends or is interrupted. :func:`dask_setup` drops that one message; every other log record of
the worker is kept. Workers of a cluster given with ``--scheduler`` are not ours and are left
as they are.
"""

from __future__ import annotations

import logging
from typing import Any

__all__ = ["HEARTBEAT_FAILED", "HeartbeatRaceFilter", "dask_setup"]

#: the message ``distributed.worker`` logs when a heartbeat's comm is closed under it
HEARTBEAT_FAILED = "Failed to communicate with scheduler during heartbeat."


class HeartbeatRaceFilter(logging.Filter):
    """Drops the worker's failed-heartbeat record; passes every other record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.msg != HEARTBEAT_FAILED


def dask_setup(worker: Any) -> None:
    """Dask's preload hook, run in each worker process as it starts."""
    log = logging.getLogger("distributed.worker")
    if not any(isinstance(f, HeartbeatRaceFilter) for f in log.filters):
        log.addFilter(HeartbeatRaceFilter())
