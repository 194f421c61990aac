"""The link impairment's pure logic: loss decisions, the hold, the delay FIFO, and the options."""

from __future__ import annotations

import math

import pytest

from sitl_plant.cli import build_parser, configs_from_args
from sitl_plant.link_impairment import (
    COMMAND,
    STATE,
    ImpairmentSpec,
    LinkImpairment,
    delay_steps,
    lost,
)

N = 20000


def _within_binomial(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("p", [0.01, 0.1, 0.5])
def test_loss_frequency_is_binomial_in_each_direction(p):
    for stream in (COMMAND, STATE):
        count = sum(lost(7, stream, k, p) for k in range(N))
        assert _within_binomial(count, N, p), (stream, count)


def test_directions_and_seeds_are_independent():
    p = 0.3
    both = sum(lost(3, COMMAND, k, p) and lost(3, STATE, k, p) for k in range(N))
    assert _within_binomial(both, N, p * p)  # P(both) = p^2 for independent directions
    same = sum(lost(3, STATE, k, p) == lost(4, STATE, k, p) for k in range(N))
    assert _within_binomial(same, N, p * p + (1 - p) ** 2)  # two seeds agree by chance only
    # consecutive steps are independent: P(k and k+1 lost) = p^2
    pairs = sum(lost(3, STATE, k, p) and lost(3, STATE, k + 1, p) for k in range(N))
    assert _within_binomial(pairs, N, p * p)


def test_decisions_are_a_pure_function_of_seed_direction_and_step():
    a = [lost(11, STATE, k, 0.2) for k in range(500)]
    assert a == [lost(11, STATE, k, 0.2) for k in range(500)]
    assert [lost(11, STATE, k, 0.2) for k in reversed(range(500))] == a[::-1]  # order-free
    assert not any(lost(11, STATE, k, 0.0) for k in range(500))
    assert all(lost(11, STATE, k, 1.0) for k in range(500))


def test_lost_command_holds_the_last_delivered_one_and_trim_before_any():
    imp = LinkImpairment(ImpairmentSpec(loss_command=0.5), hold=(1.0, 2.0), substeps=4)
    assert imp.period_inputs(None) == [(1.0, 2.0)] * 4  # nothing delivered yet: the trim
    assert imp.period_inputs([3.0, 4.0]) == [(3.0, 4.0)] * 4
    assert imp.period_inputs(None) == [(3.0, 4.0)] * 4  # lost: held, as an actuator holds


@pytest.mark.parametrize("d", [0, 1, 3, 4, 9])
def test_delay_fifo_shifts_every_command_by_d_physics_steps(d):
    n, trim = 4, (0.0,)
    imp = LinkImpairment(ImpairmentSpec(delay_steps=d), hold=trim, substeps=n)
    applied = []
    for k in range(12):
        applied += imp.period_inputs((float(k + 1),))
    # step j applies the command of period (j - d) // n, the trim before the first arrives
    expected = [trim if j < d else (float((j - d) // n + 1),) for j in range(12 * n)]
    assert applied == expected


def test_delay_in_frames_and_ms():
    assert delay_steps(2, 0.0, substeps=4, physics_rate_hz=1000) == 8
    assert delay_steps(0, 6.0, substeps=4, physics_rate_hz=1000) == 6
    assert delay_steps(0, 3.0, substeps=8, physics_rate_hz=2000) == 6
    with pytest.raises(ValueError, match="whole number of physics steps"):
        delay_steps(0, 2.5, substeps=4, physics_rate_hz=1000)


@pytest.mark.parametrize(
    "spec, match",
    [
        (dict(loss_command=1.5), "loss_command"),
        (dict(loss_state=-0.1), "loss_state"),
        (dict(delay_steps=-1), "delay_steps"),
        (dict(seed=-2), "seed"),
    ],
)
def test_bad_impairments_name_the_problem(spec, match):
    with pytest.raises(ValueError, match=match):
        ImpairmentSpec(**spec)


def test_ffb_sitl_options_build_the_impairment():
    def cfg(*argv):
        return configs_from_args(build_parser().parse_args(["--lockstep", *argv]))[1].impairment

    assert cfg() is None  # a perfect link: nothing in the hot path
    assert cfg("--link-loss", "0.1", "--seed", "9") == ImpairmentSpec(0.1, 0.1, 0, 9)
    assert cfg("--link-loss", "0.1,0.2", "--link-seed", "4") == ImpairmentSpec(0.1, 0.2, 0, 4)
    assert cfg("--link-delay-frames", "2").delay_steps == 8  # 4 physics steps per frame
    assert cfg("--link-delay-ms", "6").delay_steps == 6
    for bad, match in (
        (["--link-loss", "0.1,0.2,0.3"], "one or two"),
        (["--link-loss", "x"], "probabilities"),
        (["--link-loss", "2"], "probability"),
        (["--link-delay-frames", "1", "--link-delay-ms", "4"], "not both"),
        (["--link-delay-ms", "2.5"], "whole number"),
    ):
        with pytest.raises(ValueError, match=match):
            cfg(*bad)


def test_a_cut_loses_every_packet_of_its_plant_time_window_both_ways():
    def cfg(*argv):
        return configs_from_args(build_parser().parse_args(["--lockstep", *argv]))[1].impairment

    spec = cfg("--link-cut", "2,0.5")  # 250 Hz: stamps 2.000 .. 2.496 s are steps 500 .. 624
    assert (spec.cut_from, spec.cut_to) == (500, 625) and spec.enabled
    imp = LinkImpairment(spec, hold=[0.0], substeps=4)
    lost_states = [k for k in range(2000) if imp.state_lost(k)]
    lost_commands = [k for k in range(2000) if imp.command_lost(k)]
    assert lost_states == lost_commands == list(range(500, 625))
    assert imp.states_lost == imp.commands_lost == 125
    assert cfg("--link-cut", "1,0") is None  # an empty window impairs nothing
    for bad, match in ((["--link-cut", "1"], "START,LENGTH"), (["--link-cut=-1,2"], ">= 0")):
        with pytest.raises(ValueError, match=match):
            cfg(*bad)
