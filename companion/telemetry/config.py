"""Telemetry configuration (dataclass) and the Zenoh session it opens.

Default network: every node (companion, monitor, recorder) is a Zenoh *peer*
with multicast scouting **off** and only explicit ``tcp/127.0.0.1`` endpoints.
The first node to start listens on the hub endpoint
(``tcp/127.0.0.1:7447``); later nodes find it taken, listen on an ephemeral
loopback port and connect to the hub. Gossip scouting (over those TCP links,
never multicast) then connects the peers directly, so the network survives the
hub leaving. ``listen``/``connect`` set explicitly disable that election, and
``zenoh_config_file`` replaces all of it with a standard Zenoh JSON5 file (a
router on a real network, many vehicles).
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass, field
from typing import Any

import zenoh

from companion.telemetry import schema

log = logging.getLogger(__name__)

DEFAULT_HUB_ENDPOINT = "tcp/127.0.0.1:7447"
OVERFLOW_POLICIES = ("drop_oldest", "drop_newest")
#: Zenoh priorities a bus may publish at (``TelemetryConfig.priority``), highest first.
PRIORITIES = (
    "real_time",
    "interactive_high",
    "interactive_low",
    "data_high",
    "data",
    "data_low",
    "background",
)


@dataclass
class TelemetryConfig:
    """How telemetry is published and where the Zenoh session connects.

    Attributes:
        hub_endpoint: Zenoh locator of the default hub (listened on if free,
            else connected to). Used only when ``listen`` and ``connect`` are
            both None and there is no ``zenoh_config_file``.
        listen: explicit Zenoh listen locators, e.g. ``["tcp/127.0.0.1:7447"]``.
        connect: explicit Zenoh connect locators.
        zenoh_config_file: path of a standard Zenoh JSON5 configuration; when
            set it is used as is (the fields above are ignored).
        rates_hz: per-topic publication rate in Hz of *plant* time, overriding
            :attr:`schema.Topic.default_rate_hz`; ``None`` publishes every call.
            Events are never decimated.
        queue_size: bound of the queue between the loop thread and the
            publisher thread, messages.
        overflow: what a full queue does: ``"drop_oldest"`` (keep the newest,
            default) or ``"drop_newest"``; either way drops are counted and
            show as sequence gaps downstream.
        wake_on_publish: publish() wakes the publisher thread when it queues
            the first message after the thread ran dry (default): no polling
            delay, and the first publish() of each burst pays for the wake-up
            (a futex wake; measured 8 us median on a shared 2-core VM). False:
            the thread polls the queue every ``flush_interval_s`` instead,
            which costs the loop thread nothing and adds half that interval of
            latency on average.
        flush_interval_s: with ``wake_on_publish=False``, the publisher thread
            drains the queue every this many seconds, s.
        reliable: Zenoh reliable transport with congestion control BLOCK on
            the publisher thread (never the loop thread), so nothing is dropped
            in transit while subscribers keep up. False: best effort and DROP.
        express: Zenoh's express flag on every message: sent on its own at once
            instead of waiting to be batched with the ones behind it.
        priority: Zenoh priority of the messages, one of :data:`PRIORITIES`
            (``"data"``: Zenoh's default).
        batch_thread: run the publisher thread under Linux's ``SCHED_BATCH``
            policy (default; no privilege needed): waking it never preempts the
            loop thread that woke it, which would only hand the core to a thread
            that then waits for the GIL the loop holds; it runs when the loop
            thread waits. Ignored where the policy does not exist.
    """

    hub_endpoint: str = DEFAULT_HUB_ENDPOINT
    listen: list[str] | None = None
    connect: list[str] | None = None
    zenoh_config_file: str | None = None
    rates_hz: dict[str, float | None] = field(default_factory=dict)
    queue_size: int = 8192
    overflow: str = "drop_oldest"
    wake_on_publish: bool = True
    flush_interval_s: float = 0.001
    reliable: bool = True
    express: bool = False
    priority: str = "data"
    batch_thread: bool = True

    def __post_init__(self) -> None:
        if self.queue_size < 1:
            raise ValueError(f"TelemetryConfig.queue_size must be >= 1, got {self.queue_size}")
        if self.overflow not in OVERFLOW_POLICIES:
            raise ValueError(
                f"TelemetryConfig.overflow must be one of {OVERFLOW_POLICIES}, got {self.overflow!r}"
            )
        if not 0 < self.flush_interval_s <= 1.0:
            raise ValueError(
                f"TelemetryConfig.flush_interval_s must be in (0, 1] s, got {self.flush_interval_s}"
            )
        if self.priority not in PRIORITIES:
            raise ValueError(
                f"TelemetryConfig.priority must be one of {PRIORITIES}, got {self.priority!r}"
            )
        for topic, rate in self.rates_hz.items():
            if topic not in schema.TOPICS:
                raise ValueError(
                    f"TelemetryConfig.rates_hz: unknown topic {topic!r}; known: {sorted(schema.TOPICS)}"
                )
            if rate is not None and not rate > 0:
                raise ValueError(
                    f"TelemetryConfig.rates_hz[{topic!r}] must be > 0 Hz or None, got {rate}"
                )
        for name in ("listen", "connect"):
            eps = getattr(self, name)
            if eps is not None and (
                isinstance(eps, str) or not all(isinstance(e, str) for e in eps)
            ):
                raise ValueError(
                    f"TelemetryConfig.{name} must be a list of locator strings, got {eps!r}"
                )

    def rate_hz(self, topic: str) -> float | None:
        """Publication rate of ``topic`` in Hz of plant time (None: every call)."""
        if topic == "events":
            return None
        if topic in self.rates_hz:
            return self.rates_hz[topic]
        return schema.TOPICS[topic].default_rate_hz

    @classmethod
    def loopback(cls, port: int, *, listen: bool, **kwargs: Any) -> TelemetryConfig:
        """Config that listens on (``listen=True``) or connects to ``tcp/127.0.0.1:port``."""
        ep = [f"tcp/127.0.0.1:{int(port)}"]
        return cls(listen=ep if listen else [], connect=[] if listen else ep, **kwargs)


def peer_config_dict(listen: list[str], connect: list[str]) -> dict[str, Any]:
    """The project's Zenoh peer configuration: multicast scouting off, explicit endpoints."""
    return {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
    }


def _from_file(path: str) -> zenoh.Config:
    cfg = zenoh.Config.from_file(path)
    try:
        multicast = json.loads(cfg.get_json("scouting/multicast/enabled"))
    except Exception:  # key absent: Zenoh's default (on) applies
        multicast = None
    if multicast is not False:
        log.warning(
            "Zenoh config %s does not set scouting/multicast/enabled to false; "
            "the project's own configurations keep multicast scouting off",
            path,
        )
    return cfg


def open_session(config: TelemetryConfig) -> zenoh.Session:
    """Open the Zenoh session ``config`` describes (see the module docstring)."""
    if config.zenoh_config_file:
        return zenoh.open(_from_file(config.zenoh_config_file))
    if config.listen is not None or config.connect is not None:
        d = peer_config_dict(config.listen or [], config.connect or [])
        return zenoh.open(zenoh.Config.from_json5(json.dumps(d)))
    hub = config.hub_endpoint
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(peer_config_dict([hub], []))))
        log.info("telemetry: listening on hub endpoint %s", hub)
        return session
    except zenoh.ZError:
        host = hub.rsplit(":", 1)[0]
        log.info("telemetry: hub %s taken, connecting to it", hub)
        d = peer_config_dict([f"{host}:0"], [hub])
        return zenoh.open(zenoh.Config.from_json5(json.dumps(d)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-config FILE`` and ``--zenoh-endpoint LOCATOR`` to a CLI parser."""
    g = parser.add_argument_group("telemetry network (Zenoh)")
    g.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="standard Zenoh JSON5 configuration file (default: loopback peer, multicast scouting off)",
    )
    g.add_argument(
        "--zenoh-endpoint",
        metavar="LOCATOR",
        default=DEFAULT_HUB_ENDPOINT,
        help=f"hub locator, listened on if free else connected to (default {DEFAULT_HUB_ENDPOINT})",
    )


def from_args(args: argparse.Namespace, **kwargs: Any) -> TelemetryConfig:
    """TelemetryConfig from the arguments :func:`add_arguments` added."""
    return TelemetryConfig(
        hub_endpoint=getattr(args, "zenoh_endpoint", DEFAULT_HUB_ENDPOINT),
        zenoh_config_file=getattr(args, "zenoh_config", None),
        **kwargs,
    )
