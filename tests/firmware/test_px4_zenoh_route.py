"""The PX4 Zenoh route against the real PX4 SITL build (SIH quadx, instance 0).

One PX4 for the module, with the reliable-publisher fix applied, COM_DISARM_PRFLT -1 and
a 20 kg airframe (SIH_MASS, and inertias of 50 kg m^2) that its motors can neither lift nor
tip over, so that whatever the
companion's law commands the vehicle stays on the ground while its outputs show
what PX4 does with the commands. A ground station (pymavlink on 14550, system 255)
arms and switches modes; a spy Zenoh client of the companion's router records what
the companion publishes on ``fmu/in/**``.

Shown: the RIHS01 hashes of the route's messages equal those in the keys the binary
declares; nothing is published while disarmed; OffboardControlMode flows before the
switch to OFFBOARD and ActuatorMotors only in it; PX4's PWM outputs follow the
published controls; SIGTERM hands PX4 over to Hold without a last "motors stopped"
sample; SIGKILL (no hand-over) leaves PX4 to leave OFFBOARD by itself after
COM_OF_LOSS_T.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh
from px4_zenoh_helpers import (
    PX4_MAIN_AUTO,
    PX4_SUB_LOITER,
    Spy,
    companion_command,
    wait_router,
    write_bridge_files,
)

from px4_msgs import BUNDLED, codec, definition, type_hash
from px4_msgs.keys import endpoints_of, px4_endpoints
from tests.utils.firmware import needs_px4
from tests.utils.px4_sih import Px4Sih

#: A SIH airframe too heavy to lift and too stiff to tip over within a test (kg, kg m^2).
STIFF = (("SIH_MASS", "20"), ("SIH_IXX", "50"), ("SIH_IYY", "50"), ("SIH_IZZ", "50"))

pytestmark = [needs_px4, pytest.mark.timeout(240)]

#: The router port of these tests (PX4's default is 7447, which telemetry tests may hold).
PORT = 17447
#: Wall seconds, at most, from the companion's start to its OffboardControlMode stream (PX4's
#: bridge reconnecting to the companion's router and its first samples: about 2 s at rest;
#: once more than 5 s in CI beside the other real-time groups, with nothing from PX4 yet).
STREAM_WAIT_S = 20.0
ENDPOINT = f"tcp/127.0.0.1:{PORT}"
#: PX4's offboard loss timeout (default COM_OF_LOSS_T), s.
COM_OF_LOSS_T = 1.0
#: PX4's PWM for a stopped (NaN) motor in SITL, and its range for a [0, 1] motor.
PWM_DISARMED, PWM_MIN, PWM_MAX = 900, 1000, 2000


@pytest.fixture(scope="module")
def px4():
    with tempfile.TemporaryDirectory(prefix="ffb-px4z-") as tmp:
        p = Px4Sih(Path(tmp), zenoh_port=PORT)
        p.start()
        try:
            p.shell("logger", "stop")  # its full-rate log is CPU the bridge needs
            p.param_set("COM_DISARM_PRFLT", "-1")
            for name, value in (
                ("SIH_MASS", "20"),
                ("SIH_IXX", "50"),
                ("SIH_IYY", "50"),
                ("SIH_IZZ", "50"),
            ):
                p.param_set(name, value)  # too heavy to lift, too stiff to tip over
            write_bridge_files(p, best_effort=True)  # zenoh/*.csv with the fix applied
            yield p
        finally:
            p.stop()  # a bridge stop still running ends with PX4
            bridge_stopped()


#: PX4 bridge stops under way (:func:`stop_bridge_later`).
_STOPPING: list[threading.Thread] = []


def stop_bridge_later(px4: Px4Sih) -> None:
    """``px4-zenoh stop`` in a thread: a running bridge's stop takes 3-5 s (measured: with or
    without a router; a stopped bridge's 0.01 s), so it runs while the next test's
    companion starts (:func:`bridge_stopped` before the bridge starts again)."""
    t = threading.Thread(target=px4.shell, args=("zenoh", "stop"), kwargs={"timeout": 20.0})
    t.start()
    _STOPPING.append(t)


def bridge_stopped(timeout: float = 25.0) -> None:
    """Until the stops of :func:`stop_bridge_later` have returned."""
    while _STOPPING:
        t = _STOPPING.pop()
        t.join(timeout)
        assert not t.is_alive(), "px4-zenoh stop did not return"


def start_companion(px4: Px4Sih, log: Path, *extra: str) -> subprocess.Popen:
    """``ffb companion --output px4_zenoh`` (tri-rotor, helix) serving the router; PX4's
    bridge restarted to connect to it."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = companion_command(ENDPOINT, "trirotor", "--connect-timeout", "60", *extra)
    proc = subprocess.Popen(
        cmd, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True
    )
    try:
        bridge_stopped()  # the last test's bridge stop, while the companion starts
        wait_router(PORT, proc)
    except AssertionError:
        stop(proc)
        raise AssertionError(f"companion did not serve the router:\n{log.read_text()}") from None
    px4.zenoh_restart()
    return proc


@contextmanager
def companion(px4: Px4Sih, log: Path, *extra: str):
    """A running companion (:func:`start_companion`) and a :class:`Spy` on its router; both
    stopped (SIGKILL if still running) and PX4's bridge stopping at the end
    (:func:`stop_bridge_later`)."""
    proc = start_companion(px4, log, *extra)
    spy = None
    try:
        spy = Spy(ENDPOINT)
        wait_log(log, "PX4 route keys", 20)
        yield proc, spy
    finally:
        stop(proc, signal.SIGKILL)
        if spy is not None:
            spy.close()
        stop_bridge_later(px4)


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def wait_log(log: Path, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in log.read_text(errors="replace"):
            return
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in the companion's log:\n{log.read_text()[-3000:]}")


def listen(px4: Px4Sih, topic: str) -> dict[str, str]:
    """The newest sample of a uORB topic (``px4-listener``) as ``{field: text}``."""
    out = px4.shell("listener", topic, "-n", "1")
    fields = {}
    for line in out.splitlines():
        if ":" in line and line.startswith("    "):
            k, v = line.strip().split(":", 1)
            fields[k.strip()] = v.strip().split(" ", 1)[0]
    assert fields, f"no {topic} sample: {out}"
    return fields


def test_rihs01_hashes_equal_the_keys_the_binary_declares(px4, tmp_path):
    """The route's eight messages: hash computed from the bundled definitions == the hash in
    the key PX4 declares (its liveliness tokens, collected by the router)."""
    spy_tokens: list[str] = []
    conf = {
        "mode": "router",
        "listen": {"endpoints": [ENDPOINT]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    try:
        sub = session.liveliness().declare_subscriber(
            "@ros2_lv/**", lambda s: spy_tokens.append(str(s.key_expr)), history=True
        )
        px4.zenoh_restart()
        time.sleep(2.0)
        sub.undeclare()
    finally:
        stop_bridge_later(px4)
        session.close()
    eps = px4_endpoints(endpoints_of(spy_tokens))
    declared = {e.message: e.type_hash for e in eps}
    assert len(eps) > 30  # PX4 declares all its bridge topics
    for name in BUNDLED:  # the route's eight messages
        assert declared.get(name) == type_hash(definition(name)), name


def test_companion_route_order_outputs_and_stop(px4, gcs, tmp_path):
    log = tmp_path / "companion.log"
    with companion(px4, log) as (proc, spy):
        wait_log(log, "PX4 disarmed", 20)
        # disarmed: nothing at all on fmu/in for 2 s
        t0 = time.monotonic()
        time.sleep(2.0)
        assert spy.of("offboard_control_mode", t0) == [] and spy.of("actuator_motors", t0) == []

        gcs.arm()
        t_arm = time.monotonic()
        time.sleep(1.5)
        ocm = spy.of("offboard_control_mode", t_arm)
        assert len(ocm) > 100, f"OffboardControlMode while armed: {len(ocm)} samples in 1.5 s"
        assert spy.of("actuator_motors") == [], "ActuatorMotors before OFFBOARD"
        assert codec("OffboardControlMode").decode(ocm[-1].payload)["direct_actuator"] is True
        assert not gcs.in_offboard()

        t_switch = time.monotonic()
        assert gcs.offboard() == 0  # MAV_RESULT_ACCEPTED
        gcs.wait(gcs.in_offboard, 3.0, "OFFBOARD")
        assert spy.of("offboard_control_mode")[0].t < t_switch  # stream before the switch
        wait_log(log, "armed and OFFBOARD: commands follow the trajectory", 5)
        time.sleep(1.5)
        motors = spy.of("actuator_motors", t_switch)
        assert len(motors) > 100
        # PX4's PWM outputs follow the published controls: motors 1-3 (the tri-rotor's,
        # [0, 1] -> 1000..2000 us), motor 4 unused (NaN -> disarmed PWM)
        checked = 0
        dec = codec("ActuatorMotors")
        for t, pwm in gcs.servo_after(time.monotonic() - 1.0):
            recent = [
                dec.decode(s.payload)["control"] for s in spy.of("actuator_motors", t - 0.1, t)
            ]
            if not recent:
                continue
            assert pwm[3] == PWM_DISARMED
            for i in range(3):
                expected = [PWM_MIN + (PWM_MAX - PWM_MIN) * c[i] for c in recent]
                assert min(expected) - 15 <= pwm[i] <= max(expected) + 15, (i, pwm, expected)
            assert all(math.isnan(c[3]) for c in recent)
            checked += 1
        assert checked >= 20, f"only {checked} SERVO_OUTPUT_RAW samples compared"

        t_stop = time.monotonic()
        assert stop(proc) == 0
        gcs.wait(lambda: not gcs.in_offboard(), 3.0, "PX4 leaving OFFBOARD")
        _t, main, sub = gcs.mode_changes_after(t_stop)[0]
        assert (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_LOITER)  # Hold
        status = listen(px4, "vehicle_status")
        last_ocm = listen(px4, "offboard_control_mode")
        delay = (int(status["nav_state_timestamp"]) - int(last_ocm["timestamp"])) / 1e6
        print(f"SIGTERM: PX4 in Hold {delay:+.3f} s after the last OffboardControlMode")
        assert int(status["nav_state"]) == 4 and delay < 0.5 * COM_OF_LOSS_T
        assert "stop: PX4 handed over to AUTO_LOITER" in log.read_text()
        last = dec.decode(spy.of("actuator_motors")[-1].payload)["control"]
        assert max(last[:3]) > 0.0, f"the last ActuatorMotors stopped the motors: {last[:3]}"
        assert spy.of("actuator_motors", t_stop + 1.0) == []


def test_state_over_mavlink_with_commands_over_zenoh(px4, gcs, tmp_path):
    """--px4-state mavlink: ATTITUDE/LOCAL_POSITION_NED from PX4's 14540 link drive the loop,
    the commands still go over Zenoh, and the stop still hands over to Hold."""
    log = tmp_path / "companion.log"
    extra = ("--px4-state", "mavlink", "--mavlink", "udpin:127.0.0.1:14540")
    with companion(px4, log, *extra) as (proc, spy):
        wait_log(log, "SET_MESSAGE_INTERVAL ATTITUDE 250 Hz: accepted", 20)
        if not gcs.armed:
            gcs.arm()
        gcs.wait(
            lambda: len(spy.of("offboard_control_mode")) > 50, STREAM_WAIT_S, "OffboardControlMode"
        )
        assert gcs.offboard() == 0
        gcs.wait(gcs.in_offboard, 3.0, "OFFBOARD")
        wait_log(log, "armed and OFFBOARD: commands follow the trajectory", 5)
        t0 = time.monotonic()
        time.sleep(1.0)
        assert len(spy.of("actuator_motors", t0)) > 100
        assert stop(proc) == 0
        gcs.wait(lambda: not gcs.in_offboard(), 3.0, "PX4 leaving OFFBOARD")
        assert "stop: PX4 handed over to AUTO_LOITER" in log.read_text()


def test_sigkill_leaves_px4_to_its_offboard_loss_failsafe(px4, gcs, tmp_path):
    """No hand-over possible: PX4 leaves OFFBOARD by itself after COM_OF_LOSS_T."""
    log = tmp_path / "companion.log"
    with companion(px4, log) as (proc, spy):
        if not gcs.armed:
            gcs.arm()
        gcs.wait(
            lambda: len(spy.of("offboard_control_mode")) > 50, STREAM_WAIT_S, "OffboardControlMode"
        )
        assert gcs.offboard() == 0
        gcs.wait(gcs.in_offboard, 3.0, "OFFBOARD")
        time.sleep(1.0)
        t_kill = time.monotonic()
        stop(proc, signal.SIGKILL)
        last = spy.of("actuator_motors")[-1]
        gcs.wait(lambda: not gcs.in_offboard(), COM_OF_LOSS_T + 3.0, "PX4 leaving OFFBOARD")
        t_left = gcs.mode_changes_after(t_kill)[0][0]
        status = listen(px4, "vehicle_status")
        last_ocm = listen(px4, "offboard_control_mode")
        delay = (int(status["nav_state_timestamp"]) - int(last_ocm["timestamp"])) / 1e6
        # what the motors did while PX4 waited out COM_OF_LOSS_T (reported, not asserted:
        # SITL publishes an output only when a new ActuatorMotors arrives)
        window = [
            (round(t - last.t, 3), p[:4]) for t, p in gcs.servo_after(last.t + 0.05) if t < t_left
        ]
        print(
            f"SIGKILL: PX4 left OFFBOARD for nav_state {status['nav_state']} "
            f"{delay:.3f} s after the last OffboardControlMode; PWM outputs in between "
            f"(s after the last command): {window[:5] or 'none published'}"
        )
        assert COM_OF_LOSS_T - 0.05 <= delay <= COM_OF_LOSS_T + 0.5
        assert int(status["nav_state"]) != 14
        assert t_left > t_kill


def test_px4_leaving_the_router_and_coming_back_is_followed(px4, tmp_path):
    """PX4's bridge stopped and started again (as after a PX4 restart): the companion says
    PX4 left, keeps waiting, and resolves the keys again when it is back."""
    log = tmp_path / "companion.log"
    with companion(px4, log) as (proc, _spy):
        wait_log(log, "companion.runtime.px4_zenoh_session: PX4 ", 20)
        px4.shell("zenoh", "stop")
        wait_log(log, "PX4 left the Zenoh router (its tokens were withdrawn)", 10)
        px4.shell("zenoh", "start")
        end = time.monotonic() + 20
        while log.read_text().count("PX4 route keys") < 2:
            assert time.monotonic() < end, log.read_text()[-2000:]
            time.sleep(0.1)
        assert proc.poll() is None  # still running, waiting for arming
