"""Solver core: the FvK functional, its signs, edge conditions, sources and Newton (issue 4)."""

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh

from fvk_dolfinx.defects import (
    DisclinationDensity,
    FoldLine,
    PlasticDensities,
    ReferenceShape,
    StretchingGrowth,
    TwistDisclination,
    WedgeDisclination,
)
from fvk_dolfinx.energy import bracket, hessian
from fvk_dolfinx.geometry import Circle, Segment, disc, paper_plate, rectangle
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.solvers.newton import NewtonError

CORNERS3 = ["bottom_left", "bottom_right", "top_left"]
CORNERS4 = CORNERS3 + ["top_right"]


def unit_square(n, comm=MPI.COMM_WORLD):
    return mesh.create_unit_square(comm, n, n, ghost_mode=mesh.GhostMode.shared_facet)


def lap(f):
    return ufl.div(ufl.grad(f))


def norm(msh, expr, degree):
    dx = ufl.dx(domain=msh, metadata={"quadrature_degree": degree})
    return np.sqrt(msh.comm.allreduce(fem.assemble_scalar(fem.form(expr * dx)), op=MPI.SUM))


def manufactured_errors(n, degree, edge, with_w=True, E=10.0, D=1.0, nu=0.3):
    """Relative L2 and broken-H2 errors of (w, Phi) against a manufactured smooth solution.

    Phi = 30 s(x)s(y), s = t^2(1-t)^2 (Phi = d_n Phi = 0); w clamped (20 s s (1+x)) or simply
    supported (0.1 sin(pi x) sin(pi y)), or w = 0 (``with_w=False``: the linear membrane
    problem); the sources are the strong equations applied to them:
    lambda_p = -(Lap^2 Phi / E + [w,w]/2), Omega_p = -(D Lap^2 w - [w,Phi]) / D.
    """
    msh = unit_square(n)
    x = ufl.SpatialCoordinate(msh)

    def s(t):
        return t**2 * (1 - t) ** 2

    phi_ex = 30 * s(x[0]) * s(x[1])
    if edge == "clamped":
        w_ex = 20 * s(x[0]) * s(x[1]) * (1 + x[0])
    else:
        w_ex = 0.1 * ufl.sin(ufl.pi * x[0]) * ufl.sin(ufl.pi * x[1])
    if with_w:
        lam_p = -(lap(lap(phi_ex)) / E + 0.5 * bracket(w_ex, w_ex))
        om_p = -(D * lap(lap(w_ex)) - bracket(w_ex, phi_ex)) / D
    else:
        lam_p, om_p = -lap(lap(phi_ex)) / E, None
    defects = [PlasticDensities(lambda_p=lam_p, Omega_p=om_p)]
    plate = FvKPlate(msh, Material(E, D, nu), defects, edges={"boundary": edge}, degree=degree)
    state = plate.solve()
    w, phi = ufl.split(state.u)
    q = 2 * degree + 6
    errors = []
    for num, ex in ((w, w_ex), (phi, phi_ex)) if with_w else ((phi, phi_ex),):
        errors.append(norm(msh, (num - ex) ** 2, q) / norm(msh, ex**2, q))
        errors.append(norm(msh, ufl.inner(hessian(num - ex), hessian(num - ex)), q)
                      / norm(msh, ufl.inner(hessian(ex), hessian(ex)), q))
    return np.array(errors)  # [w L2, w H2, Phi L2, Phi H2] (Phi only without w)


# Measured rates (VALIDATION.md): P2 L2 1.83-1.95, H2 1.02-1.06; P3 L2 3.8-3.9, H2 2.0-2.03.
@pytest.mark.convergence
@pytest.mark.parametrize("edge", ["clamped", "simply_supported"])
@pytest.mark.parametrize("degree, ns, l2_rate, h2_rate", [(2, (8, 16, 32), 1.75, 0.95),
                                                          (3, (4, 8, 16), 3.4, 1.9)])
def test_manufactured_nonlinear_rates(edge, degree, ns, l2_rate, h2_rate):
    """Signs of dPi/dw and dPi/dPhi: the coupled nonlinear system recovers (w, Phi) at rate."""
    errors = np.array([manufactured_errors(n, degree, edge) for n in ns])
    rates = np.log2(errors[-2] / errors[-1])
    assert np.all(rates[[0, 2]] > l2_rate), rates
    assert np.all(rates[[1, 3]] > h2_rate), rates
    assert np.all(errors[-1] < errors[0])


@pytest.mark.parametrize("degree, ns, l2_rate, h2_rate", [(2, (16, 32), 1.75, 0.95),
                                                          (3, (8, 16), 3.4, 1.9)])
def test_manufactured_linear_membrane_rates(degree, ns, l2_rate, h2_rate):
    """The linear membrane problem (w = 0): Phi with Phi = d_n Phi = 0 (Nitsche) at rate."""
    errors = np.array([manufactured_errors(n, degree, "clamped", with_w=False) for n in ns])
    rates = np.log2(errors[0] / errors[1])
    assert rates[0] > l2_rate and rates[1] > h2_rate, rates


def test_coupling_facet_terms_matter():
    """Without the facet terms of the coupling (the cellwise form alone) Phi's H2 rate degrades.

    Measured (clamped, P2, n = 16 -> 32): rate 0.71 without, 1.02 with; at n = 32 the Phi
    H2 error is 0.082 with and 0.112 without (ratio 0.73); asserted below 0.85.
    """
    from fvk_dolfinx import plate as plate_module

    with_terms = manufactured_errors(32, 2, "clamped")
    saved = plate_module.COUPLING_FACET_SIGN
    try:
        plate_module.COUPLING_FACET_SIGN = 0.0
        without = manufactured_errors(32, 2, "clamped")
    finally:
        plate_module.COUPLING_FACET_SIGN = saved
    assert with_terms[3] < 0.85 * without[3], (with_terms, without)


@pytest.mark.parametrize("edge, coefficient, tol", [("simply_supported", 0.00406235, 2e-6),
                                                     ("clamped", 0.00126532, 5e-5)])
def test_linear_square_plates(edge, coefficient, tol):
    """Uniform load q (Omega_p = -q/D): centre deflection alpha q a^4 / D (Timoshenko).

    P3 on a 16 x 16 crossed mesh: measured relative errors 1.2e-6 (SS) and 1.9e-5 (clamped);
    the reference coefficients are the series values to 6 digits (the SS one is checked
    against the Navier series in test_smoke_kirchhoff).
    """
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 16, 16, diagonal=mesh.DiagonalType.crossed,
                                  ghost_mode=mesh.GhostMode.shared_facet)
    plate = FvKPlate(msh, Material(E=1.0, D=2.0), [PlasticDensities(Omega_p=-1.0 / 2.0)],
                     edges={"boundary": edge}, degree=3)
    state = plate.solve()
    wc = state.evaluate("deflection", [(0.5, 0.5)])[0]
    assert abs(wc * 2.0 - coefficient) / coefficient < tol, wc
    assert state.stability == 0


# --- fold lines ------------------------------------------------------------------------------
@pytest.mark.parametrize("E, D, beta", [(40.0, 0.01, 8.0), (4000.0, 1.0, 32.0)])
@pytest.mark.parametrize("line", ["horizontal", "oblique"])
def test_fold_line_exact(E, D, beta, line):
    """A prescribed slope jump 2b on a conforming line: w is piecewise linear (in the P2 space),
    Phi = 0; the discrete solution is exact: slope jump 2b and stretching energy at round-off,
    whatever E, D and the penalty."""
    b = 0.0005
    ends = {"horizontal": ((0.0, 1.0), (2.0, 1.0)), "oblique": ((0.0, 0.3), (2.0, 1.7))}[line]
    geo = rectangle(MPI.COMM_WORLD, h=0.25, curves={"fold": Segment(*ends)},
                    points={"bottom_left": (0, 0), "bottom_right": (2, 0), "top_left": (0, 2)})
    plate = FvKPlate(geo, Material(E, D), [FoldLine("fold", 2 * b)], pins=CORNERS3, beta=beta)
    state = plate.solve()
    assert state.slope_jump("fold") == pytest.approx(2 * b, rel=1e-9)
    energies = state.energies()
    assert energies["stretching"] < 1e-20
    assert energies["bending"] < 1e-16 * max(1.0, D)
    assert state.stability == 0
    # w is the tent b * dist(x, L) plus the affine part fixed by the pins: check its kink.
    t = np.subtract(ends[1], ends[0]) / np.linalg.norm(np.subtract(ends[1], ends[0]))
    m = np.array([-t[1], t[0]])
    mid = np.add(ends[0], ends[1]) / 2
    pts = np.array([mid - 0.2 * m, mid, mid + 0.2 * m])
    wl, wm, wr = state.evaluate("deflection", pts)
    assert (wl + wr - 2 * wm) / 0.2 == pytest.approx(2 * b, rel=1e-8)


# --- screening -------------------------------------------------------------------------------
def test_disclination_density_screened_by_growth():
    """Theta smooth and Lap Q = -Theta: lambda_p = Theta + Lap Q = 0, so w = Phi = 0."""
    geo = paper_plate(MPI.COMM_WORLD, "centre_point", h=0.2)
    theta = lambda x: ufl.exp(-((x[0] - 1) ** 2 + (x[1] - 1) ** 2) / 0.1)  # noqa: E731
    alone = FvKPlate(geo, Material(40, 0.01), [DisclinationDensity(theta)], pins=CORNERS4)
    phi_alone = alone.solve().energies()["stretching"]
    both = FvKPlate(geo, Material(40, 0.01),
                    [DisclinationDensity(theta), StretchingGrowth(lambda x: -theta(x))],
                    pins=CORNERS4)
    state = both.solve()
    assert phi_alone > 1e-4
    assert state.energies()["stretching"] < 1e-14 * phi_alone
    assert state.max_abs_deflection() == 0.0


def test_reference_shape_is_stress_free():
    """A shallow shell w0 with free edges: w = w0, Phi = 0 exactly (w0 quadratic is in P2)."""
    geo = paper_plate(MPI.COMM_WORLD, "centre_point", h=0.25)

    def w0(x):  # zero at the three pinned corners (0,0), (2,0), (0,2)
        return 0.1 * x[0] * (x[0] - 2) - 0.05 * x[1] * (x[1] - 2) + 0.03 * x[0] * x[1]

    plate = FvKPlate(geo, Material(40, 0.01), [ReferenceShape(w0)], pins=CORNERS3)
    state = plate.solve()
    err = norm(plate.mesh, (ufl.split(state.u)[0] - w0(plate.x)) ** 2, 4)
    assert err < 1e-10  # measured 3e-12 (w0 ~ 0.1)
    assert state.energies()["stretching"] < 1e-20
    # Derived fields of the exact state: Hess w0 = [[0.2, 0.03], [0.03, -0.1]] everywhere.
    H = np.array([[0.2, 0.03], [0.03, -0.1]])
    D, nu = 0.01, 0.3
    M = D * ((1 - nu) * H + nu * np.trace(H) * np.eye(2))
    pts = [(0.3, 0.4), (1.7, 1.1)]
    assert np.allclose(state.evaluate(state.moments(), pts), M.ravel(), atol=1e-12)
    assert np.allclose(state.evaluate(state.gaussian_curvature(), pts), np.linalg.det(H),
                       atol=1e-12)
    assert np.allclose(state.evaluate(state.stresses(), pts), 0.0, atol=1e-9)


@pytest.mark.convergence
def test_compatible_plastic_curvature_gives_w_equal_u():
    """Lambda_p = Hess u (compatible): Omega_p = -Lap^2 u, lambda_p = -[u,u]/2 -> w = u, no
    stress (paper §3). Simply supported square, u = 0.05 sin(pi x) sin(pi y); errors fall
    at the P2 rate (measured L2 ratio 3.6-3.9 per halving)."""
    errs, stress = [], []
    for n in (8, 16):
        msh = unit_square(n)
        x = ufl.SpatialCoordinate(msh)
        u = 0.05 * ufl.sin(ufl.pi * x[0]) * ufl.sin(ufl.pi * x[1])
        src = PlasticDensities(lambda_p=-0.5 * bracket(u, u), Omega_p=-lap(lap(u)))
        plate = FvKPlate(msh, Material(40, 0.01), [src], edges={"boundary": "simply_supported"})
        state = plate.solve()
        errs.append(norm(msh, (ufl.split(state.u)[0] - u) ** 2, 8) / norm(msh, u**2, 8))
        stress.append(state.energies()["stretching"] / state.energies()["bending"])
    assert errs[1] < 0.02 and errs[0] / errs[1] > 3.0, errs
    assert stress[1] < stress[0] and stress[1] < 1e-3, stress


def test_uniform_twist_disclination_in_disc_is_stress_free():
    """Uniform twist density vartheta on a disc: psi = vartheta (r^2 - R^2)/2, so
    [psi,psi]/2 - vartheta^2 = 0: no stress, no deflection (to discretisation error)."""
    geo = disc(MPI.COMM_WORLD, radius=1.0, h=0.15,
               points={"p0": (0.5, 0.0), "p1": (-0.25, 0.433), "p2": (-0.25, -0.433)})
    plate = FvKPlate(geo, Material(40, 0.01), [TwistDisclination(0.3)], pins=["p0", "p1", "p2"])
    state = plate.solve()
    psi_ex = 0.3 * (plate.x[0] ** 2 + plate.x[1] ** 2 - 1.0) / 2
    # Polygonal boundary (h = 0.15): psi error O(h^2) ~ 7e-3 measured.
    assert norm(plate.mesh, (plate.psi - psi_ex) ** 2, 4) / norm(plate.mesh, psi_ex**2, 4) < 2e-2
    # Reference: the same density without the -vartheta^2 term's partner has energy E_ref.
    ref = FvKPlate(geo, Material(40, 0.01), [DisclinationDensity(0.09)], pins=["p0", "p1", "p2"])
    e_ref = ref.solve().energies()["stretching"]
    assert state.energies()["stretching"] < 1e-3 * e_ref
    assert state.max_abs_deflection() < 1e-10


# --- stability -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def square_centre():
    return paper_plate(MPI.COMM_WORLD, "centre_point", h=0.1)


def test_stability_of_flat_and_buckled_disclination(square_centre):
    """Small Theta: flat and stable; Theta = pi/3: flat unstable, buckled (saddle) stable."""
    mat = Material(40, 0.01)
    small = FvKPlate(square_centre, mat, [WedgeDisclination("centre", 1e-3)], pins=CORNERS4)
    assert small.solve().stability == 0
    large = FvKPlate(square_centre, mat, [WedgeDisclination("centre", np.pi / 3)], pins=CORNERS4)
    flat = large.solve()
    assert flat.max_abs_deflection() == 0.0
    assert flat.stability > 0

    def saddle(x):
        return (x[0] - 1) ** 2 - (x[1] - 1) ** 2

    buckled = large.solve(flat, perturbation=saddle, amplitude=0.5)
    assert buckled.stability == 0
    assert buckled.max_abs_deflection() > 0.05
    assert buckled.energies()["pi"] < flat.energies()["pi"]


def test_two_ranks_equal_serial(square_centre):
    """A buckled (nonlinear) state on COMM_WORLD equals the COMM_SELF one to solver tolerance."""
    def run(comm):
        geo = paper_plate(comm, "centre_point", h=0.2)
        plate = FvKPlate(geo, Material(40, 0.01), [WedgeDisclination("centre", np.pi / 3)],
                         pins=CORNERS4, options_prefix=f"fvk_cmp{comm.size}_")
        flat = plate.solve()
        # (the saddle: from the flat state a cone perturbation at h = 0.2 decays back)
        state = plate.solve(flat, perturbation=lambda x: (x[0] - 1) ** 2 - (x[1] - 1) ** 2,
                            amplitude=0.5)
        assert not state.returned_to_start and state.max_abs_deflection() > 0.1
        return state.energies(), state.evaluate("deflection", [(1.2, 1.0), (0.3, 1.7)])

    e_world, w_world = run(MPI.COMM_WORLD)
    e_self, w_self = run(MPI.COMM_SELF)
    for key in e_world:
        assert e_world[key] == pytest.approx(e_self[key], rel=1e-8, abs=1e-14)
    assert np.allclose(w_world, w_self, rtol=1e-7, atol=1e-12)


# --- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, message", [
    ({"E": 0.0, "D": 1.0}, "E = 0.0"),
    ({"E": 1.0, "D": -2.0}, "D = -2.0"),
    ({"E": 1.0, "D": 1.0, "nu": 1.0}, "nu = 1.0"),
    ({"E": 1.0, "D": 1.0, "nu": -1.5}, "nu = -1.5"),
])
@pytest.mark.no_mpi
def test_bad_material(kwargs, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        Material(**kwargs)


def test_bad_input_messages(square_centre):
    mat = Material(40, 0.01)
    with pytest.raises(ValueError, match="unknown defect site 'middle'"):
        FvKPlate(square_centre, mat, [WedgeDisclination("middle", 1.0)], pins=CORNERS3)
    with pytest.raises(ValueError, match="outside the mesh"):
        FvKPlate(square_centre, mat, [WedgeDisclination((3.0, 1.0), 1.0)], pins=CORNERS3)
    with pytest.raises(ValueError, match="unknown curve 'fold'"):
        FvKPlate(square_centre, mat, [FoldLine("fold", 0.01)], pins=CORNERS3)
    with pytest.raises(ValueError, match="rigid modes"):
        FvKPlate(square_centre, mat, [WedgeDisclination("centre", 1.0)], pins=CORNERS3[:2])
    with pytest.raises(ValueError, match="unknown edge 'north'"):
        FvKPlate(square_centre, mat, [], edges={"north": "clamped"})
    with pytest.raises(ValueError, match="unknown condition 'hinged'"):
        FvKPlate(square_centre, mat, [], edges={"top": "hinged"})
    with pytest.raises(ValueError, match="not a node"):
        FvKPlate(square_centre, mat, [], pins=CORNERS3 + [(0.5123, 0.7771)])
    with pytest.raises(TypeError, match="unknown defect"):
        FvKPlate(square_centre, mat, ["disclination"], pins=CORNERS3)
    with pytest.raises(ValueError, match="degree = 1"):
        FvKPlate(square_centre, mat, [], pins=CORNERS3, degree=1)


def test_pins_none_means_no_pins(square_centre):
    """Issue 25: ``pins=None`` is no pins (it raised a raw TypeError from tuple(None)): a plate
    held by a clamped edge solves exactly as with ``pins=()``; a free plate with ``pins=None``
    is refused for its rigid modes like one with ``pins=()``; a lone name or (x, y), which
    would be read letter by letter or number by number, is refused naming the value."""
    mat = Material(40, 0.01)
    defects = [WedgeDisclination("centre", 0.1)]
    states = [FvKPlate(square_centre, mat, defects, edges={"left": "clamped"}, pins=pins).solve()
              for pins in (None, ())]
    assert states[0].plate.pins == ()
    # the same problem: bitwise the same solve in serial; MUMPS on 2 ranks is not bitwise
    # reproducible from one factorisation to the next (reduction order), so round-off there
    a, b = (s.u.x.array for s in states)
    assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max()
    assert states[0].energies()["stretching"] > 0
    with pytest.raises(ValueError, match="rigid modes"):
        FvKPlate(square_centre, mat, defects, pins=None)
    for lone in ("bottom_left", (1.0, 1.0), 3):
        with pytest.raises(TypeError, match=r"pins = .* is not allowed; pins must be a list of "
                                            r"points \(names or \(x, y\)\), e\.g\. pins=\["):
            FvKPlate(square_centre, mat, defects, pins=lone)


def test_defects_none_or_one_defect(square_centre):
    """Issue 25: ``defects=None`` is no defects (it raised a raw TypeError from tuple(None)),
    a lone defect is a list of one (the same solve); a string, a number or a dict is refused
    naming the value."""
    mat = Material(40, 0.01)
    assert FvKPlate(square_centre, mat, None, pins=CORNERS3).defects == ()
    d = WedgeDisclination("centre", 0.1)
    one, listed = (FvKPlate(square_centre, mat, x, pins=CORNERS3) for x in (d, [d]))
    assert one.defects == listed.defects == (d,)
    for bad in ("disclination", 3, {"kind": "wedge"}):
        with pytest.raises(TypeError, match=r"defects = .* is not allowed: give a list of "):
            FvKPlate(square_centre, mat, bad, pins=CORNERS3)


def test_newton_failure_keeps_last_good_state(square_centre):
    """Too few iterations: NewtonError names the reason, iteration and residual; the plate's
    state is put back to the initial guess."""
    plate = FvKPlate(square_centre, Material(40, 0.01), [WedgeDisclination("centre", np.pi / 3)],
                     pins=CORNERS4)
    flat = plate.solve()
    before = plate.u.x.array.copy()
    with pytest.raises(NewtonError, match=r"DIVERGED_MAX_IT .* after 2 iterations") as info:
        plate.solve(flat, perturbation=lambda x: (x[0] - 1) ** 2 - (x[1] - 1) ** 2,
                    amplitude=0.5, snes_options={"snes_max_it": 2})
    assert info.value.iterations == 2 and info.value.residual > 0
    perturbed = plate.u.x.array
    assert np.array_equal(perturbed[plate.V[1][1]], before[plate.V[1][1]])
    assert not np.array_equal(perturbed[plate.V[0][1]], before[plate.V[0][1]])  # the guess


def test_dislocation_loop_slope_jump_converges():
    """An edge-dislocation loop (b = 0.001, unit diameter): the mean slope jump across the loop
    tends to 2b. Measured P2: 1.957e-3 (h = 0.2), 1.989e-3 (0.1), 1.997e-3 (0.05), rate ~2."""
    from fvk_dolfinx.defects import DislocationLoop

    errors = []
    for h in (0.2, 0.1):
        geo = rectangle(MPI.COMM_WORLD, h=h, curves={"loop": Circle((1, 1), 0.5)},
                        points={"bottom_left": (0, 0), "bottom_right": (2, 0), "top_left": (0, 2)})
        plate = FvKPlate(geo, Material(40, 0.01), [DislocationLoop("loop", 0.001)],
                         pins=CORNERS3)
        errors.append(abs(plate.solve().slope_jump("loop") - 0.002))
    assert errors[0] < 0.03 * 0.002 and errors[1] < errors[0] / 3, errors


def test_screw_dislocation_psi_and_stress():
    """Screw dislocation at the centre of a disc (Gaussian core r_c): psi against its closed
    form psi(r) = -(b/pi) [ln(R/r) - (E1(r^2/r_c^2) - E1(R^2/r_c^2)) / 2], and the flat-state
    membrane response against the same problem with the source [psi_ex, psi_ex]/2 given
    directly as lambda_p = -[psi_ex, psi_ex]/2 (checks the Poisson solve, its sign and the
    identity -1/2 int cof(Hess Phi) grad psi.grad psi = 1/2 int Phi [psi, psi])."""
    from scipy.special import exp1

    from fvk_dolfinx.defects import ScrewDislocation

    b, rc, R = 0.05, 0.15, 1.0
    geo = disc(MPI.COMM_WORLD, radius=R, h=0.1, refine={"o": (0.02, 0.3)},
               points={"o": (0.0, 0.0), "p0": (0.5, 0.0), "p1": (-0.25, 0.433),
                       "p2": (-0.25, -0.433)})
    pins = ["p0", "p1", "p2"]
    plate = FvKPlate(geo, Material(40, 0.01), [ScrewDislocation("o", b, core_radius=rc)],
                     pins=pins)
    r = np.linspace(0.05, 0.9, 12)
    psi_ex = -(b / np.pi) * (np.log(R / r) - 0.5 * (exp1(r**2 / rc**2) - exp1(R**2 / rc**2)))
    from fvk_dolfinx.point_sources import PointSource

    psi_h = np.array([PointSource(plate.psi.function_space, np.array([[x, 0.0]]),
                                  values=np.ones(1)).evaluate(plate.psi) for x in r])
    # Measured max error 1.4e-5 of max|psi| = 0.034 (0.04 %); 1 % leaves room for meshes.
    assert np.max(np.abs(psi_h - psi_ex)) < 0.01 * np.max(np.abs(psi_ex)), psi_h - psi_ex

    x = plate.x
    rr2 = x[0] ** 2 + x[1] ** 2
    dpsi = (b / np.pi) * (1 - ufl.exp(-rr2 / rc**2)) / rr2  # psi'(r)/r
    grad_psi = dpsi * ufl.as_vector([x[0], x[1]])
    hess_psi = ufl.grad(grad_psi)
    direct = FvKPlate(geo, Material(40, 0.01),
                      [PlasticDensities(lambda_p=-ufl.det(hess_psi))], pins=pins)
    e_screw = plate.solve().energies()["stretching"]
    e_direct = direct.solve().energies()["stretching"]
    # Measured 1.53605e-5 vs 1.53611e-5 (4e-5 relative); 1e-3 allows the psi error.
    assert e_screw == pytest.approx(e_direct, rel=1e-3), (e_screw, e_direct)
