"""Shared helpers of the autopilot-emulation tests: an ``ffb-sitl --autopilot`` child pointed at a
listening (``udpin``) companion, and the companion's autopilot-profile configuration."""

from __future__ import annotations

import subprocess
import sys
import threading
from contextlib import contextmanager

from companion.runtime.config import LinkConfig
from companion.runtime.plant_process import sitl_command
from sitl_plant.plant import PlantConfig
from sitl_plant.server import PlantServer, ServerConfig


@contextmanager
def emulated_autopilot(port: int, autopilot: str, *extra: str, vehicle: str = "quadrotor"):
    """``ffb-sitl --autopilot AUTOPILOT --mavlink udpout:127.0.0.1:PORT`` as a child, always stopped."""
    cmd = sitl_command() + [
        "--vehicle", vehicle, "--autopilot", autopilot,
        "--mavlink", f"udpout:127.0.0.1:{port}", *extra,
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:  # pragma: no cover
                proc.kill()
                proc.wait()


@contextmanager
def plant_thread(
    port: int,
    autopilot: str,
    pilot_arm_s: float | None,
    lockstep: bool = False,
    connection: str | None = None,
    **server: object,
):
    """An in-process emulated autopilot (trainer) in a thread; yields the :class:`PlantServer`.

    ``connection`` (default ``udpout:127.0.0.1:PORT``) and ``server`` (more
    :class:`ServerConfig` fields) change how it talks.

    Every command the server's receive path returns (applied) is recorded in
    ``server.applied`` as ``(monotonic time, controls)``.
    """
    stop = threading.Event()
    server = PlantServer(
        PlantConfig(vehicle="quadrotor"),
        ServerConfig(
            connection=connection or f"udpout:127.0.0.1:{port}",
            lockstep=lockstep,
            autopilot=autopilot,
            pilot_arm_s=pilot_arm_s,
            **server,  # type: ignore[arg-type]
        ),
        stop=stop,
    )
    server.applied = []
    poll = server.poll

    def recording_poll(timeout):
        cmds = poll(timeout)
        server.applied.extend((server.clock(), c.controls) for c in cmds)
        return cmds

    server.poll = recording_poll
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    try:
        yield server
    finally:
        stop.set()
        th.join(10)


def autopilot_link(port: int, output: str = "ardupilot_lua", **kw) -> LinkConfig:
    """The companion's link: listening on ``udpin:127.0.0.1:PORT``, autopilot profile."""
    return LinkConfig(
        connection=f"udpin:127.0.0.1:{port}", profile="autopilot", output=output, **kw
    )


def ffb_command() -> list[str]:
    """``python -m companion.cli`` of this interpreter."""
    return [sys.executable, "-m", "companion.cli"]
