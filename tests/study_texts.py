"""Study TOML the sweep tests share (rig.studies.study's format)."""

from __future__ import annotations


def small_study(values: str = "1e4, 1e5", duration_s: float = 2, rates: str | None = None) -> str:
    """A small study of the thesis experiment: runs of ``duration_s`` over ``wall.stiffness``
    ``values`` (and ``rate_hz`` ``rates`` if given)."""
    text = f"""
[study]
name = "small"
set = ["run.duration_s={duration_s:g}"]

[[axis]]
key = "wall.stiffness"
values = [{values}]
"""
    if rates is not None:
        text += f"""
[[axis]]
key = "rate_hz"
values = [{rates}]
"""
    return text
