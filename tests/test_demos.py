"""The demos run as tests (coarse), in-process so that they work under mpirun as well; their
summaries are checked against the paper's claims."""

import json
import math
import os
import pathlib
import runpy
import subprocess
import sys

from mpi4py import MPI

import pytest

from fvk_dolfinx.io import demo_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
DEMOS = ROOT / "demos"


def run_demo(name: str, output: pathlib.Path, *args: str) -> dict:
    argv = sys.argv
    sys.argv = [str(DEMOS / f"{name}.py"), "--output", str(output), *args]
    try:
        runpy.run_path(str(DEMOS / f"{name}.py"), run_name="__main__")
    finally:
        sys.argv = argv
    MPI.COMM_WORLD.barrier()
    return json.loads((output / "summary.json").read_text())


@pytest.mark.slow
def test_demo_edge_dislocation(mpi_tmp_path):
    """edge1: the flat state is unstable at b = 0.025; the demo reaches a stable buckled state
    and writes the summary, the fields and the picture (default resolution)."""
    out = mpi_tmp_path / "edge1"
    s = run_demo("demo_edge_dislocation", out)
    assert s["flat_stability"] > 0
    assert s["stability"] == 0
    assert s["max_abs_w"] > 0.05
    assert s["bending"] > 0 and s["stretching"] > 0
    # stresses concentrate around the defect: the peak is far above the RMS
    assert max(s["max_abs_sigma"].values()) > 10 * max(s["rms_sigma"].values())
    assert (out / "edge1.png").stat().st_size > 10_000
    assert (out / "edge1_w.bp").is_dir() and (out / "edge1_stress.bp").is_dir()


def test_demo_dislocation_line(mpi_tmp_path):
    s = run_demo("demo_dislocation_line", mpi_tmp_path / "edge2", "--h", "0.2")
    assert s["slope_jumps"]["line_y1"] == pytest.approx(2 * s["b"], rel=1e-6)
    assert max(s["max_abs_sigma"].values()) < 1e-8
    assert (mpi_tmp_path / "edge2" / "edge2.png").exists()


def test_demo_crossed_lines(mpi_tmp_path):
    s = run_demo("demo_crossed_lines", mpi_tmp_path / "edge3", "--h", "0.2")
    for curve in ("line_y1", "line_x1"):
        assert s["slope_jumps"][curve] == pytest.approx(2 * s["b"], rel=1e-3)
    assert abs(s["points"]["centre"]) == pytest.approx(s["max_abs_w"], rel=0.05)


def test_demo_dislocation_loop(mpi_tmp_path):
    s = run_demo("demo_dislocation_loop", mpi_tmp_path / "edge4", "--h", "0.2")
    assert s["slope_jumps"]["loop"] == pytest.approx(2 * s["b"], rel=0.1)
    assert s["w_spread"]["inside"] < 0.3 * s["w_spread"]["bulk"]


@pytest.mark.slow
@pytest.mark.serial
def test_demo_disclination_growth(mpi_tmp_path):
    """All 22 cases of the paper's disclination-growth study at a coarse h = 0.25: the contact
    sheets are written, the saddle/cone signs hold, and the search reaches a stable state in
    every case (measured: 22 of 22 at h = 0.25, 77 s). Serial pass only (22 nonlinear searches): the
    2-rank pass runs the main demo, and the plate tests compare 2-rank and serial states."""
    out = mpi_tmp_path / "discl"
    s = run_demo("demo_disclination_growth", out, "--h", "0.25")
    assert len(s["cases"]) == 22
    assert s["cases"]["disclgrowth1_a"]["gaussian_curvature_near"]["centre"] < 0
    assert s["cases"]["disclgrowth1_b"]["gaussian_curvature_near"]["centre"] > 0
    stable = [name for name, c in s["cases"].items() if c["stability"] == 0]
    assert len(stable) == 22, sorted(set(s["cases"]) - set(stable))
    assert (out / "disclgrowth1.png").exists() and (out / "disclgrowth2.png").exists()


# --- the command line (issue 25): unknown arguments are refused, -o is --output -----------------
@pytest.mark.no_mpi
def test_demo_parser_refuses_unknown_arguments(monkeypatch, capsys):
    """``-o`` is ``--output``; a typo or an unknown option is argparse's error (exit 2, the
    argument named) instead of being ignored (parse_known_args did, and the demo then wrote to
    its default folder)."""
    monkeypatch.delenv("FVK_DEMO_OUTPUT", raising=False)
    monkeypatch.delenv("FVK_DEMO_H", raising=False)
    parser = demo_parser("/somewhere/demos/demo_x.py", 0.1)
    assert parser.parse_args([]).output == pathlib.Path("/somewhere/demos/output/demo_x")
    for flag in ("-o", "--output"):
        args = parser.parse_args([flag, "out/x", "--h", "0.2"])
        assert args.output == pathlib.Path("out/x") and args.h == 0.2
    for bad in (["--bogus"], ["--outptu", "out/x"], ["-snes_monitor"]):
        with pytest.raises(SystemExit) as info:
            parser.parse_args(bad)
        assert info.value.code == 2
        assert f"unrecognized arguments: {' '.join(bad)}" in capsys.readouterr().err


def run_script(path: pathlib.Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True,
                          timeout=600, env=env, cwd=ROOT)


SCRIPTS = sorted(DEMOS.glob("*.py")) + sorted((ROOT / "docs" / "tutorial").glob("*.py"))


@pytest.mark.serial
@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_scripts_refuse_unknown_arguments(script, tmp_path):
    """Every demo (and the gallery and tutorial scripts) with a typo exits with status 2 naming
    it, before writing anything (a subprocess: serial only)."""
    out = tmp_path / "out"
    result = run_script(script, "--bogus", "--output", str(out))
    assert result.returncode == 2, result.stderr[-2000:]
    assert "error: unrecognized arguments: --bogus" in result.stderr
    assert not out.exists()


@pytest.mark.serial
def test_short_output_option_is_used(tmp_path):
    """``demo.py -o DIR`` writes to DIR (it was ignored: the demo wrote to demos/output/)."""
    out = tmp_path / "x"
    result = run_script(DEMOS / "demo_dislocation_line.py", "--h", "0.3", "-o", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((out / "summary.json").read_text())["b"] > 0


def test_demo_substrate_wrinkling(mpi_tmp_path):
    """A compressed sheet on a bumpy Winkler substrate (coarse, h = 0.3): the flat substrate's
    threshold is 2 sqrt(k D) (3 % at this mesh; measured 1.3 %), and on the bump the sheet
    stays stable below it while its wrinkles away from the bump grow with the compression."""
    out = mpi_tmp_path / "substrate"
    s = run_demo("demo_substrate_wrinkling", out, "--h", "0.3")
    assert s["N_c"] == pytest.approx(s["N_c_closed_form"], rel=0.03)
    steps = s["steps"]
    assert all(step["stability"] == 0 for step in steps)
    far = [step["max_abs_w_far"] for step in steps[1:]]
    assert all(b > a for a, b in zip(far, far[1:]))
    assert far[-1] > 5 * far[0]
    assert (out / "profiles.png").exists()


@pytest.mark.slow
def test_demo_bump_disclination(mpi_tmp_path):
    """Disclinations on a bump held by a stiff foundation (h = 0.04, three relaxation steps,
    ~1 min serial): the cone-forming one moves towards the top, the saddle-forming one away,
    and Pi along each path follows the linear theory's V within 2% of its change (measured
    at the demo's full run: 0.6% and 0.3%)."""
    out = mpi_tmp_path / "bump"
    s = run_demo("demo_bump_disclination", out, "--steps", "3")
    cone, saddle = s["paths"]["cone"], s["paths"]["saddle"]
    assert cone["distance_to_top"][-1] < cone["distance_to_top"][0] - 0.1
    assert saddle["distance_to_top"][-1] > saddle["distance_to_top"][0] + 0.1
    for p in (cone, saddle):
        assert p["max_diff_to_potential"] < 0.02 * abs(p["potential_change"])
    assert (out / "bump_disclination.png").exists()


@pytest.mark.slow
def test_demo_dipole_unbinding(mpi_tmp_path):
    """A dislocation dipole on bumps below and above the critical aspect ratio (h = 0.06, three
    relaxation steps, ~35 s serial): alpha_c lies between the two; below it the pair closes
    (the collision event at the third step), above it the pair started at d = 0.3 separates;
    the forces along the paths within 4 % of the flat pair's |F_0| of the theory (measured
    2.5 %, the annuli 3-4 cells wide) and Pi's change within 3 % of the theory's E(d)
    (measured 0.1 % and 1.7 % at the full run)."""
    out = mpi_tmp_path / "unbinding"
    s = run_demo("demo_dipole_unbinding", out, "--steps", "3")
    below, above = s["paths"]["0.14"], s["paths"]["0.22"]
    assert 0.14 < s["alpha_c"] < 0.22
    assert below["reason"] == "collision" and below["separations"][-1] < 0.2
    assert above["separations"][-1] > above["separations"][0] + 0.1
    for p in (below, above):
        assert p["max_force_diff"] < 0.04
        assert abs(p["pi_change"] - p["theory_change"]) < 0.03 * abs(p["theory_change"])
    assert (out / "dipole_unbinding.png").exists()


@pytest.mark.slow
def test_demo_grain_boundary(mpi_tmp_path):
    """A symmetric tilt wall across a free sheet (h = 0.1, 74 s serial at load 7, 31 s CPU): the
    critical Burgers vector of the walls falls like 1/d, E c_c d / D within 6 % of the mean
    for d = 1, 0.5, 0.25 (measured 158.2, 151.8, 154.5: 4.2 % spread, the discretisation's; a
    threshold set by the sheet instead would change by x 4), the isolated dislocation's E c_c L
    / D far above it (241); a sheet twice as wide changes b_c by < 2 % (measured 0.4 %); with
    w held where the wall ends, 199.2, 201.2, 204.4 (2.6 %), higher than the free sheet's,
    modes away from the edges; at b = 0.002 the wall of spacing 0.5 buckles into a stable
    state, 0.25 stays flat."""
    out = mpi_tmp_path / "grain_boundary"
    s = run_demo("demo_grain_boundary", out, "--h", "0.1")
    walls = [r for r in s["walls"] if r["count"] > 1]
    values = [r["Ec_cd_over_D"] for r in walls]
    assert max(values) - min(values) < 0.06 * s["collapse_mean"]
    assert 100 < s["collapse_mean"] < 200  # of order 10^2, like an isolated dislocation's
    assert s["walls"][0]["Ec_cd_over_D"] > 1.3 * s["collapse_mean"]
    held = [r["Ec_cd_over_D"] for r in s["interior"]]
    assert max(held) - min(held) < 0.06 * s["interior_mean"]
    assert s["interior_mean"] > 1.15 * s["collapse_mean"]
    assert all(0.5 * r["spacing"] < r["mode_peak"][1] < 2.0 - 0.5 * r["spacing"]
               for r in s["interior"])
    d05 = next(r for r in walls if r["spacing"] == 0.5)
    assert s["wide_sheet_b_c"] == pytest.approx(d05["b_c"], rel=0.02)
    assert [r["flat_stable_at_b"] for r in s["walls"]] == [False, False, False, True]
    assert s["buckled_stability"] == 0 and s["buckled"]["max_abs_w"] > 0.01
    assert 0.25 < s["critical_spacing"] < 0.5
    assert (out / "grain_boundary_w.png").exists()
    assert (out / "grain_boundary_threshold.png").exists()


@pytest.mark.slow
def test_demo_dipole_annihilation(mpi_tmp_path):
    """A glide dipole (b = 0.01, r0 = 0.3) annihilates in the unit disc (default h = 0.15
    graded to 0.02, tol 2e-3, dt_max 50; ~20 s CPU serial): the run ends "empty" with one
    annihilation; the time at every separation within 2 % of the closed form with the disc's
    images (measured 0.6 %; the Dirac forces on this mesh are within 1-3 % of the exact ones,
    test_forces), the annihilation time and the measured t* within 1 % of it (measured
    +0.28 %, 778.0 vs 776.0); the infinite-sheet t* = pi r0^2 / (4 M E b^2) below both (the
    images slow the pair)."""
    out = mpi_tmp_path / "dipole"
    s = run_demo("demo_dipole_annihilation", out)
    assert s["reason"] == "empty" and [e["kind"] for e in s["events"]] == ["annihilation"]
    assert s["event_distance"] < s["capture_radius"] and len(s["times"]) >= 6
    assert s["max_time_error"] < 0.02
    assert abs(s["t_event"] - s["t_event_closed"]) < 0.01 * s["t_event_closed"]
    assert abs(s["t_star"] - s["t_star_closed"]) < 0.01 * s["t_star_closed"]
    assert s["t_star_infinite"] == pytest.approx(math.pi * 0.3**2 / (4 * 0.01**2), rel=1e-12)
    assert s["t_star_infinite"] < 0.95 * s["t_star_closed"]
    for png in ("dipole_paths.png", "dipole_separation.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.slow
def test_demo_ensemble_relaxation(mpi_tmp_path):
    """8 random dislocations (seed 3) in a free disc thin enough to buckle, the first 5 steps
    (~50 s CPU serial, most of it the ramp onto the buckled branch): the flat state is left
    for a stable buckled one at t = 0 (the "branch_switch" event), then a pair annihilates and
    one dislocation leaves at the free edge (the demo's full run: 3 annihilations, 1 exit, one
    survivor at t = 6000); the survivors fall by 2 and by 1 at those events; every accepted
    state stable; the ensemble the same on every run (seeded)."""
    out = mpi_tmp_path / "ensemble"
    s = run_demo("demo_ensemble_relaxation", out, "--max-steps", "5")
    kinds = [e["kind"] for e in s["events"]]
    assert kinds[:3] == ["branch_switch", "annihilation", "exit"] and s["reason"] == "steps"
    assert s["count"] == 8 and s["events"][0]["t"] == 0
    alive = [n for _, n in s["survivors"]]
    assert alive[0] == 8 and alive[-1] == 8 - 2 * kinds.count("annihilation") - kinds.count(
        "exit") and alive[-1] <= 5
    assert set(s["stability"]) == {0} and min(s["max_abs_w"]) > 0.05
    assert [d["site"] for d in s["initial"]][0] == pytest.approx([0.452, 0.123], abs=1e-3)
    for png in ("ensemble_paths.png", "ensemble_survivors.png"):
        assert (out / png).stat().st_size > 10_000
