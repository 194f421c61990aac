"""Vehicle files: one TOML file per vehicle, read by both the companion and the plant.

The schema (:mod:`vehicle_defs.schema`) and the loader (:mod:`vehicle_defs.loader`)
are the one definition of what a vehicle is; the paper's two vehicles ship as
bundled files (``trirotor``, ``quadrotor``). This package imports neither
``companion`` nor ``sitl_plant``.
"""

from vehicle_defs.loader import (
    VehicleFile,
    VehicleFileError,
    bundled,
    bundled_names,
    bundled_text,
    hover_speed,
    load,
    parse,
    resolve,
)
from vehicle_defs.outputs import ACTUATOR_NAMES, Output, OutputMapError, default_outputs
from vehicle_defs.schema import FAMILIES

__all__ = [
    "ACTUATOR_NAMES",
    "FAMILIES",
    "Output",
    "OutputMapError",
    "default_outputs",
    "VehicleFile",
    "VehicleFileError",
    "bundled",
    "bundled_names",
    "bundled_text",
    "hover_speed",
    "load",
    "parse",
    "resolve",
]
