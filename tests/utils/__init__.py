"""Test utilities shared by unit, integration and bench code (not part of the package).

* :mod:`tests.utils.fault_proxy`: a loopback UDP proxy that drops, duplicates,
  reorders, delays and cuts datagrams.
* :mod:`tests.utils.mavlink_fuzz`: hypothesis strategies for bad MAVLink input
  and :func:`~tests.utils.mavlink_fuzz.assert_receive_path_survives`.
"""
