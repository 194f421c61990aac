"""Robustness campaigns: many lockstep closed loops over the uncertainty set, on Dask.

* :mod:`companion.campaign.spec`: the TOML spec and the per-run sample (pure);
* :mod:`companion.campaign.run`: ``run(spec, index) -> row``, one ``ffb demo --lockstep`` flight;
* :mod:`companion.campaign.dataset`: the Parquet dataset of part files (one per run);
* :mod:`companion.campaign.driver`: the Dask driver (LocalCluster or a scheduler address);
* :mod:`companion.campaign.stats` and :mod:`companion.campaign.report`: intervals, tables, figures.
"""

from companion.runtime.plant_host import PLANT_HOSTS

__all__ = ["PLANT_HOSTS"]  # how a run hosts its plant (memory, the default, or process)
