"""Acceptance, failsafe against the real plant: the link drops for 1 s (real time), the safe
output's schedule in lockstep. (A lockstep plant that stops answering and a lockstep link cut:
tests/integration/test_lockstep_failsafe_clock.py.)

(The NaN-state case needs a plant that sends NaN; it is tested against the
fake plant in tests/unit/test_companion_loop.py.)
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import MavlinkLink
from companion.runtime.loop import Loop
from companion.runtime.plant_process import PlantOptions, PlantProcess
from companion.trajectories import SquareWaves, make_trajectory
from tests.utils.fault_proxy import FaultProxy

pytestmark = pytest.mark.timeout(120)


def _when_steps(loop: Loop, n: int, action, timeout: float = 30.0) -> threading.Thread:
    """Run ``action()`` in a thread once ``loop`` has made ``n`` steps."""

    def body():
        t_end = time.monotonic() + timeout
        while loop.steps < n and time.monotonic() < t_end:
            time.sleep(0.002)
        action()

    th = threading.Thread(target=body, daemon=True)
    th.start()
    return th


def test_link_drop_of_one_second_real_time_enter_and_leave():
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=5.0,
        lockstep=False,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    with PlantProcess(PlantOptions(vehicle="quadrotor", lockstep=False)) as plant:
        with FaultProxy(upstream=("127.0.0.1", plant.port), max_duration_s=30.0) as proxy:
            host, port = proxy.address
            link = MavlinkLink(LinkConfig(connection=f"udpout:{host}:{port}"))
            link.open()
            loop = Loop(cfg, link, law, SquareWaves(roll_amplitude=0.02, pitch_amplitude=0.04))
            th = _when_steps(loop, 300, lambda: proxy.cut(1.0))
            try:
                res = loop.run()
            finally:
                th.join(5)
                link.close()
    enters = [e for e in res.events if e.kind == "failsafe_enter"]
    leaves = [e for e in res.events if e.kind == "failsafe_leave"]
    cut = [e for e in enters if e.reason == "no state for 100 ms"]
    assert cut, [(e.kind, e.reason) for e in res.events]
    after = [e for e in leaves if e.time > cut[0].time]
    assert (
        after and 0.7 < after[0].time - cut[0].time < 1.5
    )  # left when state came back, not before
    assert not loop.failsafe.active  # the run ended under control
    fs = res.log.extra["failsafe"]
    assert not fs[-50:].any()
    # after the drop the trainer was brought back onto the reference
    ip = res.log.channels.index("pitch")
    tail = res.log.t > res.log.t[-1] - 0.5
    assert np.max(np.abs(res.log.output[tail, ip] - res.log.nominal[tail, ip])) < 0.05


def _lockstep_failsafe_flight(clock_scale: float):
    """A lockstep tri-rotor flight in and out of failsafe (tilt limit 0.8 mrad, 50 ms
    hover hold), with the companion's clock running ``clock_scale`` times real time."""
    cfg = LoopConfig(
        vehicle="trirotor",
        duration_s=3.0,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=1e3, max_tilt_rad=0.0008, hover_hold_s=0.05),
    )
    law, _ = build_law("trirotor", "ffb", cfg.dt)
    opts = PlantOptions(vehicle="trirotor", lockstep=True, uncertainty="paper")
    with PlantProcess(opts, in_process=True) as plant:
        link = MavlinkLink(LinkConfig(connection=plant.connection))
        link.open()
        loop = Loop(
            cfg,
            link,
            law,
            make_trajectory("helix", "trirotor"),
            clock=lambda: time.monotonic() * clock_scale,
        )
        try:
            res = loop.run()
        finally:
            link.close()
    return res


def test_lockstep_safe_output_follows_plant_time_not_the_machine():
    """In lockstep the safe output's hover hold and descent fall on the same frames
    whatever the machine's speed: the flight is a function of its options alone."""
    slow, fast = _lockstep_failsafe_flight(0.01), _lockstep_failsafe_flight(100.0)
    in_failsafe = slow.log.extra["failsafe"]
    assert in_failsafe.sum() > 50 and slow.summary["failsafe_events"] >= 1
    hover = slow.log.actuators[in_failsafe][:, 0].max()
    assert (slow.log.actuators[in_failsafe][:, 0] < hover).any()  # it reached the descent
    np.testing.assert_array_equal(slow.log.actuators, fast.log.actuators)
    np.testing.assert_array_equal(slow.log.output, fast.log.output)
