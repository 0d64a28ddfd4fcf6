"""A symmetric tilt grain boundary (issue 21, item 5): the flat energy per unit length of a wall
of cored edge dislocations against the Read–Shockley form of docs/derivations/grain_boundary.md.

The wall crosses a strip ``[-d, d] x [0, N d]`` from free edge to free edge (no long-range
stress; §4 of the note), w clamped so that it stays 0 (it decouples from Phi at w = 0), Phi
free. ``gamma_FE = (U(4) - U(3)) / d``: the two ends cancel (from N = 2 to 3 their mutual
interaction still shows, +5.5e-3 at d = 0.5). P3, cores refined to r_c/4 within 2.5 r_c.
"""

import math
import warnings

from mpi4py import MPI

import numpy as np
import pytest
from scipy import integrate

from fvk_dolfinx.analysis.buckling import flat_state
from fvk_dolfinx.defects import EULER_GAMMA
from fvk_dolfinx.ensembles import read_shockley_constant, symmetric_tilt_wall, tilt_wall_energy
from fvk_dolfinx.geometry import rectangle
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

E, B, RC = 1.0, 0.01, 0.025  # 2D Young modulus, the paper's b (c = 2b), core radius
SPACINGS = (0.25, 0.5, 1.0)  # d / r_c = 10, 20, 40: tilt angles 0.08, 0.04, 0.02
COUNTS = (3, 4)  # dislocations in the two walls whose energy difference is gamma d
EDGES = ("bottom", "right", "top", "left")


def unit(d):
    """E c^2 / 8 pi d: gamma's scale."""
    return E * (2 * B) ** 2 / (8 * math.pi * d)


def wall_energy(comm, d, count, degree=3, cells_per_radius=4.0):
    """Flat stretching energy of a wall of ``count`` cored dislocations across the strip."""
    height = count * d
    wall = symmetric_tilt_wall(0.0, 0.0, height, d, B, core_radius=RC)
    points = {f"site{k}": tuple(w.site) for k, w in enumerate(wall)}
    refine = {k: (RC / cells_per_radius, 2.5 * RC) for k in points}
    geo = rectangle(comm, (-d, 0.0), (2 * d, height), h=d / 8, points=points, refine=refine)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the cores near the strip's edges warn about forces
        plate = FvKPlate(geo, Material(E, 1.0), wall, edges={e: "clamped" for e in EDGES},
                         degree=degree, options_prefix="gb_")
    state = flat_state(plate, 1.0)
    assert state.max_abs_deflection() == 0.0
    return state.energies()["stretching"]


class _Gamma(dict):
    """gamma_FE of a spacing, computed on first use (2 flat P3 solves)."""

    def __missing__(self, d):
        u3, u4 = (wall_energy(MPI.COMM_WORLD, d, n) for n in COUNTS)
        self[d] = (u4 - u3) / ((COUNTS[1] - COUNTS[0]) * d)
        return self[d]


@pytest.fixture(scope="module")
def walls():
    """gamma_FE for each spacing (6 flat P3 solves: 14 s CPU, 70 s wall at load 8)."""
    return _Gamma()


# The 2-rank pass checks one spacing (the fixture's 6 solves were 24 s of wall on 2 ranks):
# the three are the same computation (the wall, its mesh and flat solve) at three scales, so
# d = 0.25 covers what 2 ranks add; the others and the log test compare once, serially.
ONE_RANK = "the same wall computation as d = 0.25 at another spacing (checked on 2 ranks)"


def test_closed_form_sum_against_quadrature_and_read_shockley():
    """The sum of §2 against a direct quadrature of its terms J(k) (1e-9), and the
    Read–Shockley form with the constant A of §3 plus the eps^2/12 remainder (1e-12: the
    Euler–Maclaurin series terminates; a wrong constant, e.g. without the 1/2, is off by
    0.5 / ln(d / 2 pi r_c), i.e. > 10 %)."""
    a = RC**2 / 2
    for d in SPACINGS:
        def J(k):
            return k**2 * integrate.quad(
                lambda q, k=k: math.exp(-(q * q + k * k) * a) / (q * q + k * k) ** 2,
                -np.inf, np.inf, epsabs=0, epsrel=1e-12, limit=200)[0]
        ks = 2 * math.pi * np.arange(1, 40) / d
        direct = E * (2 * B) ** 2 / (2 * math.pi * d**2) * sum(J(k) for k in ks)
        gamma = tilt_wall_energy(E, B, d, RC)
        assert gamma == pytest.approx(direct, rel=1e-9)
        theta = 2 * B / d
        rs = E * 2 * B / (8 * math.pi) * theta * (read_shockley_constant(B, RC) - math.log(theta))
        eps = 2 * math.pi * RC / d
        assert gamma == pytest.approx(rs + unit(d) * eps**2 / 12, rel=1e-12)
    assert read_shockley_constant(B, RC) == pytest.approx(
        math.log(2 * B / (2 * math.pi * RC)) + 0.5 * (EULER_GAMMA - math.log(2)) + 0.5)


def test_symmetric_tilt_wall_sites_and_refusals():
    wall = symmetric_tilt_wall(0.3, 1.0, 3.0, 0.5, 0.01, core_radius=0.02)
    assert [w.site for w in wall] == [pytest.approx((0.3, 1.0 + 0.5 * (k + 0.5)))
                                      for k in range(4)]
    assert all(w.burgers == (0.01, 0.0) and w.core_radius == 0.02 for w in wall)
    with pytest.raises(ValueError, match="whole number of spacings"):
        symmetric_tilt_wall(0.0, 0.0, 1.0, 0.3, 0.01)
    with pytest.raises(ValueError, match="spacing"):
        symmetric_tilt_wall(0.0, 0.0, 1.0, 0.0, 0.01)


@pytest.mark.parametrize("d", [SPACINGS[0]] + [pytest.param(d, marks=pytest.mark.serial(
    reason=ONE_RANK)) for d in SPACINGS[1:]])
def test_wall_energy_per_length_matches_read_shockley(walls, d):
    """gamma_FE against the closed form: measured -2.9e-4, -3.3e-4, -5.1e-4 (d = 0.25, 0.5,
    1); the same at cores of r_c/8 (-3.8e-4 at d = 0.5), so it is the discretisation's far
    field, not the core. Tolerance 2e-3: P2 is off by 1.4-2 % here, a missing end
    cancellation (N = 2 to 3) by 5.5e-3."""
    assert walls[d] == pytest.approx(tilt_wall_energy(E, B, d, RC), rel=2e-3)


@pytest.mark.serial(reason=ONE_RANK)
def test_wall_energy_has_the_log_of_the_tilt(walls):
    """The d-dependence: gamma d / (E c^2/8 pi) grows like ln d (the -theta ln theta of
    Read–Shockley): its increments between the spacings are ln 2 + the eps^2/12 change
    (0.6931 - 0.0247, 0.6931 - 0.0062), measured within 1e-3 of them (tolerance 1e-2 of
    ln 2; a slope off by the prefactor's 2, or a missing log, fails it)."""
    x = np.array([walls[d] / unit(d) for d in SPACINGS])
    ref = np.array([tilt_wall_energy(E, B, d, RC) / unit(d) for d in SPACINGS])
    assert np.diff(x) == pytest.approx(np.diff(ref), abs=1e-2 * math.log(2))
    assert np.diff(ref) == pytest.approx(math.log(2) + np.diff(
        [(2 * math.pi * RC / d) ** 2 / 12 for d in SPACINGS]), rel=1e-12)
