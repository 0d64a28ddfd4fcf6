"""Finite defect cores (issue 16): closed forms, convergence under refinement, moving sites.

A cored wedge disclination or edge dislocation (:func:`fvk_dolfinx.defects.core_kernel`, a
Gaussian of radius r_c) has finite energies; the flat ones have closed forms
(docs/derivations/cores.md): a cored defect at the centre of a free disc, a dipole of
dislocations. The flat states are computed as in tests/test_closed_forms.py: w clamped
(it decouples from Phi at w = 0 and stays 0), Phi free (``Phi = d_n Phi = 0``), so the
stretching energy is the free disc's.
"""

import math
import warnings

from mpi4py import MPI

import numpy as np
import pytest
from scipy import integrate, special

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.defects import (
    EULER_GAMMA,
    EdgeDislocation,
    WedgeDisclination,
    core_kernel,
    core_refinement,
    cored_dipole_interaction,
    cored_disclination_energy,
    cored_dislocation_energy,
)
from fvk_dolfinx.geometry import disc, paper_plate
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

R, E, D = 1.0, 1.0, 1.0  # disc radius, moduli (D large: the flat state is stable)
B, OMEGA = 0.01, 0.1  # Burgers vector length, disclination angle
RC = 0.05  # core radius of the centred defects
PAPER = Material(40.0, 0.01, 0.3)  # the paper's plate (E = 40, D = 0.01)
THREE_CORNERS = ["bottom_left", "bottom_right", "top_left"]


def say(comm, *args):
    if comm.rank == 0:
        print(*args)


def flat_energy(comm, defects, points, h, degree, cells_per_radius=4.0, refine=None):
    """Stretching energy of the flat state on the disc, and the plate's number of dofs."""
    refine = refine if refine is not None else core_refinement(defects, None, cells_per_radius)
    geo = disc(comm, radius=R, h=h, points=points, refine=refine)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # coarse cores warn; the errors are measured here
        plate = FvKPlate(geo, Material(E, D), defects, edges={"boundary": "clamped"},
                         degree=degree)
    state = plate.solve(snes_options={"snes_rtol": 1e-8})
    assert state.max_abs_deflection() == 0.0
    return state.energies()["stretching"], plate.W.dofmap.index_map.size_global * 2


def rates(values, reference=None):
    """log2 of the ratios of successive errors (against reference) or differences."""
    v = np.asarray(values)
    err = np.abs(v - reference) if reference is not None else np.abs(np.diff(v))
    return err, np.log2(err[:-1] / err[1:])


# --- 1. the closed forms themselves -----------------------------------------------------------


@pytest.mark.serial
def test_closed_forms_against_quadrature():
    """The final formulas against quadrature of the radial integrals they come from (§2, §3)
    and of the core-smoothed kernel (§4): relative 1e-9 (quadrature tolerance 1e-12), 1e-4
    for r_c = 0.3 R, where the dropped exp(-R^2/r_c^2) terms show."""
    for rc in (0.02, 0.1, 0.3):
        tol = 1e-9 if rc < 0.2 else 1e-4  # dropped terms exp(-R^2/rc^2) ~ 1e-5 at rc = 0.3

        def ein(x):
            return EULER_GAMMA + np.log(x) + special.exp1(x) if x > 0 else 0.0

        def F(r, rc=rc):  # Psi of the disclination, up to -(E Om / 2 pi)
            return 0.5 * ein(r**2 / rc**2)

        opts = {"epsabs": 0, "epsrel": 1e-12, "limit": 200, "points": [rc, 3 * rc]}
        mean = integrate.quad(lambda r: F(r) * 2 * math.pi * r, 0, R, **opts)[0] / (math.pi * R**2)
        var = integrate.quad(lambda r, m=mean: (F(r) - m) ** 2 * 2 * math.pi * r, 0, R,
                             **opts)[0]
        U = E * OMEGA**2 / (8 * math.pi**2) * var
        assert U == pytest.approx(cored_disclination_energy(E, OMEGA, R, rc), rel=tol)

        def psi_p(r, rc=rc):  # the particular solution of the dislocation's mode 1
            return B * E / math.pi * (-special.expm1(-r**2 / rc**2)) / r

        i2 = integrate.quad(lambda r: psi_p(r) ** 2 * r, 0, R, **opts)[0]
        i1 = integrate.quad(lambda r: psi_p(r) * r**2, 0, R, **opts)[0]
        U = math.pi / (2 * E) * (i2 - 4 / R**4 * i1**2)
        assert U == pytest.approx(cored_dislocation_energy(E, B, R, rc), rel=tol)

    # §4: U_12 = 4 E b^2 d_22 (Gamma * g * g)(d), by Gauss-Hermite (g * g: second moment
    # 2 r_c^2) at d = 8 r_c, where the log singularity of d_22 Gamma carries weight e^-32.
    rc = 0.02
    t, w = np.polynomial.hermite.hermgauss(80)
    y = math.sqrt(2) * rc * np.stack(np.meshgrid(t, t), -1).reshape(-1, 2)
    weights = np.outer(w, w).ravel() / math.pi
    for angle in (0.0, 0.7, math.pi / 2):
        d = 8 * rc * np.array([math.cos(angle), math.sin(angle)])
        z = d - y
        r2 = (z**2).sum(axis=1)
        d22 = (np.log(r2) + 1 + 2 * z[:, 1] ** 2 / r2) / (8 * math.pi)
        U12 = 4 * E * B**2 * (weights * d22).sum()
        assert U12 == pytest.approx(cored_dipole_interaction(E, B, d, rc), rel=1e-9)


def green_regular(x, xi, radius=R):
    """Boggio's clamped Green's function minus r^2 ln r / 8 pi (smooth; cores.md §4)."""
    X, Y = np.asarray(x) / radius, np.asarray(xi) / radius
    A = ((X - Y) ** 2).sum()
    Bk = 1 - 2 * (X * Y).sum() + (X * X).sum() * (Y * Y).sum()
    return radius**2 / (16 * math.pi) * (-A * math.log(Bk) - 2 * A * math.log(radius)
                                          + (1 - (X * X).sum()) * (1 - (Y * Y).sum()))


def image_energy(sites, burgers, radius=R, eps=1e-4):
    """1/2 sum_ij 4E (b_i x grad_x)(b_j x grad_xi) G_reg(xi_i, xi_j), central differences
    (truncation ~eps^2, round-off ~1e-16 |G| / eps^2 ~ 1e-9 of the terms; measured 7e-9)."""
    u = [np.array([-b[1], b[0]]) for b in burgers]  # b x grad = u . grad
    size = [np.linalg.norm(v) for v in u]  # steps along the unit directions, eps long
    u = [v / n for v, n in zip(u, size)]
    out = 0.0
    for i, xi in enumerate(sites):
        for j, xj in enumerate(sites):
            def f(a, c, i=i, j=j, xi=xi, xj=xj):
                return green_regular(np.asarray(xi) + a * eps * u[i],
                                     np.asarray(xj) + c * eps * u[j], radius)
            mixed = (f(1, 1) - f(1, -1) - f(-1, 1) + f(-1, -1)) / (4 * eps**2)
            out += 0.5 * 4 * E * size[i] * size[j] * mixed
    return out


def self_energy(b, rc):
    """The core-smoothed free-space self part (E c^2/8pi)[-ln r_c + (gamma - ln 2)/2 - 1]."""
    return E * b**2 / (2 * math.pi) * (-math.log(rc) + 0.5 * (EULER_GAMMA - math.log(2)) - 1)


def dipole_energy(b, rc, sites):
    """Closed form of ``b e1`` at sites[0] and ``-b e1`` at sites[1] in the disc."""
    d = np.asarray(sites[0]) - np.asarray(sites[1])
    return (2 * self_energy(b, rc) + cored_dipole_interaction(E, b, d, rc)
            + image_energy(sites, [(b, 0.0), (-b, 0.0)]))


@pytest.mark.serial
def test_dipole_closed_form_reduces_to_the_centred_one():
    """One dislocation at the centre of discs R = 1, 2: self part + images = §3 without its
    O(r_c^2/R^2) terms (the images are taken for point sources)."""
    for radius in (1.0, 2.0):
        for b in ((B, 0.0), (0.3 * B, -0.8 * B)):
            total = self_energy(math.hypot(*b), RC) + image_energy([(0.0, 0.0)], [b], radius)
            q = (RC / radius) ** 2
            exact = cored_dislocation_energy(E, math.hypot(*b), radius, RC)
            exact -= E * (b[0] ** 2 + b[1] ** 2) / (2 * math.pi) * (2 * q - q * q)
            assert total == pytest.approx(exact, rel=1e-7)


# --- 2. finite elements against the closed forms ------------------------------------------------


@pytest.mark.serial
def test_flat_centred_energies_p3(comm):
    """P3, h = 0.1, cores resolved to r_c/4: the free disc's stretching energies.

    Tolerances: twice the measured errors (5.7e-4 dislocation, 1.8e-3 disclination), which
    converge at rate 2 (test_flat_convergence); the disclination's is mostly the polygonal
    edge (its energy ~ R^2, the inscribed polygon's area is short by ~h^2/(12 R^2)).
    The two Burgers directions give the same energy (isotropy): 1e-4, measured 6e-6 (a Dirac
    source on a graded mesh: 1.3%, issue 16).
    """
    pts = {"o": (0.0, 0.0)}
    U = {}
    for name, burgers in (("e1", (B, 0.0)), ("e2", (0.0, B)),
                          ("oblique", (B * math.cos(0.6), B * math.sin(0.6)))):
        U[name], n = flat_energy(comm, [EdgeDislocation("o", burgers, core_radius=RC)], pts,
                                 0.1, 3)
    Ud, _ = flat_energy(comm, [WedgeDisclination("o", OMEGA, core_radius=RC)], pts, 0.1, 3)
    exact_b = cored_dislocation_energy(E, B, R, RC)
    exact_d = cored_disclination_energy(E, OMEGA, R, RC)
    errs = {k: v / exact_b - 1 for k, v in U.items()}
    say(comm, f"\n[cores P3 h=0.1 dofs={n}] dislocation rel err "
        + " ".join(f"{k}={v:.2e}" for k, v in errs.items())
        + f"; disclination {Ud / exact_d - 1:.2e}; |e1-e2|/U = {abs(U['e1'] / U['e2'] - 1):.1e}")
    assert max(abs(e) for e in errs.values()) < 1.2e-3
    assert abs(Ud / exact_d - 1) < 3.5e-3
    assert abs(U["e1"] / U["e2"] - 1) < 1e-4


@pytest.mark.serial
def test_dipole_energy_vs_separation_p3(comm):
    """b e1 and -b e1 at separation d (0.1 to 0.4, across and along the Burgers vector),
    r_c = 0.02, P3: within 1e-3 of the closed form (measured <= 4.7e-4). The closed form
    changes by 2 (E c^2/8pi) ln 2 per doubling of d and by 4% with the angle: the check
    tells separations and orientations apart."""
    rc, out = 0.02, []
    for d, angle in ((0.1, 90), (0.2, 90), (0.4, 90), (0.2, 0)):
        t = math.radians(angle)
        half = 0.5 * d * np.array([math.cos(t), math.sin(t)])
        sites = [tuple(half), tuple(-half)]
        defects = [EdgeDislocation("p", (B, 0.0), core_radius=rc),
                   EdgeDislocation("q", (-B, 0.0), core_radius=rc)]
        U, _ = flat_energy(comm, defects, {"p": sites[0], "q": sites[1]}, 0.1, 3)
        exact = dipole_energy(B, rc, sites)
        out.append((d, angle, U, exact))
    say(comm, "\n[dipole P3] " + "; ".join(f"d={d} phi={a}: U={u:.5e} rel err {u / e - 1:.1e}"
                                          for d, a, u, e in out))
    assert all(abs(u / e - 1) < 1e-3 for *_, u, e in out)


# --- 3. convergence under refinement ------------------------------------------------------------
# The family: h and the core size h_core = r_c / (4 (0.1/h)) halve together.


@pytest.mark.convergence
def test_flat_convergence(comm):
    """Flat, centred: errors against the closed forms fall at a measured rate; without a core
    the dislocation's energy grows by (E c^2/8pi) ln 2 per halving of h (it depends on h).

    Measured: P2 rates 1.23, 1.48 (dislocation), 1.57, 1.78 (disclination); P3 1.97
    (dislocation), 2.00 (disclination), limited by the polygonal edge (O(h^2)); the Dirac
    increments 0.94 and 1.10 x (E c^2/8 pi) ln 2.
    """
    hs = (0.2, 0.1, 0.05)
    pts = {"o": (0.0, 0.0)}
    exact = {"dislocation": cored_dislocation_energy(E, B, R, RC),
             "disclination": cored_disclination_energy(E, OMEGA, R, RC)}
    make = {"dislocation": lambda rc: EdgeDislocation("o", (B, 0.0), core_radius=rc),
            "disclination": lambda rc: WedgeDisclination("o", OMEGA, core_radius=rc)}
    for degree, levels, low in ((2, hs, 1.2), (3, hs[:2], 1.7)):
        for kind in ("dislocation", "disclination"):
            U = [flat_energy(comm, [make[kind](RC)], pts, h, degree, 0.4 / h)[0]
                 for h in levels]
            err, rate = rates(U, exact[kind])
            say(comm, f"\n[flat P{degree} {kind}] rel err "
                + " ".join(f"{e / exact[kind]:.2e}" for e in err)
                + " rates " + " ".join(f"{r:.2f}" for r in rate))
            assert np.all(rate > low)
    dirac = [flat_energy(comm, [make["dislocation"](None)], pts, h, 2,
                         refine={"o": (RC / (4 * 0.1 / h), 2.5 * RC)})[0] for h in hs]
    growth = np.diff(dirac) / (E * B**2 / (2 * math.pi) * math.log(2))
    say(comm, f"\n[flat P2 Dirac dislocation] U = {dirac}; increments / ((E c^2/8pi) ln 2) = "
        f"{growth}")
    assert np.all(np.abs(growth - 1) < 0.25)


def _paper_plate(comm, h, defect):
    """The paper's plate, the core (or the Dirac's neighbourhood) refined to h/4."""
    refine = ({"centre": (h / 4, 0.25)} if defect.core_radius is None
              else core_refinement([defect], None, 4 * defect.core_radius / h))
    return paper_plate(comm, "centre_point", h=h, refine=refine)


def _edge1(comm, h, core):
    """edge1 (b = 0.025, three corners): Newton from the flat state along its buckling mode."""
    d = EdgeDislocation("centre", (1.0, 0.0), core_radius=core)  # strength lam = b
    plate = FvKPlate(_paper_plate(comm, h, d), PAPER, [d], pins=THREE_CORNERS, strength=0.025)
    return buckled_state(plate, 0.025, signs=(1,), log=lambda m: None)[0]


def _cone(comm, h, core):
    """s = -1 (four corners): Newton from a cone of height 0.75 (its max |w|)."""
    d = WedgeDisclination("centre", -math.pi / 3, core_radius=core)
    plate = FvKPlate(_paper_plate(comm, h, d), PAPER, [d], pins=THREE_CORNERS + ["top_right"])
    return plate.solve(perturbation=lambda x: math.sqrt(2) - np.hypot(x[0] - 1, x[1] - 1),
                       amplitude=0.75)


@pytest.mark.convergence
@pytest.mark.parametrize("kind", ["edge1", "cone"])
def test_buckled_convergence(comm, kind):
    """The buckled edge1 state (b = 0.025) and the cone (s = -1) on the paper's plate,
    r_c = 0.1, P2, h = 0.2, 0.1, 0.05 (cores at h/4): bending, stretching and total energies
    converge, successive differences falling at rate > 1 (measured 1.28 to 1.55) to below 3%
    of the energy (measured <= 2.0%, edge1's bending). Without a core, edge1's stretching
    energy grows by (E c^2/8 pi) ln 2 from h = 0.2 to 0.1 (within 20%; measured 0.997 of it):
    it depends on h."""
    solve = _edge1 if kind == "edge1" else _cone
    values = {"bending": [], "stretching": [], "pi": []}
    for h in (0.2, 0.1, 0.05):
        state = solve(comm, h, 0.1)
        assert state.stability == 0 and state.max_abs_deflection() > 0.1
        for k, v in state.energies().items():
            values[k].append(v)
    diffs = {k: rates(v) for k, v in values.items()}
    say(comm, f"\n[buckled {kind} P2 r_c=0.1, h = 0.2, 0.1, 0.05] " + " ".join(
        f"{k}: {np.round(v, 7).tolist()} rate {diffs[k][1][0]:.2f};" for k, v in values.items()))
    for k, (err, rate) in diffs.items():
        assert rate[0] > 1.0 and err[-1] < 0.03 * abs(values[k][-1])
    if kind == "edge1":
        dirac = [solve(comm, h, None).energies()["stretching"] for h in (0.2, 0.1)]
        growth = (dirac[1] - dirac[0]) / (PAPER.E * 0.05**2 / (8 * math.pi) * math.log(2))
        say(comm, f"[buckled edge1, Dirac] stretching {dirac}: growth / ((E c^2/8pi) ln 2) = "
            f"{growth:.3f}")
        assert abs(growth - 1) < 0.2


# --- 4. moving a core, refusals, case files ----------------------------------------------------


def test_moving_a_cored_site(comm):
    """Assigning ``site`` moves the core in the compiled forms: the energy equals that of a
    plate built with the defect there (same mesh, to the solver's tolerance); a Dirac defect
    refuses to move once a plate is built."""
    rc, new = 0.1, (0.15, -0.1)
    geo = disc(comm, radius=R, h=0.2, points={"o": (0.0, 0.0)}, refine={"o": (rc / 4, 0.5)})
    moving = WedgeDisclination("o", OMEGA, core_radius=rc)
    plate = FvKPlate(geo, Material(E, D), [moving], edges={"boundary": "clamped"})
    opts = {"snes_rtol": 1e-8}
    U0 = plate.solve(snes_options=opts).energies()["stretching"]
    form = plate._F
    moving.site = new
    U1 = plate.solve(snes_options=opts).energies()["stretching"]
    fresh = FvKPlate(geo, Material(E, D), [WedgeDisclination(new, OMEGA, core_radius=rc)],
                     edges={"boundary": "clamped"})
    U2 = fresh.solve(snes_options=opts).energies()["stretching"]
    say(comm, f"\n[move] U(centre) = {U0:.6e}, moved {U1:.6e}, fresh plate {U2:.6e}")
    assert plate._F is form  # nothing recompiled
    assert abs(U1 / U2 - 1) < 1e-8 and abs(U1 / U0 - 1) > 1e-2
    dirac = WedgeDisclination("o", OMEGA)
    kept = FvKPlate(geo, Material(E, D), [dirac], edges={"boundary": "clamped"})  # noqa: F841
    with pytest.raises(ValueError, match="a Dirac defect cannot move"):
        dirac.site = new


def test_refusals(comm):
    """A bad core radius, a mesh too coarse for the core, a core cut by the boundary."""
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="core_radius"):
            EdgeDislocation("o", (B, 0.0), core_radius=bad)
    geo = disc(comm, radius=R, h=0.2, points={"o": (0.0, 0.0)})
    with pytest.raises(ValueError, match="smaller than the cells near the site"):
        FvKPlate(geo, Material(E, D), [EdgeDislocation("o", (B, 0.0), core_radius=0.05)],
                 edges={"boundary": "clamped"})
    geo = disc(comm, radius=R, h=0.04, points={"o": (0.0, 0.0)})
    with pytest.raises(ValueError, match="cut by the boundary"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        FvKPlate(geo, Material(E, D), [WedgeDisclination((0.93, 0.0), OMEGA, core_radius=0.1)],
                 edges={"boundary": "clamped"})


def _case(core):
    defect = {"type": "edge_dislocation", "site": "centre", "burgers": [B, 0.0]}
    if core is not None:
        defect["core_radius"] = core
    return cases.parse_case({
        "geometry": {"builder": "paper_plate", "case": "centre_point", "h": 0.4},
        "material": {"E": 1.0, "D": 1.0}, "defects": [defect],
        "supports": {"pins": ["bottom_left", "bottom_right", "top_left"]}})


def test_case_file_core_radius(comm):
    """``core_radius`` in a case: the mesh is refined to r_c/4 about the site by default, the
    defect is cored, and the summary says whether energies depend on the mesh."""
    rc = 0.1
    case = _case(rc)
    geo = cases.build_geometry(case, comm)
    plate = cases.build_plate(case, geo)
    assert plate.defects[0].core_radius == rc
    from fvk_dolfinx.defects import core_resolution

    h_near = core_resolution(plate, plate.site("centre"), rc)
    assert h_near <= 1.5 * rc / 4  # gmsh's sizes: within 1.5 of the requested (measured 1.2)
    state = plate.solve()
    assert state.summary()["energy_depends_on_mesh"] is False
    dirac = cases.build_plate(_case(None), cases.build_geometry(_case(None), comm))
    reason = dirac.solve().summary()["energy_depends_on_mesh"]
    assert "ln(1/h)" in reason and "core_radius" in reason
    with pytest.raises(cases.CaseError, match="core_radius"):
        _case(-1.0)


# --- 5. ranks -----------------------------------------------------------------------------------


def test_cored_energy_same_on_any_number_of_ranks(comm):
    """The cored flat energies on COMM_WORLD and on COMM_SELF agree (the same gmsh mesh, only
    its distribution differs) to 1e-8 (measured 6e-10, round-off of the factorisations; the
    Newton rtol is 1e-8): the kernel quadrature and the checks are parallel."""
    defects = [EdgeDislocation("o", (B, 0.0), core_radius=RC),
               WedgeDisclination((0.1, 0.05), OMEGA, core_radius=RC)]
    U = [flat_energy(c, defects, {"o": (0.0, 0.0)}, 0.2, 2,
                     refine={"o": (RC / 4, 0.3)})[0] for c in (comm, MPI.COMM_SELF)]
    say(comm, f"\n[ranks] {comm.size} ranks: U = {U[0]:.12e}, 1 rank: {U[1]:.12e}")
    assert abs(U[0] / U[1] - 1) < 1e-8


def test_kernel_normalisation(comm):
    """int g = 1 and int |x|^2 g = r_c^2 on a mesh refined to r_c/4 (quadrature 2k + 4)."""
    import ufl
    from dolfinx import fem

    rc = 0.05
    geo = disc(comm, radius=R, h=0.2, points={"o": (0.0, 0.0)},
               refine=core_refinement([EdgeDislocation("o", (B, 0.0), core_radius=rc)]))
    x = ufl.SpatialCoordinate(geo.mesh)
    g = core_kernel(x, (0.0, 0.0), rc)
    dx = ufl.Measure("dx", geo.mesh, metadata={"quadrature_degree": 8})
    mass = comm.allreduce(fem.assemble_scalar(fem.form(g * dx)))
    second = comm.allreduce(fem.assemble_scalar(fem.form(ufl.inner(x, x) * g * dx)))
    say(comm, f"\n[kernel] int g - 1 = {mass - 1:.1e}, int r^2 g / r_c^2 - 1 = "
        f"{second / rc**2 - 1:.1e}")
    assert abs(mass - 1) < 1e-6 and abs(second / rc**2 - 1) < 1e-5


# --- 6. all cores as one field (issue 21) ---------------------------------------------------------


def _three_cores(comm, rc=0.05):
    """Two edge dislocations and a wedge disclination, cored, at named points of a disc."""
    pts = {"a": (0.3, 0.1), "b": (-0.25, 0.3), "c": (0.05, -0.4)}
    defects = [EdgeDislocation("a", (B, 0.4 * B), core_radius=rc),
               WedgeDisclination("b", OMEGA, core_radius=rc),
               EdgeDislocation("c", (-0.7 * B, B), core_radius=rc)]
    geo = disc(comm, radius=R, h=0.2, points=pts, refine=core_refinement(defects))
    return geo, defects


def test_core_field_equals_the_kernel_terms(comm):
    """The one quadrature field holds the N Gaussian terms of the forms it replaced: the cores'
    energy term and its residual vector, evaluated at a solved state, agree with the sum of the
    UFL kernels (core_kernel, the same quadrature degree 2k + 4) to 1e-12 relative (the kernels
    are sampled at the same points; beyond CORE_TRUNCATION r_c they are below 2e-16 of their
    peak); the field is one form term, whatever N."""
    import ufl
    from dolfinx import fem, la

    from fvk_dolfinx.defects import CORE_QUADRATURE_EXTRA, plate_cores

    geo, defects = _three_cores(comm)
    plate = FvKPlate(geo, Material(E, D), defects, edges={"boundary": "clamped"})
    state = plate.solve(snes_options={"snes_rtol": 1e-8})
    plate.set_state(state.u.x.petsc_vec, state.lam)
    dxc = plate.dx().reconstruct(metadata={"quadrature_degree": 2 * 2 + CORE_QUADRATURE_EXTRA})
    dphi = ufl.grad(plate.airy)
    old = 0
    for d in defects:
        g = core_kernel(plate.x, plate.site(d.site)[:2], d.core_radius)
        if isinstance(d, WedgeDisclination):
            old += -plate.strength * d.angle * g * plate.airy * dxc
        else:
            b1, b2 = d.burgers
            old += -plate.strength * 2.0 * g * (b1 * dphi[1] - b2 * dphi[0]) * dxc
    new = plate_cores(plate).energy(plate)
    values = [comm.allreduce(fem.assemble_scalar(fem.form(f)), op=MPI.SUM) for f in (old, new)]
    v = ufl.TestFunction(plate.W)
    vectors = []
    for f in (old, new):
        b = fem.assemble_vector(fem.form(ufl.derivative(f, plate.evaluation_point, v)))
        b.scatter_reverse(la.InsertMode.add)
        vectors.append(b.array[:b.index_map.size_local * b.block_size])
    scale = comm.allreduce(float(np.abs(vectors[0]).max()), op=MPI.MAX)
    diff = comm.allreduce(float(np.abs(vectors[0] - vectors[1]).max()), op=MPI.MAX)
    say(comm, f"\n[core field] term {values[0]:.12e} vs {values[1]:.12e}; residual "
        f"{diff / scale:.1e} relative")
    assert abs(values[1] / values[0] - 1) < 1e-12
    assert diff < 1e-12 * scale
    assert len(plate.Pi.integrals()) == len(FvKPlate(geo, Material(E, D), defects[:1], edges={
        "boundary": "clamped"}).Pi.integrals())  # one term for one core or three


def test_moving_refills_the_core_field(comm):
    """Moving a core refills its field in place: after a walk and back the field is the fresh
    one (1e-14 of its maximum); moved from the centre to 0.35 off it, a dislocation's energy
    changes as the closed form says (its image energy in the free disc, cores.md §4: the
    self part is the same), within 5% of the change (P2, h = 0.2, cores at r_c/4; measured
    2.1%); the forms are not rebuilt."""
    from fvk_dolfinx.core_field import CoreField
    from fvk_dolfinx.defects import CORE_QUADRATURE_EXTRA, plate_cores

    rc, off = 0.05, (0.5, 0.0)
    pts = {"o": (0.0, 0.0), "p": off}
    moving = EdgeDislocation("o", (B, 0.0), core_radius=rc)
    geo = disc(comm, radius=R, h=0.2, points=pts, refine={k: (rc / 4, 0.25) for k in pts})
    plate = FvKPlate(geo, Material(E, D), [moving], edges={"boundary": "clamped"})
    field = plate_cores(plate)
    start, form = field.field.x.array.copy(), plate._F
    opts = {"snes_rtol": 1e-10}
    U0 = plate.solve(snes_options=opts).energies()["stretching"]
    for site in ((0.05, 0.04), (-0.04, 0.03), (0.0, 0.0)):
        moving.site = site
    assert np.abs(field.field.x.array - start).max() <= 1e-14 * np.abs(start).max()
    moving.site = off
    fresh = CoreField(plate, [moving], 2 * plate.degree + CORE_QUADRATURE_EXTRA)
    assert np.abs(field.field.x.array - fresh.field.x.array).max() <= 1e-14 * np.abs(
        start).max()
    U1 = plate.solve(snes_options=opts).energies()["stretching"]
    change = image_energy([off], [(B, 0.0)]) - image_energy([(0.0, 0.0)], [(B, 0.0)])
    say(comm, f"\n[move field] U(o) = {U0:.6e}, U(p) = {U1:.6e}: change {U1 - U0:.4e}, "
        f"closed form {change:.4e} ({(U1 - U0) / change - 1:.1e})")
    assert plate._F is form
    assert abs((U1 - U0) / change - 1) < 0.05
    with pytest.raises(ValueError, match="smaller than the cells near the site"):
        moving.site = (0.8, 0.0)  # out of the refined zone
    assert np.allclose(field.sites[0], off)  # a refused move leaves the core where it was
