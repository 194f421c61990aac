"""In-process plant hosts, found by name: the companion never imports a plant package.

A package that can host its plant in the caller's process, behind an in-memory
MAVLink pipe (``mavlink_defs.memory``), names a factory in the
``ffb.plant_hosts`` entry-point group; the bundled plant names
``memory = "sitl_plant.inprocess:InProcessPlant"``. The factory takes the
plant's command-line options (those of ``ffb-sitl``, with
``--mavlink memin:NAME``) and returns an object with ``connection`` (the
companion's ``memout:NAME``), ``busy_s`` (time it spent answering, s) and ``close()``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from typing import Any

#: The entry-point group of in-process plant hosts.
ENTRY_POINT_GROUP = "ffb.plant_hosts"
#: Where a lockstep run's plant runs: ``memory`` (in this process, behind an in-memory MAVLink
#: pipe) or ``process`` (an ``ffb-sitl`` child over UDP on 127.0.0.1); the same frames and commands.
PLANT_HOSTS = ("memory", "process")


@functools.cache
def plant_host(name: str = "memory") -> Callable[[Sequence[str]], Any]:
    """The factory of the in-process plant host ``name``.

    Raises:
        LookupError: no installed package provides it (the message says what to install).
    """
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            factory: Callable[[Sequence[str]], Any] = ep.load()
            return factory
    raise LookupError(
        f"no in-process plant host {name!r} is installed (entry-point group "
        f"{ENTRY_POINT_GROUP!r}): install this project (pip install .), "
        "or run the plant as a process"
    )
