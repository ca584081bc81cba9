"""Suite-wide test settings.

Hypothesis profiles (``HYPOTHESIS_PROFILE=<name>`` picks one explicitly):

- ``dev`` (default): hypothesis's usual 100 examples per property;
- ``ci`` (loaded when ``CI`` is set and not "0"/"false", as ``.ci/run`` does): 50 examples, so
  the properties still sweep their input space on every push while the suite stays short.

Both profiles switch off hypothesis's per-example ``deadline`` (200 ms) and its ``too_slow``
health check: they measure wall-clock time, and on a shared, preempted 2-core machine an example
can take longer for reasons that have nothing to do with the code under test. Tests that pass
their own ``@settings(max_examples=...)`` keep that number.

Child processes: the ``processes`` fixture (:class:`Processes`) starts them and always stops them
(SIGTERM, a timeout, SIGKILL), also when a test fails; code outside a test function (a module
fixture, a context manager) calls :func:`drivers.host.processes.stop_process` itself.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from drivers.host.processes import stop_process

_NOT_TIMED = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("dev", max_examples=100, **_NOT_TIMED)
settings.register_profile("ci", max_examples=50, **_NOT_TIMED)


def _profile() -> str:
    explicit = os.environ.get("HYPOTHESIS_PROFILE")
    if explicit:
        return explicit
    ci = os.environ.get("CI", "").strip().lower()
    return "ci" if ci not in ("", "0", "false", "no") else "dev"


settings.load_profile(_profile())

# SIGINT as at a terminal, for this process and the children the tests start: a shell that runs
# the suite in the background without job control (a CI script's `cmd &`) starts it with SIGINT
# ignored, which every child inherits, and the tests that stop a child with Ctrl-C (python-can's
# logger flushing its capture, rig sweep, rig calibrate) would then wait for nothing.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


# ---- child processes -------------------------------------------------------------------------
class Processes:
    """Child processes a test starts, each stopped at the end whatever happens: its stop signal
    (SIGTERM unless given), a timeout, then SIGKILL (:func:`drivers.host.processes.stop_process`,
    the helper every rig process uses). Objects that own a child and have a ``stop()`` method
    (``loop_fakes.VirtualHw``, ``loop_fakes.RigRun``) are registered with :meth:`add`. Stopped in
    the reverse order of starting."""

    def __init__(self) -> None:
        self._started: list[tuple[Any, dict[str, Any]]] = []

    def start(
        self,
        cmd: list[str],
        *,
        stop_signal: int = signal.SIGTERM,
        timeout_s: float = 5.0,
        kill_timeout_s: float | None = None,
        **popen: Any,
    ) -> subprocess.Popen:
        """``subprocess.Popen(cmd, **popen)``, stopped with ``stop_signal`` at the end."""
        proc = subprocess.Popen(cmd, **popen)
        how = {"sig": stop_signal, "timeout_s": timeout_s, "kill_timeout_s": kill_timeout_s}
        self._started.append((proc, how))
        return proc

    def add(self, child: Any) -> Any:
        """Register an object with a ``stop()`` method (or a ``Popen``) to stop at the end."""
        self._started.append((child, {}))
        return child

    def stop(self, child: Any, **how: Any) -> int | None:
        """Stop one now (a test that checks what the child left behind); ``how`` overrides the
        signal and timeouts given to :meth:`start`."""
        for i, (c, given) in enumerate(self._started):
            if c is child:
                del self._started[i]
                return self._stop(child, {**given, **how})
        return self._stop(child, how)

    @staticmethod
    def _stop(child: Any, how: dict[str, Any]) -> int | None:
        if isinstance(child, subprocess.Popen):
            return stop_process(child, **how)
        return child.stop()

    def stop_all(self) -> None:
        """Stop every child still registered (all of them, even when one fails to stop)."""
        errors: list[BaseException] = []
        while self._started:
            child, how = self._started.pop()
            try:
                self._stop(child, how)
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise errors[0]


@pytest.fixture
def processes() -> Iterator[Processes]:
    """The test's child processes (:class:`Processes`), always stopped at its end."""
    procs = Processes()
    try:
        yield procs
    finally:
        procs.stop_all()


_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Real-time tests are marked where they are written: ``@pytest.mark.realtime`` on a test
    whose outcome a busy second CPU could change (a run paced by the wall clock, a virtual rig
    keeping real time, a stop or a heartbeat within a few hundred ms, SCHED_FIFO and CPU
    affinity), ``pytestmark`` for a whole file; lockstep runs, however long, are not. Here they
    are put in one xdist group (``--dist loadgroup``: one worker, one after another), and
    tests/system (the attack suite, the fault matrix) is marked ``system`` and ``realtime``.
    ``make test`` runs the others on two workers, then the real-time ones alone (a busy second
    vCPU makes the hypervisor stall this VM's real-time runs); ``make test-system`` runs
    tests/system."""
    for item in items:
        rel = os.path.relpath(str(item.path), _ROOT)
        if rel.startswith("tests/system/"):
            item.add_marker(pytest.mark.system)
            item.add_marker(pytest.mark.realtime)
        if item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group("realtime"))
