"""Deflation (Farrell, Birkisson & Funke, SIAM J. Sci. Comput. 37, 2015) on the one SNES Newton.

With known solutions ``u_1 .. u_n``, Newton on ``G(u) = M(u) F(u)``,
``M(u) = prod_i (||u - u_i||^-p + shift)``, cannot converge to a ``u_i`` (M blows up there
faster than F vanishes) but keeps every other root of F. The Jacobian of G is
``M J + F (grad M)^T``, a rank-one update of ``M J``; by Sherman-Morrison its Newton step is the
undeflated step ``d0 = -J^-1 F`` times

    tau = 1 / (1 - d0 . grad log M),

so deflation is a deflated linear solve, one factorisation of J per step. There is one Newton:
:func:`deflated_newton` runs :func:`~fvk_dolfinx.solvers.newton.newton_solve` (the plain
solve's SNES, KSP and factor) on G with the step rescaled in the line search's pre-check
(:meth:`Deflation.step_factor`), then the plain SNES from the result, whose tests on F certify
the root. docs/EQUILIBRIA.md has the method and the measurements.
"""

from __future__ import annotations

import dataclasses
import math

from petsc4py import PETSc

import ufl
from dolfinx import fem
from dolfinx.fem.petsc import assemble_matrix

from fvk_dolfinx.solvers.newton import NewtonError, newton_solve, newton_step, workspace

__all__ = [
    "DEFLATED_SNES_OPTIONS",
    "Deflation",
    "DeflationNorm",
    "NewtonResult",
    "as_vec",
    "deflated_newton",
    "newton_direction",
    "plate_scales",
]


# Overrides of the Newton options for a deflated solve (measured on edge1, h = 0.3, all 33
# failing deflated solves of its equilibria; docs/EQUILIBRIA.md):
DEFLATED_SNES_OPTIONS = {
    # Backtracking on |G|_W, the deflated residual that SNES solves. The full step (defcon's
    # choice, and the plain solve's first) loses roots: on the isola test problem it finds 3 of
    # the 4 roots at lam = 1 (the fourth wanders 40 iterations, |F| between 2e-3 and 1e2),
    # where backtracking on |G| finds all 4. A retry with the plain solve's bt on |F| is no
    # help: a deflated step (tau < 0 reverses the Newton step) need not lower |F|.
    "snes_linesearch_type": "bt",
    "retry_linesearch": None,
    # A start whose basin holds no new root: deflated Newton creeps along a minimum of |G|
    # that is no root, taking steps cut to 1e-6 of the Newton step or less until bt gives up
    # or max_it. Stop when the step would be cut below 1e-5 of it (edge1, h = 0.3, 200 solves
    # budget: the same 5 equilibria, 430 SNES iterations instead of 584).
    "snes_linesearch_minlambda": 1e-5,
}


def plate_scales(plate) -> tuple[float, float]:
    """Natural scales of w and Phi: the thickness ``t = sqrt(12 D / E)`` (FvK: ``D = E_3 t^3 /
    12 (1 - nu^2)``, ``E = E_3 t``; the Poisson factor is left out) and ``E t^2`` (a deflection
    ``w`` gives a membrane stress ``E (w/L)^2``, hence an Airy function ``E w^2``)."""
    m = plate.material
    t = math.sqrt(12.0 * m.D / m.E)
    return t, m.E * t * t


def as_vec(u) -> PETSc.Vec:
    """The PETSc vector of a state, a Function or a vector."""
    if hasattr(u, "u"):  # an FvKState
        u = u.u
    if hasattr(u, "x"):  # a Function
        return u.x.petsc_vec
    return u


class DeflationNorm:
    """``||d||^2 = d . A d`` for an SPD matrix A (collective).

    With ``matrix``, that matrix (any problem). Without, ``plate`` is a plate (a mixed space
    ``W`` of (w, Phi) on ``mesh``, a ``material``) and A the scaled L2 mass matrix,
    ``||u||^2 = (||w||^2 / w_scale^2 + ||Phi||^2 / phi_scale^2) / |Omega|``, assembled once;
    the area makes both terms mean squares, so that ``||u|| = 1`` is a root-mean-square
    deflection of ``w_scale`` (default: the thickness) or an Airy function of ``phi_scale``
    (default ``E t^2``), see :func:`plate_scales`.
    """

    def __init__(self, plate, w_scale: float | None = None, phi_scale: float | None = None,
                 matrix: PETSc.Mat | None = None):
        self.w_scale = self.phi_scale = None
        if matrix is None:
            t, p = plate_scales(plate)
            self.w_scale, self.phi_scale = float(w_scale or t), float(phi_scale or p)
            if not (self.w_scale > 0 and self.phi_scale > 0):
                raise ValueError(f"scales must be > 0, got w_scale = {self.w_scale!r}, "
                                 f"phi_scale = {self.phi_scale!r}")
            matrix = _scaled_mass_matrix(plate, self.w_scale, self.phi_scale)
        self.M = matrix
        self._work = matrix.createVecLeft()

    def squared(self, d: PETSc.Vec) -> float:
        """``||d||^2``; leaves ``A d`` in :attr:`Md`."""
        self.M.mult(d, self._work)
        return max(self._work.dot(d), 0.0)

    @property
    def Md(self) -> PETSc.Vec:
        """``A d`` of the last :meth:`squared`."""
        return self._work

    def destroy(self):
        """Free the matrix and the work vector."""
        self.M.destroy()
        self._work.destroy()


def _scaled_mass_matrix(plate, w_scale: float, phi_scale: float) -> PETSc.Mat:
    area = plate.comm.allreduce(fem.assemble_scalar(fem.form(
        fem.Constant(plate.mesh, PETSc.ScalarType(1.0)) * ufl.dx(domain=plate.mesh))))
    (w, phi), (v, psi) = ufl.split(ufl.TrialFunction(plate.W)), ufl.split(
        ufl.TestFunction(plate.W))
    a = (w * v / w_scale**2 + phi * psi / phi_scale**2) / area * ufl.dx
    M = assemble_matrix(fem.form(a))
    M.assemble()
    return M


class Deflation:
    """The deflation factor ``M(u) = prod_i (||u - u_i||^-p + shift)`` of known solutions.

    Defaults ``p = 2``, ``shift = 1``: ``M -> 1`` far from every known solution (the deflated
    residual is then F itself, so Newton is unchanged there) and ``M ~ ||u - u_i||^-2`` near
    one, which beats the linear vanishing of F at a simple root.

    Args:
        problem: The problem (its ``create_state()`` makes the work vectors).
        known: State vectors (or FvKStates / Functions) to deflate.
        power, shift: ``p`` and the shift.
        norm: A :class:`DeflationNorm` (default: the plate's scales).
    """

    def __init__(self, problem, known=(), *, power: float = 2.0, shift: float = 1.0,
                 norm: DeflationNorm | None = None):
        if not power > 0 or not shift >= 0:
            raise ValueError(f"power = {power!r} must be > 0 and shift = {shift!r} >= 0")
        self.power, self.shift = float(power), float(shift)
        self.norm = norm or DeflationNorm(problem)
        self.known: list[PETSc.Vec] = []
        self._d, self._g = problem.create_state(), problem.create_state()
        for k in known:
            self.add(k)

    def add(self, u) -> None:
        """Deflate one more solution (copied)."""
        self.known.append(as_vec(u).copy())

    def distances(self, x: PETSc.Vec) -> list[float]:
        """``||x - u_i||`` for every known solution."""
        out = []
        for k in self.known:
            x.copy(self._d)
            self._d.axpy(-1.0, k)
            out.append(math.sqrt(self.norm.squared(self._d)))
        return out

    def factor(self, x: PETSc.Vec, grad_log: PETSc.Vec | None = None) -> float:
        """``M(x)``; with ``grad_log``, also ``grad log M(x)`` into it (collective)."""
        p, m = self.power, 1.0
        if grad_log is not None:
            grad_log.set(0.0)
        for k in self.known:
            x.copy(self._d)
            self._d.axpy(-1.0, k)
            r2 = self.norm.squared(self._d)
            if r2 == 0.0:
                return math.inf
            term = r2 ** (-p / 2) + self.shift
            m *= term
            if grad_log is not None:  # d/du log(r^-p + s) = -p r^(-p-2) M_norm d / (r^-p + s)
                grad_log.axpy(-p * r2 ** (-p / 2 - 1) / term, self.norm.Md)
        return m

    def tau(self, x: PETSc.Vec, d0: PETSc.Vec) -> float:
        """Sherman-Morrison's factor for the undeflated Newton step ``d0 = -J^-1 F`` at ``x``:
        ``1 / (1 - d0 . grad log M(x))``; 0 at a known solution."""
        if not self.known:
            return 1.0
        if not math.isfinite(self.factor(x, self._g)):
            return 0.0
        return _reciprocal(1.0 - d0.dot(self._g))

    def step_factor(self, x: PETSc.Vec, y: PETSc.Vec) -> float:
        """The factor for SNES's step ``y`` on the deflated residual (``J y = M F`` at ``x``,
        the iterate goes to ``x - y``): the deflated Newton step is ``tau J^-1 F = (tau/M) y``
        with ``J^-1 F = -d0 = y / M``, so ``tau / M``; 0 at a known solution."""
        if not self.known:
            return 1.0
        m = self.factor(x, self._g)
        if not math.isfinite(m):
            return 0.0
        return _reciprocal(1.0 + y.dot(self._g) / m) / m

    def known_destroy(self):
        """Free the copies of the known solutions (not the norm, which may be shared)."""
        for v in self.known:
            v.destroy()
        self.known = []
        self._d.destroy()
        self._g.destroy()

    def destroy(self):
        """Free the known solutions and the norm."""
        self.known_destroy()
        self.norm.destroy()


def _reciprocal(d: float) -> float:
    """``1 / d``; a singular deflated Jacobian (``d = 0``) gives a huge step, not an error."""
    return 1.0 / math.copysign(max(abs(d), 1e-14), d)


@dataclasses.dataclass
class NewtonResult:
    """Outcome of :func:`deflated_newton`: ``x`` (a new vector: the solution, else the start),
    ``converged``, ``iterations``, ``residual`` (||F(x)||, the undeflated residual, unweighted),
    ``history`` (SNES's |F|_W per iteration of the last attempt), ``reason`` (a sentence when
    not converged), ``stability`` (the problem's count at ``x`` when converged, else None)."""

    x: PETSc.Vec
    converged: bool
    iterations: int
    residual: float
    history: list
    reason: str = ""
    stability: int | None = None


def deflated_newton(problem, x0, lam: float | None = None, deflation: Deflation | None = None,
                    *, max_it: int = 50, options: dict | None = None,
                    verbose: bool = False) -> NewtonResult:
    """Newton on the deflated residual ``G = M(u) F(u)`` from ``x0`` (collective).

    The problem's SNES (:func:`~fvk_dolfinx.solvers.newton.newton_solve`, with its scaling)
    on G, each step scaled by :meth:`Deflation.step_factor` (the deflated Newton step, one
    factorisation of J), with :data:`DEFLATED_SNES_OPTIONS`; then the plain SNES from its
    result, whose stopping tests on F certify the root (at a root: one residual). Without
    known solutions, the plain SNES alone. Not converged when the start is a known solution,
    when either SNES fails, or when it stops at a known solution.

    Args:
        problem: The problem (a plate's ``u`` is used as scratch).
        x0: Start (vector, Function or FvKState; not changed).
        lam: Strength (default: the problem's).
        deflation: Known solutions (None: plain Newton).
        max_it: SNES iterations per line search tried.
        options: More overrides of the SNES options.
        verbose: Print SNES's residuals (rank 0).

    Returns:
        A :class:`NewtonResult`.
    """
    lam = problem.lam if lam is None else float(lam)
    x = problem.create_state()
    as_vec(x0).copy(x)
    active = deflation if deflation is not None and deflation.known else None
    plain = {"snes_max_it": max_it} | dict(options or {})
    ws = workspace(problem)
    its, history, reason = 0, [], ""
    if active is not None and not math.isfinite(active.factor(x)):
        reason = "the start is a known solution"
    else:
        try:
            its, _ = newton_solve(problem, DEFLATED_SNES_OPTIONS | plain if active else plain,
                                  verbose, x=x, lam=lam, deflation=active)
            history = list(ws.history)
            if active is not None:
                its += newton_solve(problem, plain, verbose, x=x, lam=lam)[0]
        except NewtonError as e:
            its, reason = its + e.iterations, str(e)
            history = history or list(e.history)
        if not reason and active is not None and min(active.distances(x)) <= 1e-10:
            reason = "Newton stopped at a known solution"
    problem.residual(x, lam, ws.F)  # leaves a plate's u at the result
    result = NewtonResult(x, not reason, its, ws.F.norm(), history, reason)
    if result.converged:
        result.stability = problem.stability(x, lam)
    return result


def newton_direction(problem, x: PETSc.Vec, lam: float,
                     deflation: Deflation | None = None) -> PETSc.Vec:
    """The deflated Newton step at ``x``, the solution ``d`` of ``G'(x) d = -G(x)``: one
    factorisation of J (:func:`~fvk_dolfinx.solvers.newton.newton_step`) times
    :meth:`Deflation.step_factor`. A new vector (collective)."""
    d = problem.create_state()
    newton_step(problem, x, lam, d)
    if deflation is not None:
        d.scale(deflation.tau(x, d))
    return d
