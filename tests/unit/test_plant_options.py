"""``ffb demo`` and ``ffb-sitl`` offer the options the demo forwards the same way."""

from __future__ import annotations

import argparse

import pytest

from companion.commands.demo import parse_demo_arguments, register
from mavlink_defs.plant_options import PLANT_OPTIONS
from sitl_plant.cli import build_parser as sitl_parser

#: The options ``ffb demo`` passes on to the plant it starts under the same name.
FORWARDED = {
    "--uncertainty",
    "--disturbance",
    "--disturbance-hold",
    "--disturbance-scale",
    "--sensor-noise",
    "--seed",
    "--link-loss",
    "--link-delay-frames",
    "--link-delay-ms",
    "--link-seed",
}


def _demo_parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="ffb")
    sub = top.add_subparsers(dest="command")
    register(sub)
    return sub.choices["demo"]


def _actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {flag: a for a in parser._actions for flag in a.option_strings}


def test_the_table_holds_exactly_the_forwarded_options():
    assert {o.flag for o in PLANT_OPTIONS} == FORWARDED


@pytest.mark.parametrize("flag", sorted(FORWARDED))
def test_both_parsers_define_the_option_alike(flag):
    demo, sitl = _actions(_demo_parser())[flag], _actions(sitl_parser())[flag]
    for field in ("dest", "default", "help", "metavar", "choices", "type", "nargs"):
        assert getattr(demo, field) == getattr(sitl, field), field
    assert demo.help


SAMPLE = [
    "--uncertainty",
    "0.5,1.2",
    "--disturbance",
    "paper",
    "--disturbance-hold",
    "0.25",
    "--disturbance-scale",
    "2",
    "--sensor-noise",
    "0.001,0.01,0.005,0.01",
    "--seed",
    "7",
    "--link-loss",
    "0.1,0.2",
    "--link-delay-ms",
    "4",
    "--link-seed",
    "3",
]


def test_both_parsers_read_the_same_values_and_defaults():
    demo = parse_demo_arguments(["demo", *SAMPLE])
    sitl = sitl_parser().parse_args(SAMPLE)
    demo_default = parse_demo_arguments(["demo"])
    sitl_default = sitl_parser().parse_args([])
    for opt in PLANT_OPTIONS:
        assert getattr(demo, opt.dest) == getattr(sitl, opt.dest), opt.flag
        assert getattr(demo_default, opt.dest) == getattr(sitl_default, opt.dest) == opt.default
    assert (demo.disturbance_scale, demo.link_delay_ms, demo.seed) == (2.0, 4.0, 7)


@pytest.mark.parametrize("bad", [["--disturbance-hold", "-1"], ["--link-delay-ms", "nan"]])
def test_both_parsers_refuse_the_same_bad_value(bad, capsys):
    with pytest.raises(SystemExit):
        parse_demo_arguments(["demo", *bad])
    demo_err = capsys.readouterr().err
    with pytest.raises(SystemExit):
        sitl_parser().parse_args(bad)
    sitl_err = capsys.readouterr().err
    assert "expected a finite number >= 0" in demo_err
    assert demo_err.split("error: ")[1] == sitl_err.split("error: ")[1]
