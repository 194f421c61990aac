"""Time-domain figures of a run (from a :class:`companion.runlog.RunLog`).

Used by ``ffb demo --plots`` (live loop) and ``ffb plot RUN.mcap`` (a recording):
:func:`plot_run` writes the paper's figures for one run and returns their paths.
"""

from companion.plotting.timeseries import plot_run

__all__ = ["plot_run"]
