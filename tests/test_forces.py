"""Configurational forces on defects (issue 11; docs/derivations/forces.md).

Flat checks on a free disc (R = 1, E = 1; w clamped with D = 1, as in test_closed_forms, so
that the flat state is the only one and w = 0): the image force on an edge dislocation and on a
wedge disclination against closed forms derived from Boggio's Green's function, the force
between two dislocations (pair plus images, exact in the disc; the infinite-sheet
Peach-Koehler value printed beside it), independence of the annulus, zero forces by symmetry,
the rate under refinement, 2 ranks against 1. Then buckled states: the force against a
central finite difference of the total energy of two full solves with a cored defect, and the
relaxation driver.
"""

import math

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem
from test_closed_forms import dislocation_airy

from fvk_dolfinx.analysis.annulus import ForceLimitError
from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.analysis.forces import annulus_force, defect_forces
from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.defects import (
    CORE_QUADRATURE_EXTRA,
    BendingGrowth,
    Defect,
    DisclinationDensity,
    EdgeDislocation,
    FoldLine,
    PlasticDensities,
    ReferenceShape,
    ScrewDislocation,
    StretchingGrowth,
    TwistDisclination,
    WedgeDisclination,
    core_kernel,
)
from fvk_dolfinx.geometry import Circle, Segment, disc, rectangle
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

R, E = 1.0, 1.0
B = 0.01  # |beta|
OM = 0.1  # disclination angle
H, H_CORE = 0.05, 0.01
SITE = (0.3, 0.1)
OBLIQUE = (math.cos(0.6), math.sin(0.6))
SNES = {"snes_rtol": 1e-10}


def say(comm, *args):
    if comm.rank == 0:
        print(*args, flush=True)


# --- closed forms (docs/derivations/forces.md) -------------------------------------------------


def perp(beta):
    """p = e3 x beta."""
    return np.array([-beta[1], beta[0]])


def image_force(y, beta, radius=R):
    """Image force on a dislocation at y in a free disc (forces.md §5)."""
    y, beta = np.asarray(y, float), np.asarray(beta, float)
    p = perp(beta)
    return E / (np.pi * radius**2) * ((beta @ beta) * y / (1 - y @ y / radius**2) - p * (p @ y))


def disclination_force(y, angle, radius=R):
    """Force on a wedge disclination at y in a free disc (forces.md §6)."""
    y = np.asarray(y, float)
    rho = np.linalg.norm(y) / radius
    return E * angle**2 * radius / (8 * np.pi) * rho * (1 - rho**2) * y / np.linalg.norm(y)


def pair_force_infinite(d, beta_a, beta_b):
    """Force on dislocation a from b in an infinite sheet, d = x_a - x_b (forces.md §4)."""
    d, ba, bb = (np.asarray(v, float) for v in (d, beta_a, beta_b))
    pa, pb = perp(ba), perp(bb)
    r2 = d @ d
    return E / np.pi * ((ba @ bb) * d / r2 + (pa * (pb @ d) + pb * (pa @ d)) / r2
                        - 2 * (pa @ d) * (pb @ d) * d / r2**2)


def pair_force_disc(xa, beta_a, xb, beta_b, step=1e-4):
    """Exact force on a in the disc: its own image force plus 2 Hess Phi_b(x_a) p_a (forces.md §3).

    Phi_b is the full disc field of b (Boggio), its Hessian by central differences: truncation
    ~(step/|x_a - x_b|)^2 ~ 1e-6 relative, round-off ~eps |Phi|/step^2 ~ 1e-10 relative.
    """
    xa = np.asarray(xa, float)

    def phi(x):
        return dislocation_airy(np.atleast_2d(x), beta_b, np.asarray(xb, float))[0]

    hess = np.zeros((2, 2))
    e = np.eye(2) * step
    for i in range(2):
        for j in range(2):
            hess[i, j] = (phi(xa + e[i] + e[j]) - phi(xa + e[i] - e[j]) - phi(xa - e[i] + e[j])
                          + phi(xa - e[i] - e[j])) / (4 * step**2)
    return image_force(xa, beta_a) + 2 * hess @ perp(beta_a)


@pytest.mark.no_mpi
def test_closed_forms_are_derivatives_of_the_energy():
    """The closed-form forces are -grad of their energies (forces.md §5, §6), and the pair force
    in the disc tends to the infinite-sheet one as the pair shrinks."""
    y, beta, d = np.array([0.31, -0.17]), np.array(OBLIQUE) * B, 1e-6
    p = perp(beta)

    def u_img(y):
        return E / (2 * np.pi) * ((beta @ beta) * np.log(1 - y @ y) + (p @ y) ** 2)

    def u_disc(y):
        return E * OM**2 * (1 - y @ y) ** 2 / (32 * np.pi)

    for u, f in ((u_img, image_force(y, beta)), (u_disc, disclination_force(y, OM))):
        fd = -np.array([(u(y + e) - u(y - e)) / (2 * d) for e in np.eye(2) * d])
        assert np.allclose(fd, f, rtol=1e-7, atol=0)  # central differences: round-off ~eps/d
    for s in (0.1, 0.01):  # images: relative size ~ s^2
        xa, xb = np.array([s, 0.0]), np.array([-s, 0.0])
        exact = pair_force_disc(xa, (B, 0), xb, (B, 0), step=1e-3 * s)
        free = pair_force_infinite(xa - xb, (B, 0), (B, 0))
        assert np.linalg.norm(exact - free) < 5 * s**2 * np.linalg.norm(free)


# --- finite elements --------------------------------------------------------------------------


def disc_plate(comm, defects, points, h=H, h_core=H_CORE, degree=2):
    geo = disc(comm, radius=R, h=h, points=points, refine={n: (h_core, 0.05) for n in points})
    return FvKPlate(geo, Material(E, 1.0), defects, edges={"boundary": "clamped"}, degree=degree)


def flat_solve(plate):
    state = plate.solve(snes_options=SNES)
    assert state.max_abs_deflection() == 0.0
    return state


@pytest.mark.parametrize("m", [(1.0, 0.0), (0.0, 1.0), OBLIQUE], ids=["e1", "e2", "oblique"])
def test_image_force_on_dislocation_in_disc(comm, m):
    """Edge dislocation at (0.3, 0.1) in a free disc, P2: the computed force within 2% of the
    closed form (measured 0.18% for e1, 0.67% for e2); glide and climb components as well."""
    beta = np.array(m) * B
    state = flat_solve(disc_plate(comm, [EdgeDislocation("o", tuple(beta))], {"o": SITE}))
    (f,) = defect_forces(state)
    exact = image_force(SITE, beta)
    err = np.linalg.norm(np.array(f["force"]) - exact) / np.linalg.norm(exact)
    say(comm, f"\n[image force {m}] computed {f['force']} closed form {exact.tolist()} "
        f"rel. error {err:.2e} radii {f['radii']}")
    assert err < 0.02
    mhat = np.array(m) / np.linalg.norm(m)
    assert math.isclose(f["glide"], exact @ mhat, rel_tol=0, abs_tol=0.02 * np.linalg.norm(exact))
    assert math.isclose(f["climb"], exact @ perp(mhat), rel_tol=0,
                        abs_tol=0.02 * np.linalg.norm(exact))


@pytest.mark.parametrize("site", [SITE, (0.45, -0.3)])
def test_force_on_disclination_off_centre(comm, site):
    """Wedge disclination off the centre of a free disc, P2: within 0.5% of
    (E Om^2 R / 8 pi) rho (1 - rho^2) e_r, outward (measured <= 2e-4 at rho = 0.32)."""
    state = flat_solve(disc_plate(comm, [WedgeDisclination("o", OM)], {"o": site}))
    (f,) = defect_forces(state)
    exact = disclination_force(site, OM)
    err = np.linalg.norm(np.array(f["force"]) - exact) / np.linalg.norm(exact)
    say(comm, f"\n[disclination {site}] computed {f['force']} closed form {exact.tolist()} "
        f"rel. error {err:.2e}")
    assert err < 5e-3


def test_force_independent_of_annulus(comm):
    """One state, five annuli from (0.1, 0.3) to (0.4, 0.65), P2, h = 0.05: the forces agree
    within 2% of |F| and each is within 2% of the closed form (measured spread 0.38% for the
    dislocation, 1.1% for the disclination, whose narrowest annulus (0.1, 0.3) is the worst:
    1.4e-4 ... 1.4e-3 for the others). The sign is the closed form's: the free edge attracts."""
    annuli = [(0.1, 0.3), (0.2, 0.5), (0.3, 0.6), (0.15, 0.65), (0.4, 0.65)]
    for defect, exact, tol in ((EdgeDislocation("o", (B, 0.0)), image_force(SITE, (B, 0)), 0.02),
                               (WedgeDisclination("o", OM), disclination_force(SITE, OM), 0.02)):
        state = flat_solve(disc_plate(comm, [defect], {"o": SITE}))
        forces = np.array([annulus_force(state, SITE, *r) for r in annuli])
        spread = np.ptp(forces, axis=0).max() / np.linalg.norm(exact)
        errors = np.linalg.norm(forces - exact, axis=1) / np.linalg.norm(exact)
        say(comm, f"\n[annuli {type(defect).__name__}] spread {spread:.2e}, errors "
            + " ".join(f"{e:.1e}" for e in errors))
        assert spread < tol and errors.max() < tol
        assert np.all(forces @ exact > 0)  # the sign of -dPi/dx_o: outward


PAIRS = {  # (x_a, beta_a, x_b, beta_b)
    "glide-repel-0.3": ((0.15, 0.0), (B, 0.0), (-0.15, 0.0), (B, 0.0)),
    "glide-attract-0.3": ((0.15, 0.0), (B, 0.0), (-0.15, 0.0), (-B, 0.0)),
    "climb-0.3": ((0.15, 0.0), (0.0, B), (-0.15, 0.0), (0.0, B)),
    "oblique-0.3": ((0.15, 0.0), (B, 0.0), (-0.15, 0.0), tuple(B * np.array(OBLIQUE))),
    "glide-repel-0.5": ((0.25, 0.0), (B, 0.0), (-0.25, 0.0), (B, 0.0)),
    "45deg-0.3": ((0.106, 0.106), (B, 0.0), (-0.106, -0.106), (B, 0.0)),
}


def test_force_between_two_dislocations(comm):
    """Two edge dislocations near the centre of a free disc, separations 0.3 and 0.5, parallel,
    antiparallel, climb, oblique and 45-degree configurations: the force on each within 3% of
    the exact disc value |F| (pair plus images); the infinite-sheet Peach-Koehler value differs
    from it by the images (printed)."""
    meshes = {}
    for name, (xa, ba, xb, bb) in PAIRS.items():
        key = (xa, xb)
        if key not in meshes:
            # the annuli (r2 = 0.4 x separation) must be resolved: h_core out to 0.15
            meshes[key] = disc(comm, radius=R, h=H, points={"a": xa, "b": xb},
                               refine={"a": (H_CORE, 0.15), "b": (H_CORE, 0.15)})
        plate = FvKPlate(meshes[key], Material(E, 1.0),
                         [EdgeDislocation("a", ba), EdgeDislocation("b", bb)],
                         edges={"boundary": "clamped"})
        state = flat_solve(plate)
        fa, fb = defect_forces(state)
        for f, (x1, b1, x2, b2) in ((fa, (xa, ba, xb, bb)), (fb, (xb, bb, xa, ba))):
            exact = pair_force_disc(x1, b1, x2, b2)
            free = pair_force_infinite(np.subtract(x1, x2), b1, b2)
            err = np.linalg.norm(np.array(f["force"]) - exact) / np.linalg.norm(exact)
            say(comm, f"\n[pair {name}] at {x1}: computed {np.round(f['force'], 8).tolist()} "
                f"disc {np.round(exact, 8).tolist()} (rel. error {err:.2e}); infinite sheet "
                f"{np.round(free, 8).tolist()}; glide {f['glide']:.3e} climb {f['climb']:.3e}")
            assert err < 0.03
        plate.destroy()


def test_forces_vanish_by_symmetry(comm):
    """A dislocation and a disclination at the centre of a disc: |F| below 1e-3 of the force
    scale (E b^2 / pi R, E Om^2 R / 8 pi; measured 1e-4, 1e-5); a buckled cone at the centre
    of a square with four pinned corners: |F| below 1e-3 of E Om^2 L / 8 pi, L the half-width
    (measured 1e-4)."""
    for defect, scale in ((EdgeDislocation("o", (B, 0.0)), E * B**2 / (np.pi * R)),
                          (WedgeDisclination("o", OM), E * OM**2 * R / (8 * np.pi))):
        state = flat_solve(disc_plate(comm, [defect], {"o": (0.0, 0.0)}))
        (f,) = defect_forces(state)
        say(comm, f"\n[symmetry {type(defect).__name__}] F = {f['force']} (scale {scale:.2e})")
        assert np.linalg.norm(f["force"]) < 1e-3 * scale
    geo = rectangle(comm, h=0.1, points={"centre": (1.0, 1.0)}, refine={"centre": (0.03, 0.1)})
    angle = -0.2
    plate = FvKPlate(geo, Material(40.0, 0.01), [WedgeDisclination("centre", angle)],
                     pins=[(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)])
    (cone,) = buckled_state(plate, 1.0, signs=(1,), log=lambda m: None)
    assert cone.stability == 0 and cone.max_abs_deflection() > 0.05
    (f,) = defect_forces(cone)
    scale = 40.0 * angle**2 * 1.0 / (8 * np.pi)  # E Om^2 L / 8 pi, L the half-width (cf. §6)
    say(comm, f"\n[symmetry buckled cone] max|w| {cone.max_abs_deflection():.4f} F = "
        f"{f['force']} (scale {scale:.2e})")
    assert np.linalg.norm(f["force"]) < 1e-3 * scale


@pytest.mark.convergence
def test_force_convergence_rate(comm):
    """Image force on a dislocation (e1 and oblique), P2, h = 0.1, 0.05, 0.025 (core h/5): the
    error against the closed form falls at a rate >= 1.5 per halving on average."""
    for m in ((1.0, 0.0), OBLIQUE):
        beta = np.array(m) * B
        exact = image_force(SITE, beta)
        errors = []
        for h in (0.1, 0.05, 0.025):
            state = flat_solve(disc_plate(comm, [EdgeDislocation("o", tuple(beta))], {"o": SITE},
                                          h=h, h_core=h / 5))
            f = annulus_force(state, SITE, 0.2, 0.5)
            errors.append(np.linalg.norm(f - exact) / np.linalg.norm(exact))
        rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
        rate = math.log2(errors[0] / errors[-1]) / 2
        say(comm, f"\n[force rate {m}] errors " + " ".join(f"{e:.2e}" for e in errors)
            + " rates " + " ".join(f"{r:.2f}" for r in rates) + f" mean {rate:.2f}")
        assert rate > 1.5


def test_two_ranks_equal_serial(comm):
    """The forces on a dislocation pair on COMM_WORLD and on COMM_SELF agree to 1e-7."""
    out = []
    for c in (comm, MPI.COMM_SELF):
        geo = disc(c, radius=R, h=0.1, points={"a": (0.15, 0.0), "b": (-0.15, 0.05)},
                   refine={"a": (0.02, 0.15), "b": (0.02, 0.15)})
        plate = FvKPlate(geo, Material(E, 1.0), [EdgeDislocation("a", (B, 0.0)),
                                                 EdgeDislocation("b", (0.0, B))],
                         edges={"boundary": "clamped"}, options_prefix="forces_ranks_")
        out.append(np.array([f["force"] for f in defect_forces(flat_solve(plate))]))
        plate.destroy()
    diff = np.abs(out[0] - out[1]).max() / np.abs(out[1]).max()
    say(comm, f"\n[forces ranks] {comm.size} vs 1: {diff:.2e}")
    assert diff < 1e-7


def test_clamped_edge_force_equals_free_edge(comm):
    """A "clamped" edge clamps w only; Phi = d_n Phi = 0 (traction-free) as on a free edge, so
    on the flat state the force on a defect 0.2 from it is the free-edge one (issue 25; what
    docs/theory.md "Boundary conditions" says). Unit square, the left edge clamped / simply
    supported (+ a pin) / free (+ three corner pins): w = 0 in each, and the same membrane
    problem is solved, so the forces agree to round-off (measured: bitwise in serial, 2.2e-11
    relative on 2 ranks, where MUMPS's reductions differ between the factorisations; bound
    1e-9, far below any physical difference); the force points to the edge (attraction, the
    image of a traction-free edge)."""
    site = (0.2, 0.45)
    geo = rectangle(comm, size=(1.0, 1.0), h=0.05, points={"o": site},
                    refine={"o": (0.01, 0.15)})
    holds = {"clamped": {"edges": {"left": "clamped"}},
             "simply_supported": {"edges": {"left": "simply_supported"}, "pins": [(1.0, 1.0)]},
             "free": {"pins": [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]}}
    for defect in (EdgeDislocation("o", tuple(B * np.array(OBLIQUE))), WedgeDisclination("o", OM)):
        forces = {}
        for kind, kwargs in holds.items():
            plate = FvKPlate(geo, Material(E, 1.0), [defect], **kwargs)
            (f,) = defect_forces(flat_solve(plate))
            forces[kind] = np.array(f["force"])
            plate.destroy()
        free = forces["free"]
        say(comm, f"\n[clamped vs free edge {type(defect).__name__}] " + ", ".join(
            f"{k} {v.tolist()}" for k, v in forces.items()))
        for kind in ("clamped", "simply_supported"):
            assert np.linalg.norm(forces[kind] - free) <= 1e-9 * np.linalg.norm(free), kind
        assert free[0] < 0 and abs(free[0]) > abs(free[1])  # towards the left edge


def test_bad_input(comm):
    """Clear refusals: an annulus reaching the boundary, holding the other defect, cutting a
    core; a Dirac defect moved on a built plate; a source whose energy forces.py does not know
    (its position dependence would be missing)."""
    geo = disc(comm, radius=R, h=0.1, points={"a": (0.5, 0.0), "b": (0.2, 0.0)},
               refine={"b": (0.0125, 0.15)})
    plate = FvKPlate(geo, Material(E, 1.0), [EdgeDislocation("a", (B, 0.0)),
                                             WedgeDisclination("b", OM, core_radius=0.05)],
                     edges={"boundary": "clamped"})
    state = plate.solve()
    with pytest.raises(ValueError, match="reaches the boundary"):
        defect_forces(state, radii=(0.1, 0.6))
    with pytest.raises(ValueError, match="holds another defect"):
        defect_forces(state, radii={0: (0.1, 0.35)})
    with pytest.raises(ValueError, match="cuts the core"):
        defect_forces(state, radii={0: (0.03, 0.09), 1: (0.1, 0.14)})
    with pytest.raises(ValueError, match="only defects with a core_radius can move"):
        relax_defects(plate, [0])
    with pytest.raises(ValueError, match="is not a point defect"):
        relax_defects(plate, [5])

    class Custom(Defect):  # an energy forces.py cannot know
        def energy(self, plate):
            return 1e-3 * plate.deflection**4 * plate.dx()

    custom = FvKPlate(geo, Material(E, 1.0), [EdgeDislocation("a", (B, 0.0)), Custom()],
                      edges={"boundary": "clamped"})
    with pytest.raises(NotImplementedError, match="the energy of Custom is not known"):
        defect_forces(custom.solve())


# 5.5 CPU s on 2 ranks: relax_defects of a cored defect moved in place, with its CSV, is what
# tests/test_relaxation.py::test_cored_defect_driven_to_the_edge runs on 2 ranks; the path
# against the closed-form flow is compared serially.
@pytest.mark.serial(reason="relax_defects of a cored defect moved in place, which tests/"
                           "test_relaxation.py::test_cored_defect_driven_to_the_edge runs on 2 "
                           "ranks")
def test_relaxation_follows_the_closed_form_flow(comm, mpi_tmp_path):
    """A cored disclination (r_c = 0.03) in a free disc, moved in place (its site is a Constant):
    three steps of x <- x + mu F against the same explicit Euler steps with the closed-form force
    (forces.md §6): the positions agree within 2e-3 (the force's discretisation and core
    errors over a path of 0.15), and the CSV table has the path."""
    rc, mu, site = 0.03, 400.0, (0.3, 0.1)
    geo = disc(comm, radius=R, h=0.1, points={"o": site}, refine={"o": (rc / 4, 0.3)})
    defect = WedgeDisclination(site, OM, core_radius=rc)
    plate = FvKPlate(geo, Material(E, 1.0), [defect], edges={"boundary": "clamped"})
    path = relax_defects(plate, [0], mobility=mu, max_step=1.0, steps=3, margin=0.1,
                         solve=lambda p, start: p.solve(start, snes_options=SNES))
    expected = [np.array(site)]
    for _ in range(3):
        expected.append(expected[-1] + mu * disclination_force(expected[-1], OM))
    got = path.positions(0)
    err = np.abs(got - np.array(expected)).max()
    say(comm, f"\n[relax] path {np.round(got, 5).tolist()} closed-form Euler "
        f"{np.round(expected, 5).tolist()} max diff {err:.2e}")
    assert path.reason == "steps" and len(path.rows) == 4
    assert err < 2e-3 and np.linalg.norm(got[-1] - got[0]) > 0.1
    table = path.write_csv(comm, mpi_tmp_path / "path.csv")
    lines = table.read_text().splitlines()
    assert lines[0].startswith("step,pi,max_abs_w,x0,y0,Fx0,Fy0") and len(lines) == 5


def energy_difference_force(plate, defect, site, d, start, directions=(0, 1)):
    """-(Pi(x_o + d e_k) - Pi(x_o - d e_k)) / 2d from two full solves per direction, the cored
    defect moved in place (its site is a Constant of the forms)."""
    out = []
    for k in directions:
        e = np.eye(2)[k] * d
        pis = []
        for sign in (1, -1):
            defect.site = tuple(np.asarray(site) + sign * e)
            pis.append(plate.solve(start, snes_options=SNES).energies()["pi"])
        out.append(-(pis[0] - pis[1]) / (2 * d))
    defect.site = tuple(site)
    return np.array(out)


def test_finite_difference_of_the_energy_flat(comm):
    """Cored edge dislocation (r_c = 0.02, Gaussian; issue 16's core_radius) at (0.3, 0.1) in a
    free disc: the central difference of the total energy of two full solves (d = 0.01) agrees
    with the annulus force within 2% of |F| (measured 1.3%; the closed form of the Dirac
    dislocation, which the core changes by O(r_c^2), is 0.2% from the annulus force). The
    difference is limited by the core's resolution: the discrete energy of a moving core varies
    with its position on the mesh."""
    rc, site = 0.02, np.array(SITE)
    geo = disc(comm, radius=R, h=H, points={"o": SITE}, refine={"o": (rc / 4, 0.08)})
    defect = EdgeDislocation(SITE, (B, 0.0), core_radius=rc)
    plate = FvKPlate(geo, Material(E, 1.0), [defect], edges={"boundary": "clamped"})
    state = flat_solve(plate)
    force = np.array(defect_forces(state)[0]["force"])
    fd = energy_difference_force(plate, defect, site, 0.01, state)
    exact = image_force(site, (B, 0.0))
    err = np.linalg.norm(fd - force) / np.linalg.norm(force)
    say(comm, f"\n[FD flat] annulus {force.tolist()} energy difference {fd.tolist()} "
        f"(rel. diff {err:.2e}); Dirac closed form {exact.tolist()}")
    assert err < 0.02
    assert np.linalg.norm(force - exact) < 0.01 * np.linalg.norm(exact)


@pytest.mark.slow
@pytest.mark.serial
def test_finite_difference_of_the_energy_buckled(comm):
    """The paper's plate (2 x 2, E = 40, D = 0.01, three corners pinned) with a cored edge
    dislocation (b = 0.025, r_c = 0.05) off the centre at (1.15, 1.05), buckled (stable, max|w|
    0.13): the central difference of Pi from two full solves (d = 0.02) agrees with the annulus
    force within 5% of |F| (measured 3.0%: 0.3% in x, 5% of F_y in y); the annulus force changes
    by 0.08% between three annuli; buckling changes the force from the flat state's
    (6.41e-4, 1.58e-4) to (2.83e-4, 2.10e-4). Serial (the slowest test here: ~75k dofs, nine
    Newton solves)."""
    rc, site = 0.05, np.array([1.15, 1.05])
    geo = rectangle(comm, h=0.1, points={"o": tuple(site)}, refine={"o": (0.0125, 0.4)})
    defect = EdgeDislocation(tuple(site), (0.025, 0.0), core_radius=rc)
    plate = FvKPlate(geo, Material(40.0, 0.01), [defect],
                     pins=[(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)])
    (state,) = buckled_state(plate, 1.0, signs=(1,), log=lambda m: None)
    assert state.stability == 0 and state.max_abs_deflection() > 0.1
    forces = np.array([annulus_force(state, site, *r) for r in [(0.2, 0.35), (0.22, 0.4),
                                                                (0.25, 0.38)]])
    spread = np.ptp(forces, axis=0).max() / np.linalg.norm(forces[0])
    fd = energy_difference_force(plate, defect, site, 0.02, state)
    err = np.linalg.norm(fd - forces[0]) / np.linalg.norm(forces[0])
    say(comm, f"\n[FD buckled] annuli {forces.tolist()} (spread {spread:.1e}); energy "
        f"difference {fd.tolist()} (rel. diff {err:.2e})")
    assert spread < 0.01 and err < 0.05


@pytest.mark.serial
def test_demo_defect_relaxation(mpi_tmp_path):
    """The demo at h = 0.2, two steps: the free edge x = 2 pulls the released dislocation (flat
    and buckled), buckling lowers the glide force per b^2 (measured at the demo's h = 0.1: 2.75
    flat, 1.26 buckled), the opposite disclinations attract; the tables and the picture are
    written. Serial (three relaxation runs)."""
    import json
    import pathlib
    import runpy
    import sys

    demo = pathlib.Path(__file__).resolve().parents[1] / "demos" / "demo_defect_relaxation.py"
    argv, sys.argv = sys.argv, [str(demo), "--h", "0.2", "--steps", "2",
                                "--output", str(mpi_tmp_path)]
    try:
        runpy.run_path(str(demo), run_name="__main__")
    finally:
        sys.argv = argv
    s = json.loads((mpi_tmp_path / "summary.json").read_text())
    flat, buckled = s["dislocation"]["flat"], s["dislocation"]["buckled"]
    assert flat["start_force"][0] > 0 and buckled["start_force"][0] > 0
    assert flat["max_abs_w_start"] == 0.0 and buckled["max_abs_w_start"] > 0.05
    assert flat["stability_end"] == 0 and buckled["stability_end"] == 0
    assert buckled["start_force"][0] / buckled["b"] ** 2 < flat["start_force"][0] / flat["b"] ** 2
    assert s["disclination_pair"]["start_force"][0] > 0 > s["disclination_pair"]["start_force"][1]
    for name in ("dislocation_flat.csv", "dislocation_buckled.csv", "disclination_pair.csv",
                 "defect_relaxation.png"):
        assert (mpi_tmp_path / name).stat().st_size > 100


# --- sources fixed in space (issues 24, 25; forces.md §9, §10) ------------------------------

SQ_SITE, SQ_RC = (0.4, 0.5), 0.02
SQ_PINS = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
SQ_ANNULI = [(0.1, 0.2), (0.1, 0.3), (0.15, 0.35)]


@pytest.fixture(scope="module")
def square():
    """The issue's plate: a free unit square pinned at three corners, h = 0.08; cells of r_c / 4
    at the defect's core and of 0.02 within 0.38 of it (where the annuli lie), a region
    "patch", a fold-line curve at x = 0.88 and a refined site for a screw dislocation."""
    return rectangle(MPI.COMM_WORLD, size=(1.0, 1.0), h=0.08,
                     points={"o": SQ_SITE, "p": SQ_SITE, "s": (0.75, 0.3)},
                     regions={"patch": Circle((0.62, 0.55), 0.15)},
                     curves={"fold": Segment((0.88, 0.2), (0.88, 0.8))},
                     refine={"o": (SQ_RC / 4, 0.06), "p": (0.02, 0.38), "s": (0.01, 0.1)})


def energy_derivative_force(state, defect):
    """``-dPi_h/dx_o`` of a cored defect moved on a fixed mesh, exactly: ``lam int grad g(x - o)
    l(u)`` with l the defect's energy density per unit kernel, at the quadrature of Pi's core
    term. Central differences of two solves approximate it (they agree to < 1e-3 below); unlike
    the annulus it sees the core, so it is the independent reference of the derivative of the
    discrete energy (not of the continuum force: the core's resolution enters it)."""
    plate = state.plate
    plate.set_state(state.u.x.petsc_vec, state.lam)
    o = fem.Constant(plate.mesh, np.asarray(plate.site(defect.site)[:2], dtype=float))
    g = core_kernel(plate.x, o, defect.core_radius)
    if isinstance(defect, WedgeDisclination):
        density = -defect.angle * plate.airy
    else:
        b1, b2 = defect.burgers
        dphi = ufl.grad(plate.airy)
        density = -2.0 * (b1 * dphi[1] - b2 * dphi[0])
    dx = ufl.Measure("dx", plate.mesh,
                     metadata={"quadrature_degree": 2 * plate.degree + CORE_QUADRATURE_EXTRA})
    return np.array([plate.comm.allreduce(fem.assemble_scalar(fem.form(
        plate.strength * ufl.grad(g)[k] * density * dx)), op=MPI.SUM) for k in range(2)])


def _disclination():
    return WedgeDisclination(SQ_SITE, 0.01, core_radius=SQ_RC)


def _cap(x):
    return 0.05 * ((x[0] - 0.6) ** 2 + 2 * (x[1] - 0.45) ** 2)


FIXED = {  # name: () -> (defect, fixed sources, material); E = D = 1 unless stiff
    "stretching growth": lambda: (_disclination(), [StretchingGrowth(0.5)], Material(1.0, 1.0)),
    "bending growth": lambda: (_disclination(), [BendingGrowth(0.5)], Material(1.0, 1.0)),
    "stiff bending growth": lambda: (_disclination(), [BendingGrowth(0.5)],
                                     Material(3000.0, 1.0)),
    "disclination density on a region": lambda: (
        _disclination(), [DisclinationDensity(2.0, region="patch")], Material(1.0, 1.0)),
    "plastic densities": lambda: (_disclination(), [PlasticDensities(
        lambda_p=lambda x: 3 * x[0] * x[1] - 1, Omega_p=lambda x: 2 * ufl.sin(3 * x[0]) + x[1])],
        Material(1.0, 1.0)),
    "reference shape": lambda: (_disclination(), [ReferenceShape(_cap)], Material(1.0, 1.0)),
    "stiff reference shape": lambda: (_disclination(), [ReferenceShape(_cap)],
                                      Material(3000.0, 1.0)),
    "twist disclination": lambda: (_disclination(), [TwistDisclination(
        lambda x: 0.3 * ufl.exp(-((x[0] - 0.55) ** 2 + (x[1] - 0.5) ** 2) / 0.05))],
        Material(1.0, 1.0)),
    "screw dislocation": lambda: (_disclination(), [ScrewDislocation("s", 0.01, core_radius=0.04)],
                                  Material(1.0, 1.0)),
    "fold line": lambda: (_disclination(), [FoldLine("fold", 0.02)], Material(1.0, 1.0)),
    "edge dislocation in graded growth": lambda: (
        EdgeDislocation(SQ_SITE, (0.005, 0.002), core_radius=SQ_RC),
        [StretchingGrowth(lambda x: 0.5 + x[0])], Material(1.0, 1.0)),
}


# The fast tier's share (tests/run_all.sh): a stretching growth and the bending growth (with the
# background's sign check); the other sources run in the slow tier (docs/PERFORMANCE.md).
FIXED_FAST = ("stretching growth", "bending growth")


def _square_force_checks(plate, state, defect, force):
    """What the square's force tests compare ``force`` (the default annulus's) with: the
    derivative of the discrete energy, the central difference of F_x (d = 0.01), and the
    relative error and the spread of the three SQ_ANNULI, both over ``|exact|``."""
    exact = energy_derivative_force(state, defect)
    annuli = np.array([annulus_force(state, SQ_SITE, *r) for r in SQ_ANNULI])
    fd = energy_difference_force(plate, defect, SQ_SITE, 0.01, state, directions=(0,))[0]
    scale = np.linalg.norm(exact)
    err = np.linalg.norm(force - exact) / scale
    spread = np.ptp(annuli, axis=0).max() / scale
    return exact, fd, scale, err, spread


# On 2 ranks the bending growth only: the stretching growth's force, background included, is
# test_fixed_sources_two_ranks_equal_serial's (2 ranks = 1, to 1e-7, with a stretching growth).
FIXED_TWO_RANKS = ("bending growth",)


def _fixed_marks(name):
    if name not in FIXED_FAST:
        return (pytest.mark.slow,)
    if name not in FIXED_TWO_RANKS:
        return (pytest.mark.serial(reason="a source whose force test_fixed_sources_two_ranks_"
                                          "equal_serial checks on 2 ranks against 1"),)
    return ()


@pytest.mark.parametrize("name", [pytest.param(n, marks=_fixed_marks(n)) for n in FIXED])
def test_force_with_fixed_sources(comm, square, name):
    """The force on a cored defect (r_c = 0.02 at (0.4, 0.5) of the issue's square) with each kind
    of source fixed in space, against the derivative of the discrete energy (exact, see
    energy_derivative_force) and a central difference of two solves (d = 0.01, x): the default
    annulus within 3% of |F| (measured <= 1.4e-2, the stiff bent plate; <= 2e-3 for the others;
    the discretisation error of the annulus integral), three annuli within 2% of each other
    (measured <= 4e-3), the central difference within 3e-3 of the exact derivative (measured
    <= 6e-4: its O(d^2) truncation). Before issue 25 the growth forces were wrong (the issue's
    -6.6e-5 for -8.8e-6 with StretchingGrowth(0.5), +6.6e-3 for -1.9e-7 with BendingGrowth) and
    w0, psi were refused; without the background subtraction (forces.md §10) the bending growth
    force has the wrong sign (checked)."""
    defect, sources, material = FIXED[name]()
    plate = FvKPlate(square, material, [defect] + sources, pins=SQ_PINS)
    state = plate.solve(snes_options=SNES)
    (f,) = defect_forces(state)
    force = np.array(f["force"])
    exact, fd, scale, err, spread = _square_force_checks(plate, state, defect, force)
    raw = annulus_force(state, SQ_SITE, *SQ_ANNULI[1], background=False)
    say(comm, f"\n[fixed {name}] max|w| {state.max_abs_deflection():.3g}: annulus "
        f"{force.tolist()} ({f['annulus']} {np.round(f['radii'], 4).tolist()}), derivative of "
        f"the energy {exact.tolist()}, central difference F_x {fd:.6e}; rel. error {err:.2e}, "
        f"spread {spread:.2e}; without the background {raw.tolist()}")
    assert abs(fd - exact[0]) < 3e-3 * scale
    assert err < 0.03 and spread < 0.02
    if name == "bending growth":
        assert raw[0] * exact[0] < 0 and np.linalg.norm(raw - exact) > 1.0 * scale


@pytest.mark.slow
@pytest.mark.serial
def test_force_with_growth_buckled(comm, square):
    """The issue's square with E = 3000, D = 1 and StretchingGrowth(0.5): past the threshold, a
    stable buckled saddle (max|w| 0.03, from a saddle perturbation) with the cored disclination:
    the annulus force within 2% of the derivative of the discrete energy (measured 5e-4), the
    central difference (x) within 3e-3 of it, three annuli within 1% (measured 5e-4). The flat
    state (unstable) has another force (printed). Serial (several Newton solves of the buckled
    branch)."""
    defect = _disclination()
    plate = FvKPlate(square, Material(3000.0, 1.0), [defect, StretchingGrowth(0.5)],
                     pins=SQ_PINS)
    flat = plate.solve(snes_options=SNES)
    f_flat = np.array(defect_forces(flat)[0]["force"])
    state = plate.solve(flat, perturbation=lambda x: (x[0] - 0.5) ** 2 - (x[1] - 0.5) ** 2,
                        amplitude=0.05, snes_options=SNES)
    assert state.stability == 0 and state.max_abs_deflection() > 0.02
    force = np.array(defect_forces(state)[0]["force"])
    exact, fd, scale, err, spread = _square_force_checks(plate, state, defect, force)
    say(comm, f"\n[fixed buckled] max|w| {state.max_abs_deflection():.3g}: annulus "
        f"{force.tolist()}, derivative {exact.tolist()}, central difference {fd:.6e}; rel. "
        f"error {err:.2e}, spread {spread:.2e}; flat state's force {f_flat.tolist()}")
    assert abs(fd - exact[0]) < 3e-3 * scale
    assert err < 0.02 and spread < 0.01


def test_fixed_sources_two_ranks_equal_serial(comm):
    """Forces with growth, a reference shape and a twist density (the background solve
    included) on COMM_WORLD and COMM_SELF agree to 1e-7."""
    out = []
    for c in (comm, MPI.COMM_SELF):
        geo = rectangle(c, size=(1.0, 1.0), h=0.05, points={"o": SQ_SITE},
                        refine={"o": (0.01, 0.1)})
        defect = WedgeDisclination("o", 0.01, core_radius=0.04)
        plate = FvKPlate(geo, Material(10.0, 1.0), [defect, StretchingGrowth(0.5),
                                                   ReferenceShape(_cap),
                                                   TwistDisclination(0.2)],
                         pins=SQ_PINS, options_prefix="forces_fixed_ranks_")
        out.append(np.array(defect_forces(plate.solve(snes_options=SNES))[0]["force"]))
        plate.destroy()
    diff = np.abs(out[0] - out[1]).max() / np.abs(out[1]).max()
    say(comm, f"\n[fixed sources ranks] {comm.size} vs 1: {out[0].tolist()} ({diff:.2e})")
    assert diff < 1e-7


@pytest.mark.slow
def test_site_force_of_a_density_blob(comm):
    """sites=: a Gaussian disclination density (the kernel of a core of radius a) has the force
    of the cored disclination of the same charge at its centre (two solves of the same
    energy; measured 1e-8 relative), since it moves with the site; refused when the source
    reaches the annulus (uniform growth) or fills it (a reference shape)."""
    a, c = 0.05, np.array([0.3, 0.1])
    geo = disc(comm, radius=R, h=0.1, points={"c": tuple(c)}, refine={"c": (a / 4, 0.5)})
    blob = DisclinationDensity(lambda x: OM * core_kernel(x, c, a))
    plate = FvKPlate(geo, Material(E, 1.0), [blob], edges={"boundary": "clamped"})
    (f_blob,) = defect_forces(flat_solve(plate), sites=[c], radii=(0.25, 0.5))
    cored = FvKPlate(geo, Material(E, 1.0), [WedgeDisclination("c", OM, core_radius=a)],
                     edges={"boundary": "clamped"})
    (f_core,) = defect_forces(flat_solve(cored), radii=(0.25, 0.5))
    diff = np.linalg.norm(np.subtract(f_blob["force"], f_core["force"]))
    say(comm, f"\n[site blob] {f_blob['force']} cored {f_core['force']} "
        f"(closed form of the Dirac {disclination_force(c, OM).tolist()})")
    assert diff < 1e-4 * np.linalg.norm(f_core["force"])
    grown = FvKPlate(geo, Material(E, 1.0), [blob, StretchingGrowth(0.1)],
                     edges={"boundary": "clamped"})
    with pytest.raises(ValueError, match="reaches the annulus"):
        defect_forces(flat_solve(grown), sites=[c], radii=(0.25, 0.5))
    shell = FvKPlate(geo, Material(E, 1.0), [blob, ReferenceShape(lambda x: 0.01 * x[0] ** 2)],
                     edges={"boundary": "clamped"})
    with pytest.raises(NotImplementedError, match="reference shape w0"):
        defect_forces(shell.solve(), sites=[c], radii=(0.25, 0.5))


def test_pins_and_fold_lines_bound_the_annulus(comm):
    """A pin and a fold line are sources fixed in space that the disc r < r2 must not hold: the
    default annulus stops short of the pin 0.15 away; given radii reaching the pin or the fold
    line (0.2 away) are refused, naming them."""
    geo = rectangle(comm, size=(1.0, 1.0), h=0.025, points={"o": (0.5, 0.5), "pin": (0.65, 0.5)},
                    curves={"fold": Segment((0.3, 0.1), (0.3, 0.9))})
    plate = FvKPlate(geo, Material(E, 1.0), [WedgeDisclination("o", OM), FoldLine("fold", 0.01)],
                     pins=["pin", (0.0, 0.0), (1.0, 0.0)])
    state = plate.solve(snes_options=SNES)
    (f,) = defect_forces(state)
    assert f["radii"][1] < 0.15
    with pytest.raises(ForceLimitError, match="the pin at"):
        defect_forces(state, radii=(0.05, 0.16))
    plate2 = FvKPlate(geo, Material(E, 1.0), [WedgeDisclination("o", OM), FoldLine("fold", 0.01)],
                      pins=[(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)])
    with pytest.raises(ForceLimitError, match="the fold line 'fold'"):
        defect_forces(plate2.solve(snes_options=SNES), radii=(0.05, 0.21))


# --- all defects in one assembly (issue 21) ---------------------------------------------------


@pytest.mark.filterwarnings("ignore:defect force at")  # coarse annuli: only equality counts
def test_forces_in_one_assembly_equal_the_per_defect_integrals(comm):
    """defect_forces assembles the forces on all point defects at once (the cut-offs as one
    quadrature field, a DG0 test function, the cells summed by owner): they equal the
    per-defect annulus integrals (annulus_force) to round-off, 1e-11 of the largest (measured
    1.6e-14), with a fixed source (its linear terms and the background subtracted), Dirac and
    cored defects, and discs that overlap (two batches; each batch's discs share no cell)."""
    from fvk_dolfinx.analysis.forces import batch_forces, batches

    rc = 0.03
    pts = {"a": (0.3, 0.1), "b": (-0.3, 0.2), "c": (0.0, -0.4), "d": (0.15, 0.35)}
    defects = [EdgeDislocation("a", (B, 0.0), core_radius=rc),
               WedgeDisclination("b", OM, core_radius=rc), EdgeDislocation("c", (0.0, B)),
               EdgeDislocation("d", (-B, 0.5 * B)), StretchingGrowth(0.3)]
    geo = disc(comm, radius=R, h=0.1, points=pts,
               refine={k: (rc / 4, 2.5 * rc) for k in pts})
    plate = FvKPlate(geo, Material(E, 1.0), defects, edges={"boundary": "clamped"},
                     options_prefix="forces_batch_")
    state = plate.solve(snes_options=SNES)
    radii = {0: (0.12, 0.2), 1: (0.12, 0.25), 2: (0.1, 0.25), 3: (0.05, 0.1)}
    found = defect_forces(state, radii=radii)
    new = np.array([f["force"] for f in found])
    ref = np.array([annulus_force(state, f["site"], *f["radii"]) for f in found])
    sites = np.array([f["site"] for f in found])
    groups = batches(sites, [f["radii"][1] for f in found], [0.05] * 4)
    diff = np.abs(new - ref).max() / np.abs(ref).max()
    say(comm, f"\n[forces batch] {len(groups)} batches, one assembly vs per defect: {diff:.1e}")
    assert len(groups) == 2  # a-d overlap (0.2 + 0.1 > 0.27)
    assert diff < 1e-11
    again = batch_forces(state, [(f["site"], *f["radii"]) for f in found])
    assert np.array_equal(again, new)  # refilled from scratch: the same bits
    with pytest.raises(ValueError, match="0 < r1 < r2"):
        batch_forces(state, [(sites[0], 0.2, 0.1)])
    plate.destroy()
