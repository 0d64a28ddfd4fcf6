"""The geometric potential of a defect on a sheet held to a curved substrate (issue 24.3;
docs/derivations/geometric_potential.md).

A sheet pinned to a substrate ``f`` (a foundation ``k/2 (w - f)^2`` with large k, so w -> f)
has the first FvK equation (docs/theory.md, "Signs and conventions") with ``w = f``:

    (1/E) Lap^2 Phi = -(Theta + K_f),   K_f = det Hess f = [f, f] / 2,

``Phi = d_n Phi = 0`` on a free edge, so ``Phi = -E int G(x, y) S(y) dy`` with
``S = Theta + K_f`` and G the clamped biharmonic Green's function, Boggio's for a disc. The
energy at the equilibrium is ``Pi* = 1/2 a_b(f) + (E/2) <S, G S>`` (the bending energy of f does
not depend on the defect). For a wedge disclination ``Theta = Om delta_x0`` it is, as a function
of the site,

    V(x0) = (E Om^2 / 2) H(x0, x0) + E Om u(x0),     u = int G(., y) K_f(y) dy,

H the regular part of G (``H(x0, x0) = (R^2/16 pi)(1 - |x0|^2/R^2)^2``), u the clamped solution
of ``Lap^2 u = K_f``. The package's ``angle`` is Om: ``angle < 0`` forms a cone and is drawn
to ``u``'s maximum (positive K_f), ``angle > 0`` (a saddle) pushed away. An edge dislocation
(energy term ``-2 p . grad Phi(x0)``, ``p = e3 x beta``) is a disclination dipole: its
interaction is ``2 E p . grad u(x0)``.

This module is numpy/scipy only: the references the finite-element energies and forces are
compared with (1D quadrature for an axisymmetric substrate on a centred disc, 2D quadrature of
Boggio's G otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy import integrate

__all__ = [
    "GaussianBump",
    "axisymmetric_clamped_solution",
    "boggio_green",
    "boggio_regular",
    "core_average",
    "disclination_potential",
    "dislocation_potential",
    "green_integral",
]


def _ab(x, y, R):
    X, Y = np.asarray(x, dtype=float) / R, np.asarray(y, dtype=float) / R
    A = np.sum((X - Y) ** 2, axis=0)
    B = 1.0 - 2.0 * np.sum(X * Y, axis=0) + np.sum(X**2, axis=0) * np.sum(Y**2, axis=0)
    return X, Y, A, B


def boggio_green(x, y, R: float = 1.0):
    """Boggio's clamped Green's function of the disc of radius R centred at 0:
    ``Lap^2_x G = delta(x - y)``, ``G = d_n G = 0`` on ``|x| = R``
    (docs/derivations/closed_forms.md, section 1). x, y: arrays of shape (2, ...)."""
    X, Y, A, B = _ab(x, y, R)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_term = np.where(A > 0, 0.5 * A * np.log(np.where(A > 0, A, 1.0) / B), 0.0)
    poly = 0.5 * (1.0 - np.sum(X**2, axis=0)) * (1.0 - np.sum(Y**2, axis=0))
    return R**2 / (8.0 * math.pi) * (log_term + poly)


def boggio_regular(x, y, R: float = 1.0):
    """The regular part ``H = G - |x - y|^2 ln|x - y| / (8 pi)`` of :func:`boggio_green`
    (smooth in the disc); ``H(x, x) = (R^2 / 16 pi)(1 - |x|^2/R^2)^2``."""
    X, Y, A, B = _ab(x, y, R)
    poly = 0.5 * (1.0 - np.sum(X**2, axis=0)) * (1.0 - np.sum(Y**2, axis=0))
    return R**2 / (8.0 * math.pi) * (-0.5 * A * np.log(B) + poly)


class GaussianBump:
    """The substrate ``f = h exp(-|x - c|^2 / (2 s^2))`` and its Gaussian curvature
    ``K_f = det Hess f = (h^2 / s^4)(1 - r^2/s^2) exp(-r^2/s^2)``, r = |x - c|."""

    def __init__(self, height: float, width: float, centre=(0.0, 0.0)):
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"bump width s = {width!r} is not allowed; it must be > 0")
        self.h, self.s = float(height), float(width)
        self.centre = np.asarray(centre, dtype=float)

    def expression(self) -> str:
        """The shape as a foundation expression string of x, y."""
        cx, cy = (float(c) for c in self.centre)
        return (f"{self.h!r} * exp(-((x - {cx!r})**2 + (y - {cy!r})**2) / "
                f"(2 * {self.s!r}**2))")

    def curvature_radial(self, r):
        """K_f as a function of the distance r to the centre."""
        r = np.asarray(r, dtype=float)
        return self.h**2 / self.s**4 * (1.0 - r**2 / self.s**2) * np.exp(-r**2 / self.s**2)

    def curvature(self, x):
        """K_f at points x of shape (2, ...)."""
        d = np.asarray(x, dtype=float) - self.centre.reshape((2,) + (1,) * (np.ndim(x) - 1))
        return self.curvature_radial(np.sqrt(np.sum(d**2, axis=0)))


def axisymmetric_clamped_solution(source: Callable, R: float = 1.0, n: int = 4001):
    """The clamped solution u of ``Lap^2 u = source(r)`` in the disc ``r < R``
    (``u = u' = 0`` at R), by 1D quadrature: ``v = Lap u`` has ``r v' = int_0^r s rho``,
    ``r u' = int_0^r v rho`` and ``u'(R) = 0`` fixes ``v(0)``.

    Returns:
        ``(r, u, du, lap_u)`` on ``n`` points of [0, R]: u, u' and ``Lap u`` (cubic-spline
        accurate: relative errors ~ (R/n)^4 for a smooth source).
    """
    r = np.linspace(0.0, R, n)
    m = integrate.cumulative_simpson(source(r) * r, x=r, initial=0.0)  # r v'
    with np.errstate(divide="ignore", invalid="ignore"):
        dv = np.where(r > 0, m / np.where(r > 0, r, 1.0), 0.0)
    v0 = integrate.cumulative_simpson(dv, x=r, initial=0.0)  # v - v(0)
    # u'(R) = 0: int_0^R v rho = 0 -> v(0) = -2/R^2 int_0^R v0 rho
    v = v0 - 2.0 / R**2 * integrate.simpson(v0 * r, x=r)
    mu = integrate.cumulative_simpson(v * r, x=r, initial=0.0)  # r u'
    with np.errstate(divide="ignore", invalid="ignore"):
        du = np.where(r > 0, mu / np.where(r > 0, r, 1.0), 0.0)
    u = integrate.cumulative_simpson(du, x=r, initial=0.0)
    return r, u - u[-1], du, v


def green_integral(site, density: Callable, R: float = 1.0, n_r: int = 160,
                   n_theta: int = 192) -> float:
    """``int G(site, y) density(y) dy`` over the disc by 2D quadrature (Gauss-Legendre in
    the radius about the site, trapezoidal in the angle; G is C1 at the site, so polar
    coordinates about it make the integrand smooth): ``density`` takes points (2, ...)."""
    x0 = np.asarray(site, dtype=float)
    theta = np.linspace(0.0, 2 * math.pi, n_theta, endpoint=False)
    e = np.stack([np.cos(theta), np.sin(theta)])
    # distance from x0 to the circle |y| = R along e: rho_max(theta)
    b = x0 @ e
    rho_max = -b + np.sqrt(b**2 + R**2 - x0 @ x0)
    t, wt = np.polynomial.legendre.leggauss(n_r)
    t, wt = 0.5 * (t + 1.0), 0.5 * wt
    rho = t[:, None] * rho_max[None, :]  # (n_r, n_theta)
    y = x0[:, None, None] + rho[None] * e[:, None, :]
    vals = boggio_green(x0[:, None, None], y, R) * density(y) * rho * rho_max[None, :]
    return float(np.sum(wt[:, None] * vals) * (2 * math.pi / n_theta))


def _radial(bump: GaussianBump, R: float, n: int):
    if np.any(bump.centre != 0.0):
        raise ValueError(f"the 1D reference needs a bump centred on the disc, not at "
                         f"{tuple(bump.centre)}; use green_integral for an off-centre one")
    return axisymmetric_clamped_solution(bump.curvature_radial, R, n)


def core_average(values: Callable, sites, core_radius: float, n_r: int = 24,
                 n_theta: int = 48) -> np.ndarray:
    """``int g_rc(y - x0) values(y) dy`` at each site (shape (N, 2)), g_rc the Gaussian core
    ``exp(-|y|^2 / r_c^2) / (pi r_c^2)`` of :func:`fvk_dolfinx.defects.core_kernel`, by
    Gauss-Legendre quadrature in the radius (out to 4 r_c: the charge beyond is exp(-16)) and
    the trapezoidal rule in the angle; ``values`` takes points (2, ...). ``r_c = 0``: the
    values at the sites."""
    sites = np.atleast_2d(np.asarray(sites, dtype=float))
    if core_radius == 0:
        return values(sites.T)
    t, wt = np.polynomial.legendre.leggauss(n_r)
    rho = 2.0 * core_radius * (t + 1.0)  # [0, 4 r_c]
    wt = 2.0 * core_radius * wt * rho * np.exp(-rho**2 / core_radius**2) / (
        math.pi * core_radius**2)
    theta = np.linspace(0.0, 2 * math.pi, n_theta, endpoint=False)
    e = np.stack([np.cos(theta), np.sin(theta)])
    y = sites.T[:, :, None, None] + rho[None, None, :, None] * e[:, None, None, :]
    return np.einsum("nrt,r->n", values(y), wt) * (2 * math.pi / n_theta)


def _radial_values(r, values, R):
    """A radial profile as a function of points (2, ...), continued by 0 beyond R (the clamped
    u and u' vanish there)."""
    return lambda y: np.interp(np.sqrt(np.sum(y**2, axis=0)), r, values, right=0.0)


def disclination_potential(sites, angle: float, E: float, bump: GaussianBump, R: float = 1.0,
                           core_radius: float = 0.0, n: int = 4001) -> np.ndarray:
    """``V(x0) = (E Om^2/2) H(x0, x0) + E Om u(x0)`` at each site (shape (N, 2)), for a
    bump centred on the disc, up to the constant ``1/2 a_b(f) + (E/2)<K_f, G K_f>``.

    With a Gaussian core of radius r_c (``int |x|^2 g = r_c^2``) the interaction is
    ``E Om int g(x - x0) u`` (:func:`core_average`; ``= E Om (u + r_c^2/4 Lap u)(x0) +
    O(r_c^4)``) and the self part
    ``(E Om^2/2) int int g g G`` gains a constant (from G's free-space part) plus
    ``(E Om^2 r_c^2 / 16 pi)(-2 ln(1 - rho^2) - (1 - rho^2))``, ``rho = |x0|/R`` (from
    ``(r_c^2/4)(Lap_x + Lap_y) H`` at ``x = y = x0``; at the centre the sum is the package's
    :func:`~fvk_dolfinx.defects.cored_disclination_energy` to O(r_c^4)).
    """
    sites = np.atleast_2d(np.asarray(sites, dtype=float))
    r, u, _, _ = _radial(bump, R, n)
    rho = np.hypot(sites[:, 0], sites[:, 1])
    interaction = core_average(_radial_values(r, u, R), sites, core_radius)
    t = 1.0 - rho**2 / R**2
    self_part = R**2 / (16 * math.pi) * t**2
    core = core_radius**2 / (8 * math.pi) * (-2.0 * np.log(t) - t)
    return 0.5 * E * angle**2 * (self_part + core) + E * angle * interaction


def dislocation_potential(sites, burgers, E: float, bump: GaussianBump, R: float = 1.0,
                          core_radius: float = 0.0, n: int = 4001) -> np.ndarray:
    """The site-dependent energy of an edge dislocation (Burgers vector ``beta``, energy term
    ``-2 p . grad Phi(x0)``, ``p = e3 x beta``) on the centred bump: the image energy
    ``(E/2 pi)[|beta|^2 ln(1 - rho^2) + (p . x0)^2 / R^2]`` (docs/derivations/forces.md,
    section 5) plus the interaction ``2 E p . grad u(x0)``, up to a constant (the core).
    With a Gaussian core the interaction is averaged over it (:func:`core_average`); the
    core's O(r_c^2 |beta|^2) change of the image part is left out."""
    sites = np.atleast_2d(np.asarray(sites, dtype=float))
    beta = np.asarray(burgers, dtype=float)
    p = np.array([-beta[1], beta[0]])
    r, _, du, _ = _radial(bump, R, n)
    radial = _radial_values(r, du, R)

    def p_grad_u(y):  # p . grad u = u'(|y|) p . y / |y|
        dist = np.sqrt(np.sum(y**2, axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            cos = np.where(dist > 0, np.tensordot(p, y, axes=1) / np.where(dist > 0, dist, 1.0),
                           0.0)
        return radial(y) * cos

    interaction = 2.0 * E * core_average(p_grad_u, sites, core_radius)
    rho = np.hypot(sites[:, 0], sites[:, 1])
    image = E / (2 * math.pi) * (beta @ beta * np.log(1.0 - rho**2 / R**2)
                                 + (sites @ p) ** 2 / R**2)
    return image + interaction
