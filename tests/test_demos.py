"""The demos run as tests (coarse), in-process so that they work under mpirun as well; their
summaries are checked against the paper's claims."""

import json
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
