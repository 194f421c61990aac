"""The layout of the run summary's counters, shared by its Python and compiled parts.

:class:`companion.runtime.summary.RunStatistics` keeps its counters in one
``int64`` array that :func:`companion.runtime.summary_kernel.accumulate` updates
in place; these are the indices into it. A module of its own so the summary can
read them without importing numba, and the kernel without importing the summary.
"""

#: Every sample, outside failsafe, outside failsafe at or after the settling time.
STEPS, OK_SAMPLES, SETTLED_SAMPLES = 0, 1, 2
