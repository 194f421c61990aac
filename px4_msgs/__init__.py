"""PX4's message contract for the companion's Zenoh route.

* ``msg/``: PX4's ``.msg`` definitions of the eight messages the route needs
  (PX4's BSD-3 licence beside them), package data;
* :mod:`px4_msgs.definitions`: the ``.msg`` parser;
* :mod:`px4_msgs.cdr`: one CDR (XCDR1 little-endian) codec driven by the parsed layouts;
* :mod:`px4_msgs.rihs01`: the RIHS01 type hashes rmw_zenoh puts in every key;
* :mod:`px4_msgs.keys`: rmw_zenoh keys and liveliness tokens.

Like ``mavlink_defs`` it depends on neither the companion nor the plant.
"""

from px4_msgs.cdr import CdrError, Codec, codec
from px4_msgs.definitions import BUNDLED, MessageDefinition, MessageDefinitionError, definition
from px4_msgs.rihs01 import type_hash

__all__ = [
    "BUNDLED",
    "CdrError",
    "Codec",
    "MessageDefinition",
    "MessageDefinitionError",
    "codec",
    "definition",
    "type_hash",
]
