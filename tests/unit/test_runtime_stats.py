"""Streaming statistics: the quantile estimator's stated accuracy, overshoot windows, sums."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.runtime.stats import LogHistogram, StepOvershoot
from companion.runtime.summary_kernel import kahan_add, max_abs_into


@pytest.mark.parametrize(
    "samples",
    [
        np.random.default_rng(1).lognormal(4.0, 0.6, 20_000),  # step costs around 55 us
        np.random.default_rng(2).uniform(50.0, 5000.0, 3_001),
        np.concatenate([np.full(500, 80.0), np.full(7, 40_000.0)]),  # a rare long tail
        np.array([123.0]),
    ],
)
def test_quantiles_are_within_the_stated_relative_accuracy_of_numpy_percentile(samples):
    h = LogHistogram(relative_accuracy=0.005)
    for x in samples:
        h.add(float(x))
    for q in (0.0, 0.01, 0.25, 0.5, 0.9, 0.99, 0.999, 1.0):
        exact = np.percentile(samples, 100 * q)
        assert abs(h.quantile(q) - exact) <= 0.005 * exact, q
    assert h.count == len(samples)


def test_histogram_memory_is_fixed_and_windows_subtract():
    h = LogHistogram()
    size = h.counts.nbytes
    for x in np.linspace(1.0, 1e6, 50_000):
        h.add(float(x))
    assert h.counts.nbytes == size < 20_000
    before = h.copy()
    late = np.full(1000, 250.0)
    for x in late:
        h.add(float(x))
    window = h.since(before)
    assert window.count == 1000
    assert window.quantile(0.5) == pytest.approx(250.0, rel=0.005)
    assert window.quantile(0.99) == pytest.approx(250.0, rel=0.005)


def test_histogram_refuses_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        LogHistogram().add(float("nan"))
    with pytest.raises(ValueError, match="relative_accuracy"):
        LogHistogram(relative_accuracy=0.0)
    assert LogHistogram().quantile(0.5) is None


def test_kahan_sum_of_a_million_small_terms_is_exact_to_rounding():
    total, comp = np.zeros(2), np.zeros(2)
    x = np.array([0.1, 1e-8])
    for _ in range(1_000_000):
        kahan_add(total, comp, x)
    np.testing.assert_allclose(total, [1e5, 1e-2], rtol=1e-14)


@dataclass
class _Step:
    t: float
    channel: int
    before: float
    after: float


def test_overshoot_follows_each_step_window_and_holds_only_pending_steps():
    fetched: list[float] = []

    def steps(horizon: float) -> list[_Step]:  # a square wave on channel 0 every 1 s, size 2
        fetched.append(horizon)
        n = int(math.floor(horizon))
        return [_Step(float(k), 0, (-1.0) ** k, -((-1.0) ** k)) for k in range(1, n + 1)]

    ov = StepOvershoot(steps, 0)
    for k in range(0, 500):  # 5 s of samples at 100 Hz
        t = k / 100
        level = -((-1.0) ** math.floor(t)) if t >= 1 else 1.0
        bump = 0.1 if (k % 100) == 10 and t >= 3 else 0.0  # 5 % of the 2.0 step, after t = 3 s
        ov.add(t, level + math.copysign(bump, level))
    assert ov.result(5.0) == pytest.approx(5.0)
    assert len(ov._pending) <= 60  # the block ahead, not the whole run
    assert StepOvershoot(lambda h: [], 0).result(5.0) is None


def test_max_abs_into_is_numpy_maximum_of_abs_nan_included() -> None:
    rng = np.random.default_rng(7)
    special = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1e-300, -1e300]
    acc_np = np.zeros(6)
    acc = np.zeros(6)
    for _ in range(400):
        x = rng.normal(0.0, 3.0, 6)
        if rng.random() < 0.2:
            x[rng.integers(6)] = special[rng.integers(len(special))]
        acc_np = np.maximum(acc_np, np.abs(x))
        max_abs_into(acc, x)
        assert acc.tobytes() == acc_np.tobytes()


def test_kahan_sum_is_the_vector_recurrence_bit_for_bit() -> None:
    rng = np.random.default_rng(8)
    s_total, s_comp = np.zeros(3), np.zeros(3)
    total, comp = np.zeros(3), np.zeros(3)
    for _ in range(2000):
        x = rng.normal(0.0, 1.0, 3) * 10.0 ** rng.integers(-8, 8)
        y = x - comp  # the compensated sum written with numpy vectors
        t = total + y
        comp = (t - total) - y
        total = t
        kahan_add(s_total, s_comp, x)
    assert s_total.tobytes() == total.tobytes() and s_comp.tobytes() == comp.tobytes()


@pytest.mark.parametrize("seed", range(5))
def test_samples_skipped_while_quiet_change_no_overshoot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    times = np.sort(rng.uniform(0.5, 150.0, 12)).tolist()  # sparse steps, some beyond the horizon
    table = [_Step(t, 0, 0.0, float(rng.choice([-1.0, 1.0]))) for t in times]

    def steps(horizon: float) -> list[_Step]:
        return [s for s in table if s.t <= horizon]

    every, skipping = StepOvershoot(steps, 0), StepOvershoot(steps, 0)
    skipped = 0
    sample_times = [*np.arange(0.0, 200.0, 0.05).tolist(), *times]  # samples at the steps too
    at_step = {s.t: s.after for s in table}
    for t in sorted(sample_times):
        # the largest overshoot of each window is the sample at its step: skipping it would show
        y = 3.0 * at_step[t] if t in at_step else float(rng.normal(0.0, 0.5))
        every.add(t, y)
        if t > skipping.quiet_until:
            skipping.add(t, y)
        else:
            skipped += 1
        assert skipping.result(t) == every.result(t), t  # the window in force included
    assert skipped > 0 or times[0] < 0.05


def test_a_channel_without_steps_is_quiet_after_its_first_sample() -> None:
    ov = StepOvershoot(lambda h: [], 0)
    ov.add(0.0, 1.0)
    assert ov.quiet_until >= 60.0  # the horizon fetched a block ahead


def test_run_statistics_are_the_numpy_recurrences_bit_for_bit() -> None:
    """The compiled per-sample update against the recurrences written with numpy vectors:
    failsafe samples (peaks and count only), the settling time's boundary, a NaN output."""
    from companion.runlog import Sample
    from companion.runtime.summary import RunStatistics

    rng = np.random.default_rng(12)
    p, m, settle = 3, 4, 0.5
    stats = RunStatistics(["a", "b", "c"], np.ones((m, 2)), lambda horizon: [], settle_s=settle)
    peak, max_err, match = np.zeros(m), np.zeros(p), np.zeros(p)
    total, comp = np.zeros(p), np.zeros(p)
    ok = settled = 0
    for k in range(600):
        t = k * 0.002
        r, y, yn = rng.normal(0, 2, p), rng.normal(0, 2, p), rng.normal(0, 2, p)
        cmd = rng.normal(0, 500, m)
        if k == 333:
            y[1] = np.nan
        failsafe = bool(rng.random() < 0.1)
        stats.add(Sample(t, r, y, yn, cmd, np.zeros(m, bool), np.zeros(m), failsafe, 10.0, 20.0))
        peak = np.maximum(peak, np.abs(cmd))
        if failsafe:
            continue
        ok += 1
        e = r - y
        max_err = np.maximum(max_err, np.abs(e))
        yk = e * e - comp
        tk = total + yk
        comp = (tk - total) - yk
        total = tk
        if t >= settle:
            settled += 1
            match = np.maximum(match, np.abs(y - yn))
    assert stats.steps == 600 and stats.actuator_peak.tobytes() == peak.tobytes()
    for j, name in enumerate("abc"):
        figures = stats.channel(name, 1.2)
        assert figures["max_error"] == max_err[j] or (math.isnan(max_err[j]) and j == 1)
        assert np.float64(figures["rms_error"]).tobytes() == np.sqrt(total[j] / ok).tobytes()
        assert np.float64(figures["model_match_max"]).tobytes() == match[j].tobytes()
    assert math.isnan(stats.channel("b", 1.2)["max_error"])  # a NaN output is never hidden
    assert 0 < settled < ok < 600


def test_run_statistics_refuse_a_sample_of_the_wrong_size() -> None:
    from companion.runlog import Sample
    from companion.runtime.summary import RunStatistics

    stats = RunStatistics(["a", "b"], np.ones((3, 2)), lambda horizon: [])
    z2, z3 = np.zeros(2), np.zeros(3)
    stats.add(Sample(0.0, z2, z2, z2, z3, np.zeros(3, bool), z3, False, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"2 channels and 3 actuators: r 3"):
        stats.add(Sample(0.1, z3, z2, z2, z3, np.zeros(3, bool), z3, False, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"command 2"):
        stats.add(Sample(0.1, z2, z2, z2, z2, np.zeros(3, bool), z3, False, 1.0, 1.0))
    assert stats.steps == 1 and stats.step_us.count == 1


def test_run_statistics_are_numpy_on_the_whole_arrays() -> None:
    """The streamed summary against numpy over the run's arrays at once (no recurrence):
    ``sqrt(mean(e^2))``, ``max|e|``, ``max|y - y_nominal|`` from the settling time,
    ``max|command|``, and the step-time percentiles within the histogram's 0.5 %."""
    from companion.runlog import Sample
    from companion.runtime.summary import RunStatistics

    rng = np.random.default_rng(21)
    n, p, m, settle = 5000, 6, 6, 2.0
    t = np.arange(n) * 0.004
    r, y, yn = rng.normal(0, 1, (n, p)), rng.normal(0, 1, (n, p)), rng.normal(0, 1, (n, p))
    cmd = rng.normal(0, 300, (n, m))
    failsafe = rng.random(n) < 0.05
    step_us = rng.lognormal(4.0, 0.5, n)
    stats = RunStatistics([f"c{j}" for j in range(p)], np.ones((m, 2)), lambda h: [], settle)
    for k in range(n):
        stats.add(
            Sample(
                t[k], r[k], y[k], yn[k], cmd[k], np.zeros(m, bool), np.zeros(m),
                bool(failsafe[k]), step_us[k], 2.0 * step_us[k],
            )
        )  # fmt: skip
    ok = ~failsafe
    e = (r - y)[ok]
    match = np.abs(y - yn)[ok & (t >= settle)]
    np.testing.assert_array_equal(stats.actuator_peak, np.max(np.abs(cmd), axis=0))
    for j in range(p):
        figures = stats.channel(f"c{j}", t[-1])
        assert figures["rms_error"] == pytest.approx(np.sqrt(np.mean(e[:, j] ** 2)), rel=1e-13)
        assert figures["max_error"] == np.max(np.abs(e[:, j]))
        assert figures["model_match_max"] == np.max(match[:, j])
    for q in (0.5, 0.99):
        exact = np.percentile(step_us, 100 * q)
        assert abs(stats.step_us.quantile(q) - exact) <= 0.005 * exact


def test_a_new_engagement_takes_the_trajectory_s_steps_from_its_own_run_time() -> None:
    """A trajectory with a step up (0 -> 1 at trajectory t = 1 s) and back down (1 -> 0 at
    t = 3 s) on channel 0. A first engagement flies from run time 0 and reaches the level
    exactly; the vehicle restarts at run time 1.5 s; a second engagement flies from run time
    2 s, so its steps come at run times 3 and 5 s, and it overshoots the step up by 10 %
    (1.1 at run time 3.2 s). Taken at the first engagement's times, that 1.1 falls in the
    window of the step down (run time 3 s on), where it is no overshoot: the figure would
    be 0."""

    def steps(horizon: float) -> list[_Step]:
        table = [_Step(1.0, 0, 0.0, 1.0), _Step(3.0, 0, 1.0, 0.0)]
        return [s for s in table if s.t <= horizon]

    def fly(engage: bool) -> float | None:
        ov = StepOvershoot(steps, 0)
        for k in range(150):  # first engagement, run time 0-1.5 s: exact
            t = k / 100
            ov.add(t, 1.0 if t >= 1.0 else 0.0)
        if engage:
            ov.engage(2.0)
        for k in range(200, 700):  # second engagement, run time 2-7 s (trajectory 0-5 s)
            t = k / 100
            level = 1.0 if 3.0 <= t < 5.0 else 0.0
            ov.add(t, 1.1 if k == 320 else level)
        return ov.result(7.0)

    assert fly(engage=True) == pytest.approx(10.0)
    assert fly(engage=False) == pytest.approx(0.0)


def test_an_engagement_keeps_an_earlier_step_s_figure_when_the_new_one_has_none_yet() -> None:
    def steps(horizon: float) -> list[_Step]:
        return [_Step(1.0, 0, 0.0, 1.0)] if horizon >= 1.0 else []

    ov = StepOvershoot(steps, 0)
    for k in range(150):
        t = k / 100
        ov.add(t, 1.2 if k == 120 else (1.0 if t >= 1.0 else 0.0))
    ov.engage(2.0)
    for k in range(200, 250):  # the second engagement's step (run time 3 s) not reached
        ov.add(k / 100, 0.0)
    assert ov.result(2.5) == pytest.approx(20.0)


def test_run_statistics_engage_restarts_the_settling_time() -> None:
    """Model match counts from ``settle_s`` of the run, and again ``settle_s`` after a new
    engagement: a mismatch right after the restart (the start-up transient) is not counted,
    one after the settling time is."""
    from companion.runlog import Sample
    from companion.runtime.summary import RunStatistics

    stats = RunStatistics(["a"], np.ones((1, 2)), lambda horizon: [], settle_s=1.0)
    zero, one = np.zeros(1), np.ones(1)

    def add(t: float, mismatch: float) -> None:
        stats.add(Sample(t, zero, zero, np.array([mismatch]), one, one, one, False, 1.0, 1.0))

    add(0.5, 9.0)  # before settling: not counted
    add(1.5, 0.1)
    stats.engage(3.0)
    add(3.5, 5.0)  # the new engagement's start-up: not counted
    add(4.5, 0.3)
    assert stats.channel("a", 5.0)["model_match_max"] == pytest.approx(0.3)
