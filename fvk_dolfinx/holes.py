"""Holes in the plate: Phi exactly affine in each hole (docs/theory.md, "Inner edges";
docs/derivations/holes.md).

A hole is meshed as a region of its own (:mod:`fvk_dolfinx.geometry.holes`), so the mesh is
simply connected and Phi = 0, d_n Phi = 0 stay on the outer boundary only. On a hole's cells
only Phi lives, and it is affine there, ``a0 + a1 x + a2 y`` per hole: every Phi dof of the
hole is a follower of three master dofs (:class:`AffineConstraint`), so the three constants
per hole are the unknowns of Michell's problem. The hole's edge carries the outer edge's
Nitsche terms with the hole's affine Phi in place of the zero extension: ``d_n Phi`` matches
the affine slope, the edge is traction-free. Stationarity in the three constants says that the
net Frank angle and Burgers vector around the hole are the sources put in it: none, or a
WedgeDisclination / EdgeDislocation whose site lies in the hole (a prescribed Frank angle /
Burgers vector around that hole). The soft hole (``void_eps``: a material of modulus
``eps E``, whose Phi tends to the affine one as eps -> 0) is kept as a cross-check.

Nothing else lives in a hole: the bending energy, the coupling and the sources of w are
integrated over the sheet's cells and facets; the hole's edge is a boundary of the sheet for w
(free: nothing; simply supported: w = 0; clamped: w = 0 and a one-sided Nitsche slope term),
and w = 0 holds strongly at the hole's dofs off the sheet (identity rows: positive pivots, so
the stability count ``#negative - n_free_airy`` is unchanged).

Only inner loops are touched: what the outer loop's Phi is (zero, or prescribed values of an
applied membrane load) stays with :mod:`fvk_dolfinx.supports`. Everything UFL here is a small
pure function; :class:`HoleModel` holds one plate's sheet indicator and constraint and offers
the few calls the plate makes (its hooks, marked ``# --- holes hook`` in plate.py and
supports.py).
"""

from __future__ import annotations

import math
import weakref

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem.petsc import assemble_matrix, create_matrix

from fvk_dolfinx import energy
from fvk_dolfinx.defects import (
    EdgeDislocation,
    FoldLine,
    ScrewDislocation,
    TwistDisclination,
    WedgeDisclination,
)
from fvk_dolfinx.geometry.holes import cell_tag_values, check_simply_connected
from fvk_dolfinx.supports import extent
from fvk_dolfinx.utils import (
    facet_segments,
    owned_cells_containing,
    point_segment_distances,
)

__all__ = [
    "AffineConstraint",
    "HoleModel",
    "affine_hole_cip_energy",
    "clamped_edge_energy",
    "hole_model",
    "one_sided",
    "sheet_bending_energy",
    "sheet_coupling_energy",
    "void_cip_energy",
]

# --- UFL pieces ----------------------------------------------------------------------------------


def one_sided(f, chi):
    """The sheet side's value of ``f`` on a facet between the sheet and a hole.

    ``chi`` is the DG0 sheet indicator (1 on the sheet, 0 in the holes): exactly one side of
    such a facet has ``chi = 1``, so ``chi('+') f('+') + chi('-') f('-')`` is its value there.
    """
    return chi("+") * f("+") + chi("-") * f("-")


def sheet_bending_energy(w, operator, D, beta, dx_sheet, dS, chi, h, ds_clamped=None):
    """``1/2 a_b(w, w)`` of :func:`fvk_dolfinx.energy.cip_energy` on the sheet only.

    Cells: ``dx_sheet``; facets: those between two sheet cells (weight ``chi+ chi-``), so that
    a hole's edge is a free edge for w; ``ds_clamped`` (outer clamped edges): the Nitsche terms
    of the sheet's cells.
    """
    mesh = ufl.domain.extract_unique_domain(w)
    n = ufl.FacetNormal(mesh)
    M, H = operator(w), energy.hessian(w)
    jump = energy.slope_jump(w, n)
    both = chi("+") * chi("-")
    out = (0.5 * ufl.inner(M, H) * dx_sheet
           + both * (-energy.normal_normal(ufl.avg(M), n("+")) * jump
                     + 0.5 * beta * D / ufl.avg(h) * jump**2) * dS)
    if ds_clamped is not None:
        dn = ufl.dot(ufl.grad(w), n)
        out += chi * (-energy.normal_normal(M, n) * dn + 0.5 * beta * D / h * dn**2) * ds_clamped
    return out


def clamped_edge_energy(w, operator, D, beta, dS_edge, chi, h):
    """Nitsche's ``d_n w = 0`` on a hole's edge, from the sheet's side only.

    The same terms as on an outer clamped edge, ``-M_nn d_n w + beta D/(2h) (d_n w)^2``, with
    every quantity taken on the sheet's cell of each facet (:func:`one_sided`).
    """
    mesh = ufl.domain.extract_unique_domain(w)
    n = ufl.FacetNormal(mesh)
    M = operator(w)
    dn = one_sided(ufl.dot(ufl.grad(w), n), chi)
    M_nn = one_sided(energy.normal_normal(M, n), chi)
    return (-M_nn * dn + 0.5 * beta * D / one_sided(h, chi) * dn**2) * dS_edge


def void_cip_energy(phi, operator, stiffness, beta, dx, dS, ds, h, kappa):
    """``1/2 a_s(Phi, Phi)`` with the compliance multiplied by ``kappa`` (1 sheet, 1/eps holes).

    Symmetric weighted interior penalty for a discontinuous coefficient: the cells carry
    ``kappa``; a facet's consistency and penalty terms carry the harmonic mean
    ``kappa_F = 2 kappa+ kappa- / (kappa+ + kappa-)`` (the weighted average of the two sides'
    moments, weights kappa-/(kappa+ + kappa-) and kappa+/(kappa+ + kappa-), is kappa_F times
    the plain average of the unit-compliance moments). On sheet facets kappa_F = 1 (the plain
    CIP energy), in a hole 1/eps, and on a hole's edge 2/(1 + eps): there the sheet's side
    alone counts, a Nitsche term with twice the outer edge's penalty, which makes d_n Phi
    match the hole's affine function.
    """
    mesh = ufl.domain.extract_unique_domain(phi)
    n = ufl.FacetNormal(mesh)
    N, H = operator(phi), energy.hessian(phi)
    jump = energy.slope_jump(phi, n)
    k_F = 2.0 * kappa("+") * kappa("-") / (kappa("+") + kappa("-"))
    dn = ufl.dot(ufl.grad(phi), n)
    return (0.5 * kappa * ufl.inner(N, H) * dx
            + k_F * (-energy.normal_normal(ufl.avg(N), n("+")) * jump
                     + 0.5 * beta * stiffness / ufl.avg(h) * jump**2) * dS
            + kappa * (-energy.normal_normal(N, n) * dn + 0.5 * beta * stiffness / h * dn**2)
            * ds)


def affine_hole_cip_energy(phi, operator, stiffness, beta, dx_sheet, dS, ds, dS_edges, chi, h):
    """``1/2 a_s(Phi, Phi)`` of a plate whose Phi is affine in its holes (exactly).

    The sheet's CIP energy (cells ``dx_sheet``, facets between sheet cells, the outer edge
    ``ds`` with Nitsche's ``d_n Phi = 0``), and on the holes' edges ``dS_edges`` the same
    Nitsche terms as on the outer edge with the hole's affine Phi in place of the zero
    extension: ``-N_nn [[d_n Phi]] + beta s/(2h) [[d_n Phi]]^2`` from the sheet's side, the jump
    being the sheet's slope against the hole's. A hole's cells and facets carry nothing (an
    affine Phi has no stress).
    """
    mesh = ufl.domain.extract_unique_domain(phi)
    n = ufl.FacetNormal(mesh)
    N, H = operator(phi), energy.hessian(phi)
    jump = energy.slope_jump(phi, n)
    both = chi("+") * chi("-")
    dn = ufl.dot(ufl.grad(phi), n)
    N_nn = one_sided(energy.normal_normal(N, n), chi)
    return (0.5 * ufl.inner(N, H) * dx_sheet
            + both * (-energy.normal_normal(ufl.avg(N), n("+")) * jump
                      + 0.5 * beta * stiffness / ufl.avg(h) * jump**2) * dS
            + (-N_nn * jump + 0.5 * beta * stiffness / one_sided(h, chi) * jump**2) * dS_edges
            + (-energy.normal_normal(N, n) * dn + 0.5 * beta * stiffness / h * dn**2) * ds)


def sheet_coupling_energy(w, phi, dx_sheet, dS, ds, chi, sign=-1.0):
    """:func:`fvk_dolfinx.energy.coupling_energy` where w lives: the sheet.

    The cellwise term over the sheet's cells; the slope-jump terms on every facet with a sheet
    cell (weight ``chi+ + chi- - chi+ chi-``): on a hole's edge the jump is the sheet's slope
    against the hole's affine Phi, as on the outer edge it is against the zero extension.
    """
    mesh = ufl.domain.extract_unique_domain(w)
    n = ufl.FacetNormal(mesh)
    t = ufl.as_vector([-n[1], n[0]])
    sigma = energy.airy_stress(phi)
    cells = 0.5 * ufl.dot(ufl.dot(sigma, ufl.grad(w)), ufl.grad(w)) * dx_sheet
    near = chi("+") + chi("-") - chi("+") * chi("-")
    dt_w = ufl.dot(ufl.avg(ufl.grad(w)), t("+"))
    facets = near * sign * 0.5 * energy.slope_jump(phi, n) * dt_w**2 * dS
    dt_w = ufl.dot(ufl.grad(w), t)
    edge = chi * sign * 0.5 * ufl.dot(ufl.grad(phi), n) * dt_w**2 * ds
    return cells + facets + edge



# --- one plate's hole model ------------------------------------------------------------------


def hole_model(plate, eps: float | None = None) -> HoleModel | None:
    """The plate's :class:`HoleModel`, or None for a plate without holes (after refusing a mesh
    with an unmeshed hole, and the sources and pins a hole cannot hold); the plate's first
    hook (collective).

    ``eps`` None (default): Phi exactly affine in each hole (:class:`AffineConstraint`); a
    number: the soft hole of modulus ``eps E`` (for comparison; its rows carry 1/eps).
    """
    check_simply_connected(plate.mesh)
    holes = getattr(plate.geometry, "holes", None)
    if not holes:
        if eps is not None:
            raise ValueError(f"void_eps = {eps!r} is given, but the geometry has no holes "
                             "(it is the modulus factor of a plate's meshed holes)")
        return None
    model = HoleModel(plate, eps)
    model.check_sources(plate, plate.pins)
    return model


class HoleModel:
    """The holes of one plate: sheet indicator, compliance factor, and the plate's hooks.

    Attributes:
        eps: None (Phi exactly affine in the holes, :class:`AffineConstraint`) or the soft
            holes' modulus factor (compliance 1/eps).
        chi: DG0 sheet indicator (1 on the sheet's cells, 0 on the holes').
        kappa: soft holes only: DG0 compliance factor (1 on the sheet, 1/eps in the holes).
        constraint: the :class:`AffineConstraint` (None for soft holes).
        sheet_tags: cell tag values of the sheet's regions.
    """

    def __init__(self, plate, eps: float | None):
        if eps is not None and not (isinstance(eps, int | float) and 0 < eps < 1
                                    and math.isfinite(eps)):
            raise ValueError(f"void_eps = {eps!r} is not allowed; the holes' modulus factor "
                             "must be None (Phi exactly affine in the holes) or in (0, 1)")
        geo = plate.geometry
        self.eps = None if eps is None else float(eps)
        self.holes = dict(geo.holes)
        self.sheet_tags = tuple(int(t) for t in geo.regions.values())
        self.hole_tags = tuple(h.cell_tag for h in self.holes.values())
        self.edge_tags = tuple(h.edge_tag for h in self.holes.values())
        msh = plate.mesh
        DG0 = fem.functionspace(msh, ("DG", 0))
        self.chi = fem.Function(DG0, name="sheet")
        ct = geo.cell_tags
        # untagged cells are the sheet's; ghost cells take their owner's value
        self.chi.x.array[:] = 1.0
        hole_cells = ct.indices[np.isin(ct.values, self.hole_tags)]
        self.chi.x.array[DG0.dofmap.list[hole_cells, 0]] = 0.0
        self.chi.x.scatter_forward()
        self.kappa = None
        if self.eps is not None:
            self.kappa = fem.Function(DG0, name="compliance_factor")
            self.kappa.x.array[:] = self.chi.x.array + (1.0 - self.chi.x.array) / self.eps
        self._geometry = weakref.ref(geo)
        self._segments = None
        self._check_inside(plate)
        self.constraint = AffineConstraint(plate, self) if self.eps is None else None

    def cell_tag_values(self) -> np.ndarray:
        """The region tag of every local cell (owned and ghost)."""
        return cell_tag_values(self._geometry())

    def sheet_cells(self) -> np.ndarray:
        """Mask of the owned cells that are the sheet's (what pictures draw)."""
        msh = self.chi.function_space.mesh
        n = msh.topology.index_map(msh.topology.dim).size_local
        return self.chi.x.array[self.chi.function_space.dofmap.list[:n, 0]] > 0.5

    def _check_inside(self, plate) -> None:
        """Refuse a hole that reaches the outer boundary (a notch: part of the outer edge)."""
        msh = plate.mesh
        tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        f2c = msh.topology.connectivity(tdim - 1, tdim)
        chi = self.chi.x.array[self.chi.function_space.dofmap.list[:, 0]]
        facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
        bad = sum(int(chi[f2c.links(f)].min() < 0.5) for f in facets)
        if plate.comm.allreduce(bad, op=MPI.SUM):
            raise ValueError("a hole reaches the outer boundary: that is a notch, part of the "
                             "outer edge; mesh it as such (cut it out of the domain) instead "
                             "of declaring it a hole")

    # --- the exact constraint's hooks (no-ops for the soft hole) ----------------------------
    @property
    def n_constrained(self) -> int:
        """Phi dofs that are followers (identity rows, not free Phi dofs of the stability count)."""
        return self.constraint.n_followers if self.constraint is not None else 0

    def project(self, x: PETSc.Vec) -> None:
        """x := T x in place: the followers from their masters (hook of set_state and solve)."""
        if self.constraint is not None:
            self.constraint.project(x)

    def reduce(self, F: PETSc.Vec) -> None:
        """F := T^T F, 0 on the follower rows (hook of residual and dF_dlam)."""
        if self.constraint is not None:
            self.constraint.reduce(F)

    def create_jacobian(self, J_form, bcs) -> PETSc.Mat | None:
        """The reduced Jacobian's matrix, or None (the plate's own; hook of create_jacobian).
        ``J_form``: the plate's compiled Jacobian form, ``bcs`` its Dirichlet conditions."""
        if self.constraint is None:
            return None
        return self.constraint.create_jacobian(J_form, bcs)

    def assemble_jacobian(self, J_form, bcs, J: PETSc.Mat) -> bool:
        """Assemble ``T^T J T + I_followers`` into J; False for the soft hole (hook of jacobian)."""
        c = self.constraint
        if c is None:
            return False
        full = c.full_matrix(J_form, bcs)
        full.zeroEntries()
        assemble_matrix(full, J_form, bcs=bcs)
        full.assemble()
        c.reduce_jacobian(J)
        return True

    # --- measures and cells ----------------------------------------------------------------
    def sheet_dx(self, dx: ufl.Measure) -> ufl.Measure:
        """The measure ``dx`` restricted to the sheet's cells (its regions' tags)."""
        return dx(self.sheet_tags)

    def local_cells(self, plate, sheet: bool) -> np.ndarray:
        """Local cells (owned and ghost) of the sheet (True) or of the holes (False)."""
        values = self.chi.x.array[self.chi.function_space.dofmap.list[:, 0]]
        return np.flatnonzero(values > 0.5 if sheet else values < 0.5).astype(np.int32)

    # --- the forms (hook of FvKPlate._build_forms) ------------------------------------------
    def energies(self, plate, w, phi, ds_clamped, beta, sign):
        """(bending, stretching, coupling) of the plate's Pi with holes.

        ``w`` is the deflection whose bending energy counts (``w - w0`` with a reference
        shape); ``coupling(f)`` is the coupling of a field f (w, w0 or psi) with Phi;
        ``beta`` the penalty (a Constant), ``sign`` the coupling's facet sign of the plate.
        """
        dx, dS, ds = plate.measures
        D, E, h = plate.D, plate.E, plate.cell_size
        dx_sheet = self.sheet_dx(dx)
        bending = sheet_bending_energy(w, plate.bending_moments, D, beta, dx_sheet, dS,
                                       self.chi, h, ds_clamped)
        clamped = tuple(t for t in plate.edge_tags(("clamped",)) if t in self.edge_tags)
        if clamped:
            bending += clamped_edge_energy(w, plate.bending_moments, D, beta, dS(clamped),
                                           self.chi, h)
        if self.kappa is None:
            stretching = affine_hole_cip_energy(phi, plate.membrane_compliance, 1.0 / E, beta,
                                                dx_sheet, dS, ds, dS(self.edge_tags),
                                                self.chi, h)
        else:
            stretching = void_cip_energy(phi, plate.membrane_compliance, 1.0 / E, beta, dx, dS,
                                         ds, h, self.kappa)

        def coupling(f):
            return sheet_coupling_energy(f, phi, dx_sheet, dS, ds, self.chi, sign=sign)

        return bending, stretching, coupling

    # --- w off the sheet (hook of FvKPlate._boundary_conditions) ---------------------------
    def _dof_marker(self, V, cells: np.ndarray) -> np.ndarray:
        """1 at the local dofs of V touched by ``cells`` on any rank, else 0."""
        m = fem.Function(V)
        m.x.array[:] = 0.0
        m.x.array[V.dofmap.list[cells].ravel()] = 1.0
        m.x.petsc_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        m.x.petsc_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return m.x.array > 0.5

    def deflection_bc(self, plate):
        """``w = 0`` at the dofs of the holes' cells that no sheet cell touches."""
        V0, w_dofs = plate.V[0]
        off = ~self._dof_marker(V0, self.local_cells(plate, sheet=True))
        local = np.flatnonzero(off).astype(np.int32)
        dofs = [np.asarray(w_dofs, dtype=np.int32)[local], local]
        return fem.dirichletbc(fem.Function(V0), dofs, plate.W.sub(0))

    # --- Newton's weights (hook of FvKPlate.residual_weights) --------------------------------
    def scale_weights(self, plate, weights: np.ndarray, h2: float) -> None:
        """Newton's weights of the holes' Phi rows (after the plate's own).

        Exact constraint: nothing to do. Soft hole: the rows touched by a hole's cells times
        sqrt(eps): their Jacobian entries are 1/eps times the sheet's, and the symmetric
        scaling makes that block O(1).
        """
        if self.constraint is not None:
            return  # the follower rows are 0 and their entries inert
        V1, phi_dofs = plate.V[1]
        touched = self._dof_marker(V1, self.local_cells(plate, sheet=False))
        n = len(weights)
        rows = np.asarray(phi_dofs)[np.flatnonzero(touched)]
        rows = rows[rows < n]
        weights[rows] *= math.sqrt(self.eps)

    # --- where the sources are (hole_model; analysis.annulus) --------------------------------
    def edge_segments(self, plate) -> np.ndarray:
        """Every hole edge's facets as segments (n, 2, 2), on every rank (cached)."""
        if self._segments is None:
            ft = plate.geometry.facet_tags
            facets = ft.indices[np.isin(ft.values, self.edge_tags)].astype(np.int32)
            n_owned = plate.mesh.topology.index_map(plate.mesh.topology.dim - 1).size_local
            local = facet_segments(plate.mesh, facets[facets < n_owned])
            self._segments = np.concatenate(plate.comm.allgather(local)).reshape(-1, 2, 2)
        return self._segments

    def locate(self, plate, points: np.ndarray) -> np.ndarray:
        """Where each point is: 0 on the sheet, 1 in a hole, 2 on a hole's edge (collective).

        On an edge: within 1e-9 x the plate's size of a hole edge's facet (as on the outer
        edge); otherwise by the cell that holds the point.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.zeros(len(points), dtype=np.int64)
        if not len(points):
            return out
        tol = 1e-9 * extent(plate.mesh)[1]
        near = point_segment_distances(points, self.edge_segments(plate)).min(axis=1) <= tol
        hits = owned_cells_containing(plate.mesh, points)
        chi = self.chi.x.array[self.chi.function_space.dofmap.list[:, 0]]
        in_hole = np.array([bool(len(c)) and chi[c].min() < 0.5 for c in hits])
        flags = in_hole.astype(np.int64)  # (a buffer reduction: pickled arrays cannot MAX)
        plate.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        in_hole = flags.astype(bool)
        out[in_hole] = 1
        out[near] = 2
        return out

    def check_sources(self, plate, pins) -> None:
        """Refuse sources and pins a hole cannot hold (collective; raises on every rank).

        A Dirac WedgeDisclination or EdgeDislocation may sit in a hole (a prescribed Frank
        angle or Burgers vector around it); nothing may sit on a hole's edge; pins, cored
        defects and point terms on w may not sit in a hole; screw dislocations and twist
        disclinations (psi, solved with psi = 0 on the outer edge only) are not supported on a
        plate with holes; fold lines must lie in the sheet.
        """
        for d in plate.defects:
            if isinstance(d, ScrewDislocation | TwistDisclination):
                raise ValueError(f"{type(d).__name__} on a plate with holes is not supported: "
                                 "its psi is solved with psi = 0 on the outer edge only, and "
                                 "what psi does at an inner edge is not derived")
        items = []  # (what, point, allowed in a hole)
        for d in plate.defects:
            site = getattr(d, "site", None)
            if site is None:
                continue
            xy = plate.site(site)[:2]
            dirac = getattr(d, "core_radius", None) is None
            ok = dirac and isinstance(d, WedgeDisclination | EdgeDislocation)
            items.append((f"{type(d).__name__} at site {site!r}", xy, ok, dirac))
        for p in pins:
            items.append((f"pin {p!r}", plate.site(p)[:2], False, True))
        where = self.locate(plate, np.array([i[1] for i in items]).reshape(-1, 2))
        names = ", ".join(sorted(self.holes))
        for (what, xy, ok, dirac), at in zip(items, where, strict=True):
            xy = f"({xy[0]:.6g}, {xy[1]:.6g})"
            if at == 2:
                raise ValueError(f"{what} = {xy} lies on the edge of a hole ({names}): a source "
                                 "or pin there is refused; move it into the sheet, or into the "
                                 "hole for a Frank angle / Burgers vector around it")
            if at == 1 and not ok:
                why = ("a Frank angle or Burgers vector around a hole is a Dirac "
                       "WedgeDisclination or EdgeDislocation in it (core_radius=None)"
                       if not dirac else "only Dirac wedge disclinations and edge dislocations "
                       "may sit in a hole (a prescribed Frank angle or Burgers vector around it)")
                raise ValueError(f"{what} = {xy} lies in a hole ({names}), outside the sheet: "
                                 f"{why}")
        for d in plate.defects:
            if isinstance(d, FoldLine):
                self._check_curve(plate, d.curve)

    def _check_curve(self, plate, curve: str) -> None:
        """A fold line's facets must have sheet cells on both sides."""
        tag = plate.geometry.curves.get(curve)
        if tag is None:
            return  # the plate's own check names the problem
        msh = plate.mesh
        tdim = msh.topology.dim
        msh.topology.create_connectivity(tdim - 1, tdim)
        f2c = msh.topology.connectivity(tdim - 1, tdim)
        ft = plate.geometry.facet_tags
        chi = self.chi.x.array[self.chi.function_space.dofmap.list[:, 0]]
        bad = sum(int(chi[f2c.links(f)].min() < 0.5) for f in ft.indices[ft.values == tag])
        if plate.comm.allreduce(bad, op=MPI.SUM):
            raise ValueError(f"curve {curve!r} runs into a hole: a fold line must lie in the "
                             "sheet (it may end on a hole's edge)")

    def in_hole(self, plate, points) -> np.ndarray:
        """Whether each point lies in a hole (collective)."""
        return self.locate(plate, points) == 1


# --- the exact limit: Phi affine in each hole, by constraint --------------------------------------


def _ghost_update(x: PETSc.Vec) -> None:
    """Forward ghost update of a ghosted vector (a plain vector has no ghosts)."""
    try:
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    except PETSc.Error:
        pass


def _masters(xy: np.ndarray) -> np.ndarray:
    """Three well-spread points of ``xy`` (indices): far from the centroid, far from the
    first, and of largest triangle area with the two; ties by index (deterministic)."""
    c = xy.mean(axis=0)
    a = int(np.argmax(np.linalg.norm(xy - c, axis=1)))
    b = int(np.argmax(np.linalg.norm(xy - xy[a], axis=1)))
    d = xy[b] - xy[a]
    area = np.abs(d[0] * (xy[:, 1] - xy[a, 1]) - d[1] * (xy[:, 0] - xy[a, 0]))
    return np.array([a, b, int(np.argmax(area))])


def _barycentric(xy: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Affine (barycentric) coordinates (n, 3) of points w.r.t. a triangle (3, 2)."""
    A = np.vstack([np.ones(3), corners.T])  # rows: 1, x, y of the corners
    return np.linalg.solve(A, np.vstack([np.ones(len(xy)), xy.T])).T


class AffineConstraint:
    """Phi = a0 + a1 x + a2 y on each hole's cells, exactly: every Phi dof of a hole's cells
    (its edge's too) is a follower ``Phi_s = sum_m c_sm Phi_m`` of three master dofs of the hole.

    The plate keeps its layout: with the square matrix T (identity on the other dofs, the
    coefficients on the follower rows, zero follower columns) every form is evaluated at ``T x``,
    the plate's residual is ``T^T F(T x)`` (0 on the follower rows) and its Jacobian
    ``T^T J T + I_followers``: symmetric, the follower rows identity (positive pivots; the free Phi
    dofs are fewer by the followers), so a Newton step leaves the followers alone and they are
    inert. The plate projects every state it evaluates in place (``x := T x``: only the inert
    entries change), so that the vectors a solver holds stay consistent. This is the
    ``eps -> 0`` limit of the soft hole (``void_eps``) without its 1/eps rows.
    """

    def __init__(self, plate, model: HoleModel):
        V1, phi_dofs = plate.V[1]
        imap = plate.W.dofmap.index_map
        n_local = imap.size_local
        phi_dofs = np.asarray(phi_dofs, dtype=np.int64)
        x = V1.tabulate_dof_coordinates()[:, :2]
        tags = model.cell_tag_values()
        rows, cols, vals = [], [], []
        self.followers = []  # owned local W indices of followers
        n_followers = 0
        for name, hole in model.holes.items():
            cells = np.flatnonzero(tags == hole.cell_tag).astype(np.int32)
            local = np.unique(V1.dofmap.list[cells].ravel())
            glob = imap.local_to_global(phi_dofs[local].astype(np.int32))
            every = plate.comm.allgather((glob, x[local]))
            g_all = np.concatenate([e[0] for e in every])
            x_all = np.concatenate([e[1] for e in every]).reshape(-1, 2)
            g_all, first = np.unique(g_all, return_index=True)
            x_all = x_all[first]
            if len(g_all) < 3:
                raise ValueError(f"hole {name!r} has fewer than 3 Phi dofs")
            m = _masters(x_all)
            coef = _barycentric(x_all, x_all[m])
            is_master = np.zeros(len(g_all), dtype=bool)
            is_master[m] = True
            n_followers += int((~is_master).sum())
            owned = phi_dofs[local] < n_local
            for loc, g in zip(phi_dofs[local][owned], glob[owned], strict=True):
                k = int(np.searchsorted(g_all, g))
                if is_master[k]:
                    continue
                self.followers.append(int(loc))
                rows += [g] * 4
                cols += [*g_all[m].tolist(), g]
                vals += [*coef[k].tolist(), 0.0]
        self.followers = np.array(sorted(set(self.followers)), dtype=np.int32)
        self.n_followers = n_followers
        self.T = self._matrix(plate, rows, cols, vals)
        self._tmp = plate.create_state()
        self._follower_ones = plate.create_state()
        self._follower_ones.set(0.0)
        with self._follower_ones.localForm() as v:
            v.array[self.followers] = 1.0
        self._J_full = None

    @staticmethod
    def _matrix(plate, rows, cols, vals) -> PETSc.Mat:
        imap = plate.W.dofmap.index_map
        n, N = imap.size_local, imap.size_global
        T = PETSc.Mat().createAIJ(((n, N), (n, N)), nnz=(4, 3), comm=plate.comm)
        T.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, False)
        start = imap.local_range[0]
        follower_rows = set(rows)
        for i in range(n):
            if start + i not in follower_rows:
                T.setValue(start + i, start + i, 1.0, addv=PETSc.InsertMode.ADD_VALUES)
        for r, c, v in zip(rows, cols, vals, strict=True):
            T.setValue(r, c, v, addv=PETSc.InsertMode.ADD_VALUES)
        T.assemble()
        return T

    def project(self, x: PETSc.Vec) -> None:
        """x := T x (the followers from the masters), ghosts updated if x has any."""
        self.T.mult(x, self._tmp)
        self._tmp.copy(x)
        _ghost_update(x)

    def reduce(self, F: PETSc.Vec) -> None:
        """F := T^T F, 0 on the follower rows."""
        self.T.multTranspose(F, self._tmp)
        self._tmp.copy(F)
        F.array[self.followers] = 0.0
        _ghost_update(F)

    def full_matrix(self, J_form, bcs) -> PETSc.Mat:
        """The Jacobian of the unconstrained forms (kept: the products refer to it)."""
        if self._J_full is None:
            # assembled once before any product: an empty assembly would compress the pattern
            self._J_full = create_matrix(J_form)
            assemble_matrix(self._J_full, J_form, bcs=bcs)
            self._J_full.assemble()
        return self._J_full

    def create_jacobian(self, J_form, bcs) -> PETSc.Mat:
        """A matrix with the pattern of ``T^T J T`` (its follower diagonal included)."""
        J = self.full_matrix(J_form, bcs).ptap(self.T)
        J.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
        return J

    def reduce_jacobian(self, J: PETSc.Mat) -> None:
        """J := T^T J_full T + I on the follower rows (J from :meth:`create_jacobian`)."""
        self._J_full.ptap(self.T, result=J)
        J.setDiagonal(self._follower_ones, addv=PETSc.InsertMode.ADD_VALUES)
        J.assemble()

    def destroy(self) -> None:
        for obj in (self.T, self._tmp, self._follower_ones, self._J_full):
            if obj is not None:
                obj.destroy()
