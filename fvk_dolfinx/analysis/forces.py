"""Configurational (Eshelby, Peach-Koehler) forces on point defects (issue 11).

The force on a defect at ``x_o`` is ``F = -dPi/dx_o`` at the equilibrium, flat or buckled.
Because Pi is stationary in (w, Phi), only its explicit dependence on ``x_o`` counts, and
Noether's identity for the density L of Pi (second-gradient in w and Phi) turns it into a flux
of the energy-momentum tensor (docs/derivations/forces.md)

    Sigma_kj = L delta_kj - P_j u_,k - Q_ij u_,ik + Q_ij,i u_,k      (summed over u = w, Phi)

    L = 1/2 M(w):Hess w - 1/2 N(Phi):Hess Phi + 1/2 grad w . cof(Hess Phi) grad w
    P^w = cof(Hess Phi) grad w,  Q^w = M(w),  P^Phi = 0,  Q^Phi = -N(Phi) + 1/2 cof(grad w grad w)

with ``div Sigma = 0`` wherever there is no source. Here L is Pi's own density, with the minus
sign of the complementary stretching energy: that is what makes the flux ``-dPi/dx_o`` (and
``Pi`` at an equilibrium is the physical energy bending + stretching). The flux through a
circle about the defect is turned into a domain integral over an annulus ``r1 < r < r2`` with a
smooth radial cut-off ``q`` (1 inside r1, 0 outside r2); integrating the third-derivative term
by parts once leaves only the second derivatives a C0 element has cellwise:

    F_k = -int [ L q_,k - (P.grad q) u_,k - 2 (Hess u Q grad q)_k - (Q:Hess q) u_,k ] dA.

The integrand vanishes where ``grad q = 0``: the defect's own core, where the fields are
singular and the discretisation is worst, never enters. Its self-field is symmetric about the
core and carries no net flux; what the annulus measures is the field of everything else (other
defects, the images of the free edges, buckling), as the continuum identity says it must. The
annulus must hold no other source (checked for point defects and the boundary).

:mod:`fvk_dolfinx.analysis.relaxation` moves the defects along these forces.
"""

from __future__ import annotations

import math
import warnings
import weakref
from collections.abc import Sequence
from typing import Any

import dolfinx
import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import energy
from fvk_dolfinx.defects import EdgeDislocation, ReferenceShape, WedgeDisclination
from fvk_dolfinx.utils import boundary_segments, global_max, global_sum, point_segment_distances

__all__ = [
    "POINT_DEFECTS",
    "annulus_force",
    "default_radii",
    "defect_forces",
    "distance_to_boundary",
    "energy_momentum_integrand",
    "point_defects",
]

POINT_DEFECTS = (WedgeDisclination, EdgeDislocation)
# Default annulus: r2 is this fraction of the free distance around the site (to the boundary
# or half-way to the nearest other defect), r1 = R1_FRACTION * r2.
R2_FRACTION = 0.8
R1_FRACTION = 0.4
# Quadrature degree 2k + 8 of the force integrals: the cut-off is not a polynomial (measured,
# P3, septic cut-off: degrees 8 and 14 give errors 6e-6 and 8e-6 of the force).
QUADRATURE_EXTRA = 8
# A Gaussian core (defects.core_kernel, radius r_c) must lie inside r1: beyond 4 r_c it holds
# exp(-16) = 1e-7 of its charge.
CORE_EXCLUSION = 4.0
# Cells across the annulus width below which a warning is given: with 1.4 the force between two
# dislocations was 4% off, with 5 or more 0.3% (P2, measured; tests/test_forces.py).
MIN_CELLS_ACROSS = 4.0


# --- the tensor -----------------------------------------------------------------------------


def energy_momentum_integrand(w, phi, D, E, nu, grad_q, hess_q):
    """The vector ``Sigma_kj q_,j`` (third derivatives integrated by parts), as UFL.

    Args:
        w, phi: deflection and Airy function (UFL, cellwise twice differentiable).
        D, E, nu: bending modulus, 2D Young's modulus, Poisson ratio.
        grad_q, hess_q: gradient and Hessian of the cut-off q (UFL).

    Returns:
        The 2-vector ``L grad q - sum_u [(P.grad q) grad u + 2 Hess u Q grad q
        + (Q:Hess q) grad u]``; ``F = -int`` of it.
    """
    Hw, Hphi = energy.hessian(w), energy.hessian(phi)
    gw, gphi = ufl.grad(w), ufl.grad(phi)
    M = energy.bending_moments(w, D, nu)
    N = energy.membrane_compliance(phi, E, nu)
    sigma = energy.airy_stress(phi)
    # Pi's density (docs/theory.md, "The functional", without the facet terms of the
    # discretisation, which vanish for the continuum fields)
    L = 0.5 * ufl.inner(M, Hw) - 0.5 * ufl.inner(N, Hphi) + 0.5 * ufl.dot(gw, ufl.dot(sigma, gw))
    # conjugates dL/d(grad u) and dL/d(Hess u); d(a.cof(H)a)/dH = cof(a a) = |a|^2 I - a a
    P_w = ufl.dot(sigma, gw)
    Q_w = M
    Q_phi = -N + 0.5 * (ufl.dot(gw, gw) * ufl.Identity(2) - ufl.outer(gw, gw))
    out = L * grad_q - ufl.dot(P_w, grad_q) * gw
    for g, H, Q in ((gw, Hw, Q_w), (gphi, Hphi, Q_phi)):
        out = out - 2.0 * ufl.dot(H, ufl.dot(Q, grad_q)) - ufl.inner(Q, hess_q) * g
    return out


def _cutoff(x, centre, r1, r2):
    """Gradient and Hessian of the radial cut-off ``q = 1 - S((r - r1)/(r2 - r1))``.

    S is the C3 septic smoothstep ``35 s^4 - 84 s^5 + 70 s^6 - 20 s^7``: Hess q is C1, so that
    the cells cut by r = r1, r2 are integrated accurately (the C2 quintic left quadrature
    errors of 1e-4 of the force with P3; measured, docs/derivations/forces.md).
    """
    d = x - centre
    s = (ufl.sqrt(ufl.dot(d, d)) - r1) / (r2 - r1)
    smooth = 1.0 - (35.0 * s**4 - 84.0 * s**5 + 70.0 * s**6 - 20.0 * s**7)
    q = ufl.conditional(ufl.lt(s, 0.0), 1.0, ufl.conditional(ufl.gt(s, 1.0), 0.0, smooth))
    grad_q = ufl.grad(q)  # UFL differentiates the branches of the conditionals
    return grad_q, ufl.grad(grad_q)


class _ForceForms:
    """Compiled force forms of one plate, with the site and radii as Constants."""

    def __init__(self, plate):
        msh = plate.mesh
        self.u = fem.Function(plate.W)
        self.site = fem.Constant(msh, np.zeros(2))
        self.r1 = fem.Constant(msh, 0.1)
        self.r2 = fem.Constant(msh, 0.2)
        x = ufl.SpatialCoordinate(msh)
        grad_q, hess_q = _cutoff(x, self.site, self.r1, self.r2)
        w, phi = ufl.split(self.u)
        vec = energy_momentum_integrand(w, phi, plate.D, plate.E, plate.nu, grad_q, hess_q)
        qdeg = QUADRATURE_EXTRA + 2 * plate.degree
        dx = ufl.Measure("dx", msh, metadata={"quadrature_degree": qdeg})
        self.forms = [fem.form(-vec[k] * dx) for k in range(2)]
        self.comm = plate.comm


_FORMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _forms(plate) -> _ForceForms:
    if plate not in _FORMS:
        _FORMS[plate] = _ForceForms(plate)
    return _FORMS[plate]


def _check_plate(plate) -> None:
    if plate.psi is not None or any(isinstance(d, ReferenceShape) for d in plate.defects):
        raise NotImplementedError(
            "defect forces: plates with a screw dislocation, twist disclination (psi) or a "
            "reference shape w0 are not supported; their coupling terms are not in the "
            "energy-momentum tensor of forces.py")


def annulus_force(state, site, r1: float, r2: float) -> np.ndarray:
    """``F = -dPi/dx_o`` of whatever source lies inside ``r < r1`` about ``site`` (collective).

    Args:
        state: an :class:`~fvk_dolfinx.state.FvKState` (an equilibrium).
        site: ``(x, y)``.
        r1, r2: the annulus, ``0 < r1 < r2``; it must lie in the plate and hold no source.

    Returns:
        ``(F_x, F_y)``, the same on every rank.
    """
    plate = state.plate
    _check_plate(plate)
    if not (0 < r1 < r2 and math.isfinite(r2)):
        raise ValueError(f"annulus radii r1 = {r1!r}, r2 = {r2!r} are not allowed; "
                         "0 < r1 < r2 is required")
    ff = _forms(plate)
    ff.u.x.array[:] = state.u.x.array
    ff.site.value[:] = np.asarray(site, dtype=float).ravel()[:2]
    ff.r1.value, ff.r2.value = r1, r2
    return np.array([global_sum(ff.comm, fem.assemble_scalar(f)) for f in ff.forms])


# --- sites, distances, defaults -----------------------------------------------------------


_SEGMENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def distance_to_boundary(plate, point) -> float:
    """Distance from a point to the plate's boundary (the mesh's boundary facets; collective
    at the first call for a mesh, which gathers them)."""
    if plate.mesh not in _SEGMENTS:
        _SEGMENTS[plate.mesh] = boundary_segments(plate.mesh)[0]
    p = np.asarray(point, dtype=float).ravel()[:2]
    return float(np.min(point_segment_distances(p, _SEGMENTS[plate.mesh])))


def point_defects(plate) -> list[tuple[int, Any, np.ndarray]]:
    """(index in plate.defects, defect, site (x, y)) of every point defect of the plate."""
    return [(i, d, plate.site(d.site)[:2]) for i, d in enumerate(plate.defects)
            if isinstance(d, POINT_DEFECTS)]


def _core(defect) -> float:
    return float(getattr(defect, "core_radius", None) or 0.0)


def default_radii(plate, site, others: Sequence, core: float = 0.0) -> tuple[float, float]:
    """The annulus about ``site``: r2 = 0.8 x the free distance, r1 = max(0.4 r2, 4 r_c).

    The free distance is the smaller of the distance to the boundary and half the distance to
    the nearest of ``others`` (pairs (site, core radius) of the other sources).
    """
    free = distance_to_boundary(plate, site)
    for o, rc in others:
        dist = float(np.linalg.norm(np.asarray(o)[:2] - np.asarray(site)[:2]))
        free = min(free, 0.5 * dist, dist - CORE_EXCLUSION * rc)
    r2 = R2_FRACTION * free
    return max(R1_FRACTION * r2, CORE_EXCLUSION * core), r2


def _check_annulus(plate, site, r1, r2, others, core=0.0) -> None:
    where = tuple(float(c) for c in np.round(site, 6))
    if not (0 < r1 < r2 and math.isfinite(r2)):
        raise ValueError(f"annulus about {where}: r1 = {r1!r}, r2 = {r2!r} are not allowed; "
                         "0 < r1 < r2 is required (is the defect too close to the boundary or "
                         "to another defect for its core?)")
    if r1 < CORE_EXCLUSION * core:
        raise ValueError(f"annulus about {where}: r1 = {r1:g} cuts the core (core_radius "
                         f"{core:g}); r1 >= {CORE_EXCLUSION:g} core_radius is required")
    gap = distance_to_boundary(plate, site)
    if r2 >= gap:
        raise ValueError(f"annulus r2 = {r2:g} about {where} reaches the boundary "
                         f"(distance {gap:g}); choose r2 < {gap:g}")
    for o, rc in others:
        dist = float(np.linalg.norm(np.asarray(o)[:2] - np.asarray(site)[:2]))
        if r2 >= dist - CORE_EXCLUSION * rc:
            raise ValueError(f"annulus r2 = {r2:g} about {where} holds another defect at "
                             f"{tuple(float(c) for c in np.round(o[:2], 6))} (distance {dist:g}"
                             f", core {rc:g}); the annulus must hold no other source")


def _largest_cell(plate, site, r2) -> float:
    """Largest diameter of the cells whose midpoints lie within r2 of the site (collective)."""
    msh = plate.mesh
    tdim = msh.topology.dim
    cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    diam = msh.h(tdim, cells)
    mid = dolfinx.mesh.compute_midpoints(msh, tdim, cells)[:, :2]
    near = np.linalg.norm(mid - np.asarray(site)[:2], axis=1) < r2
    return global_max(plate.comm, float(diam[near].max()) if near.any() else 0.0)


# --- the user's entry point -------------------------------------------------------------------


def defect_forces(state, radii: dict | tuple[float, float] | None = None,
                  sites: Sequence | None = None) -> list[dict]:
    """The configurational force ``F = -dPi/dx_o`` on every point defect (collective).

    Args:
        state: an equilibrium :class:`~fvk_dolfinx.state.FvKState`, flat or buckled.
        radii: the annulus ``(r1, r2)`` for every defect, or a dict index -> (r1, r2); default
            :func:`default_radii` (0.8 x the free distance around the defect, r1 = 0.4 r2).
        sites: instead of the plate's point defects (WedgeDisclination, EdgeDislocation),
            the centres ``(x, y)`` of any sources to measure (a smooth core, a density): the
            force on what lies inside r1 of each.

    Returns:
        One dict per defect: ``index`` (in plate.defects, or in ``sites``), ``kind``,
        ``site``, ``force`` ``[F_x, F_y]``, ``radii`` ``[r1, r2]``, and for an edge
        dislocation ``glide`` (the component along its Burgers vector) and ``climb`` (along
        ``e3 x m``).
    """
    plate = state.plate
    _check_plate(plate)
    if sites is None:
        entries = point_defects(plate)
    else:
        entries = [(i, None, np.asarray(s, dtype=float).ravel()[:2]) for i, s in enumerate(sites)]
    all_sites = [(s, _core(d)) for _, d, s in entries]
    out = []
    for k, (index, defect, site) in enumerate(entries):
        others = all_sites[:k] + all_sites[k + 1:]
        if isinstance(radii, dict) and index in radii:
            r1, r2 = radii[index]
        elif radii is not None and not isinstance(radii, dict):
            r1, r2 = radii
        else:
            r1, r2 = default_radii(plate, site, others, _core(defect))
        _check_annulus(plate, site, r1, r2, others, _core(defect))
        F = annulus_force(state, site, r1, r2)
        cells = (r2 - r1) / _largest_cell(plate, site, r2)
        if cells < MIN_CELLS_ACROSS:
            warnings.warn(f"defect force at {tuple(float(c) for c in site)}: the annulus "
                          f"({r1:.3g}, {r2:.3g}) is only {cells:.1f} cells wide; refine the mesh "
                          f"there (>= {MIN_CELLS_ACROSS:g} cells) for an accurate force",
                          stacklevel=2)
        item = {"index": index, "kind": type(defect).__name__ if defect is not None else "site",
                "site": [float(site[0]), float(site[1])], "force": [float(F[0]), float(F[1])],
                "radii": [float(r1), float(r2)], "cells_across": float(cells)}
        if isinstance(defect, EdgeDislocation):
            m = np.asarray(defect.burgers) / max(np.linalg.norm(defect.burgers), 1e-300)
            item["glide"] = float(F @ m)
            item["climb"] = float(F @ np.array([-m[1], m[0]]))
        out.append(item)
    return out
