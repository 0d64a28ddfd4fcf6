"""The command line (issue 10): exit codes, the output folder checked before meshing,
``--overwrite``, ``"stable"``/``"shallow"`` in the JSON, Newton failures without a traceback,
case names with a dot, coordinate pins, pictures of a flat state, and ``resume``.

Runs are in-process (``main([...])`` returns the exit status) on coarse meshes (h = 0.5).
"""

import json
import os
import pathlib
import subprocess
import sys

from mpi4py import MPI

import numpy as np
import pytest

from fvk_dolfinx import plotting
from fvk_dolfinx.__main__ import (
    EXIT_BAD_INPUT,
    EXIT_NEWTON,
    EXIT_OK,
    EXIT_OUTPUT,
    EXIT_UNSTABLE,
    main,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"

EDGE1 = """\
[case]
name = "{name}"

[geometry]
builder = "paper_plate"
case = "centre_point"
h = 0.5

[material]
E = 40.0
D = 0.01

[[defects]]
type = "edge_dislocation"
site = "centre"
burgers = [0.025, 0.0]

[supports]
pins = ["bottom_left", "bottom_right", "top_left"]
"""

FOLD = """\
[case]
name = "{name}"

[geometry]
builder = "paper_plate"
case = "line_y1"
h = 0.5

[material]
E = 40.0
D = 0.01

[[defects]]
type = "dislocation_line"
curve = "line_y1"
tangent = [1.0, 0.0]
burgers = [0.0, {b}]

[supports]
pins = {pins}

[solver]
initial = "flat"   # Newton from w = Phi = 0 gives the fold: no search needed

[output]
pictures = false
format = "{fmt}"
"""

CORNERS = '["bottom_left", "bottom_right", "top_left"]'


def write(folder: pathlib.Path, name: str, text: str) -> pathlib.Path:
    path = folder / name
    if MPI.COMM_WORLD.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    MPI.COMM_WORLD.barrier()
    return path


def fold(folder, name="fold", b=0.0005, pins=CORNERS, fmt="vtx", extra=""):
    return write(folder, f"{name}.toml",
                 FOLD.format(name=name, b=b, pins=pins, fmt=fmt) + extra)


@pytest.fixture
def no_meshing(monkeypatch):
    def refuse(*_a, **_k):
        raise AssertionError("meshing started although the run must be refused first")

    for name in ("paper_plate", "rectangle", "disc", "polygon", "from_gmsh"):
        monkeypatch.setattr(f"fvk_dolfinx.geometry.{name}", refuse)


def read_json(path: pathlib.Path) -> dict:
    return json.loads(path.read_text())


# --- stability in the JSON and the exit status --------------------------------------------------


def test_unstable_result_exits_3_and_says_so(mpi_tmp_path, capsys):
    """edge1 from the flat state only: 2 unstable directions at h = 0.5 (measured); the run
    writes the result with "stable": false, exits 3 and says what to try."""
    path = write(mpi_tmp_path, "flat.toml", EDGE1.format(name="flat")
                 + '\n[solver]\ninitial = "flat"\n')
    out = mpi_tmp_path / "out"
    assert main(["run", str(path), "-q", "-o", str(out)]) == EXIT_UNSTABLE
    s = read_json(out / "flat.json")
    assert s["stable"] is False and s["stability"] >= 1 and s["max_abs_w"] == 0.0
    assert s["shallow"] is True
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        for words in (f"{s['stability']} unstable direction", '"stable": false', "--h",
                      'initial = "shapes" or "ramp"', "amplitude"):
            assert words in err, err
    # the picture of the flat state was drawn (not warped: see test_round_off_w_is_drawn_flat)
    assert (out / "flat_w.png").is_file() and (out / "flat.png").is_file()


def test_stable_result_says_stable(mpi_tmp_path):
    out = mpi_tmp_path / "out"
    assert main(["run", str(fold(mpi_tmp_path)), "-q", "-o", str(out)]) == EXIT_OK
    s = read_json(out / "fold.json")
    assert s["stable"] is True and s["stability"] == 0 and s["shallow"] is True
    assert s["diameter"] == pytest.approx(2 * np.sqrt(2), rel=1e-4)


@pytest.mark.no_mpi
def test_round_off_w_is_drawn_flat():
    """A flat state's round-off (max|w| 6e-13 on the 2 x 2 plate) is not magnified (it was
    by 9e11 before); a real deflection still is, and says by how much."""
    x, y = np.meshgrid(np.linspace(0, 2, 5), np.linspace(0, 2, 5))
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    flat = {"points": points, "values": 6e-13 * np.sin(x.ravel() + y.ravel())}
    factor, label = plotting.warp_label(flat)
    assert factor == 1.0 and plotting.is_flat(flat)
    assert label.startswith("w flat") and "not magnified" in label
    bent = {"points": points, "values": 0.13 * np.sin(x.ravel())}
    factor, label = plotting.warp_label(bent)
    assert factor == 4.0 and label == "w scaled x4" and not plotting.is_flat(bent)
    assert plotting.warp_label(bent, warp=1.0) == (1.0, "w")


def test_newton_failure_ends_with_reason_and_advice(mpi_tmp_path, capsys):
    # bending growth Lap P = 1 curves the plate, and its stretching makes the problem
    # nonlinear from w = 0 on: one Newton iteration is not enough
    text = EDGE1.format(name="stuck").replace(
        'type = "edge_dislocation"\nsite = "centre"\nburgers = [0.025, 0.0]',
        'type = "bending_growth"\nlaplacian = 1.0')
    path = write(mpi_tmp_path, "stuck.toml",
                 text + '\n[solver]\ninitial = "flat"\nsnes = { snes_max_it = 1 }\n')
    out = mpi_tmp_path / "out"
    assert main(["run", str(path), "-q", "--no-pictures", "-o", str(out)]) == EXIT_NEWTON
    assert not (out / "stuck.json").exists()
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "no result" in err and "Newton" in err, err
        assert "try:" in err and 'initial = \\"ramp\\"' not in err, err
        assert 'initial = "ramp"' in err and "snes_max_it" in err, err


def test_far_from_shallow_is_flagged(mpi_tmp_path, capsys):
    """A fold of slope jump 2b = 2 about Y = 1: max|w| = 1.0 (measured; slopes +-1 away from
    the pinned corners, far outside FvK's small slopes) > 0.3 x the diameter 2.83."""
    out = mpi_tmp_path / "out"
    assert main(["run", str(fold(mpi_tmp_path, b=1.0)), "-q", "--no-fields", "-o",
                 str(out)]) == EXIT_OK
    s = read_json(out / "fold.json")
    assert s["shallow"] is False and s["max_abs_w"] > 0.3 * s["diameter"]
    if MPI.COMM_WORLD.rank == 0:
        assert "shallow-shell" in capsys.readouterr().err


# --- the output folder ---------------------------------------------------------------------------


@pytest.mark.no_mpi
def test_output_folder_problems_are_found_before_meshing(mpi_tmp_path, no_meshing, capsys):
    case = str(fold(mpi_tmp_path))
    comm = MPI.COMM_WORLD
    a_file = mpi_tmp_path / "a_file"
    if comm.rank == 0:
        a_file.write_text("not a folder\n")
    comm.barrier()
    assert main(["run", case, "-q", "-o", str(a_file / "sub")]) == EXIT_OUTPUT
    assert main(["run", case, "-q", "-o", str(a_file)]) == EXIT_OUTPUT
    err = capsys.readouterr().err
    if comm.rank == 0:
        assert f"is under {str(a_file)!r}, a file" in err and "is a file, not a folder" in err
    # a folder nobody can create (root writes anywhere else)
    if os.geteuid() == 0:
        bad = pathlib.Path("/proc/fvk_no_such_folder/out")
    else:
        bad = mpi_tmp_path / "locked"
        if comm.rank == 0:
            bad.mkdir()
            bad.chmod(0o500)
        comm.barrier()
    assert main(["run", case, "-q", "-o", str(bad)]) == EXIT_OUTPUT
    err = capsys.readouterr().err
    if comm.rank == 0:
        assert "cannot create the output folder" in err or "cannot write in" in err, err
    # a folder holding something else
    busy = mpi_tmp_path / "busy"
    write(busy, "notes.txt", "mine\n")
    assert main(["run", case, "-q", "-o", str(busy)]) == EXIT_OUTPUT
    if comm.rank == 0:
        assert "is not empty" in capsys.readouterr().err


def test_overwrite_removes_the_earlier_run_only(mpi_tmp_path, capsys):
    comm = MPI.COMM_WORLD
    case = str(fold(mpi_tmp_path))
    out = mpi_tmp_path / "out"
    assert main(["run", case, "-q", "-o", str(out)]) == EXIT_OK
    first = read_json(out / "fold.json")
    comm.barrier()  # every rank has read it before rank 0 rewrites it below
    assert set(first["files"]) == {"fold_w.bp", "fold_stress.bp", "fold.json"}
    # an earlier run with a picture the next run will not draw, and a user's own file
    if comm.rank == 0:
        (out / "fold_w.png").write_text("stale picture")
        (out / "notes.txt").write_text("mine")
        (out / "fold.json").write_text(json.dumps(dict(first, files=first["files"]
                                                       + ["fold_w.png"])))
    comm.barrier()
    assert main(["run", case, "-q", "-o", str(out)]) == EXIT_OUTPUT
    if comm.rank == 0:
        err = capsys.readouterr().err
        assert "holds an earlier run of 'fold'" in err and "--overwrite" in err, err
    assert main(["run", case, "-q", "--no-fields", "--overwrite", "-o", str(out)]) == EXIT_OK
    names = sorted(p.name for p in out.iterdir())
    assert names == ["fold.json", "notes.txt"], names
    assert read_json(out / "fold.json")["files"] == ["fold.json"]


# --- names and pins ----------------------------------------------------------------------------


def test_case_name_with_a_dot_keeps_its_name(mpi_tmp_path):
    for fmt, expected in (("xdmf", {"edge2.v2.xdmf", "edge2.v2.h5"}),
                          ("vtx", {"edge2.v2_w.bp", "edge2.v2_stress.bp"})):
        out = mpi_tmp_path / fmt
        case = fold(mpi_tmp_path / f"case_{fmt}", name="edge2.v2", fmt=fmt)
        assert main(["run", str(case), "-q", "-o", str(out)]) == EXIT_OK
        names = {p.name for p in out.iterdir()}
        assert names == expected | {"edge2.v2.json"}, names
        assert set(read_json(out / "edge2.v2.json")["files"]) == expected | {"edge2.v2.json"}
    xdmf = (mpi_tmp_path / "xdmf" / "edge2.v2.xdmf").read_text()
    assert "edge2.v2.h5:" in xdmf and "tmp-" not in xdmf


def test_coordinate_pins_become_vertices(mpi_tmp_path):
    """Pins at coordinates off the h = 0.5 grid (and one on an edge) are made mesh vertices;
    before, the plate refused them after meshing."""
    pins = "[[0.3, 0.0], [2.0, 0.7], [0.9, 2.0], [1.7, 1.6]]"
    out = mpi_tmp_path / "out"
    assert main(["run", str(fold(mpi_tmp_path, pins=pins)), "-q", "--no-fields", "-o",
                 str(out)]) == EXIT_OK
    s = read_json(out / "fold.json")
    assert s["stable"] and s["max_abs_w"] > 1e-4
    pinned = {k: v for k, v in s["points"].items() if k.startswith("pin")}
    assert sorted(pinned) == ["pin0", "pin1", "pin2", "pin3"], s["points"]
    assert max(abs(v) for v in pinned.values()) < 1e-12, pinned


def test_check_refuses_boundary_sources_and_prints_the_cell_estimate(mpi_tmp_path, capsys,
                                                                    no_meshing):
    text = (CASES / "disclgrowth1_a.toml").read_text().replace('site = "centre"',
                                                                'site = "top_right"')
    bad = write(mpi_tmp_path, "corner.toml", text)
    assert main(["check", str(bad)]) == EXIT_BAD_INPUT
    assert main(["run", str(bad), "-o", str(mpi_tmp_path / "o")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "wedge_disclination defects[0] sits at 'top_right' = [2.0, 2.0]" in err, err
    assert main(["check", str(CASES / "edge1.toml"), "--h", "0.3"]) == EXIT_OK
    assert main(["check", str(CASES / "edge1.toml"), "--h", "1e-6"]) == EXIT_BAD_INPUT
    assert main(["check", str(CASES / "edge1.toml"), "--h", "1e-4", "--max-cells",
                 "100000000000"]) == EXIT_OK
    out = capsys.readouterr()
    if MPI.COMM_WORLD.rank == 0:
        assert "edge1.toml: ok (edge1: paper_plate, 1 defect(s), ~1114 cells)" in out.out
        assert "would mesh about" in out.err


# --- resume -----------------------------------------------------------------------------------

CONTINUATION = """
[output]
pictures = false
fields = false

[continuation]
start = 0.0
target = 1.0
ds = 0.2
ds_max = 0.4
max_steps = {steps}
"""


def test_resume_continues_an_interrupted_path(mpi_tmp_path, capsys):
    """edge1 in the strength 0 -> 1 (h = 0.5): the flat path bifurcates at lam ~0.69 and the
    branch is followed to 1. Stopped after 3 steps (before the bifurcation), then resumed with
    the full max_steps: the same path, branch and end state as an uninterrupted run."""
    full = write(mpi_tmp_path / "full", "cont.toml", EDGE1.format(name="cont")
                 + CONTINUATION.format(steps=40))
    short = write(mpi_tmp_path / "short", "cont.toml", EDGE1.format(name="cont")
                  + CONTINUATION.format(steps=2))
    a, b = mpi_tmp_path / "a", mpi_tmp_path / "b"
    assert main(["run", str(full), "-q", "-o", str(a)]) == EXIT_OK
    assert main(["resume", str(full), "-q", "-o", str(b)]) == EXIT_OUTPUT  # nothing yet
    if MPI.COMM_WORLD.rank == 0:
        assert "nothing to resume" in capsys.readouterr().err
    assert main(["run", str(short), "-q", "-o", str(b)]) == EXIT_OK
    cut = read_json(b / "cont.json")
    assert cut["continuation"]["status"] == "max_steps" and cut["continuation"]["branch"] is None
    assert main(["resume", str(full), "-q", "-o", str(b)]) == EXIT_OK
    sa, sb = read_json(a / "cont.json"), read_json(b / "cont.json")
    assert sa["continuation"]["bifurcations"] and sa["continuation"]["branch"] is not None
    assert sb["continuation"] == sa["continuation"]
    assert sb["lam"] == sa["lam"] == 1.0
    assert sb["max_abs_w"] == pytest.approx(sa["max_abs_w"], rel=1e-8) and sa["max_abs_w"] > 0.05
    assert sb["pi"] == pytest.approx(sa["pi"], rel=1e-8)
    assert sb["stable"] and sa["stable"]
    for table in ("cont_path.csv", "cont_branch.csv"):
        rows_a = (a / table).read_text().splitlines()
        rows_b = (b / table).read_text().splitlines()
        assert len(rows_a) == len(rows_b) and rows_a[0] == rows_b[0], table
    assert set(sb["files"]) == set(sa["files"]) and "cont_path.csv" in sb["files"]
    # resume of a case without [continuation] is a bad command
    plain = fold(mpi_tmp_path)
    assert main(["resume", str(plain), "-q", "-o", str(b)]) == EXIT_BAD_INPUT


@pytest.mark.serial
def test_exit_codes_of_the_program(mpi_tmp_path):
    """The exit status as the shell sees it (a subprocess: serial only)."""
    def run(*args):
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        return subprocess.run([sys.executable, "-m", "fvk_dolfinx", *args], env=env,
                              capture_output=True, text=True, timeout=300)

    ok = run("check", str(CASES / "edge1.toml"))
    assert ok.returncode == EXIT_OK, ok.stderr
    assert "exit status:" in run("run", "--help").stdout
    bad = run("run", str(CASES / "edge1.toml"), "--h", "-1")
    assert bad.returncode == EXIT_BAD_INPUT and "--h -1.0 is not allowed" in bad.stderr
    a_file = mpi_tmp_path / "f"
    a_file.write_text("x")
    out = run("run", str(CASES / "edge1.toml"), "-o", str(a_file / "sub"))
    assert out.returncode == EXIT_OUTPUT and "Traceback" not in out.stderr, out.stderr
