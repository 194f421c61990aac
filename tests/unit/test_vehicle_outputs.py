"""The output map of vehicle files (vehicle_defs.outputs)."""

import pytest

from vehicle_defs import VehicleFileError, bundled, bundled_text, default_outputs, parse

TRI_MAP = """
[[outputs]]
actuator = "motor1"
channel = 1
pwm_min_us = 1100
pwm_max_us = 1900
px4_group = "motor"
px4_index = 1
[[outputs]]
actuator = "motor2"
channel = 2
pwm_min_us = 1100
pwm_max_us = 1900
px4_group = "motor"
px4_index = 2
[[outputs]]
actuator = "motor3"
channel = 4
pwm_min_us = 1100
pwm_max_us = 1900
px4_group = "motor"
px4_index = 3
[[outputs]]
actuator = "servo1"
channel = 5
pwm_min_us = 1000
pwm_max_us = 2000
px4_group = "servo"
px4_index = 1
[[outputs]]
actuator = "servo2"
channel = 6
pwm_min_us = 2000
pwm_max_us = 1000
px4_group = "servo"
px4_index = 2
[[outputs]]
actuator = "servo3"
channel = 7
pwm_min_us = 1000
pwm_max_us = 2000
px4_group = "servo"
px4_index = 3
"""


def tri(extra: str) -> str:
    return bundled_text("trirotor") + extra


def test_defaults_are_channels_in_wire_order_with_1000_to_2000_us():
    outs = bundled("trirotor").outputs
    assert [o.channel for o in outs] == [1, 2, 3, 4, 5, 6]
    assert [(o.px4_group, o.px4_index) for o in outs] == [
        ("motor", 1),
        ("motor", 2),
        ("motor", 3),
        ("servo", 1),
        ("servo", 2),
        ("servo", 3),
    ]
    assert outs == default_outputs("trirotor")
    quad = bundled("quadrotor").outputs
    assert [(o.actuator, o.norm_min, o.norm_max) for o in quad] == [
        (f"rotor{i}", -1.0, 1.0) for i in range(1, 5)
    ]


def test_a_map_is_read_in_wire_order_and_maps_pwm_linearly_both_ways():
    v = parse(tri(TRI_MAP), "my.toml")
    assert [o.channel for o in v.outputs] == [1, 2, 4, 5, 6, 7]
    m1, s2 = v.outputs[0], v.outputs[4]
    assert m1.pwm(0.0) == 1100 and m1.pwm(1.0) == 1900 and m1.pwm(0.5) == 1500
    assert m1.pwm(-0.3) == 1100 and m1.pwm(1.7) == 1900  # clamped to [0, 1]
    assert s2.pwm(-1.0) == 2000 and s2.pwm(1.0) == 1000  # reversed output
    assert s2.normalised(1250) == pytest.approx(0.5)
    assert m1.normalised(1300) == pytest.approx(0.25) and m1.normalised(900) == 0.0
    # the map is not part of the vehicle's identity (a saved design stays valid)
    assert v.sha256 == bundled("trirotor").sha256


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("channel = 4", "channel = 1"), "channel 1 is already motor1's"),
        (('actuator = "servo3"', 'actuator = "servo2"'), "servo2: appears twice"),
        (
            (
                'px4_index = 3\n[[outputs]]\nactuator = "servo1"',
                'px4_index = 2\n[[outputs]]\nactuator = "servo1"',
            ),
            "PX4 motor 2 is already motor2's",
        ),
        (
            (
                'pwm_max_us = 1900\npx4_group = "motor"\npx4_index = 1',
                'pwm_max_us = 1100\npx4_group = "motor"\npx4_index = 1',
            ),
            "are equal (1100 us)",
        ),
        (
            ("pwm_min_us = 1100", "pwm_min_us = 11"),
            "'pwm_min_us' must be an integer PWM in 500..2500",
        ),
        (('px4_group = "motor"', 'px4_group = "esc"'), "'px4_group' must be 'motor' or 'servo'"),
        (("px4_index = 1", "px4_index = 13"), "'px4_index' must be an integer in 1..12"),
        (('actuator = "motor1"', 'actuator = "rotor1"'), "must be one of motor1"),
        (("channel = 7", "channel = 7\nspeed = 3"), "unknown key 'speed'"),
    ],
)
def test_bad_maps_are_refused_naming_the_actuator_and_key(change, message):
    old, new = change
    text = TRI_MAP.replace(old, new, 1)
    assert text != TRI_MAP
    with pytest.raises(VehicleFileError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse(tri(text), "my.toml")


def test_a_map_that_leaves_a_used_actuator_unassigned_is_refused_with_its_name():
    partial = TRI_MAP.split('[[outputs]]\nactuator = "servo3"')[0]
    with pytest.raises(VehicleFileError, match="leaves servo3 unassigned"):
        parse(tri(partial), "my.toml")


def test_outputs_must_be_an_array_of_tables():
    with pytest.raises(VehicleFileError, match=r"array of tables \(\[\[outputs\]\]\)"):
        parse("outputs = 3\n" + bundled_text("trirotor"), "my.toml")
