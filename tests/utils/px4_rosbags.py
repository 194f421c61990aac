"""rosbags (an independent CDR implementation) with the bundled PX4 messages registered."""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from px4_msgs import BUNDLED
from px4_msgs.definitions import bundled_text


@cache
def px4_typestore():
    """A rosbags type store holding ``px4_msgs/msg/<Name>`` for every bundled message."""
    ts = get_typestore(Stores.EMPTY)
    types = {}
    for name in BUNDLED:
        types.update(get_types_from_msg(bundled_text(name), f"px4_msgs/msg/{name}"))
    ts.register(types)
    return ts
