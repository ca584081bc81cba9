"""I/O backends, found by name through the entry point group ``rig.io_backends``.

Built in: ``can`` (the rig protocol over any python-can bus, Zenoh included) and ``sim`` (the
virtual rig in-process, lockstep). An operator's package adds one by declaring, in its own
pyproject.toml::

    [project.entry-points."rig.io_backends"]
    nidaq = "my_package.backend:NiDaqBackend"

where ``NiDaqBackend(**options)`` is a :class:`drivers.backends.base.IoBackend`.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from typing import Any

from drivers.backends.base import AdSample, BackendError, IoBackend, RigStatus

__all__ = [
    "ENTRY_POINT_GROUP",
    "AdSample",
    "BackendError",
    "IoBackend",
    "RigStatus",
    "available_backends",
    "load_backend",
]

ENTRY_POINT_GROUP = "rig.io_backends"


def available_backends() -> list[str]:
    """Names of every installed backend (sorted)."""
    return sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})


def backend_class(name: str) -> type[IoBackend]:
    """The class registered under ``name``; ``BackendError`` listing the available names if none."""
    eps = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not eps:
        names = ", ".join(available_backends()) or "(none installed)"
        raise BackendError(
            f"unknown I/O backend {name!r}; available backends "
            f"(entry point group {ENTRY_POINT_GROUP!r}): {names}"
        )
    targets = sorted({ep.value for ep in eps})
    if len(targets) > 1:
        # which one loads would depend on the order packages are found in, which may differ
        # between this process and the ones it starts (a study's workers): refuse, never guess
        by = ", ".join(f"{ep.value} ({_dist(ep)})" for ep in eps if ep.value in targets)
        raise BackendError(
            f"I/O backend {name!r} is registered more than once (entry point group "
            f"{ENTRY_POINT_GROUP!r}): {by}; uninstall one or rename its entry point"
        )
    try:
        cls = eps[0].load()
    except Exception as exc:  # a broken third-party package must not look like "unknown"
        raise BackendError(f"I/O backend {name!r} ({eps[0].value}) failed to load: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, IoBackend)) and not callable(cls):
        raise BackendError(f"I/O backend {name!r} ({eps[0].value}) is not an IoBackend")
    return cls


def _dist(ep: Any) -> str:
    """The distribution that declares entry point ``ep`` (its name), for messages."""
    dist = getattr(ep, "dist", None)
    return str(getattr(dist, "name", None) or "unknown package")


def load_backend(name: str, **options: Any) -> IoBackend:
    """Instantiate the backend registered as ``name`` with ``options`` (not opened yet)."""
    backend = backend_class(name)(**options)
    if not isinstance(backend, IoBackend):
        raise BackendError(f"I/O backend {name!r} did not return an IoBackend: {backend!r}")
    return backend
