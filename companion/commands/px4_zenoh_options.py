"""``ffb companion --output px4_zenoh``: the route's options and the objects they build."""

from __future__ import annotations

import argparse

from companion.runtime.px4_zenoh import DEFAULT_ROUTER, Px4ZenohOptions
from companion.vehicles.profile import VehicleProfile

ROUTE = "px4_zenoh"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--zenoh-router``, ``--zenoh-router-connect``, ``--zenoh-router-config``,
    ``--accept-hash-mismatch``."""
    g = p.add_argument_group("PX4 Zenoh route (--output px4_zenoh)")
    g.add_argument(
        "--zenoh-router",
        metavar="LOCATOR",
        default=DEFAULT_ROUTER,
        help=f"the Zenoh router PX4's bridge connects to: the companion serves as it, listening "
        f"there (default {DEFAULT_ROUTER}, loopback; PX4's fixed client endpoint)",
    )
    g.add_argument(
        "--zenoh-router-connect",
        action="store_true",
        help="connect to an existing Zenoh router at --zenoh-router instead of serving as one",
    )
    g.add_argument(
        "--zenoh-router-config",
        metavar="FILE.json5",
        default=None,
        help="Zenoh configuration of the route's session, used as is (TLS, access control: "
        "docs/autopilot.md); must keep multicast scouting off",
    )
    g.add_argument(
        "--accept-hash-mismatch",
        action="store_true",
        help="use PX4's keys even where its message type hash differs from the bundled "
        "definitions' (a warning instead of an error)",
    )


def options(args: argparse.Namespace, profile: VehicleProfile) -> Px4ZenohOptions:
    """The route's options from parsed arguments and the vehicle's output map."""
    return Px4ZenohOptions(
        router=args.zenoh_router,
        connect=args.zenoh_router_connect,
        config_file=args.zenoh_router_config,
        accept_hash_mismatch=args.accept_hash_mismatch,
        outputs=profile.vehicle.outputs,
    )
