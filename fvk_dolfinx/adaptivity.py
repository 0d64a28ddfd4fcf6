"""Meshes graded to the defects: an a-posteriori indicator, Dörfler marking, refinement that
keeps the Geometry's tags and names (straight or curved), and the mark-and-refine loop.

The indicator (:func:`indicator`) is residual based, for the mixed C0 interior penalty (CIP)
problem of :mod:`fvk_dolfinx.plate`. Each equation is measured in its own energy norm,
``|v|_b^2 = D |Hess v|^2`` for w and ``|v|_s^2 = |Hess v|^2 / E`` for Phi, so both parts of
``eta^2`` have the units of an energy and add. With ``s`` the stiffness of an equation (D for
bending, 1/E for the membrane), its cell residual R (strong form: ``div div M(w) - [w, Phi]``,
``div div N(Phi) + 1/2 [w, w]``), the jumps of the normal moment ``[[M_nn]]``, of the
shear ``[[V_n]] = [[div M . n + d_t M_nt + q . n]]`` (Kirchhoff's, plus the coupling's flux q:
``[f, g] = div(cof(Hess g) grad f)``, so ``q = -cof(Hess Phi) grad w`` for w and
``1/2 cof(Hess w) grad w`` for Phi, the membrane force on the slope) and of the slope
``[[d_n f]]``::

    eta_K^2 = h^4/s |R|^2_K + sum_{F in K} 1/2 (h^3/s |[[V_n]]|^2_F + h/s |[[M_nn]]|^2_F
              + beta-free s/h |[[d_n f]]|^2_F)      (interior facets shared half-half)
              + boundary facets: the residual of each condition that is imposed weakly
              + h^2/s |c|^2 for a point value source c (a disclination) in K.

Why these powers of h (the classical ones for fourth-order problems, Brenner, Gudi and Sung's
C0 IP estimator): the error in energy norm is the residual in the dual norm of H^2. Testing the
residual with ``v - I_h v`` and using the interpolation estimates ``|v - I_h v|_K <= h^2 |v|_2``,
``|v - I_h v|_F <= h^{3/2} |v|_2`` and ``|grad (v - I_h v)|_F <= h^{1/2} |v|_2`` gives h^4 for a
cell residual (an L2 function paired with v), h^3 for a jump paired with the value (shear),
h for a jump paired with the slope (moment), and ``|v(x0) - I_h v(x0)| <= h |v|_2`` (H^2 in C0 in
2D) h^2 for a point value. The slope-jump term is the nonconformity (distance to C1): ``s/h``,
the penalty's own scaling. A point *gradient* source (an edge dislocation) is left out: its
energy norm is infinite (the dual norm of a derivative of a Dirac in H^{-2} diverges like
ln(1/h)), so its term would not decrease; the jumps around it already grow where w and Phi are
singular. Distributed sources (growth, densities) are not in R: the indicator serves point
defects and the nonlinear coupling, which is what grades meshes to the defects.

The goal-oriented indicator ("max_deflection") is the dual-weighted residual of
``J(u) = max|w|`` (Becker and Rannacher's DWR): with x* the peak of the state's w and sign its
sign, the dual state z solves ``J'(u_h)^T z = sign delta_x*`` on w's rows (Newton's symmetric
Jacobian); then ``J(u) - J(u_h) = -F(u_h)[z - I_h z]`` to first order. z is computed on the
same plate one degree higher (an interpolant of it would give zero: Galerkin orthogonality),
I_h is the interpolation onto the plate's own space, and the residual is localised by a DG0
test function, ``eta_K = |F(u_h)[(z - I_h z) chi_K]|``: the very residual Newton solves, with
its CIP facet terms, coupling terms and point sources (the dislocation's gradient source
included, which the energy indicator has to leave out). On edge1 its signed sum is within
3-7 % of the true error of max|w| (tests/test_adaptivity.py), where the residual indicator,
dominated by the dislocation core's non-converging energy, marks only the core.

Refinement (:func:`refine_geometry`) gathers the mesh on rank 0, bisects the marked cells with
dolfinx's (serial) Plaza refinement, and distributes the refined mesh again (ghosted by shared
facets, as every Geometry). Cell and facet tags follow their parent cells and facets
(``transfer_meshtag`` is serial only in DOLFINx 0.9, hence the gather), named points stay vertices
(refinement only adds vertices). A curved (order-2) mesh is refined through its straight
skeleton: every node of a child cell is placed by its parent's quadratic map, so that new
boundary vertices and the children's edge midpoints lie on the curved parent edges.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import compat, energy
from fvk_dolfinx.geometry import Geometry, _make_geometry
from fvk_dolfinx.point_sources import PointSource, owned_cells_containing_exactly
from fvk_dolfinx.utils import points_found

__all__ = ["AdaptStep", "INDICATORS", "adapt", "circle_projection",
           "dorfler_mark", "dual_solution", "indicator", "refine_case", "refine_geometry",
           "total", "transfer_state"]

# "residual": eta_K in the energy norm; "residual_h1": the same times h_K, an H1-type weighting
# (duality: the H1 error of a fourth-order problem is locally h times its energy error);
# "max_deflection": goal oriented (dual weighted) for max|w|.
INDICATORS = ("residual", "residual_h1", "max_deflection")


# --- the indicator ----------------------------------------------------------------------------


def _tangent(n):
    return ufl.as_vector([-n[1], n[0]])


def _shear(M, n):
    """Kirchhoff shear ``div M . n + d_t (t . M n)`` (n, t frozen on the facet)."""
    t = _tangent(n)
    i, j, k = ufl.indices(3)
    dM = ufl.grad(M)  # dM[i, j, k] = d_k M_ij
    return ufl.dot(ufl.div(M), n) + dM[i, j, k] * n[i] * t[j] * t[k]


def _stress_flux(g, f):
    """``cof(Hess g) grad f``, whose divergence is the bracket ``[f, g]``."""
    return ufl.dot(energy.airy_stress(g), ufl.grad(f))


def _equation_terms(f, op, stiffness, residual, flux, h, n, v, dx, dS):
    """Cell and interior-facet parts of eta^2 for one equation (see the module docstring);
    ``flux`` is the coupling's part of the equation's shear flux (``[f, g] = div(cof(Hess g)
    grad f)``), whose jump adds to the Kirchhoff shear's."""
    M = op(f)
    jump_nn = energy.normal_normal(M("+"), n("+")) - energy.normal_normal(M("-"), n("+"))
    jump_v = (_shear(M("+"), n("+")) + _shear(M("-"), n("-"))
              + ufl.dot(flux("+"), n("+")) + ufl.dot(flux("-"), n("-")))
    hF = ufl.avg(h)
    cell = h**4 / stiffness * residual**2 * v * dx
    facets = (hF**3 / stiffness * jump_v**2 + hF / stiffness * jump_nn**2
              + stiffness / hF * energy.slope_jump(f, n) ** 2) * ufl.avg(v) * dS
    return cell + facets


def _boundary_terms(plate, w, phi, flux, h, n, v):
    """The residuals of the boundary conditions that are imposed weakly (natural or Nitsche);
    ``flux``: the coupling's part of w's shear flux."""
    D, E = plate.D, plate.E
    ds = plate.measures.ds
    terms = 1.0 / (E * h) * ufl.dot(ufl.grad(phi), n) ** 2 * v * ds  # Nitsche d_n Phi = 0
    M = plate.bending_moments(w)
    kinds = {k: plate.edge_tags((k,)) for k in ("free", "clamped", "simply_supported")}
    if kinds["free"]:
        terms += (h / D * energy.normal_normal(M, n) ** 2
                  + h**3 / D * (_shear(M, n) + ufl.dot(flux, n)) ** 2) * v * ds(kinds["free"])
    if kinds["simply_supported"]:
        terms += h / D * energy.normal_normal(M, n) ** 2 * v * ds(kinds["simply_supported"])
    if kinds["clamped"]:
        terms += D / h * ufl.dot(ufl.grad(w), n) ** 2 * v * ds(kinds["clamped"])
    return terms


def _cell_values(f: fem.Function) -> np.ndarray:
    """Values of a DG0 Function per owned cell (in cell order, whatever the dof order)."""
    n_owned = f.function_space.mesh.topology.index_map(2).size_local
    return f.x.array[f.function_space.dofmap.list[:n_owned, 0]]


def _point_terms(plate, eta2: np.ndarray, h: np.ndarray) -> None:
    """Add h^2/s |c|^2 in the owned cells that hold a point value source (c: its value);
    eta2 and h are per cell."""
    stiffness = {0: plate.material.D, 1: 1.0 / plate.material.E}
    for source in plate.point_sources:
        field_index = source.V.component()[0]
        cells = owned_cells_containing_exactly(plate.mesh, source.points)
        for c, point_cells in zip(source.values, cells):
            for cell in point_cells:
                eta2[cell] += h[cell] ** 2 / stiffness[field_index] * c**2


def _per_cell(plate, form_of) -> np.ndarray:
    """Values per owned cell of a form linear in a DG0 test function, ``form_of(v)``."""
    v = ufl.TestFunction(fem.functionspace(plate.mesh, ("DG", 0)))
    vec = fem.assemble_vector(fem.form(form_of(v)))
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    return vec.array[v.ufl_function_space().dofmap.list[
        : plate.mesh.topology.index_map(2).size_local, 0]]


def _residual_values(plate, fields, residuals, fluxes) -> np.ndarray:
    """eta_K^2 per owned cell, without point terms, of fields (w, Phi) whose strong
    residuals are ``residuals`` and coupling fluxes ``fluxes`` (w's and Phi's equations)."""
    (w, phi), (r_w, r_phi), (q_w, q_phi) = fields, residuals, fluxes
    n, h = ufl.FacetNormal(plate.mesh), plate.cell_size
    dx, dS = plate.measures.dx, plate.measures.dS
    return _per_cell(plate, lambda v: (
        _equation_terms(w, plate.bending_moments, plate.D, r_w, q_w, h, n, v, dx, dS)
        + _equation_terms(phi, plate.membrane_compliance, 1.0 / plate.E, r_phi, q_phi, h, n, v,
                          dx, dS)
        + _boundary_terms(plate, w, phi, q_w, h, n, v)))


def _primal_values(plate, state) -> np.ndarray:
    """The energy-norm eta_K^2 per owned cell of a state (module docstring)."""
    u = plate.u if state is None else state.u
    w, phi = ufl.split(u)
    r_w = ufl.div(ufl.div(plate.bending_moments(w))) - energy.bracket(w, phi)
    r_phi = ufl.div(ufl.div(plate.membrane_compliance(phi))) + 0.5 * energy.bracket(w, w)
    fluxes = (-_stress_flux(phi, w), 0.5 * _stress_flux(w, w))
    values = _residual_values(plate, (w, phi), (r_w, r_phi), fluxes)
    # The point values scale with the strength lam of the state.
    lam = plate.lam if state is None else state.lam
    points = np.zeros(len(values))
    _point_terms(plate, points, _cell_values(plate.cell_size))
    return values + lam**2 * points


def _as_state(plate, state):
    from fvk_dolfinx.state import FvKState

    return FvKState(plate, plate.u, plate.lam) if state is None else state


def dual_solution(plate, state, point, sign: float = 1.0) -> fem.Function:
    """The dual (adjoint) state z of the goal ``sign * w(point)``: ``J(u)^T z = sign
    delta_point`` on w's rows, with J Newton's Jacobian at the state (symmetric: the Hessian of
    Pi) and its Dirichlet rows; one factorisation (collective)."""
    from dolfinx.fem.petsc import set_bc

    state = _as_state(plate, state)
    J = plate.create_jacobian()
    plate.jacobian(state.u.x.petsc_vec, state.lam, J)
    b = PointSource(plate.W.sub(0), np.asarray(point, dtype=float).reshape(1, -1),
                    values=[sign]).vector()
    set_bc(b, plate.bcs, alpha=0.0)  # homogeneous constraints: zero on the Dirichlet rows
    z = fem.Function(plate.W, name="dual")
    # MUMPS's LDL^T of this indefinite matrix may pivot past its workspace estimate (INFOG(1)
    # -9, seen on 2 ranks with P4): give it twice the estimate's room unless told otherwise.
    ksp = plate.create_ksp(J, "dual_", {"mat_mumps_icntl_14": 100} | dict(plate.petsc_options))
    ksp.solve(b, z.x.petsc_vec)
    z.x.scatter_forward()
    reason, info = ksp.getConvergedReason(), ""
    if reason < 0 and ksp.getPC().getFactorSolverType() == "mumps":
        factor = ksp.getPC().getFactorMatrix()
        info = f", MUMPS INFOG(1) {factor.getMumpsInfog(1)}, INFOG(2) {factor.getMumpsInfog(2)}"
    for obj in (ksp, J, b):
        obj.destroy()
    if reason < 0:
        raise RuntimeError(f"dual_solution: the linear solve failed (KSP reason {reason}{info})")
    return z


def _into(u: fem.Function, plate) -> fem.Function:
    """A mixed (w, Phi) Function interpolated, field by field, into ``plate``'s mixed space
    (the same mesh)."""
    out = fem.Function(plate.W)
    for i, (V, dofs) in enumerate(plate.V):
        f = fem.Function(V)
        f.interpolate(u.sub(i).collapse())
        out.x.array[dofs] = f.x.array
    out.x.scatter_forward()
    return out


def _enriched(plate):
    """The same plate one polynomial degree higher (the dual's space of the weights)."""
    from fvk_dolfinx.plate import FvKPlate

    return FvKPlate(plate.geometry, plate.material, plate.defects, edges=plate.edge_kinds,
                    pins=plate.pins, degree=plate.degree + 1, strength=plate.lam,
                    petsc_options=plate.petsc_options,
                    options_prefix=plate.options_prefix + "enriched_")


def _goal_values(plate, state) -> tuple[np.ndarray, float]:
    """Dual-weighted residual of the goal max|w| per owned cell, and its signed global sum.

    ``J(u) - J(u_h) = -F(u_h)[z - I_h z]`` to first order, with z the dual state of
    ``sign w(x*)`` (x*: the peak of the state's w), approximated on the plate one degree
    higher, and I_h its interpolant on the plate's own space; ``F(u_h)[(z - I_h z) chi_K]``
    is the part of cell K (a DG0 test function splits the facet terms between their cells;
    point sources go to the cells that hold them).
    """
    state = _as_state(plate, state)
    point = state.peak_deflection()[1]
    sign = 1.0 if state.evaluate("deflection", [point])[0] >= 0 else -1.0
    rich = _enriched(plate)
    try:
        z = dual_solution(rich, type(state)(rich, _into(state.u, rich), state.lam), point, sign)
        weight = fem.Function(rich.W)
        weight.x.array[:] = z.x.array - _into(_into(z, plate), rich).x.array
        v = ufl.TestFunction(plate.W)
        residual = ufl.derivative(plate.Pi, plate.evaluation_point, v)
        plate.set_state(state.u.x.petsc_vec, state.lam)
        values = _per_cell(plate, lambda v0: ufl.replace(residual, {v: weight * v0}))
        for source in plate.point_sources:
            index = source.V.component()[0]
            cells = owned_cells_containing_exactly(plate.mesh, source.points)
            counts = points_found(plate.comm, cells)
            for k, point_cells in enumerate(cells):
                one = PointSource(rich.W.sub(index), source.points[k:k + 1],
                                  values=state.lam * source.values[k:k + 1],
                                  gradients=state.lam * source.gradients[k:k + 1])
                share = one.evaluate(weight) / counts[k]
                for cell in point_cells:
                    values[cell] += share
    finally:
        rich.destroy()
    estimate = -plate.comm.allreduce(float(values.sum()), op=MPI.SUM)
    return np.abs(values), estimate


def indicator(plate, state=None, kind: str = "residual") -> fem.Function:
    """The error indicator per cell (a DG0 Function) at a state of the plate.

    Args:
        plate: an :class:`fvk_dolfinx.plate.FvKPlate`.
        state: an FvKState of it (default: the plate's current state ``plate.u``).
        kind: "residual" (energy norm, the module docstring), "residual_h1" (each eta_K^2
            times h_K^2, an H1-type weighting), or "max_deflection": goal oriented, the dual
            weighted residual of ``max|w|`` (:func:`dual_solution` on the plate one degree
            higher). The goal-oriented one is the one for max|w| next to an edge dislocation,
            whose energy norm diverges at the core: the energy indicator marks only the core
            there, while the dual weights measure how much the goal feels each cell's residual.

    Returns:
        DG0 Function: for the energy kinds ``eta2`` with ``eta2[K] = eta_K^2`` (energy units,
        at the strength lam of the state), whose owned values sum to the global ``eta^2``;
        for "max_deflection" ``eta_goal`` with ``|F(u_h)[(z - I_h z) chi_K]|`` (the units of
        w) and an attribute ``estimate``, the signed estimate of ``max|w|_exact - max|w|_h``
        (docs/VALIDATION.md: its effectivity on edge1). :func:`total` gives the global
        estimate of either. Collective.
    """
    if kind not in INDICATORS:
        raise ValueError(f"indicator {kind!r} is not known; allowed: {', '.join(INDICATORS)}")
    if kind == "max_deflection":
        values, estimate = _goal_values(plate, state)
    else:
        values = _primal_values(plate, state)
        if kind == "residual_h1":
            values *= _cell_values(plate.cell_size) ** 2
    DG0 = fem.functionspace(plate.mesh, ("DG", 0))
    eta2 = fem.Function(DG0, name="eta_goal" if kind == "max_deflection" else "eta2")
    eta2.x.array[DG0.dofmap.list[: len(values), 0]] = values
    eta2.x.scatter_forward()
    if kind == "max_deflection":
        eta2.estimate = estimate
    return eta2


def total(eta2: fem.Function) -> float:
    """The global estimate (collective): ``eta = sqrt(sum_K eta_K^2)`` of an energy kind, the
    sum of the goal-oriented one's ``|F(u_h)[(z - I_h z) chi_K]|`` (a bound of the goal's
    error, above the signed ``estimate`` by the cancellations between cells)."""
    n_owned = eta2.function_space.dofmap.index_map.size_local
    comm = eta2.function_space.mesh.comm
    s = comm.allreduce(float(eta2.x.array[:n_owned].sum()), op=MPI.SUM)
    return float(s if eta2.name == "eta_goal" else np.sqrt(s))


def dorfler_mark(eta2: fem.Function, fraction: float) -> np.ndarray:
    """Dörfler (bulk) marking: the owned cells of largest eta_K^2 whose sum is >= fraction of
    the total, as local cell indices (collective; the same global set on any number of ranks).

    The threshold t (mark eta_K^2 >= t) is found by bisection on global sums, so no rank needs
    the others' values.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction = {fraction!r} is not allowed; Dörfler's parameter must be "
                         "in (0, 1]")
    comm = eta2.function_space.mesh.comm
    values = np.maximum(_cell_values(eta2), 0.0)  # per owned cell
    goal = fraction * comm.allreduce(float(values.sum()), op=MPI.SUM)
    lo, hi = 0.0, comm.allreduce(float(values.max(initial=0.0)), op=MPI.MAX)
    for _ in range(60):  # invariant: marking eta2 >= lo reaches the goal
        mid = 0.5 * (lo + hi)
        if comm.allreduce(float(values[values >= mid].sum()), op=MPI.SUM) >= goal:
            lo = mid
        else:
            hi = mid
    return np.flatnonzero(values >= lo).astype(np.int32)


# --- refinement -------------------------------------------------------------------------------


def _coordinate_mesh(order: int) -> ufl.Mesh:
    return ufl.Mesh(basix.ufl.element("Lagrange", "triangle", order, shape=(2,)))


def _gather(geometry: Geometry, marked: np.ndarray):
    """Rank 0: the global cells (vertex ids, node coordinates, tag, marker) and tagged facets."""
    msh = geometry.mesh
    tdim = msh.topology.dim
    n_owned = msh.topology.index_map(tdim).size_local
    gids = msh.geometry.input_global_indices
    nodes = msh.geometry.dofmap[:n_owned]
    tag = np.full(n_owned, -1, dtype=np.int32)
    ct = geometry.cell_tags
    if ct is not None:
        keep = ct.indices < n_owned
        tag[ct.indices[keep]] = ct.values[keep]
    flag = np.zeros(n_owned, dtype=bool)
    flag[marked] = True
    ft = geometry.facet_tags
    n_owned_f = msh.topology.index_map(tdim - 1).size_local
    keep = ft.indices < n_owned_f
    fnodes = compat.entities_to_geometry(msh, 1, ft.indices[keep])[:, :2]
    local = (gids[nodes[:, :3]], msh.geometry.x[nodes][:, :, :2], tag, flag,
             np.sort(gids[fnodes], axis=1), ft.values[keep])
    parts = msh.comm.gather(local, root=0)
    if msh.comm.rank != 0:
        return None
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(6))


def _serial_mesh(vertex_ids, coords):
    """The straight (P1) skeleton on COMM_SELF, and the input cell of each of its cells."""
    ids, cells = np.unique(vertex_ids, return_inverse=True)
    cells = cells.reshape(-1, 3).astype(np.int64)
    x = np.zeros((len(ids), 2))
    x[cells.ravel()] = coords[:, :3].reshape(-1, 2)
    skeleton = dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, x=x, e=_coordinate_mesh(1))
    return skeleton, ids


def _serial_tags(skeleton, ids, cell_tag, facet_keys, facet_values):
    """Cell and facet MeshTags of the serial skeleton from the gathered data."""
    tdim = 2
    input_cell = skeleton.topology.original_cell_index
    n = len(input_cell)
    have = cell_tag[input_cell] >= 0
    ct = dolfinx.mesh.meshtags(skeleton, tdim, np.arange(n, dtype=np.int32)[have],
                               cell_tag[input_cell][have])
    skeleton.topology.create_entities(tdim - 1)
    skeleton.topology.create_connectivity(tdim - 1, tdim)
    nf = skeleton.topology.index_map(tdim - 1).size_local
    fnodes = compat.entities_to_geometry(skeleton, 1, np.arange(nf, dtype=np.int32))
    # skeleton node -> its input node i -> the gathered (global) vertex id ids[i]
    keys = np.sort(ids[skeleton.geometry.input_global_indices[fnodes]], axis=1)
    base = int(ids.max()) + 1  # a facet's key: its two vertex ids as one integer
    code, tagged = keys[:, 0] * base + keys[:, 1], facet_keys[:, 0] * base + facet_keys[:, 1]
    order = np.argsort(tagged)
    pos = np.minimum(np.searchsorted(tagged[order], code), max(len(tagged) - 1, 0))
    found = np.flatnonzero(tagged[order][pos] == code) if len(tagged) else np.zeros(0, int)
    ft = dolfinx.mesh.meshtags(skeleton, tdim - 1, found.astype(np.int32),
                               facet_values[order][pos[found]].astype(np.int32))
    return ct, ft


def _curved_nodes(skeleton, fine, parent, parent_nodes) -> tuple[np.ndarray, np.ndarray]:
    """Order-2 cells (DOLFINx node order) and node coordinates of the refined mesh.

    Each child node (vertex or edge midpoint of the straight child) is placed by the quadratic
    map of its parent cell, evaluated at the node's reference coordinates in the straight parent.
    """
    element = basix.create_element(basix.ElementFamily.P, basix.CellType.triangle, 2,
                                   basix.LagrangeVariant.equispaced)
    fine.topology.create_entities(1)
    c2e = fine.topology.connectivity(2, 1)
    n_cells = fine.topology.index_map(2).size_local
    n_vertices = len(fine.geometry.x)
    xc = fine.geometry.x[fine.geometry.dofmap][:, :, :2]  # (cells, 3, 2) straight children
    mid = 0.5 * (xc[:, [1, 0, 0]] + xc[:, [2, 2, 1]])  # midpoints of edges (1,2), (0,2), (0,1)
    straight = np.concatenate([xc, mid], axis=1)  # (cells, 6, 2)
    p = parent_nodes[parent]  # (cells, 6, 2): the curved parents' nodes
    x0, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]  # straight parents
    J = np.stack([e1, e2], axis=2)  # (cells, 2, 2)
    X = np.linalg.solve(J[:, None], (straight - x0[:, None])[..., None])[..., 0]
    phi = element.tabulate(0, X.reshape(-1, 2))[0, :, :, 0].reshape(n_cells, 6, 6)
    curved = np.einsum("cqk,ckd->cqd", phi, p)
    edges = c2e.array.reshape(n_cells, 3)
    cells = np.concatenate([fine.geometry.dofmap, n_vertices + edges], axis=1).astype(np.int64)
    x = np.zeros((n_vertices + fine.topology.index_map(1).size_local, 2))
    x[cells.ravel()] = curved.reshape(-1, 2)
    return cells, x


def _project_boundary(fine, cells, x, order, boundary) -> None:
    """Move the refined mesh's boundary nodes (vertices, and midpoints if curved) by
    ``boundary`` (x (n, 2) -> points on the true boundary), in place."""
    fine.topology.create_connectivity(1, 2)
    exterior = dolfinx.mesh.exterior_facet_indices(fine.topology)
    nodes = [compat.entities_to_geometry(fine, 1, exterior).ravel()]
    if order == 2:
        e_of, c2e = fine.topology.connectivity(1, 2), fine.topology.connectivity(2, 1)
        for f in exterior:
            c = e_of.links(f)[0]
            nodes.append(cells[c, 3 + list(c2e.links(c)).index(f)].reshape(1))
    nodes = np.unique(np.concatenate(nodes))
    x[nodes] = np.asarray(boundary(x[nodes]), dtype=float).reshape(-1, 2)


def circle_projection(centre=(0.0, 0.0), radius: float = 1.0) -> Callable:
    """The ``boundary`` map of :func:`refine_geometry` for a disc: radial projection."""
    c = np.asarray(centre, dtype=float)[:2]

    def project(x):
        d = x - c
        return c + radius * d / np.linalg.norm(d, axis=1)[:, None]

    return project


def _refine_on_root(data, order, boundary=None):
    """Rank 0: the refined mesh as (cells, x, cell tags per cell, tagged facets' nodes, values)."""
    vertex_ids, coords, cell_tag, flag, facet_keys, facet_values = data
    skeleton, ids = _serial_mesh(vertex_ids, coords)
    ct, ft = _serial_tags(skeleton, ids, cell_tag, facet_keys, facet_values)
    input_cell = skeleton.topology.original_cell_index
    skeleton.topology.create_entities(1)
    c2e = skeleton.topology.connectivity(2, 1)
    marked = np.flatnonzero(flag[input_cell])
    edges = np.unique(c2e.array.reshape(-1, 3)[marked].ravel())
    fine, parent, parent_facet = dolfinx.mesh.refine(
        skeleton, edges.astype(np.int32), partitioner=None,
        option=dolfinx.mesh.RefinementOption.parent_cell_and_facet)
    fine.topology.create_entities(1)
    ct1 = dolfinx.mesh.transfer_meshtag(ct, fine, parent)
    ct1_values = np.full(fine.topology.index_map(2).size_local, -1, dtype=np.int32)
    ct1_values[ct1.indices] = ct1.values
    ft1 = dolfinx.mesh.transfer_meshtag(ft, fine, parent, parent_facet)
    if order == 1:
        cells, x = fine.geometry.dofmap.astype(np.int64), fine.geometry.x[:, :2]
    else:
        # refine's parent array is in the order of the cells before create_mesh reordered them
        # (transfer_meshtag accounts for it): index it by the refined cells' input order.
        parent = parent[fine.topology.original_cell_index]
        cells, x = _curved_nodes(skeleton, fine, parent, coords[input_cell])
    if boundary is not None:
        x = np.array(x, dtype=float)
        _project_boundary(fine, cells, x, order, boundary)
    fine.topology.create_connectivity(1, 2)
    fnodes = compat.entities_to_geometry(fine, 1, ft1.indices)  # vertex nodes (P1 skeleton)
    if order == 2:
        e_of = fine.topology.connectivity(1, 2)
        c2e = fine.topology.connectivity(2, 1)
        mids = []
        for f in ft1.indices:
            c = e_of.links(f)[0]
            mids.append(cells[c, 3 + list(c2e.links(c)).index(f)])
        fnodes = np.column_stack([fnodes, np.array(mids, dtype=np.int64).reshape(-1)])
    return cells, x, ct1_values, fnodes.astype(np.int64), ft1.values.astype(np.int32)


def _distribute(comm, order, root_data):
    """Every rank: the refined mesh distributed (shared-facet ghosts) with its tags."""
    nn = 3 if order == 1 else 6
    if comm.rank == 0:
        cells, x, cell_values, fnodes, fvalues = root_data
    else:
        cells, x = np.zeros((0, nn), np.int64), np.zeros((0, 2))
        cell_values, fvalues = np.zeros(0, np.int32), np.zeros(0, np.int32)
        fnodes = np.zeros((0, nn // 2), np.int64)
    # Keywords: 0.11 swapped the positions of x and e.
    mesh = dolfinx.mesh.create_mesh(comm, cells, x=x, e=_coordinate_mesh(order),
                                    partitioner=compat.shared_facet_partitioner())
    tagged = cell_values >= 0
    tags = []
    for dim, entities, values in ((2, cells[tagged], cell_values[tagged]), (1, fnodes, fvalues)):
        local, local_values = dolfinx.io.distribute_entity_data(mesh, dim, entities, values)
        mesh.topology.create_connectivity(dim, 0)
        mesh.topology.create_connectivity(dim, 2)
        tags.append(dolfinx.mesh.meshtags_from_entities(
            mesh, dim, dolfinx.graph.adjacencylist(local), local_values.astype(np.int32)))
    return mesh, tags[0], tags[1]


def refine_geometry(geometry: Geometry, marked: np.ndarray | None = None,
                    boundary: Callable | None = None) -> Geometry:
    """The Geometry with the marked cells bisected (all cells if None), tags and names kept.

    Args:
        geometry: a :class:`fvk_dolfinx.geometry.Geometry`, order 1 or 2.
        marked: local indices of owned cells to refine (e.g. from :func:`dorfler_mark`); the
            Plaza algorithm refines their edges and closes the refinement conformingly.
        boundary: optional map ``x (n, 2) -> (n, 2)`` onto the true boundary (e.g.
            :func:`circle_projection`): the boundary nodes of the refined mesh are moved by it,
            so that refinement also refines the boundary's geometry (without it, new boundary
            nodes stay on the coarse mesh's boundary: the geometric error stays that of the
            first mesh).

    Returns:
        A new Geometry (distributed again, ghosted by shared facets) with the same regions,
        edges, curves and points (still vertices). Collective.
    """
    msh = geometry.mesh
    order = msh.geometry.cmap.degree
    if order not in (1, 2):
        raise ValueError(f"refine_geometry: geometric order {order} is not supported (1 or 2)")
    n_owned = msh.topology.index_map(msh.topology.dim).size_local
    marked = np.arange(n_owned, dtype=np.int32) if marked is None else np.asarray(marked)
    if len(marked) and (marked.min() < 0 or marked.max() >= n_owned):
        raise ValueError(f"marked cells must be owned local cells in [0, {n_owned})")
    data = _gather(geometry, marked)
    root, error = None, None
    if msh.comm.rank == 0:
        try:
            root = _refine_on_root(data, order, boundary)
        except Exception as e:  # raised on every rank below, not left waiting in create_mesh
            error = f"{type(e).__name__}: {e}"
    error = msh.comm.bcast(error, root=0)
    if error is not None:
        raise RuntimeError(f"refine_geometry: the refinement on rank 0 failed: {error}")
    mesh, cell_tags, facet_tags = _distribute(msh.comm, order, root)
    meta = {"regions": dict(geometry.regions), "edges": dict(geometry.edges),
            "curves": dict(geometry.curves), "points": dict(geometry.points)}
    return _make_geometry(msh.comm, mesh, cell_tags, facet_tags, meta)


# --- state transfer and the loop ---------------------------------------------------------------


def transfer_state(source, plate) -> fem.Function:
    """A state (FvKState or Function of another plate's mixed space) interpolated onto
    ``plate``'s mixed space, field by field (the Newton start after a refinement)."""
    u_old = source.u if hasattr(source, "u") else source
    W_old = u_old.function_space
    out = fem.Function(plate.W, name="transferred")
    for i in range(2):
        V_new, dofs_new = plate.V[i]
        V_old, dofs_old = compat.collapse(W_old.sub(i))
        f_old = fem.Function(V_old)
        f_old.x.array[:] = u_old.x.array[dofs_old]
        f_new = fem.Function(V_new)
        n_cells = V_new.mesh.topology.index_map(2).size_local
        cells = np.arange(n_cells, dtype=np.int32)
        # padding: boundary nodes projected onto the true boundary may lie just outside the
        # old mesh (by the old chords' sagitta); the padded search still finds their cells.
        data = fem.create_interpolation_data(V_new, V_old, cells, padding=1e-6)
        f_new.interpolate_nonmatching(f_old, cells, data)
        f_new.x.scatter_forward()
        out.x.array[dofs_new] = f_new.x.array
    return out


@dataclass
class AdaptStep:
    """One step of :func:`adapt`: the mesh, plate and state, the estimate and the cost."""

    geometry: Geometry
    plate: Any
    state: Any
    eta: float
    dofs: int
    cells: int
    seconds: float
    extra: dict = field(default_factory=dict)


def _default_solve(plate, start):
    return plate.solve(initial=start)


def adapt(geometry: Geometry, make_plate: Callable, *, steps: int = 5, fraction: float = 0.5,
          max_dofs: int | None = None, solve: Callable | None = None,
          kind: str = "residual", boundary: Callable | None = None,
          log: Callable | None = None, first: tuple | None = None,
          transfer: bool = True) -> list[AdaptStep]:
    """Solve, estimate, mark (Dörfler), refine; repeat.

    Args:
        geometry: the starting Geometry (order 1 or 2).
        make_plate: ``geometry -> FvKPlate`` (the same problem on any mesh).
        steps: number of solves (>= 1); the last mesh is not refined further.
        fraction: Dörfler's parameter theta in (0, 1]: the marked cells carry at least this
            fraction of eta^2.
        max_dofs: stop before a solve whose mesh would have more unknowns than this.
        solve: ``(plate, start) -> FvKState``, start None on the first mesh, else the previous
            state interpolated (a Function of the new plate's mixed space); default
            ``plate.solve(initial=start)`` (from zero, then from the transferred state: the
            buckled state stays buckled).
        kind: the indicator (see :data:`INDICATORS`).
        boundary: the boundary map of :func:`refine_geometry` (e.g. for a disc).
        log: a callable taking a line (rank 0 prints it), e.g. ``print``.
        first: optional ``(plate, state)`` already solved on ``geometry``: step 0 uses it
            instead of making and solving a plate.
        transfer: interpolate the previous state onto each new mesh as ``start`` (False: start
            None on every mesh, for a linear problem such as a flat state).

    Returns:
        The steps, coarsest first. Collective.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps = {steps!r} is not allowed; it must be an integer >= 1")
    if max_dofs is not None and not max_dofs > 0:
        raise ValueError(f"max_dofs = {max_dofs!r} is not allowed; it must be > 0")
    if kind not in INDICATORS:
        raise ValueError(f"indicator {kind!r} is not known; allowed: {', '.join(INDICATORS)}")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction = {fraction!r} is not allowed; Dörfler's parameter must be "
                         "in (0, 1]")
    solve = solve or _default_solve
    comm = geometry.comm
    out: list[AdaptStep] = []
    start = None
    for k in range(int(steps)):
        t0 = time.perf_counter()
        plate = first[0] if first is not None and k == 0 else make_plate(geometry)
        dofs = plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs
        if max_dofs is not None and dofs > max_dofs and out:
            break
        if start is not None:
            start = transfer_state(start, plate) if transfer else None
        state = first[1] if first is not None and k == 0 else solve(plate, start)
        eta2 = indicator(plate, state, kind)
        cells = geometry.mesh.topology.index_map(2).size_global
        step = AdaptStep(geometry, plate, state, total(eta2), dofs, cells,
                         time.perf_counter() - t0)
        out.append(step)
        if log is not None and comm.rank == 0:
            log(f"adapt step {k}: {dofs} unknowns, {cells} cells, eta = {step.eta:.4e}, "
                f"{step.seconds:.2f} s")
        if k == steps - 1:
            break
        t1 = time.perf_counter()
        geometry = refine_geometry(geometry, dorfler_mark(eta2, fraction), boundary)
        step.seconds += time.perf_counter() - t1
        start = state
    return out


def refine_case(case, geometry: Geometry, plate, state, log: Callable | None = None):
    """The ``[refinement]`` table of a case: from its solved (plate, state) on the case's mesh,
    mark and refine ``steps - 1`` times (Newton from the transferred state on each new mesh);
    returns the last (geometry, plate, state) and the steps' rows (unknowns, cells, eta,
    seconds). A disc's boundary nodes are projected onto its circle (curved or straight mesh).
    """
    from fvk_dolfinx.cases import build_plate

    spec = case.refinement
    boundary = None
    if case.geometry["builder"] == "disc":
        boundary = circle_projection(case.geometry.get("centre", (0.0, 0.0)),
                                     case.geometry.get("radius", 1.0))
    steps = adapt(geometry, lambda g: build_plate(case, g), steps=spec["steps"],
                  fraction=spec["fraction"], max_dofs=spec["max_dofs"], kind=spec["indicator"],
                  boundary=boundary, log=log, first=(plate, state))
    rows = [{"dofs": s.dofs, "cells": s.cells, "eta": s.eta, "seconds": s.seconds}
            for s in steps]
    last = steps[-1]
    return last.geometry, last.plate, last.state, rows
