"""Closed-form checks of the flat state on a disc (docs/derivations/closed_forms.md).

A wedge disclination or an edge dislocation at (or near) the centre of a disc of radius R with
free edges (``Phi = d_n Phi = 0``) and no bending source: the flat state ``w = 0`` solves the
FvK equations, and the Airy function solves ``(1/E) Lap^2 Phi = source`` with the disc's
clamped biharmonic Green's function G (Boggio's formula) as the closed form:

* disclination ``Theta = Om delta_o``: ``Phi = -E Om G(x, 0)``;
* edge dislocation ``J = b m delta_xi``: ``Phi = 2E (b2 d_xi1 G - b1 d_xi2 G)(x, xi)``.

w is clamped on the edge (``w = 0``, ``d_n w = 0``) rather than pinned at three points: w
decouples from Phi at ``w = 0``, clamping removes the rigid modes without extra mesh vertices
and keeps the flat state far from buckling. The Airy conditions are the free-edge ones either
way; every test also checks that w stays exactly 0.

The closed forms are checked on their own first (boundary conditions, biharmonicity and the
source's normalisation by finite differences), then the finite-element solutions against them.
"""

import math

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest

from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import disc, locate_vertex
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

R = 1.0  # disc radius
E = 1.0  # 2D Young's modulus (Phi is linear in E: any value will do)
D = 1.0  # bending modulus, large: the flat state is stable (no buckling), w stays 0
OMEGA = 0.1  # disclination angle
B = 0.01  # edge dislocation strength |b|
OBLIQUE = (math.cos(0.6), math.sin(0.6))  # an oblique Burgers direction m
XI = np.array([0.0123, -0.0071])  # an off-centre site (inside the refined core zone)
H, H_CORE = 0.05, 0.01  # mesh size, and size within 0.05 of the core (graded to H)

# The Airy function is compared on this annulus, where the solution is smooth.
ANNULUS = (0.3 * R, 0.8 * R)


# --- closed forms ---------------------------------------------------------------------------


def _scaled(x, xi, radius):
    X = np.atleast_2d(np.asarray(x, dtype=float))[:, :2] / radius
    Y = np.broadcast_to(np.asarray(xi, dtype=float)[:2] / radius, X.shape)
    A = ((X - Y) ** 2).sum(axis=1)  # |X - Y|^2
    X2, Y2 = (X**2).sum(axis=1), (Y**2).sum(axis=1)
    Bk = 1.0 - 2.0 * (X * Y).sum(axis=1) + X2 * Y2  # | |X| Y - X/|X| |^2
    log_ab = np.log(np.where(A > 0, A, Bk) / Bk)  # A log(A/B) -> 0 as A -> 0
    return X, Y, A, X2, Y2, Bk, log_ab


def clamped_green(x, xi, radius=R):
    """Boggio: Lap^2 G = delta_xi in the disc, G = d_n G = 0 on its edge (x: (n, 2))."""
    X, Y, A, X2, Y2, Bk, log_ab = _scaled(x, xi, radius)
    return radius**2 / (8 * np.pi) * (0.5 * A * log_ab + 0.5 * (1 - X2) * (1 - Y2))


def clamped_green_source_gradient(x, xi, radius=R):
    """grad_xi G(x, xi), shape (n, 2)."""
    X, Y, A, X2, Y2, Bk, log_ab = _scaled(x, xi, radius)
    g = ((Y - X) * (log_ab + 1.0)[:, None] - (A / Bk)[:, None] * (X2[:, None] * Y - X)
         - (1 - X2)[:, None] * Y)
    return radius * g / (8 * np.pi)


def disclination_airy(x, angle=OMEGA):
    """Phi of ``Theta = angle delta_o`` at the centre: -E angle G(x, 0)."""
    return -E * angle * clamped_green(x, (0.0, 0.0))


def disclination_stresses(x, angle=OMEGA):
    """(sigma_rr, sigma_thth) = (Phi_r / r, Phi_rr) = -(E angle / 4 pi)(ln rho, ln rho + 1)."""
    log_rho = np.log(np.hypot(x[:, 0], x[:, 1]) / R)
    k = -E * angle / (4 * np.pi)
    return k * log_rho, k * (log_rho + 1.0)


def dislocation_airy(x, burgers, site=(0.0, 0.0)):
    """Phi of ``J = burgers delta_site``: 2E (b2 d_xi1 G - b1 d_xi2 G)(x, site)."""
    g = clamped_green_source_gradient(x, site)
    return 2 * E * (burgers[1] * g[:, 0] - burgers[0] * g[:, 1])


def dislocation_airy_centred(x, burgers):
    """The centred case in its hand-derived form: (E/4pi)(b2 x - b1 y)(rho^2 - 1 - 2 ln rho)."""
    rho2 = (x[:, 0] ** 2 + x[:, 1] ** 2) / R**2
    return (E / (4 * np.pi) * (burgers[1] * x[:, 0] - burgers[0] * x[:, 1])
            * (rho2 - 1 - np.log(rho2)))


def fundamental_dislocation(x, burgers, site):
    """The free-space part: G replaced by Gamma = |x - xi|^2 ln|x - xi| / (8 pi)."""
    d = np.atleast_2d(x)[:, :2] - site
    s = (d**2).sum(axis=1)
    grad_xi = -d * (np.log(s) + 1.0)[:, None] / (8 * np.pi)  # grad_xi Gamma = -grad_x Gamma
    return 2 * E * (burgers[1] * grad_xi[:, 0] - burgers[0] * grad_xi[:, 1])


# --- finite differences ---------------------------------------------------------------------


def biharmonic_fd(f, x, step):
    """The 13-point stencil of Lap^2 at the points x (n, 2)."""
    x = np.atleast_2d(x)

    def at(i, j):
        return f(x + step * np.array([i, j]))

    cross = at(1, 0) + at(-1, 0) + at(0, 1) + at(0, -1)
    diagonal = at(1, 1) + at(1, -1) + at(-1, 1) + at(-1, -1)
    far = at(2, 0) + at(-2, 0) + at(0, 2) + at(0, -2)
    return (20 * at(0, 0) - 8 * cross + 2 * diagonal + far) / step**4


STEP = 2.5e-3  # finite-difference step of the Lap^2 checks, at distances >= 0.3R of the source


def natural_scale(f, x, site):
    """|f| / l^4, l the distance to the source: the size of Lap^2 of a generic field like f."""
    return np.abs(f).max() / np.linalg.norm(x - site, axis=1) ** 4


def on_circle(radius, angles):
    """Points (n, 2) at polar coordinates (radius, angle); either may be a scalar."""
    radius, angles = np.broadcast_arrays(np.atleast_1d(radius), np.atleast_1d(angles))
    return np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)


def annulus_points(r0, r1, n_r=6, n_theta=24):
    r, t = np.meshgrid(np.linspace(r0, r1, n_r), np.linspace(0, 2 * np.pi, n_theta,
                                                            endpoint=False))
    return np.stack([(r * np.cos(t)).ravel(), (r * np.sin(t)).ravel()], axis=1)


# --- finite elements --------------------------------------------------------------------------


def core_disc(comm, site=(0.0, 0.0), name="o", h=H, h_core=H_CORE):
    """A disc with a named vertex at ``site``, refined to h_core within 0.05 of it."""
    return disc(comm, radius=R, h=h, points={name: tuple(site)}, refine={name: (h_core, 0.05)})


def flat_state(geo, defect, degree=2, beta=None):
    """Newton from zero; returns (plate, state), after checking that w stayed 0."""
    plate = FvKPlate(geo, Material(E, D), [defect], edges={"boundary": "clamped"},
                     degree=degree, beta=beta)
    # The flat state is linear in Phi: one Newton step solves it up to the LU round-off floor
    # (|F|/|F0| ~ 4e-9 for P3 here), which the default rtol 1e-9 sits below (two wasted steps).
    state = plate.solve(snes_options={"snes_rtol": 1e-8})
    assert state.iterations == 1
    assert state.max_abs_deflection() == 0.0  # no bending source: w is not touched
    return plate, state


def num_dofs(plate):
    return plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs


def evaluate(f, points):
    """Values of a Function at points (n, 2), and the centroid of the cell each was taken in.

    Collective; the same on every rank. Each rank searches its owned cells; a point found on
    several ranks is taken from the lowest one.
    """
    msh = f.function_space.mesh
    pts = np.zeros((len(points), 3))
    pts[:, :2] = points
    n_owned = msh.topology.index_map(msh.topology.dim).size_local
    tree = dolfinx.geometry.bb_tree(msh, msh.topology.dim,
                                    entities=np.arange(n_owned, dtype=np.int32))
    cells = dolfinx.geometry.compute_colliding_cells(
        msh, dolfinx.geometry.compute_collisions_points(tree, pts), pts)
    size = max(1, int(np.prod(f.ufl_shape)))
    found = np.zeros(len(pts), dtype=bool)
    values, centroids = np.zeros((len(pts), size)), np.zeros((len(pts), 2))
    for i in range(len(pts)):
        if len(cells.links(i)):
            cell = cells.links(i)[:1]
            values[i] = f.eval(pts[i : i + 1], cell).ravel()
            centroids[i] = msh.geometry.x[msh.geometry.dofmap[cell[0]], :2].mean(axis=0)
            found[i] = True
    out_v, out_c, done = np.zeros_like(values), np.zeros_like(centroids), np.zeros_like(found)
    for rank_found, rank_values, rank_centroids in msh.comm.allgather((found, values, centroids)):
        take = rank_found & ~done
        out_v[take], out_c[take] = rank_values[take], rank_centroids[take]
        done |= take
    assert done.all(), f"points outside the mesh: {points[~done]}"
    return out_v, out_c


def polar_stresses(sigma, x):
    """(sigma_rr, sigma_thth) from Cartesian 2x2 tensors (n, 4) at the points x."""
    theta = np.arctan2(x[:, 1], x[:, 0])
    e_r = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    e_t = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    S = sigma.reshape(-1, 2, 2)
    return (np.einsum("ni,nij,nj->n", e_r, S, e_r), np.einsum("ni,nij,nj->n", e_t, S, e_t))


def airy_error(state, burgers, site=(0.0, 0.0)):
    """max |Phi_h - Phi| / max |Phi| over a grid of the annulus.

    Phi changes sign across the line through the site along m, so a pointwise relative error
    is meaningless there; the field's own scale on the annulus normalises instead.
    """
    pts = annulus_points(*ANNULUS)
    exact = dislocation_airy(pts, burgers, site)
    computed = evaluate(state.airy, pts)[0][:, 0]
    return np.abs(computed - exact).max() / np.abs(exact).max()


def say(comm, *args):
    if comm.rank == 0:
        print(*args)


# --- 1. the closed forms themselves -----------------------------------------------------------


@pytest.mark.no_mpi
@pytest.mark.parametrize("site", [(0.0, 0.0), (0.3, -0.2)])
def test_green_function_closed_form(site):
    """Boggio's G: symmetric, G = d_r G = 0 on the edge, Lap^2 G = delta_xi (normalisation)."""
    site = np.asarray(site)
    pts = on_circle(0.5 * R, np.array([0.3, 1.7, 2.9, 4.4])) + [0.05, 0.1]
    G = clamped_green(pts, site)
    # Symmetry in (x, xi): the formula is symmetric up to round-off.
    assert np.allclose(G, [clamped_green(site, p)[0] for p in pts], rtol=1e-13, atol=0)
    edge = on_circle(R, np.linspace(0, 2 * np.pi, 13))
    d = 1e-6  # central difference of d_r G: truncation ~d^2, round-off ~eps/d ~ 1e-10
    dG_dr = (clamped_green(edge * (1 + d), site) - clamped_green(edge * (1 - d), site)) / (2 * d)
    assert np.abs(clamped_green(edge, site)).max() < 1e-15
    assert np.abs(dG_dr).max() < 1e-9
    # Away from the source: a generic field of size |G| varying over the distance l to the
    # source has Lap^2 ~ |G|/l^4; the stencil's truncation error is ~10 (step/l)^2 of that.
    assert np.all(np.abs(biharmonic_fd(lambda x: clamped_green(x, site), pts, STEP))
                  < 1e-2 * natural_scale(G, pts, site))
    # At the source, G - r^2 ln r / (8 pi) is smooth and biharmonic: this fixes the 1/(8 pi)
    # (Lap^2 (r^2 ln r) = 8 pi delta). A wrong factor c would leave (1 - c) r^2 ln r, whose
    # stencil value is ~ 1/step^2.
    step = 5e-3
    def regular(x):
        s = ((x - site) ** 2).sum(axis=1)
        return clamped_green(x, site) - np.where(s > 0, s * np.log(np.where(s > 0, s, 1)), 0) / (
            16 * np.pi)
    assert abs(biharmonic_fd(regular, site[None, :], step)[0]) < 1e-3 * abs(regular(site[None])[0])


@pytest.mark.no_mpi
def test_disclination_closed_form():
    """sigma_rr = Phi_r / r and sigma_thth = Phi_rr of -E Om G(x, 0), by finite differences."""
    r = np.array([0.2, 0.5, 0.9]) * R
    x = on_circle(r, 0.7)
    d = 1e-4  # second difference: truncation ~d^2 |Phi''''| ~ 1e-8, round-off ~eps/d^2 ~ 1e-8

    def phi(rr):
        return disclination_airy(on_circle(rr, 0.7))

    phi_r = (phi(r + d) - phi(r - d)) / (2 * d)
    phi_rr = (phi(r + d) - 2 * phi(r) + phi(r - d)) / d**2
    s_rr, s_tt = disclination_stresses(x)
    assert np.allclose(phi_r / r, s_rr, rtol=1e-6) and np.allclose(phi_rr, s_tt, rtol=1e-6)


@pytest.mark.no_mpi
@pytest.mark.parametrize("burgers", [(B, 0.0), (B * OBLIQUE[0], B * OBLIQUE[1])])
@pytest.mark.parametrize("site", [(0.0, 0.0), tuple(XI), (0.3, -0.2)])
def test_dislocation_closed_form(burgers, site):
    """Phi = 2E (b2 d_xi1 G - b1 d_xi2 G): boundary conditions, Lap^2 Phi = 0 off the source,
    the source gradient against finite differences of G, and the hand-derived centred form."""
    site = np.asarray(site)
    pts = annulus_points(0.3 * R, 0.6 * R, 3, 8) + site
    # grad_xi G against central differences in xi (truncation ~d^2, round-off ~eps/d ~ 1e-10)
    d = 1e-6
    fd = np.stack([(clamped_green(pts, site + e) - clamped_green(pts, site - e)) / (2 * d)
                   for e in (np.array([d, 0]), np.array([0, d]))], axis=1)
    assert np.abs(fd - clamped_green_source_gradient(pts, site)).max() < 1e-9
    if not site.any():
        assert np.allclose(dislocation_airy(pts, burgers), dislocation_airy_centred(pts, burgers),
                           rtol=1e-12, atol=0)
    edge = on_circle(R, np.linspace(0, 2 * np.pi, 13))
    phi = dislocation_airy(pts, burgers, site)
    dphi_dr = (dislocation_airy(edge * (1 + d), burgers, site)
               - dislocation_airy(edge * (1 - d), burgers, site)) / (2 * d)
    assert np.abs(dislocation_airy(edge, burgers, site)).max() < 1e-15
    assert np.abs(dphi_dr).max() < 1e-7 * np.abs(phi).max()  # round-off ~eps/d of the terms
    bih = biharmonic_fd(lambda x: dislocation_airy(x, burgers, site), pts, STEP)
    assert np.all(np.abs(bih) < 1e-2 * natural_scale(phi, pts, site))  # as for G
    # The source: Phi minus its free-space part (the derivative of r^2 ln r / 8 pi, whose
    # Lap^2 is the dipole 2E(b1 d_2 - b2 d_1) delta) is biharmonic at the site.
    def regular(x):
        out = dislocation_airy(x, burgers, site)
        s = ((np.atleast_2d(x) - site) ** 2).sum(axis=1)
        return out - np.where(s > 0, fundamental_dislocation(np.where(s[:, None] > 0, x, 1),
                                                             burgers, site), 0)
    near = site + 1e-3 * np.array([[1.0, 0.5], [-0.3, 1.0]])  # the singular point is excluded
    assert np.abs(biharmonic_fd(regular, near, 5e-3)).max() < 1e-3 * np.abs(phi).max()


# --- 2. the finite-element solutions ----------------------------------------------------------


def test_disclination_p3_stresses_and_airy(comm):
    """Wedge disclination at the centre, P3: polar stresses at r = R/2 within 1%, Phi at radii.

    P3 (DG1 stresses) is used for the pointwise check: the DG0 stresses of P2 are first order
    cellwise, and sigma_thth = Phi_rr is small at R/2 (it vanishes at R/e), so a 1% pointwise
    check in P2 would need cells of size ~R/500 there (see the P2 test below, which checks it
    at cell centroids).
    """
    geo = core_disc(comm)
    plate, state = flat_state(geo, WedgeDisclination("o", OMEGA), degree=3)
    pts = on_circle(0.5 * R, np.deg2rad([10, 77, 133, 201, 289, 340]))
    s_rr, s_tt = polar_stresses(evaluate(state.stresses(), pts)[0], pts)
    e_rr, e_tt = disclination_stresses(pts)
    err_rr, err_tt = np.abs(s_rr / e_rr - 1).max(), np.abs(s_tt / e_tt - 1).max()
    r = np.array([0.1, 0.3, 0.5, 0.7, 0.9]) * R
    x = on_circle(r, 0.4)
    phi = state.evaluate("airy", x)
    err_phi = np.abs(phi / disclination_airy(x) - 1)
    say(comm, f"\n[disclination P3] h={H} h_core={H_CORE} dofs={num_dofs(plate)} "
        f"err sigma_rr={err_rr:.2e} sigma_thth={err_tt:.2e} Phi(r)="
        + " ".join(f"{e:.1e}" for e in err_phi))
    assert err_rr < 0.01 and err_tt < 0.01  # the brief's 1%; measured ~0.25% and ~0.6%
    # 1%: the error in Phi is O(h^2) from the polygonal edge (inscribed, R - h^2/8R), largest
    # relative to Phi near the edge where Phi -> 0 (measured 0.4% at 0.9R)
    assert err_phi.max() < 0.01


@pytest.mark.parametrize("burgers", [(B, 0.0), (B * OBLIQUE[0], B * OBLIQUE[1])],
                         ids=["m=e1", "m=oblique"])
def test_dislocation_centre_airy(comm, burgers):
    """Edge dislocation at the centre, P2: Phi within 2% on the annulus 0.3R < r < 0.8R."""
    geo = core_disc(comm)
    plate, state = flat_state(geo, EdgeDislocation("o", burgers))
    err = airy_error(state, burgers)
    say(comm, f"\n[dislocation P2 {burgers}] h={H} h_core={H_CORE} dofs={num_dofs(plate)} "
        f"max-norm rel err on annulus={err:.2e}")
    assert err < 0.02  # the brief's 2%; measured ~0.35% (P2, core refined)


def test_dislocation_vertex_independence(comm):
    """The same source at a mesh vertex and inside a cell gives the same Phi.

    (a) the site XI is a named point (a vertex); (b) the mesh has a vertex at the centre, not
    at XI, which lies inside one cell. Both are compared with the closed form for the source at
    XI, and with each other. Moving the source from XI to the centre changes Phi by several
    percent on the annulus: the checks tell the two positions apart.
    """
    burgers = (B * OBLIQUE[0], B * OBLIQUE[1])
    geo_a = core_disc(comm, site=XI)
    geo_b = core_disc(comm, name="centre")
    assert locate_vertex(geo_a.mesh, XI)[0] >= 0  # (a): a vertex
    assert locate_vertex(geo_b.mesh, XI, tol=0.1 * H_CORE) == (-1, -1)  # (b): not a vertex
    msh = geo_b.mesh
    n_owned = msh.topology.index_map(2).size_local
    tree = dolfinx.geometry.bb_tree(msh, 2, entities=np.arange(n_owned, dtype=np.int32))
    xi3 = np.array([[XI[0], XI[1], 0.0]])
    hits = dolfinx.geometry.compute_colliding_cells(
        msh, dolfinx.geometry.compute_collisions_points(tree, xi3), xi3).links(0)
    assert comm.allreduce(len(hits)) == 1  # strictly inside one cell, not on an edge

    plate_a, state_a = flat_state(geo_a, EdgeDislocation("o", burgers))
    plate_b, state_b = flat_state(geo_b, EdgeDislocation(tuple(XI), burgers))
    pts = annulus_points(*ANNULUS)
    exact = dislocation_airy(pts, burgers, XI)
    scale = np.abs(exact).max()
    phi_a = evaluate(state_a.airy, pts)[0][:, 0]
    phi_b = evaluate(state_b.airy, pts)[0][:, 0]
    err_a, err_b = (np.abs(p - exact).max() / scale for p in (phi_a, phi_b))
    diff = np.abs(phi_a - phi_b).max() / scale
    shift = np.abs(dislocation_airy(pts, burgers) - exact).max() / scale
    say(comm, f"\n[dislocation vertex/cell] dofs a={num_dofs(plate_a)} b={num_dofs(plate_b)} "
        f"err a={err_a:.2e} b={err_b:.2e} |a-b|={diff:.2e} (moving the source to 0: {shift:.2e})")
    assert err_a < 0.02 and err_b < 0.02  # as for the centred source
    # 1%: about three times the discretisation error of either mesh (~0.35%); the two meshes
    # differ, so their errors need not cancel. Moving the source by |XI| changes Phi by more.
    assert diff < 0.01 < shift


def test_penalty_independence_p2(comm):
    """Disclination, P2: results do not depend on beta in [8, 32] beyond discretisation error.

    At h and h/2: the spread over beta = 8, 16, 32 of the stresses at R/2 (cell values) and of
    Phi at radii is below the discretisation error at beta = 8, and it shrinks with h at least
    as fast as h (the beta-dependence is a discretisation error, not a modelling one).
    """
    pts = on_circle(0.5 * R, np.deg2rad([10, 77, 133, 201, 289, 340]))
    x = on_circle(np.array([0.1, 0.3, 0.5, 0.7, 0.9]) * R, 0.4)
    phi_exact = disclination_airy(x)
    spreads, errors = {}, {}
    for h in (2 * H, H):
        geo = core_disc(comm, h=h, h_core=h / 5)
        stress, phi, err_s, err_p = {}, {}, {}, {}
        for beta in (8.0, 16.0, 32.0):
            plate, state = flat_state(geo, WedgeDisclination("o", OMEGA), beta=beta)
            sigma, centroids = evaluate(state.stresses(), pts)
            stress[beta] = np.concatenate(polar_stresses(sigma, pts))
            # DG0 stresses: compare with the closed form at the centroid of the cell they hold
            exact = np.concatenate(disclination_stresses(centroids))
            scale = np.abs(exact).max()  # sigma_thth ~ 0 near R/e: normalise by the largest
            err_s[beta] = np.abs(stress[beta] - exact).max() / scale
            phi[beta] = state.evaluate("airy", x)
            err_p[beta] = np.abs(phi[beta] - phi_exact).max() / np.abs(phi_exact).max()
        spread_s = max(np.abs(stress[b] - stress[8.0]).max() for b in stress) / scale
        spread_p = max(np.abs(phi[b] - phi[8.0]).max() for b in phi) / np.abs(phi_exact).max()
        spreads[h], errors[h] = (spread_s, spread_p), (err_s, err_p)
        say(comm, f"\n[beta P2] h={h} dofs={num_dofs(plate)} stress err "
            + " ".join(f"b{b:g}={e:.2e}" for b, e in err_s.items()) + " Phi err "
            + " ".join(f"b{b:g}={e:.2e}" for b, e in err_p.items())
            + f" spread stress={spread_s:.2e} Phi={spread_p:.2e}")
        assert spread_s < err_s[8.0] and spread_p < err_p[8.0]
    for k in range(2):  # halving h at least halves the beta-dependence (measured 2.7x, 3.6x)
        assert spreads[H][k] < 0.5 * spreads[2 * H][k]
    # at h = 0.05: DG0 (first-order) stresses within 4% (measured <= 3.5%), Phi within 1%
    assert max(errors[H][0].values()) < 0.04 and max(errors[H][1].values()) < 0.01


def test_same_answer_on_any_number_of_ranks(comm):
    """The dislocation solved on COMM_WORLD and on COMM_SELF (each rank alone) agree.

    gmsh builds the same mesh for the same input; only its distribution differs, so the
    answers agree to the solver's tolerance (relative residual 1e-9), far below the
    discretisation error. In the serial pass both are serial (a consistency check only).
    """
    burgers = (B, 0.0)
    pts = annulus_points(*ANNULUS, 3, 8)
    phi = []
    for c in (comm, MPI.COMM_SELF):
        _, state = flat_state(core_disc(c, h=2 * H, h_core=2 * H_CORE),
                              EdgeDislocation("o", burgers))
        phi.append(evaluate(state.airy, pts)[0][:, 0])
    diff = np.abs(phi[0] - phi[1]).max() / np.abs(phi[1]).max()
    say(comm, f"\n[ranks] {comm.size} ranks vs 1: max rel diff {diff:.2e}")
    assert diff < 1e-7
