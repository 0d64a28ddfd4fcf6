"""Linear buckling of a flat state, and ways onto the buckled branches (docs/theory.md,
"Solving and stability").

With no bending source the flat state ``w = 0`` solves every case; its Airy function is the
linear membrane solution ``lam Phi_1`` when every source is linear in the strength ``lam``
(point disclinations, edge dislocations, stretching growth). There the Hessian of Pi is block
diagonal and its w-block is

    H_ww(lam) = K_b + lam K_g,    K_g = H_ww(Phi_1) - H_ww(0),

with K_b the CIP bending stiffness and K_g the geometric stiffness of the unit-strength stress
``cof(Hess Phi_1)`` (the coupling ``1/2 int cof(Hess Phi) grad w . grad w`` with its facet
terms). Both are taken from the plate's own assembled Jacobian, so they are the matrices the
Newton and continuation solvers see. The flat state loses stability where ``K_b + lam K_g``
becomes singular: with ``K_b`` symmetric positive definite (rigid modes pinned) that is the
symmetric-definite pencil

    K_g x = theta K_b x,    lam = -1 / theta,

i.e. shift-and-invert of ``(K_b, -K_g)`` at 0. Positive critical strengths are the negative
theta, the most negative first. SLEPc (Krylov–Schur, B = K_b factored by MUMPS) in serial and
in parallel, or dense LAPACK (`method="dense"`, small meshes, a check).

The number of critical strengths in (0, lam) is the number of unstable directions of the flat
state at lam; :func:`critical_strength` and ``plate.stability`` are independent routes to it.

:func:`buckling_modes` gives the unstable (or softest, or nearest-zero) eigenpairs of the
reduced Hessian of any state.

:func:`buckled_state` starts Newton from the flat state plus a multiple of a buckling mode
(both signs), which lands on the pitchfork's buckled branches; :func:`mode_start` gives the
same direction as a continuation start at the critical point.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from petsc4py import PETSc

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx.continuation import PathStart
from fvk_dolfinx.solvers.la import push_options
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.state import FvKState
from fvk_dolfinx.utils import bounding_box, global_max, global_min, global_sum, owned_subspace_dofs

__all__ = [
    "BucklingResult",
    "FlatStateError",
    "buckled_state",
    "buckling_mode",
    "buckling_modes",
    "critical_strength",
    "fix_mode_sign",
    "flat_state",
    "mode_start",
]


class FlatStateError(ValueError):
    """The plate has no flat state ``w = 0`` linear in the strength (e.g. a bending source)."""


@dataclasses.dataclass
class BucklingResult:
    """Critical strengths of a flat state and their modes.

    Attributes:
        lam: the critical strength of the requested sign nearest 0 (``strengths[0]``).
        mode: its buckling mode, a Function of the deflection space, ``max |w| = 1`` with the
            largest-magnitude value positive (sign rule: :func:`fix_mode_sign`).
        strengths: the critical strengths found, nearest 0 first (all of one sign).
        modes: their modes (normalised as ``mode``).
        airy: the flat Airy function at unit strength, ``Phi_1`` (Function of the Airy space).
        theta: the pencil's eigenvalues ``-1/strengths``.
    """

    lam: float
    mode: fem.Function
    strengths: np.ndarray
    modes: list[fem.Function]
    airy: fem.Function
    theta: np.ndarray

    def count_below(self, lam: float) -> int:
        """How many of the computed critical strengths lie strictly between 0 and lam."""
        return int(np.count_nonzero((self.strengths / lam > 0) & (np.abs(self.strengths)
                                                                   < abs(lam))))


# ------------------------------------------------------------------------------------------------
# Small helpers
# ------------------------------------------------------------------------------------------------
def _owned_w_dofs(plate) -> tuple[np.ndarray, np.ndarray]:
    """(local, global) indices in W of the owned deflection dofs."""
    V, dofs = plate.V[0]
    return owned_subspace_dofs(plate.W, V, dofs)


def _jacobian_at(plate, x: PETSc.Vec, lam: float) -> PETSc.Mat:
    J = plate.create_jacobian()
    plate.jacobian(x, lam, J)
    return J


def _norm_inf(comm, v: np.ndarray) -> float:
    return global_max(comm, float(np.max(np.abs(v), initial=0.0)))


# ------------------------------------------------------------------------------------------------
# The flat state
# ------------------------------------------------------------------------------------------------
def _flat_unit(plate) -> PETSc.Vec:
    """The flat state at unit strength, ``(0, Phi_1)``, by one linear solve; checks linearity.

    Raises FlatStateError when w = 0 is not a solution (a bending source) or when the
    residual is not affine in the strength (then Phi is not lam Phi_1). The plate's ``u`` and
    ``lam`` are left as they were.
    """
    zero = plate.create_state()
    zero.set(0.0)
    F0, F1, F2 = (plate.create_residual() for _ in range(3))
    try:
        with plate.preserved():
            plate.residual(zero, 0.0, F0)
            plate.residual(zero, 1.0, F1)
            plate.residual(zero, 2.0, F2)
            _check_flat(plate, F0, F1, F2)
            J = _jacobian_at(plate, zero, 1.0)
            ksp = plate.create_ksp(J, "flat_")
            x = plate.create_state()
            F1.scale(-1.0)
            ksp.solve(F1, x)
            reason = ksp.getConvergedReason()
            ksp.destroy()
            J.destroy()
    finally:
        for v in (zero, F0, F1, F2):
            v.destroy()
    if reason <= 0:
        x.destroy()
        raise RuntimeError(f"the membrane solve failed (KSP reason {reason})")
    x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return x


def _check_flat(plate, F0: PETSc.Vec, F1: PETSc.Vec, F2: PETSc.Vec) -> None:
    """FlatStateError unless the residuals at w = 0 and lam = 0, 1, 2 have no deflection part
    and are affine in lam."""
    comm = plate.comm
    w_local, _ = _owned_w_dofs(plate)
    scale = max(_norm_inf(comm, F1.array_r), 1e-300)
    w_source = max(_norm_inf(comm, F1.array_r[w_local] - F0.array_r[w_local]),
                   _norm_inf(comm, F0.array_r[w_local]))  # F0: a curved substrate's pull
    curvature = _norm_inf(comm, F2.array_r - 2.0 * F1.array_r + F0.array_r)
    if w_source > 1e-12 * scale:
        raise FlatStateError(
            "w = 0 does not solve this plate: a source acts on the deflection (bending "
            "growth, fold line, reference shape, curved substrate; |F_w(0, 1)| = "
            f"{w_source:.3e}), so there "
            "is no flat state and no linear buckling problem; its paths are imperfect "
            "bifurcations: continue them instead")
    if curvature > 1e-10 * scale:
        raise FlatStateError(
            "the flat state is not linear in the strength (a source quadratic in lam: "
            "twist disclination, screw dislocation): the linear buckling problem would not "
            "be exact; locate the loss of stability by continuation instead")


def flat_state(plate, lam: float | None = None):
    """The flat state ``w = 0, Phi = lam Phi_1`` at ``lam`` (default: the plate's strength).

    Computed by one linear membrane solve at unit strength and scaled, so it is exact to
    round-off. Raises FlatStateError if there is no flat state (see :func:`critical_strength`).

    Returns:
        A :class:`~fvk_dolfinx.state.FvKState`. The plate's own state ``u`` and strength
        ``lam`` are left as they were (the next Newton start does not change).
    """
    lam = plate.lam if lam is None else float(lam)
    with plate.preserved():
        x = _flat_unit(plate)
        x.scale(lam)
        F = plate.create_residual()
        plate.residual(x, lam, F)
        residual = F.norm()
        u = fem.Function(plate.W, name="state")
        x.copy(u.x.petsc_vec)
        u.x.scatter_forward()
        for v in (x, F):
            v.destroy()
    return FvKState(plate, u, lam, 1, residual)


# ------------------------------------------------------------------------------------------------
# The eigenproblem
# ------------------------------------------------------------------------------------------------
def _pencil(plate):
    """(K_g, K_b, IS of the w dofs, Phi_1 as a full state vector)."""
    flat = _flat_unit(plate)
    _, w_global = _owned_w_dofs(plate)
    rows = PETSc.IS().createGeneral(w_global.astype(PETSc.IntType), comm=plate.comm)
    zero = plate.create_state()
    zero.set(0.0)
    J0 = _jacobian_at(plate, zero, 0.0)
    J1 = _jacobian_at(plate, flat, 1.0)
    Kb = J0.createSubMatrix(rows, rows)
    Kg = J1.createSubMatrix(rows, rows)
    # Same sparsity (both come from the same compiled form), so the difference is cheap.
    Kg.axpy(-1.0, Kb, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
    for obj in (J0, J1, zero):
        obj.destroy()
    plate.u.x.array[:] = 0.0
    return Kg, Kb, rows, flat


def _dense(comm, M: PETSc.Mat) -> np.ndarray:
    """The global matrix as a dense array on every rank (small matrices only)."""
    n = M.getSize()[0]
    r0, r1 = M.getOwnershipRange()
    local = np.zeros((r1 - r0, n))
    for i in range(r0, r1):
        cols, vals = M.getRow(i)
        local[i - r0, cols] = vals
    return np.vstack(comm.allgather(local))


def _solve_dense(comm, Kg, Kb, nev, sign):
    import scipy.linalg

    theta, X = scipy.linalg.eigh(_dense(comm, Kg), _dense(comm, Kb))
    order = np.argsort(theta) if sign > 0 else np.argsort(-theta)
    order = [i for i in order if sign * theta[i] < 0][:nev]
    r0, r1 = Kb.getOwnershipRange()
    return theta[order], [X[r0:r1, i].copy() for i in order]


def _solve_slepc(comm, Kg, Kb, nev, sign, prefix, eps_options):
    from slepc4py import SLEPc

    defaults = {"eps_tol": 1e-10, "st_ksp_type": "preonly", "st_pc_type": "cholesky",
                "st_pc_factor_mat_solver_type": "mumps"}
    push_options(prefix, defaults | dict(eps_options or {}))
    eps = SLEPc.EPS().create(comm)
    eps.setOptionsPrefix(prefix)
    eps.setOperators(Kg, Kb)
    eps.setProblemType(SLEPc.EPS.ProblemType.GHEP)
    eps.setDimensions(nev=nev, ncv=max(2 * nev + 10, 20))
    eps.setWhichEigenpairs(SLEPc.EPS.Which.SMALLEST_REAL if sign > 0
                           else SLEPc.EPS.Which.LARGEST_REAL)
    eps.getST().setType(SLEPc.ST.Type.SHIFT)  # with shift 0: K_b^-1 K_g, K_b factored
    eps.setFromOptions()
    eps.solve()
    vec = Kb.createVecRight()
    pairs = []
    for i in range(eps.getConverged()):
        theta = eps.getEigenpair(i, vec).real
        if sign * theta < 0:
            pairs.append((theta, vec.array_r.copy()))
    eps.destroy()
    vec.destroy()
    pairs.sort(key=lambda p: sign * p[0])
    pairs = pairs[:nev]
    return np.array([p[0] for p in pairs]), [p[1] for p in pairs]


def _mode_function(plate, local_values: np.ndarray) -> fem.Function:
    V = plate.V[0][0]
    f = fem.Function(V, name="buckling_mode")
    n = V.dofmap.index_map.size_local
    f.x.array[:n] = local_values
    f.x.scatter_forward()
    # Normalise: max |w| = 1, the sign by a rule independent of the partition.
    peak = _norm_inf(plate.comm, f.x.array[:n])
    if peak == 0:
        raise RuntimeError("a buckling mode is zero")
    f.x.array[:] /= peak
    return fix_mode_sign(plate, f)


# A fixed generic function (in coordinates relative to the bounding box): no symmetry of a
# square, a disc or a rectangle maps it to a multiple of itself.
def _generic(plate):
    lo, hi = bounding_box(plate.mesh)
    X = ufl.SpatialCoordinate(plate.mesh)
    # the box as Constants: one compiled form for every mesh
    span = fem.Constant(plate.mesh, np.maximum(hi - lo, 1e-300)[:2].astype(PETSc.ScalarType))
    lo = fem.Constant(plate.mesh, np.asarray(lo[:2], dtype=PETSc.ScalarType))
    x, y = (X[0] - lo[0]) / span[0], (X[1] - lo[1]) / span[1]
    return 1.0 + x + 2.0 * y + 3.0 * x * y + x * x


def fix_mode_sign(plate, f: fem.Function, tie: float = 1e-6) -> fem.Function:
    """Give a mode (a Function of the deflection space) a sign that does not depend on the
    partition (an eigensolver's sign does), in place; returns ``f``. Collective.

    1. The value of largest magnitude is positive, unless the largest positive and the largest
       negative values agree to ``tie`` (relative): a mode odd under a symmetry of the plate;
    2. then ``int f g dx > 0`` for the fixed generic ``g = 1 + x + 2 y + 3 x y + x^2`` (x, y
       relative to the bounding box), unless ``|int f g| <= tie int |f|``;
    3. then the value at the dof of largest magnitude with the smallest (x, y) is positive.
    Rule 1 keeps the convention of :class:`BucklingResult` (peak positive) where it is
    unambiguous; the ties of 1 are what made serial and parallel runs land on mirror branches.
    """
    comm = plate.comm
    V = f.function_space
    n = V.dofmap.index_map.size_local
    vals = f.x.array[:n]
    top = global_max(comm, float(np.max(vals, initial=0.0)))
    bottom = -global_min(comm, float(np.min(vals, initial=0.0)))
    peak = max(top, bottom)
    if peak == 0:
        return f
    sign = 0.0
    if abs(top - bottom) > tie * peak:
        sign = 1.0 if top > bottom else -1.0
    else:
        value = global_sum(comm, fem.assemble_scalar(fem.form(f * _generic(plate) * ufl.dx)))
        size = global_sum(comm, fem.assemble_scalar(fem.form(abs(f) * ufl.dx)))
        if abs(value) > tie * size:
            sign = 1.0 if value > 0 else -1.0
        else:
            coords = V.tabulate_dof_coordinates()[:n, :2]
            mine = np.flatnonzero(np.abs(vals) >= peak * (1 - tie))
            cands = [(round(float(coords[i, 0]), 12), round(float(coords[i, 1]), 12),
                      float(vals[i])) for i in mine]
            every = [c for part in comm.allgather(cands) for c in part]
            sign = -1.0 if every and min(every)[2] < 0 else 1.0
    if sign < 0:
        f.x.array[:] *= -1.0
    return f


def critical_strength(
    plate,
    nev: int = 1,
    *,
    sign: int = 1,
    method: str = "slepc",
    eps_options: dict | None = None,
) -> BucklingResult:
    """Critical strengths of the plate's flat state by the linear buckling eigenproblem.

    The smallest ``lam > 0`` (``sign = -1``: the largest ``lam < 0``) at which
    ``K_b + lam K_g`` is singular, and the next ones up to ``nev``, with their modes. The
    matrices come from the plate's Jacobian at ``(0, 0)`` and at ``(0, Phi_1)`` restricted to
    the deflection dofs, so the answer is that of the plate's discretisation (mesh, degree,
    penalty, pins). Collective.

    Args:
        plate: a :class:`~fvk_dolfinx.plate.FvKPlate` whose sources are linear in the
            strength and act on the Airy function only (FlatStateError otherwise).
        nev: how many critical strengths (of the sign) to compute.
        sign: +1 for positive strengths, -1 for negative ones (the other sign of the sources).
        method: "slepc" (any size, parallel) or "dense" (LAPACK on gathered matrices; a check
            for small meshes).
        eps_options: SLEPc options under ``plate.options_prefix + "buckling_eps_"``.

    Returns:
        A :class:`BucklingResult`. The plate's state is left at zero and its strength unchanged.
    """
    if method not in ("slepc", "dense"):
        raise ValueError(f"method = {method!r}: use 'slepc' or 'dense'")
    if sign not in (1, -1):
        raise ValueError(f"sign = {sign!r}: use +1 or -1")
    if int(nev) != nev or nev < 1:
        raise ValueError(f"nev = {nev!r}: must be a positive integer")
    lam_saved = plate.lam
    Kg, Kb, rows, flat = _pencil(plate)
    try:
        if method == "dense":
            theta, vectors = _solve_dense(plate.comm, Kg, Kb, nev, sign)
        else:
            theta, vectors = _solve_slepc(plate.comm, Kg, Kb, nev, sign,
                                          plate.options_prefix + "buckling_eps_", eps_options)
    finally:
        for obj in (Kg, Kb, rows):
            obj.destroy()
        plate.lam = lam_saved
    if len(theta) == 0:
        flat.destroy()
        raise RuntimeError(
            f"no critical strength of sign {sign:+d}: the unit-strength flat stress is nowhere "
            "compressive enough to buckle the plate (or the eigensolver did not converge)")
    plate.u.x.petsc_vec.set(0.0)
    flat.copy(plate.u.x.petsc_vec)
    plate.u.x.scatter_forward()
    airy = plate.u.sub(1).collapse()
    airy.name = "Phi_1"
    plate.u.x.array[:] = 0.0
    flat.destroy()
    modes = [_mode_function(plate, v) for v in vectors]
    strengths = -1.0 / np.asarray(theta)
    return BucklingResult(float(strengths[0]), modes[0], strengths, modes, airy,
                          np.asarray(theta))


# ------------------------------------------------------------------------------------------------
# The unstable (or softest) modes of a state
# ------------------------------------------------------------------------------------------------


class _SchurInverse:
    """PETSc shell: ``y = (J^{-1})_ww x``, the inverse of the Schur complement of the Phi block
    (one MUMPS factorisation of the full Hessian J, one solve per product)."""

    def __init__(self, ksp: PETSc.KSP, J: PETSc.Mat, iset: PETSc.IS):
        self.ksp, self.iset = ksp, iset
        self.b, self.z = J.createVecRight(), J.createVecRight()

    def mult(self, _mat, x, y):
        self.b.set(0.0)
        sub = self.b.getSubVector(self.iset)
        x.copy(sub)
        self.b.restoreSubVector(self.iset, sub)
        self.ksp.solve(self.b, self.z)
        sub = self.z.getSubVector(self.iset)
        sub.copy(y)
        self.z.restoreSubVector(self.iset, sub)

    def free(self):
        self.b.destroy()
        self.z.destroy()


def _schur_eps(plate, op: PETSc.Mat, nev: int, which: str):
    from slepc4py import SLEPc  # optional heavy dependency: loaded when modes are asked for

    eps = SLEPc.EPS().create(plate.comm)
    eps.setOptionsPrefix(plate.options_prefix + "mode_")
    eps.setOperators(op)
    eps.setProblemType(SLEPc.EPS.ProblemType.HEP)
    eps.setDimensions(nev=nev)
    eps.setWhichEigenpairs(getattr(SLEPc.EPS.Which, which))
    eps.setTolerances(tol=1e-8, max_it=500)
    eps.setFromOptions()
    return eps


def buckling_modes(plate, state, nev: int | None = None, *,
                   nearest_zero: bool = False) -> list[tuple[float, fem.Function]]:
    """The unstable directions of ``state``: eigenpairs of the Schur complement
    ``S = J_ww - J_wPhi J_PhiPhi^{-1} J_Phiw`` of the Hessian, lowest first (collective).

    The Hessian is a saddle (negative definite in Phi); by inertia additivity its extra
    negative eigenvalues (``state.stability``) are those of S, the Hessian of the energy
    reduced to w. On the flat state ``J_wPhi = 0`` and S is the w-block. S is not formed:
    SLEPc (Krylov-Schur) works on ``S^{-1} = (J^{-1})_ww``, one MUMPS factorisation of J, whose
    most negative eigenvalues ``1/mu`` are S's negative eigenvalues ``mu`` (all of them when
    ``nev`` is the stability count). For a stable state the softest modes (smallest
    ``mu > 0``) are returned instead. With ``nearest_zero`` the ``nev`` eigenvalues of
    smallest ``|mu|`` of either sign (the largest ``|1/mu|``): the soft spectrum that
    :func:`~fvk_dolfinx.analysis.symmetry.soft_spectrum` reads.

    Args:
        plate: The :class:`~fvk_dolfinx.plate.FvKPlate`.
        state: Its :class:`~fvk_dolfinx.state.FvKState`.
        nev: How many eigenpairs (default: the number of unstable directions, at least 1).
        nearest_zero: The eigenvalues nearest 0 instead (both signs).

    Returns:
        ``[(mu, w as a Function of the deflection space), ...]`` sorted by ``mu``.
    """
    k = state.stability
    nev = max(k, 1) if nev is None else nev
    J = plate.create_jacobian()
    plate.jacobian(state.u.x.petsc_vec, state.lam, J)
    V0, dofs = plate.V[0]
    n0 = V0.dofmap.index_map.size_local
    _, rows = owned_subspace_dofs(plate.W, V0, dofs)
    iset = PETSc.IS().createGeneral(rows.astype(PETSc.IntType), comm=plate.comm)
    ksp = plate.create_ksp(J, "mode_")  # the plate's MUMPS factorisation (LDL^T), solves only
    ctx = _SchurInverse(ksp, J, iset)
    n_global = iset.getSizes()[1]
    op = PETSc.Mat().createPython(((n0, n_global), (n0, n_global)), ctx, comm=plate.comm)
    op.setUp()
    which = ("LARGEST_MAGNITUDE" if nearest_zero
             else "SMALLEST_REAL" if k > 0 else "LARGEST_REAL")
    eps = _schur_eps(plate, op, nev, which)
    eps.solve()
    out = []
    x = op.createVecRight()
    for i in range(min(eps.getConverged(), nev)):
        theta = eps.getEigenpair(i, x).real
        f = fem.Function(V0, name="mode")
        f.x.array[:n0] = x.array_r
        f.x.scatter_forward()
        fix_mode_sign(plate, f)  # SLEPc's sign depends on the partition
        out.append((1.0 / theta if theta != 0 else math.inf, f))
    for obj in (x, eps, op, ksp, J, iset):
        obj.destroy()
    ctx.free()
    return sorted(out, key=lambda p: p[0])


def buckling_mode(plate, state) -> tuple[float, fem.Function]:
    """The lowest eigenpair of the reduced Hessian (in w) at ``state`` (see
    :func:`buckling_modes`); a negative eigenvalue means ``state`` is unstable along it."""
    modes = buckling_modes(plate, state)
    if not modes:
        raise RuntimeError("SLEPc found no eigenpair of the reduced Hessian")
    return modes[0]


# ------------------------------------------------------------------------------------------------
# Onto the buckled branches
# ------------------------------------------------------------------------------------------------
def _embed_mode(plate, mode: fem.Function, x: PETSc.Vec, scale: float) -> None:
    """x[w dofs] += scale * mode (owned and ghost entries of the mixed vector)."""
    V, dofs = plate.V[0]
    with x.localForm() as loc:
        loc.array[dofs] += scale * mode.x.array


def buckled_state(
    plate,
    lam: float,
    buckling: BucklingResult | None = None,
    *,
    mode: int = 0,
    amplitude: float | None = None,
    signs: Sequence[int] = (1, -1),
    retries: int = 4,
    snes_options: dict | None = None,
    verbose: bool = False,
    fallback: bool = True,
    log: Callable[[str], None] | None = None,
):
    """Buckled states at ``lam``: Newton from the flat state plus ``sign * amplitude * mode``.

    Beyond the first critical strength the flat state is unstable and the pitchfork's pair of
    buckled states ``w, -w`` (no bending source) exists; starting Newton along the buckling
    mode picks that pair, where a generic bump may land on a branch of a higher mode.

    Far above the threshold Newton from the mode can fail (line search stagnating, iteration
    limit). Then, with ``fallback``, the state is reached by a continuation in the strength
    alone: Newton from the mode at ``lam_c + (lam - lam_c) / 2^k`` (k = 1, 2, ...) until it
    converges, then the strength is raised step by step to ``lam``, each Newton starting from
    the last good state, the step halved on a failure and grown by 1.5 after a success. The
    fallback is announced through ``log``.

    Args:
        plate: the plate (its strength is set to ``lam``).
        lam: the strength; must lie beyond ``buckling.lam`` (same sign).
        buckling: a :func:`critical_strength` result (computed with ``nev = mode + 1`` if None).
        mode: which mode (0: the first).
        amplitude: max |w| of the initial perturbation. Default: ``20 sqrt(D/E)
            sqrt(lam/lam_c - 1)``, about twice the FvK estimate of the buckled amplitude
            (``sqrt(D/E)`` is the plate's thickness scale; a pitchfork's amplitude grows as the
            square root of the distance to it). Newton from too small a start falls back to
            the flat state: then the amplitude is doubled, up to ``retries`` times.
        signs: which states, e.g. (1,) or (1, -1).
        retries: amplitude doublings allowed when Newton returns to the flat state.
        snes_options: SNES overrides (see ``FvKPlate.solve``).
        verbose: print Newton iterations (rank 0).
        fallback: continue in the strength when Newton from the mode fails.
        log: where the fallback is announced (default: printed on rank 0).

    Returns:
        One :class:`~fvk_dolfinx.state.FvKState` per sign (raises NewtonError or RuntimeError
        if one fails). Check ``state.stability``: 0 for the stable pair.
    """
    if log is None:
        def log(message):
            PETSc.Sys.Print(message, comm=plate.comm)
    if buckling is None:
        buckling = critical_strength(plate, nev=mode + 1, sign=1 if lam > 0 else -1)
    lam_c = float(buckling.strengths[mode])
    if not lam / lam_c > 1.0:
        raise ValueError(f"lam = {lam!r} is not beyond the critical strength {lam_c:.6g} of mode "
                         f"{mode}: the only state there is the flat one")

    def from_mode(at: float, s: int):
        a = float(amplitude) if amplitude is not None else 20.0 * np.sqrt(
            plate.material.D / plate.material.E) * np.sqrt(at / lam_c - 1.0)
        flat = flat_state(plate, at)
        plate.lam = at
        for _ in range(retries + 1):
            plate.u.x.array[:] = flat.u.x.array
            _embed_mode(plate, buckling.modes[mode], plate.u.x.petsc_vec, float(s) * a)
            plate.u.x.scatter_forward()
            state = plate.solve(None, snes_options=snes_options, verbose=verbose)
            if state.max_abs_deflection() > 1e-6 * a:
                return state
            a *= 2.0  # Newton went back to the flat state: start further out
        raise RuntimeError(f"Newton from the flat state plus {s:+d} x mode {mode} went back "
                           f"to the flat state for every amplitude up to {a / 2:.3g}")

    out = []
    for s in signs:
        try:
            state = from_mode(lam, s)
        except (NewtonError, RuntimeError) as e:
            if not fallback:
                raise
            log(f"buckled_state: Newton from {s:+d} x mode {mode} at lam = {lam:.6g} failed "
                f"({str(e).split(':')[0]}); falling back to a continuation in the strength")
            state = _raise_strength(plate, lam, lam_c, lambda at, s=s: from_mode(at, s),
                                    snes_options, verbose, log)
        out.append(FvKState(plate, state.u, lam, state.iterations, state.residual))
    plate.lam = lam
    return out


def _raise_strength(plate, lam, lam_c, from_mode, snes_options, verbose, log, levels=8):
    """A buckled state at ``lam`` by raising the strength from a buckled state nearer
    ``lam_c`` (see :func:`buckled_state`)."""
    state = None
    for k in range(1, levels + 1):
        at = lam_c + (lam - lam_c) / 2**k
        try:
            state = from_mode(at)
            break
        except (NewtonError, RuntimeError):
            continue
    if state is None:
        raise RuntimeError(f"Newton from the mode fails at every strength between lam_c = "
                           f"{lam_c:.6g} and lam = {lam:.6g} tried (down to {at:.6g})")
    log(f"buckled_state: from the mode at lam = {at:.6g}; raising the strength to {lam:.6g}")
    step, smallest = (lam - at) / 4.0, abs(lam - lam_c) * 1e-6
    while state.lam != lam:
        nxt = lam if abs(lam - state.lam) <= abs(step) else state.lam + step
        plate.lam = nxt
        try:
            new = plate.solve(state, snes_options=snes_options, verbose=verbose)
        except NewtonError:
            new = None
        if new is None or new.max_abs_deflection() < 1e-3 * state.max_abs_deflection():
            step *= 0.5  # failed, or fell back to the flat state
            if abs(step) < smallest:
                raise RuntimeError(f"the continuation in the strength stalls at lam = "
                                   f"{state.lam:.6g} (step below {smallest:.3g})")
            continue
        state, step = new, 1.5 * step
        log(f"buckled_state: lam = {state.lam:.6g}, max|w| = {state.max_abs_deflection():.4g}, "
            f"{state.iterations} Newton iterations")
    return state


def mode_start(plate, buckling: BucklingResult, *, mode: int = 0, sign: int = 1,
               ds: float | None = None, state_weight: float = 1.0):
    """A continuation start on a buckled branch at the critical point, along a mode.

    The flat state at ``lam_c`` with the tangent ``(sign * mode, 0)`` (Phi part zero, as the
    kernel of the Hessian there), normalised in the engine's default arclength norm
    (``state_weight * x.x / N + mu^2``, N the global state size). Run it with
    ``Continuation(plate, ...).run(start=...)``; the same as ``Continuation.switch_branch`` at
    a located bifurcation, without locating it.
    """
    lam_c = float(buckling.strengths[mode])
    flat = flat_state(plate, lam_c)  # keep it alive while its vector is copied
    u = plate.create_state()
    flat.u.x.petsc_vec.copy(u)
    del flat
    t = plate.create_state()
    t.set(0.0)
    _embed_mode(plate, buckling.modes[mode], t, float(np.sign(sign) or 1.0))
    t.assemble()
    norm = np.sqrt(state_weight * t.dot(t) / t.getSize())
    t.scale(1.0 / norm)
    return PathStart(u=u, lam=lam_c, tangent_u=t, tangent_lam=0.0, ds=ds)
