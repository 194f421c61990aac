"""Helpers for the child processes the companion starts (the plant, the warm plant launcher).

Shared by :mod:`companion.runtime.plant_process` and
:mod:`companion.runtime.plant_launcher`: ask the kernel to stop a child with its
starting thread, and stop a child that does not exit on its own in time.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
from typing import Protocol

_log = logging.getLogger(__name__)


class Stoppable(Protocol):
    """A child process: ``subprocess.Popen`` or a plant forked by the launcher."""

    def wait(self, timeout: float | None = None) -> int | None: ...

    def kill(self) -> None: ...


def terminate_with_parent() -> None:  # pragma: no cover - runs in the forked child
    """Linux: SIGTERM this child when the thread that started it dies (PR_SET_PDEATHSIG).

    A lockstep plant waits for its companion for ever; if the companion's process
    is killed (a campaign worker, ``kill -9``) the plant must not be left behind.
    The signal follows the starting *thread*, so only a child started from a
    thread that outlives it may ask for it (``PlantProcess(die_with_parent=True)``).
    """
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


def _load_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()
#: Whether this system can stop a child with its starting thread (Linux).
CAN_TERMINATE_WITH_PARENT = _PRCTL is not None


def wait_or_kill(proc: Stoppable, timeout: float, why: str) -> None:
    """Wait up to ``timeout`` s for ``proc`` to exit; past it, log ``why``, SIGKILL and reap it."""
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        _log.warning("%s; killing it", why)
        proc.kill()
        proc.wait(timeout)
