"""Relaxation of defects that survives the interesting part (issue 25; forces.md §11, §12).

Free discs (R = 1, E = 1, w clamped with D = 1: flat, as in test_forces): two opposite cored
dislocations gliding into each other, a cored dislocation driven to the free edge, a Dirac one
with a tiny margin, a cored disclination relaxing into a growth field that screens it exactly;
the annulus shrinks on the way, the path ends with a named event, every step kept, and a rising
energy is flagged. The reference for the forces on the way is the derivative of the discrete
energy (test_forces.energy_derivative_force).
"""

import csv
import json
import math
import warnings

import numpy as np
import pytest
from test_forces import energy_derivative_force, image_force, say

from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.defects import (
    EdgeDislocation,
    StretchingGrowth,
    WedgeDisclination,
    core_kernel,
)
from fvk_dolfinx.geometry import Segment, disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.solvers.newton import NewtonError

B, RC = 0.01, 0.04
SNES = {"snes_rtol": 1e-10}


def recording_solve(defects, record):
    """A solve that also records the derivative of the discrete energy of each cored defect."""

    def solve(plate, start):
        state = plate.solve(start, snes_options=SNES)
        record.append([energy_derivative_force(state, d) for d in defects])
        return state

    return solve


def check_rows_and_files(comm, path, tmp, moving):
    """Every step is in the table, the CSV (rewritten per step) and the JSON summary."""
    pis = [r["pi"] for r in path.rows]
    rises = [k for k in range(1, len(pis)) if pis[k] - pis[k - 1] > 1e-9 * abs(pis[k])]
    assert path.energy_rises == rises and path.energy_rose == bool(rises)
    assert [r["energy_rose"] for r in path.rows] == [int(k in rises) for k in range(len(pis))]
    with open(tmp / "path.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(path.rows)
    assert [int(r["energy_rose"]) for r in table] == [r["energy_rose"] for r in path.rows]
    for i in moving:
        assert f"r1{i}" in table[0] and f"Fx{i}" in table[0]
    path.write_json(comm, tmp / "path.json")
    summary = json.loads((tmp / "path.json").read_text())
    assert summary["reason"] == path.reason and summary["energy_rose"] == path.energy_rose
    assert summary["event"] == path.event and summary["steps"] == len(path.rows) - 1


@pytest.mark.slow
def test_approaching_dislocations_collide(comm, mpi_tmp_path):
    """The issue's first reproduction: two opposite cored dislocations (b = 0.01, r_c = 0.04)
    at x = -0.3, 0.3 glide into each other. The annulus shrinks from (0.16, 0.24) and the path
    ends with the event "collision" of defects 0 and 1 at the force's limit (8 r_c plus three
    cells: 0.361), every step written; the energy falls at every step; each step's annulus
    force is within 1% of the derivative of the discrete energy (measured <= 3.4e-3; in the
    issue the path was lost to a ValueError at separation 0.18)."""
    geo = disc(comm, radius=1.0, h=0.15, curves={"track": Segment((-0.4, 0.0), (0.4, 0.0))},
               refine={"track": (RC / 4, 0.2)})
    defects = [EdgeDislocation((-0.3, 0.0), (B, 0.0), core_radius=RC),
               EdgeDislocation((0.3, 0.0), (-B, 0.0), core_radius=RC)]
    plate = FvKPlate(geo, Material(1.0, 1.0), defects, edges={"boundary": "clamped"})
    exact = []
    path = relax_defects(plate, [0, 1], mobility=1000.0, max_step=0.05, margin=0.0, steps=20,
                         solve=recording_solve(defects, exact), csv_path=mpi_tmp_path / "path.csv")
    gaps = [r["x1"] - r["x0"] for r in path.rows]
    errors = [max(abs(r[f"Fx{i}"] - e[i][0]) / abs(e[i][0]) for i in (0, 1))
              for r, e in zip(path.rows, exact, strict=True)]
    say(comm, f"\n[collision] {path.reason} {path.event['distance']:.4f}: separations "
        f"{np.round(gaps, 4).tolist()}, annuli r2 {[round(r['r20'], 4) for r in path.rows]}, "
        f"errors {np.round(errors, 5).tolist()}")
    assert path.reason == "collision" and path.event["defects"] == [0, 1]
    assert path.event["cause"] == "force"
    assert math.isclose(path.event["distance"], gaps[-1], rel_tol=1e-4)
    assert 8 * RC < gaps[-1] < 8 * RC + 0.05 and len(path.rows) >= 3
    assert np.all(np.diff(gaps) < 0) and not path.energy_rose
    assert max(errors) < 0.01 and path.rows[-1]["r20"] < path.rows[0]["r20"]
    check_rows_and_files(comm, path, mpi_tmp_path, [0, 1])


def test_cored_defect_driven_to_the_edge(comm, mpi_tmp_path):
    """The issue's second reproduction: a cored dislocation (r_c = 0.04) at x = 0.6 glides to the
    free edge of the disc (its image attracts it). With margin 0 the path ends with "boundary"
    at the force's limit, 4 r_c plus three cells (of 0.013 here: 5.0 r_c) from the edge (the
    issue lost it at 0.062 from the edge with r_c = 0.02); every step's force within 1% of the
    derivative of the discrete energy (measured <= 2e-3; the Dirac closed form differs by the
    core, printed).
    With margin 0.3 the last step is shortened to end at the margin (within 1e-6)."""
    geo = disc(comm, radius=1.0, h=0.15, curves={"track": Segment((0.5, 0.0), (0.97, 0.0))},
               refine={"track": (RC / 4, 0.2)})
    defect = EdgeDislocation((0.6, 0.0), (B, 0.0), core_radius=RC)
    plate = FvKPlate(geo, Material(1.0, 1.0), [defect], edges={"boundary": "clamped"})
    exact = []
    path = relax_defects(plate, [0], mobility=3000.0, max_step=0.05, margin=0.0, steps=20,
                         solve=recording_solve([defect], exact),
                         csv_path=mpi_tmp_path / "path.csv")
    x = np.array([r["x0"] for r in path.rows])
    errors = [abs(r["Fx0"] - e[0][0]) / abs(e[0][0]) for r, e in zip(path.rows, exact,
                                                                        strict=True)]
    say(comm, f"\n[edge] {path.reason}: x {np.round(x, 4).tolist()}, errors "
        f"{np.round(errors, 5).tolist()}, Dirac closed form "
        f"{[float(image_force((v, 0.0), (B, 0.0))[0]) for v in x]}, forces "
        f"{[r['Fx0'] for r in path.rows]}")
    assert path.reason == "boundary" and path.event["defects"] == [0]
    assert 4 * RC < path.event["distance"] < 5.5 * RC
    assert math.isclose(path.event["distance"], 1.0 - x[-1], rel_tol=1e-3)
    assert max(errors) < 0.01 and np.all(np.diff(x) > 0) and not path.energy_rose
    check_rows_and_files(comm, path, mpi_tmp_path, [0])
    defect.site = (0.6, 0.0)
    path = relax_defects(plate, [0], mobility=3000.0, max_step=0.05, margin=0.3, steps=20,
                         solve=lambda p, s: p.solve(s, snes_options=SNES))
    assert path.reason == "boundary" and path.event["cause"] == "margin"
    assert abs(path.event["distance"] - 0.3) < 1e-6 and abs(path.rows[-1]["x0"] - 0.7) < 1e-5


def test_dirac_defect_to_the_edge_with_a_tiny_margin(comm, mpi_tmp_path):
    """A Dirac dislocation rebuilt each step (factory), margin 1e-9 (in the issue: a
    ZeroDivisionError, no cell within r2): the path ends with "boundary" (the force's limit,
    four cells from the edge), every step kept; its Pi carries the mesh noise of the Dirac
    core (issue 16), and the steps where it rose are flagged in the result, the CSV and the
    JSON; the forces stay within 5% of the closed form (measured <= 1.6%)."""
    geo = disc(comm, radius=1.0, h=0.1, curves={"track": Segment((0.5, 0.0), (0.999, 0.0))},
               refine={"track": (0.01, 0.2)})

    def factory(defects):
        return FvKPlate(geo, Material(1.0, 1.0), defects, edges={"boundary": "clamped"})

    path = relax_defects(factory, [0], defects=[EdgeDislocation((0.6, 0.0), (B, 0.0))],
                         mobility=3000.0, max_step=0.05, margin=1e-9, steps=30,
                         csv_path=mpi_tmp_path / "path.csv")
    x = np.array([r["x0"] for r in path.rows])
    errors = [abs(r["Fx0"] - image_force((r["x0"], r["y0"]), (B, 0.0))[0])
              / image_force((r["x0"], r["y0"]), (B, 0.0))[0] for r in path.rows]
    say(comm, f"\n[Dirac edge] {path.reason} at {path.event['distance']:.4f}: x "
        f"{np.round(x, 4).tolist()}, errors {np.round(errors, 4).tolist()}, Pi rose at "
        f"{path.energy_rises}")
    assert path.reason == "boundary" and path.event["cause"] == "force"
    assert 0.0 < path.event["distance"] < 0.06 and max(errors) < 0.05
    check_rows_and_files(comm, path, mpi_tmp_path, [0])


@pytest.mark.slow
def test_relaxation_into_a_screening_growth(comm):
    """A cored disclination (Om = 0.1, core a = 0.05) and a stretching growth
    ``Lap Q = -Om g_a(x - c)`` that screens it exactly at c = (0.2, 0.1) (there Pi = 0, its
    minimum): from c - (0.08, 0) a slow flow converges to c (within 1e-3; Pi falls at every step
    to below 1e-3 of its start), the growth's force being the whole pull; a flow whose steps
    overshoot the minimum (mobility x 5) is flagged: Pi rose."""
    a, om, c = 0.05, 0.1, np.array([0.2, 0.1])
    geo = disc(comm, radius=1.0, h=0.15, points={"c": tuple(c)}, refine={"c": (a / 4, 0.3)})
    start = tuple(c - (0.08, 0.0))
    defect = WedgeDisclination(start, om, core_radius=a)
    growth = StretchingGrowth(lambda x: -om * core_kernel(x, c, a))
    plate = FvKPlate(geo, Material(1.0, 1.0), [defect, growth], edges={"boundary": "clamped"})

    def solve(p, s):
        return p.solve(s, snes_options=SNES)

    slow = relax_defects(plate, [0], mobility=500.0, max_step=0.05, tol=2e-7, margin=0.0,
                         steps=12, solve=solve)
    end = slow.positions(0)[-1]
    pis = [r["pi"] for r in slow.rows]
    say(comm, f"\n[screening] slow: {slow.reason} after {len(slow.rows) - 1} steps at "
        f"{end.tolist()}, Pi {pis[0]:.3e} -> {pis[-1]:.3e}")
    assert slow.reason == "converged" and np.linalg.norm(end - c) < 1e-3
    assert not slow.energy_rose and pis[-1] < 1e-3 * pis[0]
    defect.site = start
    fast = relax_defects(plate, [0], mobility=2500.0, max_step=0.05, tol=2e-7, margin=0.0,
                         steps=6, solve=solve)
    say(comm, f"[screening] fast: {fast.reason}, x {np.round(fast.positions(0)[:, 0], 4)}, "
        f"Pi rose at {fast.energy_rises}")
    assert fast.energy_rose and fast.energy_rises == [
        r["step"] for r in fast.rows if r["energy_rose"]]


def test_bad_arguments_and_limits(comm):
    """Refusals naming the bad value: negative or non-finite margins, mobilities, max_step, tol,
    steps < 1, no moving defect; a start where the force cannot be measured (a core 4.2 r_c from
    the edge, inside its force's limit); a plate built with a core closer than 5 r_c to the
    boundary warns (rank 0)."""
    geo = disc(comm, radius=1.0, h=0.1, points={"o": (0.3, 0.0), "near": (1 - 4.2 * RC, 0.0)},
               refine={"o": (RC / 4, 0.2), "near": (RC / 4, 0.2)})
    plate = FvKPlate(geo, Material(1.0, 1.0), [EdgeDislocation("o", (B, 0.0), core_radius=RC)],
                     edges={"boundary": "clamped"})
    for kwargs, what in (({"margin": -0.1}, "margin = -0.1"), ({"margin": math.nan}, "margin"),
                         ({"margin": math.inf}, "margin = inf"),
                         ({"mobility": math.inf}, "mobility = inf"),
                         ({"mobility": 0.0}, "mobility = 0.0"), ({"max_step": -1.0}, "max_step"),
                         ({"tol": math.nan}, "tol = nan"), ({"steps": 0}, "steps = 0")):
        with pytest.raises(ValueError, match=what):
            relax_defects(plate, [0], **kwargs)
    with pytest.raises(ValueError, match="names no defect"):
        relax_defects(plate, [])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        near = FvKPlate(geo, Material(1.0, 1.0),
                        [EdgeDislocation("near", (B, 0.0), core_radius=RC)],
                        edges={"boundary": "clamped"})
    if comm.rank == 0:
        assert any("less than 5 r_c" in str(w.message) for w in caught)
    with pytest.raises(ValueError, match="the path cannot start: .*no annulus for its force"):
        relax_defects(near, [0])


def test_solver_failure_and_unresolved_site_end_the_path(comm):
    """A Newton failure at step 2 ends the path with "solve_failed", the two steps before it kept
    and the last good state returned; a move of a cored defect out of its refined zone (the
    mesh cannot resolve the core there) ends it with "mesh", the defect left where it was."""
    geo = disc(comm, radius=1.0, h=0.1, points={"o": (0.3, 0.0)}, refine={"o": (RC / 4, 0.12)})
    defect = EdgeDislocation("o", (B, 0.0), core_radius=RC)
    plate = FvKPlate(geo, Material(1.0, 1.0), [defect], edges={"boundary": "clamped"})
    calls = []

    def failing(p, start):
        calls.append(1)
        if len(calls) == 3:
            raise NewtonError(-3, 7, 1.0, [1.0], "a test")
        return p.solve(start, snes_options=SNES)

    path = relax_defects(plate, [0], mobility=1000.0, max_step=0.01, margin=0.0, steps=5,
                         solve=failing)
    assert path.reason == "solve_failed" and len(path.rows) == 2
    assert "Newton failed" in path.event["message"] and path.state is not None
    defect.site = (0.3, 0.0)
    path = relax_defects(plate, [0], mobility=1e6, max_step=0.3, margin=0.0, steps=3,
                         solve=lambda p, s: p.solve(s, snes_options=SNES))
    say(comm, f"\n[mesh event] {path.reason}: {path.event['message'][:120]}")
    assert path.reason == "mesh" and path.event["defects"] == [0]
    assert tuple(defect.site) == (path.rows[-1]["x0"], path.rows[-1]["y0"])


NEAR_EDGE_CASE = """
[case]
name = "near_edge"

[geometry]
builder = "rectangle"
size = [1.0, 1.0]
h = 0.1
points = { o = [0.97, 0.3], c = [0.3, 0.5] }
refine = { o = [0.02, 0.2], c = [0.02, 0.2] }

[material]
E = 1.0
D = 1.0

[[defects]]
type = "edge_dislocation"
site = "o"
burgers = [0.01, 0.0]

[[defects]]
type = "wedge_disclination"
site = "c"
angle = 0.01

[[defects]]
type = "stretching_growth"
laplacian = 0.5

[supports]
pins = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
"""


def test_case_json_says_why_a_force_is_not_computed(mpi_tmp_path):
    """A case whose Dirac dislocation sits 0.03 from the edge (closer than the four cells its
    force needs on this mesh): the summary JSON carries "not computed: <reason>" naming the
    defect and the boundary, never a number; with the dislocation moved inside, the list of
    forces (with the growth's terms) is written."""
    from test_cases import write_case

    from fvk_dolfinx import cases

    case = cases.load_case(write_case(mpi_tmp_path, NEAR_EDGE_CASE))
    summary = cases.run_case(case, output=mpi_tmp_path / "near", quiet=True, pictures=False,
                             fields=False)
    forces = summary["defect_forces"]
    assert isinstance(forces, str) and forces.startswith("not computed: ")
    assert "defect 0" in forces and "the boundary is at distance 0.03" in forces
    inside = cases.load_case(write_case(mpi_tmp_path, NEAR_EDGE_CASE.replace(
        "o = [0.97, 0.3]", "o = [0.75, 0.3]"), name="inside.toml"))
    summary = cases.run_case(inside, output=mpi_tmp_path / "inside", quiet=True,
                             pictures=False, fields=False)
    assert [f["index"] for f in summary["defect_forces"]] == [0, 1]
    assert all(np.all(np.isfinite(f["force"])) for f in summary["defect_forces"])
