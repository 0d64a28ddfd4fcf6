"""A dislocation dipole on a bump: the linear theory of its unbinding (issue 24.4;
docs/derivations/geometric_potential.md, section 6).

Two edge dislocations of opposite Burgers vectors sit on a line through the top of a Gaussian
bump, a free disc of radius R held to it (the pinned limit of a stiff foundation), at
``x_a = (d/2, 0)`` and ``x_b = (-d/2, 0)``. Their Burgers vectors are perpendicular to the line,
``beta_a = (0, -b)``, ``beta_b = (0, b)``, so ``p = e3 x beta`` points away from the top for
both (each one's cone-forming end faces the top): the bump pushes them apart, along their
climb direction. (Separated along their Burgers vectors, the glide direction, the bump's force
along the line vanishes by symmetry, to this order: ``p . grad u`` and its derivative along the
line are zero there.) The energy of the pair at separation d, up to a constant,

    E(d) = (E b^2 / pi) ln d - E r_c^2 b^2 / (pi d^2)            (the pair, Gaussian cores)
           - 4 E b^2 H''(d / 2R) + (E b^2 / pi)[ln(1 - rho^2) + rho^2]    (images, rho = d/2R)
           + 4 E b <u_x>(d/2, 0),                                  (the bump)

``H''(a) = (1/16 pi)[4 ln(1 + a^2) + 24 a^2/(1 + a^2) - 8 a^4/(1 + a^2)^2 - 4 a^2]`` the mixed
derivative of Boggio's regular part on the line, ``u`` the clamped solution of
``Lap^2 u = K_f`` and ``<.>`` the average over a Gaussian core. The force on the dislocation at
``+d/2`` along the line is ``F(d) = -dE/dd``; the bump's part is ``alpha^2`` times a function
of d (``K_f`` is quadratic in the height h = alpha s), so ``F = F_0 + alpha^2 F_1`` and the
pair first finds a separation where it is pushed apart (a barrier, then a bound state at a
finite separation) at ``alpha_c^2 = min_d -F_0(d) / F_1(d)`` over the d where ``F_1 > 0``.

numpy/scipy only, like :mod:`fvk_dolfinx.analysis.geometric_potential`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import optimize

from fvk_dolfinx.analysis.geometric_potential import (
    GaussianBump,
    axisymmetric_clamped_solution,
    core_average,
)

__all__ = ["CriticalBump", "critical_aspect_ratio", "dipole_burgers", "dipole_energy",
           "dipole_force"]


def dipole_burgers(b: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The Burgers vectors ``(beta_a, beta_b) = ((0, -b), (0, b))`` of the dislocations at
    ``(d/2, 0)`` and ``(-d/2, 0)``: ``p = e3 x beta`` points away from the top for both, the
    orientation the bump pushes apart (b > 0)."""
    if not (math.isfinite(b) and b > 0):
        raise ValueError(f"the dipole's Burgers vector length b = {b!r} is not allowed; it must "
                         "be finite and > 0")
    return (0.0, -float(b)), (0.0, float(b))


def _check(separations, R: float, core_radius: float) -> np.ndarray:
    d = np.atleast_1d(np.asarray(separations, dtype=float))
    if not (math.isfinite(core_radius) and core_radius >= 0):
        raise ValueError(f"core_radius = {core_radius!r} is not allowed; it must be >= 0")
    if np.any(~np.isfinite(d)) or np.any(d <= 0) or np.any(d >= 2 * R):
        raise ValueError(f"dipole separations {d.tolist()} are not allowed; each must lie in "
                         f"(0, 2R) = (0, {2 * R!r})")
    return d


def _mixed_image(a):
    """``d_x1 d_y1 H(x, y)`` of Boggio's regular part (R = 1) at ``x = (a, 0)``,
    ``y = (-a, 0)``, and its derivative in a."""
    c = 1.0 + a**2
    value = (4 * np.log(c) + 24 * a**2 / c - 8 * a**4 / c**2 - 4 * a**2) / (16 * math.pi)
    slope = (8 * a / c + 48 * a / c**2 - 32 * a**3 / c**3 - 8 * a) / (16 * math.pi)
    return value, slope


def _pair_energy(d, b, E, R, rc):
    rho = d / (2 * R)
    value, _ = _mixed_image(rho)
    return E * b**2 / math.pi * (np.log(d) - rc**2 / d**2 + np.log(1 - rho**2) + rho**2
                                 - 4 * math.pi * value)


def _pair_force(d, b, E, R, rc):
    """-dE_pair/dd."""
    rho = d / (2 * R)
    _, slope = _mixed_image(rho)
    return -E * b**2 / math.pi * (1 / d + 2 * rc**2 / d**3
                                  + (-2 * rho / (1 - rho**2) + 2 * rho) / (2 * R)
                                  - 4 * math.pi * slope / (2 * R))


def _bump_fields(bump: GaussianBump, R: float, n: int):
    """``u_x`` and ``u_xx`` of the clamped solution as functions of points (2, ...), zero beyond
    R (``u'' = Lap u - u'/r``)."""
    if np.any(bump.centre != 0.0):
        raise ValueError(f"the dipole's reference needs a bump centred on the disc, not at "
                         f"{tuple(bump.centre)}")
    r, _, du, lap = axisymmetric_clamped_solution(bump.curvature_radial, R, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        du_r = np.where(r > 0, du / np.where(r > 0, r, 1.0), lap[0] / 2)  # u'/r -> u''(0)
    d2u = lap - du_r

    def radial(y):
        dist = np.sqrt(np.sum(y**2, axis=0))
        return dist, np.where(dist > 0, y[0] / np.where(dist > 0, dist, 1.0), 1.0)

    def u_x(y):
        dist, cos = radial(y)
        return np.interp(dist, r, du, right=0.0) * cos

    def u_xx(y):
        dist, cos = radial(y)
        return (np.interp(dist, r, d2u, right=0.0) * cos**2
                + np.interp(dist, r, du_r, right=0.0) * (1 - cos**2))

    return u_x, u_xx


def dipole_energy(separations, b: float, E: float, bump: GaussianBump, R: float = 1.0,
                  core_radius: float = 0.0, n: int = 4001) -> np.ndarray:
    """The pair's energy ``E(d)`` at each separation (module docstring), up to a constant:
    the dislocations at ``(+-d/2, 0)`` with the Burgers vectors of :func:`dipole_burgers` on
    a free disc of radius R held to the centred bump, Gaussian cores of radius
    ``core_radius`` (0: Dirac). The cores' O(r_c^2) change of the image terms is left out."""
    d = _check(separations, R, core_radius)
    u_x, _ = _bump_fields(bump, R, n)
    sites = np.stack([d / 2, np.zeros_like(d)], axis=1)
    return _pair_energy(d, b, E, R, core_radius) + 4 * E * b * core_average(u_x, sites,
                                                                             core_radius)


def dipole_force(separations, b: float, E: float, bump: GaussianBump, R: float = 1.0,
                 core_radius: float = 0.0, n: int = 4001) -> np.ndarray:
    """The force ``F(d) = -dE/dd`` along the line on the dislocation at ``(d/2, 0)`` (that on
    the other is its opposite): negative when the pair attracts. The bump's part is
    ``-2 E b <u_xx>(d/2, 0)``."""
    d = _check(separations, R, core_radius)
    _, u_xx = _bump_fields(bump, R, n)
    sites = np.stack([d / 2, np.zeros_like(d)], axis=1)
    return _pair_force(d, b, E, R, core_radius) - 2 * E * b * core_average(u_xx, sites,
                                                                            core_radius)


@dataclasses.dataclass(frozen=True)
class CriticalBump:
    """The critical bump of :func:`critical_aspect_ratio`: ``alpha`` (= h/s), the separation
    ``separation`` where the pair's force first vanishes (a double zero: the barrier and the
    bound state are born there), and ``attraction`` ``F_0`` there (the flat sheet's force,
    which the bump's ``alpha^2 F_1`` balances)."""

    alpha: float
    separation: float
    attraction: float


def critical_aspect_ratio(b: float, width: float, E: float = 1.0, R: float = 1.0,
                          core_radius: float = 0.0, n: int = 4001,
                          grid: int = 200) -> CriticalBump:
    """The smallest aspect ratio ``alpha = h / s`` of the centred Gaussian bump of width s at
    which the dipole's force ``F = F_0 + alpha^2 F_1`` becomes positive (pushed apart) at some
    separation: ``alpha_c^2 = min_d -F_0 / F_1`` over the d where ``F_1 > 0`` (a grid of
    ``grid`` separations in (0, 2R), refined by a bounded scalar minimisation). Between the
    barrier and the bound state that are born there the pair is unbound from its
    annihilation.

    Raises:
        ValueError: bad numbers, or no separation where the bump pushes the pair apart.
    """
    if not (math.isfinite(width) and width > 0 and math.isfinite(E) and E > 0):
        raise ValueError(f"width = {width!r} and E = {E!r} must be finite and > 0")
    flat, unit = GaussianBump(0.0, width), GaussianBump(width, width)  # alpha = 0 and 1

    def parts(d):
        f0 = dipole_force(d, b, E, flat, R, core_radius, n)
        return f0, dipole_force(d, b, E, unit, R, core_radius, n) - f0

    ds = np.linspace(2 * R / grid, 2 * R * (1 - 1 / grid), grid - 1)
    f0, f1 = parts(ds)
    ok = (f1 > 0) & (f0 < 0)
    if not np.any(ok):
        raise ValueError(f"no separation in (0, {2 * R!r}) where a bump of width {width!r} "
                         f"pushes the dipole (b = {b!r}) apart against its attraction")
    ratio = np.where(ok, -f0 / np.where(ok, f1, 1.0), np.inf)
    i = int(np.argmin(ratio))
    lo, hi = ds[max(i - 1, 0)], ds[min(i + 1, len(ds) - 1)]

    def objective(d):
        a, c = parts(d)
        return float(-a[0] / c[0])

    best = optimize.minimize_scalar(objective, bounds=(lo, hi), method="bounded",
                                    options={"xatol": 1e-10 * R})
    d_star = float(best.x)
    return CriticalBump(math.sqrt(best.fun), d_star, float(parts(d_star)[0][0]))
