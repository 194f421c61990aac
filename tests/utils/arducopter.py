"""Start the real ArduCopter SITL for a test, and talk to it as a ground station would.

:class:`ArduCopterSitl` runs the binary found by :func:`tests.utils.firmware.arducopter_dir`
in a fresh working directory (its ``eeprom.bin``, logs and ``scripts/`` stay there), in a
process group of its own that :meth:`ArduCopterSitl.stop` kills (SIGTERM, then SIGKILL),
bounded in time. Its MAVLink serial0 is a ``udpclient`` to 127.0.0.1 (loopback only).

:class:`GroundLink` is a pymavlink ``udpin`` socket on that port with a chosen
system/component id: HEARTBEATs, SET_MESSAGE_INTERVAL, arming as a ground station (system
255), parameter reads and writes, and a record of what arrives (by type, with arrival
times). Its :meth:`GroundLink.fast_forward_to_prearm` is the fast boot a test may ask for
(and :func:`json_physics_rig` with ``fast_boot``): the wait for the pre-arm checks at a
higher SIM_SPEEDUP, then speedup 1 and ArduCopter's clock measured back at real time before
anything timed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from tests.utils.collector import GcPauses, frozen_collector
from tests.utils.firmware import arducopter_dir

M = mavutil.mavlink


class ArduCopterSitl:
    """One ArduCopter SITL process.

    Args:
        workdir: an empty directory of the test's (``tmp_path``); kept between restarts.
        port: UDP port on 127.0.0.1 that serial0 sends to (the companion's ``udpin``).
        instance: ArduPilot's ``-I`` (moves its own ports by 10 per instance).
        model: ``quad`` (ArduPilot's own physics) or ``JSON:127.0.0.1``.
        defaults: extra parameter files, after the firmware's ``copter.parm``.
        scripts: Lua files copied to ``workdir/scripts/``.
        serial1_port: a second MAVLink ``udpclient`` on 127.0.0.1 (a ground station's), or None.
        home: ``--home`` (lat deg, lon deg, alt m, yaw deg), or None for ArduPilot's default.
    """

    def __init__(
        self,
        workdir: Path,
        port: int,
        instance: int = 2,
        model: str = "quad",
        defaults: Sequence[Path] = (),
        scripts: Sequence[Path] = (),
        speedup: float = 1.0,
        serial1_port: int | None = None,
        home: tuple[float, float, float, float] | None = None,
    ) -> None:
        root = arducopter_dir()
        if root is None:
            raise RuntimeError("no ArduCopter SITL build (FFB_FIRMWARE_DIR)")
        self.root = root
        self.workdir = Path(workdir)
        self.port = port
        self.instance = instance
        self.model = model
        self.defaults = [root / "copter.parm", *map(Path, defaults)]
        self.speedup = speedup
        self.serial1 = f"udpclient:127.0.0.1:{serial1_port}" if serial1_port else "none"
        self.home = home
        (self.workdir / "scripts").mkdir(parents=True, exist_ok=True)
        for s in scripts:
            shutil.copy(s, self.workdir / "scripts" / Path(s).name)
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, wipe: bool = True) -> None:
        """Start the binary (``wipe``: parameters from the defaults, ``-w``)."""
        cmd = [
            str(self.root / "arducopter"),
            "--model",
            self.model,
            "--speedup",
            f"{self.speedup:g}",
            "--defaults",
            ",".join(str(p) for p in self.defaults),
            "-I",
            str(self.instance),
            "--serial0",
            f"udpclient:127.0.0.1:{self.port}",
            "--serial1",
            self.serial1,
            "--serial2",
            "none",
        ]
        if self.home is not None:
            cmd += ["--home", ",".join(f"{v:g}" for v in self.home)]
        if wipe:
            cmd.append("-w")
        log = open(self.workdir / "arducopter.out", "ab")  # noqa: SIM115 (closed with the process)
        self.proc = subprocess.Popen(
            cmd, cwd=self.workdir, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM the process group, SIGKILL after ``timeout_s``; waits for the exit."""
        proc, self.proc = self.proc, None
        if proc is None or proc.poll() is not None:
            return
        for sig, wait in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                proc.wait(timeout=wait)
                return
            except subprocess.TimeoutExpired:
                continue

    def kill(self) -> None:
        """SIGKILL at once (a crash or a power cut)."""
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5.0)

    def __enter__(self) -> ArduCopterSitl:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def companion_process(log: Path, port: int, *options: str) -> subprocess.Popen[bytes]:
    """``ffb companion --profile autopilot --output ardupilot_lua --mavlink udpin:127.0.0.1:PORT
    OPTIONS...`` in its own process group, unbuffered output to ``log``."""
    return subprocess.Popen(
        [
            sys.executable, "-m", "companion.cli", "companion",
            "--profile", "autopilot", "--output", "ardupilot_lua",
            "--mavlink", f"udpin:127.0.0.1:{port}", *options,
        ],
        cwd=Path(__file__).parents[2],
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip


@dataclass(frozen=True)
class CompanionFlight:
    """One flight of :func:`fly_companion`: the companion's ``--json`` summary, its output,
    and the monotonic times (s) it was started and seen to end."""

    summary: dict[str, Any]
    output: str
    t0: float
    t1: float


def fly_companion(
    tmp: Path, gcs: GroundLink, port: int, vehicle: str, seconds: float, *options: str
) -> CompanionFlight:
    """The companion (:func:`companion_process` on ``port``) flown for ``seconds`` of plant
    time with ``options`` while ``gcs`` is pumped (at most ``4 seconds + 60`` s of wall
    time), then stopped; its summary (``tmp/summary.json``) and output
    (``tmp/companion.out``). Fails with the output's end when it did not exit 0."""
    summary, log = tmp / "summary.json", tmp / "companion.out"
    proc = companion_process(
        log, port, "--vehicle", vehicle, "--duration", f"{seconds:g}",
        "--no-telemetry", "--json", str(summary), *options,
    )  # fmt: skip
    try:
        t0 = time.monotonic()
        gcs.pump(seconds * 4 + 60.0, lambda: proc.poll() is not None)
        t1 = time.monotonic()
        rc = proc.poll()
    finally:
        stop_companion(proc)
    text = log.read_text()
    assert rc == 0, f"companion ended with {rc}: {text[-3000:]}"
    return CompanionFlight(json.loads(summary.read_text()), text, t0, t1)


def stop_companion(proc: subprocess.Popen[bytes] | None) -> None:
    """SIGTERM a :func:`companion_process`'s group, SIGKILL after 10 s; nothing if it ended."""
    if proc is None or proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:  # pragma: no cover
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


class GroundLink:
    """A ``udpin`` MAVLink endpoint on 127.0.0.1:``port`` speaking as ``system``/``component``.

    Every message that arrives is kept by type (:attr:`seen`, with receive times) while
    :meth:`pump` or a ``wait_*`` runs; STATUSTEXT texts in :attr:`texts`.
    """

    def __init__(self, port: int, system: int = 255, component: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=system,
            source_component=component,
            dialect="ardupilotmega",
        )
        self.seen: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self.texts: list[tuple[float, str]] = []
        self._last_hb = 0.0
        self.target_system = 1
        self.target_component = 1
        #: the ArduCopter a rig started behind this link (to restart it), or None
        self.sitl: ArduCopterSitl | None = None
        self.physics_server: Any = None  # the JSON physics server of :func:`json_physics_rig`
        #: the garbage collections of this process while :func:`json_physics_rig` ran
        self.collections: GcPauses | None = None

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self._last_hb = time.monotonic()

    def pump(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Receive for ``seconds`` (HEARTBEAT at 1 Hz); returns early when ``until()`` holds."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if until is not None and until():
                return True
            if now >= end:
                return False
            if now - self._last_hb >= 1.0 and self.conn.port is not None:
                try:
                    self.heartbeat()
                except OSError:
                    pass  # no peer yet
            msg = self.conn.recv_match(blocking=True, timeout=min(0.05, end - now))
            if msg is None:
                continue
            t = time.monotonic()
            mtype = msg.get_type()
            self.seen[mtype].append((t, msg))
            if mtype == "STATUSTEXT":
                self.texts.append((t, msg.text))

    def heard(self) -> bool:
        return any(m.get_srcComponent() == 1 for _, m in self.seen.get("HEARTBEAT", []))

    def wait_text(self, fragment: str, seconds: float) -> bool:
        return self.pump(seconds, lambda: any(fragment in t for _, t in self.texts))

    def command(self, command: int, *params: float, seconds: float = 3.0) -> int | None:
        """COMMAND_LONG to the vehicle; its COMMAND_ACK result (None when none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        before = len(self.seen.get("COMMAND_ACK", []))
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

        def acked() -> bool:
            return any(m.command == command for _, m in self.seen.get("COMMAND_ACK", [])[before:])

        if not self.pump(seconds, acked):
            return None
        return next(
            int(m.result) for _, m in self.seen["COMMAND_ACK"][before:] if m.command == command
        )

    def param_set(self, name: str, value: float, seconds: float = 3.0) -> bool:
        """PARAM_SET ``name`` (a float parameter); whether ArduPilot's PARAM_VALUE echo
        carried ``value``."""
        before = len(self.seen.get("PARAM_VALUE", []))
        self.conn.mav.param_set_send(
            self.target_system, self.target_component, name.encode(), value, M.MAV_PARAM_TYPE_REAL32
        )

        def echoed() -> bool:
            return any(
                m.param_id == name and m.param_value == value
                for _, m in self.seen.get("PARAM_VALUE", [])[before:]
            )

        return self.pump(seconds, echoed)

    def prearm_passed(self) -> bool:
        """The newest SYS_STATUS says the pre-arm checks pass (MAV_SYS_STATUS_PREARM_CHECK
        healthy; ArduCopter sends SYS_STATUS once asked for it)."""
        status = self.seen.get("SYS_STATUS")
        bit = M.MAV_SYS_STATUS_PREARM_CHECK
        return bool(status) and bool(status[-1][1].onboard_control_sensors_health & bit)

    def clock_pace(self, window_s: float) -> float | None:
        """ArduCopter's clock over the last ``window_s`` wall seconds, in times real time:
        the SYSTEM_TIME ``time_boot_ms`` advance over the wall time between the first and
        the last that arrived then (None with fewer than two)."""
        now = time.monotonic()
        times = [
            (t, m.time_boot_ms) for t, m in self.seen.get("SYSTEM_TIME", []) if t >= now - window_s
        ]
        if len(times) < 2 or times[-1][0] <= times[0][0]:
            return None
        return 1e-3 * (times[-1][1] - times[0][1]) / (times[-1][0] - times[0][0])

    def fast_forward_to_prearm(
        self, seconds: float, until: Callable[[], bool] | None = None
    ) -> tuple[bool, list[float]]:
        """A fast boot: ArduCopter at SIM_SPEEDUP :data:`BOOT_SPEEDUP` until its pre-arm
        checks pass (and ``until()`` holds), at most ``seconds``; then SIM_SPEEDUP 1 and a
        wait until its clock is back at real time, measured on that clock
        (:data:`SETTLED_WINDOWS` consecutive windows of :data:`PACE_WINDOW_S` with
        SYSTEM_TIME advancing at most :data:`PACE_MAX` times the wall's), at most
        :data:`SETTLE_S`. The two streams this asked for (SYS_STATUS, SYSTEM_TIME) are off
        again at the end. Whether the checks passed, and the paces measured after the
        speedup went back (times real time); RuntimeError when the clock did not settle.

        The boot is the same, only sooner (lockstep on the JSON physics, or ArduPilot's own
        physics stepped on its own clock); what is timed comes after it, at speedup 1."""
        streams = (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_SYSTEM_TIME)
        for msg_id in streams:
            self.set_interval(msg_id, 20.0)
        try:
            if not self.param_set("SIM_SPEEDUP", BOOT_SPEEDUP):
                raise RuntimeError(f"ArduCopter did not take SIM_SPEEDUP {BOOT_SPEEDUP:g}")
            passed = self.pump(seconds, lambda: self.prearm_passed() and (until is None or until()))
            if not self.param_set("SIM_SPEEDUP", 1.0):
                raise RuntimeError("ArduCopter did not take SIM_SPEEDUP 1")
            paces: list[float] = []
            settled = 0
            end = time.monotonic() + SETTLE_S
            while settled < SETTLED_WINDOWS:
                if time.monotonic() >= end:
                    raise RuntimeError(f"ArduCopter's clock not back at 1x: paces {paces}")
                self.pump(PACE_WINDOW_S)
                pace = self.clock_pace(PACE_WINDOW_S)
                if pace is None:
                    settled = 0
                    continue
                paces.append(round(pace, 3))
                settled = settled + 1 if pace <= PACE_MAX else 0
            return passed, paces
        finally:
            for msg_id in streams:
                self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)

    def set_interval(self, msg_id: int, rate_hz: float) -> int | None:
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def arm(self, arm: bool = True, force: bool = False) -> int | None:
        return self.command(
            M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0
        )

    def arm_when_ready(self, seconds: float) -> bool:
        """Ask to arm every 2 s (ArduCopter refuses until its pre-arm checks pass) until
        ACCEPTED or ``seconds`` ran out; whether it was armed."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.arm(True) == M.MAV_RESULT_ACCEPTED:
                return True
            self.pump(min(2.0, max(end - time.monotonic(), 0.0)))
        return False

    def param(self, name: str, seconds: float = 2.0) -> float | None:
        """PARAM_VALUE of ``name`` (PARAM_REQUEST_READ), or None."""
        self.conn.mav.param_request_read_send(
            self.target_system, self.target_component, name.encode(), -1
        )

        def got() -> bool:
            return any(m.param_id == name for _, m in self.seen.get("PARAM_VALUE", []))

        if not self.pump(seconds, got):
            return None
        return next(float(m.param_value) for _, m in self.seen["PARAM_VALUE"] if m.param_id == name)

    def rate_hz(self, mtype: str, window_s: float) -> float:
        """Arrivals of ``mtype`` over the last ``window_s`` seconds, per second."""
        now = time.monotonic()
        return sum(1 for t, _ in self.seen.get(mtype, []) if t >= now - window_s) / window_s


#: Wall seconds a rig waits from ArduCopter's start for it to arm.
ARM_WAIT_S = 150.0

#: SIM_SPEEDUP of a fast boot (:meth:`GroundLink.fast_forward_to_prearm`): the wait for the
#: pre-arm checks, about 20 s of ArduCopter's clock, run through up to this many times real
#: time (in lockstep on the JSON physics: the same boot, sooner).
BOOT_SPEEDUP = 8.0
#: After a fast boot ArduCopter's clock counts as back at real time when it advanced at most
#: this many times the wall's in each of :data:`SETTLED_WINDOWS` consecutive windows of
#: :data:`PACE_WINDOW_S` wall seconds (less is a loaded machine: as after a boot at speedup 1).
PACE_MAX = 1.05
PACE_WINDOW_S = 0.5
SETTLED_WINDOWS = 2
#: Wall seconds a fast boot waits for the clock to settle.
SETTLE_S = 10.0

#: The home both ArduCopter and the JSON physics' sensor model use (lat deg, lon deg, alt m).
JSON_HOME = (47.397742, 8.545594, 488.0)


#: ArduCopter's SIM_SPEEDUP while the physics paces it to real time (``physics_pace`` of
#: :func:`json_physics_rig`): above 1, so that it never sleeps by itself and its clock follows
#: the physics' replies, frame by frame.
PHYSICS_PACE = 4.0


@contextmanager
def json_physics_rig(
    workdir: Path,
    physics: Any,
    vehicle: str,
    companion_port: int = 14752,
    gcs_port: int = 14753,
    instance: int = 2,
    need_position: bool = False,
    defaults: Sequence[Path] = (),
    fast_boot: bool = False,
    physics_pace: float | None = None,
) -> Iterator[GroundLink]:
    """ArduCopter (``--model JSON``, ``-I instance``) on ``physics`` (a
    :class:`sitl_plant.backends.ardupilot_json.JsonPhysics`, served in a thread on
    127.0.0.1:9002 + 10 instance) with ``vehicle``'s exported script and ``.parm``; serial0
    to ``companion_port``, serial1 to the yielded ground link, which has armed it (and, with
    ``need_position``, seen LOCAL_POSITION_NED); after the exported ``.parm``, the physics'
    SITL parameters (:func:`sitl_plant.backends.ardupilot_json.sitl_parameter_file`), then
    ``defaults``: more parameter files; ``fast_boot``: the wait for the pre-arm checks (and the position) at
    SIM_SPEEDUP :data:`BOOT_SPEEDUP`, back at real time on ArduCopter's clock before the
    arming (:meth:`GroundLink.fast_forward_to_prearm`; off by default: speedup 1 throughout);
    ``physics_pace``: once armed (and positioned), ArduCopter at that SIM_SPEEDUP and the
    physics pacing it to real time (``JsonServerConfig.real_time``: each reply at its step's
    wall time, instead of ArduCopter's own pace, in bursts at speedup 1). The physics server
    is the ground link's ``physics_server``. ArduCopter is stopped before the physics.

    The physics steps in a thread of this process, so from before ArduCopter starts until it
    is stopped the collector sees only the objects made since (:func:`frozen_collector`: a
    full collection of a test worker's objects would stand the lockstep still for longer
    than the companion's state timeout); the ground link's ``collections`` records them."""
    from companion.cli import main as ffb
    from sitl_plant.backends.ardupilot_json import (
        JsonPhysicsServer,
        JsonServerConfig,
        RealTimePacer,
        json_port,
        sitl_parameter_file,
    )

    out = workdir / "export"
    # the companion is on serial0 here: its MAVLink 2 and 921600 baud go there (at serial0's
    # default 115200 ArduPilot's bandwidth budget held ATTITUDE + LOCAL_POSITION_NED to
    # about 130 Hz each of the 250 asked and starved the HEARTBEAT for seconds)
    argv = ["export", "ardupilot-lua", "--vehicle", vehicle, "--serial-port", "0"]
    if ffb([*argv, "--out", f"{out}/"]) != 0:
        raise RuntimeError("ffb export ardupilot-lua failed")
    sitl_parm = workdir / "ffb_sitl.parm"  # ArduPilot's own gyro drift off (the plant's IMU)
    sitl_parm.write_text(sitl_parameter_file())
    server = JsonPhysicsServer(physics, JsonServerConfig(port=json_port(9002, instance)))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    gcs = GroundLink(gcs_port)
    sitl = ArduCopterSitl(
        workdir / "run",
        companion_port,
        instance=instance,
        model="JSON:127.0.0.1",
        defaults=[out / "ffb_actuators.parm", sitl_parm, *defaults],
        scripts=[out / "ffb_actuators.lua"],
        serial1_port=gcs_port,
        home=(*JSON_HOME, 0.0),
    )
    gcs.sitl = sitl
    gcs.physics_server = server
    with frozen_collector() as collections:
        gcs.collections = collections
        sitl.start()
        try:
            t0 = time.monotonic()
            if not gcs.wait_text("ffb: actuator script running", 40.0):
                raise RuntimeError(f"the script did not start: {gcs.texts}")
            gcs.set_interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0)

            def positioned() -> bool:
                return len(gcs.seen.get("LOCAL_POSITION_NED", [])) >= 5

            # ArduCopter passes its pre-arm checks about 20 s of its own time after boot; on a
            # loaded machine its clock runs at a fraction of real time (0.25x seen at load 24)
            if fast_boot:
                wait_s = ARM_WAIT_S - (time.monotonic() - t0)
                gcs.fast_forward_to_prearm(wait_s, positioned if need_position else None)
            if not gcs.arm_when_ready(ARM_WAIT_S - (time.monotonic() - t0)):
                raise RuntimeError(f"not armed: {[t for _, t in gcs.texts[-5:]]}")
            if need_position and not gcs.pump(90.0, positioned):
                raise RuntimeError("no LOCAL_POSITION_NED from ArduCopter")
            if physics_pace is not None:
                # from the next step on (the server's thread reads it)
                server.pacer = RealTimePacer()
                if not gcs.param_set("SIM_SPEEDUP", physics_pace):
                    raise RuntimeError(f"ArduCopter did not take SIM_SPEEDUP {physics_pace:g}")
            yield gcs
        finally:
            sitl.kill()  # ArduCopter before its physics
            server.stop.set()
            thread.join(10)
            gcs.close()
