"""The paper's published numbers (Kara-Mohamed 2017, docs/method.md section 4), one test per number.

Tolerances are stated per test. Where a number does not reproduce, the test
asserts that it does not (so a change that suddenly "reproduces" it is
noticed) and docs/reproduction.md explains the difference.
Measured values quoted in comments come from ``ffb design reproduce``.
"""

from __future__ import annotations

import math
from functools import cache

import control as ct
import numpy as np
import pytest

from companion.design import hinf_norm
from companion.reports.reproduce import reproduce_example
from companion.vehicles.paper_examples import EXAMPLES


@cache
def measured(name: str) -> dict:
    return reproduce_example(EXAMPLES[name])


def paper(name: str, loop: str, which: int) -> float:
    ex = EXAMPLES[name]
    return (ex.paper_ffb if loop == "ffb" else ex.paper_fb)[which]


# --- Ff/Fb: [T_ry, T_ru] = [0, 0] dB in shaped coordinates (||[N_s; M_s]||_inf = 1) -------------
@pytest.mark.parametrize("name", ["illustration", "trirotor", "quadrotor"])
def test_ffb_tracking_peak_is_0_db(name: str) -> None:
    assert measured(name)["ffb"]["T_ry_db"]["shaped"] == pytest.approx(
        paper(name, "ffb", 0), abs=1e-6
    )


@pytest.mark.parametrize("name", ["illustration", "trirotor"])
def test_ffb_actuator_peak_is_0_db_in_shaped_coordinates(name: str) -> None:
    assert measured(name)["ffb"]["T_ru_db"]["shaped"] == pytest.approx(
        paper(name, "ffb", 1), abs=1e-6
    )


def test_quadrotor_ffb_actuator_peak_10_db_does_not_reproduce() -> None:
    # Paper: 10 dB. Measured: 0.0000 dB shaped (bounded by 0 dB: M_s F with ||F|| = 1),
    # 73.9056 dB physical. No coordinate system gives 10 dB; see docs/reproduction.md.
    res = measured("quadrotor")["ffb"]["T_ru_db"]
    assert res["shaped"] <= 1e-6
    assert abs(res["shaped"] - 10.0) > 5 and abs(res["physical"] - 10.0) > 5


# --- Feedback only --------------------------------------------------------------------------
def test_illustration_fb_tracking_peak() -> None:
    # Paper 1.3487 dB; measured 1.3503 dB (optimal controller); tolerance 0.005 dB.
    assert measured("illustration")["fb"]["T_ry_db"]["shaped"] == pytest.approx(1.3487, abs=5e-3)


def test_illustration_fb_actuator_peak_shaped() -> None:
    # Paper 3.4231 dB, reproduced in shaped coordinates (u_s); tolerance 1e-3 dB.
    assert measured("illustration")["fb"]["T_ru_db"]["shaped"] == pytest.approx(3.4231, abs=1e-3)


def test_trirotor_fb_tracking_peak() -> None:
    # Paper 2.9441 dB; measured 2.9443 dB; tolerance 1e-3 dB.
    assert measured("trirotor")["fb"]["T_ry_db"]["physical"] == pytest.approx(2.9441, abs=1e-3)


def test_trirotor_b_max() -> None:
    # Paper 0.4365; measured 0.43646; tolerance: the paper's rounding (5e-5).
    assert measured("trirotor")["b_max"] == pytest.approx(0.4365, abs=5e-5)


def test_trirotor_fb_actuator_peak_does_not_reproduce() -> None:
    # Paper 2.5099 dB. Measured 6.2834 dB shaped (= sigma(K(inf)), attained at infinite
    # frequency) and 46.7071 dB physical. The closest standard loop map is the input
    # sensitivity (I + K Ps)^-1 at 2.5271 dB (0.017 dB away): see docs/reproduction.md.
    res = measured("trirotor")["fb"]["T_ru_db"]
    assert abs(res["shaped"] - 2.5099) > 3 and abs(res["physical"] - 2.5099) > 3
    from companion.reports.reproduce import design_example

    design, _, _ = design_example(EXAMPLES["trirotor"])
    Ps, K = design.Ps, design.K
    input_sensitivity = ct.feedback(ct.ss([], [], [], np.eye(6)), K * Ps)
    assert 20 * math.log10(hinf_norm(input_sensitivity)[0]) == pytest.approx(2.5099, abs=0.02)


def test_quadrotor_fb_tracking_peak() -> None:
    # Paper 1.0804 dB; measured 1.0924 dB; tolerance 0.015 dB.
    assert measured("quadrotor")["fb"]["T_ry_db"]["physical"] == pytest.approx(1.0804, abs=0.015)


def test_quadrotor_fb_actuator_peak_physical() -> None:
    # Paper 77.4455 dB, reproduced in physical coordinates (volts); tolerance 1e-3 dB.
    assert measured("quadrotor")["fb"]["T_ru_db"]["physical"] == pytest.approx(77.4455, abs=1e-3)


@pytest.mark.slow
def test_retuning_claim() -> None:
    """The paper: removing the Fb-only overshoot by retuning costs >= 25 % bandwidth.

    Measured: no design of the family k (s+z)^2/(s+p)^2 reaches a 0 dB tracking
    peak; the lowest found is 0.0357 dB (k = 1207, z = 0.0115, p = 10.9) with a
    -3 dB bandwidth of 9.3 rad/s, five times the Ff/Fb design's 1.75 rad/s.
    The claim as stated is therefore not supported by this family.
    """
    from companion.design.claims import search_retune

    res = search_retune()
    assert res.fb_peak_db == pytest.approx(2.9441, abs=1e-3)
    assert not res.feasible and res.loss_pct is None
    assert 0.0 < res.best_peak_db < 0.2
    assert res.best_bandwidth_rad_s > res.ffb_bandwidth_rad_s
