"""Preflight of ``rig run``: what would stop a run before its loop starts, refused before the
run directory is made (``rig run`` and ``rig tui`` through :func:`rig.cli.run.startable_config`)."""

from __future__ import annotations

from rig.connection.backends import load_signal_map
from rig.run.experiment import ExperimentConfig


def check_startable(config: ExperimentConfig) -> None:
    """Refuse, before the run directory is made, what would stop the run before its loop
    starts: a backend that is not installed (entry point group ``rig.io_backends``) or does
    not load (:func:`drivers.backends.backend_class`), a
    calibration file that does not load (missing, unreadable, refused), a safety limit that no
    reading can cross (:func:`rig.run.safety.limits_out_of_reach`) and what the virtual rig it
    starts could not run (:func:`rig.connection.virtual_rig.check_virtual_rig`). Raises
    :class:`rig.errors.ConfigError` naming the key, so a run that cannot start leaves nothing
    behind (``rig run`` exit status 2)."""
    from drivers.backends import BackendError, available_backends, backend_class
    from drivers.errors import CalibrationError
    from rig.connection.virtual_rig import check_virtual_rig
    from rig.errors import ConfigError
    from rig.run.safety import limits_out_of_reach

    names = available_backends()
    if config.backend.name not in names:
        raise ConfigError(
            f"backend.name = {config.backend.name!r} is not an installed I/O backend "
            f"(entry point group 'rig.io_backends'); installed: {', '.join(names) or 'none'}"
        )
    try:  # two packages claiming the name, an import that fails, a class that is no backend
        backend_class(config.backend.name)
    except BackendError as exc:
        raise ConfigError(f"backend.name = {config.backend.name!r}: {exc}") from None
    try:
        signals, _ = load_signal_map(config)
    except (CalibrationError, OSError, ValueError) as exc:
        raise ConfigError(f"backend.calibration: {exc}") from None
    out_of_reach = limits_out_of_reach(config.safety, signals)
    if out_of_reach:
        scaling = config.backend.calibration or "Appendix D's nominal scaling"
        raise ConfigError(
            "; ".join(out_of_reach) + f" (scaling: {scaling}): a limit must lie inside what its "
            "sensor can read"
        )
    check_virtual_rig(config)
