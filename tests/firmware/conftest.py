"""Fixtures shared by the real-firmware tests (defined beside their helpers)."""

from px4_zenoh_helpers import gcs  # noqa: F401  (the fixture, for the modules that use it)
