"""The ArduPilot Lua script's liveness (:mod:`companion.runtime.script_watch`) and the loop's
reports of it, over a scripted link (no sockets, no firmware).

A script that stops (a Lua error, ArduPilot rebooted without it, scripting off) leaves the
companion's commands going nowhere: the watch must say so from the script's once-a-second
``ffb_upd`` reports and from ArduPilot's ``Lua:`` messages, once per loss, and say when the
script reports again.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.runtime.config import FailsafeConfig, LinkConfig, LoopConfig
from companion.runtime.controller import build_law
from companion.runtime.link import LinkCounters, StateFrame
from companion.runtime.loop import Loop
from companion.runtime.script_watch import SILENT_AFTER_S, ScriptWatch
from tests.unit.test_loop_reengagement import Ramp, ScriptedLink

LUA_ERROR = "Lua: /APM/scripts/ffb_actuators.lua:201: attempt to compare nil with number"


def test_reports_every_second_keep_it_quiet():
    watch = ScriptWatch()
    notices = []
    for k in range(30):  # 30 s of reports, checked every 0.25 s
        for q in range(4):
            notices += watch.check(k + 0.25 * q, float(k))
    assert notices == [] and watch.losses == 0 and not watch.lost


def test_silence_after_reports_is_one_loss_then_back_when_it_reports_again():
    watch = ScriptWatch()
    assert watch.check(10.0, 9.9) == []
    assert watch.check(9.9 + SILENT_AFTER_S - 0.01, 9.9) == []
    lost = watch.check(9.9 + SILENT_AFTER_S + 0.01, 9.9)
    assert [n.kind for n in lost] == ["script_silent"] and "silent for 3.5 s" in lost[0].detail
    assert watch.lost and watch.losses == 1
    assert watch.check(20.0, 9.9) == []  # said once, not every check
    back = watch.check(21.0, 20.5)
    assert [n.kind for n in back] == ["script_back"] and not watch.lost
    assert watch.losses == 1


def test_a_lua_error_naming_the_script_is_a_loss_at_once():
    watch = ScriptWatch()
    watch.check(0.0, 0.0)
    other = watch.check(0.5, 0.0, [(3, "Lua: /APM/scripts/other.lua:3: bad argument")])
    assert other == []  # another script's error is not ours
    notices = watch.check(0.6, 0.0, [(3, LUA_ERROR)])
    assert [n.kind for n in notices] == ["script_error"] and LUA_ERROR in notices[0].detail
    assert watch.lost and watch.losses == 1
    assert watch.check(5.0, 0.0) == []  # the silence that follows is the same loss


def test_never_heard_is_said_once_and_is_not_a_loss():
    watch = ScriptWatch()
    assert watch.check(100.0, None) == []
    assert watch.check(100.0 + SILENT_AFTER_S - 0.1, None) == []
    notices = watch.check(100.0 + SILENT_AFTER_S + 0.1, None)
    assert [n.kind for n in notices] == ["script_not_heard"] and "SCR_ENABLE" in notices[0].detail
    assert watch.check(200.0, None) == [] and watch.losses == 0


def test_a_non_positive_silence_is_refused():
    with pytest.raises(ValueError, match="silent_after_s must be positive"):
        ScriptWatch(silent_after_s=0.0)


class LuaRouteLink(ScriptedLink):
    """A scripted ArduPilot link on the Lua route: the script reports every second until
    ``dies_s`` (vehicle time), then ArduPilot says the script stopped; from ``back_s`` on
    (if given) it reports again. The releases sent are kept in :attr:`released`."""

    def __init__(
        self,
        script: list[tuple[int, bool]],
        now: list[float],
        dies_s: float,
        back_s: float | None = None,
    ) -> None:
        super().__init__(script)
        self.back_s = back_s
        self.released: list[int] = []
        self.cfg = LinkConfig(
            connection="udpout:127.0.0.1:9", profile="autopilot", output="ardupilot_lua"
        )
        self.counters = LinkCounters()
        self.now, self.dies_s = now, dies_s
        self.named_values: dict[str, list[tuple[float, float]]] = {}
        self.texts: list[tuple[int, str]] = []
        self.said: list[str] = []

    def poll(self, timeout: float, clock) -> list[StateFrame]:
        frames = super().poll(timeout, clock)
        t = frames[0].time_usec / 1e6
        self.now[0] = t
        reporting = t < self.dies_s or (self.back_s is not None and t >= self.back_s)
        if reporting and t % 1.0 < 1e-9:
            self.named_values["ffb_upd"] = [(t, 250.0)]
        if abs(t - self.dies_s) < 1e-9:
            self.texts.append((3, LUA_ERROR))
        return frames

    def take_vehicle_reports(self):
        texts, self.texts = self.texts, []
        return None, texts

    def statustext(self, text: str, severity: int = 4) -> None:
        self.said.append(text)

    def release_outputs(self, time_usec: int) -> None:
        self.released.append(time_usec)


def _lua_loop(link: LuaRouteLink, now: list[float]) -> Loop:
    """The trainer's Ff/Fb loop in lockstep on ``link``, its clock the link's vehicle time."""
    cfg = LoopConfig(
        vehicle="quadrotor",
        duration_s=None,
        lockstep=True,
        failsafe=FailsafeConfig(state_timeout_s=0.1),
    )
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    return Loop(cfg, link, law, Ramp(), clock=lambda: now[0])


def test_the_loop_says_when_the_script_stops_and_counts_it_in_the_summary():
    now = [0.0]
    link = LuaRouteLink([(k * 4000, True) for k in range(1000)], now, dies_s=2.0)  # 4 s
    res = _lua_loop(link, now).run()
    stopped = [t for t in link.said if "ArduPilot script stopped" in t]
    assert len(stopped) == 1 and LUA_ERROR in stopped[0]
    assert res.summary["script_losses"] == 1
    assert np.isfinite(res.summary["duration_s"])


def test_other_routes_have_no_script_watch():
    link = ScriptedLink([(k * 4000, True) for k in range(10)])
    cfg = LoopConfig(vehicle="quadrotor", duration_s=None, lockstep=True)
    law, _ = build_law("quadrotor", "ffb", cfg.dt)
    loop = Loop(cfg, link, law, Ramp())
    assert loop.script_watch is None
    assert "script_losses" not in loop.run().summary


def test_while_the_script_is_lost_the_loop_sends_the_release_and_restarts_the_law_after():
    """The script dies at 2 s (a Lua error) and reports again from 5 s: every step from the
    error to the report after 5 s sends the release, none a command; the first command
    after it comes from a law restarted from the state (once), and the summary counts the
    withheld steps."""
    now = [0.0]
    link = LuaRouteLink([(k * 4000, True) for k in range(1500)], now, dies_s=2.0, back_s=5.0)
    loop = _lua_loop(link, now)
    resets: list[int] = []
    reset = loop.law.reset

    def counted_reset(frame):
        resets.append(frame.time_usec)
        return reset(frame)

    loop.law.reset = counted_reset
    res = loop.run()
    # the loop's own stop (a safe output and the release) answers the last step again
    assert link.released[-1] == link.sent[-1][0] == link.sent[-2][0] == 1499 * 4000
    commanded = [t for t, _ in link.sent[:-1]]
    released = link.released[:-1]
    assert released, "no release sent while the script was lost"
    # from the step after the error (the loop reads the vehicle's messages after each step:
    # the error came with the 2.000 s frame) to the check that saw the 5 s report (checked
    # with each message and every 0.25 s): releases only, one per step
    assert released[0] == 2_004_000
    assert 5_000_000 <= released[-1] <= 5_000_000 + 250_000
    assert released == list(range(released[0], released[-1] + 1, 4000))
    assert not [t for t in commanded if released[0] <= t <= released[-1]]
    assert commanded[commanded.index(released[0] - 4000) + 1] == released[-1] + 4000
    assert len(commanded) + len(released) == 1500  # every step answered once
    # the law started from the first state, and restarted from the state once after
    assert resets == [0, released[-1] + 4000]
    assert res.summary["script_losses"] == 1
    assert res.summary["script_withheld_steps"] == len(released)
    said = [t for t in link.said if "ArduPilot script" in t]
    assert "sends the release, not its commands" in said[0]
    assert "the controller restarts from the state" in said[1]


def test_a_frame_sent_again_while_the_script_is_lost_gets_no_command():
    """A frame the vehicle sends twice (as a restarted lockstep peer does) is answered again
    with the last command; while the script is lost there is none to repeat."""
    now = [0.0]
    steps = [(k * 4000, True) for k in range(1000)]
    steps.insert(751, (750 * 4000, True))  # the 3 s frame again, inside the loss
    link = LuaRouteLink(steps, now, dies_s=2.0)
    _lua_loop(link, now).run()
    commanded = [t for t, _ in link.sent[:-1]]
    assert link.released[0] == 2_004_000
    assert not [t for t in commanded if t >= link.released[0]]
