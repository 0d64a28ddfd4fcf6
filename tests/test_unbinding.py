"""A dislocation dipole unbinding on a bump (issue 24.4; docs/derivations/geometric_potential.md,
section 6; fvk_dolfinx.analysis.unbinding).

The linear theory: the force ``F(d) = F_0(d) + alpha^2 F_1(d)`` on one dislocation of a dipole
centred on the top of a Gaussian bump (width s = 0.25, a free disc R = 1 held to it), its
Burgers vectors (0, -+b), b = 0.005, across the line that joins them. ``alpha_c^2 = min -F_0/F_1``
(0.17854 here, at the separation d* = 0.3212). Checked: F_0 against the exact disc force of
two dislocations (docs/derivations/forces.md, sections 4-5, through Boggio's G:
tests/test_forces.py), F against -dE/dd, the tangency at alpha_c, alpha_c^2 proportional to b.

The package: Dirac dislocations at (+-d/2, 0) on a sheet held by a stiff foundation
(k = 1e4, E = 1, D = 1e-3) to the bump at alpha = 0.9 and 1.1 alpha_c, d = 0.26, d*, 0.38: the
annulus force (foundation terms included) against F(d), the sign change of the pair's force
between the two aspect ratios, and the critical alpha at d* where the computed force vanishes
(it is linear in alpha^2, K_f being quadratic in the height) against the theory's; the pair
with its Burgers vectors along the line feels no bump force along it, only across it.
"""

import math

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem
from test_forces import pair_force_disc

from fvk_dolfinx.analysis.forces import background_state, defect_forces
from fvk_dolfinx.analysis.geometric_potential import GaussianBump, axisymmetric_clamped_solution
from fvk_dolfinx.analysis.unbinding import (
    critical_aspect_ratio,
    dipole_burgers,
    dipole_energy,
    dipole_force,
)
from fvk_dolfinx.defects import EdgeDislocation
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

E, D, K = 1.0, 1e-3, 1e4
B, S = 0.005, 0.25
FACTORS = (0.9, 1.1)  # alpha / alpha_c
SNES = {"snes_rtol": 1e-10}
CRIT = critical_aspect_ratio(B, S, E)
SEPARATIONS = (0.26, CRIT.separation, 0.38)


def say(comm, *args):
    if comm.rank == 0:
        print(*args, flush=True)


def bump(alpha):
    return GaussianBump(alpha * S, S)


# --- the theory (numpy only) ----------------------------------------------------------------


@pytest.mark.no_mpi
def test_flat_pair_force_is_the_disc_closed_form():
    """Without the bump, F_0(d) against the exact disc force of the pair (own image force plus
    2 Hess Phi_b p_a, Phi_b from Boggio's G by central differences: test_forces), agree to 1e-5
    (the differences' truncation ~1e-6); the infinite sheet's -E b^2/(pi d) differs from it by
    the images (29 % weaker at d*: the free edge pulls the pair apart)."""
    ba, bb = dipole_burgers(B)
    flat = GaussianBump(0.0, S)
    for d in (0.1, 0.2, CRIT.separation, 0.5, 0.8):
        exact = pair_force_disc((d / 2, 0.0), ba, (-d / 2, 0.0), bb)
        ours = dipole_force([d], B, E, flat)[0]
        assert abs(ours - exact[0]) < 1e-5 * abs(exact[0]), (d, ours, exact)
        assert abs(exact[1]) < 1e-8 * abs(exact[0])
    infinite = -E * B**2 / (math.pi * CRIT.separation)
    assert 0.2 < 1 - CRIT.attraction / infinite < 0.4


@pytest.mark.no_mpi
@pytest.mark.parametrize("core", [0.0, 0.02])
def test_force_is_minus_the_energy_derivative(core):
    """dipole_force against a central difference (step 1e-5) of dipole_energy, Dirac and
    cored, alpha = 0.2: within 1e-4 of max |F| (the cored bump term interpolates u' and u''
    linearly on 4001 points; measured 2.7e-5, Dirac 4.5e-7)."""
    ds = np.linspace(0.08, 1.2, 15)
    f = dipole_force(ds, B, E, bump(0.2), core_radius=core)
    e = dipole_energy(np.concatenate([ds + 1e-5, ds - 1e-5]), B, E, bump(0.2), core_radius=core)
    fd = -(e[:15] - e[15:]) / 2e-5
    assert np.abs(f - fd).max() < 1e-4 * np.abs(f).max()


@pytest.mark.no_mpi
def test_critical_aspect_ratio_is_a_tangency():
    """At alpha_c the force has a double zero at d*: F(d*) and dF/dd(d*) vanish (below 1e-6 of
    |F_0(d*)|, the minimiser's tolerance), F < 0 at every separation in (0.04, 0.6) for
    0.99 alpha_c (bound: the pair annihilates) and F(d*) > 0 at 1.01 alpha_c (pushed apart:
    a barrier and a bound state at a finite separation). F_0 ~ b^2 and F_1 ~ b, so alpha_c^2
    is proportional to b (ratio 2 for 2b, to 1e-6); a core changes it by 0.6 % (r_c = 0.02)."""
    f0 = abs(CRIT.attraction)
    at = dipole_force([CRIT.separation], B, E, bump(CRIT.alpha))[0]
    h = 1e-4
    slope = np.diff(dipole_force([CRIT.separation - h, CRIT.separation + h], B, E,
                                 bump(CRIT.alpha)))[0] / (2 * h)
    assert abs(at) < 1e-6 * f0 and abs(slope) * CRIT.separation < 1e-4 * f0
    ds = np.linspace(0.04, 0.6, 200)
    assert np.all(dipole_force(ds, B, E, bump(0.99 * CRIT.alpha)) < 0)
    assert dipole_force([CRIT.separation], B, E, bump(1.01 * CRIT.alpha))[0] > 0
    double = critical_aspect_ratio(2 * B, S, E)
    assert abs((double.alpha / CRIT.alpha) ** 2 - 2) < 1e-6
    cored = critical_aspect_ratio(B, S, E, core_radius=0.02)
    assert 0.0 < cored.alpha / CRIT.alpha - 1 < 0.01
    print(f"\n[critical] alpha_c = {CRIT.alpha:.5f} at d* = {CRIT.separation:.4f} "
          f"(F_0 = {CRIT.attraction:.4e}); 2b: {double.alpha:.5f}; r_c = 0.02: {cored.alpha:.5f}")


@pytest.mark.no_mpi
def test_refusals():
    """Bad numbers are refused by name."""
    with pytest.raises(ValueError, match="b = -1"):
        dipole_burgers(-1.0)
    with pytest.raises(ValueError, match=r"separations \[2.5\]"):
        dipole_force([2.5], B, E, bump(0.1))
    with pytest.raises(ValueError, match="core_radius"):
        dipole_energy([0.2], B, E, bump(0.1), core_radius=-0.1)
    with pytest.raises(ValueError, match="centred"):
        dipole_force([0.2], B, E, GaussianBump(0.02, S, centre=(0.1, 0.0)))


# --- finite elements ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def comm():
    return MPI.COMM_WORLD


def bump_foundation(mesh, alpha):
    """The bump as a UFL callable whose height is a Constant: one compiled form for every
    alpha."""
    height = fem.Constant(mesh, alpha * S)
    return Foundation(K, lambda x: height * ufl.exp(-(x[0]**2 + x[1]**2) / (2 * S**2)))


def dipole_plate(geometry, d, alpha, prefix="unbinding_"):
    ba, bb = dipole_burgers(B)
    return FvKPlate(geometry, Material(E, D),
                    [EdgeDislocation((d / 2, 0.0), ba), EdgeDislocation((-d / 2, 0.0), bb)],
                    foundation=bump_foundation(geometry.mesh, alpha), options_prefix=prefix)


@pytest.fixture(scope="module")
def geometry(comm):
    """P2 on h = 0.06, 0.013 within 0.35 of the top (the annuli, r2 = 0.4 d, are 4-5 cells
    wide)."""
    return disc(comm, radius=1.0, h=0.06, points={"top": (0.0, 0.0)},
                refine={"top": (0.013, 0.35)})


@pytest.fixture(scope="module")
def computed(geometry):
    """The annulus forces on both dislocations for each (alpha factor, d)."""
    out = {}
    for factor in FACTORS:
        background = None
        for d in SEPARATIONS:
            plate = dipole_plate(geometry, d, factor * CRIT.alpha)
            state = plate.solve(snes_options=SNES)
            if background is None:
                background = background_state(plate, initial=state)
            fa, fb = defect_forces(state, background=background)
            out[factor, d] = (np.array(fa["force"]), np.array(fb["force"]))
            plate.destroy()
        background.plate.destroy()  # its PETSc objects freed now, on every rank
    return out


# The two theory checks below need the fixture `computed` (6 plates on the fine mesh: 10 s CPU
# on 2 ranks, the costliest of the file). What 2 ranks add to them, the same annulus forces of
# the dipole on the bump on any partition, is test_two_ranks_equal_serial's check (to 1e-7, on
# 2 ranks in the 2-rank pass); the theory is compared once, in the serial pass.
ONE_RANK = ("the theory comparison of forces that test_two_ranks_equal_serial checks on 2 "
            "ranks against 1")


@pytest.mark.serial(reason=ONE_RANK)
def test_forces_against_the_theory(computed, comm):
    """Each dislocation's force against F(d) of the theory, within 2 % of |F_0(d)| (the flat
    sheet's attraction, the scale of both parts; measured 0.27-1.03 %, largest at d = 0.38,
    whose annulus reaches the coarser mesh); the two are opposite (rotation by pi) and the
    transverse components vanish (symmetry) to 1 % of |F_0| (measured below 0.1 %)."""
    worst = 0.0
    for (factor, d), (fa, fb) in computed.items():
        ref = dipole_force([d], B, E, bump(factor * CRIT.alpha))[0]
        f0 = abs(dipole_force([d], B, E, bump(0.0))[0])
        err = abs(fa[0] - ref) / f0
        worst = max(worst, err)
        say(comm, f"\n[dipole {factor} alpha_c, d = {d:.4f}] F_a {fa.tolist()} F_b {fb.tolist()}"
            f" theory {ref:.5e} (diff {err:.2e} of |F_0| = {f0:.4e})")
        assert err < 0.02
        assert abs(fa[0] + fb[0]) < 0.01 * f0
        assert max(abs(fa[1]), abs(fb[1])) < 0.01 * f0
    say(comm, f"[dipole] largest difference {worst:.2e} of |F_0|")


@pytest.mark.serial(reason=ONE_RANK)
def test_sign_change_at_the_critical_aspect_ratio(computed, comm):
    """At d = 0.26, d*, 0.38 the pair's relative force F_a - F_b along the line is attractive
    (< 0) at 0.9 alpha_c and repulsive (> 0) at 1.1 alpha_c, as the theory's F (which changes
    sign at alpha_c for d*: -0.19 and +0.21 |F_0|). The computed F is linear in alpha^2; its zero at
    d*, alpha_fe, against alpha_c within 1 %: a force error of eps |F_0| moves the zero by
    eps/2 in alpha (alpha_c^2 F_1 = -F_0 at d*), and eps <= 2 % (previous test); measured
    -0.25 %."""
    for d in SEPARATIONS:
        rel = [computed[f, d][0][0] - computed[f, d][1][0] for f in FACTORS]
        assert rel[0] < 0 < rel[1], (d, rel)
    lo, hi = (computed[f, CRIT.separation][0][0] for f in FACTORS)
    a2 = np.array(FACTORS) ** 2
    alpha_fe = CRIT.alpha * math.sqrt(a2[0] + (a2[1] - a2[0]) * (-lo) / (hi - lo))
    say(comm, f"\n[unbinding] at d* = {CRIT.separation:.4f}: F_a {lo:.4e} (0.9 alpha_c), "
        f"{hi:.4e} (1.1 alpha_c); computed alpha_c {alpha_fe:.5f}, theory {CRIT.alpha:.5f} "
        f"({alpha_fe / CRIT.alpha - 1:+.2e})")
    assert abs(alpha_fe / CRIT.alpha - 1) < 0.01


def test_glide_separated_pair(geometry, comm):
    """The same pair with its Burgers vectors along the line, (-+b, 0) (glide separation), on
    the bump of 1.1 alpha_c at d*: the bump adds nothing along the line (p . grad u = 0 there,
    section 6), so F_x is the flat disc's (test_forces' exact pair force; the climb-separated
    pair's bump term is 1.2 |F_0| here) within 2 % (measured 0.8 %); the bump's force is across
    the line, along p, ``-2E Hess u p = 2E b u'(r)/r e2`` at r = d/2 (the flat pair has none),
    within 2 % (measured 0.3 %)."""
    d = CRIT.separation
    pair = [EdgeDislocation((d / 2, 0.0), (-B, 0.0)), EdgeDislocation((-d / 2, 0.0), (B, 0.0))]
    plate = FvKPlate(geometry, Material(E, D), pair,
                     foundation=bump_foundation(geometry.mesh, 1.1 * CRIT.alpha),
                     options_prefix="unbinding_glide_")
    state = plate.solve(snes_options=SNES)
    background = background_state(plate, initial=state)
    fa = np.array(defect_forces(state, background=background)[0]["force"])
    plate.destroy()
    background.plate.destroy()
    flat = pair_force_disc((d / 2, 0.0), (-B, 0.0), (-d / 2, 0.0), (B, 0.0))
    r, _, du, _ = axisymmetric_clamped_solution(bump(1.1 * CRIT.alpha).curvature_radial)
    across = 2 * E * B * np.interp(d / 2, r, du) / (d / 2)
    say(comm, f"\n[glide pair] F_a {fa.tolist()}; flat disc F_x {flat[0]:.5e} "
        f"({fa[0] / flat[0] - 1:+.2e}); bump across the line {across:.5e} "
        f"({fa[1] / across - 1:+.2e})")
    assert abs(fa[0] - flat[0]) < 0.02 * abs(flat[0])
    assert abs(fa[1] - across) < 0.02 * abs(across)


def test_two_ranks_equal_serial(comm):
    """The dipole's forces at d*, 1.1 alpha_c on COMM_WORLD and on COMM_SELF (a coarse mesh)
    agree to 1e-7 of their size."""
    out = []
    for c in (comm, MPI.COMM_SELF):
        geometry = disc(c, radius=1.0, h=0.1, points={"top": (0.0, 0.0)},
                        refine={"top": (0.025, 0.3)})
        plate = dipole_plate(geometry, CRIT.separation, 1.1 * CRIT.alpha,
                             prefix=f"unbinding_ranks_{c.size}_")
        state = plate.solve(snes_options=SNES)
        out.append(np.array([f["force"] for f in defect_forces(state)]))
        plate.destroy()
    diff = np.abs(out[0] - out[1]).max() / np.abs(out[1]).max()
    say(comm, f"\n[unbinding ranks] {comm.size} vs 1: {diff:.2e}")
    assert diff < 1e-7
