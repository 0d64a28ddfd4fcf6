"""Linear buckling of a flat state, and ways onto the buckled branches (SPEC §5).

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

:func:`buckled_state` starts Newton from the flat state plus a multiple of a buckling mode
(both signs), which lands on the pitchfork's buckled branches; :func:`mode_start` gives the
same direction as a continuation start at the critical point.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
from dolfinx import fem

__all__ = [
    "BucklingResult",
    "FlatStateError",
    "buckled_state",
    "critical_strength",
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
            largest-magnitude value positive.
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
# Small PETSc helpers
# ------------------------------------------------------------------------------------------------
def _owned_field_dofs(plate, field: int) -> tuple[np.ndarray, np.ndarray]:
    """(local indices in W, global indices in W) of the owned dofs of a field, in the order of
    the collapsed space's owned dofs."""
    V, dofs = plate.V[field]
    n_owned = V.dofmap.index_map.size_local
    local = np.asarray(dofs[:n_owned], dtype=np.int32)
    imap = plate.W.dofmap.index_map
    bs = plate.W.dofmap.index_map_bs
    if np.any(local >= imap.size_local * bs):
        raise RuntimeError("an owned dof of the collapsed space is a ghost of the mixed space")
    start = imap.local_range[0] * bs
    return local, (start + local).astype(PETSc.IntType)


def _jacobian_at(plate, x: PETSc.Vec, lam: float) -> PETSc.Mat:
    J = plate.create_jacobian()
    plate.jacobian(x, lam, J)
    return J


def _w_block(plate, J: PETSc.Mat, rows: PETSc.IS) -> PETSc.Mat:
    return J.createSubMatrix(rows, rows)


def _norm_inf(comm, v: np.ndarray) -> float:
    return comm.allreduce(float(np.max(np.abs(v), initial=0.0)), op=MPI.MAX)


# ------------------------------------------------------------------------------------------------
# The flat state
# ------------------------------------------------------------------------------------------------
def _flat_unit(plate) -> PETSc.Vec:
    """The flat state at unit strength, ``(0, Phi_1)``, by one linear solve; checks linearity.

    Raises FlatStateError when w = 0 is not a solution (a bending source) or when the
    residual is not affine in the strength (then Phi is not lam Phi_1).
    """
    comm = plate.comm
    saved_u, saved_lam = plate.u.x.array.copy(), plate.lam
    zero = plate.create_state()
    zero.set(0.0)
    F0, F1, F2 = (plate.create_residual() for _ in range(3))
    plate.residual(zero, 0.0, F0)
    plate.residual(zero, 1.0, F1)
    plate.residual(zero, 2.0, F2)
    w_local, _ = _owned_field_dofs(plate, 0)
    scale = max(_norm_inf(comm, F1.array_r), 1e-300)
    w_source = _norm_inf(comm, F1.array_r[w_local] - F0.array_r[w_local])
    curvature = _norm_inf(comm, F2.array_r - 2.0 * F1.array_r + F0.array_r)
    try:
        if w_source > 1e-12 * scale:
            raise FlatStateError(
                "w = 0 does not solve this plate: a source acts on the deflection (bending "
                f"growth, fold line, reference shape; |F_w(0, 1)| = {w_source:.3e}), so there "
                "is no flat state and no linear buckling problem; its paths are imperfect "
                "bifurcations: continue them instead")
        if curvature > 1e-10 * scale:
            raise FlatStateError(
                "the flat state is not linear in the strength (a source quadratic in lam: "
                "twist disclination, screw dislocation): the linear buckling problem would not "
                "be exact; locate the loss of stability by continuation instead")
        J = _jacobian_at(plate, zero, 1.0)
        ksp = plate._ksp(J, "flat_")
        x = plate.create_state()
        F1.scale(-1.0)
        ksp.solve(F1, x)
        if ksp.getConvergedReason() <= 0:
            raise RuntimeError(f"the membrane solve failed (KSP reason "
                               f"{ksp.getConvergedReason()})")
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        ksp.destroy()
        J.destroy()
    finally:
        for v in (zero, F0, F1, F2):
            v.destroy()
        plate.u.x.array[:] = saved_u
        plate.lam = saved_lam
    return x


def flat_state(plate, lam: float | None = None):
    """The flat state ``w = 0, Phi = lam Phi_1`` at ``lam`` (default: the plate's strength).

    Computed by one linear membrane solve at unit strength and scaled, so it is exact to
    round-off. Raises FlatStateError if there is no flat state (see :func:`critical_strength`).

    Returns:
        A :class:`~fvk_dolfinx.state.FvKState` (the plate's own state is set to it too).
    """
    from fvk_dolfinx.state import FvKState

    lam = plate.lam if lam is None else float(lam)
    x = _flat_unit(plate)
    x.scale(lam)
    x.copy(plate.u.x.petsc_vec)
    plate.u.x.scatter_forward()
    plate.lam = lam
    x.destroy()
    F = plate.create_residual()
    plate.residual(plate.u.x.petsc_vec, lam, F)
    residual = F.norm()
    F.destroy()
    return FvKState(plate, plate.u.copy(), lam, 1, residual)


# ------------------------------------------------------------------------------------------------
# The eigenproblem
# ------------------------------------------------------------------------------------------------
def _pencil(plate):
    """(K_g, K_b, IS of the w dofs, Phi_1 as a full state vector)."""
    flat = _flat_unit(plate)
    _, w_global = _owned_field_dofs(plate, 0)
    rows = PETSc.IS().createGeneral(w_global, comm=plate.comm)
    zero = plate.create_state()
    zero.set(0.0)
    J0 = _jacobian_at(plate, zero, 0.0)
    J1 = _jacobian_at(plate, flat, 1.0)
    Kb = _w_block(plate, J0, rows)
    Kg = _w_block(plate, J1, rows)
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

    db = PETSc.Options(prefix)
    defaults = {"eps_tol": 1e-10, "st_ksp_type": "preonly", "st_pc_type": "cholesky",
                "st_pc_factor_mat_solver_type": "mumps"}
    for key, value in (defaults | dict(eps_options or {})).items():
        db[key] = "" if value is None else value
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
    # Normalise: max |w| = 1, the largest-magnitude value positive (the same on every rank).
    local = f.x.array[:n]
    k = int(np.argmax(np.abs(local))) if n else 0
    candidates = plate.comm.allgather(float(local[k]) if n else 0.0)
    peak = max(candidates, key=abs)
    if peak == 0:
        raise RuntimeError("a buckling mode is zero")
    f.x.array[:] /= peak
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
):
    """Buckled states at ``lam``: Newton from the flat state plus ``sign * amplitude * mode``.

    Beyond the first critical strength the flat state is unstable and the pitchfork's pair of
    buckled states ``w, -w`` (no bending source) exists; starting Newton along the buckling
    mode picks that pair, where a generic bump may land on a branch of a higher mode.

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

    Returns:
        One :class:`~fvk_dolfinx.state.FvKState` per sign (raises NewtonError if one fails).
        Check ``state.stability``: 0 for the stable pair.
    """
    from fvk_dolfinx.state import FvKState

    if buckling is None:
        buckling = critical_strength(plate, nev=mode + 1, sign=1 if lam > 0 else -1)
    lam_c = float(buckling.strengths[mode])
    if not lam / lam_c > 1.0:
        raise ValueError(f"lam = {lam!r} is not beyond the critical strength {lam_c:.6g} of mode "
                         f"{mode}: the only state there is the flat one")
    if amplitude is None:
        m = plate.material
        amplitude = 20.0 * np.sqrt(m.D / m.E) * np.sqrt(lam / lam_c - 1.0)
    flat = flat_state(plate, lam)
    out = []
    for s in signs:
        a = float(amplitude)
        for _ in range(retries + 1):
            plate.u.x.array[:] = flat.u.x.array
            _embed_mode(plate, buckling.modes[mode], plate.u.x.petsc_vec, float(s) * a)
            plate.u.x.scatter_forward()
            state = plate.solve(None, snes_options=snes_options, verbose=verbose)
            if state.max_abs_deflection() > 1e-6 * a:
                break
            a *= 2.0  # Newton went back to the flat state: start further out
        else:
            raise RuntimeError(f"Newton from the flat state plus {s:+d} x mode {mode} went back "
                               f"to the flat state for every amplitude up to {a / 2:.3g}")
        out.append(FvKState(plate, state.u, lam, state.iterations, state.residual))
    return out


def mode_start(plate, buckling: BucklingResult, *, mode: int = 0, sign: int = 1,
               ds: float | None = None, state_weight: float = 1.0):
    """A continuation start on a buckled branch at the critical point, along a mode.

    The flat state at ``lam_c`` with the tangent ``(sign * mode, 0)`` (Phi part zero, as the
    kernel of the Hessian there), normalised in the engine's default arclength norm
    (``state_weight * x.x / N + mu^2``, N the global state size). Run it with
    ``Continuation(plate, ...).run(start=...)``; the same as ``Continuation.switch_branch`` at
    a located bifurcation, without locating it.
    """
    from fvk_dolfinx.continuation import PathStart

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
