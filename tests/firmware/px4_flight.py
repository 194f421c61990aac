"""Flights through the real PX4: plant <-> PX4 (simulator_mavlink, lockstep) <-> companion.

:class:`Px4Flight` is a :class:`~tests.firmware.px4_rig.Px4Rig` (the plant as PX4's
simulator, PX4 with the vehicle's exported airframe, a ground station on PX4's offboard
MAVLink link) plus the companion as a process (``ffb companion --output px4_zenoh``,
state from PX4's estimator over Zenoh) serving the router PX4's bridge connects to.
The ground station arms PX4 and, once the companion streams OffboardControlMode,
switches it to OFFBOARD, as an operator would. Everything runs in a fresh temporary
directory; the companion runs in its own process group, killed at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from px4_zenoh_helpers import (
    PX4_MAIN_OFFBOARD,
    companion_command,
    main_mode,
    sub_mode,
    wait_router,
)

from companion.px4_airframe import AUTOSTART, airframe_name, render_airframe
from px4_msgs import codec
from sitl_plant.plant import PlantConfig
from tests.firmware.px4_rig import Px4Rig
from tests.utils.px4_sih import Px4Process, stop_group
from vehicle_defs import bundled

#: Load average (1 min) up to which the machine counts as quiet enough for a real-time
#: flight: a companion failsafe (no state for its 100 ms timeout) is then the route's fault;
#: above it the scheduler's stalls alone make such gaps (measured: one entry of 1.35 s at
#: load 22 on 2 cores) and PX4's lockstep ran at 0.2-0.4 of real time.
QUIET_LOAD = 3.0 * (os.cpu_count() or 2)

#: The flights' PX4 instance: 2, or ``FFB_PX4_INSTANCE`` (a run beside a suite's PX4s).
FLIGHT_INSTANCE = int(os.environ.get("FFB_PX4_INSTANCE", "2"))
#: The flights' Zenoh router port is this plus the instance (17462 for instance 2).
ZENOH_PORT_BASE = 17460

#: MAV_CMD ids the ground station uses.
CMD_ARM, CMD_DO_SET_MODE = 400, 176
#: DO_SET_MODE params of PX4's Hold: custom mode, AUTO, LOITER.
HOLD = (1.0, 4.0, 3.0)


class OffboardWatch:
    """PX4's VehicleStatus samples and the OffboardControlMode samples that reach the
    router, as subscribers on the test's own router session record them.

    ``status``: (monotonic arrival time, decoded VehicleStatus: ``timestamp`` and
    ``nav_state_timestamp`` are PX4's clock, us); ``ocm``: the monotonic arrival time of
    every OffboardControlMode (the companion's, into PX4). Undeclared by :meth:`close`.
    """

    def __init__(self, session: Any) -> None:
        self._codec = codec("VehicleStatus")
        self._lock = threading.Lock()
        self._raw: list[tuple[float, bytes]] = []
        self.ocm: list[float] = []
        self._subs = [
            session.declare_subscriber("*/fmu/out/vehicle_status/**", self._on_status),
            session.declare_subscriber("*/fmu/in/offboard_control_mode/**", self._on_ocm),
        ]

    def _on_status(self, sample: Any) -> None:
        with self._lock:
            self._raw.append((time.monotonic(), sample.payload.to_bytes()))

    def _on_ocm(self, _sample: Any) -> None:
        with self._lock:
            self.ocm.append(time.monotonic())

    def status(self, after: float = 0.0) -> list[tuple[float, dict[str, Any]]]:
        """The VehicleStatus samples that arrived after ``after`` (monotonic), decoded."""
        with self._lock:
            raw = [r for r in self._raw if r[0] >= after]
        return [(t, self._codec.decode(data)) for t, data in raw]

    def last_ocm_before(self, t: float) -> float | None:
        """The arrival time of the last OffboardControlMode before ``t`` (None: none)."""
        with self._lock:
            before = [x for x in self.ocm if x < t]
        return before[-1] if before else None

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


class Px4Flight:
    """Plant + PX4 + ground station (:class:`Px4Rig`) and the companion; a context manager.

    Args:
        family: ``trirotor`` or ``quadrotor`` (the bundled vehicle file, its PX4 airframe).
        instance: PX4 instance (simulator port ``4560 + instance``, ground station
            ``14540 + instance``).
        zenoh_port: the port of the companion's router (PX4's bridge connects there);
            default :data:`ZENOH_PORT_BASE` + ``instance``.
        speed: the plant's pace (plant s per wall s; 1 = real time).
    """

    def __init__(
        self,
        family: str,
        instance: int = FLIGHT_INSTANCE,
        zenoh_port: int | None = None,
        speed: float = 1.0,
    ) -> None:
        zenoh_port = ZENOH_PORT_BASE + instance if zenoh_port is None else zenoh_port
        self.family = family
        self.endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        self.zenoh_port = zenoh_port
        vehicle = bundled(family)
        self.rig = Px4Rig(
            PlantConfig(vehicle=family),
            autostart=AUTOSTART[family],
            airframes={airframe_name(vehicle): render_airframe(vehicle)},
            instance=instance,
            zenoh_port=zenoh_port,
            sessions=None,  # PX4 may be restarted: the plant serves its next connection
            speed=speed,
        )
        self.tmp = Path(tempfile.mkdtemp(prefix="ffb_px4_flight_"))
        self.companion: subprocess.Popen[bytes] | None = None
        self.companion_log = self.tmp / "companion.log"
        self.summary_path = self.tmp / "summary.json"
        self.offboard_at: float | None = None
        self.router: Any = None  # a router of the test's own (:meth:`serve_router`)
        self.mark = 0  # where the newest companion's output starts in the log
        self.final_log = ""  # the companion's log, kept when :meth:`stop` removes the directory

    # -- start ------------------------------------------------------------------------------
    def start(self) -> Px4Flight:
        """Plant, PX4 (ready, its logger stopped: CPU the lockstep needs) and the reader."""
        self.rig.start()
        self.rig.px4.wait_ready(60)
        self.rig.px4.shell("logger", "stop")
        return self

    def serve_router(self) -> None:
        """Serve the Zenoh router from the test process (PX4's bridge and the companions
        connect to it), so a companion's death does not take PX4's router away."""
        conf = {
            "mode": "router",
            "listen": {"endpoints": [self.endpoint]},
            "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        self.rig.px4.zenoh_restart(best_effort=True)

    def start_companion(self, *extra: str) -> subprocess.Popen[bytes]:
        """The companion serving the router, PX4's bridge (re)started against it (with the
        reliable-publisher fix); returns once the companion resolved PX4's keys. A companion
        this flight started before is stopped first, and PX4 is out of the OFFBOARD mode that
        companion left it in (:meth:`wait_out_of_offboard`)."""
        stop_group(self.companion, 10.0)
        self.wait_out_of_offboard()
        self.mark = len(self.log())  # this companion's output starts here
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.summary_path.unlink(missing_ok=True)
        cmd = companion_command(self.endpoint, self.family, "--connect-timeout", "90")
        cmd += ["--json", str(self.summary_path), *extra]
        if self.router is not None:
            cmd.append("--zenoh-router-connect")
        self.companion = subprocess.Popen(
            cmd,
            env=env,
            stdout=self.companion_log.open("ab"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        if self.router is None:
            wait_router(self.zenoh_port, self.companion, timeout=90)
            self.rig.px4.zenoh_restart(best_effort=True)
        self.wait_log("PX4 route keys", 90, after=self.mark)
        return self.companion

    def wait_log(self, text: str | tuple[str, ...], timeout: float, after: int = 0) -> None:
        """Until ``text`` (or one of the texts) is in the companion's log (past character
        ``after``)."""
        texts = (text,) if isinstance(text, str) else text
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            log = self.log()[after:]
            if any(t in log for t in texts):
                return
            if self.companion is not None and self.companion.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"{text!r} not in the companion's log:\n{self.log()[-3000:]}")

    def log(self) -> str:
        """The companion's console output so far (of every companion this flight started)."""
        if not self.companion_log.exists():
            return self.final_log
        return self.companion_log.read_text(errors="replace")

    def wait_position(self, timeout: float = 40.0) -> None:
        """Until PX4 reports a local position (its estimator converged)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.rig.recv(["LOCAL_POSITION_NED"], 1.0) is not None:
                return
        raise AssertionError(f"no LOCAL_POSITION_NED from PX4\n{self.rig.px4.log()[-2000:]}")

    def main_mode(self, timeout: float = 2.0) -> int | None:
        """PX4's main mode of its next HEARTBEAT (None: none)."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            hb = self.rig.recv(["HEARTBEAT"], left)
            if hb is not None and hb.get_srcSystem() == self.rig.px4_system:
                return main_mode(hb.custom_mode)
        return None

    def modes_after(self, t: float) -> list[tuple[float, bool, int, int]]:
        """PX4's HEARTBEATs after ``t``: (time, armed, main mode, sub mode)."""
        return [
            (ht, bool(base & 128), main_mode(custom), sub_mode(custom))
            for ht, base, custom in list(self.rig.heartbeats)
            if ht >= t
        ]

    def wait_out_of_offboard(self, timeout: float = 10.0) -> None:
        """When PX4's last HEARTBEAT said OFFBOARD: until a newer one says otherwise. A
        companion that just ended leaves PX4 there until its hand-over to Hold is taken, or
        for COM_OF_LOSS_T without the stream; a companion started before that finds PX4 armed
        in OFFBOARD and flies at once."""
        t0 = time.monotonic()
        last = self.modes_after(0.0)[-1:]
        if not last or last[0][2] != PX4_MAIN_OFFBOARD:
            return
        while time.monotonic() < t0 + timeout:
            if any(m[2] != PX4_MAIN_OFFBOARD for m in self.modes_after(t0)):
                return
            time.sleep(0.05)
        raise AssertionError(f"PX4 still in OFFBOARD {timeout:g} s on: {self.modes_after(t0)[-3:]}")

    def arm_and_offboard(self, timeout: float = 20.0) -> float:
        """Hold, arm, wait for the companion to stream (it logs PX4 armed), switch to OFFBOARD
        and wait until PX4 says OFFBOARD in its HEARTBEAT; the time it did (monotonic)."""
        # the operator first selects Hold: that also clears a failsafe PX4 may still be in
        # (a companion streams nothing then), e.g. the offboard-loss Land after a stop whose
        # hand-over command was lost
        self.rig.command(CMD_DO_SET_MODE, *HOLD)
        ack = self.rig.arm()
        assert ack is not None and ack.result == 0, f"PX4 refused to arm: {ack}"
        self.wait_log(("PX4 armed", "vehicle armed"), 10, after=self.mark)
        time.sleep(0.3)  # the offboard signal flows before the switch (PX4's order)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.rig.command(CMD_DO_SET_MODE, 1.0, float(PX4_MAIN_OFFBOARD))
            if self.main_mode() == PX4_MAIN_OFFBOARD:
                self.offboard_at = time.monotonic()
                return self.offboard_at
        raise AssertionError(f"PX4 did not enter OFFBOARD\n{self.log()[-2000:]}")

    def stop_px4(self) -> None:
        """Stop PX4 (SIGTERM to its process group); the plant keeps listening."""
        self.rig.px4.stop()

    def start_px4_again(self) -> None:
        """A new PX4 process (a fresh working directory, the same instance and airframe),
        ready, its bridge connected to the router."""
        old = self.rig.px4
        self.rig.px4 = Px4Process(
            old.instance, env=dict(old.env), airframes=old.airframes, zenoh_port=old.zenoh_port
        )
        self.rig.px4.start()
        self.rig.px4.wait_ready(60)
        self.rig.px4.shell("logger", "stop")
        self.rig.px4.zenoh_restart(best_effort=True)

    def wait_companion(self, timeout: float) -> int:
        """Until the companion exits by itself; its exit code."""
        assert self.companion is not None
        try:
            return self.companion.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"the companion did not end within {timeout:g} s\n{self.log()[-3000:]}"
            ) from None

    def px4_time_at(self, wall: float) -> float:
        """PX4's clock (s) at monotonic time ``wall``: the ``time_usec`` of the last plant
        step sent by then (lockstep: PX4 sets its clock to it; exact to one 4 ms step)."""
        before = [t_us for t, t_us, _pose, _sp in list(self.rig.truth) if t <= wall]
        return (before[-1] if before else 0) / 1e6

    def watch_offboard(self) -> OffboardWatch:
        """An :class:`OffboardWatch` on the test's own router (:meth:`serve_router` first)."""
        assert self.router is not None, "serve_router() first"
        return OffboardWatch(self.router)

    def summary(self) -> dict[str, Any]:
        return json.loads(self.summary_path.read_text())

    def kill_companion(self, sig: int = signal.SIGKILL) -> float:
        """Send ``sig`` to the companion's process group; the time it was sent."""
        assert self.companion is not None
        t = time.monotonic()
        try:
            os.killpg(self.companion.pid, sig)
        except ProcessLookupError:
            pass
        self.companion.wait(10)
        return t

    # -- stop -------------------------------------------------------------------------------
    def stop(self) -> None:
        """The companion (SIGTERM, SIGKILL after 10 s), then PX4 and the plant."""
        stop_group(self.companion, 10.0)
        self.rig.stop()
        if self.router is not None:
            self.router.close()
        self.final_log = self.log()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> Px4Flight:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def longest_sim_stall(truth: list[tuple[float, int, Any, Any]], t0: float, t1: float) -> float:
    """The longest wall-time gap (s) between consecutive plant steps of ``truth`` (the rig's
    per-step ``(wall time, PX4 clock, pose, setpoints)``) with both steps in ``[t0, t1]``."""
    return _longest_gap(truth, t0, t1)[0]


def _longest_gap(
    truth: list[tuple[float, int, Any, Any]], t0: float, t1: float
) -> tuple[float, int]:
    """The longest gap of :func:`longest_sim_stall` and the index in ``truth`` of the step
    that ends it (-1: no two steps in ``[t0, t1]``)."""
    best, at = 0.0, -1
    prev: float | None = None
    for i, (w, _us, _pose, _sp) in enumerate(truth):
        if not t0 <= w <= t1:
            continue
        if prev is not None and w - prev > best:
            best, at = w - prev, i
        prev = w
    return best, at


def stall_report(flight: Px4Flight, t0: float, t1: float) -> str:
    """What happened in the longest gap between two plant steps within ``[t0, t1]``
    (monotonic s): its length and wall-clock time (as in the companion's log), the CPU
    time the rig's thread used in it (about the gap: the thread ran, e.g. a garbage
    collection it triggered; about 0: it waited for the GIL or the scheduler), PX4's clock
    either side (the plant's lockstep stamps), this process's garbage collections that
    overlap it, those of 20 ms or more in the window, and the companion's failsafe lines."""
    rig = flight.rig
    truth, cpu = list(rig.truth), list(rig.step_cpu)
    gap, i = _longest_gap(truth, t0, t1)
    if i < 1:
        return "no two plant steps in the window"
    a, b = truth[i - 1][0], truth[i][0]
    wall = a + time.time() - time.monotonic()
    clock = time.strftime("%H:%M:%S", time.localtime(wall)) + f".{int(wall % 1 * 1e3):03d}"
    pauses = rig.gc.overlapping(a, b)
    overlap = ", ".join(
        f"gen {g} {1e3 * (e - s):.0f} ms from {1e3 * (s - a):+.0f} ms ({n} collected)"
        for s, e, g, n in pauses
        if e - s >= 0.001
    )
    overlap += (
        f"{'; ' if overlap else ''}{sum(e - s < 0.001 for s, e, _g, _n in pauses)} under 1 ms"
    )
    long = ", ".join(
        f"gen {g} {1e3 * (e - s):.0f} ms at {s - t0:.2f} s"
        for s, e, g, _n in rig.gc.overlapping(t0, t1)
        if e - s >= 0.02
    )
    failsafe = [
        ln.split(" WARNING ")[0] + ": " + ln.rsplit(": ", 1)[-1]
        for ln in flight.log()[flight.mark :].splitlines()
        if "failsafe entered" in ln or "failsafe left" in ln
    ]
    return (
        f"longest gap {1e3 * gap:.0f} ms between plant steps {i - 1} and {i} (at {clock}, "
        f"{a - t0:.2f} s into the window); the rig's thread used {1e3 * (cpu[i] - cpu[i - 1]):.0f}"
        f" ms CPU in it; PX4 clock {truth[i - 1][1] / 1e6:.3f} -> {truth[i][1] / 1e6:.3f} s; "
        f"garbage collections in it: {overlap}; of 20 ms or more in the window: "
        f"{long or 'none'}; companion failsafe: {'; '.join(failsafe[:4]) or 'none'}"
    )


def require_flown(s: dict[str, Any], wall_s: float, min_s: float) -> None:
    """The run's summary ``s`` flew at least ``min_s`` of plant time in ``wall_s``; on a
    machine too loaded to run PX4's lockstep near real time (above :data:`QUIET_LOAD`: the
    companion's wall-time guard ended the run sooner) the test is skipped with the figures,
    never passed."""
    if s["duration_s"] >= min_s:
        return
    load = os.getloadavg()[0]
    why = (
        f"only {s['duration_s']:.1f} s of plant time in {wall_s:.1f} s wall (pace "
        f"{s['duration_s'] / wall_s:.2f}) at load {load:.1f}: {s.get('reason')}"
    )
    if load > QUIET_LOAD:
        pytest.skip(f"machine too loaded for a real-time flight: {why}")
    raise AssertionError(why)
