"""Meshes graded to the defects (issue 15): refinement keeps the Geometry, Dörfler marking, the
residual indicator's loop (rates in unknowns), buckled states carried over, the [refinement]
table of case files, and 2 ranks = serial."""

import math

from mpi4py import MPI

import numpy as np
import pytest

from benchmarks.time_to_accuracy import (
    adaptive_dipole,
    dipole_geometry,
    dipole_plate,
    dipole_solve,
    edge1_geometry,
    edge1_plate,
    edge1_solve,
)
from fvk_dolfinx.adaptivity import (
    _cell_values,
    adapt,
    circle_projection,
    dorfler_mark,
    indicator,
    refine_geometry,
    total,
)
from fvk_dolfinx.cases import CaseError, load_case, run_case
from fvk_dolfinx.geometry import Circle, Segment, disc, rectangle


def say(comm, *args):
    if comm.rank == 0:
        print(*args)


def _near_centre(geo, radius=0.4):
    """Owned cells whose first vertex lies within radius of (1, 1): the same global set on any
    number of ranks (a geometric marking)."""
    msh = geo.mesh
    n = msh.topology.index_map(2).size_local
    x = msh.geometry.x[msh.geometry.dofmap[:n, 0], :2]
    return np.flatnonzero(np.linalg.norm(x - 1.0, axis=1) < radius).astype(np.int32)


def test_refinement_keeps_tags_and_names(comm):
    """A rectangle with a region, an interior curve and points, refined twice near its centre:
    areas and lengths of every named part unchanged (straight: to round-off), points still
    vertices, more cells; and the same global mesh on any number of ranks (COMM_SELF)."""
    kw = dict(h=0.25, points={"c": (1.0, 1.0), "p": (0.5, 1.5)},
              curves={"cut": Segment((0.2, 0.3), (1.7, 0.4))},
              regions={"disk": Circle((1.0, 1.0), 0.3)})
    counts = []
    for c in (comm, MPI.COMM_SELF):
        geo = rectangle(c, **kw)
        before = {"disk": geo.area("disk"), "bulk": geo.area("bulk"), "cut": geo.length("cut"),
                  **{e: geo.length(e) for e in geo.edges}}
        cells0 = geo.mesh.topology.index_map(2).size_global
        for _ in range(2):
            geo = refine_geometry(geo, _near_centre(geo))
        after = {"disk": geo.area("disk"), "bulk": geo.area("bulk"), "cut": geo.length("cut"),
                 **{e: geo.length(e) for e in geo.edges}}
        for k in before:
            assert after[k] == pytest.approx(before[k], rel=1e-12), k
        cells = geo.mesh.topology.index_map(2).size_global
        assert cells > 1.5 * cells0
        owners = [geo.vertex(n)[0] for n in ("c", "p")]
        assert all(o >= 0 for o in owners)
        counts.append(cells)
    say(comm, f"\n[refine] cells {counts}")
    assert counts[0] == counts[1]


@pytest.mark.parametrize("order", [1, 2])
def test_refining_a_disc_refines_its_boundary(comm, order):
    """Uniform refinement with the circle projection: the area error of the disc falls like
    h^2 (polygon, 4x per halving) or h^4 (curved, 16x; measured 15.5x), as for a new mesh."""
    geo = disc(comm, h=0.3, order=order)
    e0 = abs(geo.area() - math.pi)
    geo = refine_geometry(geo, boundary=circle_projection())
    e1 = abs(geo.area() - math.pi)
    say(comm, f"\n[disc order {order}] area errors {e0:.3e} -> {e1:.3e}")
    assert e0 / e1 > (3.5 if order == 1 else 13.0)


def test_dorfler_marking_is_minimal_and_global(comm):
    """The marked cells carry >= theta of eta^2, and dropping the smallest of them falls below
    (the threshold set is the minimal one up to ties); the global count is rank independent."""
    plate = dipole_plate(dipole_geometry(comm, 0.25, 2), 2)
    state = dipole_solve(plate)
    eta2 = indicator(plate, state)
    values = _cell_values(eta2)  # per owned cell, as dorfler_mark's indices
    assert comm.allreduce(float(values.min()), op=MPI.MIN) >= 0.0
    for theta in (0.3, 0.6):
        marked = dorfler_mark(eta2, theta)
        tot = total(eta2) ** 2
        s = comm.allreduce(float(values[marked].sum()), op=MPI.SUM)
        smallest = comm.allreduce(float(values[marked].min(initial=np.inf)), op=MPI.MIN)
        assert s >= theta * tot
        assert s - smallest < theta * tot
    with pytest.raises(ValueError, match="fraction = 1.5"):
        dorfler_mark(eta2, 1.5)
    plate.destroy()


@pytest.mark.convergence
def test_adaptive_dipole_reaches_the_optimal_rate():
    """P3 on the curved disc, Dörfler 0.5: the energy error falls like N^-2 (h^4, P3's optimal
    order in energy; uniform meshes: N^-1, the defects' r^2 ln r) — slope over the last three
    meshes below -1.6 (measured -1.94 from 7.4k to 20.5k unknowns in the benchmark's run),
    and the estimate eta decreases with the error (a reliable trend)."""
    comm = MPI.COMM_WORLD
    rows = adaptive_dipole(comm, 0.2, 3, 9)
    n = np.log([r["dofs"] for r in rows[-3:]])
    slope = np.polyfit(n, np.log([r["energy"] for r in rows[-3:]]), 1)[0]
    say(comm, "\n[adaptive dipole] " + "; ".join(
        f"N {r['dofs']} energy {r['energy']:.2e} eta {r['eta']:.2e}" for r in rows)
        + f"; slope {slope:.2f}")
    assert slope < -1.6
    assert rows[-1]["eta"] < 0.5 * rows[0]["eta"]


def test_adaptive_loop_two_ranks_equal_serial(comm):
    """Two steps of the loop (P2, curved dipole) on COMM_WORLD and on COMM_SELF: the same
    unknowns on each mesh (Dörfler marks the same global set) and energies to 1e-9."""
    runs = []
    for c in (comm, MPI.COMM_SELF):
        steps = adapt(dipole_geometry(c, 0.25, 2), lambda g: dipole_plate(g, 2), steps=3,
                      solve=dipole_solve, boundary=circle_projection(), transfer=False)
        runs.append([(s.dofs, s.plate.energies()["stretching"]) for s in steps])
    say(comm, f"\n[adaptive ranks] {runs}")
    for (n0, e0), (n1, e1) in zip(*runs):
        assert n0 == n1 and e0 == pytest.approx(e1, rel=1e-9)
    assert runs[0][-1][0] > runs[0][0][0]


def test_buckled_state_carried_to_refined_meshes(comm):
    """edge1 (b = 0.025, h = 0.25 start): the buckled state, interpolated onto each refined
    mesh, is Newton's start there and stays on the buckled, stable branch (max|w| > 0.1, as the
    0.13 of the paper's mesh) in few iterations (measured 3-4)."""
    steps = adapt(edge1_geometry(comm, 0.25), edge1_plate, steps=3, solve=edge1_solve)
    ws = [s.state.max_abs_deflection() for s in steps]
    its = [s.state.iterations for s in steps[1:]]
    say(comm, f"\n[adaptive edge1] max|w| {ws}, iterations {its}, "
        f"unknowns {[s.dofs for s in steps]}")
    assert all(w > 0.1 for w in ws)
    assert all(i <= 6 for i in its)
    assert steps[-1].state.stability == 0


CASE = """
[case]
name = "dipole_adaptive"
[geometry]
builder = "disc"
h = 0.3
order = 2
points = {{ a = [-0.3, 0.0], b = [0.3, 0.0] }}
[material]
E = 1.0
D = 1.0
nu = 0.15
[[defects]]
type = "wedge_disclination"
site = "a"
angle = -0.1
[[defects]]
type = "wedge_disclination"
site = "b"
angle = 0.1
[supports]
edges = {{ boundary = "clamped" }}
[solver]
degree = 2
initial = "flat"
[output]
fields = false
pictures = false
{refinement}
"""


def test_case_refinement_table(comm, mpi_tmp_path):
    """[refinement] runs the loop after the solve: the summary lists the steps, each mesh
    finer, and the final energy closer to the closed form than the first mesh's."""
    path = mpi_tmp_path / "dipole_adaptive.toml"
    if comm.rank == 0:
        path.write_text(CASE.format(refinement="[refinement]\nsteps = 3\nfraction = 0.5"))
    comm.barrier()
    case = load_case(path)
    assert case.refinement == {"indicator": "residual", "steps": 3, "fraction": 0.5,
                               "max_dofs": None}
    summary = run_case(case, comm, output=mpi_tmp_path / "out", quiet=True)
    rows = summary["search"]["refinement"]
    say(comm, f"\n[case refinement] {rows}")
    assert len(rows) == 3 and rows[0]["dofs"] < rows[1]["dofs"] < rows[2]["dofs"]
    assert rows[2]["eta"] < rows[0]["eta"]


@pytest.mark.serial
@pytest.mark.parametrize("table, message", [
    ("[refinement]\nfraction = 1.5", "fraction"),
    ("[refinement]\nsteps = 0", "steps"),
    ("[refinement]\nindicator = \"hessian\"", "indicator"),
    ("[refinement]\nmax_dof = 10", "max_dof"),
])
def test_case_refinement_refusals(tmp_path, table, message):
    path = tmp_path / "bad.toml"
    path.write_text(CASE.format(refinement=table))
    with pytest.raises(CaseError, match=message):
        load_case(path)
