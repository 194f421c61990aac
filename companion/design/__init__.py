"""Design core (pure math, no I/O): coprime factors, loop shaping, Ff/Fb, norms.

Currency: python-control ``StateSpace`` in and out; numerical kernels numpy/scipy.
"""

from companion.design.loopshaping import LoopShapingDesign, loopshape
from companion.design.ncf import ncf
from companion.design.norms import hinf_norm

__all__ = ["LoopShapingDesign", "hinf_norm", "loopshape", "ncf"]
