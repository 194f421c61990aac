"""rmw_zenoh keys and liveliness tokens (px4_msgs.keys), on tokens as PX4's bridge declares them."""

from __future__ import annotations

import pytest

from px4_msgs import definition, type_hash
from px4_msgs.keys import (
    PUBLISHER,
    SUBSCRIBER,
    DiscoveryError,
    HashMismatchError,
    Need,
    endpoints_of,
    parse_token,
    resolve,
)

NODE = "px4_aabbcc00000000000000000000000000"
# as the real binary declares them (the hash of VehicleAttitude in PX4 main 92fa89d)
ATT_HASH = "RIHS01_9af74ac6c01335f3a8612e3579d4eaa89a9d81550d933ed057f5d6252dc7e50c"
ATT_TOKEN = (
    f"@ros2_lv/0/2f8e6a16dcbbe670ed89bb117ee9b0a6/0/11/MP/%/%/{NODE}/%fmu%out%vehicle_attitude/"
    f"px4_msgs::msg::dds_::VehicleAttitude_/{ATT_HASH}/::,7:,:,:,,"
)
NODE_TOKEN = f"@ros2_lv/0/2f8e6a16dcbbe670ed89bb117ee9b0a6/0/0/NN/%/%/{NODE}"


def token(kind: str, topic: str, message: str, hash_: str | None = None, node: str = NODE) -> str:
    h = hash_ or type_hash(definition(message))
    t = topic.replace("/", "%")
    return f"@ros2_lv/0/abcd/0/12/{kind}/%/%/{node}/%{t}/px4_msgs::msg::dds_::{message}_/{h}/::,7:,:,:,,"


def test_parse_a_real_token():
    e = parse_token(ATT_TOKEN)
    assert e is not None
    assert (e.domain, e.kind, e.node, e.topic) == (0, PUBLISHER, NODE, "fmu/out/vehicle_attitude")
    assert e.message == "VehicleAttitude"
    assert e.type_hash == ATT_HASH
    assert e.key == (f"0/fmu/out/vehicle_attitude/px4_msgs::msg::dds_::VehicleAttitude_/{ATT_HASH}")


@pytest.mark.parametrize(
    "tok",
    [
        NODE_TOKEN,
        "not/a/token",
        "@ros2_lv/x/a/0/11/MP/%/%/n/%t/T_/RIHS01_0/q",
        ATT_TOKEN.replace("RIHS01_", "XX_"),
    ],
)
def test_tokens_without_a_topic_are_skipped(tok):
    assert parse_token(tok) is None


def test_namespace_is_part_of_the_topic():
    tok = ATT_TOKEN.replace("/MP/%/%/", "/MP/%/%px4_1/")
    assert parse_token(tok).topic == "px4_1/fmu/out/vehicle_attitude"


NEEDS = [
    Need("fmu/out/vehicle_attitude", "VehicleAttitude", PUBLISHER),
    Need("fmu/in/actuator_motors", "ActuatorMotors", SUBSCRIBER),
]


def test_resolve_finds_the_keys_and_checks_the_hash():
    eps = endpoints_of(
        [ATT_TOKEN, NODE_TOKEN, token(SUBSCRIBER, "fmu/in/actuator_motors", "ActuatorMotors")]
    )
    got = resolve(eps, NEEDS)
    assert got["fmu/out/vehicle_attitude"].key.endswith(ATT_HASH)
    assert all(r.hash_matches for r in got.values())


def test_a_missing_topic_is_an_error_naming_it():
    eps = endpoints_of([ATT_TOKEN])
    with pytest.raises(DiscoveryError, match="no key for topic fmu/in/actuator_motors"):
        resolve(eps, NEEDS)


def test_the_wrong_direction_does_not_count():
    """PX4 publishing actuator_motors (its own output) is not a key to send on."""
    eps = endpoints_of([ATT_TOKEN, token(PUBLISHER, "fmu/in/actuator_motors", "ActuatorMotors")])
    with pytest.raises(DiscoveryError, match="PX4 subscribes to no"):
        resolve(eps, NEEDS)


def test_a_different_hash_is_an_error_naming_topic_and_both_hashes_unless_accepted():
    other = "RIHS01_" + "0" * 64
    eps = endpoints_of(
        [ATT_TOKEN, token(SUBSCRIBER, "fmu/in/actuator_motors", "ActuatorMotors", other)]
    )
    expected = type_hash(definition("ActuatorMotors"))
    with pytest.raises(HashMismatchError) as info:
        resolve(eps, NEEDS)
    text = str(info.value)
    assert "fmu/in/actuator_motors" in text and other in text and expected in text
    got = resolve(eps, NEEDS, accept_hash_mismatch=True)
    r = got["fmu/in/actuator_motors"]
    assert not r.hash_matches and r.key.endswith(other)  # PX4's key, so it is still found


def test_other_nodes_are_not_px4():
    eps = endpoints_of(
        [
            ATT_TOKEN,
            token(SUBSCRIBER, "fmu/in/actuator_motors", "ActuatorMotors", node="listener_node"),
        ]
    )
    with pytest.raises(DiscoveryError, match="actuator_motors"):
        resolve(eps, NEEDS)


def test_two_px4_nodes_on_one_router_are_refused():
    eps = endpoints_of(
        [
            ATT_TOKEN,
            token(PUBLISHER, "fmu/out/vehicle_attitude", "VehicleAttitude", node="px4_other"),
            token(SUBSCRIBER, "fmu/in/actuator_motors", "ActuatorMotors"),
        ]
    )
    with pytest.raises(DiscoveryError, match="several PX4 nodes"):
        resolve(eps, NEEDS)
