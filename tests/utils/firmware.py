"""Where the real autopilot SITL builds are, for the tests that run them.

The builds are test fixtures beside the repository, never part of it: ``FFB_FIRMWARE_DIR``
names a directory holding ``px4-sitl/`` (PX4 SITL, Zenoh build) and ``arducopter-sitl/``
(ArduCopter SITL). ``.ci/run`` sets it when such a directory lies beside the clone; without
it the tests that need a build are skipped with the reason.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ENV = "FFB_FIRMWARE_DIR"


def firmware_root() -> Path | None:
    """The firmware directory named by ``FFB_FIRMWARE_DIR``, or None when unset or missing."""
    value = os.environ.get(ENV)
    if not value:
        return None
    path = Path(value)
    return path if path.is_dir() else None


def px4_dir() -> Path | None:
    """The PX4 SITL folder (``bin/px4``, ``etc/``, ``msg/``), or None."""
    root = firmware_root()
    if root is None or not (root / "px4-sitl" / "bin" / "px4").is_file():
        return None
    return root / "px4-sitl"


def arducopter_dir() -> Path | None:
    """The ArduCopter SITL folder (``arducopter``, ``copter.parm``), or None."""
    root = firmware_root()
    if root is None or not (root / "arducopter-sitl" / "arducopter").is_file():
        return None
    return root / "arducopter-sitl"


#: Marks a test that runs the real PX4 SITL binary.
needs_px4 = pytest.mark.skipif(
    px4_dir() is None,
    reason=f"set {ENV} to a directory holding px4-sitl/ (a PX4 SITL Zenoh build) to run this test",
)
#: Marks a test that runs the real ArduCopter SITL binary.
needs_arducopter = pytest.mark.skipif(
    arducopter_dir() is None,
    reason=f"set {ENV} to a directory holding arducopter-sitl/ (an ArduCopter SITL build) to run this test",
)
