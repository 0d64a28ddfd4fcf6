"""Configurational (Eshelby, Peach-Koehler) forces on point defects (issues 11, 24, 25).

The force on a defect at ``x_o`` is ``F = -dPi/dx_o`` at the equilibrium, flat or buckled.
Because Pi is stationary in (w, Phi), only its explicit dependence on ``x_o`` counts, and
Noether's identity for the density L of Pi (second-gradient in w and Phi) turns it into a flux
of the energy-momentum tensor plus the terms of the sources fixed in space
(docs/derivations/forces.md)

    Sigma_kj = L delta_kj - P_j u_,k - Q_ij u_,ik + Q_ij,i u_,k      (summed over the fields)

    L = 1/2 M(v):Hess v - 1/2 N(Phi):Hess Phi + 1/2 grad w . sigma grad w
        - 1/2 grad w0 . sigma grad w0 - 1/2 grad psi . sigma grad psi,     v = w - w0,

with the reference shape w0 and the screw/twist field psi as fields of their own. The flux
through a circle about the defect is turned into a domain integral with a smooth radial cut-off
``q`` (1 inside r1, 0 outside r2); integrating the third-derivative term by parts once leaves
only the second derivatives a C0 element has cellwise:

    F_k = -int [ L q_,k - (P.grad q) u_,k - 2 (Hess u Q grad q)_k - (Q:Hess q) u_,k ] dA
          + int q [ s_Phi Phi_,k + s_w v_,k + w0_,k sigma:Hess v - psi_,k sigma:Hess psi ] dA.

The second line is what the sources fixed in space add (growth, densities, w0, psi: moving the
defect does not move them; a Winkler foundation adds ``k/2 (w - f)^2`` to L and
``q k (w - f) f_,k`` for its fixed substrate f, section 13): ``s_Phi``, ``s_w`` are the
densities of the linear source terms ``s_Phi Phi + s_w w`` of Pi. The first line's integrand
vanishes where ``grad q = 0``: the defect's own core never enters it. Both lines carry the
discretisation error of the fields; the part of the fixed sources' own field (the background)
is removed by subtracting the same integral for the background state (the fixed sources
alone), whose force is zero in the continuum. :mod:`fvk_dolfinx.analysis.annulus` chooses
the annulus; :mod:`fvk_dolfinx.analysis.relaxation` moves the defects along these forces.
"""

from __future__ import annotations

import math
import warnings
import weakref
from collections.abc import Sequence

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import defects as sources
from fvk_dolfinx import energy
from fvk_dolfinx.analysis.annulus import (
    CORE_EXCLUSION,
    MIN_CELLS_ACROSS,
    POINT_DEFECTS,
    Annulus,
    ForceLimitError,
    check_annulus,
    choose_annulus,
    default_radii,
    distance_to_boundary,
    local_cell_size,
    point_defects,
)
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.state import FvKState
from fvk_dolfinx.utils import global_sum

__all__ = [
    "CORE_EXCLUSION",
    "LINEAR_SOURCES",
    "POINT_DEFECTS",
    "ForceLimitError",
    "annulus_force",
    "background_state",
    "batch_forces",
    "default_radii",
    "defect_forces",
    "distance_to_boundary",
    "energy_momentum_integrand",
    "fixed_field_integrand",
    "foundation_integrand",
    "point_defects",
]

# Sources whose energy is linear in (w, Phi), ``int s_w w + s_Phi Phi`` over the plate or a
# region, fixed in space: their term in the force is ``int q (s_Phi Phi_,k + s_w v_,k)``.
LINEAR_SOURCES = (sources.StretchingGrowth, sources.BendingGrowth, sources.DisclinationDensity,
                  sources.PlasticDensities, sources.TwistDisclination)
# Sources that enter the tensor as fields (w0 through ReferenceShape; psi through the screw
# dislocation's and twist disclination's Poisson problem), fixed in space as well; fold lines
# are sources on a curve, which the disc r < r2 must not reach (annulus.obstacles).
FIXED_SOURCES = LINEAR_SOURCES + (sources.ReferenceShape, sources.ScrewDislocation,
                                  sources.FoldLine)
KNOWN_SOURCES = POINT_DEFECTS + FIXED_SOURCES
# Quadrature degree 2k + 8 of the force integrals: the cut-off is not a polynomial (measured,
# P3, septic cut-off: degrees 8 and 14 give errors 6e-6 and 8e-6 of the force).
QUADRATURE_EXTRA = 8
# A field source inside r1 of a ``sites=`` point may move with it only if it does not reach
# the annulus: at most this fraction of its squared density (over the disc r < r2) lies there.
SITE_SOURCE_TOL = 1e-8


# --- the tensor -----------------------------------------------------------------------------


def _cof_outer(a):
    """``cof(a a) = |a|^2 I - a a`` = d(a . cof(H) a)/dH for 2x2 H."""
    return ufl.dot(a, a) * ufl.Identity(2) - ufl.outer(a, a)


def energy_momentum_integrand(w, phi, D, E, nu, grad_q, hess_q, w0=None, psi=None):
    """The vector ``Sigma_kj q_,j`` (third derivatives integrated by parts), as UFL.

    Args:
        w, phi: deflection and Airy function (UFL, cellwise twice differentiable).
        D, E, nu: bending modulus, 2D Young's modulus, Poisson ratio.
        grad_q, hess_q: gradient and Hessian of the cut-off q (UFL).
        w0: the reference shape of a shallow shell (scaled by the strength), or None.
        psi: the field of screw dislocations and twist disclinations (scaled), or None.

    Returns:
        The 2-vector ``L grad q - sum_u [(P.grad q) grad u + 2 Hess u Q grad q
        + (Q:Hess q) grad u]`` over u = w, Phi, w0, psi; ``F = -int`` of it plus
        :func:`fixed_field_integrand` and the linear sources' terms.
    """
    v = w if w0 is None else w - w0
    Hv, Hphi = energy.hessian(v), energy.hessian(phi)
    gw = ufl.grad(w)
    M = energy.bending_moments(v, D, nu)
    N = energy.membrane_compliance(phi, E, nu)
    sigma = energy.airy_stress(phi)
    fixed = [ufl.grad(f) for f in (w0, psi) if f is not None]
    # Pi's density (docs/theory.md, "The functional", without the facet terms of the
    # discretisation, which vanish for the continuum fields, and without the linear sources)
    L = 0.5 * ufl.inner(M, Hv) - 0.5 * ufl.inner(N, Hphi) + 0.5 * ufl.dot(gw, ufl.dot(sigma, gw))
    Q_phi = -N + 0.5 * _cof_outer(gw)
    out = -ufl.dot(ufl.dot(sigma, gw), grad_q) * gw
    for g in fixed:  # -1/2 grad f . sigma grad f: P^f = -sigma grad f, Q^f = 0
        L = L - 0.5 * ufl.dot(g, ufl.dot(sigma, g))
        Q_phi = Q_phi - 0.5 * _cof_outer(g)
        out = out + ufl.dot(ufl.dot(sigma, g), grad_q) * g
    out = out + L * grad_q
    # Q^w = M(v) and Q^w0 = -M(v) combine into v's terms
    for g, H, Q in ((ufl.grad(v), Hv, M), (ufl.grad(phi), Hphi, Q_phi)):
        out = out - 2.0 * ufl.dot(H, ufl.dot(Q, grad_q)) - ufl.inner(Q, hess_q) * g
    return out


def fixed_field_integrand(w, phi, q, w0=None, psi=None):
    """``q (w0_,k sigma:Hess(w - w0) - psi_,k sigma:Hess psi)``: the explicit position
    dependence through the fixed fields w0 and psi (their Euler-Lagrange expressions, the
    w-equation used for w0's; docs/derivations/forces.md, section 9); zero without them."""
    sigma = energy.airy_stress(phi)
    out = ufl.as_vector([0.0, 0.0])
    if w0 is not None:
        out = out + q * ufl.inner(sigma, energy.hessian(w - w0)) * ufl.grad(w0)
    if psi is not None:
        out = out - q * ufl.inner(sigma, energy.hessian(psi)) * ufl.grad(psi)
    return out


def foundation_integrand(w, shape, stiffness, q, grad_q):
    """The Winkler foundation's term of the force density (docs/derivations/forces.md,
    section 13): its density ``k/2 (w - f)^2`` enters L (no gradient, so only ``L delta_kj``
    in the tensor), and the substrate f is fixed in space, an explicit position dependence
    ``d_k L = -k (w - f) f_,k``: ``-k/2 (w - f)^2 q_,k + q k (w - f) f_,k`` (UFL vector)."""
    gap = w - shape
    return -0.5 * stiffness * gap**2 * grad_q + q * stiffness * gap * ufl.grad(shape)


def _foundation_forms(plate, q, grad_q, qdeg):
    """The foundation's force integrands (a list of two UFL forms, x and y), or None.
    Refused on an adhesion region: its edge would add a line term (the region is fixed too)."""
    fnd = plate.foundation
    if fnd is None:
        return None
    if fnd.region is not None:
        raise NotImplementedError(
            f"defect forces with a foundation on the region {fnd.region!r}: the region's edge "
            "adds a term forces.py does not compute; use a foundation over the whole plate "
            "(region=None)")
    dx = plate.dx().reconstruct(metadata={"quadrature_degree": qdeg})
    vec = foundation_integrand(plate.deflection, fnd.substrate(plate),
                               plate.constant(fnd.stiffness), q, grad_q)
    return [vec[k] * dx for k in range(2)]


def _cutoff(x, centre, r1, r2):
    """The radial cut-off ``q = 1 - S((r - r1)/(r2 - r1))``, its gradient and Hessian.

    S is the C3 septic smoothstep ``35 s^4 - 84 s^5 + 70 s^6 - 20 s^7``: Hess q is C1, so that
    the cells cut by r = r1, r2 are integrated accurately (the C2 quintic left quadrature
    errors of 1e-4 of the force with P3; measured, docs/derivations/forces.md).
    """
    d = x - centre
    s = (ufl.sqrt(ufl.dot(d, d)) - r1) / (r2 - r1)
    smooth = 1.0 - (35.0 * s**4 - 84.0 * s**5 + 70.0 * s**6 - 20.0 * s**7)
    q = ufl.conditional(ufl.lt(s, 0.0), 1.0, ufl.conditional(ufl.gt(s, 1.0), 0.0, smooth))
    grad_q = ufl.grad(q)  # UFL differentiates the branches of the conditionals
    return q, grad_q, ufl.grad(grad_q)


def _fixed_fields(plate):
    """(w0, psi) of the plate, scaled by its strength as in its Pi (None where absent)."""
    shapes = [s for d in plate.defects if (s := d.reference_shape(plate)) is not None]
    w0 = plate.strength * sum(shapes) if shapes else None
    psi = plate.strength * plate.psi if plate.psi is not None else None
    return w0, psi


def _linear_source_integrals(plate, fields, qdeg):
    """The linear sources' energy integrals with (w, Phi) replaced by ``fields`` (a 2-vector
    of UFL), at quadrature degree qdeg: ``int s_w fields[0] + s_Phi fields[1]``."""
    out = []
    for d in plate.defects:
        if isinstance(d, LINEAR_SOURCES) and (form := d.energy(plate)) is not None:
            for ig in form.integrals():
                integrand = ufl.replace(ig.integrand(), {plate.evaluation_point: fields})
                out.append(ig.reconstruct(integrand=integrand,
                                          metadata={"quadrature_degree": qdeg}))
    return out


class _ForceForms:
    """Compiled force forms of one plate (on its evaluation point), site and radii as
    Constants: ``forms`` the force on the point defects (sources fixed in space), ``flux``
    the flux alone (``sites=``: the sources inside r1 move with the site) and ``source_check``
    the linear sources' squared density on the annulus and on the disc."""

    def __init__(self, plate):
        msh = plate.mesh
        self.site = fem.Constant(msh, np.zeros(2))
        self.r1 = fem.Constant(msh, 0.1)
        self.r2 = fem.Constant(msh, 0.2)
        x = ufl.SpatialCoordinate(msh)
        q, grad_q, hess_q = _cutoff(x, self.site, self.r1, self.r2)
        w, phi = plate.deflection, plate.airy
        w0, psi = _fixed_fields(plate)
        self.fixed_fields = w0 is not None or psi is not None
        self.substrate = plate.foundation is not None and not plate.foundation.flat
        flux = -energy_momentum_integrand(w, phi, plate.D, plate.E, plate.nu, grad_q, hess_q,
                                          w0=w0, psi=psi)
        fixed = fixed_field_integrand(w, phi, q, w0=w0, psi=psi)
        qdeg = QUADRATURE_EXTRA + 2 * plate.degree
        # the plate's source measure (one subdomain_data per integral type) at degree qdeg
        dx = plate.dx().reconstruct(metadata={"quadrature_degree": qdeg})
        v = w if w0 is None else w - w0
        found = _foundation_forms(plate, q, grad_q, qdeg)
        self.forms, self.flux = [], []
        for k in range(2):
            moved = ufl.as_vector([q * ufl.grad(v)[k], q * ufl.grad(phi)[k]])
            lin = _linear_source_integrals(plate, moved, qdeg)
            own = (flux[k] + fixed[k]) * dx
            own_flux = flux[k] * dx
            if found is not None:  # f = 0: only the flux part -k/2 w^2 q_,k remains
                own, own_flux = own + found[k], own_flux + found[k]
            self.forms.append(fem.form(ufl.Form(list(own.integrals()) + lin)))
            self.flux.append(fem.form(own_flux))
        self.source_check = self._source_check(plate, x, qdeg)
        self.comm = plate.comm
        self.plate = weakref.proxy(plate)

    def _source_check(self, plate, x, qdeg):
        """Forms of ``int s^2`` over the annulus and over the disc r < r2 (each field's
        sources), or None without linear sources."""
        d = x - self.site
        r = ufl.sqrt(ufl.dot(d, d))
        ring = ufl.conditional(ufl.And(ufl.gt(r, self.r1), ufl.lt(r, self.r2)), 1.0, 0.0)
        disc = ufl.conditional(ufl.lt(r, self.r2), 1.0, 0.0)
        out = []
        for unit in (ufl.as_vector([1.0, 0.0]), ufl.as_vector([0.0, 1.0])):
            integrals = _linear_source_integrals(plate, unit, qdeg)
            if integrals:
                out.append([fem.form(ufl.Form([ig.reconstruct(integrand=ig.integrand()**2 * chi)
                                               for ig in integrals])) for chi in (ring, disc)])
        return out or None

    def load(self, state, site, r1, r2, lam=None) -> None:
        self.plate.set_state(state.u.x.petsc_vec, state.lam if lam is None else lam)
        self.site.value[:] = np.asarray(site, dtype=float).ravel()[:2]
        self.r1.value, self.r2.value = r1, r2

    def assemble(self, forms) -> np.ndarray:
        return np.array([global_sum(self.comm, fem.assemble_scalar(f)) for f in forms])


_FORMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class _BatchForms:
    """The force on many point defects in one assembly (issue 21): the cut-off of every
    defect's annulus, ``(q, q_,x, q_,y, q_,xx, q_,xy, q_,yy)``, is one field ``C`` in the
    quadrature space of the force integrals (its values are :func:`_cutoff` itself,
    evaluated at the quadrature points of the cells of each disc), the forms are tested with a
    DG0 vector function (the integral over each cell), and each cell belongs to the defect
    whose disc ``r < r2`` it meets: the discs of one batch share no cell, and the cells'
    integrals are summed by owner (numpy, one MPI reduction). The same integrands as
    :class:`_ForceForms`."""

    def __init__(self, plate):
        msh = plate.mesh
        qdeg = QUADRATURE_EXTRA + 2 * plate.degree
        cell = msh.basix_cell()
        self.cutoff = fem.Function(fem.functionspace(
            msh, basix.ufl.quadrature_element(cell, value_shape=(6,), degree=qdeg)))
        c = self.cutoff
        q, grad_q = c[0], ufl.as_vector([c[1], c[2]])
        hess_q = ufl.as_matrix([[c[3], c[4]], [c[4], c[5]]])
        V0 = fem.functionspace(msh, ("DG", 0, (2,)))
        v0 = ufl.TestFunction(V0)
        w, phi = plate.deflection, plate.airy
        w0, psi = _fixed_fields(plate)
        vec = (-energy_momentum_integrand(w, phi, plate.D, plate.E, plate.nu, grad_q, hess_q,
                                          w0=w0, psi=psi)
               + fixed_field_integrand(w, phi, q, w0=w0, psi=psi))
        dx = plate.dx().reconstruct(metadata={"quadrature_degree": qdeg})
        integrals = list((ufl.dot(vec, v0) * dx).integrals())
        v = w if w0 is None else w - w0
        found = _foundation_forms(plate, q, grad_q, qdeg)
        for k in range(2):
            moved = ufl.as_vector([q * ufl.grad(v)[k], q * ufl.grad(phi)[k]])
            extra = _linear_source_integrals(plate, moved, qdeg)
            extra += list(found[k].integrals()) if found is not None else []
            integrals += [ig.reconstruct(integrand=ig.integrand() * v0[k]) for ig in extra]
        self.form = fem.form(ufl.Form(integrals))
        tdim = msh.topology.dim
        imap = msh.topology.index_map(tdim)
        n_local = imap.size_local + imap.num_ghosts
        cells = np.arange(n_local, dtype=np.int32)
        points, _ = basix.make_quadrature(cell, qdeg)
        # one annulus's cut-off, its centre and radii Constants: one compiled expression
        self.centre = fem.Constant(msh, np.zeros(2))
        self.radii = fem.Constant(msh, np.array([0.5, 1.0]))
        q1, g1, h1 = _cutoff(ufl.SpatialCoordinate(msh), self.centre, self.radii[0],
                             self.radii[1])
        self.values = fem.Expression(
            ufl.as_vector([q1, g1[0], g1[1], h1[0, 0], h1[0, 1], h1[1, 1]]), points)
        xq = fem.Expression(ufl.SpatialCoordinate(msh), points).eval(msh, cells)
        self.xq = np.asarray(xq).reshape(n_local, len(points), -1)[:, :, :2]
        self.dofs = self.cutoff.function_space.dofmap.list.reshape(n_local, len(points))
        self.mid = dolfinx.mesh.compute_midpoints(msh, tdim, cells)[:, :2]
        self.diam = msh.h(tdim, cells)
        self.n_owned = imap.size_local
        self.cell_dof = V0.dofmap.list[:self.n_owned, 0]  # DG0: one (blocked) dof per cell
        self.comm = plate.comm
        self.plate = weakref.proxy(plate)

    def discs(self, annuli) -> tuple[list[np.ndarray], np.ndarray]:
        """The local cells with a quadrature point in each disc ``r < r2``, and the largest
        of their diameters (global, one reduction)."""
        out, reach = [], []
        for site, _, r2 in annuli:
            near = np.flatnonzero(np.hypot(*(self.mid - site).T) < r2 + self.diam)
            r = np.hypot(*(self.xq[near] - site).transpose(2, 0, 1))
            cells = near[(r < r2).any(axis=1)].astype(np.int32)
            out.append(cells)
            reach.append(float(self.diam[cells].max()) if len(cells) else 0.0)
        local = np.array(reach, dtype=float)
        h = np.empty_like(local)
        self.comm.Allreduce(local, h, op=MPI.MAX)
        return out, h

    def fill(self, annuli, cells) -> np.ndarray:
        """The cut-off field of these (disjoint) annuli; the owner of every local cell."""
        values = self.cutoff.x.array.reshape(-1, 6)
        values[:] = 0.0
        owner = np.full(len(self.mid), -1, dtype=np.int64)
        for j, ((site, r1, r2), own) in enumerate(zip(annuli, cells, strict=True)):
            if len(own):
                self.centre.value[:] = site
                self.radii.value[:] = (r1, r2)
                values[self.dofs[own]] = np.asarray(
                    self.values.eval(self.plate.mesh, own)).reshape(len(own), -1, 6)
            owner[own] = j
        return owner

    def assemble(self, state, lam) -> np.ndarray:
        """The cells' integrals (n_owned, 2) at the state."""
        self.plate.set_state(state.u.x.petsc_vec, lam)
        b = fem.assemble_vector(self.form)
        return b.array.reshape(-1, 2)[self.cell_dof]


def batches(sites, radii, reach) -> list[list[int]]:
    """Groups of annuli whose discs share no cell (greedy, the same on every rank): discs
    ``r < r2`` farther apart than the larger cells they meet."""
    out: list[list[int]] = []
    for i in range(len(sites)):
        for group in out:
            if all(np.hypot(*(sites[i] - sites[j])) > radii[i] + radii[j]
                   + max(reach[i], reach[j]) for j in group):
                group.append(i)
                break
        else:
            out.append([i])
    return out


def batch_forces(state, annuli, background=None) -> np.ndarray:
    """``F = -dPi/dx_o`` on the point defects inside each annulus ``(site, r1, r2)``, the
    fixed sources fixed (:func:`annulus_force` for each, in one assembly per batch of
    annuli that share no cell; collective). Returns (N, 2), the same on every rank."""
    plate = state.plate
    _check_plate(plate)
    annuli = [(np.asarray(o, dtype=float).ravel()[:2], float(r1), float(r2))
              for o, r1, r2 in annuli]
    for _, r1, r2 in annuli:
        if not (0 < r1 < r2 and math.isfinite(r2)):
            raise ValueError(f"annulus radii r1 = {r1!r}, r2 = {r2!r} are not allowed; "
                             "0 < r1 < r2 is required")
    if not annuli:
        return np.zeros((0, 2))
    if plate not in _BATCH:
        _BATCH[plate] = _BatchForms(plate)
    bf = _BATCH[plate]
    bg = _background(state, background)
    cells, reach = bf.discs(annuli)
    sites = np.array([a[0] for a in annuli]).reshape(-1, 2)
    out = np.zeros((len(annuli), 2))
    for group in batches(sites, [a[2] for a in annuli], reach):
        owner = bf.fill([annuli[i] for i in group], [cells[i] for i in group])
        per_cell = bf.assemble(state, state.lam)
        if bg is not None:
            per_cell = per_cell - bf.assemble(bg, state.lam)
        mine = owner[:bf.n_owned]
        keep = mine >= 0
        local = np.zeros((len(group), 2))  # (bincount of nothing is an int array)
        for k in range(2):
            local[:, k] = np.bincount(mine[keep], weights=per_cell[keep, k],
                                      minlength=len(group))
        total = np.empty_like(local)
        bf.comm.Allreduce(local, total, op=MPI.SUM)
        out[group] = total
    return out


_BATCH: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _forms(plate) -> _ForceForms:
    if plate not in _FORMS:
        _FORMS[plate] = _ForceForms(plate)
    return _FORMS[plate]


def _check_plate(plate) -> None:
    for d in plate.defects:
        if not isinstance(d, KNOWN_SOURCES):
            raise NotImplementedError(
                f"defect forces: the energy of {type(d).__name__} is not known to forces.py "
                "(its position dependence would be missing from the force); the supported "
                "sources are " + ", ".join(c.__name__ for c in KNOWN_SOURCES))


def annulus_force(state, site, r1: float, r2: float, background=None) -> np.ndarray:
    """``F = -dPi/dx_o`` of the point defects inside ``r < r1`` about ``site``, the plate's
    field sources (growth, densities, w0, psi) fixed in space (collective).

    Args:
        state: an :class:`~fvk_dolfinx.state.FvKState` (an equilibrium).
        site: ``(x, y)``.
        r1, r2: the annulus, ``0 < r1 < r2``; it must lie in the plate and hold no point
            defect, and the disc ``r < r2`` no pin or fold line.
        background: False (nothing subtracted), None (the plate's :func:`background_state`,
            computed once per plate and strength), or a state of the background to subtract.

    Returns:
        ``(F_x, F_y)``, the same on every rank.
    """
    plate = state.plate
    _check_plate(plate)
    if not (0 < r1 < r2 and math.isfinite(r2)):
        raise ValueError(f"annulus radii r1 = {r1!r}, r2 = {r2!r} are not allowed; "
                         "0 < r1 < r2 is required")
    ff = _forms(plate)
    ff.load(state, site, r1, r2)
    F = ff.assemble(ff.forms)
    bg = _background(state, background)
    if bg is not None:
        ff.load(bg, site, r1, r2, lam=state.lam)
        F = F - ff.assemble(ff.forms)
    return F


def _site_force(state, site, r1, r2) -> np.ndarray:
    """The flux alone: the force on everything inside r1 (``sites=``), refused where a field
    source reaches the annulus or the plate has w0 or psi."""
    plate = state.plate
    ff = _forms(plate)
    if ff.fixed_fields or ff.substrate:
        raise NotImplementedError(
            "defect forces with sites=: the plate has a reference shape w0, a psi field "
            "(screw dislocation, twist disclination) or a curved substrate (foundation), which "
            "fill the annulus and cannot move with the site; measure the plate's point defects "
            "instead (sites=None)")
    ff.load(state, site, r1, r2)
    for ring, disc in ff.source_check or ():
        inside = global_sum(ff.comm, fem.assemble_scalar(disc))
        if inside > 0 and global_sum(ff.comm, fem.assemble_scalar(ring)) > SITE_SOURCE_TOL * inside:
            raise ValueError(
                f"defect forces with sites=: a field source (growth or density) reaches the "
                f"annulus ({r1:.4g}, {r2:.4g}) about {tuple(float(c) for c in site)}; the force "
                "on a site is that on what lies inside r1, which must not reach the annulus "
                "(choose other radii, or sites=None for the point defects' forces)")
    return ff.assemble(ff.flux)


# --- the background of the fixed sources -------------------------------------------------------


_BACKGROUNDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def background_state(plate, lam: float | None = None, initial=None,
                     snes_options: dict | None = None) -> FvKState | None:
    """The equilibrium of the plate's sources fixed in space alone (its point defects removed),
    at strength ``lam`` (default plate.lam); None if the plate has none (collective).

    Its annulus force is zero in the continuum (it holds no defect); for the discrete fields
    it is the discretisation residual of the background's own field, which
    :func:`defect_forces` subtracts (docs/derivations/forces.md, section 10): without it a
    weak defect in a strong growth field gets a force of the background's size.

    Args:
        plate: the plate (its mesh, degree, material, edges, pins and fixed sources are used).
        lam: the strength.
        initial: the first guess (an FvKState or Function of the plate's space; a state of
            the plate itself is the natural one: the same branch); if Newton fails from it,
            the flat start is tried.
        snes_options: overrides of the SNES defaults.

    Raises:
        ValueError: Newton fails from both starts.
    """
    movable = {i for i, _, _ in point_defects(plate)}  # (holes hook: those in holes are kept)
    kept = [d for i, d in enumerate(plate.defects) if i not in movable]
    substrate = plate.foundation is not None and not plate.foundation.flat
    if not substrate and not any(isinstance(d, FIXED_SOURCES) for d in kept):
        return None
    lam = plate.lam if lam is None else float(lam)
    bg = FvKPlate(plate.geometry, plate.material, kept, edges=plate.edge_kinds, pins=plate.pins,
                  degree=plate.degree, beta=plate.beta, strength=lam,
                  petsc_options=plate.petsc_options,
                  options_prefix=plate.options_prefix + "background_",
                  foundation=plate.foundation, membrane_load=plate.membrane_load,
                  void_eps=plate.holes.eps if plate.holes is not None else None)
    source = initial.u if isinstance(initial, FvKState) else initial
    errors = []
    for start in ([source] if source is not None else []) + [None]:
        bg.lam = lam
        guess = None
        if start is not None:
            guess = fem.Function(bg.W)
            guess.x.array[:] = start.x.array
        try:
            return bg.solve(guess, snes_options=snes_options)
        except NewtonError as e:
            errors.append(str(e))
    raise ValueError("defect forces: the background state (the plate's fixed sources without "
                     "its point defects, whose discretisation residual the force subtracts) "
                     "did not converge: " + "; ".join(errors))


def _background(state, background):
    """The background state to subtract for this state (None: nothing to subtract)."""
    if background is False:
        return None
    plate = state.plate
    if background is not None:
        if background.u.x.array.shape != state.u.x.array.shape:
            raise ValueError("defect forces: background= must be a state on the same mesh and "
                             "degree as the state")
        return background
    cache = _BACKGROUNDS.setdefault(plate, {})
    if state.lam not in cache:
        cache[state.lam] = background_state(plate, state.lam, initial=state)
    return cache[state.lam]


# --- the user's entry point -------------------------------------------------------------------


def _core(defect) -> float:
    return float(getattr(defect, "core_radius", None) or 0.0)


def _annulus(plate, radii, index, site, others, core) -> Annulus:
    if isinstance(radii, dict) and index in radii:
        r1, r2 = radii[index]
    elif radii is not None and not isinstance(radii, dict):
        r1, r2 = radii
    else:
        return choose_annulus(plate, site, core, others, index)
    check_annulus(plate, site, r1, r2, others, core, index)
    return Annulus(float(r1), float(r2), local_cell_size(plate, site, r2), "given")


def defect_forces(state, radii: dict | tuple[float, float] | None = None,
                  sites: Sequence | None = None, indices=None, background=None) -> list[dict]:
    """The configurational force ``F = -dPi/dx_o`` on every point defect (collective).

    Every source of the plate counts: other defects, growth (stretching, bending),
    disclination and plastic densities, a reference shape w0, screw dislocations and twist
    disclinations (through psi), fold lines (kept outside the annulus' disc), pins, a Winkler
    foundation and its substrate shape (over the whole plate); the sources fixed in space
    stay where they are as the defect moves. The forces on all point defects are assembled
    at once (:func:`batch_forces`: the cut-offs as one field, one assembly per batch of discs
    that share no cell; equal to the per-defect :func:`annulus_force` to round-off).

    Args:
        state: an equilibrium :class:`~fvk_dolfinx.state.FvKState`, flat or buckled.
        radii: the annulus ``(r1, r2)`` for every defect, or a dict index -> (r1, r2); default
            :func:`~fvk_dolfinx.analysis.annulus.choose_annulus` (0.8 x the free distance
            around the defect, r1 = max(0.4 r2, 4 r_c); the widest annulus left near an
            obstacle).
        sites: instead of the plate's point defects (WedgeDisclination, EdgeDislocation),
            the centres ``(x, y)`` of any sources to measure (a smooth core, a density): the
            force on what lies inside r1 of each, which moves with it (a field source must
            not reach the annulus; plates with w0 or psi are refused).
        indices: only the point defects of these indices (all others still bound the
            annuli); None: every one.
        background: the state of the fixed sources alone whose annulus integral (a pure
            discretisation residual) is subtracted: None computes it once per plate and
            strength (:func:`background_state`; nothing for a plate without fixed sources),
            False subtracts nothing. Not used with ``sites=``.

    Returns:
        One dict per defect: ``index`` (in plate.defects, or in ``sites``), ``kind``,
        ``site``, ``force`` ``[F_x, F_y]``, ``radii`` ``[r1, r2]``, ``cells_across``,
        ``annulus`` ("default", "widest" near an obstacle, or "given"), ``name`` (the
        defect's, or None), and for an edge
        dislocation ``glide`` (the component along its Burgers vector) and ``climb`` (along
        ``e3 x m``).

    Raises:
        ForceLimitError: a defect too close to an obstacle for any annulus (a ValueError).
        NotImplementedError: a source whose energy forces.py does not know.
    """
    plate = state.plate
    _check_plate(plate)
    if sites is None:
        entries = point_defects(plate)
    else:
        entries = [(i, None, np.asarray(s, dtype=float).ravel()[:2]) for i, s in enumerate(sites)]
    all_sites = [(s, _core(d), i) for i, d, s in entries]
    chosen = []
    for k, (index, defect, site) in enumerate(entries):
        if indices is not None and index not in indices:
            continue
        others = all_sites[:k] + all_sites[k + 1:]
        chosen.append((index, defect, site, _annulus(plate, radii, index, site, others,
                                                     _core(defect))))
    if sites is None:  # all point defects in one assembly (per batch of disjoint discs)
        forces = batch_forces(state, [(s, a.r1, a.r2) for _, _, s, a in chosen], background)
    else:
        forces = [_site_force(state, s, a.r1, a.r2) for _, _, s, a in chosen]
    out = []
    for (index, defect, site, a), F in zip(chosen, forces, strict=True):
        if a.cells_across < MIN_CELLS_ACROSS:
            warnings.warn(f"defect force at {tuple(float(c) for c in site)}: the annulus "
                          f"({a.r1:.3g}, {a.r2:.3g}) is only {a.cells_across:.1f} cells wide; "
                          f"refine the mesh there (>= {MIN_CELLS_ACROSS:g} cells) for an "
                          "accurate force", stacklevel=2)
        item = {"index": index, "kind": type(defect).__name__ if defect is not None else "site",
                "site": [float(site[0]), float(site[1])], "force": [float(F[0]), float(F[1])],
                "radii": [a.r1, a.r2], "cells_across": float(a.cells_across),
                "annulus": a.mode, "name": getattr(defect, "name", None)}
        if isinstance(defect, sources.EdgeDislocation):
            m = np.asarray(defect.burgers) / max(np.linalg.norm(defect.burgers), 1e-300)
            item["glide"] = float(F @ m)
            item["climb"] = float(F @ np.array([-m[1], m[0]]))
        out.append(item)
    return out

