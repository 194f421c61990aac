"""Placeholder: this subcommand group is being built (see the issue tracker)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction") -> None:
    """Add nothing yet."""
