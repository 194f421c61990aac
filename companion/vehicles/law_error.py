"""The error a control law raises when it cannot act on a frame.

Below every law and model module, so a model (the tri-rotor's feedback
linearisation) can raise it without importing the law interface
(:mod:`companion.vehicles.law_template`, which re-exports it).
"""


class ControlLawError(ValueError):
    """The law cannot act on this frame (the loop enters failsafe; the law's state is kept)."""
