"""The rig's DA watchdog (docs/design.md §5).

Time is the rig's own clock, counted in plant steps (integer, so lockstep runs are deterministic):
in realtime mode that clock follows the process's monotonic clock, in lockstep mode it is the
simulated time (a loop that stops requesting samples also stops the simulated arm).

States:

* ``IDLE``: no DA command since start (or since a re-arm). Outputs are whatever was last commanded
  (0 V at start); nothing to time out.
* ``ARMED``: a DA command was accepted; if the next one does not come within ``timeout_s`` (strictly
  more than the timeout without a command) the watchdog trips.
* ``TRIPPED``: both DA outputs forced to 0 V, the status flag ``watchdog_tripped`` is set, and
  ordinary DA commands are refused. The trip is latched *until re-armed*: by the maintenance op
  ``REARM_WATCHDOG`` (-> IDLE, outputs stay 0 V until the next command) or by a DA command that
  carries the ``ARM`` flag (-> ARMED, that command is applied). Decision: a plain command does not
  re-arm, so a loop that lost the rig for longer than the timeout has to re-arm deliberately.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Watchdog", "WatchdogState"]


class WatchdogState(IntEnum):
    IDLE = 0
    ARMED = 1
    TRIPPED = 2


class Watchdog:
    """DA watchdog on an integer step clock: ``timeout_s`` [s] at ``step_s`` [s] per step."""

    def __init__(self, timeout_s: float, step_s: float, enabled: bool = True) -> None:
        self.enabled = enabled
        self.timeout_steps = max(1, round(timeout_s / step_s))
        self.state = WatchdogState.IDLE
        self.last_command_step = 0
        self.trips = 0
        self.tripped_at_step: int | None = None

    @property
    def tripped(self) -> bool:
        return self.state == WatchdogState.TRIPPED

    def command(self, step: int, arm: bool = False) -> bool:
        """A DA command arrived at ``step``; returns True if it may be applied."""
        if self.state == WatchdogState.TRIPPED and not arm:
            return False
        self.state = WatchdogState.ARMED
        self.last_command_step = step
        return True

    def rearm(self) -> None:
        """Maintenance re-arm: TRIPPED -> IDLE (outputs stay 0 V until the next command)."""
        if self.state == WatchdogState.TRIPPED:
            self.state = WatchdogState.IDLE

    def steps_to_trip(self, step: int) -> int | None:
        """Number of steps from ``step`` after which it trips (>= 0), or None if it cannot trip."""
        if not self.enabled or self.state != WatchdogState.ARMED:
            return None
        return max(0, self.last_command_step + self.timeout_steps + 1 - step)

    def trip(self, step: int | None = None) -> None:
        self.state = WatchdogState.TRIPPED
        self.tripped_at_step = step
        self.trips += 1
