"""Meshes graded to the defects (issue 15): refinement keeps the Geometry, Dörfler marking, the
residual indicator's loop (rates in unknowns), the goal-oriented indicator for max|w| (its dual
problem, its rate), buckled states carried over, the [refinement] table of case files, and
2 ranks = serial."""

import math
import pathlib

from mpi4py import MPI

import numpy as np
import pytest

from benchmarks.time_to_accuracy import (
    DIPOLE_SITES,
    adaptive_dipole,
    dipole_errors,
    dipole_geometry,
    dipole_plate,
    dipole_solve,
    edge1_geometry,
    edge1_plate,
    edge1_solve,
)
from fvk_dolfinx import compat
from fvk_dolfinx.analysis.adaptivity import (
    adapt,
    cell_values,
    dorfler_mark,
    dual_solution,
    indicator,
    predicted_ratios,
    total,
)
from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.cases import CaseError, load_case, run_case
from fvk_dolfinx.geometry import (
    Circle,
    Segment,
    SizeField,
    annulus,
    circle_projection,
    disc,
    rectangle,
    refine_geometry,
    size_field,
)
from fvk_dolfinx.state import FvKState


def say(comm, *args):
    if comm.rank == 0:
        print(*args)


def _near_centre(geo, radius=0.4):
    """Owned cells whose first vertex lies within radius of (1, 1): the same global set on any
    number of ranks (a geometric marking)."""
    msh = geo.mesh
    n = msh.topology.index_map(2).size_local
    x = msh.geometry.x[compat.geometry_dofmap(msh)[:n, 0], :2]
    return np.flatnonzero(np.linalg.norm(x - 1.0, axis=1) < radius).astype(np.int32)


def _tag_counts(tags, comm):
    """The global number of entities per tag value (owned entities only)."""
    n_owned = tags.topology.index_map(tags.dim).size_local
    values = tags.values[tags.indices < n_owned]
    return {int(v): comm.allreduce(int((values == v).sum()), op=MPI.SUM)
            for v in comm.allreduce(set(values.tolist()), op=MPI.BOR)}


def test_refinement_keeps_tags_and_names(comm, monkeypatch):
    """A rectangle with a region, an interior curve and points, refined twice near its centre:
    areas and lengths of every named part unchanged (straight: to round-off), points still
    vertices, more cells; the same global mesh and tag counts on any number of ranks
    (COMM_SELF), and no gather: on 2 ranks each rank refines and ends with about its half of
    the cells (at most 60 %; the former rank-0 refinement refined all of them on rank 0)."""
    refined_here = []  # cells each call of the Plaza refinement makes on this rank
    plaza = compat.refine_serial

    def spy(msh, edges):
        out = plaza(msh, edges)
        refined_here.append(out[0].topology.index_map(2).size_local)
        return out

    monkeypatch.setattr(compat, "refine_serial", spy)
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
        if c.size > 1:
            assert geo.mesh.topology.index_map(2).size_local < 0.6 * 2 / c.size * cells
            assert refined_here[-1] < 0.6 * 2 / c.size * cells
        counts.append((cells, _tag_counts(geo.cell_tags, c), _tag_counts(geo.facet_tags, c)))
    say(comm, f"\n[refine] cells and tag counts {counts}")
    assert counts[0] == counts[1]


@pytest.mark.parametrize("order", [1, 2])
def test_refining_a_disc_refines_its_boundary(comm, order):
    """Uniform refinement with the circle projection: the area error of the disc falls like
    h^2 (polygon, 4x per halving) or h^4 (curved, 16x; measured 15.5x), as for a new mesh;
    ``twice`` (two bisections in one call) gives 16 children per cell and the squared factor."""
    geo = disc(comm, h=0.3, order=order)
    e0 = abs(geo.area() - math.pi)
    geo = refine_geometry(geo, boundary=circle_projection())
    e1 = abs(geo.area() - math.pi)
    say(comm, f"\n[disc order {order}] area errors {e0:.3e} -> {e1:.3e}")
    assert e0 / e1 > (3.5 if order == 1 else 13.0)
    # twice: two bisections in one call, as two calls (16 children; the error of h / 4)
    coarse = disc(comm, h=0.3, order=order)
    n0 = coarse.mesh.topology.index_map(2).size_global
    all_cells = np.arange(coarse.mesh.topology.index_map(2).size_local, dtype=np.int32)
    geo2 = refine_geometry(coarse, boundary=circle_projection(), twice=all_cells)
    e2 = abs(geo2.area() - math.pi)
    say(comm, f"[disc order {order} twice] {e2:.3e}")
    assert geo2.mesh.topology.index_map(2).size_global == 16 * n0
    assert e0 / e2 > (3.5**2 if order == 1 else 13.0**2)


def test_dorfler_marking_is_minimal_and_global(comm):
    """The marked cells carry >= theta of eta^2, and dropping the smallest of them falls below
    (the threshold set is the minimal one up to ties); the global count is rank independent."""
    plate = dipole_plate(dipole_geometry(comm, 0.25, 2), 2)
    state = dipole_solve(plate)
    eta2 = indicator(plate, state)
    values = cell_values(eta2)  # per owned cell, as dorfler_mark's indices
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
    # least: at least that share of all cells, the largest first, and the Dörfler set in it
    n_cells = comm.allreduce(len(values), op=MPI.SUM)
    dorfler = dorfler_mark(eta2, 0.3)
    for least in (0.4, 0.7):
        marked = dorfler_mark(eta2, 0.3, least)
        n_marked = comm.allreduce(len(marked), op=MPI.SUM)
        left = comm.allreduce(float(np.delete(values, marked).max(initial=0.0)), op=MPI.MAX)
        assert least * n_cells <= n_marked < least * n_cells + 0.02 * n_cells  # ties: few
        assert np.isin(dorfler, marked).all()
        assert left <= comm.allreduce(float(values[marked].min()), op=MPI.MIN)
    with pytest.raises(ValueError, match="least = 2"):
        dorfler_mark(eta2, 0.3, 2)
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
    unknowns on each mesh (Dörfler marks the same global set), the same tag counts and
    energies to 1e-9; each step's phases timed."""
    runs = []
    for c in (comm, MPI.COMM_SELF):
        steps = adapt(dipole_geometry(c, 0.25, 2), lambda g: dipole_plate(g, 2), steps=3,
                      solve=dipole_solve, boundary=circle_projection(), transfer=False)
        runs.append([(s.dofs, s.plate.energies()["stretching"],
                      _tag_counts(s.geometry.facet_tags, c)) for s in steps])
        assert set(steps[0].extra) == {"plate", "transfer", "solve", "indicator", "refine"}
        assert sum(steps[0].extra.values()) == pytest.approx(steps[0].seconds, rel=0.05)
    say(comm, f"\n[adaptive ranks] {runs}")
    for (n0, e0, t0), (n1, e1, t1) in zip(*runs):
        assert n0 == n1 and e0 == pytest.approx(e1, rel=1e-9) and t0 == t1
    assert runs[0][-1][0] > runs[0][0][0]


def _remesh_dipole(c, tol):
    """The dipole (P3, curved disc from h 0.2) remeshed to the predicted sizes until the
    estimate is below tol: per step (unknowns, estimate, H1 error), and the last geometry."""
    steps = adapt(dipole_geometry(c, 0.2, 2), lambda g: dipole_plate(g, 3), steps=4,
                  solve=dipole_solve, kind="residual_h1", transfer=False, strategy="remesh",
                  tol=tol, growth=8.0,
                  mesher=lambda m: disc(c, h=0.2, points=DIPOLE_SITES, order=2, mesh_size=m))
    rows = [(s.dofs, s.eta, dipole_errors(s.plate)["h1"]) for s in steps]
    for s in steps:
        s.plate.destroy()
    return rows, steps[-1].geometry


def test_remesh_loop_reaches_the_tolerance(comm):
    """strategy "remesh" on the dipole (estimate target 1e-3): the predicted mesh reaches it in
    at most 3 solves (measured 2: 1952 -> 6746 unknowns, estimate 5.72e-4 where 0.8e-3 was
    aimed at), the H1 error of Phi is within the target (measured 7.42e-4: the estimate's
    effectivity eta / error is 0.70-0.77 on these meshes), the remeshed Geometry has the names,
    tags, defect vertices and curved boundary of a fresh mesh (area pi and length 2 pi to the
    P2 boundary's error, ~1e-6 at these sizes; 1e-5 asserted), and 2 ranks build the same meshes
    as one (the same unknowns, the estimates to 1e-8; the H1 errors to 1e-6: an error of 7e-4
    relative carries the solve's round-off 1e-11 magnified 1/7e-4 times, measured 2.3e-8)."""
    tol = 1e-3
    runs = []
    for c in (comm, MPI.COMM_SELF) if comm.size > 1 else (comm,):
        rows, geo = _remesh_dipole(c, tol)
        runs.append(rows)
        assert len(rows) <= 3 and rows[-1][1] <= tol < rows[-2][1]
        assert rows[-1][2] <= tol
        assert rows[-1][0] > 2 * rows[0][0]
        fresh = dipole_geometry(c, 0.2, 2)
        assert (geo.regions, geo.edges, geo.curves) == (fresh.regions, fresh.edges, fresh.curves)
        assert set(geo.points) == set(DIPOLE_SITES)
        assert all(geo.vertex(n)[0] >= 0 for n in DIPOLE_SITES)
        assert compat.coordinate_degree(geo.mesh) == 2
        assert geo.area() == pytest.approx(math.pi, rel=1e-5)
        assert geo.length("boundary") == pytest.approx(2 * math.pi, rel=1e-5)
    say(comm, f"\n[remesh] {runs}")
    for a, b in zip(runs[0], runs[-1], strict=True):
        assert a[0] == b[0] and a[1] == pytest.approx(b[1], rel=1e-8)
        assert a[2] == pytest.approx(b[2], rel=1e-6)


def test_predicted_sizes_equidistribute(comm):
    """predicted_ratios against its closed form: with one exponent s everywhere, the
    equidistributed target per cell is t = (tol^2 / S)^(1 / (2 - 2/s)) with S = sum eta_K^(2/s)
    (then sqrt(N(t)) t = tol, N(t) = sum rho_K^-2); the predicted estimate is tol to the
    bisection's 1e-9, every new cell's estimate eta_K rho_K^s is t, and with a growth cap the
    new cell count is growth times the old (to 1e-9) and the estimate above tol."""
    plate = dipole_plate(dipole_geometry(comm, 0.3, 2), 2)
    eta2 = indicator(plate, dipole_solve(plate), "residual_h1")
    eta = np.sqrt(cell_values(eta2))
    cells = comm.allreduce(len(eta), op=MPI.SUM)
    s, tol = 3.0, 1e-3
    S = comm.allreduce(float(np.sum(eta ** (2 / s))), op=MPI.SUM)
    t = (tol**2 / S) ** (1 / (2 - 2 / s))
    rho, estimate = predicted_ratios(plate, eta2, "residual_h1", tol, order=s, point_order=s,
                                     growth=1e6, clamp=(1e-9, 1e9))
    assert estimate == pytest.approx(tol, rel=1e-9)
    assert eta * rho**s == pytest.approx(np.full(len(eta), t), rel=1e-8)
    rho, estimate = predicted_ratios(plate, eta2, "residual_h1", 1e-6, growth=4.0)
    assert comm.allreduce(float(np.sum(rho**-2.0)), op=MPI.SUM) == pytest.approx(4 * cells,
                                                                                 rel=1e-9)
    assert estimate > 1e-6
    plate.destroy()


def test_remesh_refusals(comm):
    """Bad parameters of the remeshing path raise a ValueError naming them, on every rank."""
    geo = disc(comm, h=0.5, points=DIPOLE_SITES)

    def run(**kw):
        adapt(geo, lambda g: dipole_plate(g, 2), **kw)

    mesher = lambda m: disc(comm, h=0.5, mesh_size=m)  # noqa: E731
    for kw, message in (({"strategy": "bisect"}, "strategy 'bisect' is not known"),
                        ({"strategy": "remesh", "tol": 1e-3}, "needs mesher"),
                        ({"strategy": "remesh", "mesher": mesher}, "tol = None"),
                        ({"strategy": "remesh", "mesher": mesher, "tol": -1.0}, "tol = -1.0"),
                        ({"strategy": "remesh", "mesher": mesher, "tol": 1e-3, "growth": 1.0},
                         "growth = 1.0"),
                        ({"strategy": "remesh", "mesher": mesher, "tol": 1e-3, "safety": 0.0},
                         "safety = 0.0"),
                        ({"strategy": "remesh", "mesher": mesher, "tol": 1e-3, "least": 0.3},
                         "options of strategy 'refine'")):
        with pytest.raises(ValueError, match=message):
            run(**kw)
    n = geo.mesh.topology.index_map(2).size_local
    with pytest.raises(ValueError, match="one ratio per owned cell"):
        size_field(geo, np.ones(n + 1))
    with pytest.raises(ValueError, match="finite and positive"):
        size_field(geo, np.zeros(n))
    tri = np.array([[[-2.0, -2.0], [2.0, -2.0], [0.0, 2.0]]])
    with pytest.raises(ValueError, match="sizes finite and positive"):
        disc(comm, h=0.5, mesh_size=SizeField(tri, np.array([[0.1, -0.1, 0.1]])))
    with pytest.raises(ValueError, match="values \\(n, 3\\)"):
        disc(comm, h=0.5, mesh_size=SizeField(tri, np.ones((1, 2))))
    # a field that covers the disc: the size where it is below h (0.05 here: ~4x the cells)
    coarse = disc(comm, h=0.2).mesh.topology.index_map(2).size_global
    fine = disc(comm, h=0.2, mesh_size=SizeField(tri, np.full((1, 3), 0.1)))
    assert fine.mesh.topology.index_map(2).size_global > 3 * coarse
    # a plate with a hole keeps it (meshed: the area is the disc's, to the chords' ~2e-3)
    holed = annulus(comm, h=0.2, mesh_size=SizeField(tri, np.full((1, 3), 0.1)))
    assert list(holed.holes) == ["inner"] and holed.area() == pytest.approx(math.pi, rel=1e-2)


def test_buckled_state_carried_to_refined_meshes(comm):
    """edge1 (b = 0.025, h = 0.25 start): the buckled state, interpolated onto each refined
    mesh, is Newton's start there and stays on the buckled, stable branch (max|w| > 0.1, as the
    0.13 of the paper's mesh) in few iterations (measured 3-4), fewer than a cold start on the
    last mesh (its buckling mode, then Newton: measured 5), to the same state; the loop stops
    where ``until`` says."""
    steps = adapt(edge1_geometry(comm, 0.25), edge1_plate, steps=5, solve=edge1_solve,
                  until=lambda s: s.dofs > 1000)
    ws = [s.state.max_abs_deflection() for s in steps]
    its = [s.state.iterations for s in steps[1:]]
    cold = buckled_state(steps[-1].plate, 1.0, signs=(1,), log=lambda m: None)[0]
    say(comm, f"\n[adaptive edge1] max|w| {ws}, iterations {its}, cold {cold.iterations}, "
        f"unknowns {[s.dofs for s in steps]}")
    assert steps[-1].dofs > 1000 and all(s.dofs <= 1000 for s in steps[:-1])
    assert all(w > 0.1 for w in ws)
    assert all(i <= 6 for i in its) and its[-1] < cold.iterations
    assert cold.max_abs_deflection() == pytest.approx(ws[-1], rel=1e-8)
    assert steps[-1].state.stability == 0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_peak_deflection_between_nodes(comm, sign):
    """A quadratic w (exact in P2) whose peak lies between the nodes: peak_deflection finds
    its value to 1e-8 and its place to 1e-4, where the nodal maximum misses the value by more
    than 1e-4 (so the search is what finds it); either sign of w."""
    plate = edge1_plate(edge1_geometry(comm, 0.3), 2)
    x0 = (1.137, 0.711)
    plate.u.sub(0).interpolate(
        lambda x: sign * (10.0 - (x[0] - x0[0]) ** 2 - 2.0 * (x[1] - x0[1]) ** 2))
    state = FvKState(plate, plate.u.copy(), 1.0)
    value, point = state.peak_deflection()
    nodal = state.max_abs_deflection()
    say(comm, f"\n[peak] {value:.12f} at {point}, nodal {nodal:.6f}")
    assert value == pytest.approx(10.0, abs=1e-8)
    assert np.linalg.norm(point - x0) < 1e-4
    assert 10.0 - nodal > 1e-4
    plate.destroy()


def test_dual_solution_is_the_adjoint(comm):
    """The dual states of w at two points a, b of edge1's buckled state (h 0.3, P2): Maxwell-
    Betti reciprocity z_a.w(b) = z_b.w(a) to 1e-9 relative (the Jacobian is symmetric and the
    point loads act where they were put), and z_a.w(a) > 0 (a stable state's w-Schur
    complement is positive definite)."""
    plate = edge1_plate(edge1_geometry(comm, 0.3), 2)
    state = edge1_solve(plate)
    a, b = np.array([0.73, 0.41]), np.array([1.52, 1.37])
    za, zb = (dual_solution(plate, state, p).sub(0).collapse() for p in (a, b))
    zab = FvKState(plate, state.u, state.lam).evaluate(za, [b])[0]
    zba = FvKState(plate, state.u, state.lam).evaluate(zb, [a])[0]
    zaa = FvKState(plate, state.u, state.lam).evaluate(za, [a])[0]
    say(comm, f"\n[dual] z_a(b) {zab:.12e} z_b(a) {zba:.12e} z_a(a) {zaa:.6e}")
    assert zab == pytest.approx(zba, rel=1e-9)
    assert zaa > 0.0 and abs(zab) > 1e-6 * zaa
    plate.destroy()


@pytest.fixture(scope="module")
def edge1_peak():
    """max|w| of edge1 from goal-adaptive P3, 5 refinements from h 0.1 (26300 unknowns;
    measured 1.1e-6 from the benchmark's reference at 2e5 unknowns)."""
    steps = adapt(edge1_geometry(MPI.COMM_WORLD, 0.1), lambda g: edge1_plate(g, 3), steps=6,
                  solve=edge1_solve, kind="max_deflection")
    return steps[-1].state.peak_deflection()[0]


@pytest.mark.slow
def test_goal_estimate_predicts_the_error_of_max_deflection(comm, edge1_peak):
    """The dual-weighted residual of max|w| on edge1's buckled state is the error itself, sign
    included: within 10 % of (reference - max|w|_h) for P2 at h 0.1 and P3 at h 0.2 (measured
    effectivities 1.03 and 1.07; errors 9.2e-4 and -3.1e-4, 300-800 x the reference's own)."""
    reference = edge1_peak
    for degree, h in ((2, 0.1), (3, 0.2)):
        plate = edge1_plate(edge1_geometry(comm, h), degree)
        state = edge1_solve(plate)
        eta = indicator(plate, state, "max_deflection")
        error = reference - state.peak_deflection()[0]
        say(comm, f"\n[goal estimate P{degree} h {h}] error {error:.4e} estimate "
            f"{eta.estimate:.4e} bound {total(eta):.4e}")
        assert eta.estimate == pytest.approx(error, rel=0.1)
        assert total(eta) >= abs(eta.estimate)
        plate.destroy()


@pytest.mark.slow
def test_goal_adaptive_rate_on_edge1(comm, edge1_peak):
    """Goal-oriented P3 adaptivity for max|w| on edge1 (from h 0.2): the bound sum_K |eta_K|
    falls like N^-2 (P3's optimal order for a point value, h^2 x h^2: slope over the last
    three meshes below -1.5, measured -1.73; the benchmark's error of max|w| falls like N^-2.27
    to 6.5e4 unknowns), and the error of max|w| falls below a tenth of the first mesh's."""
    reference = edge1_peak
    steps = adapt(edge1_geometry(comm, 0.2), lambda g: edge1_plate(g, 3), steps=6,
                  solve=edge1_solve, kind="max_deflection")
    rows = [(s.dofs, s.eta, abs(s.state.peak_deflection()[0] - reference)) for s in steps]
    slope = np.polyfit(np.log([r[0] for r in rows[-3:]]), np.log([r[1] for r in rows[-3:]]),
                       1)[0]
    say(comm, "\n[goal edge1] " + "; ".join(f"N {n} bound {e:.2e} err {d:.2e}"
                                             for n, e, d in rows) + f"; slope {slope:.2f}")
    assert slope < -1.5
    assert rows[-1][2] < 0.1 * rows[0][2]


def test_goal_indicator_two_ranks_equal_serial(comm):
    """The goal-oriented indicator of edge1's buckled state (h 0.3, P2) on COMM_WORLD and
    COMM_SELF: the same estimate to 1e-8 and the same number of marked cells."""
    out = []
    for c in (comm, MPI.COMM_SELF):
        plate = edge1_plate(edge1_geometry(c, 0.3), 2)
        state = edge1_solve(plate)
        eta = indicator(plate, state, "max_deflection")
        marked = c.allreduce(len(dorfler_mark(eta, 0.5)), op=MPI.SUM)
        out.append((total(eta), marked))
        plate.destroy()
    say(comm, f"\n[goal ranks] {out}")
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-8)
    assert out[0][1] == out[1][1]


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


@pytest.mark.slow
@pytest.mark.serial
def test_shipped_goal_adaptive_case(tmp_path, edge1_peak):
    """cases/edge1_adaptive.toml (P3 from h 0.2, six meshes graded for max|w|): the peak of w
    within 1e-4 relative of the reference (measured 5.6e-5 at 9938 unknowns), the goal's bound
    decreasing on every mesh, stable."""
    case = load_case(pathlib.Path(__file__).parents[1] / "cases" / "edge1_adaptive.toml")
    summary = run_case(case, MPI.COMM_SELF, output=tmp_path / "out", quiet=True, fields=False,
                       pictures=False)
    rows = summary["search"]["refinement"]
    peak = summary["peak_abs_w"]
    print(f"\n[edge1_adaptive] {[(r['dofs'], r['eta']) for r in rows]}, peak {peak:.9f}")
    assert len(rows) == 6 and all(b["eta"] < a["eta"] for a, b in zip(rows, rows[1:]))
    assert abs(peak - edge1_peak) < 1e-4 * edge1_peak
    assert summary["stability"] == 0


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
