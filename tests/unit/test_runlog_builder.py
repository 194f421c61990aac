"""The run's time series collected row by row is what numpy's assignments would store.

:class:`companion.runlog.RunLogBuilder` copies each sample into a preallocated
row in one compiled call. The reference is the same columns assembled with
numpy (``np.concatenate`` of the vectors, booleans as 1.0 / 0.0), checked bit for
bit through :meth:`RunLogBuilder.build` across a growth of the row buffer, with
non-contiguous vectors and NaN; a sample of the wrong size is refused by name.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.runlog import RunLogBuilder, Sample


def _sample(rng: np.random.Generator, k: int, p: int, m: int) -> Sample:
    wide = rng.normal(0, 3, 2 * p)
    return Sample(
        t=k * 0.004,
        r=wide[::2],  # a strided view: any layout is taken
        y=rng.normal(0, 1, p),
        y_nominal=np.full(p, np.nan) if k % 7 == 3 else rng.normal(0, 1, p),
        command=rng.normal(0, 500, m),
        saturated=rng.random(m) < 0.3,
        actuator_state=rng.normal(0, 1, m),
        failsafe=bool(k % 11 == 5),
        step_us=float(rng.uniform(10, 90)),
        latency_us=float(rng.uniform(20, 200)),
    )


def test_rows_are_the_samples_columns_bit_for_bit() -> None:
    rng = np.random.default_rng(4)
    p, m = 6, 6
    builder = RunLogBuilder(p, m, capacity=16)  # grows by doubling past 16 rows
    samples = [_sample(rng, k, p, m) for k in range(100)]
    for s in samples:
        builder.add(s)
    log = builder.build(
        vehicle="trirotor", mode="ffb", channels=list("abcdef"), actuator_names=list("uvwxyz"),
        actuator_limits=np.ones((m, 2)),
    )  # fmt: skip
    assert builder.n == 100
    assert log.t.tobytes() == np.array([s.t for s in samples]).tobytes()
    assert log.reference.tobytes() == np.array([s.r for s in samples]).tobytes()
    assert log.output.tobytes() == np.array([s.y for s in samples]).tobytes()
    assert log.nominal.tobytes() == np.array([s.y_nominal for s in samples]).tobytes()
    assert log.actuators.tobytes() == np.array([s.command for s in samples]).tobytes()
    extra = log.extra
    np.testing.assert_array_equal(extra["saturated"], [s.saturated for s in samples])
    assert (
        extra["actuator_state"].tobytes() == np.array([s.actuator_state for s in samples]).tobytes()
    )
    np.testing.assert_array_equal(extra["failsafe"], [s.failsafe for s in samples])
    assert extra["step_us"].tobytes() == np.array([s.step_us for s in samples]).tobytes()
    assert extra["latency_us"].tobytes() == np.array([s.latency_us for s in samples]).tobytes()


def test_a_sample_of_the_wrong_size_is_refused() -> None:
    rng = np.random.default_rng(5)
    builder = RunLogBuilder(3, 2)
    good = _sample(rng, 0, 3, 2)
    builder.add(good)
    with pytest.raises(ValueError, match=r"p=3 outputs and m=2 actuators: r 3, y 4"):
        builder.add(good._replace(y=np.zeros(4)))
    with pytest.raises(ValueError, match=r"command 3"):
        builder.add(good._replace(command=np.zeros(3)))
    assert builder.n == 1  # nothing written by the refused samples


_META = {
    "vehicle": "trirotor",
    "mode": "ffb",
    "channels": list("abcdef"),
    "actuator_names": list("uvwxyz"),
    "actuator_limits": np.ones((6, 2)),
}


def _figures(stats) -> str:
    """Every figure of ``stats`` as text (NaN compares equal to NaN there)."""
    return repr(
        (
            stats.steps,
            [stats.channel(c, 1.0) for c in stats.channels],
            stats.actuator_peak.tolist(),
            stats.step_us.counts.tolist(),
            stats.latency_us.counts.tolist(),
            stats.last_t,
        )
    )


def test_statistics_and_recording_in_one_call_are_the_two_calls() -> None:
    """``RunStatistics.add(s, builder)`` (one compiled call for both) leaves the figures and
    the rows of ``stats.add(s)`` then ``builder.add(s)``, bit for bit; a sample the figures
    refuse is in neither, one only the recording refuses is counted and not recorded, with
    the same errors."""
    from companion.runtime.summary import RunStatistics
    from companion.trajectories.template import Step

    rng = np.random.default_rng(9)
    p, m = 6, 6
    limits = np.column_stack([np.zeros(m), np.full(m, 800.0)])

    def steps(horizon: float) -> list[Step]:  # two steps, for the overshoot figures
        return [s for s in (Step(0.05, 0, 0.0, 1.0), Step(0.12, 3, 0.0, -0.5)) if s.t <= horizon]

    one = RunStatistics([f"c{j}" for j in range(p)], limits, steps, settle_s=0.1)
    two = RunStatistics([f"c{j}" for j in range(p)], limits, steps, settle_s=0.1)
    rec_one, rec_two = RunLogBuilder(p, m, capacity=8), RunLogBuilder(p, m, capacity=8)
    samples = [_sample(rng, k, p, m) for k in range(60)]
    short_y = samples[20]._replace(y=np.zeros(p - 1))
    short_state = samples[40]._replace(actuator_state=np.zeros(m - 2))
    errors: dict[str, list[str]] = {"one": [], "two": []}
    for s in [*samples[:30], short_y, *samples[30:], short_state]:
        try:
            one.add(s, rec_one)
        except ValueError as exc:
            errors["one"].append(str(exc))
        try:
            two.add(s)
            rec_two.add(s)
        except ValueError as exc:
            errors["two"].append(str(exc))
    assert errors["one"] == errors["two"] and len(errors["one"]) == 2
    assert "y 5" in errors["one"][0] and "actuator_state 4" in errors["one"][1]
    assert _figures(one) == _figures(two)
    assert one.steps == 61  # the recording's refusal counted, the figures' not
    a, b = rec_one.build(**_META), rec_two.build(**_META)
    assert rec_one.n == rec_two.n == 60
    for name in ("t", "reference", "output", "nominal", "actuators"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    for key in a.extra:
        assert a.extra[key].tobytes() == b.extra[key].tobytes(), key
