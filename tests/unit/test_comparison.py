"""The --compare table and JSON document (formatting of given summaries)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.runlog import RunLog, Sample
from companion.runtime.comparison import comparison_document, format_comparison, tracking_after
from companion.runtime.summary import RunStatistics


def _summary(mode: str, rms: float) -> dict:
    ch = {"overshoot_pct": None, "rms_error": rms, "max_error": 2 * rms, "model_match_max": 0.01}
    return {
        "vehicle": "trirotor",
        "mode": mode,
        "duration_s": 8.0,
        "lockstep": True,
        "channels": {"x": dict(ch), "roll": dict(ch, overshoot_pct=1.5)},
        "actuators": {
            "names": ["m", "s"],
            "peak": [500.0, 0.5],
            "limit": [1000.0, 1.0],
            "saturated_steps": 3,
        },
        "failsafe_events": 0,
    }


def test_table_has_one_column_per_run_and_names_the_refused_one():
    s = {"ffb": _summary("ffb", 0.1754), "fb": _summary("fb", 0.0469)}
    text = format_comparison(s, {"ffb_preview": "square waves step"})
    head = [ln for ln in text.splitlines() if ln.startswith("channel")][0]
    assert "Ff/Fb" in head and "feedback only" in head and "preview" not in head
    rms_x = [ln for ln in text.splitlines() if ln.startswith("x") and "rms error" in ln][0]
    assert rms_x.split()[-2:] == ["0.1754", "0.0469"]
    assert not any(ln.startswith("x") and "overshoot" in ln for ln in text.splitlines())
    assert any(ln.startswith("roll") and "overshoot" in ln for ln in text.splitlines())
    assert "Ff/Fb + preview: not run: square waves step" in text
    peak = [ln for ln in text.splitlines() if "peak/limit" in ln][0]
    assert peak.split()[-1] == "0.500"  # max over actuators of peak/limit
    doc = comparison_document(s, {"ffb_preview": "why"})
    assert list(doc["runs"]) == ["ffb", "fb"] and doc["refused"] == {"ffb_preview": "why"}


def test_tracking_after_uses_only_the_late_samples_outside_failsafe():
    t = np.arange(0.0, 4.0, 0.5)
    ref = np.zeros((len(t), 1))
    out = np.where(t < 2.0, 1.0, 0.1)[:, None]
    fs = np.zeros(len(t), dtype=bool)
    fs[-1] = True
    out[-1] = 5.0  # in failsafe: excluded
    log = RunLog(
        vehicle="trirotor",
        mode="ffb",
        channels=["x"],
        t=t,
        reference=ref,
        output=out,
        nominal=out,
        actuator_names=["m"],
        actuators=np.zeros((len(t), 1)),
        actuator_limits=np.array([[0.0, 1.0]]),
        label="n",
        extra={"failsafe": fs},
    )
    a = tracking_after(log, 2.0)["x"]
    assert abs(a["rms_error"] - 0.1) < 1e-12
    assert abs(a["max_error"] - 0.1) < 1e-12


def _random_log(rng, n: int = 3000, p: int = 3, m: int = 4) -> RunLog:
    t = np.arange(n) * 0.004
    out = rng.normal(0, 1, (n, p))
    return RunLog(
        vehicle="quadrotor",
        mode="ffb",
        channels=["roll", "pitch", "yaw"][:p],
        t=t,
        reference=rng.normal(0, 1, (n, p)),
        output=out,
        nominal=out + rng.normal(0, 0.1, (n, p)),
        actuator_names=[f"V{k + 1}" for k in range(m)],
        actuators=rng.normal(0, 5, (n, m)),
        actuator_limits=np.tile([-10.0, 10.0], (m, 1)),
        extra={
            "failsafe": rng.random(n) < 0.05,
            "step_us": rng.lognormal(4.0, 0.5, n),
            "latency_us": rng.lognormal(5.0, 0.5, n),
        },
    )


def test_tracking_after_is_numpy_over_the_window_outside_failsafe():
    """Reference: ``sqrt(mean(e^2))`` and ``max|e|`` of numpy over the selected samples."""
    log = _random_log(np.random.default_rng(5))
    sel = (log.t >= 2.0) & ~log.extra["failsafe"]
    e = (log.reference - log.output)[sel]
    after = tracking_after(log, 2.0)
    assert list(after) == log.channels
    for j, name in enumerate(log.channels):
        assert after[name]["rms_error"] == pytest.approx(np.sqrt(np.mean(e[:, j] ** 2)), rel=1e-13)
        assert after[name]["max_error"] == np.max(np.abs(e[:, j]))
    assert tracking_after(log, 1e9)["roll"] == {"rms_error": None, "max_error": None}


def test_a_whole_log_replayed_gives_the_streamed_summary_figures_bit_for_bit():
    """The window's figures are the run summary's: replaying every sample of a log gives
    what :class:`RunStatistics` streamed in flight."""
    log = _random_log(np.random.default_rng(6))
    fs, m = log.extra["failsafe"], len(log.actuator_names)
    live = RunStatistics(log.channels, log.actuator_limits, lambda h: [])
    for k in range(len(log.t)):
        live.add(
            Sample(
                log.t[k], log.reference[k], log.output[k], log.nominal[k], log.actuators[k],
                np.zeros(m, bool), np.zeros(m), bool(fs[k]),
                log.extra["step_us"][k], log.extra["latency_us"][k],
            )
        )  # fmt: skip
    replayed = RunStatistics.of_log(log)
    assert replayed.steps == live.steps == len(log.t)
    for name in log.channels:
        assert replayed.channel(name, log.t[-1]) == live.channel(name, log.t[-1])
    assert replayed.actuator_peak.tobytes() == live.actuator_peak.tobytes()
    assert replayed.step_us.quantile(0.99) == live.step_us.quantile(0.99)
