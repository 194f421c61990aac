"""Shared pytest configuration."""

import os

import matplotlib

matplotlib.use("Agg")
# Every test keeps its generated MAVLink dialect in the default per-user cache;
# FFB_CACHE_DIR may point elsewhere.
os.environ.setdefault("MAVLINK20", "1")
