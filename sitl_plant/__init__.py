"""ffb SITL plant: the nonlinear tri-rotor and the hinged quadrotor trainer over MAVLink.

This package is "the world": it never imports :mod:`companion`; the two share only
:mod:`mavlink_defs`.
"""

__version__ = "0.1.0"
