"""The ``ffb`` dispatcher: a named command registers only its own module's subcommands."""

from __future__ import annotations

import argparse
import importlib

import pytest

from companion.cli import COMMAND_MODULES, build_parser, command_module, command_of


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


@pytest.mark.parametrize("module", sorted(COMMAND_MODULES))
def test_each_module_adds_the_commands_listed_for_it(module):
    parser = argparse.ArgumentParser(prog="ffb")
    sub = parser.add_subparsers(dest="command")
    importlib.import_module(command_module(module)).register(sub)
    assert _commands(parser) == set(COMMAND_MODULES[module])


@pytest.mark.parametrize(
    "argv, command",
    [
        (["design", "synthesize", "--vehicle", "trirotor"], "design"),
        (["-v", "-v", "companion", "--mavlink", "udpout:127.0.0.1:14560"], "companion"),
        (["--verbose", "monitor"], "monitor"),
        ([], None),
        (["-v"], None),
        (["-h", "design"], None),
        (["--help"], None),
    ],
)
def test_command_of_finds_the_first_word_that_is_not_an_option(argv, command):
    assert command_of(argv) == command


def test_a_named_command_gets_only_its_modules_parser():
    every = set().union(*COMMAND_MODULES.values())
    assert _commands(build_parser()) == every
    assert _commands(build_parser("bogus")) == every  # argparse names the valid ones
    assert _commands(build_parser("record")) == {"monitor", "record", "plot"}
    args = build_parser("design").parse_args(
        ["-v", "design", "synthesize", "--vehicle", "quadrotor"]
    )
    assert (args.command, args.design_command, args.vehicle, args.verbose) == (
        "design",
        "synthesize",
        "quadrotor",
        1,
    )


@pytest.mark.parametrize(
    ("argv", "expected_s"),
    [
        (["demo"], 0.1),  # real time: 25 periods at 250 Hz without a state is a lost link
        (["demo", "--lockstep"], 0.1),  # lockstep: the same, counted in plant time
        (["demo", "--lockstep", "--state-timeout-ms", "250"], 0.25),  # the user's value wins
        (["companion", "--state-timeout-ms", "40"], 0.04),
    ],
)
def test_state_timeout_default_and_override(argv: list[str], expected_s: float) -> None:
    from companion.commands.companion_run import loop_config

    cfg = loop_config(build_parser(argv[0]).parse_args(argv))
    assert cfg.failsafe.state_timeout_s == pytest.approx(expected_s, rel=1e-12)
