"""Files written whole or not at all (``drivers.host.paths.replace_file``)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from drivers.host.paths import replace_file


def _fills_part_way(tmp: Path) -> None:
    tmp.write_bytes(b"\x89PNG half a figure")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_write_that_fails_part_way_leaves_no_partial_file(tmp_path: Path):
    target = tmp_path / "fig5_6.png"
    with pytest.raises(OSError) as err:
        replace_file(target, _fills_part_way)
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []  # neither a 0-byte figure nor the temporary file


def test_a_failed_write_keeps_the_old_file_and_a_good_one_replaces_it(tmp_path: Path):
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(OSError):
        replace_file(target, _fills_part_way)
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
    assert replace_file(target, lambda tmp: tmp.write_text("new")) == target
    assert target.read_text() == "new" and list(tmp_path.iterdir()) == [target]
