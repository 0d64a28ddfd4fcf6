"""Meshes graded to the defects: an a-posteriori indicator, Dörfler marking, refinement that
keeps the Geometry's tags and names, and the mark-and-refine loop.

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

Refinement is :func:`fvk_dolfinx.geometry.refine_geometry` (tags and names kept, curved
meshes through their straight skeleton, distributed: no rank gathers the mesh); :func:`adapt`
solves, estimates, marks and refines in turn, the previous state interpolated as Newton's start
(``transfer``), optionally in larger steps (``least``: a minimum share of cells marked; the
loop's cost over its last solve is about r / (r - 1) for a growth r of the unknowns per step,
docs/PERFORMANCE.md) and until a criterion holds (``until``). With ``strategy="remesh"`` it
predicts the mesh instead of bisecting towards it (:func:`predicted_ratios`: the sizes that
equidistribute the estimate to a target, from eta_K ~ h_K^s) and meshes the domain anew with
the package's own builder (``mesher``, a builder with ``mesh_size=``,
:func:`fvk_dolfinx.geometry.size_field`): 2-3 solves instead of Plaza's ~6 halvings towards
a disclination.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import dolfinx
import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem.petsc import set_bc

from fvk_dolfinx import compat, energy
from fvk_dolfinx.geometry import Geometry, refine_geometry, size_field
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.point_sources import PointSource
from fvk_dolfinx.state import FvKState
from fvk_dolfinx.utils import global_max, global_sum

__all__ = ["INDICATORS", "STRATEGIES", "AdaptStep", "adapt", "cell_values", "dorfler_mark",
           "dual_solution", "indicator", "predicted_ratios", "total", "transfer_state"]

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


def _owned_cell_dofs(V: fem.FunctionSpace) -> np.ndarray:
    """The dof of each owned cell of a DG0 space, in cell order (whatever the dof order)."""
    return V.dofmap.list[: V.mesh.topology.index_map(V.mesh.topology.dim).size_local, 0]


def cell_values(f: fem.Function) -> np.ndarray:
    """Values of a DG0 Function per owned cell, in cell order (as :func:`dorfler_mark`'s
    indices)."""
    return f.x.array[_owned_cell_dofs(f.function_space)]


def _point_shares(mesh, points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each point, the owned cells that hold it and each one's share of it (one over the
    global number of cells holding it): the cells and weights of a
    :class:`~fvk_dolfinx.point_sources.PointSource`, read off the unit source in DG0 (whose
    basis is 1 in its cell), so that curved cells are tested exactly as the sources are."""
    DG0 = fem.functionspace(mesh, ("DG", 0))
    dofs = _owned_cell_dofs(DG0)
    out = []
    for point in points:
        vec = PointSource(DG0, point[None, :], values=[1.0]).vector()
        share = vec.getArray(readonly=True)[dofs]
        vec.destroy()
        cells = np.flatnonzero(share).astype(np.int32)
        out.append((cells, share[cells]))
    return out


def _point_terms(plate, eta2: np.ndarray, h: np.ndarray) -> None:
    """Add h^2/s |c|^2 in the owned cells that hold a point value source (c: its value);
    eta2 and h are per cell."""
    stiffness = {0: plate.material.D, 1: 1.0 / plate.material.E}
    for source in plate.point_sources:
        field_index = source.V.component()[0]
        shares = _point_shares(plate.mesh, source.points)
        for c, (cells, _) in zip(source.values, shares):
            eta2[cells] += h[cells] ** 2 / stiffness[field_index] * c**2


def _per_cell(plate, form_of) -> np.ndarray:
    """Values per owned cell of a form linear in a DG0 test function, ``form_of(v)``."""
    V = fem.functionspace(plate.mesh, ("DG", 0))
    vec = fem.assemble_vector(fem.form(form_of(ufl.TestFunction(V))))
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    return vec.array[_owned_cell_dofs(V)]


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
    _point_terms(plate, points, cell_values(plate.cell_size))
    return values + lam**2 * points


def _as_state(plate, state):
    return FvKState(plate, plate.u, plate.lam) if state is None else state


def dual_solution(plate, state, point, sign: float = 1.0) -> fem.Function:
    """The dual (adjoint) state z of the goal ``sign * w(point)``: ``J(u)^T z = sign
    delta_point`` on w's rows, with J Newton's Jacobian at the state (symmetric: the Hessian of
    Pi) and its Dirichlet rows; one factorisation (collective)."""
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
    return FvKPlate(plate.geometry, plate.material, plate.defects, edges=plate.edge_kinds,
                    pins=plate.pins, degree=plate.degree + 1, strength=plate.lam,
                    petsc_options=plate.petsc_options,
                    options_prefix=plate.options_prefix + "enriched_",
                    foundation=plate.foundation, membrane_load=plate.membrane_load)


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
            for k, (cells, share) in enumerate(_point_shares(plate.mesh, source.points)):
                one = PointSource(rich.W.sub(index), source.points[k:k + 1],
                                  values=state.lam * source.values[k:k + 1],
                                  gradients=state.lam * source.gradients[k:k + 1])
                values[cells] += one.evaluate(weight) * share
    finally:
        rich.destroy()
    estimate = -global_sum(plate.comm, float(values.sum()))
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
            values *= cell_values(plate.cell_size) ** 2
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
    s = global_sum(comm, float(eta2.x.array[:n_owned].sum()))
    return float(s if eta2.name == "eta_goal" else np.sqrt(s))


def _threshold(comm, values: np.ndarray, enough: Callable) -> float:
    """The largest t (bisection on global reductions, 60 halvings) with ``enough(values >= t)``
    (a predicate monotone in t, true at t = 0, evaluated collectively)."""
    lo, hi = 0.0, global_max(comm, float(values.max(initial=0.0)))
    for _ in range(60):  # invariant: marking values >= lo is enough
        mid = 0.5 * (lo + hi)
        if enough(values >= mid):
            lo = mid
        else:
            hi = mid
    return lo


def dorfler_mark(eta2: fem.Function, fraction: float, least: float = 0.0) -> np.ndarray:
    """Dörfler (bulk) marking: the owned cells of largest eta_K^2 whose sum is >= fraction of
    the total, as local cell indices (collective; the same global set on any number of ranks).

    Args:
        eta2: the indicator (:func:`indicator`).
        fraction: Dörfler's parameter theta in (0, 1].
        least: the marked cells are at least this fraction of all cells (the largest eta_K^2
            first; 0: Dörfler's set alone). Larger steps for fewer solves: each refinement
            then multiplies the unknowns by about ``1 + 3 least`` or more.

    The thresholds t (mark eta_K^2 >= t) are found by bisection on global sums, so no rank
    needs the others' values.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction = {fraction!r} is not allowed; Dörfler's parameter must be "
                         "in (0, 1]")
    if not 0.0 <= least <= 1.0:
        raise ValueError(f"least = {least!r} is not allowed; it must be in [0, 1]")
    comm = eta2.function_space.mesh.comm
    values = np.maximum(cell_values(eta2), 0.0)  # per owned cell
    goal = fraction * global_sum(comm, float(values.sum()))
    t = _threshold(comm, values, lambda m: global_sum(comm, float(values[m].sum())) >= goal)
    if least > 0.0:
        count = least * global_sum(comm, float(len(values)))
        t = min(t, _threshold(comm, values, lambda m: global_sum(comm, float(m.sum())) >= count))
    return np.flatnonzero(values >= t).astype(np.int32)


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


def _lap(clock: list) -> float:
    """Seconds since the clock's last reading (appended)."""
    clock.append(time.perf_counter())
    return clock[-1] - clock[-2]


def _default_solve(plate, start):
    return plate.solve(initial=start)


# --- predicted meshes (strategy "remesh") -----------------------------------------------------

STRATEGIES = ("refine", "remesh")


def _orders(kind: str, degree: int) -> tuple[float, float, int]:
    """(s, s at point value sources, q): eta_K ~ h_K^s where the solution is smooth (the
    cell's area included: P_p's energy norm is h^(p-1) per unit area, so the energy kind's
    eta_K ~ h^p, the H1 weighting one h more, the goal's primal times dual weights
    h^(2p - 2) times the area h^2), h_K^1 (times h) in a cell holding a point value source
    (its term h^2/s |c|^2, the module docstring); the estimate is (sum eta_K^q)^(1/q)."""
    if kind == "residual":
        return degree, 1.0, 2
    if kind == "residual_h1":
        return degree + 1, 2.0, 2
    return 2 * degree, 2 * degree, 1


def _source_cells(plate) -> np.ndarray:
    """The owned cells that hold a point source of the plate (a defect's point)."""
    cells = [c for source in plate.point_sources
             for c, _ in _point_shares(plate.mesh, source.points)]
    return np.unique(np.concatenate(cells)) if cells else np.zeros(0, dtype=np.int64)


def _bisect_log(comm, lo: float, hi: float, too_big: Callable) -> float:
    """The t in [lo, hi] (bisection on log t, 60 halvings; ``too_big`` collective and monotone:
    false at lo, true at hi) where ``too_big`` turns true."""
    a, b = np.log(lo), np.log(hi)
    for _ in range(60):
        mid = 0.5 * (a + b)
        if too_big(float(np.exp(mid))):
            b = mid
        else:
            a = mid
    return float(np.exp(a))


def predicted_ratios(plate, eta2: fem.Function, kind: str, tol: float, *, growth: float = 8.0,
                     order: float | None = None, point_order: float | None = None,
                     clamp: tuple[float, float] = (1e-3, 4.0)) -> tuple[np.ndarray, float]:
    """The new size over the old per owned cell that equidistributes the estimate to ``tol``.

    With eta_K ~ h_K^s (s: ``order``, ``point_order`` in the cells that hold a point source;
    defaults for P_p: p, p + 1, 2p for "residual", "residual_h1", "max_deflection", and 1, 2,
    2p at a point source), a cell resized by
    ``rho_K = (t / eta_K)^(1/s)`` splits into rho_K^-2 cells of estimate t each, so the new
    mesh has ``N(t) = sum_K rho_K^-2`` cells and the estimate ``(N(t) t^q)^(1/q)``; t is the
    target per cell where that equals ``tol`` (all eta_K equal: the equidistributed mesh), or,
    if that mesh would have more than ``growth`` times the cells, where ``N(t)`` is that many
    (a smaller step, whose solve predicts the next one better). rho is clamped to ``clamp``.

    Returns:
        (rho per owned cell, the predicted estimate of the new mesh). Collective.
    """
    s, s_point, q = _orders(kind, plate.degree)
    s = np.full(len(cell_values(eta2)), float(order or s))
    s[_source_cells(plate)] = float(point_order or s_point)
    eta = np.maximum(cell_values(eta2), 0.0)
    eta = np.sqrt(eta) if q == 2 else eta
    eta = np.maximum(eta, 1e-300)
    comm = plate.comm

    def rho(t):
        return np.clip((t / eta) ** (1.0 / s), *clamp)

    def cells(t):
        return global_sum(comm, float(np.sum(rho(t) ** -2.0)))

    def estimate(t):
        r = rho(t)
        return global_sum(comm, float(np.sum((eta * r**s) ** q * r**-2.0))) ** (1.0 / q)

    hi = global_max(comm, float(eta.max(initial=0.0)))
    t = _bisect_log(comm, hi * 1e-30, hi, lambda t: estimate(t) > tol)
    n_old = global_sum(comm, float(len(eta)))
    if cells(t) > growth * n_old:
        t = _bisect_log(comm, t, hi, lambda t: cells(t) < growth * n_old)
    return rho(t), estimate(t)


def _check_remesh(strategy, mesher, tol, growth, safety, least, deep) -> None:
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy {strategy!r} is not known; allowed: {', '.join(STRATEGIES)}")
    if strategy == "refine":
        return
    if not callable(mesher):
        raise ValueError("strategy 'remesh' needs mesher: a callable SizeField -> Geometry "
                         "(a builder with mesh_size=, e.g. lambda m: disc(comm, h=0.2, "
                         "mesh_size=m))")
    if tol is None or not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol = {tol!r} is not allowed; strategy 'remesh' needs a positive "
                         "target of the estimate")
    if not (np.isfinite(growth) and growth > 1.0):
        raise ValueError(f"growth = {growth!r} is not allowed; it must be > 1")
    if not 0.0 < safety <= 1.0:
        raise ValueError(f"safety = {safety!r} is not allowed; it must be in (0, 1]")
    if least or deep:
        raise ValueError("least and deep are options of strategy 'refine' (Plaza bisection), "
                         "not of 'remesh'")


# --- the loop ---------------------------------------------------------------------------------


def _advance(strategy, geometry, plate, eta2, kind, fraction, least, deep, boundary, remesh):
    """The next Geometry: Dörfler's set bisected, or the domain remeshed to the predicted
    sizes (``remesh``: mesher, tol, growth, order, point_order)."""
    if strategy == "refine":
        twice = dorfler_mark(eta2, deep) if deep > 0.0 else None
        return refine_geometry(geometry, dorfler_mark(eta2, fraction, least), boundary, twice)
    mesher, tol, options = remesh
    ratios, _ = predicted_ratios(plate, eta2, kind, tol, **options)
    return mesher(size_field(geometry, ratios))


def adapt(geometry: Geometry, make_plate: Callable, *, steps: int = 5, fraction: float = 0.5,
          max_dofs: int | None = None, solve: Callable | None = None,
          kind: str = "residual", boundary: Callable | None = None,
          log: Callable | None = None, first: tuple | None = None,
          transfer: bool = True, least: float = 0.0, deep: float = 0.0,
          until: Callable | None = None, strategy: str = "refine",
          mesher: Callable | None = None, tol: float | None = None, growth: float = 8.0,
          safety: float = 0.8, order: float | None = None,
          point_order: float | None = None) -> list[AdaptStep]:
    """Solve, estimate, mark (Dörfler) and refine, or remesh to a predicted size; repeat.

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
        least: mark at least this fraction of the cells (:func:`dorfler_mark`): fewer, larger
            steps, so that the loop costs little more than its last solve.
        deep: refine twice (h / 4) the Dörfler set of this fraction of eta^2 (0: none; at
            most ``fraction``): the cells that carry most of the estimate, e.g. around a point
            singularity, whose grading then needs half the solves.
        until: optional ``step -> bool``: stop after the first step where it is true (e.g. an
            error below a target; its own time is not counted in the step's seconds).
        strategy: "refine" (Plaza bisection of Dörfler's set, the default) or "remesh": the
            domain meshed anew by ``mesher`` to the sizes :func:`predicted_ratios` gives for
            the estimate ``safety * tol`` (at most ``growth`` times the cells per step); the
            loop stops at an estimate <= ``tol``. ``order``, ``point_order``: its exponents
            of eta_K in h_K (defaults from the kind and the degree).
        mesher: ``SizeField -> Geometry`` for "remesh": the package's builder of the same
            domain with ``mesh_size=`` (the same tags, names and curved cells as a fresh mesh;
            :func:`fvk_dolfinx.geometry.size_field`).

    Returns:
        The steps, coarsest first; each step's ``extra`` holds the seconds of its phases
        ("plate", "transfer", "solve", "indicator", "refine": the refinement or the remeshing).
        Collective.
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
    if not 0.0 <= deep <= fraction:
        raise ValueError(f"deep = {deep!r} is not allowed; it must be in [0, fraction]")
    _check_remesh(strategy, mesher, tol, growth, safety, least, deep)
    remesh = (mesher, None if tol is None else safety * tol,
              {"growth": growth, "order": order, "point_order": point_order})
    solve = solve or _default_solve
    out: list[AdaptStep] = []
    start = None
    for k in range(int(steps)):
        clock = [time.perf_counter()]
        plate = first[0] if first is not None and k == 0 else make_plate(geometry)
        dofs = plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs
        if max_dofs is not None and dofs > max_dofs and out:
            break
        phases = {"plate": _lap(clock)}
        if start is not None:
            start = transfer_state(start, plate) if transfer else None
        phases["transfer"] = _lap(clock)
        state = first[1] if first is not None and k == 0 else solve(plate, start)
        phases["solve"] = _lap(clock)
        eta2 = indicator(plate, state, kind)
        phases["indicator"] = _lap(clock)
        cells = geometry.mesh.topology.index_map(2).size_global
        step = AdaptStep(geometry, plate, state, total(eta2), dofs, cells,
                         clock[-1] - clock[0], phases)
        out.append(step)
        if log is not None and geometry.comm.rank == 0:
            log(f"adapt step {k}: {dofs} unknowns, {cells} cells, eta = {step.eta:.4e}, "
                f"{step.seconds:.2f} s")
        if (k == steps - 1 or (until is not None and until(step))
                or (strategy == "remesh" and step.eta <= tol)):
            break
        clock.append(time.perf_counter())
        geometry = _advance(strategy, geometry, plate, eta2, kind, fraction, least, deep,
                            boundary, remesh)
        phases["refine"] = _lap(clock)
        step.seconds += phases["refine"]
        start = state
    return out
