"""Continuation of FvK plates: critical strengths by continuation against the linear buckling
eigenproblem, the buckled pair of edge1, a smooth path with a bending source, and a killed run
resumed from its files. Serially and on 2 ranks (the same assertions, plus serial figures).

Meshes are coarse (h = 0.1 and 0.2): the mesh-converged values are in benchmarks/ and
docs/CONTINUATION.md. The critical values of the same discrete problem are what is compared.
"""

import math
import pathlib
import shutil
import tempfile

from mpi4py import MPI

import numpy as np
import pytest

from fvk_dolfinx.analysis.buckling import (
    FlatStateError,
    buckled_state,
    critical_strength,
    flat_state,
    mode_start,
)
from fvk_dolfinx.continuation import Continuation, Settings
from fvk_dolfinx.defects import BendingGrowth, EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

MATERIAL = Material(E=40.0, D=0.01, nu=0.3)  # the paper's plate (cases/edge1.toml)
EDGE1_PINS = ("bottom_left", "bottom_right", "top_left")
CORNERS = ("bottom_left", "bottom_right", "top_right", "top_left")

# Serially measured critical strengths of the discrete problems below (P2, beta = 8, h = 0.1 on
# the paper plate, h = 0.2 for the disclination; eigenproblem, SLEPc). The 2-rank pass must
# find the same to 1e-6 relative.
EDGE1_B_C = 0.01493883  # edge1, critical b; mesh-converged ~0.0146 (docs/CONTINUATION.md)
DISCL_SADDLE_C = 0.02528925  # strength of Theta = pi/3 (saddle): angle_c = lam_c pi/3
DISCL_CONE_C = -0.03228864  # strength of Theta = pi/3 < 0 (cone)
SERIAL_RTOL = 1e-6

comm = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def outdir():
    """A folder shared by the ranks for the whole module."""
    path = tempfile.mkdtemp(prefix="fvk_plate_cont_") if comm.rank == 0 else None
    path = pathlib.Path(comm.bcast(path, root=0))
    yield path
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def edge1_plate(h: float) -> FvKPlate:
    """edge1 with unit Burgers vector (1, 0): the strength lam is b."""
    geo = paper_plate(comm, "centre_point", h)
    return FvKPlate(geo, MATERIAL, [EdgeDislocation("centre", (1.0, 0.0))], pins=EDGE1_PINS,
                    strength=0.0)


@pytest.fixture(scope="module")
def edge1():
    plate = edge1_plate(0.1)
    return plate, critical_strength(plate, nev=3)


def flat_path(plate, outdir, name, lam_c, direction=1):
    """The flat branch from lam = 0 to the first bifurcation (steps that do not hit lam_c)."""
    u0 = plate.create_state()
    u0.set(0.0)
    ds = abs(lam_c) / 3.3
    # event_tol: the bisection's arclength bracket (the state dominates the arclength here)
    cont = Continuation(plate, outdir, name, Settings(ds=ds, ds_max=ds, event_tol=1e-9),
                        verbosity=0)
    result = cont.run(u0, 0.0, direction=direction, lam_target=1.6 * lam_c, max_special=1)
    u0.destroy()
    return cont, result


@pytest.fixture(scope="module")
def edge1_flat(edge1, outdir):
    plate, buck = edge1
    return flat_path(plate, outdir, "edge1_flat", buck.lam)


@pytest.fixture(scope="module")
def edge1_buckled(edge1, edge1_flat, outdir):
    """The two half-branches switched at the located bifurcation, continued to b = 0.025."""
    plate, _ = edge1
    cont, flat = edge1_flat
    ends = []
    for sign in (1, -1):
        start = cont.switch_branch(flat.bifurcations[0], sign=sign, ds=0.002)
        branch = Continuation(plate, outdir, f"edge1_buckled_{sign:+d}",
                              Settings(ds=0.002, ds_max=0.005), verbosity=0)
        result = branch.run(start=start, lam_target=0.025, max_steps=60)
        ends.append(result)
    return ends


# ------------------------------------------------------------------------------------------------
# The eigenproblem itself
# ------------------------------------------------------------------------------------------------
@pytest.mark.serial
def test_slepc_eigenproblem_matches_dense_lapack():
    plate = edge1_plate(0.2)
    slepc = critical_strength(plate, nev=3)
    dense = critical_strength(plate, nev=3, method="dense")
    assert np.allclose(slepc.strengths, dense.strengths, rtol=1e-9, atol=0)
    # Modes are normalised (max |w| = 1, peak positive): the same function.
    assert np.max(np.abs(slepc.mode.x.array - dense.mode.x.array)) < 1e-6
    assert np.all(np.diff(slepc.strengths) > 0) and slepc.lam > 0


def test_edge1_eigenvalues_against_serial_figure_and_inertia(edge1):
    plate, buck = edge1
    assert buck.lam == pytest.approx(EDGE1_B_C, rel=SERIAL_RTOL)
    # Independent route: the flat state's inertia counts the critical values below lam.
    for lam, count in ((0.012, 0), (0.015, 1), (0.025, 3)):
        flat = flat_state(plate, lam)
        assert flat.residual < 1e-10
        assert flat.stability == buck.count_below(lam) == count


def test_no_flat_state_with_a_bending_source():
    geo = paper_plate(comm, "centre_point", 0.2)
    plate = FvKPlate(geo, MATERIAL, [WedgeDisclination("centre", -math.pi / 3),
                                     BendingGrowth(math.pi / 3)], pins=CORNERS)
    with pytest.raises(FlatStateError, match="bending"):
        critical_strength(plate)


# ------------------------------------------------------------------------------------------------
# a. Critical strengths: continuation's bifurcation event against the eigenproblem
# ------------------------------------------------------------------------------------------------
def test_edge1_critical_b_by_continuation(edge1, edge1_flat):
    _, buck = edge1
    _, result = edge1_flat
    assert result.status == "max_special"
    (bif,) = result.bifurcations
    counts = {p.lam < bif.lam: p.stability for p in result.points if p.kind != "bifurcation"}
    assert counts == {True: 0, False: 1}  # stable before, one unstable direction after
    assert abs(bif.eigenvalue) < 1e-6
    assert bif.lam == pytest.approx(buck.lam, rel=1e-3)  # the requirement: 3 digits
    assert bif.lam == pytest.approx(buck.lam, rel=1e-5)  # measured: 7e-8
    assert bif.lam == pytest.approx(EDGE1_B_C, rel=1e-5)  # 2 ranks: the serial figure


@pytest.mark.parametrize("direction, serial", [(1, DISCL_SADDLE_C), (-1, DISCL_CONE_C)],
                         ids=["saddle", "cone"])
def test_disclination_critical_angle_by_continuation(outdir, direction, serial):
    geo = paper_plate(comm, "centre_point", 0.2)
    plate = FvKPlate(geo, MATERIAL, [WedgeDisclination("centre", math.pi / 3)], pins=CORNERS,
                     strength=0.0)
    buck = critical_strength(plate, nev=1, sign=direction)
    assert buck.lam == pytest.approx(serial, rel=SERIAL_RTOL)
    _, result = flat_path(plate, outdir, f"discl_{direction:+d}", buck.lam, direction)
    (bif,) = result.bifurcations
    assert bif.lam == pytest.approx(buck.lam, rel=1e-3)
    assert bif.lam == pytest.approx(buck.lam, rel=1e-5)


# ------------------------------------------------------------------------------------------------
# b. edge1 at b = 0.025: the flat state is unstable, the buckled pair w, -w is stable
# ------------------------------------------------------------------------------------------------
def test_edge1_buckled_pair_by_branch_switching(edge1, edge1_buckled):
    plate, _ = edge1
    flat = flat_state(plate, 0.025)  # (it leaves the plate's own state alone)
    assert flat.stability == 3
    flat_pi = flat.energies()["pi"]
    plus, minus = (r.points[-1] for r in edge1_buckled)
    for r in edge1_buckled:
        assert r.status == "target" and r.points[-1].lam == 0.025
        assert not r.bifurcations and not r.folds
        assert all(p.stability == 0 for p in r.points[1:])  # stable all along
    fp, fm = plus.functionals, minus.functionals
    for key in ("bending", "stretching", "pi", "max_abs_deflection"):
        assert fp[key] == pytest.approx(fm[key], rel=1e-8)
    assert fp["signed_w_max"] == pytest.approx(-fm["signed_w_max"], rel=1e-8)
    assert abs(fp["signed_w_max"]) > 0.1  # measured 0.1323 (h = 0.1)
    assert fp["pi"] < flat_pi  # buckling releases energy: 0.011078 against 0.011783


def test_edge1_buckled_pair_from_the_mode(edge1, edge1_buckled):
    plate, buck = edge1
    states = buckled_state(plate, 0.025, buck)
    assert [s.stability for s in states] == [0, 0]
    switched = sorted((r.points[-1].functionals for r in edge1_buckled),
                      key=lambda f: -f["signed_w_max"])
    for state, ref in zip(states, switched):  # sign +1 of the mode: its peak is positive
        f = plate.functionals(state.u.x.petsc_vec, state.lam)
        assert f["signed_w_max"] == pytest.approx(ref["signed_w_max"], rel=1e-7)
        assert f["pi"] == pytest.approx(ref["pi"], rel=1e-8)


def test_mode_start_is_the_switch_at_the_located_bifurcation(edge1, edge1_flat):
    """The kernel of the Hessian at the located bifurcation (the engine's branch switch) is the
    eigenproblem's first mode (the w part; the Phi part vanishes), at the same strength."""
    plate, buck = edge1
    cont, flat = edge1_flat
    switched = cont.switch_branch(flat.bifurcations[0], sign=1)
    start = mode_start(plate, buck, sign=1)
    assert start.lam == pytest.approx(switched.lam, rel=1e-5)
    cos = abs(switched.tangent_u.dot(start.tangent_u)) / math.sqrt(
        switched.tangent_u.dot(switched.tangent_u) * start.tangent_u.dot(start.tangent_u))
    assert cos > 1 - 1e-6
    diff = switched.u.copy()
    diff.axpy(-1.0, start.u)
    assert diff.norm() <= 1e-4 * start.u.norm()  # the flat state, lam agreeing to 1e-5
    for v in (diff, switched.u, switched.tangent_u, start.u, start.tangent_u):
        v.destroy()


# ------------------------------------------------------------------------------------------------
# c. A bending growth source: an imperfect bifurcation, a smooth stable path
# ------------------------------------------------------------------------------------------------
def growth_plate() -> FvKPlate:
    """disclgrowth2: a positive disclination (Theta = -pi/3, cone) with Lap P = pi/3, four
    corners pinned. Lap P selects the cone's side; with Theta = +pi/3 (saddle) it would not
    (the saddle's w -> -w is a quarter turn, which the uniform source shares)."""
    geo = paper_plate(comm, "centre_point", 0.2)
    return FvKPlate(geo, MATERIAL, [WedgeDisclination("centre", -math.pi / 3),
                                    BendingGrowth(math.pi / 3)], pins=CORNERS, strength=0.0)


GROWTH_SETTINGS = dict(ds=0.01, ds_max=0.05)


@pytest.fixture(scope="module")
def growth(outdir):
    plate = growth_plate()
    u0 = plate.create_state()
    u0.set(0.0)
    cont = Continuation(plate, outdir, "growth", Settings(**GROWTH_SETTINGS), verbosity=0)
    return plate, cont.run(u0, 0.0, lam_target=1.0, max_steps=200)


def test_bending_growth_path_is_smooth_and_stable(growth):
    _, result = growth
    assert result.status == "target" and result.points[-1].lam == 1.0
    assert not result.bifurcations and not result.folds
    assert [p.stability for p in result.points] == [0] * len(result.points)
    assert all(p.tangent_lam > 0 for p in result.points)
    lams = [p.lam for p in result.points]
    assert np.all(np.diff(lams) > 0)
    w = [p.functionals["signed_w_max"] for p in result.points]
    assert np.all(np.diff(w) < 0)  # one side all along (down, for Lap P > 0)
    assert w[-1] == pytest.approx(-0.9857, rel=2e-3)  # measured serially (h = 0.2)


# ------------------------------------------------------------------------------------------------
# d. A killed run resumed from its files reaches the same end state
# ------------------------------------------------------------------------------------------------
class Killed(Exception):
    pass


def test_killed_run_resumes_to_the_same_end_state(growth, outdir):
    plate, reference = growth

    def kill(point, _result):
        if point.step == 6:
            raise Killed  # on every rank, after the step's files were committed

    u0 = plate.create_state()
    u0.set(0.0)
    first = Continuation(plate, outdir, "growth_killed", Settings(**GROWTH_SETTINGS),
                         verbosity=0, callback=kill)
    with pytest.raises(Killed):
        first.run(u0, 0.0, lam_target=1.0, max_steps=200)
    u0.destroy()
    first.destroy()
    again = Continuation(plate, outdir, "growth_killed", Settings(**GROWTH_SETTINGS), verbosity=0)
    resumed = again.resume(lam_target=1.0, max_steps=200)
    assert resumed.status == "target" and resumed.lam == 1.0
    assert [p.step for p in resumed.points] == [p.step for p in reference.points]
    assert np.allclose([p.lam for p in resumed.points], [p.lam for p in reference.points],
                       rtol=1e-10, atol=1e-14)
    diff = resumed.u.copy()
    diff.axpy(-1.0, reference.u)
    assert diff.norm() <= 1e-9 * reference.u.norm()
    for key, value in reference.points[-1].functionals.items():
        assert resumed.points[-1].functionals[key] == pytest.approx(value, rel=1e-9, abs=1e-14)
    diff.destroy()


def test_bifurcation_off_a_symmetric_bent_branch_is_located(outdir):
    """Theta = +pi/3 (saddle) with Lap P = pi/3: Lap P does not pick the saddle's side, so the
    bent branch meets a pitchfork (measured at lam = 0.02550, h = 0.2). Near it the bordered
    corrector fails at some bisection midpoints; the location must still succeed (it used to
    raise "bifurcation location failed" by retrying the failed midpoint)."""
    geo = paper_plate(comm, "centre_point", 0.2)
    plate = FvKPlate(geo, MATERIAL, [WedgeDisclination("centre", math.pi / 3),
                                     BendingGrowth(math.pi / 3)], pins=CORNERS, strength=0.0)
    u0 = plate.create_state()
    u0.set(0.0)
    cont = Continuation(plate, outdir, "saddle_growth", Settings(ds=0.01, ds_max=0.05),
                        verbosity=0)
    result = cont.run(u0, 0.0, lam_target=0.03, max_steps=20)
    bifurcations = [p for p in result.points if p.kind == "bifurcation"]
    assert len(bifurcations) == 1
    assert bifurcations[0].lam == pytest.approx(0.0255, rel=0.02)
    assert result.points[-1].stability == 1
    result.destroy()
    cont.destroy()
