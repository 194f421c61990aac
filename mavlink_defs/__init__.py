"""The project's MAVLink contract: the ``ffb`` dialect and the wire frames.

This package is the only thing the SITL plant and the companion share. It holds

* ``ffb.xml``: the dialect (pymavlink's ``common.xml`` plus the project's
  messages, ids 47000-47009);
* :func:`load_dialect`: the Python module generated from that XML by
  pymavlink's ``mavgen`` (generated on first use into a cache keyed by the
  XML's hash, never committed);
* :mod:`mavlink_defs.frames`: the conversion between MAVLink's NED/FRD frames
  and the paper's z-up frames.
"""

from mavlink_defs.dialect import DIALECT_NAME, XML_PATH, connect, load_dialect

__all__ = ["DIALECT_NAME", "XML_PATH", "connect", "load_dialect"]
