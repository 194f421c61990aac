"""The golden-section search the H-infinity norm's and the loop margins' peak refinements share."""

from __future__ import annotations

import math

from companion.design._search import GOLDEN, golden_section_max


def test_finds_the_maximum_of_a_unimodal_function_to_the_interval_left():
    """Reference: the closed-form maximiser; after ``k`` steps the bracket is ``GOLDEN**k`` wide."""
    calls = []

    def f(x: float) -> float:
        calls.append(x)
        return -((x - 0.3) ** 2) + 2.0

    (fa, a), (fb, b) = golden_section_max(f, 0.0, 1.0, 30)
    assert len(calls) == 2 + 30
    best = max((fa, a), (fb, b))
    assert abs(best[1] - 0.3) <= GOLDEN**30  # 5.4e-7, well above f's flatness at its top
    assert best[0] == f(best[1])
    assert abs(a - b) <= GOLDEN**30


def test_a_peak_at_the_bracket_edge_is_approached_from_inside():
    (fa, a), (fb, b) = golden_section_max(lambda x: math.exp(x), -1.0, 0.0, 30)
    assert -(GOLDEN**30) <= max(a, b) < 0.0 and fb >= fa
