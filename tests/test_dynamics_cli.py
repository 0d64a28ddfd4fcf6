"""``python3 -m fvk_dolfinx resume`` of a ``[dynamics]`` case (issue 21; docs/derivations/
dynamics.md §7): a run stopped by a small ``max_steps`` goes on from its checkpoint to the end
and its trajectory is that of an uninterrupted run; a folder without the dynamics checkpoint is
refused before meshing, naming the missing file. The resumed run is compared in the serial
pass; on 2 ranks (the checkpoint's state is stored by dof coordinates) the same resume, by the
same function (``evolve_defects(resume=True)``, which the CLI calls through
``cases.dynamics_table.run_dynamics``), is tests/test_dynamics.py's
test_resume_from_checkpoint; the refusals run on 1 and 2 ranks.
"""

import json
import math
import pathlib

from mpi4py import MPI

import pytest
from test_cli import write
from test_dynamics import DYNAMICS_CASE

from fvk_dolfinx.__main__ import EXIT_BAD_INPUT, EXIT_OK, EXIT_OUTPUT, main


# The glide dipole of tests/test_dynamics.py (b = 0.01, r0 = 0.3 in the clamped unit disc) as a
# case file; it annihilates after 4 accepted steps, the first run stops after `steps`.
def case(steps: int) -> str:
    return DYNAMICS_CASE.replace("field_times = [200.0]", f"max_steps = {steps}")


PLAIN = """
[geometry]
builder = "disc"
radius = 1.0
h = 0.5

[material]
E = 1.0
D = 1.0

[supports]
edges = { boundary = "clamped" }
"""


def rows(folder: pathlib.Path) -> list[dict]:
    """The trajectory's rows from the run's JSON (NaN for null: removed defects)."""
    data = json.loads((folder / "dyn_dynamics.json").read_text())
    return [{k: math.nan if v is None else v for k, v in r.items()} for r in data["rows"]]


def close(a: float, b: float, tol: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol * max(1.0, abs(b))


# 7.5 s CPU, 10 s of wall on 2 ranks: two whole trajectories (the uninterrupted run and the
# stopped one resumed), whose parallel content test_dynamics.py's resume test checks already.
@pytest.mark.serial(reason="the resume of a dynamics run that tests/test_dynamics.py::"
                           "test_resume_from_checkpoint checks on 2 ranks")
def test_resume_a_dynamics_run(mpi_tmp_path, capsys):
    """Run to the end into a; into b stop after 2 steps, then ``resume`` with max_steps 500:
    the same steps, times, positions and forces, the same annihilation event. Tolerance 1e-8
    relative: the resumed run recomputes its first equilibrium by Newton from the stored one
    (stored exactly, by dof coordinates), which may take one more Newton iteration than the
    uninterrupted run (changing the state by less than the solver's tolerance); measured 0
    serial, 7e-13 on 2 ranks (printed): the stored state already passes the convergence test."""
    full = write(mpi_tmp_path / "full", "dyn.toml", case(500))
    short = write(mpi_tmp_path / "short", "dyn.toml", case(2))
    a, b = mpi_tmp_path / "a", mpi_tmp_path / "b"
    assert main(["run", str(full), "-q", "-o", str(a)]) == EXIT_OK
    assert main(["run", str(short), "-q", "-o", str(b)]) == EXIT_OK
    cut = json.loads((b / "dyn.json").read_text())["dynamics"]
    assert cut["reason"] == "steps" and cut["survivors"] == 2 and cut["steps"] == 2
    assert main(["resume", str(full), "-q", "-o", str(b)]) == EXIT_OK
    sa = json.loads((a / "dyn.json").read_text())["dynamics"]
    sb = json.loads((b / "dyn.json").read_text())["dynamics"]
    assert sa["reason"] == sb["reason"] == "empty" and sb["survivors"] == 0
    assert [e["kind"] for e in sb["events"]] == ["annihilation"] and sa["steps"] >= 4
    assert sb["events"][0]["t"] == pytest.approx(sa["events"][0]["t"], rel=1e-8)
    ra, rb = rows(a), rows(b)
    assert len(ra) == len(rb) and [r["step"] for r in ra] == [r["step"] for r in rb]
    keys = ["t"] + [f"{q}_pair{s}" for q in ("x", "y") for s in "+-"]
    worst = max(abs(x[k] - y[k]) / max(1.0, abs(y[k])) for x, y in zip(ra, rb, strict=True)
                for k in keys if not math.isnan(y[k]))
    forces = [f"Fx_pair{s}" for s in "+-"]
    f_scale = max(abs(r[k]) for r in ra for k in forces if not math.isnan(r[k]))
    for x, y in zip(ra, rb, strict=True):
        assert all(close(x[k], y[k], 1e-8) for k in keys), (x, y)
        assert all(close(x[k] / f_scale, y[k] / f_scale, 1e-8) for k in forces)
    if MPI.COMM_WORLD.rank == 0:
        with capsys.disabled():
            print(f"\n[resume] {len(ra)} rows, largest relative difference {worst:.2e}")
        csv_b = (b / "dyn_dynamics_trajectory.csv").read_text().splitlines()
        assert len(csv_b) == len(rb) + 1
        assert (b / "dyn_dynamics_paths.png").stat().st_size > 1000


def test_resume_refusals(mpi_tmp_path, capsys):
    """Resume into an empty folder names the missing checkpoint and state file (exit 5),
    resume of a case with neither [dynamics] nor [continuation] is a bad command (exit 2)."""
    full = write(mpi_tmp_path / "full", "dyn.toml", case(500))
    c = mpi_tmp_path / "c"
    # nothing to resume: both missing files are named
    assert main(["resume", str(full), "-q", "-o", str(c)]) == EXIT_OUTPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "nothing to resume" in err and "dyn_dynamics_checkpoint.json" in err
        assert "dyn_dynamics_state.npz" in err and "dynamics checkpoint" in err
    # a case without [dynamics] or [continuation]
    plain = write(mpi_tmp_path / "plain", "plain.toml", PLAIN)
    assert main(["resume", str(plain), "-q", "-o", str(c)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "resume needs a [continuation] or [dynamics] table" in err


def test_resume_without_the_state_file(mpi_tmp_path, capsys):
    """A checkpoint whose state file was removed: resume names the state file only."""
    full = write(mpi_tmp_path / "full", "dyn.toml", case(500))
    out = mpi_tmp_path / "out"
    write(out, "dyn_dynamics_checkpoint.json", "{}")
    assert main(["resume", str(full), "-q", "-o", str(out)]) == EXIT_OUTPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        assert "dyn_dynamics_state.npz' does not exist" in err
        assert "checkpoint.json' " not in err
