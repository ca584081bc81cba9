"""Every exception the virtual rig raises, in one place.

``VirtualRigConfigError`` (a ValueError): a virtual-rig configuration value was refused; the
message names the key and why. Bad frames and refused maintenance requests are counted and
answered with a status, never raised.
"""

from __future__ import annotations

__all__ = ["VirtualRigConfigError"]


class VirtualRigConfigError(ValueError):
    """A virtual-rig configuration value was refused; the message names the key and why."""
