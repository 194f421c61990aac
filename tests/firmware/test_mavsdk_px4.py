"""MAVSDK against the real PX4 SITL (SIH) on its offboard/API link, as against the emulation.

The same ground-station calls as ``tests/integration/test_mavsdk_ground_station.py``:
discover, ``set_rate_attitude_euler(50)`` with the ATTITUDE rate measured, arm (with the
time to the ACK), disarm. PX4 sends that link to 127.0.0.1:14540, where MAVSDK listens.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from tests.utils.firmware import needs_px4
from tests.utils.mavsdk_gcs import check_rate_and_arming, ground_station

pytestmark = [needs_px4, pytest.mark.timeout(120)]

RATE_HZ = 50.0


def test_mavsdk_arms_the_real_px4_and_gets_attitude_at_the_rate_it_asked():
    from tests.utils.px4_sih import Px4Sih

    with tempfile.TemporaryDirectory(prefix="px4_mavsdk_") as tmp, Px4Sih(Path(tmp)):
        with ground_station("udpin://127.0.0.1:14540") as gs:
            rate = gs.attitude_rate(RATE_HZ)
            arm = gs.arm(attempts=10)  # refused while PX4's checks run, just after boot
            disarm = gs.disarm()
    print(f"real PX4, MAVSDK: discovered {gs.discovered_s:.2f} s, {rate}, {arm}")
    check_rate_and_arming(rate, arm, disarm, RATE_HZ)
