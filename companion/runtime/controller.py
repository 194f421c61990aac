"""The control step: discretised Ff/Fb controller, saturation with anti-windup, vehicle adapters.

The designed controller (``companion.design``) is a continuous ``StateSpace``
with inputs ``[r; y]`` and output ``u`` (the trainer's rotor voltages, or the
tri-rotor's virtual inputs ``nu = y'''``). It runs here discretised at the loop
rate (:mod:`companion.design.discretise`), one state-space update per step.

Deviation coordinates: the controller sees ``r - y0`` and ``y - y0`` where
``y0`` is the output at the (re)start of the run; both plants the design is
made for (``I6/s^3`` after feedback linearisation, Eq. 32's ``1/s^2``) are
shift invariant, so the start is an equilibrium with zero controller state.

Anti-windup (observer-form back-calculation, Astrom and Rundqwist): after the
actuator commands are clamped to their limits, the *achieved* controller output
``u_sat`` is computed (trainer: the clamped voltages; tri-rotor:
``beta u_a,clamped + drift``, what the clamped setpoints really give as
``y'''``) and the controller state update becomes

    x[k+1] = A x[k] + B [r; y] + L (u_sat - u)

with ``L = kappa L_o``: ``L_o`` the steady-state gain of a discrete Kalman
predictor for the controller's own output (DARE on ``(A', C')`` with unit
weights), so that ``A - L C`` is Schur stable; ``kappa`` is
``antiwindup_gain`` (1 by default, 0 disables). While saturated the controller
thus behaves as an observer driven by what the actuators really do, and no
state integrates an error the actuators cannot remove; with no saturation the
correction is zero and the designed controller runs unchanged.

Delay-matched nominal output (``loop_delay_steps`` ``d`` > 0, Ff/Fb only; off by
default). The controller's ``[r; y]`` form is the Ff/Fb split
``u = U_ff r + U_fb (y_nom - y)`` with ``y_nom = N r`` its nominal output
(:meth:`companion.design.ffb.FfFbController.split_physical_matrices`); its ``r``
input carries ``U_ff + U_fb N``. Fed the measured output

    y_fed[k] = y[k] + (y_nom[k] - y_nom[k - d])

the same controller gives ``u = U_ff r + U_fb (y_nom[k - d] - y)``: the feedforward
undelayed, the feedback comparing the measurement with the nominal output of ``d``
steps before (a loop whose measurement answers the command of ``d`` steps ago shows
no error while it follows the nominal response). Exact for the discretised models
too (Tustin maps series and parallel connections to the same connections of the
discretised parts). A fractional ``d`` interpolates linearly between the two stored
nominal outputs around it (:func:`companion.vehicles.controller_kernel.delay_matched_output`).
Then the nominal model is stepped before the command (on the state-to-actuator
path, one small update more); with ``d = 0`` nothing of this runs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from companion.design._matrices import Matrices
from companion.design.discretise import DiscreteStateSpace
from companion.runtime.config import check_loop_delay
from companion.vehicles.design_file import SavedDesign
from companion.vehicles.law_template import ControlLaw, StepResult
from companion.vehicles.laws import QuadrotorLaw, TriRotorLaw, make_law
from companion.vehicles.profile import VehicleProfile, load_profile

if TYPE_CHECKING:
    import control as ct

__all__ = [
    "FfFbCore",
    "QuadrotorLaw",
    "StepResult",
    "TriRotorLaw",
    "antiwindup_gain_matrix",
    "build_law",
]

_log = logging.getLogger(__name__)
K = TypeVar("K")
V = TypeVar("V")


def _remembered(cache: dict[K, V], key: K, compute: Callable[[], V], limit: int) -> V:
    """``cache[key]``, computed on first use; past ``limit`` entries the oldest is dropped."""
    if key not in cache:
        value = compute()
        if len(cache) >= limit:
            cache.pop(next(iter(cache)))
        cache[key] = value
    return cache[key]


#: The observer gains ``L_o`` computed in this process, by the bytes of ``(A, C)``: a
#: campaign worker builds the same controller for hundreds of runs (the DARE is about
#: half of a tri-rotor law's build time). Bounded: the oldest is dropped past 16.
_OBSERVER_GAINS: dict[bytes, np.ndarray] = {}


def antiwindup_gain_matrix(ctrl: DiscreteStateSpace, kappa: float) -> np.ndarray | None:
    """``L = kappa L_o`` with ``A - L C`` Schur stable (see the module docstring).

    ``L_o`` is computed once per ``(A, C)`` in a process and reused.

    Raises:
        ValueError: if ``A - L C`` is not stable for this ``kappa``.
    """
    A, C = ctrl.A, ctrl.C
    n = A.shape[0]
    if n == 0 or kappa == 0:
        return None
    key = A.tobytes() + C.tobytes() + bytes(str(A.shape + C.shape), "ascii")
    L = kappa * _remembered(_OBSERVER_GAINS, key, lambda: _observer_gain(A, C), 16)
    rho = float(np.max(np.abs(np.linalg.eigvals(A - L @ C))))
    if rho >= 1.0:
        raise ValueError(
            f"anti-windup gain {kappa} leaves A - L C unstable (spectral radius {rho:.4f})"
        )
    return L


def _observer_gain(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``L_o = A P C^T (C P C^T + I)^-1`` of the DARE's stabilising ``P`` (unit weights)."""
    from scipy.linalg import solve_discrete_are

    n, m = A.shape[0], C.shape[0]
    P = solve_discrete_are(A.T, C.T, np.eye(n), np.eye(m))
    return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + np.eye(m))


@dataclass
class FfFbCore:
    """The discrete controller and nominal model, with deviation coordinates and anti-windup."""

    controller: DiscreteStateSpace
    nominal_model: DiscreteStateSpace
    antiwindup_gain: float = 1.0
    offset: np.ndarray = field(default=None)  # type: ignore[arg-type]
    #: The loop delay the feedback's nominal output is matched to, in loop steps (``>= 0``,
    #: fractional allowed; 0: the designed wiring, see the module docstring).
    loop_delay_steps: float = 0.0

    def __post_init__(self) -> None:
        p = self.nominal_model.noutputs
        if self.controller.ninputs != 2 * p:
            raise ValueError(
                f"controller has {self.controller.ninputs} inputs, expected [r; y] = {2 * p} for {p} outputs"
            )
        d = float(self.loop_delay_steps)
        if not (d >= 0 and math.isfinite(d)):
            raise ValueError(f"loop delay must be a finite number of steps >= 0, got {d}")
        self._delay_n, self._delay_f = int(math.floor(d)), d - math.floor(d)
        self._history = np.zeros((self._delay_n + 2, p))
        self._step = 0
        self._y_nom = np.zeros(p)
        self._y_fed = np.zeros(p)
        self.L = antiwindup_gain_matrix(self.controller, self.antiwindup_gain)
        if self.offset is None:
            self.offset = np.zeros(p)
        self._e = np.zeros(2 * p)
        self._rd = self._e[:p]  # the reference's deviation, a view: the nominal model's input
        self._last: StepResult | None = None
        # the compiled updates (numba, imported here: not on the design CLI's path); the
        # correction's gain with no columns when anti-windup is off
        from companion.vehicles import controller_kernel

        self._kernel = controller_kernel
        n = self.controller.A.shape[0]
        use_l = self.L is not None and self.antiwindup_gain > 0
        self._L_kernel = np.ascontiguousarray(self.L) if use_l else np.zeros((n, 0))
        self._pack()
        self._warm_up()

    def _pack(self) -> None:
        """Build :attr:`kernel_state`, the controller's and the nominal model's matrices, states
        and work arrays packed in one float64 array with an index
        (:func:`companion.vehicles.controller_kernel.pack_core`: a compiled call takes two
        arrays, not twenty), again after a reset (the deviation origin is a new array then).
        The states and work arrays are views of the packed values from then on (the
        controller's and the nominal model's ``x`` too), so what the kernels write is what
        this object reads."""
        c, nm, k = self.controller, self.nominal_model, self._kernel
        values, index = k.pack_core(
            (
                c.C, c.D, c.x, self.offset, self._e, self._y_nom, self._y_fed, self._history,
                c.A, c.B, self._L_kernel, nm.A, nm.B, nm.C, nm.D, nm.x,
            ),
            self._delay_n, self._delay_f, self.delayed,
        )  # fmt: skip
        self.kernel_state = (values, index)
        parts = k.core_parts(self.kernel_state)  # views of values
        c.x, self.offset, self._e, self._rd = parts[2], parts[3], parts[4], parts[5]
        self._y_nom, self._y_fed, self._history, nm.x = parts[6], parts[7], parts[8], parts[19]

    def scratch_kernel_state(self) -> tuple:
        """A copy of :attr:`kernel_state` (its values copied): a warm-up step on it leaves
        the core as it was."""
        values, index = self.kernel_state
        return values.copy(), index

    def _warm_up(self) -> None:
        """Run the compiled updates once on scratch states: numba compiles them (or loads
        them from its cache) now, when the law is built, not in the first control step."""
        c, k, p = self.controller, self._kernel, self.p
        scratch = self.scratch_kernel_state()
        u = np.zeros(c.C.shape[0])
        k.core_output(scratch, np.zeros(p), np.zeros(p), 0, u)
        parts = k.core_parts(scratch)
        k.controller_advance(c.A, c.B, parts[2], parts[4], self._L_kernel, u, u)
        k.nominal_output(scratch, np.zeros(p))

    @property
    def p(self) -> int:
        return self.nominal_model.noutputs

    @property
    def delayed(self) -> bool:
        """Whether the feedback's nominal output is delay-matched (``loop_delay_steps > 0``)."""
        return self.loop_delay_steps > 0

    def _settle(self) -> None:
        """Advance the nominal model for the last step if its result was never read."""
        if self._last is not None:
            self._last.settle()
            self._last = None

    def reset(self, y0: np.ndarray) -> None:
        """Restart from rest at output ``y0``: states zeroed, deviation origin ``y0``."""
        self._settle()
        self.controller.reset()
        self.nominal_model.reset()
        self.offset = np.array(y0, dtype=float)
        self._history[:] = 0.0
        self._step = 0
        self._pack()

    def compute(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Controller output ``u`` for reference ``r`` and measured ``y``
        (:func:`~companion.vehicles.controller_kernel.core_output`)."""
        self._settle()
        u = np.empty(self.controller.C.shape[0])
        self._kernel.core_output(self.kernel_state, r, y, self._step, u)
        self.advance_step()
        return u

    def advance_step(self) -> None:
        """Count one step of the delay-matched nominal output's ring (after its output)."""
        if self.delayed:
            self._step += 1

    @property
    def step_count(self) -> int:
        """Steps since the last reset that stepped the delay-matched ring (0 when not delayed)."""
        return self._step

    def nominal(self) -> np.ndarray:
        """Advance the nominal model on this step's reference; its output (physical units).

        A law passes this method to :class:`StepResult`, which calls it on first read
        (after the command is sent: off the state-to-actuator path).
        """
        y = np.empty(self.p)
        self._kernel.nominal_output(self.kernel_state, y)
        return y

    def result(
        self,
        command: np.ndarray,
        normalised: np.ndarray,
        saturated: np.ndarray,
        output: np.ndarray,
        virtual: np.ndarray,
    ) -> StepResult:
        """This step's :class:`StepResult`, its nominal response evaluated on first read
        (delay-matched: already evaluated in :meth:`compute`)."""
        if self.delayed:
            return StepResult(command, normalised, saturated, output, virtual, self.nominal())
        self._last = StepResult(command, normalised, saturated, output, virtual, self.nominal)
        return self._last

    def commit(self, u: np.ndarray, u_achieved: np.ndarray) -> None:
        """Advance the controller state with the back-calculation correction."""
        c = self.controller
        self._kernel.controller_advance(c.A, c.B, c.x, self._e, self._L_kernel, u, u_achieved)


#: Designs synthesised in this process, by (vehicle file hash, mode): the same vehicle file
#: gives the same design, and a campaign worker flies it for hundreds of runs.
_SYNTHESISED: dict[tuple[str, str], tuple[Matrices, Matrices, dict[str, float]]] = {}


def _synthesise(profile: VehicleProfile, mode: str) -> tuple[Matrices, Matrices, dict[str, float]]:
    """Loop-shaping synthesis with the paper's weights: (controller, nominal response, figures)."""
    from companion.design import ffb_controller, loopshape

    W1, W2 = profile.paper_weights_matrices()  # plain matrices: no python-control import
    ls = loopshape(profile.design_plant_matrices(), W1, W2)
    ctrl = ffb_controller(ls, mode="ffb" if mode == "ffb" else "fb")
    figures = {k: float(getattr(ls, k)) for k in ("gamma", "gamma_min", "b_max")}
    return ctrl.controller_physical_matrices(), ctrl.nominal_response_matrices(), figures


def continuous_design(
    profile: VehicleProfile, mode: str, design: SavedDesign | None = None
) -> tuple[ct.StateSpace | Matrices, ct.StateSpace | Matrices, dict[str, float], str]:
    """The continuous-time controller and nominal response the companion flies for ``profile``.

    Without ``design`` the controller is synthesised with the paper's weights of the
    vehicle's family; with a saved design its controller is used as saved, after
    checking it was made for this vehicle file. A synthesised design is kept for the
    process's later calls with the same vehicle file and mode (as plain matrices: the
    synthesis imports no python-control; a saved design gives ``StateSpace``). Returns ``(controller [r; y] -> u,
    nominal response r -> y, figures (gamma, gamma_min, b_max), where it came from)``.

    Raises:
        ValueError: a saved design made for another vehicle file.
    """
    if design is None:
        key = (profile.vehicle.sha256, mode)
        C, N, figures = _remembered(_SYNTHESISED, key, lambda: _synthesise(profile, mode), 8)
        return C, N, dict(figures), "synthesised at start-up (the paper's weights)"
    design.check_vehicle(profile.vehicle)
    return (
        design.controller(mode),
        design.nominal(mode),
        dict(design.figures),
        f"loaded from {design.source}",
    )


def build_law(
    vehicle: str | VehicleProfile,
    mode: str,
    dt: float,
    prewarp_rad_s: float | None = None,
    antiwindup_gain: float = 1.0,
    actuator_source: str = "measured",
    design: SavedDesign | None = None,
    loop_delay_s: float = 0.0,
) -> tuple[ControlLaw, dict]:
    """Design (``companion.design``) or load, discretise and wrap the controller for ``vehicle``.

    ``vehicle`` is a :class:`VehicleProfile` or a bundled vehicle's name. Without
    ``design`` the controller is synthesised now with the paper's weights of the
    vehicle's family; with a saved design (``ffb design synthesize --out``) its
    controller is used as saved, after checking it was made for this vehicle file.
    ``loop_delay_s`` (s, ``>= 0``; Ff/Fb only) matches the feedback's nominal output to the
    loop's delay (:class:`FfFbCore`, ``loop_delay_steps = loop_delay_s / dt``); 0 flies the
    designed wiring.

    Returns ``(law, summary)`` where ``summary`` is the design summary served on
    telemetry (gammas, margin, loop rate, mode).

    Raises:
        ValueError: a saved design made for another vehicle file; a loop delay that is
            negative, not finite, or given for feedback only (which has no nominal output).
    """
    from companion.design.discretise import discretise, discretise_controller

    check_loop_delay(loop_delay_s, mode)

    profile = vehicle if isinstance(vehicle, VehicleProfile) else load_profile(vehicle)
    C_c, N_c, figures, source = continuous_design(profile, mode, design)
    wp = prewarp_rad_s or 0.0
    C = discretise_controller(C_c, dt, wp)
    N = discretise(N_c, dt, wp)
    core = FfFbCore(C, N, antiwindup_gain, loop_delay_steps=loop_delay_s / dt)
    law = make_law(profile, core, dt, actuator_source=actuator_source)
    summary = {
        "vehicle": profile.family,
        "vehicle_name": profile.name,
        "vehicle_sha256": profile.vehicle.sha256,
        "design_source": source,
        "mode": mode,
        "rate_hz": 1.0 / dt,
        "discretisation": "hold-compensated tustin" + (f", prewarp {wp:.2f} rad/s" if wp else ""),
        "controller_states": int(C.A.shape[0]),
        "antiwindup": f"back-calculation, gain {antiwindup_gain}",
    }
    if loop_delay_s > 0:
        summary["loop_delay_matched_s"] = loop_delay_s
    summary.update(figures)
    return law, summary
