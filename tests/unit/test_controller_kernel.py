"""The compiled control step against independent forms of the same step on recorded-like runs.

References: ``scipy.signal.dlsim`` of the controller's and the nominal model's
discrete matrices (the anti-windup correction as a second input), and a numpy
form of the whole step written here on :class:`DiscreteStateSpace`'s matrices
(``C x + D e``, ``A x + B e``): deviation coordinates, back-calculation anti-windup
``x <- A x + B e + L (u_sat - u)``, clamping, the actuator estimate. In the
tri-rotor step's reference ``beta`` and ``drift`` come from the law
(:func:`companion.vehicles.trirotor.output_derivative_terms`, checked against
an independent model in test_trirotor_law_kernel.py) and are solved by
``numpy.linalg.solve``; what is checked here is the step around them. Both run
the same sequence of references and frames (noisy, saturating, with and
without measured actuator states) and must agree step by step.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from companion.design.discretise import DiscreteStateSpace
from companion.runtime.controller import FfFbCore, QuadrotorLaw, TriRotorLaw
from companion.runtime.link import StateFrame
from companion.vehicles import trirotor as tr
from companion.vehicles.profile import load_profile
from tests.utils import trirotor_reference as ref_model

DT = 1 / 250
TRI = load_profile("trirotor")
QUAD = load_profile("quadrotor")


def _random_stable(rng, n: int, m: int, q: int, radius: float = 0.98) -> DiscreteStateSpace:
    """A random discrete system with spectral radius ``radius``."""
    A = rng.standard_normal((n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return DiscreteStateSpace(
        A, rng.standard_normal((n, q)), rng.standard_normal((m, n)), rng.standard_normal((m, q)), DT
    )


class _ReferenceCore:
    """The Ff/Fb core on numpy (what :class:`FfFbCore` computes), written here: the
    controller's ``u = C x + D e``, ``x <- A x + B e + L (u_sat - u)`` and the nominal
    model's ``y = C x + D r_d``, ``x <- A x + B r_d`` on the given matrices."""

    def __init__(self, controller: DiscreteStateSpace, nominal: DiscreteStateSpace, L):
        self.c, self.n, self.L = copy.deepcopy(controller), copy.deepcopy(nominal), L
        self.offset = np.zeros(nominal.noutputs)

    def reset(self, y0):
        self.c.x = np.zeros_like(self.c.x)
        self.n.x = np.zeros_like(self.n.x)
        self.offset = np.array(y0, dtype=float)

    def compute(self, r, y):
        self.rd = r - self.offset
        self.e = np.concatenate([self.rd, y - self.offset])
        return self.c.C @ self.c.x + self.c.D @ self.e

    def commit(self, u, u_achieved):
        c, d = self.c, u_achieved - u
        c.x = c.A @ c.x + c.B @ self.e + (self.L @ d if d.any() else 0.0)

    def nominal(self):
        n = self.n
        y = n.C @ n.x + n.D @ self.rd
        n.x = n.A @ n.x + n.B @ self.rd
        return y + self.offset


def _core_pair(rng, p: int, m: int, n: int = 24, n_nominal: int = 9, gain: float = 1.0):
    ctrl = _random_stable(rng, n, m, 2 * p)
    ctrl.C *= gain
    ctrl.D *= gain
    nominal = _random_stable(rng, n_nominal, p, p)
    core = FfFbCore(copy.deepcopy(ctrl), copy.deepcopy(nominal), antiwindup_gain=0.7)
    return core, _ReferenceCore(ctrl, nominal, core.L)


def _close(a, b, tol=1e-12):
    scale = max(1.0, float(np.max(np.abs(b))))
    assert float(np.max(np.abs(np.asarray(a) - b))) <= tol * scale, (a, b)


def test_core_matches_the_numpy_state_space_updates():
    rng = np.random.default_rng(10)
    core, ref = _core_pair(rng, p=3, m=4)
    y0 = rng.standard_normal(3)
    core.reset(y0)
    ref.reset(y0)
    n_corrected = 0
    for k in range(1500):
        r = y0 + np.sin(0.01 * k) + 0.1 * rng.standard_normal(3)
        y = y0 + 0.1 * rng.standard_normal(3)
        u, u_ref = core.compute(r, y), ref.compute(r, y)
        _close(u, u_ref)
        u_sat = np.clip(u, -4.0, 4.0)  # the same achieved output for both
        n_corrected += bool((u_sat != u).any())
        core.commit(u, u_sat)
        ref.commit(u, u_sat)
        _close(core.nominal(), ref.nominal())
        _close(core.controller.x, ref.c.x)
    assert 100 < n_corrected < 1400


def test_core_is_the_state_space_simulation_of_its_matrices():
    """``scipy.signal.dlsim`` of the same discrete matrices gives the core's outputs.

    The back-calculation correction ``L (u_sat - u)`` enters as a second input of
    the simulated system (``x <- A x + [B L] [e; u_sat - u]``, ``u = C x + [D 0] [e; .]``),
    fed with the sequence the run produced; the nominal model is simulated on the
    reference's deviation ``r - y0``.
    """
    from scipy.signal import dlsim

    rng = np.random.default_rng(14)
    core, _ = _core_pair(rng, p=3, m=4)
    c, nm = copy.deepcopy(core.controller), copy.deepcopy(core.nominal_model)
    y0 = rng.standard_normal(3)
    core.reset(y0)
    steps = 800
    e, d, u_run, y_nom = np.zeros((steps, 6)), np.zeros((steps, 4)), [], []
    for k in range(steps):
        r = y0 + np.sin(0.01 * k) + 0.1 * rng.standard_normal(3)
        y = y0 + 0.1 * rng.standard_normal(3)
        e[k] = np.concatenate([r - y0, y - y0])
        u = core.compute(r, y)
        u_sat = np.clip(u, -4.0, 4.0)
        d[k] = u_sat - u
        core.commit(u, u_sat)
        u_run.append(u)
        y_nom.append(core.nominal())
    assert 50 < int(np.count_nonzero(d.any(axis=1))) < steps - 50  # saturated and not
    L = core.L
    sim = (c.A, np.hstack([c.B, L]), c.C, np.hstack([c.D, np.zeros((4, 4))]), DT)
    _, u_ref, _ = dlsim(sim, np.hstack([e, d]))
    _close(np.array(u_run), u_ref, tol=1e-10)
    _, n_ref, _ = dlsim((nm.A, nm.B, nm.C, nm.D, DT), e[:, :3])
    _close(np.array(y_nom), n_ref + y0, tol=1e-10)


def test_core_without_antiwindup_and_without_states():
    rng = np.random.default_rng(11)
    ctrl = _random_stable(rng, 5, 2, 4)
    static = DiscreteStateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2), DT)
    core = FfFbCore(copy.deepcopy(ctrl), copy.deepcopy(static), antiwindup_gain=0.0)
    ref = _ReferenceCore(ctrl, static, np.zeros((5, 2)))
    for _ in range(200):
        r, y = rng.standard_normal(2), rng.standard_normal(2)
        u = core.compute(r, y)
        _close(u, ref.compute(r, y))
        core.commit(u, np.zeros(2))  # would correct if anti-windup were on
        ref.commit(u, u)
        _close(core.nominal(), ref.nominal())
        _close(core.controller.x, ref.c.x)


def _frame(rng, hover, measured: bool) -> StateFrame:
    return StateFrame(
        0,
        rng.uniform([-0.3, -0.3, -3.0], [0.3, 0.3, 3.0]),
        0.3 * rng.standard_normal(3),
        rng.uniform(-5, 5, 3),
        rng.standard_normal(3),
        hover * rng.uniform(0.8, 1.2, 6) if measured else None,
        0.0,
    )


def _reference_tri_step(ref: _ReferenceCore, xa_est, r, f: StateFrame, params, cfg):
    """The tri-rotor step on numpy and the float-algebra law; returns its figures."""
    xa = np.asarray(f.actuators, dtype=float) if f.actuators is not None else xa_est
    x = np.concatenate(
        [ref_model.rotation(f.attitude).T @ f.velocity, f.rates, f.attitude, f.position, xa]
    )
    x[8] = r[2] + math.remainder(x[8] - r[2], 2 * math.pi)
    y = x[6:12].copy()
    nu = ref.compute(r, y)
    beta, drift, _ = tr.output_derivative_terms(x, params, cfg.motor_floor)
    u_a = np.linalg.solve(beta, nu - drift)
    cmd = np.clip(u_a, params.lower, params.upper)
    sat = cmd != u_a
    ref.commit(nu, beta @ cmd + drift if sat.any() else nu)
    return cmd, sat, y, nu, ref_model.actuator_step(x[12:18], cmd, DT)


def test_trirotor_step_matches_the_numpy_law_on_a_recorded_like_run():
    rng = np.random.default_rng(12)
    core, ref = _core_pair(rng, p=6, m=6, gain=8.0)
    law = TriRotorLaw(core, DT, TRI)
    hover = TRI.params.hover_actuators()
    start = StateFrame(0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), hover.copy(), 0.0)
    law.reset(start)
    ref.reset(law.measured_output(start))
    xa_est = hover.copy()
    n_sat = 0
    for k in range(600):
        f = _frame(rng, hover, measured=k % 3 != 0)
        r = np.array([0.0, 0.0, 2.0 * math.sin(0.02 * k), 1.0, -1.0, 0.5 * k * DT])
        res = law.step(r, f)
        cmd, sat, y, nu, xa_est = _reference_tri_step(ref, xa_est, r, f, TRI.params, law.fl)
        _close(res.virtual, nu)
        _close(res.command, cmd)
        _close(res.normalised, TRI.normalise(cmd))
        np.testing.assert_array_equal(res.saturated, sat)
        np.testing.assert_array_equal(res.output, y)
        _close(res.nominal, ref.nominal())
        _close(law.xa_estimate, xa_est)
        n_sat += bool(sat.any())
    assert law.used_estimate_steps == 200
    assert 30 < n_sat < 570


def test_trainer_step_matches_the_numpy_core():
    rng = np.random.default_rng(13)
    core, ref = _core_pair(rng, p=3, m=4)
    law = QuadrotorLaw(core, QUAD)
    start = StateFrame(0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), 0.0)
    law.reset(start)
    ref.reset(np.zeros(3))
    for k in range(500):
        att = 0.2 * rng.standard_normal(3)
        f = StateFrame(0, att, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), 0.0)
        r = np.array([0.3 * math.sin(0.01 * k), 0.0, 1.0])
        res = law.step(r, f)
        u = ref.compute(r, res.output)
        cmd = np.clip(u, QUAD.lower, QUAD.upper)
        ref.commit(u, cmd)
        _close(res.virtual, u)
        _close(res.command, cmd)
        _close(res.nominal, ref.nominal())


def test_packed_core_holds_its_matrices_and_its_states_are_views_of_it():
    """The core's kernel state is one float64 array and an index: the compiled step reads
    the matrices the core was built with from it (compared with the arrays given), and the
    states it writes are the core's own (views of the packed values), after a reset too."""
    from companion.vehicles.controller_kernel import core_parts

    rng = np.random.default_rng(21)
    ctrl, nominal = _random_stable(rng, 7, 4, 6), _random_stable(rng, 5, 3, 3)
    given = copy.deepcopy(ctrl), copy.deepcopy(nominal)
    core = FfFbCore(ctrl, nominal, antiwindup_gain=0.7, loop_delay_steps=2.25)
    for y0 in (None, rng.standard_normal(3)):
        if y0 is not None:
            core.reset(y0)
        values, index = core.kernel_state
        assert values.dtype == np.float64 and index.dtype == np.int64
        (
            C,
            D,
            x,
            offset,
            e,
            rd,
            y_nom,
            y_fed,
            history,
            n,
            f,
            delayed,
            A,
            B,
            L,
            nA,
            nB,
            nC,
            nD,
            nx,
        ) = core_parts(core.kernel_state)
        for got, want in (
            (A, given[0].A), (B, given[0].B), (C, given[0].C), (D, given[0].D),
            (nA, given[1].A), (nB, given[1].B), (nC, given[1].C), (nD, given[1].D),
        ):  # fmt: skip
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(L, core.L)
        assert (int(n), float(f), bool(delayed)) == (2, 0.25, True)
        assert history.shape == (4, 3) and e.shape == (6,) and rd.shape == (3,)
        np.testing.assert_array_equal(offset, np.zeros(3) if y0 is None else y0)
        for mine, packed in (
            (core.controller.x, x), (core.nominal_model.x, nx), (core.offset, offset),
            (core._e, e), (core._rd, rd), (core._history, history), (core._y_nom, y_nom),
            (core._y_fed, y_fed),
        ):  # fmt: skip
            assert np.shares_memory(mine, values) and np.shares_memory(packed, values)
            assert mine.shape == packed.shape
        u = core.compute(y0 if y0 is not None else np.ones(3), np.zeros(3))
        core.commit(u, u)
        assert core.controller.x.any() and np.array_equal(core.controller.x, x)


def test_linearisation_constants_pack_in_their_offsets_or_are_refused():
    from companion.vehicles import law_kernels as lk

    k = np.arange(tr.compiled_law().N_CONSTANTS, dtype=float)
    six = [np.full(6, 100.0 * (i + 1)) for i in range(5)]
    fl = lk.pack_linearisation(k, 10.0, 0.5, 1e4, *six)
    assert fl.shape == (lk.FL_SIZE,)
    np.testing.assert_array_equal(fl[: k.size], k)
    assert (fl[lk.FL_FLOOR], fl[lk.FL_TILT], fl[lk.FL_COND]) == (10.0, 0.5, 1e4)
    for at, v in zip((lk.FL_LOWER, lk.FL_UPPER, lk.FL_ACT_E, lk.FL_ACT_GAIN, lk.FL_SCALE), six):
        np.testing.assert_array_equal(fl[at : at + 6], v)
    with pytest.raises(ValueError, match="not 77"):
        lk.pack_linearisation(k, 10.0, 0.5, 1e4, *six[:4], np.ones(5))
