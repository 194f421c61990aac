"""Pure vehicle dynamics of the SITL plant: ``xdot = f(x, u, params)``, no I/O.

Each model is written once, as plain Python functions that numba compiles; the
plant flies them compiled, and the same functions run interpreted for analysis
and tests (:mod:`sitl_plant.dynamics.compiled`):

* :mod:`sitl_plant.dynamics.trirotor_kernel`: the 18-state tilt-rotor tri-rotor
  (docs/method.md section 5) with the model error on its thrust vector;
  :mod:`sitl_plant.dynamics.trirotor`: its parameters, hover trim and initial state
  (docs/CONTRACTS.md nominal parameters).
* :mod:`sitl_plant.dynamics.quadrotor_kernel`: the hinged quadrotor trainer (Quanser
  3 DOF Hover) whose linearisation at the origin is Eq. 32, with the plant's input
  pipeline; :mod:`sitl_plant.dynamics.quadrotor`: its parameters and initial state.

The kernel modules import numba; nothing imports them until a plant (or an
analysis call) needs the model. Every model integrates in the paper's frames:
earth NWU (z up), body FLU.
"""
