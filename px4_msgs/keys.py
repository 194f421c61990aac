"""rmw_zenoh keys and liveliness tokens of PX4's Zenoh bridge (pure: no I/O).

A topic's data key is ``<domain>/<topic>/<dds type>/<type hash>``, e.g.::

    0/fmu/out/vehicle_attitude/px4_msgs::msg::dds_::VehicleAttitude_/RIHS01_9af7...

and every publisher (``MP``) and subscriber (``MS``) declares a liveliness token::

    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<MP|MS>/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>

with the ``/`` of namespace and topic written ``%`` (``%`` alone: empty). PX4
subscribes to the ``fmu/in/...`` topics and publishes the ``fmu/out/...`` ones.
:func:`resolve` finds, for each topic a route needs, the key PX4 declared and
compares its hash with the one computed from the bundled definitions
(:func:`px4_msgs.rihs01.type_hash`): a missing topic or a different hash is an
error naming the topic (and both hashes), never a silent no-op.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from px4_msgs.definitions import definition
from px4_msgs.rihs01 import PREFIX, type_hash

LIVELINESS_PREFIX = "@ros2_lv"
#: Liveliness entity kinds: a topic's publisher and subscriber.
PUBLISHER = "MP"
SUBSCRIBER = "MS"


class DiscoveryError(LookupError):
    """PX4 declares no usable key for a topic the route needs (the message names it)."""


class HashMismatchError(DiscoveryError):
    """PX4 declares the topic with another type hash (the message names the topic and both)."""


@dataclass(frozen=True)
class Endpoint:
    """One publisher or subscriber a liveliness token declares.

    Attributes:
        domain: ROS domain id.
        zid: the Zenoh session id of the declaring node.
        kind: :data:`PUBLISHER` or :data:`SUBSCRIBER`.
        node: the node name (PX4: ``px4_<uuid>``).
        topic: the topic without leading ``/``, namespace included (``fmu/in/actuator_motors``).
        dds_type: ``px4_msgs::msg::dds_::ActuatorMotors_``.
        type_hash: ``RIHS01_<hex>``.
        token: the token as received.
    """

    domain: int
    zid: str
    kind: str
    node: str
    topic: str
    dds_type: str
    type_hash: str
    token: str

    @property
    def key(self) -> str:
        """The data key of this topic."""
        return data_key(self.domain, self.topic, self.dds_type, self.type_hash)

    @property
    def message(self) -> str:
        """The message name (``ActuatorMotors``) of a ``px4_msgs::msg::dds_::<Name>_`` type."""
        name = self.dds_type.rsplit("::", 1)[-1]
        return name[:-1] if name.endswith("_") else name


def _unescape(text: str) -> str:
    return "" if text == "%" else text.replace("%", "/").strip("/")


def parse_token(token: str) -> Endpoint | None:
    """The :class:`Endpoint` a liveliness token declares, or ``None`` for a token that
    declares no topic (a node, a service) or is not an rmw_zenoh token at all."""
    parts = token.split("/")
    if len(parts) < 13 or parts[0] != LIVELINESS_PREFIX or parts[5] not in (PUBLISHER, SUBSCRIBER):
        return None
    try:
        domain = int(parts[1])
    except ValueError:
        return None
    namespace, topic = _unescape(parts[7]), _unescape(parts[9])
    full = f"{namespace}/{topic}" if namespace else topic
    if not parts[11].startswith(PREFIX):
        return None
    return Endpoint(domain, parts[2], parts[5], parts[8], full, parts[10], parts[11], token)


def data_key(domain: int, topic: str, dds_type: str, hash_: str) -> str:
    """``<domain>/<topic>/<dds type>/<hash>``."""
    return f"{int(domain)}/{topic.strip('/')}/{dds_type}/{hash_}"


@dataclass(frozen=True)
class Need:
    """A topic the route needs: ``topic`` (``fmu/in/actuator_motors``), its ``message``
    (``ActuatorMotors``) and who PX4 is for it (:data:`SUBSCRIBER` for ``fmu/in``)."""

    topic: str
    message: str
    px4_kind: str


@dataclass(frozen=True)
class Resolved:
    """The key found for a :class:`Need`, the hash PX4 declared and the one computed."""

    need: Need
    endpoint: Endpoint
    expected_hash: str

    @property
    def key(self) -> str:
        return self.endpoint.key

    @property
    def hash_matches(self) -> bool:
        return self.endpoint.type_hash == self.expected_hash


def px4_endpoints(endpoints: Iterable[Endpoint]) -> list[Endpoint]:
    """The endpoints of PX4's own node(s) (``px4_*``)."""
    return [e for e in endpoints if e.node.startswith("px4")]


def resolve(
    endpoints: Iterable[Endpoint], needs: Iterable[Need], accept_hash_mismatch: bool = False
) -> dict[str, Resolved]:
    """The key of every topic in ``needs`` from PX4's declared ``endpoints``.

    A topic matches when PX4 declares it (as :attr:`Need.px4_kind`) with the
    message's DDS type; the key is PX4's, so a PX4 whose hashes differ is still
    found. Returns ``{topic: Resolved}``.

    Raises:
        DiscoveryError: PX4 declares no such topic (the message lists what it declares
            of that kind nearest to it), or declares it on several nodes.
        HashMismatchError: the declared hash differs from the computed one, unless
            ``accept_hash_mismatch``.
    """
    mine = px4_endpoints(endpoints)
    out: dict[str, Resolved] = {}
    for need in needs:
        dds = definition(need.message).dds_type_name
        found = {
            (e.node, e.key): e
            for e in mine
            if e.kind == need.px4_kind and e.topic == need.topic and e.dds_type == dds
        }
        role = "subscribes to" if need.px4_kind == SUBSCRIBER else "publishes"
        if not found:
            same_topic = sorted(
                {f"{e.topic} ({e.dds_type})" for e in mine if e.topic == need.topic}
            )
            detail = (
                f"it declares it only as {', '.join(same_topic)}"
                if same_topic
                else f"PX4 declares {len([e for e in mine if e.kind == need.px4_kind])} topics "
                f"of that kind"
            )
            raise DiscoveryError(
                f"PX4 declares no key for topic {need.topic} ({need.message}): PX4 {role} no "
                f"{dds} there; {detail}. Is it in PX4's zenoh "
                f"{'sub' if need.px4_kind == SUBSCRIBER else 'pub'}.csv?"
            )
        if len({node for node, _ in found}) > 1:
            nodes = ", ".join(sorted({node for node, _ in found}))
            raise DiscoveryError(
                f"several PX4 nodes declare topic {need.topic}: {nodes}; one PX4 per router"
            )
        endpoint = sorted(found.values(), key=lambda e: e.key)[0]
        expected = type_hash(definition(need.message))
        r = Resolved(need, endpoint, expected)
        if not r.hash_matches and not accept_hash_mismatch:
            raise HashMismatchError(
                f"topic {need.topic}: PX4 declares {need.message} with hash {endpoint.type_hash}, "
                f"the bundled definition gives {expected}: PX4's message differs from the "
                "route's (another PX4 version); the payload layout may not match "
                "(--accept-hash-mismatch uses PX4's key anyway)"
            )
        out[need.topic] = r
    return out


def endpoints_of(tokens: Iterable[str]) -> list[Endpoint]:
    """The topic endpoints of liveliness ``tokens`` (others skipped)."""
    eps = (parse_token(t) for t in tokens)
    return [e for e in eps if e is not None]
