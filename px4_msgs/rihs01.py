"""RIHS01 type hashes (ROS 2 interface hashing, version 1) of the PX4 messages.

rmw_zenoh puts a type's hash in every key (``.../<Type>_/RIHS01_<hex>``), and PX4's
bridge computes it from the same ``.msg`` files. The hash is the SHA-256 of the
canonical JSON of the type description (``type_description_interfaces/TypeDescription``)
without default values:

``{"type_description": {"type_name": ..., "fields": [{"name": ..., "type": {"type_id":
..., "capacity": ..., "string_capacity": ..., "nested_type_name": ...}}, ...]},
"referenced_type_descriptions": [...]}``

serialised by Python's ``json.dumps`` defaults (keys in that order, separators
``", "`` and ``": "``, ASCII). Constants and comments are not part of it: only field
names, types and array lengths. Field type ids follow
``type_description_interfaces/FieldType``: the primitive's id, plus 48 for a fixed
array ``T[n]`` (capacity ``n``).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from px4_msgs.definitions import MessageDefinition

#: ``type_description_interfaces/FieldType`` ids of the primitive types.
FIELD_TYPE_IDS = {
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
    "char": 13,
    "bool": 15,
    "byte": 16,
}
#: Added to a primitive's id for a fixed-size array of it.
ARRAY_OFFSET = 48
PREFIX = "RIHS01_"


def type_description(defn: MessageDefinition) -> dict[str, Any]:
    """The hashed form of ``defn``'s type description (no default values)."""
    fields = []
    for f in defn.fields:
        tid = FIELD_TYPE_IDS[f.type] + (ARRAY_OFFSET if f.length is not None else 0)
        fields.append(
            {
                "name": f.name,
                "type": {
                    "type_id": tid,
                    "capacity": f.length or 0,
                    "string_capacity": 0,
                    "nested_type_name": "",
                },
            }
        )
    return {
        "type_description": {"type_name": defn.type_name, "fields": fields},
        "referenced_type_descriptions": [],
    }


def type_hash(defn: MessageDefinition) -> str:
    """``RIHS01_<64 hex digits>`` of ``defn``."""
    text = json.dumps(type_description(defn))
    return PREFIX + hashlib.sha256(text.encode("ascii")).hexdigest()
