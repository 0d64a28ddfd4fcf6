"""The geometric potential of defects on a sheet held to a Gaussian bump (issue 24.3;
docs/derivations/geometric_potential.md, fvk_dolfinx.analysis.geometric_potential).

A free disc (R = 1, E = 1, D = 1e-3, nu = 0.3) on a stiff Winkler foundation (k = 1e4) whose
substrate is the bump f = 0.1 exp(-r^2 / (2 0.25^2)): w -> f, and the energy of a cored wedge
disclination (r_c = 0.1, moved in place along a radius) against the linear theory
``V = (E Om^2/2) H(x0, x0) + E Om u(x0)``, u the clamped solution of Lap^2 u = K_f. A
cone-forming disclination (angle < 0) is drawn to the bump's top, a saddle-forming one pushed
off it; the configurational forces with the foundation (analysis/forces.py) against -grad V
and a central difference of the cored energy.

Sizes of what the comparison leaves out (derivation, section 5): finite k, the sheet's
departure from f, ``~ (E Om / k) / (u/h^2) ~ 1e-4`` and ``D / (s^4 k u/h^2) ~ 2e-4`` of the
interaction (measured: k = 1e5 changes Pi's differences by 0.08%); the core is averaged
exactly in the reference; the mesh (h = 0.04, P2), measured below: 0.5% of V's range over the
sites, 0.1-1% of the forces.
"""

import math

from mpi4py import MPI

import numpy as np
import pytest

from fvk_dolfinx.analysis.forces import background_state, defect_forces
from fvk_dolfinx.analysis.geometric_potential import (
    GaussianBump,
    axisymmetric_clamped_solution,
    boggio_green,
    boggio_regular,
    disclination_potential,
    dislocation_potential,
    green_integral,
)
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination, cored_disclination_energy
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import Circle, disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

E, D, K = 1.0, 1e-3, 1e4
BUMP = GaussianBump(0.1, 0.25)
H, RC = 0.04, 0.1
OM = 0.05  # |angle|
RHOS = (0.0, 0.2, 0.4, 0.6)
SITE, STEP = 0.3, 0.02  # the force's site on the x axis, the central difference's step
SNES = {"snes_rtol": 1e-10}


def say(comm, *args):
    if comm.rank == 0:
        print(*args, flush=True)


def reference_force(angle, x, step=1e-5):
    v = disclination_potential([(x + step, 0.0), (x - step, 0.0)], angle, E, BUMP,
                               core_radius=RC)
    return -(v[0] - v[1]) / (2 * step)


# --- the reference (numpy only) ---------------------------------------------------------------


@pytest.mark.no_mpi
def test_boggio_green_function():
    """Lap^2 G = 0 away from the source (13-point stencil: small against the size 1/(8 pi) of
    G's fourth derivatives and falling as step^2), G = d_n G = 0 on |x| = 1, symmetry, and the
    regular part's diagonal (1 - |x|^2)^2 / 16 pi."""
    y = np.array([0.3, -0.2])
    x = np.array([-0.4, 0.35])

    def g(p):
        return float(boggio_green(np.asarray(p, dtype=float)[:, None], y[:, None])[0])

    def lap2(s):
        e1, e2 = np.array([s, 0.0]), np.array([0.0, s])
        return (20 * g(x) - 8 * sum(g(x + d) + g(x - d) for d in (e1, e2))
                + 2 * sum(g(x + a + b) for a in (e1, -e1) for b in (e2, -e2))
                + sum(g(x + 2 * d) + g(x - 2 * d) for d in (e1, e2))) / s**4

    coarse, fine = lap2(0.01), lap2(0.005)  # measured 4.4e-5, 1.1e-5: the stencil's O(s^2)
    assert abs(fine) < 5e-4 / (8 * math.pi) and abs(coarse / fine) > 3.5
    for th in np.linspace(0.1, 6.0, 7):
        n = np.array([math.cos(th), math.sin(th)])
        assert abs(g(n)) < 1e-15
        assert abs(g(n * (1 + 1e-6)) - g(n * (1 - 1e-6))) / 2e-6 < 1e-9
    assert math.isclose(g(x), float(boggio_green(y[:, None], x[:, None])[0]), rel_tol=1e-12)
    h = boggio_regular(x[:, None], x[:, None])[0]
    assert math.isclose(h, (1 - x @ x) ** 2 / (16 * math.pi), rel_tol=1e-12)


@pytest.mark.no_mpi
def test_one_dimensional_against_two_dimensional_quadrature():
    """u = int G K_f by the radial ODE (1D) against 2D quadrature of Boggio's G at off-centre
    sites (agree to 1e-7 relative: both converge fast), u' against u's difference, and the
    dislocation as a disclination dipole: 2E p.grad u is the limit of the dipole's
    interaction E Om [u(x0 + a/2) - u(x0 - a/2)] with Om |a| = 2|beta| along p."""
    r, u, du, lap_u = axisymmetric_clamped_solution(BUMP.curvature_radial)
    assert abs(u[-1]) < 1e-15 and abs(du[-1]) < 1e-8 * np.abs(du).max()
    for site in [(0.0, 0.0), (0.3, 0.1), (0.55, -0.2), (-0.1, 0.72)]:
        two_d = green_integral(site, BUMP.curvature)
        one_d = np.interp(math.hypot(*site), r, u)
        assert abs(two_d - one_d) < 1e-7 * u[0], (site, two_d, one_d)
    i = len(r) // 3
    assert abs(du[i] - (u[i + 1] - u[i - 1]) / (r[i + 1] - r[i - 1])) < 1e-6 * np.abs(du).max()
    assert lap_u[0] < 0 < u[0]  # the bump's top: a maximum of u (positive K_f there)
    beta, x0 = np.array([0.004, 0.003]), np.array([0.25, 0.1])
    p = np.array([-beta[1], beta[0]])
    a = 1e-4 * p / np.linalg.norm(p)
    om = 2 * np.linalg.norm(beta) / np.linalg.norm(a)
    dipole = E * om * (green_integral(x0 + a / 2, BUMP.curvature)
                       - green_integral(x0 - a / 2, BUMP.curvature))
    image = dislocation_potential([x0], beta, E, GaussianBump(0.0, 0.25))[0]
    interaction = dislocation_potential([x0], beta, E, BUMP)[0] - image
    assert abs(dipole - interaction) < 1e-5 * abs(interaction)


@pytest.mark.no_mpi
def test_cored_self_part_matches_the_closed_form():
    """The cored self part at the centre (Boggio's H plus the core's O(r_c^2) term, without the
    free-space constant) plus the free-space part E Om^2 r_c^2 (2 ln r_c + ln 2 + 1 - gamma)
    / 16 pi equals defects.cored_disclination_energy to O(r_c^4)."""
    rc = 0.05
    flat = GaussianBump(0.0, 0.25)
    v = disclination_potential([(0.0, 0.0)], OM, E, flat, core_radius=rc)[0]
    free = E * OM**2 * rc**2 * (2 * math.log(rc) + math.log(2) + 1 - np.euler_gamma) / (
        16 * math.pi)
    exact = cored_disclination_energy(E, OM, 1.0, rc)
    assert abs(v + free - exact) < 2 * rc**4 * E * OM**2 / (32 * math.pi)


# --- finite elements ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def comm():
    return MPI.COMM_WORLD


@pytest.fixture(scope="module")
def geometry(comm):
    return disc(comm, radius=1.0, h=H)


def bump_plate(geometry, defect):
    return FvKPlate(geometry, Material(E, D), [defect],
                    foundation=Foundation(K, BUMP.expression()))


@pytest.fixture(scope="module")
def cone(geometry):
    """The cone-forming disclination (angle -OM) at the sites RHOS and SITE +- STEP: Pi, and
    the state at SITE."""
    defect = WedgeDisclination((0.0, 0.0), -OM, core_radius=RC)
    plate = bump_plate(geometry, defect)
    pis, state, at_site = {}, None, None
    for x in RHOS + (SITE - STEP, SITE, SITE + STEP):
        defect.site = (x, 0.0)
        state = plate.solve(state, snes_options=SNES)
        pis[x] = state.energies()["pi"]
        if x == SITE:
            at_site = state
    defect.site = (SITE, 0.0)
    return {"plate": plate, "pi": pis, "state": at_site}


@pytest.fixture(scope="module")
def background(cone):
    return background_state(cone["plate"], initial=cone["state"])


def test_cone_drawn_to_the_bump_top(cone, comm):
    """Pi(x0) - Pi(0) against V(x0) - V(0) at x0 = 0, 0.2, 0.4, 0.6: within 1.5% of V's range
    (measured 0.5%: the mesh; finite k 0.08%); Pi rises away from
    the top (the image force alone would push the defect out)."""
    fe = np.array([cone["pi"][x] for x in RHOS])
    ref = disclination_potential([(x, 0.0) for x in RHOS], -OM, E, BUMP, core_radius=RC)
    fe, ref = fe - fe[0], ref - ref[0]
    err = np.abs(fe - ref).max() / np.ptp(ref)
    say(comm, f"\n[cone] Pi - Pi(0) {fe.tolist()}\n       V - V(0)  {ref.tolist()} "
        f"(max diff {err:.2e} of the range)")
    assert err < 0.015
    assert np.all(np.diff(fe) > 0)


def test_force_with_the_foundation(cone, background, comm):
    """The annulus force at (0.3, 0) (foundation terms included) against -dV/dx (within 2%,
    measured 0.13%) and against the central difference of the cored energy (step 0.02; within
    2%, measured 0.8%); the transverse component vanishes by symmetry."""
    f = defect_forces(cone["state"], background=background)[0]
    force = np.array(f["force"])
    fd = -(cone["pi"][SITE + STEP] - cone["pi"][SITE - STEP]) / (2 * STEP)
    ref = reference_force(-OM, SITE)
    say(comm, f"\n[cone force] annulus {force.tolist()} energy difference {fd:.6e} "
        f"-dV/dx {ref:.6e}")
    assert force[0] < 0  # towards the top
    assert abs(force[0] - ref) < 0.02 * abs(ref)
    assert abs(force[0] - fd) < 0.02 * abs(fd)
    assert abs(force[1]) < 1e-3 * abs(ref)


def test_saddle_pushed_off_the_top(geometry, background, comm):
    """The saddle-forming disclination (angle +OM): Pi falls from the top to x0 = 0.3 as V
    does (within 2% of V's drop, measured 0.5%), and its force points outward (-dV/dx within 2%,
    measured 0.07%)."""
    defect = WedgeDisclination((0.0, 0.0), OM, core_radius=RC)
    plate = bump_plate(geometry, defect)
    state = plate.solve(snes_options=SNES)
    pi0 = state.energies()["pi"]
    defect.site = (SITE, 0.0)
    state = plate.solve(state, snes_options=SNES)
    drop = state.energies()["pi"] - pi0
    ref = np.diff(disclination_potential([(0.0, 0.0), (SITE, 0.0)], OM, E, BUMP,
                                         core_radius=RC))[0]
    force = defect_forces(state, background=background)[0]["force"]
    ref_force = reference_force(OM, SITE)
    say(comm, f"\n[saddle] Pi(0.3) - Pi(0) {drop:.6e} V: {ref:.6e}; force {force} "
        f"-dV/dx {ref_force:.6e}")
    assert drop < 0 and abs(drop - ref) < 0.02 * abs(ref)
    assert force[0] > 0 and abs(force[0] - ref_force) < 0.02 * abs(ref_force)


def test_dislocation_force_on_the_bump(geometry, background, comm):
    """A cored edge dislocation (beta = (0, 0.005), p = e3 x beta radial) at (0.45, 0): the
    annulus force against -grad of the dislocation's potential (image + 2E p.grad u averaged
    over the core; within 3%: the core's O(r_c^2 |beta|^2) change of the image part, whose
    force is 2% of the total here, is not in the reference; measured 1.0%)."""
    beta, site = (0.0, 0.005), 0.45
    defect = EdgeDislocation((site, 0.0), beta, core_radius=RC)
    plate = bump_plate(geometry, defect)
    state = plate.solve(snes_options=SNES)
    force = np.array(defect_forces(state, background=background)[0]["force"])
    s = 1e-5
    v = dislocation_potential([(site + s, 0.0), (site - s, 0.0), (site, s), (site, -s)],
                              beta, E, BUMP, core_radius=RC)
    ref = -np.array([v[0] - v[1], v[2] - v[3]]) / (2 * s)
    say(comm, f"\n[dislocation] annulus {force.tolist()} -grad V {ref.tolist()}")
    assert np.linalg.norm(force - ref) < 0.03 * np.linalg.norm(ref)


def test_refusals(comm):
    """A foundation on an adhesion region (its edge adds a term forces.py does not compute) and
    sites= on a curved substrate are refused by name."""
    geo = disc(comm, radius=1.0, h=0.25, regions={"pad": Circle((0.0, 0.0), 0.5)})
    defect = WedgeDisclination((0.0, 0.0), -OM)
    plate = FvKPlate(geo, Material(E, D), [defect],
                     foundation=Foundation(K, BUMP.expression(), region="pad"))
    state = plate.solve(snes_options=SNES)
    with pytest.raises(NotImplementedError, match="region 'pad'"):
        defect_forces(state, radii=(0.3, 0.45), background=False)
    geo = disc(comm, radius=1.0, h=0.25)
    plate = FvKPlate(geo, Material(E, D), [defect], foundation=Foundation(K, BUMP.expression()))
    state = plate.solve(snes_options=SNES)
    with pytest.raises(NotImplementedError, match="curved substrate"):
        defect_forces(state, sites=[(0.0, 0.0)], radii=(0.3, 0.45))
