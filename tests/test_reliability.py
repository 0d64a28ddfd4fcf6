"""Solver reliability (issue 10): no silent wrong answers from the solver core.

Point sources on the boundary refused, reading a state leaves the plate alone, rigid modes
left by any mix of edges and pins refused, Newton's stopping tests independent of the units,
a perturbation that decays is reported, profiles and tolerant evaluation, checkpoints that
know their mesh.
"""

import warnings

from mpi4py import MPI

import numpy as np
import pytest

from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate, SolveWarning
from fvk_dolfinx.solvers.newton import NewtonError

CORNERS4 = ["bottom_left", "bottom_right", "top_left", "top_right"]
MAT = Material(40, 0.01)


@pytest.fixture(scope="module")
def square():
    return paper_plate(MPI.COMM_WORLD, "centre_point", h=0.2)


def saddle(x):
    return (x[0] - 1) ** 2 - (x[1] - 1) ** 2


# --- item 1: point sources on the boundary ---------------------------------------------------
@pytest.mark.parametrize("defect, where", [
    (WedgeDisclination((1.0, 0.0), 1.0), "site \\(1, 0\\) lies on edge 'bottom'"),
    (WedgeDisclination("top_right", 1.0), "site 'top_right' = \\(2, 2\\) lies on edge"),
    (EdgeDislocation((2.0, 0.7), (0.01, 0.0)), "site \\(2, 0.7\\) lies on edge 'right'"),
    (WedgeDisclination((1.0, 2.0 - 1e-12), 1.0),
     "site \\(1, 2\\) lies on edge 'top' \\(distance 1.0e-12"),
])
def test_point_source_on_the_boundary_is_refused(square, defect, where):
    """Today such a source lands on Phi's Dirichlet rows and vanishes (a flat, stress-free
    plate): refused at construction, naming the defect, the site and why."""
    name = type(defect).__name__
    with pytest.raises(ValueError, match=f"{name} at {where}.*Airy function is pinned.*"
                                         "Move the site inside"):
        FvKPlate(square, MAT, [defect], pins=CORNERS4)


def test_point_source_just_inside_and_pins_on_the_boundary_are_accepted(square):
    """1e-6 of the plate size inside is a real source (its stress is not zero); pins on
    boundary vertices stay allowed."""
    plate = FvKPlate(square, MAT, [WedgeDisclination((1.0, 1e-6 * 2.8), 1e-3)], pins=CORNERS4)
    assert plate.solve().energies()["stretching"] > 0


def test_point_source_on_a_curved_facet_is_refused():
    """On an order-2 disc mesh the boundary facets are curved: a site on one between its nodes
    (far from its chord) is refused too; halfway between the facet and its chord it is not."""
    import dolfinx

    from fvk_dolfinx.geometry import disc

    geo = disc(MPI.COMM_WORLD, radius=1.0, h=0.3, order=2)
    msh = geo.mesh
    msh.topology.create_connectivity(1, 2)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    nodes = msh.geometry.x[dolfinx.mesh.entities_to_geometry(msh, 1, facets[:1])[0], :2] \
        if len(facets) else None
    nodes = next(n for n in MPI.COMM_WORLD.allgather(nodes) if n is not None)
    s = 0.3  # on the quadratic facet through its vertices a, b and midpoint node m
    a, b, m = nodes
    point = (1 - s) * (1 - 2 * s) * a + s * (2 * s - 1) * b + 4 * s * (1 - s) * m
    chord = (1 - s) * a + s * b
    assert np.linalg.norm(point - chord) > 1e-3  # not on the chord
    with pytest.raises(ValueError, match="lies on edge 'boundary'.*Move the site inside"):
        FvKPlate(geo, MAT, [WedgeDisclination(tuple(point), 1e-3)],
                 edges={"boundary": "clamped"})
    inside = 0.5 * (point + chord)  # (within the hull of the cell's nodes, where the point
    # source's cell search finds it)
    plate = FvKPlate(geo, MAT, [WedgeDisclination(tuple(inside), 1e-3)],
                     edges={"boundary": "clamped"})
    assert plate.solve().energies()["stretching"] > 0


# --- item 3: reading a state does not change the plate ---------------------------------------
def test_reading_a_state_leaves_the_plate_alone(square):
    """The issue's reproduction: s1 at lam 1, lam = 2, s3 = solve, then s1.energies(),
    s1.stability, s1.summary(), s1.evaluate(...): the next solve runs at lam 2 from s3."""
    plate = FvKPlate(square, MAT, [WedgeDisclination("centre", 1e-3)], pins=CORNERS4)
    s1 = plate.solve()
    plate.lam = 2.0
    s3 = plate.solve()
    u3 = plate.u.x.array.copy()
    e1 = s1.energies()
    assert s1.stability == 0
    s1.summary()
    s1.evaluate("airy", [(1.2, 0.9)])
    assert plate.lam == 2.0
    assert np.array_equal(plate.u.x.array, u3)
    s4 = plate.solve()
    assert s4.lam == 2.0
    # The flat state is linear in the source: energies scale with lam^2.
    assert s3.energies()["stretching"] == pytest.approx(4 * e1["stretching"], rel=1e-9)
    assert s4.energies()["stretching"] == pytest.approx(s3.energies()["stretching"], rel=1e-12)
    assert plate.energies()["stretching"] == pytest.approx(s3.energies()["stretching"],
                                                           rel=1e-12)


def test_newton_error_leaves_the_guess_and_its_strength(square):
    """After a NewtonError, plate.u is the initial guess and plate.lam its strength."""
    plate = FvKPlate(square, MAT, [WedgeDisclination("centre", np.pi / 3)], pins=CORNERS4)
    s1 = plate.solve()
    plate.lam = 1.5
    with pytest.raises(NewtonError, match="DIVERGED_MAX_IT .* after 1 iterations"):
        plate.solve(s1, perturbation=saddle, amplitude=0.5, snes_options={"snes_max_it": 1})
    assert plate.lam == s1.lam == 1.0
    V1, airy = plate.V[1]
    assert np.array_equal(plate.u.x.array[airy], s1.u.x.array[airy])
    # (u, lam) is a consistent pair: Phi of the flat state at lam solves the membrane rows.
    again = plate.solve()
    assert again.iterations >= 1 and again.lam == 1.0


def test_preserved_restores_state_and_strength(square):
    plate = FvKPlate(square, MAT, [WedgeDisclination("centre", 1e-3)], pins=CORNERS4)
    s1 = plate.solve()
    before = plate.u.x.array.copy()
    with plate.preserved():
        plate.lam = 3.0
        plate.u.x.array[:] = 0.0
        plate.solve()
    assert plate.lam == 1.0 and np.array_equal(plate.u.x.array, before)
    with pytest.raises(RuntimeError, match="inside"):
        with plate.preserved():
            plate.lam = 5.0
            raise RuntimeError("inside")
    assert plate.lam == 1.0
    assert s1.lam == 1.0


# --- item 4: rigid modes of any mix of edges and pins ----------------------------------------
@pytest.mark.parametrize("kwargs, mode", [
    ({"edges": {"bottom": "simply_supported"}},
     r"rotation about the line through \(1, 0\) along \(1, 0\) \(the bottom edge\)"),
    ({"edges": {"left": "simply_supported"}, "pins": ["top_left"]},
     r"along \(0, 1\) \(the left edge\)"),
    ({"pins": ["bottom_left", "top_right"]}, r"rotation about the line through \(1, 1\)"),
    ({"pins": ["centre"]}, r"held at one point, \(1, 1\), only"),
    ({}, "constrained nowhere"),
])
def test_free_rigid_modes_are_refused(square, kwargs, mode):
    with pytest.raises(ValueError, match="leave rigid modes of w free: .*" + mode):
        FvKPlate(square, MAT, [WedgeDisclination("centre", 0.1)], **kwargs)


def test_supported_edge_and_one_pin_and_clamped_edge_are_accepted(square):
    """One simply supported edge + a pin off it, or one clamped edge alone (its slope
    condition removes the rotation about it): no free mode; the solve is unique."""
    for kwargs in ({"edges": {"bottom": "simply_supported"}, "pins": ["centre"]},
                   {"edges": {"bottom": "clamped"}}):
        plate = FvKPlate(square, MAT, [WedgeDisclination((1.0, 0.7), 1e-3)], **kwargs)
        assert plate.solve().stability == 0


# --- item 13: stopping tests independent of the units ----------------------------------------
@pytest.mark.filterwarnings("ignore::fvk_dolfinx.plate.SolveWarning")
@pytest.mark.parametrize("angle, shape", [
    (np.pi / 3, saddle), (-np.pi / 3, lambda x: 2 - np.hypot(x[0] - 1, x[1] - 1))])
def test_newton_is_independent_of_the_units(square, angle, shape):
    """(E, D), (1e4 E, 1e4 D) and (1e6 E / 40, 1e6 D / 40) with the same disclination: w is the
    same, Phi and Pi scale by the factor, Newton takes the same iterations. Before the scaling
    the cone (unweighted merit and tests) failed at the paper's E, D and converged to another
    state at 1e4 x them."""
    results = []
    for c in (1.0, 1e4, 1e6 / 40):
        plate = FvKPlate(square, Material(40 * c, 0.01 * c), [WedgeDisclination("centre", angle)],
                         pins=CORNERS4, options_prefix=f"fvk_units{int(c)}_")
        flat = plate.solve()
        state = plate.solve(flat, perturbation=shape, amplitude=0.5)
        results.append((c, flat.iterations, state.iterations, state))
    _, flat_its, its, ref = results[0]
    w_ref, phi_ref = ref.deflection.x.array, ref.airy.x.array
    for c, f_its, s_its, state in results[1:]:
        assert (f_its, s_its) == (flat_its, its)
        assert np.allclose(state.deflection.x.array, w_ref, rtol=0, atol=1e-9)
        assert np.allclose(state.airy.x.array / c, phi_ref, rtol=0,
                           atol=1e-9 * np.max(np.abs(phi_ref)))
        assert state.energies()["pi"] / c == pytest.approx(ref.energies()["pi"], rel=1e-9)


# --- item 12: the result of a perturbed solve says what it is --------------------------------
def test_perturbation_that_decays_is_reported(square):
    """Below the threshold a perturbed start comes back flat: the state says so and a
    SolveWarning is issued (rank 0); above it, a buckled state is not flagged."""
    plate = FvKPlate(square, MAT, [WedgeDisclination("centre", 1e-3)], pins=CORNERS4)
    flat = plate.solve()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        back = plate.solve(flat, perturbation=saddle, amplitude=0.1)
    assert back.returned_to_start and back.max_abs_deflection() < 1e-9
    ours = [w for w in caught if issubclass(w.category, SolveWarning)]
    assert len(ours) == (1 if MPI.COMM_WORLD.rank == 0 else 0)
    if ours:
        assert "decayed" in str(ours[0].message)

    large = FvKPlate(square, MAT, [WedgeDisclination("centre", np.pi / 3)], pins=CORNERS4)
    flat = large.solve()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        buckled = large.solve(flat, perturbation=saddle, amplitude=0.5, warn_unstable=True)
        unstable_flat = large.solve(flat, warn_unstable=True)
    assert not buckled.returned_to_start and buckled.stability == 0
    assert not unstable_flat.returned_to_start and unstable_flat.stability > 0
    ours = [str(w.message) for w in caught if issubclass(w.category, SolveWarning)]
    assert len(ours) == (1 if MPI.COMM_WORLD.rank == 0 else 0)
    if ours:
        assert f"{unstable_flat.stability} unstable direction" in ours[0]


# --- item 16: the measures people compare, on exact states -----------------------------------
def _w0_square(x):  # zero at the pins (0,0), (2,0), (0,2); in P2, so the solution is w = w0
    return 0.1 * x[0] * (x[0] - 2) - 0.05 * x[1] * (x[1] - 2) + 0.03 * x[0] * x[1]


def _grad_w0_square(p):
    return np.column_stack((0.1 * (2 * p[:, 0] - 2) + 0.03 * p[:, 1],
                            -0.05 * (2 * p[:, 1] - 2) + 0.03 * p[:, 0]))


@pytest.fixture(scope="module")
def exact_square():
    """A shallow shell with a quadratic w0 and free edges: w = w0 exactly, Phi = 0."""
    from fvk_dolfinx.defects import ReferenceShape

    geo = paper_plate(MPI.COMM_WORLD, "line_y1", h=0.25)
    plate = FvKPlate(geo, MAT, [ReferenceShape(_w0_square)], pins=CORNERS4[:3])
    return plate.solve()


def test_profile_curve_and_edge_mean_of_an_exact_state(exact_square):
    state = exact_square
    line = state.profile("deflection", (0.0, 0.5), (2.0, 1.7), n=9)
    pts = line.points.T
    t = np.array([2.0, 1.2]) / np.hypot(2.0, 1.2)
    assert np.allclose(line.s[[0, -1]], [0.0, np.hypot(2.0, 1.2)], atol=1e-15)
    # Measured errors ~3e-12 (the solve's round-off; w0 is in the space).
    assert np.allclose(line.values, _w0_square(pts), atol=1e-9)
    assert np.allclose(line.slopes, _grad_w0_square(line.points) @ t, atol=1e-9)

    curve = state.along_curve("deflection", "line_y1")
    assert np.allclose(curve.points[:, 1], 1.0, atol=1e-12)
    assert np.all(np.diff(curve.points[:, 0]) > 0) or np.all(np.diff(curve.points[:, 0]) < 0)
    assert curve.s[-1] == pytest.approx(2.0, rel=1e-12)
    assert np.allclose(curve.values, _w0_square(curve.points.T), atol=1e-9)

    # bottom edge y = 0: mean of 0.1 x (x - 2) over [0, 2] is -1/15; outward slope -dw0/dy =
    # -(0.1 + 0.03 x), mean -0.13.
    assert state.edge_mean("deflection", "bottom") == pytest.approx(-1 / 15, abs=1e-9)
    assert state.edge_mean("deflection", "bottom", normal_derivative=True) == pytest.approx(
        -0.13, abs=1e-9)
    with pytest.raises(ValueError, match="unknown edge 'rim'"):
        state.edge_mean("deflection", "rim")
    with pytest.raises(ValueError, match="unknown curve 'fold'"):
        state.along_curve("deflection", "fold")


def test_evaluation_outside_a_polygon_is_refused(exact_square):
    """A square's boundary is straight: no tolerance beyond round-off."""
    assert exact_square.evaluate("deflection", [(2.0, 1.0)])[0] == pytest.approx(
        _w0_square(np.array([2.0, 1.0])), abs=1e-9)
    with pytest.raises(ValueError, match=r"points outside the mesh: \(2.001, 1.0\) \(1.00e-03"):
        exact_square.evaluate("deflection", [(2.001, 1.0)])


def test_circle_profiles_and_the_true_boundary_of_a_disc():
    """w = w0 = 0.1 (r^2 - 1/4) on a free disc pinned on r = 1/2: values and radial slopes
    0.2 r on circles inside; on the true circle r = R (between boundary vertices, outside the
    polygonal mesh) within the chord tolerance, off by at most slope x sagitta."""
    from fvk_dolfinx.defects import ReferenceShape
    from fvk_dolfinx.geometry import disc

    q = np.sqrt(3) / 4
    geo = disc(MPI.COMM_WORLD, radius=1.0, h=0.2,
               points={"p0": (0.5, 0.0), "p1": (-0.25, q), "p2": (-0.25, -q)})
    plate = FvKPlate(geo, MAT, [ReferenceShape(lambda x: 0.1 * (x[0] ** 2 + x[1] ** 2 - 0.25))],
                     pins=["p0", "p1", "p2"])
    state = plate.solve()
    ring = state.along_circle("deflection", (0.0, 0.0), 0.7, n=12)
    assert np.allclose(ring.values, 0.1 * (0.49 - 0.25), atol=1e-9)
    assert np.allclose(ring.slopes, 0.14, atol=1e-9)

    rim = state.along_circle("deflection", (0.0, 0.0), 1.0, n=50)
    _, tol = plate.boundary_chords()
    sagitta = (0.2 / 8) ** 2 * 8  # h^2 / (8 R) for h = 0.2: 5e-3
    assert sagitta <= tol.max() <= 3 * sagitta  # the tolerance is about one sagitta
    # on the chord the radius is R - d with d <= tolerance: w0 and its slope differ by 0.2 d
    assert np.all(np.abs(rim.values - 0.075) <= 0.2 * tol.max())
    assert np.all(np.abs(rim.slopes - 0.2) <= 0.2 * tol.max())
    assert np.max(np.abs(rim.values - 0.075)) > 1e-6  # some points were snapped
    with pytest.raises(ValueError, match="from the boundary, tolerance"):
        state.evaluate("deflection", [(1.05, 0.0)])


# --- item 5: checkpoints that know their layout ----------------------------------------------
def _growth_plate(comm, h=0.2):
    from fvk_dolfinx.defects import BendingGrowth

    geo = paper_plate(comm, "centre_point", h)
    return FvKPlate(geo, MAT, [WedgeDisclination("centre", -np.pi / 3),
                               BendingGrowth(np.pi / 3)], pins=CORNERS4, strength=0.0,
                    options_prefix=f"fvk_ck{comm.size}_")


def _run(plate, folder, steps):
    from fvk_dolfinx.continuation import Continuation, Settings

    u0 = plate.create_state()
    u0.set(0.0)
    cont = Continuation(plate, folder, "path", Settings(ds=0.01, ds_max=0.05), verbosity=0)
    result = cont.run(u0, 0.0, max_steps=steps)
    u0.destroy()
    return cont, result


def test_resume_on_another_number_of_ranks(mpi_tmp_path):
    """Each rank continues the path alone (its own communicator, its own folder) for 3 steps;
    rank 0's files are then resumed on all ranks to step 5 and must give what rank 0 alone
    gives (in the 2-rank pass: written on 1 rank, resumed on 2)."""
    import shutil

    from fvk_dolfinx.continuation import Continuation, Settings

    world = MPI.COMM_WORLD
    alone = world.Split(color=world.rank, key=0)
    mine = mpi_tmp_path / f"rank{world.rank}"
    plate = _growth_plate(alone)
    cont, _ = _run(plate, mine, 3)
    cont.destroy()
    world.barrier()
    if world.rank == 0:
        shutil.copytree(mine, mpi_tmp_path / "shared")
    world.barrier()
    serial = Continuation(plate, mine, "path", Settings(ds=0.01, ds_max=0.05),
                          verbosity=0).resume(max_steps=5)
    expected = world.bcast([(p.lam, p.functionals["max_abs_deflection"]) for p in serial.points],
                           root=0)
    shared = _growth_plate(world)
    resumed = Continuation(shared, mpi_tmp_path / "shared", "path",
                           Settings(ds=0.01, ds_max=0.05), verbosity=0).resume(max_steps=5)
    got = [(p.lam, p.functionals["max_abs_deflection"]) for p in resumed.points]
    assert len(got) == len(expected) == 6
    # 2 ranks vs 1: the same path to solver tolerance (the steps are the same)
    assert np.allclose(got, expected, rtol=1e-7, atol=1e-12)
    alone.Free()


@pytest.mark.serial
def test_resume_with_another_mesh_is_refused(tmp_path):
    from fvk_dolfinx.continuation import Continuation, Settings

    cont, _ = _run(_growth_plate(MPI.COMM_WORLD, 0.2), tmp_path, 1)
    cont.destroy()
    other = Continuation(_growth_plate(MPI.COMM_WORLD, 0.25), tmp_path, "path",
                         Settings(ds=0.01, ds_max=0.05), verbosity=0)
    with pytest.raises(ValueError, match=r"cannot resume .* another discretisation \(cells: "
                                         r"checkpoint \d+, now \d+;.*mesh_hash"):
        other.resume(max_steps=2)


def test_bratu_checkpoint_on_another_number_of_ranks_is_refused(mpi_tmp_path):
    """A problem whose state files hold the parallel dof order: a checkpoint written on one
    rank is refused on two at once (in the serial pass: the same rank count is accepted)."""
    from bratu import BratuProblem

    from fvk_dolfinx.continuation import Continuation, Settings

    world = MPI.COMM_WORLD
    alone = world.Split(color=world.rank, key=0)
    problem = BratuProblem(alone, n=8, degree=2)
    folder = mpi_tmp_path / f"bratu{world.rank}"
    u0 = problem.create_state()
    Continuation(problem, folder, "b", Settings(ds=0.5, ds_max=2.0),
                 verbosity=0).run(u0, 0.0, max_steps=2)
    world.barrier()
    again = Continuation(BratuProblem(world, n=8, degree=2), mpi_tmp_path / "bratu0", "b",
                         Settings(ds=0.5, ds_max=2.0), verbosity=0)
    if world.size == 1:
        assert again.resume(max_steps=3).points[-1].step == 3
    else:
        with pytest.raises(ValueError, match=r"another number of ranks .* \(ranks: checkpoint "
                                             r"1, now 2.*mpirun -n 1"):
            again.resume(max_steps=3)
    alone.Free()


def test_root_errors_reach_every_rank(comm, mpi_tmp_path):
    """io.on_root: rank 0's result is broadcast, and an error there (an OS error on a file, any
    other exception) is raised on every rank instead of leaving the others waiting."""
    from fvk_dolfinx.utils import on_root

    assert on_root(comm, lambda: comm.rank + 41) == 41
    missing = mpi_tmp_path / "no_such_file"
    with pytest.raises(OSError, match="no_such_file"):
        on_root(comm, lambda: missing.unlink())
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        on_root(comm, lambda: 1 / 0)
    comm.barrier()  # every rank got here: nobody is left in a collective


# --- issue 23: the factor's storage (BLR, out of core, workspace) ---------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"low_rank": "yes"}, "low_rank must be True, False or None"),
    ({"low_rank_tolerance": 0.0}, "low_rank_tolerance must be a number in \\(0, 1e-2\\]"),
    ({"low_rank_tolerance": 0.1}, "low_rank_tolerance must be a number in \\(0, 1e-2\\]"),
    ({"out_of_core": 1.5}, "out_of_core must be True or False"),
    ({"scratch_dir": "/tmp"}, "scratch_dir is for out_of_core=True only"),
    ({"out_of_core": True, "scratch_dir": "/no/such/folder"}, "is not an existing folder"),
    ({"workspace_percent": -5}, "workspace_percent must be an integer >= 0"),
    ({"workspace_percent": 2.5}, "workspace_percent must be an integer >= 0"),
])
def test_bad_factor_settings_are_refused(kwargs, match):
    from fvk_dolfinx.solvers.la import MumpsFactor

    with pytest.raises(ValueError, match=match):
        MumpsFactor(**kwargs)


def test_factor_settings_become_mumps_options(tmp_path):
    """BLR by default from BLR_MIN_UNKNOWNS on (not below; never while it is None, as
    measured), with CNTL(7); out of core, its folder and ICNTL(14) only when asked for."""
    from fvk_dolfinx.solvers import la
    from fvk_dolfinx.solvers.la import BLR_TOLERANCE, MumpsFactor

    blr = {"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": BLR_TOLERANCE}
    assert la.BLR_MIN_UNKNOWNS is None and MumpsFactor().options(10**9) == {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(la, "BLR_MIN_UNKNOWNS", 500_000)
        assert MumpsFactor().options(499_999) == {}
        assert MumpsFactor().options(500_000) == blr
    assert MumpsFactor(low_rank=False).options(10**9) == {}
    assert MumpsFactor(low_rank=True, low_rank_tolerance=1e-6).options(10) == \
        blr | {"mat_mumps_cntl_7": 1e-6}
    assert MumpsFactor(out_of_core=True, scratch_dir=str(tmp_path),
                       workspace_percent=80).options(10) == {
        "mat_mumps_icntl_22": 1, "mat_mumps_ooc_tmpdir": str(tmp_path),
        "mat_mumps_icntl_14": 80}


@pytest.fixture(scope="module")
def unstable_flat():
    """The flat disclination pi/3 at E = 40 on h = 0.03 (4.2e4 unknowns): above its critical
    strength, so J has negative directions beyond Phi's (stability count 28 with P2 here;
    docs/PERFORMANCE.md). Fronts of this size are large enough for BLR to compress."""
    geo = paper_plate(MPI.COMM_WORLD, "centre_point", h=0.03)
    plate = FvKPlate(geo, MAT, [WedgeDisclination("centre", np.pi / 3)], pins=CORNERS4)
    return plate, plate.solve()


def _newton_factor(plate):
    from fvk_dolfinx.solvers.newton import workspace

    return workspace(plate).snes.getKSP().getPC().getFactorMatrix()


def test_blr_inertia_equals_the_full_rank_one(unstable_flat):
    """The stability count from a BLR factor (compressed: fewer factor entries than full
    rank) equals the full-rank one on a state with a known positive count, at the default
    tolerance and at 1e-6 (100 x it; 1e-3 changed a count by one at 1.3e5 unknowns,
    docs/PERFORMANCE.md); the BLR options reach Newton's factor."""
    from fvk_dolfinx.solvers.la import BLR_TOLERANCE, MumpsFactor

    plate, flat = unstable_flat
    exact = plate.stability(flat.u.x.petsc_vec, flat.lam)
    assert exact == 28  # measured with full-rank LDL^T; > 0: the flat state is unstable
    for tol in (BLR_TOLERANCE, 1e-6):
        blr = FvKPlate(plate.geometry, MAT, plate.defects, pins=CORNERS4,
                       factor=MumpsFactor(low_rank=True, low_rank_tolerance=tol),
                       options_prefix="blr_")
        state = blr.solve()
        assert blr.stability(state.u.x.petsc_vec, state.lam) == exact
        F = _newton_factor(blr)
        assert (F.getMumpsIcntl(35), F.getMumpsCntl(7)) == (2, tol)
        # compression happened (INFOG(35) effective entries < INFOG(29) full-rank entries)
        assert F.getMumpsInfog(35) < F.getMumpsInfog(29)
        # Same state: the flat solve's Pi agrees to Newton's tolerance (steps 1e-8)
        assert state.energies()["pi"] == pytest.approx(flat.energies()["pi"], rel=1e-7)
        blr.destroy()


def test_out_of_core_factor_gives_the_same_state(unstable_flat, mpi_tmp_path):
    """Out of core (ICNTL(22) = 1, files in the given folder, workspace ICNTL(14) = 60): the
    same count and Pi, and MUMPS's in-memory size (INFOG(22)) below the in-core one."""
    from fvk_dolfinx.solvers.la import MumpsFactor

    plate, flat = unstable_flat
    ooc = FvKPlate(plate.geometry, MAT, plate.defects, pins=CORNERS4, options_prefix="ooc_",
                   factor=MumpsFactor(out_of_core=True, scratch_dir=str(mpi_tmp_path),
                                      workspace_percent=60))
    state = ooc.solve()
    assert ooc.stability(state.u.x.petsc_vec, state.lam) == \
        plate.stability(flat.u.x.petsc_vec, flat.lam)
    assert state.energies()["pi"] == pytest.approx(flat.energies()["pi"], rel=1e-7)
    F, F_in_core = _newton_factor(ooc), _newton_factor(plate)
    assert (F.getMumpsIcntl(22), F.getMumpsIcntl(14)) == (1, 60)
    assert F.getMumpsInfog(22) < 0.6 * F_in_core.getMumpsInfog(22)  # measured 0.28 (1 rank)
    ooc.destroy()


def test_newton_and_inertia_recover_from_a_short_mumps_workspace(square):
    """A factorisation that runs out of MUMPS workspace (INFOG(1) = -9; forced here by
    ICNTL(14) = -50, i.e. half the estimate: the rare 2-rank failure of delayed pivots) makes
    Newton's linear solve fail (DIVERGED_LINEAR_SOLVE) and the inertia meaningless: both are
    factored again with ICNTL(14) = 50 (la.enlarge_workspace) and give the state and count of
    the default workspace."""
    from fvk_dolfinx.solvers import la

    defects = [WedgeDisclination("centre", np.pi / 3)]
    reference = FvKPlate(square, MAT, defects, pins=CORNERS4)
    flat = reference.solve()
    short = FvKPlate(square, MAT, defects, pins=CORNERS4, options_prefix="short_",
                     petsc_options={"mat_mumps_icntl_14": -50})
    state = short.solve()
    assert state.energies()["pi"] == pytest.approx(flat.energies()["pi"], rel=1e-10)
    F = _newton_factor(short)
    assert (F.getMumpsInfog(1), F.getMumpsIcntl(14)) == (0, 50)
    assert (F.getMumpsIcntl(24), F.getMumpsIcntl(13)) == (1, 1)  # the LDL^T's controls kept
    assert short.stability() == reference.stability() > 0
    # A KSP of its own (create_ksp, the path of la.inertia) recovers alike
    J = short.create_jacobian()
    short.jacobian(state.u.x.petsc_vec, state.lam, J)
    ksp = la.create_ksp(short.comm, "short_ksp_", la.MUMPS_LDLT | {"mat_mumps_icntl_14": -50}, J)
    assert ksp.getPC().getFactorMatrix().getMumpsInfog(1) == 0
    assert la.inertia(ksp, J)[0] - short.n_free_airy == reference.stability()
    ksp.destroy()
    J.destroy()
