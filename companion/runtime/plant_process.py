"""Start the bundled ``ffb-sitl`` plant as a child process on loopback (never imported).

Used by ``ffb demo``, the integration tests and the benchmark. The plant binds
``udpin:127.0.0.1:PORT`` on a free port; the companion connects with
``udpout:127.0.0.1:PORT``. A lockstep plant can instead be hosted in this
process on an in-memory pipe (``memin:NAME`` / ``memout:NAME``), found by its
entry point (:mod:`companion.runtime.plant_host`).
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from companion.runtime.child_process import (
    CAN_TERMINATE_WITH_PARENT,
    terminate_with_parent,
    wait_or_kill,
)

if TYPE_CHECKING:
    from companion.runtime.plant_launcher import LaunchedPlant, PlantLauncher

_log = logging.getLogger(__name__)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sitl_command() -> list[str]:
    """The ``ffb-sitl`` console script next to this Python, else ``python -m sitl_plant.cli``."""
    beside = Path(sys.executable).with_name("ffb-sitl")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("ffb-sitl")
    if found:
        return [found]
    return [sys.executable, "-m", "sitl_plant.cli"]


@dataclass
class PlantOptions:
    """Options passed to ``ffb-sitl`` (see ``ffb-sitl --help``).

    Attributes:
        vehicle: ``trirotor`` or ``quadrotor``.
        vehicle_file: the vehicle file the plant simulates (``--vehicle-file``), or ``None``
            for the bundled ``vehicle``.
        lockstep: plant waits for each answer.
        rate_hz: control (state frame) rate, Hz.
        uncertainty, disturbance: ``paper`` or ``none``.
        seed: RNG seed of the plant.
        initial_position: tri-rotor start, m, earth NWU (z up).
        duration_s: plant stops after this much plant time (s), or ``None``.
        signing_key_file: MAVLink 2 signing key file (64 hex characters) given to the
            plant (``--signing-key-file``), or ``None`` for an unsigned link.
        signing_mode: ``required`` or ``optional`` (``--signing-mode``), with a key.
        extra: further raw arguments.
    """

    vehicle: str = "trirotor"
    vehicle_file: str | None = None
    lockstep: bool = False
    rate_hz: float = 250.0
    uncertainty: str = "none"
    disturbance: str = "none"
    seed: int = 0
    initial_position: tuple[float, float, float] | None = None
    duration_s: float | None = None
    signing_key_file: str | None = None
    signing_mode: str = "required"
    extra: list[str] = field(default_factory=list)


class PlantProcess:
    """``with PlantProcess(opts) as plant: ...``; ``plant.connection`` is the companion's string.

    Args:
        opts: the plant's options.
        port: the plant's UDP port on 127.0.0.1 (default: a free one).
        log_path: file for the plant's stdout and stderr (default: discarded); an
            in-process plant logs through this process's logging instead.
        die_with_parent: SIGTERM the plant when the starting thread dies (Linux).
        launcher: fork the plant from this warm launcher instead of starting
            ``ffb-sitl`` (the same ``main`` and options, without a Python start-up);
            such a plant always ends with its launcher.
        in_process: host the plant in this process behind an in-memory MAVLink pipe
            (lockstep only; :mod:`companion.runtime.plant_host`): the same options,
            bytes and plant, no child process and no sockets.
    """

    def __init__(
        self,
        opts: PlantOptions,
        port: int | None = None,
        log_path: str | None = None,
        die_with_parent: bool = False,
        launcher: PlantLauncher | None = None,
        in_process: bool = False,
    ) -> None:
        if in_process and not opts.lockstep:
            raise ValueError("an in-process plant runs in lockstep only")
        if in_process and launcher is not None:
            raise ValueError("give a launcher or in_process, not both")
        self.opts = opts
        self.launcher = launcher
        self.in_process = in_process
        self.die_with_parent = die_with_parent and CAN_TERMINATE_WITH_PARENT
        if in_process:
            from mavlink_defs import memory  # pymavlink: only when a pipe is used

            name = memory.new_pipe_name()
            self.port = 0
            self._endpoint = memory.LISTEN_PREFIX + name
            self.connection = memory.CONNECT_PREFIX + name
        else:
            self.port = port or free_udp_port()
            self._endpoint = f"udpin:127.0.0.1:{self.port}"
            self.connection = f"udpout:127.0.0.1:{self.port}"
        self._log_path = log_path
        self.proc: subprocess.Popen | LaunchedPlant | None = None
        self.hosted: Any = None  # the in-process plant host once started
        self._log_file: IO[bytes] | None = None

    def args(self) -> list[str]:
        o = self.opts
        rate = int(o.rate_hz) if float(o.rate_hz).is_integer() else o.rate_hz
        a = sitl_command() + [
            "--vehicle",
            o.vehicle,
            "--mavlink",
            self._endpoint,
            "--control-rate-hz",
            str(rate),
            "--uncertainty",
            o.uncertainty,
            "--disturbance",
            o.disturbance,
            "--seed",
            str(o.seed),
        ]
        if o.vehicle_file is not None:
            a += ["--vehicle-file", str(o.vehicle_file)]
        if o.lockstep:
            a.append("--lockstep")
        if o.initial_position is not None and o.vehicle == "trirotor":  # the trainer is hinged
            a += ["--initial-position", ",".join(f"{v:g}" for v in o.initial_position)]
        if o.duration_s is not None:
            a += ["--duration", f"{o.duration_s:g}"]
        if o.signing_key_file is not None:
            a += ["--signing-key-file", str(o.signing_key_file), "--signing-mode", o.signing_mode]
        return a + list(o.extra)

    def start(self) -> PlantProcess:
        """Start the child (its stderr goes to ``log_path`` or is discarded), or the host.

        Raises:
            RuntimeError: the child exited at once, or the in-process host refused
                the options (the message says why).
        """
        if self.in_process:
            from companion.runtime.plant_host import plant_host

            try:
                self.hosted = plant_host("memory")(self.args()[len(sitl_command()) :])
            except (ValueError, LookupError) as exc:
                raise RuntimeError(f"the in-process plant did not start: {exc}") from exc
            return self
        if self.launcher is not None:
            self.proc = self.launcher.start(self.args()[len(sitl_command()) :], self._log_path)
        else:
            self.proc = self._popen()
        time.sleep(0.05)
        if self.proc.poll() is not None:
            raise RuntimeError(
                f"ffb-sitl exited at once with code {self.proc.returncode}: {' '.join(self.args())}"
            )
        return self

    def _popen(self) -> subprocess.Popen:
        self._log_file = open(self._log_path, "wb") if self._log_path else None
        out = self._log_file if self._log_file is not None else subprocess.DEVNULL
        env = dict(os.environ)
        return subprocess.Popen(
            self.args(),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=out,
            env=env,
            preexec_fn=terminate_with_parent if self.die_with_parent else None,
        )

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, wait up to ``timeout`` s, then SIGKILL. Returns the exit code (0 in process)."""
        if self.hosted is not None:
            self.hosted.close()
            return 0
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.terminate()
            wait_or_kill(p, timeout, "ffb-sitl did not stop on SIGTERM")
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return p.returncode

    def __enter__(self) -> PlantProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
