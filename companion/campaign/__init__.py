"""Robustness campaigns: many lockstep closed loops over the uncertainty set, on Dask.

* :mod:`companion.campaign.spec`: the TOML spec and the per-run sample (pure);
* :mod:`companion.campaign.run`: ``run(spec, index) -> row``, one ``ffb demo --lockstep`` flight;
* :mod:`companion.campaign.dataset`: the Parquet dataset of part files (one per run);
* :mod:`companion.campaign.driver`: the Dask driver (LocalCluster or a scheduler address);
* :mod:`companion.campaign.stats` and :mod:`companion.campaign.report`: intervals, tables, figures.
"""

#: How a run hosts its plant: ``memory`` (in the worker, behind an in-memory MAVLink pipe;
#: the default) or ``process`` (a child process forked from the thread's warm launcher, over
#: UDP). Here, with no imports, so that the ``ffb campaign`` parser can offer the choices.
PLANT_HOSTS = ("memory", "process")
