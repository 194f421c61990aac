"""Design for any vehicle: margins, weights from a specification, saved designs, the CLI."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import control as ct
import numpy as np
import pytest

from companion.design import ffb_controller, loopshape
from companion.design._matrices import from_statespace
from companion.design.margins_loop import (
    FrequencyResponse,
    bandwidth_3db,
    channel_margins,
    loop_at_a_time,
)
from companion.runtime.controller import build_law
from companion.vehicles.design_file import load_design
from companion.vehicles.paper_examples import EXAMPLES
from companion.vehicles.profile import load_profile
from companion.vehicles.synthesis import (
    InfeasibleSpec,
    Spec,
    crossovers,
    design_from_spec,
    report,
    synthesize,
)
from vehicle_defs import bundled_text

W = np.logspace(-3, 3, 4000)


def test_margins_of_a_known_loop():
    """L = 2/(s (s + 1)): |L| = 1 at w^4 + w^2 = 4, PM = 180 - 90 - atan(w); no phase crossover."""
    L = ct.ss(ct.tf([2.0], [1.0, 1.0, 0.0]))
    Li = FrequencyResponse(from_statespace(L))(W)[:, 0, 0]
    m = channel_margins(Li, W)
    wc = math.sqrt((-1 + math.sqrt(17)) / 2)
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(math.atan(wc)), abs=0.05)
    assert m.gain_margin_db == math.inf
    # disk margin: alpha = 1 / max |S - 1/2|, S = s (s + 1)/(s^2 + s + 2), checked on a dense grid
    s = 1j * W
    S = s * (s + 1) / (s * s + s + 2)
    assert m.disk_alpha == pytest.approx(1 / np.max(np.abs(S - 0.5)), rel=1e-9)
    assert m.disk_phase_margin_deg == pytest.approx(math.degrees(2 * math.atan(m.disk_alpha / 2)))


def test_integrator_loop_has_the_textbook_disk_margin():
    """L = 1/s: S - 1/2 = (s - 1)/(2 (s + 1)) has modulus 1/2: alpha = 2, disk PM 90 deg."""
    Li = 1.0 / (1j * W)
    m = channel_margins(Li, W)
    assert m.disk_alpha == pytest.approx(2.0, rel=1e-9)
    assert m.disk_phase_margin_deg == pytest.approx(90.0, rel=1e-9)
    assert m.crossover_rad_s == pytest.approx(1.0, rel=1e-3)
    T = np.abs(1.0 / (1.0 + 1j * W))
    # |T| = 1/sqrt(1 + w^2) = 10^(-3/20) at w = sqrt(10^0.3 - 1)
    assert bandwidth_3db(T, W) == pytest.approx(math.sqrt(10**0.3 - 1), rel=1e-4)


def test_loop_at_a_time_of_a_diagonal_loop_is_the_loop_itself():
    L = np.zeros((len(W), 2, 2), dtype=complex)
    L[:, 0, 0], L[:, 1, 1] = 3 / (1j * W), 1 / (1j * W * (1j * W + 1))
    Li = loop_at_a_time(L)
    np.testing.assert_allclose(Li[0], L[:, 0, 0], rtol=1e-8)
    np.testing.assert_allclose(Li[1], L[:, 1, 1], rtol=1e-8)


def test_modal_and_dense_frequency_responses_agree():
    sys_ = ct.rss(12, 3, 2, strictly_proper=False)
    sys_ = ct.ss(sys_.A - 0.1 * np.eye(12), sys_.B, sys_.C, sys_.D)
    w = np.logspace(-2, 2, 50)
    ref = np.transpose(sys_.frequency_response(w).frdata, (2, 0, 1))
    np.testing.assert_allclose(
        FrequencyResponse(from_statespace(sys_))(w), ref, rtol=1e-8, atol=1e-10
    )


@pytest.fixture(scope="module")
def paper():
    """The paper's designs: b_max from loopshape with the paper's weights, and their crossovers."""
    out = {}
    for name in ("trirotor", "quadrotor"):
        prof = load_profile(name)
        W1, W2 = prof.paper_weights()
        syn = synthesize(prof, W1, W2, weights_kind="paper")
        out[name] = (prof, syn.design.b_max, float(np.median(crossovers(syn))))
    return out


def test_paper_weights_give_the_papers_design(paper):
    assert paper["trirotor"][1] == pytest.approx(0.4365, abs=5e-5)  # the paper's b_max
    ex = EXAMPLES["quadrotor"]
    assert paper["quadrotor"][1] == pytest.approx(
        loopshape(ex.plant, ex.W1, ex.W2).b_max, rel=1e-12
    )


@pytest.mark.parametrize("name", ["trirotor", "quadrotor"])
def test_weights_from_the_papers_bandwidth_meet_the_acceptance(paper, name):
    """At the paper design's crossover: b_max >= 80 % of the paper's, crossover within 15 %."""
    prof, b_paper, wc = paper[name]
    syn = design_from_spec(prof, Spec((wc,)))
    assert syn.design.b_max >= 0.8 * b_paper
    measured = crossovers(syn)
    assert np.all(np.abs(measured / wc - 1) <= 0.15), measured


@pytest.mark.parametrize("name", ["trirotor", "quadrotor"])
def test_integral_action_keeps_the_crossover(paper, name):
    prof, b_paper, wc = paper[name]
    syn = design_from_spec(prof, Spec((wc,), integral=True))
    assert np.all(np.abs(crossovers(syn) / wc - 1) <= 0.15)
    assert syn.design.b_max >= 0.8 * b_paper
    # a pole at s = 0 in the weights: infinite loop gain at DC
    W = syn.design.W1 if name == "trirotor" else syn.design.W2
    assert np.any(np.abs(np.linalg.eigvals(W.A)) < 1e-12)


def test_per_channel_bandwidths_on_the_trirotor():
    prof = load_profile("trirotor")
    want = (4.0, 4.0, 2.0, 1.0, 1.0, 1.5)
    syn = design_from_spec(prof, Spec(want))
    np.testing.assert_allclose(crossovers(syn), want, rtol=0.15)


def test_infeasible_specifications_name_the_binding_constraint():
    quad = load_profile("quadrotor")
    with pytest.raises(
        InfeasibleSpec, match=r"step on pitch saturates V\d.*nearest feasible bandwidth about"
    ):
        design_from_spec(quad, Spec((12.0,), max_step=(0.01, 0.4, 0.001)))
    with pytest.raises(InfeasibleSpec, match=r"b_max = 0\.\d+ is below the requested 0\.9000"):
        design_from_spec(quad, Spec((12.0,), min_margin=0.9))
    with pytest.raises(InfeasibleSpec, match="square design plant"):
        design_from_spec(quad, Spec((1.0, 2.0, 3.0)))
    with pytest.raises(InfeasibleSpec, match="needs 1 or 6 values"):
        design_from_spec(load_profile("trirotor"), Spec((1.0, 2.0)))


def test_the_suggested_bandwidth_is_feasible():
    quad = load_profile("quadrotor")
    try:
        design_from_spec(quad, Spec((12.0,), max_step=(0.2,)))
    except InfeasibleSpec as exc:
        suggested = float(str(exc).split("about ")[1].split(" rad/s")[0])
    else:
        pytest.fail("a 0.2 rad step at 12 rad/s should saturate the trainer")
    design_from_spec(quad, Spec((0.97 * suggested,), max_step=(0.2,)))


@pytest.mark.slow
def test_report_of_the_paper_trirotor_matches_the_reproduction(paper):
    prof = paper["trirotor"][0]
    W1, W2 = prof.paper_weights()
    r = report(synthesize(prof, W1, W2, weights_kind="paper"))
    # the H-infinity norms of `ffb design reproduce` (exact Hamiltonian method), to 0.001 dB
    from companion.reports.reproduce import reproduce_example

    ref = reproduce_example(EXAMPLES["trirotor"])
    for mode in ("ffb", "fb"):
        for key in ("T_ry_db", "T_ru_db"):
            for coords in ("shaped", "physical"):
                assert r["peaks"][mode][key][coords] == pytest.approx(
                    ref[mode][key][coords], abs=1e-3
                ), (mode, key, coords)
    ch = r["channels"]["x"]
    assert ch["overshoot_ffb_pct"] < ch["overshoot_fb_pct"]
    w_hover = prof.trim[0]  # hover speed, below half the limit: the distance to 0 binds
    assert w_hover < 0.5 * 1e4 * 2 * math.pi / 60
    assert r["actuators"]["motor1"]["headroom"] == pytest.approx(w_hover)


def _ffb(capsys, *args: str) -> tuple[int, str, str]:
    """``ffb ARGS`` in this process: (exit code, stdout, stderr)."""
    from companion.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_synthesize_saves_a_design_that_flies_only_its_vehicle(tmp_path, capsys):
    vfile = tmp_path / "heavy.toml"
    vfile.write_text(bundled_text("trirotor").replace("mass_kg = 1.5", "mass_kg = 2.4"))
    out, js = tmp_path / "d.json", tmp_path / "r.json"
    rc, stdout, err = _ffb(capsys, "design", "synthesize", "--vehicle-file", str(vfile),
                           "--bandwidth", "1.5", "--out", str(out), "--json", str(js))  # fmt: skip
    assert rc == 0, err
    assert "b_max" in stdout and "disk PM" in stdout
    rep = json.loads(js.read_text())
    assert set(rep["channels"]) == {"roll", "pitch", "yaw", "x", "y", "z"}
    design = load_design(out)
    prof = load_profile(None, str(vfile))
    law, summary = build_law(prof, "ffb", 1 / 250, design=design)
    assert summary["design_source"].startswith("loaded from")
    assert summary["b_max"] == pytest.approx(rep["b_max"])
    with pytest.raises(ValueError, match="made for vehicle 'trirotor'.*synthesise a design"):
        build_law(load_profile("trirotor"), "ffb", 1 / 250, design=design)
    # the same controller as synthesising now with the same weights
    d = design.data["weights"]
    W1 = ct.ss(*(np.array(d["W1"][k]) for k in "ABCD"))
    W2 = np.array(d["W2"]["D"])
    ref = ffb_controller(loopshape(prof.design_plant(), W1, W2)).controller_physical()
    np.testing.assert_allclose(design.controller("ffb").A, ref.A, rtol=1e-12, atol=1e-12)
    rc, stdout, _ = _ffb(
        capsys, "companion", "--mavlink", "udpout:127.0.0.1:9", "--design", str(out)
    )
    assert rc == 2 and "made for vehicle" in stdout


def test_cli_synthesize_refuses_bad_input(tmp_path, capsys):
    rc, _, err = _ffb(
        capsys,
        "design",
        "synthesize",
        "--vehicle",
        "quadrotor",
        "--bandwidth",
        "12",
        "--max-step",
        "1",
    )
    assert rc == 2 and "infeasible specification" in err
    w = tmp_path / "w.toml"
    w.write_text("[W1]\nnum = [1.0]\n")
    rc, _, err = _ffb(capsys, "design", "synthesize", "--weights", str(w))
    assert rc == 2 and "W1[0]: needs num" in err
    rc, _, err = _ffb(capsys, "design", "synthesize", "--integral")
    assert rc == 2 and "need --bandwidth" in err


def test_cli_weights_file_with_the_papers_weights_gives_the_papers_design(tmp_path, capsys):
    w = tmp_path / "w.toml"
    w.write_text("[W1]\nnum = [105.0, 126.0, 37.8]\nden = [1.0, 16.0, 64.0]\n[W2]\ngain = 1.0\n")
    js = tmp_path / "r.json"
    rc, _, err = _ffb(
        capsys,
        "design",
        "synthesize",
        "--vehicle",
        "trirotor",
        "--weights",
        str(w),
        "--json",
        str(js),
    )
    assert rc == 0, err
    assert json.loads(js.read_text())["b_max"] == pytest.approx(0.4365, abs=5e-5)


def test_synthesize_runs_without_importing_python_control(tmp_path):
    """``ffb design synthesize`` (the synthesis, the report, the JSON and the saved design)
    never imports python-control, whose import alone takes about a second (scipy.signal,
    matplotlib), nor the companion's MAVLink runtime; in a new interpreter, as a user runs it."""
    js, out = tmp_path / "r.json", tmp_path / "d.json"
    argv = ["design", "synthesize", "--vehicle", "quadrotor", "--json", str(js), "--out", str(out)]
    code = "\n".join(
        [
            "import sys",
            "import companion.commands.design_synthesize, companion.vehicles.synthesis",
            "assert 'control' not in sys.modules, 'python-control imported with the modules'",
            "from companion.cli import main",
            f"assert main({argv!r}) == 0",
            "assert 'control' not in sys.modules, 'python-control imported by the command'",
            "assert 'pymavlink' not in sys.modules, 'the MAVLink runtime imported'",
        ]
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert json.loads(js.read_text())["vehicle"]["name"] == "quadrotor"
    assert load_design(out).vehicle_name == "quadrotor"
