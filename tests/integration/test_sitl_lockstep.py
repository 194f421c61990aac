"""Loopback UDP: the plant server in a thread, a pymavlink client in the test (127.0.0.1 only)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import pytest

from mavlink_defs.frames import flip_axes
from mavlink_defs.peers import HANDOVER_S
from sitl_plant.loopback import Frame, FrameClient
from sitl_plant.plant import PlantConfig
from sitl_plant.server import PlantServer, ServerConfig
from sitl_plant.uncertainty import DisturbanceSpec, SensorNoiseSpec, UncertaintySpec
from sitl_plant.vehicles import vehicle_spec

pytestmark = pytest.mark.timeout(60)


@contextmanager
def plant_and_client(
    plant_cfg: PlantConfig, server_cfg: ServerConfig
) -> Iterator[tuple[PlantServer, FrameClient]]:
    """A server on an ephemeral loopback port, running in a thread, and a client; both stopped after."""
    server = PlantServer(plant_cfg, server_cfg)
    port = server.link.local_address()[1]
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    client = FrameClient(f"udpout:127.0.0.1:{port}")
    try:
        yield server, client
    finally:
        server.stop.set()
        thread.join(5)
        client.close()
        assert not thread.is_alive()


def run_lockstep(
    plant_cfg: PlantConfig,
    duration: float,
    policy: Callable[[Frame], Sequence[float]],
    rate: int = 250,
) -> tuple[list[Frame], FrameClient, PlantServer]:
    """Answer every frame with ``policy(frame)`` until the plant reaches ``duration``."""
    cfg = ServerConfig(
        connection="udpin:127.0.0.1:0", lockstep=True, control_rate_hz=rate, duration_s=duration
    )
    frames: list[Frame] = []
    with plant_and_client(plant_cfg, cfg) as (server, client):
        client.hello()
        end_us = round(duration * 1e6)
        while True:
            f = client.next_frame(timeout=5.0)
            assert f is not None, "plant stopped answering"
            if frames and f.time_usec == frames[-1].time_usec:
                continue  # a re-send of the frame already answered
            frames.append(f)
            if f.time_usec >= end_us:
                break
            client.answer(f.time_usec, policy(f))
        server.stop.set()
    return frames, client, server


def test_trainer_constant_voltage_difference_gives_quadratic_roll() -> None:
    dv = 2.0  # V4 - V2 (volts)
    frames, _, _ = run_lockstep(
        PlantConfig(vehicle="quadrotor"), 0.6, lambda f: [0.0, -0.5 * dv / 24, 0.0, 0.5 * dv / 24]
    )
    assert [f.time_usec for f in frames] == [4000 * k for k in range(151)]
    l, kf, jx = 0.197, 0.1188, 0.0552
    for f in frames[::25]:
        t = f.time_usec / 1e6
        roll, pitch, yaw = flip_axes(f.attitude)  # back to the paper's frame
        # pure roll about a fixed axis: exact, not only for small angles
        assert roll == pytest.approx(0.5 * l * kf / jx * dv * t**2, rel=1e-5, abs=1e-7)
        assert pitch == 0.0 and yaw == 0.0
        assert f.rates[0] == pytest.approx(l * kf / jx * dv * t, rel=1e-5, abs=1e-7)
        assert f.position == (0.0, 0.0, 0.0)
        assert f.actuators == pytest.approx((0.0, -1.0, 0.0, 1.0)) or t == 0.0


def test_trainer_pure_yaw_sign_on_the_wire() -> None:
    v = 1.2  # yaw torque 4 kt v about +z up: NED yaw is negative
    frames, _, _ = run_lockstep(
        PlantConfig(vehicle="quadrotor"), 0.4, lambda f: [-v / 24, v / 24, -v / 24, v / 24]
    )
    t = frames[-1].time_usec / 1e6
    assert frames[-1].attitude[2] == pytest.approx(-0.5 * 4 * 0.0036 * v / 0.110 * t**2, rel=1e-5)


def test_trirotor_hover_trim_holds_position_in_ned() -> None:
    spec = vehicle_spec("trirotor")
    trim = [u / s for u, s in zip(spec.u_trim, spec.scale)]
    frames, client, _ = run_lockstep(
        PlantConfig(vehicle="trirotor", initial_position=(2.0, 1.0, 3.0)), 0.5, lambda f: trim
    )
    last = frames[-1]
    assert last.position == pytest.approx((2.0, -1.0, -3.0), abs=1e-4)  # NWU (2, 1, 3) in NED
    assert last.actuators[:3] == pytest.approx((spec.u_trim[0],) * 3, rel=1e-5)
    assert last.flags & client.dialect.FFB_PLANT_FLAGS_LOCKSTEP
    assert (
        client.heartbeat is not None and client.heartbeat.type == client.dialect.MAV_TYPE_TRICOPTER
    )


def _pd(frame: Frame) -> list[float]:
    """A deterministic answer that depends on the state (closes a loop on roll and pitch)."""
    roll, pitch, _ = flip_axes(frame.attitude)
    p, q, _ = flip_axes(frame.rates)
    a = max(-1.0, min(1.0, -(2.0 * roll + 0.5 * p)))
    b = max(-1.0, min(1.0, -(2.0 * pitch + 0.5 * q)))
    return [-b * 0.1 + 0.05, -a * 0.1, b * 0.1, a * 0.1 + 0.02]


def _noisy_config(seed: int) -> PlantConfig:
    return PlantConfig(
        vehicle="quadrotor",
        uncertainty=UncertaintySpec.paper("quadrotor"),
        disturbance=DisturbanceSpec((1.0,) * 4, hold_s=0.1),
        noise=SensorNoiseSpec(0.001, 0.001, 0.0, 0.0),
        seed=seed,
        initial_attitude=(0.2, -0.1, 0.0),
    )


def test_lockstep_is_bit_identical_for_equal_seed() -> None:
    a, _, _ = run_lockstep(_noisy_config(11), 0.5, _pd)
    b, _, _ = run_lockstep(_noisy_config(11), 0.5, _pd)
    c, _, _ = run_lockstep(_noisy_config(12), 0.5, _pd)
    assert len(a) == len(b) == 126
    assert a == b  # every float of every frame, as sent
    assert a != c


def test_a_re_sent_frame_repeats_the_original_and_changes_nothing_after_it() -> None:
    """A slow answer makes the lockstep plant re-send its frame (every 0.5 s of wall time):
    the re-sent frame carries the same noisy values, and the run's later frames are those
    of a run without the pause (the noise is drawn once per frame, not once per send)."""
    import time

    def run(pause_at: int | None) -> tuple[list[Frame], list[Frame]]:
        cfg = ServerConfig(
            connection="udpin:127.0.0.1:0", lockstep=True, control_rate_hz=250, duration_s=0.2
        )
        frames: list[Frame] = []
        resent: list[Frame] = []
        with plant_and_client(_noisy_config(11), cfg) as (_, client):
            client.hello()
            while True:
                f = client.next_frame(timeout=5.0)
                assert f is not None, "plant stopped answering"
                if frames and f.time_usec == frames[-1].time_usec:
                    resent.append(f)
                    continue
                frames.append(f)
                if f.time_usec >= 200_000:
                    break
                if len(frames) - 1 == pause_at:
                    time.sleep(0.7)  # longer than the plant's re-send period
                client.answer(f.time_usec, _pd(f))
        return frames, resent

    paused, resent = run(pause_at=10)
    plain, _ = run(pause_at=None)
    assert resent and all(r == paused[10] for r in resent)  # the same frame, the same noise
    assert paused == plain


def test_trirotor_lockstep_with_thrust_uncertainty_is_bit_identical() -> None:
    spec = vehicle_spec("trirotor")
    trim = [u / s for u, s in zip(spec.u_trim, spec.scale)]

    def config(uncertainty: UncertaintySpec | None) -> PlantConfig:
        return PlantConfig(
            vehicle="trirotor",
            uncertainty=uncertainty,
            seed=5,
            disturbance=DisturbanceSpec(
                tuple(0.02 * a for a in spec.paper_disturbance), hold_s=0.1, relative=True
            ),
        )

    paper = UncertaintySpec.paper("trirotor")
    a, _, _ = run_lockstep(config(paper), 0.4, lambda f: trim)
    b, _, _ = run_lockstep(config(paper), 0.4, lambda f: trim)
    nominal, _, _ = run_lockstep(config(None), 0.4, lambda f: trim)
    assert len(a) == len(b) == 101
    assert a == b  # every float of every frame, as sent
    assert [f.actuators for f in a] == [
        f.actuators for f in nominal
    ]  # Delta^2 acts on rho, not on x_a
    assert [f.position for f in a] != [f.position for f in nominal]


def test_bad_input_over_the_wire_is_counted_and_reported() -> None:
    cfg = ServerConfig(connection="udpin:127.0.0.1:0", lockstep=True, statustext_per_s=100.0)
    with plant_and_client(PlantConfig(vehicle="quadrotor"), cfg) as (server, client):
        client.hello()
        f0 = client.next_frame()
        d = client.dialect
        client.answer(f0.time_usec, [math.nan, 0, 0, 0])  # rejected: non-finite
        client.answer(f0.time_usec + 4000, [0.1] * 4)  # rejected: wrong stamp
        client.send_raw(b"\xfd\x09garbage")  # malformed
        stranger = d.MAVLink(None, 7, 1)
        client.send_raw(
            d.MAVLink_hil_actuator_controls_message(f0.time_usec, [0.1] * 16, 0, 0).pack(stranger)
        )
        client.answer(f0.time_usec, [2.0, 0, 0, -2.0])  # clamped, accepted: the plant moves on
        f1 = client.next_frame()
        assert f1.time_usec == 4000
        assert f1.actuators == pytest.approx((24.0, 0.0, 0.0, -24.0))
        assert f1.flags & d.FFB_PLANT_FLAGS_SATURATED
        client.answer(f1.time_usec, [0.0] * 4)
        client.next_frame()
        status = client.status
        assert status is not None
        assert (
            status.commands_accepted,
            status.commands_rejected,
            status.commands_clamped,
            status.packets_malformed,
        ) == (1, 3, 1, 1)  # the status sent right after frame 1
        texts = " | ".join(client.statustext)
        for word in ("non-finite", "!= awaited", "from 7/1", "clamped"):
            assert word in texts, texts
        assert (
            server.counters.rejected == 3
            and server.counters.malformed >= 1
            and server.counters.clamped == 1
        )
        assert all(map(math.isfinite, server.plant.x))


def test_a_second_companion_is_refused_until_the_first_falls_silent() -> None:
    """Two clients with the companion's ids on one plant port: while the first is heard, the
    second's HEARTBEAT and commands are refused (counted as rejected, said once) and it gets no
    frame; after more than HANDOVER_S of the first's silence the second is followed."""
    cfg = ServerConfig(
        connection="udpin:127.0.0.1:0", lockstep=True, statustext_per_s=100.0, resend_s=0.1
    )
    with plant_and_client(PlantConfig(vehicle="quadrotor"), cfg) as (server, first):
        port = server.link.local_address()[1]
        second = FrameClient(f"udpout:127.0.0.1:{port}")
        try:
            first.hello()
            f0 = first.next_frame()
            second.hello()
            second.answer(f0.time_usec, [1.0] * 4)  # the awaited stamp, from the wrong address
            first.answer(f0.time_usec, [0.0] * 4)
            f1 = first.next_frame()
            assert f1.time_usec == 4000
            assert f1.actuators == pytest.approx((0.0, 0.0, 0.0, 0.0))  # the first's command
            second.answer(f1.time_usec, [1.0] * 4)
            first.answer(f1.time_usec, [0.0] * 4)
            f2 = first.next_frame()
            assert f2.time_usec == 8000 and f2.actuators == pytest.approx((0.0,) * 4)
            assert server.counters.rejected == 3  # HEARTBEAT + two commands
            assert second.next_frame(timeout=0.3) is None  # nothing was sent to it
            texts = " | ".join(first.statustext)
            assert texts.count("second companion at 127.0.0.1:") == 1, texts
            time.sleep(HANDOVER_S + 0.2)  # the first falls silent
            second.hello()
            taken = second.next_frame(timeout=2.0)  # the awaited frame, re-sent to the new peer
            assert taken is not None and taken.time_usec == 8000
            second.answer(taken.time_usec, [0.5] * 4)
            f3 = second.next_frame()
            assert f3.time_usec == 12000
            assert server.counters.rejected == 3  # the second was followed, not refused
        finally:
            second.close()


def test_lockstep_resends_unanswered_frame() -> None:
    cfg = ServerConfig(connection="udpin:127.0.0.1:0", lockstep=True, resend_s=0.2)
    with plant_and_client(PlantConfig(vehicle="quadrotor"), cfg) as (_, client):
        client.hello()
        first = client.next_frame()
        again = client.next_frame(timeout=2.0)
        assert first is not None and again is not None
        assert again == first  # same stamp, same state: nothing advanced without an answer


def test_real_time_failsafe_engages_after_timeout_and_clears() -> None:
    cfg = ServerConfig(
        connection="udpin:127.0.0.1:0", lockstep=False, control_rate_hz=100, command_timeout_s=0.2
    )  # generous: a busy CI machine must not trip it early
    with plant_and_client(PlantConfig(vehicle="quadrotor"), cfg) as (server, client):
        d = client.dialect
        client.hello()
        frames = []
        for _ in range(20):  # answer 0.2 s worth of frames with +6 V on rotor 1
            f = client.next_frame()
            frames.append(f)
            client.answer(f.time_usec, [0.25, 0, 0, 0])
        assert not any(f.flags & d.FFB_PLANT_FLAGS_ACTUATOR_FAILSAFE for f in frames[2:])
        assert frames[-1].actuators[0] == pytest.approx(6.0)
        silent = [client.next_frame() for _ in range(40)]  # 0.4 s without commands
        fs = [f for f in silent if f.flags & d.FFB_PLANT_FLAGS_ACTUATOR_FAILSAFE]
        assert fs, "failsafe never engaged"
        assert fs[-1].actuators == (0.0, 0.0, 0.0, 0.0)  # trainer failsafe: 0 V
        # the first failsafe frame comes about 200 ms after the last command
        gap_us = fs[0].time_usec - frames[-1].time_usec
        assert 150_000 <= gap_us <= 350_000
        f = client.next_frame()
        client.answer(f.time_usec, [0.25, 0, 0, 0])
        for _ in range(5):
            f = client.next_frame()
            client.answer(f.time_usec, [0.25, 0, 0, 0])
        assert not f.flags & d.FFB_PLANT_FLAGS_ACTUATOR_FAILSAFE
        assert server.counters.failsafe_entries == 1
        assert any("failsafe" in t for t in client.statustext)


def test_real_time_plant_clock_follows_wall_clock() -> None:
    import time

    cfg = ServerConfig(connection="udpin:127.0.0.1:0", lockstep=False, control_rate_hz=250)
    with plant_and_client(PlantConfig(vehicle="trirotor"), cfg) as (server, client):
        client.hello()
        first = client.next_frame()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            f = client.next_frame()
            client.answer(f.time_usec, [0.5] * 3 + [0.0] * 3)
        elapsed_plant = (f.time_usec - first.time_usec) / 1e6
        # a deadline scheduler does not drift: plant time within 15 % of wall time even on a busy machine
        assert 0.85 <= elapsed_plant / (time.monotonic() - t0) <= 1.15
