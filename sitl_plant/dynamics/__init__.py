"""Pure vehicle dynamics of the SITL plant: ``xdot = f(x, u, params)``, no I/O.

* :mod:`sitl_plant.dynamics.trirotor`: the 18-state tilt-rotor tri-rotor
  (docs/method.md section 5, docs/CONTRACTS.md nominal parameters).
* :mod:`sitl_plant.dynamics.quadrotor`: the hinged quadrotor trainer (Quanser
  3 DOF Hover) whose linearisation at the origin is Eq. 32.
* :mod:`sitl_plant.dynamics.integrate`: the fixed-step RK4 shared by both.
* :mod:`sitl_plant.dynamics.trirotor_kernel`, :mod:`sitl_plant.dynamics.quadrotor_kernel`:
  the same models and RK4 compiled with numba (bit-identical), which the plant
  uses to advance all physics steps of a control period in one call
  (:mod:`sitl_plant.dynamics.compiled`: what the plant needs of them). They import
  numba; nothing here imports them until a compiled plant is built.

Every model integrates in the paper's frames: earth NWU (z up), body FLU.
The hot path works on plain Python lists of floats (small systems: faster
than numpy arrays); ``rhs(x, u, params)`` wrappers take and return numpy
arrays for analysis and tests.
"""
