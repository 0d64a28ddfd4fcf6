"""Plates with holes (issue 25, item 1): closed forms of docs/derivations/holes.md.

A hole is meshed as a region of its own and declared a hole (fvk_dolfinx.geometry.holes); the
plate makes Phi affine there, ``a0 + a1 x + a2 y`` with three unknown constants per hole
(fvk_dolfinx.holes), so that its edge is traction-free and the displacement single-valued
around it unless a source in the hole prescribes a Frank angle or a Burgers vector.

Before issue 25 the package imposed Phi = d_n Phi = 0 on every boundary loop: on an inner loop
that forces the three constants to zero, a disclination and a dislocation in each hole. Every
closed-form test below fails there (and the builders had no holes=, the plate no hole model);
the comments say what that old model gives. The flat problems have w = 0 (no bending source,
w held on the outer edge), so that Phi solves ``(1/E) Lap^2 Phi = source`` on its own.

Run on 2 ranks too: ``./fvk-env mpirun -n 2 python3 -m pytest -q tests/test_holes.py``; the
SERIAL_* figures are the serial values, which 2 ranks must reproduce to 1e-9 (the mesh is made
by gmsh on rank 0, the same for any number of ranks; only the summation order differs).
"""

import math

from mpi4py import MPI

import dolfinx
import gmsh
import numpy as np
import pytest
import ufl
from dolfinx import fem
from scipy.integrate import quad

from fvk_dolfinx import cases, energy
from fvk_dolfinx.analysis.annulus import distance_to_boundary, point_defects
from fvk_dolfinx.analysis.forces import background_state, defect_forces
from fvk_dolfinx.analysis.summary import state_summary
from fvk_dolfinx.defects import (
    BendingGrowth,
    EdgeDislocation,
    ScrewDislocation,
    StretchingGrowth,
    WedgeDisclination,
)
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import (
    Circle,
    HoledGeometry,
    Polyline,
    UnmeshedHoleError,
    annulus,
    disc,
    from_gmsh,
    rectangle,
    refine_geometry,
)
from fvk_dolfinx.holes import one_sided
from fvk_dolfinx.loads import MembraneLoad
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.plotting import sheet_cells
from fvk_dolfinx.state import evaluate

A, B = 0.3, 1.0  # the annulus a < r < b of the issue
E, NU = 1.0, 0.3
G = 1.0  # Lap Q of the uniform stretching growth
OMEGA = 0.1  # Frank angle of the disclination in the hole
SS_OUTER = {"outer": "simply_supported"}  # holds w (no rigid modes); Phi's edges stay free
TINY_E = 1e-4  # the membrane of the w-side tests (test_hole_edge_for_w)


# --- closed forms (docs/derivations/holes.md) -----------------------------------------------


def grown_annulus(a=A, b=B, E=E, g=G, nu=NU):
    """Single-valued, traction-free annulus with Lap Q = g: (U, sigma_thth(a), Phi').

    ``Phi = -E g r^4/64 + C1 r^2 + C2 ln r`` with ``sigma_rr = Phi'/r = 0`` at a and b:
    ``C1 = E g (a^2 + b^2)/32``, ``C2 = -E g a^2 b^2/16``; ``sigma_thth(a) = E g (b^2 - a^2)/8``;
    U is the complementary energy, a polynomial in u = r^2 (no logarithm survives).
    """
    Aq, Bq, s = a * a + b * b, a * a * b * b, E * g / 16

    def anti(u):
        return ((1 + nu) * ((2 * Aq**2 - 4 * Bq) * u - 4 * Aq * u**2 + 10 / 3 * u**3
                            - 2 * Bq**2 / u)
                - nu * (4 * Aq**2 * u - 8 * Aq * u**2 + 16 / 3 * u**3))

    U = math.pi * s * s / (2 * E) * (anti(b * b) - anti(a * a))

    def dphi(r):
        return -E * g * r**3 / 16 + E * g * (a * a + b * b) / 16 * r - E * g * a * a * b * b / (
            16 * r)

    return U, E * g * (b * b - a * a) / 8, dphi


def axisymmetric_energy(dphi, d2phi, a=A, b=B, E=E, nu=NU):
    """Complementary energy of an axisymmetric Airy function on a < r < b (quadrature)."""
    def density(r):
        srr, stt = dphi(r) / r, d2phi(r)
        return ((1 + nu) * (srr**2 + stt**2) - nu * (srr + stt) ** 2) / (2 * E) * 2 * math.pi * r

    return quad(density, a, b, epsabs=1e-16, epsrel=1e-13, limit=200)[0]


def disclination_annulus(omega=OMEGA, a=A, b=B, E=E):
    """A Frank angle omega about the centre of the hole: (Phi, Phi', Phi'').

    ``Phi = K r^2 ln r + C1 r^2 + C2 ln r``, ``K = -E omega/(8 pi)`` (the biharmonic Green's
    function's ``r^2 ln r/(8 pi)``: the r^2 ln r term *is* the Frank angle), ``sigma_rr = 0``
    at a and b.
    """
    K = -E * omega / (8 * math.pi)
    C2 = 2 * K * a * a * b * b * math.log(b / a) / (b * b - a * a)
    C1 = -(K * (2 * math.log(b) + 1) + C2 / b**2) / 2

    def phi(r):
        return K * r * r * math.log(r) + C1 * r * r + C2 * math.log(r)

    def dphi(r):
        return K * (2 * r * math.log(r) + r) + 2 * C1 * r + C2 / r

    def d2phi(r):
        return K * (2 * math.log(r) + 3) + 2 * C1 - C2 / r**2

    return phi, dphi, d2phi


def clamped_grown_annulus(a=A, b=B, E=E, g=G):
    """The old model of the grown annulus: Phi = Phi' = 0 on both circles (r^2 ln r allowed)."""
    rows, rhs = [], []
    for r in (a, b):
        rows += [[1, r * r, math.log(r), r * r * math.log(r)],
                 [0, 2 * r, 1 / r, 2 * r * math.log(r) + r]]
        rhs += [E * g * r**4 / 64, E * g * r**3 / 16]
    c = np.linalg.solve(np.array(rows), np.array(rhs))

    def dphi(r):
        return -E * g * r**3 / 16 + 2 * c[1] * r + c[2] / r + c[3] * (2 * r * math.log(r) + r)

    def d2phi(r):
        return (-3 * E * g * r**2 / 16 + 2 * c[1] - c[2] / r**2
                + c[3] * (2 * math.log(r) + 3))

    return axisymmetric_energy(dphi, d2phi)


def test_closed_forms():
    """The closed forms on their own: boundary conditions, energies two ways, the old value."""
    U, s_a, dphi = grown_annulus()
    for r in (A, B):
        assert abs(dphi(r) / r) < 1e-15
    d2 = lambda r: (dphi(r + 1e-6) - dphi(r - 1e-6)) / 2e-6  # noqa: E731
    assert abs(axisymmetric_energy(dphi, d2) / U - 1) < 1e-7  # (finite differences: 1e-9)
    assert abs(d2(A) - s_a) < 1e-8
    assert abs(U - 6.165138326974778e-3) < 1e-15
    old = clamped_grown_annulus()
    assert 12.5 < U / old < 13.2  # the issue: "about 13 times larger" (old model: 4.64e-4)
    phi, dphi, d2phi = disclination_annulus()
    for r in (A, B):
        assert abs(dphi(r) / r) < 1e-15
    # U = -1/2 omega (Phi(a) - Phi(b)): the source's work on the hole's constant a0
    U_d = axisymmetric_energy(dphi, d2phi)
    assert abs(U_d / (-0.5 * OMEGA * (phi(A) - phi(B))) - 1) < 1e-10


# --- helpers ------------------------------------------------------------------------------


def _sum(comm, value):
    return comm.allreduce(value, op=MPI.SUM)


def edge_mean_hoop(plate, edge: str) -> float:
    """Mean of sigma_tt along a hole's edge, from the sheet's side (collective)."""
    w, phi = ufl.split(plate.u)
    n = ufl.FacetNormal(plate.mesh)
    t = ufl.as_vector([-n[1], n[0]])
    s_tt = one_sided(ufl.dot(t, ufl.dot(energy.airy_stress(phi), t)), plate.holes.chi)
    dS = plate.measures.dS(plate.geometry.edges[edge])
    total = _sum(plate.comm, fem.assemble_scalar(fem.form(s_tt * dS)))
    return total / plate.geometry.length(edge)


def flat_plate(comm, defects, h=0.1, degree=3, points=None, **kw):
    geo = annulus(comm, A, B, h=h, order=2, points=points)
    return FvKPlate(geo, Material(E=E, D=1.0, nu=NU), defects, edges=SS_OUTER, degree=degree,
                    **kw)


# --- (a) the grown annulus --------------------------------------------------------------------

# Serial values (P3, curved cells); 2 ranks must give them to 1e-9.
SERIAL_GROWN = 6.164613266549869e-03  # h = 0.1
SERIAL_DISCLINATION = 3.3476727921945054e-05  # h = 0.05


def test_grown_annulus(comm):
    """Uniform stretching growth Lap Q = 1 on the flat annulus 0.3 < r < 1 (issue 25).

    Closed form U = 6.1651e-3 and sigma_thth(a) = E g (b^2 - a^2)/8 = 0.11375. Old model: 4.64e-4
    measured (its model's closed form, Phi = Phi' = 0 on both circles: 4.79e-4), 13 times too
    small, with sigma_thth(a) of the wrong size. Tolerances: P3 on curved cells at h = 0.1,
    measured errors 8.5e-5 (energy) and 1.2e-2 (the edge mean of sigma_tt, from the cellwise
    linear Hessian next to the edge: O(h^2)); bounds about 3x and 1.5x those.
    """
    plate = flat_plate(comm, [StretchingGrowth(G)])
    state = plate.solve()
    U, s_a, _ = grown_annulus()
    e = plate.energies()
    assert state.max_abs_deflection() == 0.0
    assert abs(e["stretching"] / U - 1) < 3e-4
    assert abs(e["pi"] / U - 1) < 3e-4  # flat: Pi = the complementary energy
    assert abs(edge_mean_hoop(plate, "inner") / s_a - 1) < 0.02
    # 2 ranks = serial: the same mesh, the same discrete solution
    assert abs(e["stretching"] / SERIAL_GROWN - 1) < 1e-9


def test_growth_on_the_sheet_only(comm):
    """``StretchingGrowth(in_holes=False)``: the hole lacks the growth's charge g pi a^2, which
    is a wedge disclination of angle -g pi a^2 at its centre added to the default. Closed form:
    the two Airy functions superposed (the flat problem is linear). The old model has no such
    choice (and its value, 4.64e-4, matches neither)."""
    plate = flat_plate(comm, [StretchingGrowth(G, in_holes=False)])
    plate.solve()
    _, _, dphi_g = grown_annulus()
    _, dphi_d, d2phi_d = disclination_annulus(omega=-G * math.pi * A * A)

    def d2phi_g(r):
        return -3 * E * G * r**2 / 16 + E * G * (A * A + B * B) / 16 + E * G * A**2 * B**2 / (
            16 * r * r)

    U = axisymmetric_energy(lambda r: dphi_g(r) + dphi_d(r), lambda r: d2phi_g(r) + d2phi_d(r))
    # measured 4.7e-5 (P3, curved cells, h = 0.1): the bound of the default's test
    assert abs(plate.energies()["stretching"] / U - 1) < 3e-4
    assert U < 0.7 * grown_annulus()[0]  # another problem: 0.64 x the default's energy


# --- (b) a Frank angle around the hole ----------------------------------------------------------


def test_disclination_in_hole(comm):
    """A wedge disclination at the centre, inside the hole: the Frank angle around the hole.

    Closed form with the r^2 ln r term (disclination_annulus): U = 3.3477e-5, the edge mean of
    sigma_tt at r = a. In the old model the site lay outside the mesh (an unmeshed hole) and
    Phi = d_n Phi = 0 on the inner circle gave Phi = 0, U = 0; with the hole meshed as an
    ordinary region it solved the full disc instead, E omega^2 / (32 pi) = 9.95e-5. Measured
    (P3, h = 0.05) 2.0e-5 and 5.8e-3 (at h = 0.1: 2.6e-4 and 2.0e-2, the O(h^2) of the edge
    mean); bounds 1e-4 and 1.5e-2.
    """
    plate = flat_plate(comm, [WedgeDisclination("c", OMEGA)], h=0.05, points={"c": (0.0, 0.0)})
    plate.solve()
    phi, dphi, d2phi = disclination_annulus()
    U = axisymmetric_energy(dphi, d2phi)
    e = plate.energies()
    assert abs(e["stretching"] / U - 1) < 1e-4
    assert abs(edge_mean_hoop(plate, "inner") / d2phi(A) - 1) < 0.015
    assert abs(e["stretching"] / SERIAL_DISCLINATION - 1) < 1e-9  # 2 ranks = serial


def test_frank_angle_about_another_point(comm):
    """The three constants: a disclination omega at o in the hole is a Frank angle omega about
    the centre plus a Burgers vector, ``-omega Phi(o) = -omega (a0 + a1 o1 + a2 o2)``, which is
    the centred disclination and an edge dislocation ``b = (omega o2, -omega o1)/2`` in the hole
    (term ``-2 (b1 a2 - b2 a1)``). Exact on the discrete level: agreement to round-off. The old
    model could place neither in a hole."""
    o = (0.12, -0.07)
    b = (OMEGA * o[1] / 2, -OMEGA * o[0] / 2)
    pts = {"c": (0.0, 0.0), "o": o}
    off = flat_plate(comm, [WedgeDisclination("o", OMEGA)], h=0.2, degree=2, points=pts)
    off.solve()
    split = flat_plate(comm, [WedgeDisclination("c", OMEGA), EdgeDislocation("c", b)], h=0.2,
                       degree=2, points=pts)
    split.solve()
    e1, e2 = off.energies()["stretching"], split.energies()["stretching"]
    assert abs(e1 / e2 - 1) < 1e-9
    centred = flat_plate(comm, [WedgeDisclination("c", OMEGA)], h=0.2, degree=2, points=pts)
    centred.solve()
    assert e1 > 1.01 * centred.energies()["stretching"]  # the Burgers vector costs energy


# --- (c) convergence --------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.convergence
def test_energy_convergence(comm):
    """The grown annulus's energy error falls at the element's rate, h^(2(k-1)) = h^2 for P2
    (measured rates 1.79 and 1.90 for h = 0.1, 0.05, 0.025 on curved cells; bound 1.6)."""
    U = grown_annulus()[0]
    errors = []
    for h in (0.1, 0.05, 0.025):
        plate = flat_plate(comm, [StretchingGrowth(G)], h=h, degree=2)
        plate.solve()
        errors.append(abs(plate.energies()["stretching"] / U - 1))
    rates = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert min(rates) > 1.6, (errors, rates)
    assert errors[-1] < 2e-3


# --- the w side: a hole's edge is a sheet boundary for w --------------------------------------


def plate_bending(inner: str, outer: str, q: float, D: float = 1.0, nu: float = NU):
    """Linear Kirchhoff annulus under the load q: ``w = q r^4/(64 D) + c1 + c2 r^2 + c3 ln r
    + c4 r^2 ln r`` with the edge conditions (free: M_rr = V_r = 0; simply supported: w =
    M_rr = 0; clamped: w = w' = 0); returns the bending energy 1/2 int q w."""
    def rows(r, kind):
        L = math.log(r)
        w = ([1, r * r, L, r * r * L], -q * r**4 / (64 * D))
        dw = ([0, 2 * r, 1 / r, 2 * r * L + r], -q * r**3 / (16 * D))
        d2w = ([0, 2, -1 / r**2, 2 * L + 3], -3 * q * r**2 / (16 * D))
        m = ([d2 + nu * d1 / r for d1, d2 in zip(dw[0], d2w[0])], d2w[1] + nu * dw[1] / r)
        v = ([0, 0, 0, 4 / r], -q * r / (2 * D))  # (Lap w)' = q r/(2D) + 4 c4/r
        return {"free": [m, v], "simply_supported": [w, m], "clamped": [w, dw]}[kind]

    eqs = rows(A, inner) + rows(B, outer)
    c = np.linalg.solve(np.array([e[0] for e in eqs]), np.array([e[1] for e in eqs]))

    def w(r):
        return q * r**4 / (64 * D) + c[0] + c[1] * r * r + c[2] * math.log(r) + c[3] * r * r \
            * math.log(r)

    return 0.5 * quad(lambda r: q * w(r) * 2 * math.pi * r, A, B, epsrel=1e-13)[0]


@pytest.mark.parametrize("inner,outer", [("free", "simply_supported"), ("clamped", "free"),
                                         ("simply_supported", "clamped")])
def test_hole_edge_for_w(comm, inner, outer):
    """Bending of the annulus under a uniform load (BendingGrowth: q = -D (1 + nu) Lap P), E
    tiny so that the membrane does not couple: the hole's edge free (nothing), clamped (w = 0
    and the one-sided Nitsche slope term) or simply supported (w = 0). Closed form: the
    axisymmetric Kirchhoff solution (plate_bending). In the old model the hole was no region of
    the plate (no holes=); with an unmeshed hole the old w side is the same as this one: the test
    guards the void method's w terms (sheet cells and facets only). P3, h = 0.1: measured
    errors 1.6e-4, 3.5e-4 and 0.9e-4 (in the order of the parameters), the same to 3 digits
    with E = 1e-8; bound 1e-3. E = 1e-4 (TINY_E): the coupling, about E w^2 / D = 4e-8 of the
    bending, is negligible, and the system stays well scaled (with E = 1e-8 the Phi rows are
    1e8 times the w rows, and MUMPS's 2-rank factorisation failed once in about ten runs on a
    loaded machine)."""
    lap_p = -1.0
    q = -1.0 * (1 + NU) * lap_p
    geo = annulus(comm, A, B, h=0.1, order=2)
    plate = FvKPlate(geo, Material(E=TINY_E, D=1.0, nu=NU), [BendingGrowth(lap_p)],
                     edges={"inner": inner, "outer": outer}, degree=3)
    plate.solve()
    assert abs(plate.energies()["bending"] / plate_bending(inner, outer, q) - 1) < 1e-3


# --- (e) an edge dislocation near a traction-free hole ------------------------------------------


def test_image_force_towards_hole(comm):
    """A cored edge dislocation at (0.5, 0) of a disc R = 1 with a hole of radius 0.25 at the
    centre, Burgers vector (0, 0.01): the configurational force (fvk_dolfinx.analysis.forces, an
    energy-momentum flux through an annulus in the sheet) against a central difference of the
    solved Pi in the site (an independent computation). The hole attracts: F_x < 0; F_y = 0 by
    symmetry. Measured: 0.22 % apart (the same set-up without the hole, the site 0.25 from the
    outer edge: 0.13 %); bound 1 %. The old model had no hole model (its inner loop, Phi = d_n Phi
    = 0, is a hole holding the dislocation's image Frank angle and Burgers vector).
    """
    site, delta, rc = (0.5, 0.0), 0.005, 0.03
    geo = disc(comm, h=0.05, points={"site": site}, holes=[Circle((0.0, 0.0), 0.25)],
               refine={"site": (rc / 4, 0.27)}, order=2)
    dislocation = EdgeDislocation("site", (0.0, 0.01), core_radius=rc)
    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), [dislocation],
                     edges={"boundary": "simply_supported"})
    force = np.array(defect_forces(plate.solve())[0]["force"])
    pis = []
    for dx in (delta, -delta):
        dislocation.site = (site[0] + dx, site[1])
        pis.append(plate.solve().energies()["pi"])
    fd = -(pis[0] - pis[1]) / (2 * delta)
    assert force[0] < 0 and fd < 0
    assert abs(force[0] / fd - 1) < 0.01
    assert abs(force[1]) < 0.01 * abs(force[0])


# --- a small hole in a uniform equibiaxial stress -------------------------------------------------


def ring_growth_stress(r0=0.6, R=1.0, g=1.0, E=E):
    """The uniform equibiaxial stress inside r < r0 of a free disc grown by Lap Q = g in the
    ring r0 < r < R: ``Phi = C r^2`` inside, ``-E g r^4/64 + D0 + D1 r^2 + D2 ln r + D3 r^2 ln r``
    outside, Phi and its first three derivatives continuous at r0 (the source jumps, no Dirac),
    Phi = Phi' = 0 at R; returns ``sigma0 = 2 C``."""
    def outside(r):
        L = math.log(r)
        return np.array([[1, r * r, L, r * r * L], [0, 2 * r, 1 / r, 2 * r * L + r],
                         [0, 2, -1 / r**2, 2 * L + 3], [0, 0, 2 / r**3, 2 / r]])

    def particular(r):
        return -E * g * np.array([r**4 / 64, r**3 / 16, 3 * r**2 / 16, 6 * r / 16])

    M, rhs = np.zeros((6, 6)), np.zeros(6)
    M[:4, :2] = [[1, r0 * r0], [0, 2 * r0], [0, 2], [0, 0]]
    M[:4, 2:] = -outside(r0)
    rhs[:4] = particular(r0)
    M[4:, 2:] = outside(R)[:2]
    rhs[4:] = -particular(R)[:2]
    return 2 * np.linalg.solve(M, rhs)[1]


def test_stress_concentration_at_small_hole(comm):
    """Kirsch for an equibiaxial far field: sigma_thth = 2 sigma0 on a small traction-free hole.

    The package applies no tractions on its outer edge, but growth in an outer ring
    (r0 = 0.6 < r < 1, Lap Q = 1, the ring conforming to a mesh curve) leaves a uniform
    equibiaxial stress sigma0 = 8.4257e-3 inside (ring_growth_stress); a hole of radius 0.05 at
    (0.25, 0) sits in it. Measured: the edge mean of sigma_tt is 1.994 sigma0 (P3, curved cells,
    h = 0.1 refined to 0.01 at the hole); the ring's image of the hole perturbs it by about
    (a/d)^2 = 2 % at most (d = 0.35 to the ring); bound 1.5 %. The old model (Phi = d_n Phi = 0 on
    the unmeshed hole, emulated): -6.60 sigma0.
    """
    r0, a = 0.6, 0.05
    sigma0 = ring_growth_stress(r0)
    geo = disc(comm, h=0.1, curves={"ring": Circle((0.0, 0.0), r0)},
               holes={"small": Circle((0.25, 0.0), a)}, refine={"small": (a / 5, 2 * a)},
               order=2)

    def lap_q(x):
        return ufl.conditional(ufl.gt(x[0] ** 2 + x[1] ** 2, r0**2), 1.0, 0.0)

    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), [StretchingGrowth(lap_q)],
                     edges={"boundary": "simply_supported"}, degree=3)
    plate.solve()
    assert abs(sigma0 - 8.425693861e-3) < 1e-11
    assert abs(edge_mean_hoop(plate, "small") / (2 * sigma0) - 1) < 0.015


def kirsch_finite_disc(a, R, sigma0):
    """sigma_tt on the hole r = a of a disc r < R under the uniaxial edge traction sigma0 e1 e1:
    the exact plane-stress solution as ``sigma_tt(a, theta) = m + c2 cos 2 theta``.

    Airy: ``Phi = P r^2 + Q ln r + (A r^2 + B r^4 + C r^-2 + D0) cos 2 theta``; the far field
    ``sigma0 y^2/2 = sigma0 r^2 (1 - cos 2 theta)/4`` gives the tractions at R, r = a is free.
    Radial and shear stress of ``f(r) cos 2 theta``: ``(f'/r - 4 f/r^2) cos``,
    ``2 (f'/r - f/r^2) sin``; hoop: ``f''``. m = sigma0 / (1 - a^2/R^2) (Lame), c2 -> -2 sigma0
    as a/R -> 0 (Kirsch: 3 sigma0 at theta = pi/2)."""
    def rows(r):  # [sigma_rr coefficient, sigma_rt coefficient] of A, B, C, D0
        return np.array([[2 - 4, 4 * r * r - 4 * r * r, -2 / r**4 - 4 / r**4, -4 / r**2],
                         [2 * (2 - 1), 2 * (4 * r * r - r * r), 2 * (-2 / r**4 - 1 / r**4),
                          2 * (-1 / r**2)]])
    M = np.vstack([rows(a), rows(R)])
    rhs = np.array([0.0, 0.0, sigma0 / 2, -sigma0 / 2])
    A_, B_, C_, _ = np.linalg.solve(M, rhs)
    c2 = 2 * A_ + 12 * B_ * a * a + 6 * C_ / a**4
    return sigma0 / (1 - a * a / (R * R)), c2


def test_kirsch_uniaxial_with_an_applied_load(comm):
    """Holes and applied membrane loads together: a free hole a = 0.1 at the centre of a disc
    R = 1 under MembraneLoad.uniaxial(sigma0) on the outer edge (Phi prescribed there, affine
    with free constants on the hole's edge). The hoop stress on the hole's edge, as its mean and
    its cos 2 theta moment, against the exact finite-disc solution (kirsch_finite_disc: mean
    1.0101 sigma0, c2 = -2.0814 sigma0, i.e. 3.09 sigma0 at the top of the hole). Measured (P3,
    curved cells, h = 0.15): c2 off by -3.0 %, -0.96 %, -0.25 % with the hole's cells a/5,
    a/10, a/20 (the one-sided cellwise stress on the edge converges at about 2), the mean by
    -0.1 % .. -1 %; at a/10 (here) bounds 0.5 % (mean) and 1.5 % (c2). Before the load's
    Nitsche terms reached the holed plate's forms (a merge bug): mean 0, c2 -3.98 sigma0."""
    a, sigma0 = 0.1, 1.0
    geo = disc(comm, h=0.15, holes={"small": Circle((0.0, 0.0), a)},
               refine={"small": (a / 10, 2 * a)}, order=2)
    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), edges={"boundary": "simply_supported"},
                     degree=3, membrane_load=MembraneLoad.uniaxial(sigma0))
    plate.solve()
    m, c2 = kirsch_finite_disc(a, 1.0, sigma0)
    w, phi = ufl.split(plate.u)
    x = ufl.SpatialCoordinate(plate.mesh)
    cos2 = (x[0] ** 2 - x[1] ** 2) / (x[0] ** 2 + x[1] ** 2)
    n = ufl.FacetNormal(plate.mesh)
    t = ufl.as_vector([-n[1], n[0]])
    s_tt = one_sided(ufl.dot(t, ufl.dot(energy.airy_stress(phi), t)), plate.holes.chi)
    dS = plate.measures.dS(plate.geometry.edges["small"])
    moments = [_sum(comm, fem.assemble_scalar(fem.form(f * dS)))
               for f in (s_tt, s_tt * cos2("+"), cos2("+") ** 2)]
    mean = moments[0] / plate.geometry.length("small")
    moment = moments[1] / moments[2]
    if comm.rank == 0:
        print(f"kirsch: mean {mean:.5f} vs {m:.5f}, c2 {moment:.5f} vs {c2:.5f}")
    assert abs(mean / m - 1) < 0.005
    assert abs(moment / c2 - 1) < 0.015
    assert abs((mean - moment) / (m - c2) - 1) < 0.01  # the peak at theta = pi/2, ~3 sigma0


def test_foundation_acts_on_the_sheet_only(comm):
    """Holes and a foundation together: a free annulus (no pins: the foundation holds w's rigid
    modes) on a stiff flat substrate at height c. Exact: w = c on the sheet, no bending, no
    foundation energy. A foundation integrated over the hole too (where w = 0 is imposed) would
    add about k/2 c^2 pi a^2 = 1.4e-2 and bend the sheet towards 0 at the hole's edge."""
    c, k = 0.01, 1e3
    geo = annulus(comm, A, B, h=0.2, order=2)
    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), foundation=Foundation(k, shape=c))
    state = plate.solve()
    e = state.energies()
    assert abs(e["foundation"]) < 1e-12 * k * c * c  # rounding of the solve
    assert abs(e["bending"]) < 1e-12 * k * c * c
    w = evaluate(state.deflection, np.array([[0.5 * (A + B), 0.0], [0.0, -0.9], [-0.35, 0.0]]))
    assert np.max(np.abs(w - c)) < 1e-9 * c


# --- building and refusing ----------------------------------------------------------------------


def test_builders_name_the_holes(comm):
    """disc/rectangle with holes= (circles, polygons; default and user names), the annulus."""
    geo = disc(comm, h=0.1, holes=[Circle((0.3, 0.0), 0.1),
                                   Polyline(((-0.5, -0.1), (-0.3, -0.1), (-0.4, 0.1)))])
    assert isinstance(geo, HoledGeometry)
    assert set(geo.holes) == {"hole", "hole_1"} and {"hole", "hole_1"} <= set(geo.edges)
    assert set(geo.regions) == {"bulk"}
    assert abs(geo.length("hole") / (2 * math.pi * 0.1) - 1) < 0.05  # 6 chords at h = 0.1
    assert abs(geo.length("hole_1") - (0.2 + 2 * math.hypot(0.1, 0.2))) < 1e-12
    assert abs(geo.sheet_area() - (math.pi * (1 - 0.01) - 0.02)) < 0.02
    rect = rectangle(comm, h=0.2, holes={"window": Polyline(((0.5, 0.5), (1.5, 0.5),
                                                             (1.5, 1.5), (0.5, 1.5)))})
    assert abs(rect.sheet_area() - 3.0) < 1e-12 and abs(rect.length("window") - 4.0) < 1e-12
    ring = annulus(comm, 0.3, 1.0, h=0.1)
    assert set(ring.edges) == {"outer", "inner"} and set(ring.holes) == {"inner"}
    finer = refine_geometry(ring)  # keeps the holes (else they would turn into material)
    assert isinstance(finer, HoledGeometry) and finer.holes == ring.holes
    assert abs(finer.length("inner") - ring.length("inner")) < 1e-12


def _ring_model(filled: bool):
    """A gmsh annulus on rank 0, its hole filled with a surface "cavity" or left empty."""
    occ = gmsh.model.occ
    outer = occ.addDisk(0, 0, 0, 1.0, 1.0)
    inner = occ.addDisk(0, 0, 0, 0.3, 0.3)
    if filled:
        occ.fragment([(2, outer)], [(2, inner)])
    else:
        occ.cut([(2, outer)], [(2, inner)])
    occ.synchronize()
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    ring = [t for t in surfaces if gmsh.model.occ.getMass(2, t) > 1.0]
    gmsh.model.addPhysicalGroup(2, ring, name="plate")
    curves = [t for _, t in gmsh.model.getEntities(1)]
    gmsh.model.addPhysicalGroup(1, [t for t in curves if occ.getMass(1, t) > 3.0], name="rim")
    if filled:
        gmsh.model.addPhysicalGroup(2, [t for t in surfaces if t not in ring], name="cavity")
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.1)
    gmsh.model.mesh.generate(2)


def _from_gmsh(comm, filled: bool, **kw):
    if comm.rank == 0:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("ring")
        _ring_model(filled)
    try:
        return from_gmsh(comm, gmsh.model if comm.rank == 0 else None, **kw)
    finally:
        if comm.rank == 0:
            gmsh.finalize()


def test_unmeshed_hole_refused(comm):
    """A mesh with a hole that has no cells (the issue's silent wrong answer: the old model returns
    4.64e-4 for the grown annulus on it) is refused, saying how to mesh and name the hole;
    the same ring with the hole meshed and declared is solved (close to the annulus builder)."""
    geo = _from_gmsh(comm, filled=False)
    with pytest.raises(UnmeshedHoleError, match=r"holes=\[\"cavity\"\]"):
        FvKPlate(geo, Material(E=E, D=1.0, nu=NU), [StretchingGrowth(G)])
    with pytest.raises(UnmeshedHoleError, match="2 closed loops"):
        FvKPlate(geo.mesh, Material(E=E, D=1.0, nu=NU), [StretchingGrowth(G)])  # a bare mesh
    geo = _from_gmsh(comm, filled=True, holes=["cavity"])
    assert "cavity" in geo.holes and "cavity" in geo.edges and "cavity" not in geo.regions
    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), [StretchingGrowth(G)],
                     edges={"rim": "simply_supported"})
    plate.solve()
    # P2 on straight cells at h = 0.1: 1.7 % below the closed form (test_energy_convergence)
    assert abs(plate.energies()["stretching"] / grown_annulus()[0] - 1) < 0.03


def test_case_files_with_holes(comm, mpi_tmp_path):
    """[geometry] holes (a table or a list), builder "annulus", and a mesh file's holes =
    [...]; the hole edges are edges of [supports]; bad holes are refused with the key."""
    base = {"material": {"E": 1.0, "D": 1.0},
            "defects": [{"type": "wedge_disclination", "site": "c", "angle": 0.1}]}
    ring = cases.parse_case({**base, "geometry": {"builder": "annulus", "inner_radius": 0.3,
                                                  "outer_radius": 1.0, "h": 0.2,
                                                  "points": {"c": [0.0, 0.0]}},
                             "supports": {"edges": {"outer": "simply_supported",
                                                    "inner": "clamped"}}})
    geo = cases.build_geometry(ring, comm)
    assert set(geo.holes) == {"inner"}
    plate = cases.build_plate(ring, geo)
    plate.solve()
    assert plate.energies()["stretching"] > 0
    holes = cases.parse_case({**base, "geometry": {
        "builder": "disc", "h": 0.2, "points": {"c": [0.3, 0.0]},
        "holes": [{"circle": [0.3, 0.0, 0.15]}, {"polygon": [[-0.6, -0.1], [-0.3, -0.1],
                                                             [-0.3, 0.1]]}]},
        "supports": {"edges": {"boundary": "simply_supported", "hole_1": "clamped"}}})
    assert set(cases.build_geometry(holes, comm).holes) == {"hole", "hole_1"}
    with pytest.raises(cases.CaseError, match="unknown edge"):
        cases.parse_case({**base, "geometry": {"builder": "annulus", "h": 0.2,
                                               "points": {"c": [0.0, 0.0]}},
                          "supports": {"edges": {"hole": "clamped"}}})
    with pytest.raises(cases.CaseError, match="inner_radius"):
        cases.parse_case({**base, "geometry": {"builder": "annulus", "inner_radius": 2.0},
                          "supports": {}})
    path = mpi_tmp_path / "ring.msh"
    if comm.rank == 0:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("ring")
        _ring_model(filled=True)
        gmsh.write(str(path))
        gmsh.finalize()
    comm.barrier()
    mesh_case = cases.parse_case({"material": {"E": 1.0, "D": 1.0},
                                  "defects": [{"type": "stretching_growth", "laplacian": 1.0}],
                                  "geometry": {"builder": "msh", "path": str(path),
                                               "holes": ["cavity"]},
                                  "supports": {"edges": {"rim": "simply_supported"}}})
    geo = cases.build_geometry(mesh_case, comm)
    assert "cavity" in geo.holes and "cavity" in geo.edges


def test_sources_a_hole_cannot_hold(comm):
    """Pins, cored defects and screw dislocations in a hole, and sites on its edge, are refused
    (outside the sheet); a Dirac disclination or dislocation in the hole is accepted."""
    geo = annulus(comm, A, B, h=0.2, points={"c": (0.0, 0.0), "rim": (A, 0.0)})
    material = Material(E=E, D=1.0, nu=NU)
    with pytest.raises(ValueError, match="lies in a hole"):
        FvKPlate(geo, material, [], pins=["c", (0.9, 0.0), (-0.9, 0.0)])
    with pytest.raises(ValueError, match="lies in a hole"):
        FvKPlate(geo, material, [WedgeDisclination("c", 0.1, core_radius=0.05)], edges=SS_OUTER)
    with pytest.raises(ValueError, match="on the edge of a hole"):
        FvKPlate(geo, material, [WedgeDisclination("rim", 0.1)], edges=SS_OUTER)
    with pytest.raises(ValueError, match="not supported"):
        FvKPlate(geo, material, [ScrewDislocation((0.6, 0.0), 0.01)], edges=SS_OUTER)
    FvKPlate(geo, material, [EdgeDislocation("c", (0.01, 0.0))], edges=SS_OUTER)


def test_stability_bookkeeping(comm):
    """The slave Phi dofs (identity rows) and the held w dofs in the hole do not disturb the
    count: 0 at zero load, and at a load above the buckling threshold the same count as the
    soft-hole model (void_eps, no slaves: an independent bookkeeping)."""
    pins = {f"p{k}": (0.9 * math.cos(2 * math.pi * k / 3), 0.9 * math.sin(2 * math.pi * k / 3))
            for k in range(3)}
    geo = annulus(comm, A, B, h=0.1, points={"c": (0.0, 0.0), **pins})
    counts = []
    for eps in (None, 1e-6):
        plate = FvKPlate(geo, Material(E=1000.0, D=1.0, nu=NU), [WedgeDisclination("c", 0.5)],
                         pins=list(pins), void_eps=eps)
        assert plate.stability(plate.u.x.petsc_vec, 0.0) == 0
        counts.append(plate.solve().stability)
    assert counts[0] > 0 and counts[0] == counts[1]


def test_hole_cells_hold_no_w(comm):
    """w = 0 off the sheet; pictures and summaries skip the holes' cells."""
    geo = annulus(comm, A, B, h=0.2)
    plate = FvKPlate(geo, Material(E=TINY_E, D=1.0, nu=NU), [BendingGrowth(-1.0)],
                     edges={"outer": "clamped"})
    state = plate.solve()
    keep = sheet_cells(plate)
    n = plate.mesh.topology.index_map(2).size_local
    mid = dolfinx.mesh.compute_midpoints(plate.mesh, 2, np.arange(n, dtype=np.int32))
    assert np.all(keep == (np.hypot(mid[:, 0], mid[:, 1]) > A))
    V0, dofs = plate.V[0]
    xy = V0.tabulate_dof_coordinates()
    inside = np.hypot(xy[:, 0], xy[:, 1]) < 0.9 * A  # (the edge's chords dip to 0.95 a)
    assert np.all(state.u.x.array[np.asarray(dofs)[inside]] == 0.0)
    assert state.max_abs_deflection() > 0


def test_forces_see_the_holes(comm):
    """The force's annulus is bounded by a hole's edge as by the outer edge; a source in a hole
    is the hole's charge: not a movable defect, and kept with the fixed sources of the
    background (analysis/annulus.py, analysis/forces.py hooks). Without them the distance
    would be 0.4 (to the outer circle, the annulus crossing the hole) and the disclination a
    defect to move."""
    geo = annulus(comm, A, B, h=0.2, points={"c": (0.0, 0.0), "d": (0.6, 0.0)})
    defects = [WedgeDisclination("c", OMEGA), EdgeDislocation("d", (0.0, 0.01)),
               StretchingGrowth(G)]
    plate = FvKPlate(geo, Material(E=E, D=1.0, nu=NU), defects, edges=SS_OUTER)
    assert [i for i, _, _ in point_defects(plate)] == [1]
    # the hole's edge is 0.3 away (its chords at h = 0.2 dip inwards by < 0.02)
    assert abs(distance_to_boundary(plate, (0.6, 0.0)) - 0.3) < 0.02
    bg = background_state(plate)
    kinds = [type(d).__name__ for d in bg.plate.defects]
    assert kinds == ["WedgeDisclination", "StretchingGrowth"]


def test_void_eps_refused(comm):
    """void_eps is the modulus factor of meshed holes: refused out of (0, 1) or without
    holes, naming the value."""
    material = Material(E=E, D=1.0, nu=NU)
    with pytest.raises(ValueError, match=r"void_eps = 2\.0 is not allowed"):
        FvKPlate(annulus(comm, A, B, h=0.2), material, [], edges=SS_OUTER, void_eps=2.0)
    with pytest.raises(ValueError, match="no holes"):
        FvKPlate(disc(comm, h=0.3), material, [], edges={"boundary": "clamped"},
                 void_eps=1e-3)


def test_summary_over_the_sheet(comm):
    """The case summary's stress RMS is over the sheet (the holes carry no stress and no area):
    grown annulus against its closed form, the angular mean of sigma_11^2 being
    (3 s_rr^2 + 2 s_rr s_tt + 3 s_tt^2)/8. Measured (P3, h = 0.1): 3.6e-4 below; over the
    whole mesh (hole included) it would be sqrt(0.91) = 0.954 of it; bound 1.5 %."""
    plate = flat_plate(comm, [StretchingGrowth(G)])
    summary = state_summary(plate.solve())
    _, _, dphi = grown_annulus()

    def d2phi(r):
        return -3 * E * G * r**2 / 16 + E * G * (A * A + B * B) / 16 + E * G * A**2 * B**2 / (
            16 * r * r)

    def density(r):
        srr, stt = dphi(r) / r, d2phi(r)
        return (3 * srr**2 + 2 * srr * stt + 3 * stt**2) / 8 * 2 * math.pi * r

    rms = math.sqrt(quad(density, A, B, epsrel=1e-12)[0] / (math.pi * (B * B - A * A)))
    assert abs(summary["rms_sigma"]["sigma_11"] / rms - 1) < 0.015
