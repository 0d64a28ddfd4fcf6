"""Newton's method with PETSc SNES on a problem object (residual and Jacobian on PETSc objects).

The problem protocol (duck-typed; a plate, the continuation test problems):

- ``comm``, ``options_prefix`` (the same on every rank), ``petsc_options`` (the linear solver);
- ``create_residual()``, ``create_jacobian()``, ``residual(x, lam, F)``, ``jacobian(x, lam, J)``;
- optional: ``u`` and ``lam`` (the default unknown and strength), ``dF_dlam(x, lam, out)`` (the
  scale of the sources), ``residual_weights()`` (a symmetric scaling, see :func:`newton_solve`).

This module keeps one :class:`NewtonWorkspace` per problem (SNES, KSP with its factor, matrix and
vectors), looked up with :func:`workspace`. Deflation (:mod:`fvk_dolfinx.solvers.deflation`) runs
on the same SNES: ``newton_solve(..., deflation=d)`` solves the deflated residual ``M F``
(``d.factor``) with each step rescaled before the line search (``d.step_factor``).
"""

from __future__ import annotations

import sys
import weakref

from petsc4py import PETSc

from fvk_dolfinx.solvers import la

__all__ = [
    "DEFAULT_SNES_OPTIONS",
    "NewtonError",
    "NewtonWorkspace",
    "linear_solver",
    "newton_solve",
    "newton_step",
    "release_workspace",
    "workspace",
]

DEFAULT_SNES_OPTIONS = {
    "snes_type": "newtonls",
    # The full Newton step first, then (retry_linesearch) backtracking on the merit |F|_W^2
    # from the same start. Measured from perturbed flat states (docs/VALIDATION.md, "Solver
    # reliability"): the full step converged from every start where backtracking did, in as
    # many or fewer iterations, and from two more (bt stagnates on the saddle of Pi: tiny
    # accepted steps); cp (critical point of Pi along the step) and the trust region newtontr
    # lost overall.
    "snes_linesearch_type": "basic",
    # The stopping tests, on the weighted (scaled) system (see ``newton_solve``): they do not
    # depend on the units of E and D.
    "snes_rtol": 0.0,
    "snes_atol": 0.0,
    "snes_stol": 1e-8,
    "snes_max_it": 40,
    # PETSc's default stops at a residual growth of 1e4, too early for buckling paths
    # (PETSc 3.22 reads -1 as "the default", so switch it off with a huge value).
    "snes_divergence_tolerance": 1e300,
    # Not a PETSc option: converged once |F|_W <= source_rtol * |S|_W, S = lam dF/dlam the
    # sources at the current strength. Round-off floors measured at 3e-13 to 3.5e-11 of |S|_W
    # (P2 and P3, up to 4e4 dofs, E/D from 40/0.01 to 1e6/100; docs/VALIDATION.md "Solver
    # reliability"); above that the step test snes_stol stops Newton.
    "source_rtol": 1e-10,
    # Not a PETSc option: if Newton fails, it starts again from the same guess with this line
    # search (None: no retry).
    "retry_linesearch": "bt",
}
# Options of DEFAULT_SNES_OPTIONS that are this module's, not PETSc's.
_OWN_OPTIONS = ("source_rtol", "retry_linesearch")
# Options given to the SNES at each solve: solves that differ in them only (plain and deflated,
# other iteration budgets) share the SNES, its KSP and MUMPS's analysis.
_PER_SOLVE = (*_OWN_OPTIONS, "snes_max_it", "snes_linesearch_type")


class NewtonError(RuntimeError):
    """Newton did not converge. The problem's state was put back to the initial guess.

    Attributes: reason (SNES converged reason), iterations, residual (last weighted residual
    norm |F|_W), history (|F|_W per iteration, last attempt), relative (history over the
    reference scale; see :func:`newton_solve`), tried (the line searches tried, in order).
    """

    def __init__(self, reason: int, iterations: int, residual: float, history, where: str,
                 relative=(), tried=(), target: float | None = None):
        self.reason, self.iterations, self.residual, self.history = (
            reason, iterations, residual, list(history))
        self.relative, self.tried = list(relative), list(tried)
        name = reason_name(reason)
        scaled = (f", relative residual {self.relative[-1]:.2e}"
                  + (f" (target {target:.0e})" if target else "") if self.relative else "")
        retried = (f"; line searches tried: {', '.join(self.tried)}"
                   if len(self.tried) > 1 else "")
        super().__init__(
            f"Newton failed {where}: {name} (SNES reason {reason}) after {iterations} "
            f"iterations, residual norm {residual:.3e}{scaled} (history: "
            + ", ".join(f"{r:.2e}" for r in self.history[-6:])
            + f"){retried}; the state was reset to the initial guess")


def reason_name(reason: int) -> str:
    """The name of a SNES converged reason (e.g. ``DIVERGED_MAX_IT``)."""
    for name in dir(PETSc.SNES.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.SNES.ConvergedReason, name) == reason:
            return name
    return "unknown reason"


class NewtonWorkspace:
    """What a problem's Newton solves keep between calls: the SNES (with its KSP and MUMPS
    factor), the residual vector, the Jacobian matrix and work vectors.

    Made once per problem (:func:`workspace`), so the sparsity pattern is built once and
    MUMPS's analysis (ordering, symbolic factorisation) is done once: later Newton iterations
    and solves only refactor numerically (measured in docs/PERFORMANCE.md). The SNES is made
    again only when the options of a solve differ from the previous solve's.

    Attributes:
        F, J: the residual vector and the Jacobian matrix (also the SNES's).
        snes: the SNES (None before the first solve), configured with ``settings``.
        weights: r of the current solve's scaling (None: unscaled).
        deflation: the current solve's step scaling (None: plain Newton).
        history: |F|_W per iteration of the last attempt.
    """

    def __init__(self, problem):
        self.comm = problem.comm
        self.F, self.J = problem.create_residual(), problem.create_jacobian()
        self.work = self.F.duplicate()
        self.point = self.F.duplicate()  # the unscaled trial point x = r * x~
        self.step = self.F.duplicate()  # the unscaled Newton step, for the deflation
        self.snes: PETSc.SNES | None = None
        self.settings: dict | None = None
        self.line_search = ""
        self._fixed: dict | None = None
        self.lam = 0.0
        self.history: list[float] = []
        self.verbose = False
        self.weights: PETSc.Vec | None = None
        self.deflation = None
        # The callbacks hold the problem weakly: the workspace must not keep it alive.
        self._problem = weakref.ref(problem)

    def snes_for(self, prefix: str, settings: dict) -> PETSc.SNES:
        """The SNES configured with ``settings`` (under ``prefix``): made again if they
        changed, other than in the per-solve options (iterations, line search)."""
        fixed = {k: v for k, v in settings.items() if k not in _PER_SOLVE}
        if self.snes is None or fixed != self._fixed:
            self._make(prefix, settings)
            self._fixed = fixed
        self.settings = dict(settings)
        self.set_line_search(str(settings.get("snes_linesearch_type", "bt")))
        self.snes.setTolerances(max_it=int(settings.get("snes_max_it", 50)))
        return self.snes

    def _make(self, prefix: str, settings: dict) -> None:
        if self.snes is not None:
            self.snes.destroy()
        petsc_settings = {k: v for k, v in settings.items() if k not in _OWN_OPTIONS}
        la.push_options(prefix, petsc_settings)
        try:
            snes = PETSc.SNES().create(self.comm)
            snes.setOptionsPrefix(prefix)
            snes.setFunction(lambda _s, y, b: self._residual(y, b), self.F)
            snes.setJacobian(lambda _s, y, A, _P: self._jacobian(y, A), self.J)
            snes.setMonitor(self._monitor)
            # Set once, for good: it survives changes of the line search type (and petsc4py
            # 3.22 crashes when it is unset); it does nothing without a deflation.
            snes.setLineSearchPreCheck(self._precheck)
            snes.setFromOptions()
            la.set_mumps_controls(snes.getKSP(), self.J, settings)
        finally:
            la.clear_options(prefix, petsc_settings)
        self.snes = snes
        self.line_search = str(settings.get("snes_linesearch_type", "bt"))

    def set_line_search(self, kind: str) -> None:
        """Switch the SNES's line search (newtonls only; petsc4py 3.22 has no SNESLineSearch
        object: the type goes through the options database)."""
        if self.snes.getType() != "newtonls" or kind == self.line_search:
            return
        option = {"snes_linesearch_type": kind}
        prefix = self.snes.getOptionsPrefix()
        la.push_options(prefix, option)
        try:
            self.snes.setFromOptions()
        finally:
            la.clear_options(prefix, option)
        self.line_search = kind

    def line_searches(self, settings: dict):
        """The line search of the settings, then the retry's (newtonls only); the first one
        is put back at the end."""
        first = self.line_search
        if self.snes.getType() != "newtonls":
            yield self.snes.getType()
            return
        yield first
        retry = settings.get("retry_linesearch")
        if retry and retry != first:
            self.set_line_search(retry)
            try:
                yield retry
            finally:
                self.set_line_search(first)

    # SNES works on x~ = x / r, F~(x~) = r * F(r * x~), J~ = diag(r) J diag(r): a symmetric
    # scaling (J~ stays symmetric, with J's inertia) that makes every norm, and so every
    # stopping test and the line search's merit |F~|^2, independent of the units.
    def _unscaled(self, y: PETSc.Vec, out: PETSc.Vec) -> PETSc.Vec:
        if self.weights is None:
            return y
        out.pointwiseMult(y, self.weights)
        return out

    def _residual(self, y: PETSc.Vec, b: PETSc.Vec) -> None:
        x = self._unscaled(y, self.point)
        self._problem().residual(x, self.lam, b)
        if self.weights is not None:
            b.pointwiseMult(b, self.weights)
        if self.deflation is not None:  # SNES solves the deflated residual M F
            b.scale(self.deflation.factor(x))

    def _jacobian(self, y: PETSc.Vec, A: PETSc.Mat) -> None:
        self._problem().jacobian(self._unscaled(y, self.point), self.lam, A)
        if self.weights is not None:
            A.diagonalScale(self.weights, self.weights)

    def _precheck(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        # Deflated, y solves J~ y = M F~ (SNES steps to x - y); the deflation's factor for it
        # is the same in the scaled and the unscaled variables (a directional derivative), so
        # the unscaled step r * y only feeds it, and y itself is scaled.
        if self.deflation is not None:
            y.scale(self.deflation.step_factor(self._unscaled(x, self.point),
                                               self._unscaled(y, self.step)))

    def _monitor(self, _snes, its, norm):
        self.history.append(norm)
        if self.verbose:
            PETSc.Sys.Print(f"  Newton {its:2d}: |F|_W = {norm:.3e}", comm=self.comm)

    def destroy(self) -> None:
        """Free the SNES, matrix and vectors."""
        for obj in (self.snes, self.F, self.J, self.work, self.point, self.step):
            if obj is not None:
                obj.destroy()
        self.snes = None


# One workspace per problem, held by the problem's life: nothing is written into the problem.
_WORKSPACES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def workspace(problem) -> NewtonWorkspace:
    """The problem's Newton workspace (made at the first call, kept while the problem lives)."""
    ws = _WORKSPACES.get(problem)
    if ws is None:
        ws = _WORKSPACES[problem] = NewtonWorkspace(problem)
    return ws


def release_workspace(problem) -> None:
    """Free the problem's Newton workspace now (a later solve makes a new one; collective)."""
    ws = _WORKSPACES.pop(problem, None)
    if ws is not None:
        ws.destroy()


def _settings(problem, options: dict | None) -> dict:
    return DEFAULT_SNES_OPTIONS | dict(problem.petsc_options) | dict(options or {})


def linear_solver(problem) -> PETSc.KSP:
    """The KSP of the problem's Newton (its SNES made with the default settings if no solve
    has made one yet): the factorisation whose inertia gives the stability count."""
    ws = workspace(problem)
    if ws.snes is None:
        ws.snes_for(problem.options_prefix, _settings(problem, None))
    return ws.snes.getKSP()


def newton_step(problem, x: PETSc.Vec, lam: float, out: PETSc.Vec) -> None:
    """The (undeflated, unscaled) Newton step ``out = -J(x)^-1 F(x)``, one factorisation with
    the Newton workspace's linear solver (collective). Raises RuntimeError if it fails."""
    ksp = linear_solver(problem)
    ws = workspace(problem)
    problem.residual(x, lam, ws.F)
    problem.jacobian(x, lam, ws.J)
    ksp.setOperators(ws.J)
    ksp.solve(ws.F, out)
    if ksp.getConvergedReason() <= 0:
        raise RuntimeError("the linear solve of the Newton step failed")
    out.scale(-1.0)


def _reference_scale(problem, ws: NewtonWorkspace, x: PETSc.Vec, lam: float) -> float:
    """|r * lam dF/dlam| at the start: the weighted size of the sources at this strength (0 if
    the problem has none, or no dF_dlam)."""
    if not hasattr(problem, "dF_dlam") or lam == 0:
        return 0.0
    problem.dF_dlam(x, lam, ws.F)
    if ws.weights is not None:
        ws.F.pointwiseMult(ws.F, ws.weights)
    return abs(lam) * ws.F.norm()


def newton_solve(problem, options: dict | None = None, verbose: bool = False,
                 x: PETSc.Vec | None = None, lam: float | None = None,
                 deflation=None) -> tuple[int, float]:
    """Solve ``problem.residual(x, lam) = 0`` in place with SNES.

    By default ``x`` is ``problem.u.x.petsc_vec`` and ``lam`` is ``problem.lam``. The SNES,
    matrix and vectors are kept between solves (:class:`NewtonWorkspace`). Returns
    (iterations, final weighted residual norm); raises :class:`NewtonError` (``x`` is then the
    initial guess again).

    Scaling and stopping tests. If the problem offers ``residual_weights()`` (a vector r > 0),
    SNES solves the symmetrically scaled system ``F~(x~) = r F(r x~) = 0``, ``x = r x~``: all its
    norms are weighted, ``|F|_W = |r F|``, ``|x|_S = |x / r|``. A plate weights w's rows by
    ``1/sqrt(D)`` and Phi's by ``sqrt(E)``: when E, D change by one factor c (w stays, Phi scales
    by c), every weighted quantity scales by sqrt(c), so the iterates, the line search and the
    stopping tests do not change. The residual's own scale is ``ref = |lam dF/dlam|_W`` at the
    start, the sources at the current strength (``problem.dF_dlam``; if it is 0, the residual
    at the start). Converged when (PETSc's tests on the scaled system)

    - ``|F|_W <= source_rtol * ref`` (default 1e-10; measured round-off floors 3e-13 to 3.5e-11
      of ref), or ``|F|_W <= snes_atol`` if that is larger (default 0), or
    - ``|F|_W <= snes_rtol * |F(x0)|_W`` (default off), or
    - the last step ``|dx|_S <= snes_stol * |x|_S`` (1e-8: the residual after such a step is at
      round-off).

    Args:
        problem: See the module's docstring.
        options: Overrides of :data:`DEFAULT_SNES_OPTIONS` and the problem's linear solver.
        verbose: Print |F|_W per iteration (rank 0).
        x, lam: Unknown (changed in place) and strength.
        deflation: An object with ``factor(x) -> M(x)`` and ``step_factor(x, y) -> float``
            (:class:`~fvk_dolfinx.solvers.deflation.Deflation`): SNES then solves
            ``M(x) F(x) = 0`` (its tests and line search on ``|M F|_W``), and its step ``y``
            (unscaled, ``J y = M F`` at the iterate ``x``) is multiplied by
            ``step_factor(x, y)`` before the line search.
    """
    x = problem.u.x.petsc_vec if x is None else x
    lam = problem.lam if lam is None else lam
    settings = _settings(problem, options)
    ws = workspace(problem)
    snes = ws.snes_for(problem.options_prefix, settings)
    ws.lam, ws.history, ws.verbose = lam, [], verbose
    weights = getattr(problem, "residual_weights", None)
    ws.weights = weights() if weights is not None else None
    ref = _reference_scale(problem, ws, x, lam)
    if ref == 0.0:  # no source at this strength: the residual at the start sets the scale
        problem.residual(x, lam, ws.F)
        if ws.weights is not None:
            ws.F.pointwiseMult(ws.F, ws.weights)
        ref = ws.F.norm()
    source_rtol = float(settings.get("source_rtol", 0.0))
    # (PETSc's test is |F| < atol, strict: the smallest positive number lets |F| = 0 converge)
    snes.setTolerances(atol=max(float(settings.get("snes_atol", 0.0)), source_rtol * ref,
                                sys.float_info.min))
    tried = []
    searches = ws.line_searches(settings)
    ws.deflation = deflation
    try:
        for search in searches:
            tried.append(search)
            reason, its, history = _attempt(snes, ws, x)
            if reason > 0:
                break
            if verbose:
                PETSc.Sys.Print(f"  Newton failed with {search} ({reason_name(reason)})",
                                comm=ws.comm)
    finally:
        ws.deflation = None
        searches.close()  # puts the first line search back
    norm = history[-1] if history else float("nan")
    if reason <= 0:
        raise NewtonError(reason, its, norm, history, f"at lam = {lam:g}",
                          [h / ref for h in history] if ref > 0 else (), tried, source_rtol)
    return its, norm


def _attempt(snes: PETSc.SNES, ws: NewtonWorkspace, x: PETSc.Vec):
    """One SNES solve from x; x is the solution if it converged, else left as it was."""
    # SNES iterates on its own vector: the problem's callbacks load trial points into the
    # problem's fields, which must not alias the iterate (the line search would see them move).
    work = ws.work
    ws.history = []
    if ws.weights is not None:
        work.pointwiseDivide(x, ws.weights)
    else:
        x.copy(work)
    snes.solve(None, work)
    reason, its = snes.getConvergedReason(), snes.getIterationNumber()
    for _ in range(2):  # MUMPS out of workspace (rare, parallel LDL^T): again with more
        if reason != PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE or \
                not la.enlarge_workspace(snes.getKSP(), ws.J):
            break
        ws.history = []
        x.copy(work) if ws.weights is None else work.pointwiseDivide(x, ws.weights)
        snes.solve(None, work)
        reason, its = snes.getConvergedReason(), snes.getIterationNumber()
    if reason > 0:
        x.pointwiseMult(work, ws.weights) if ws.weights is not None else work.copy(x)
    return reason, its, list(ws.history)
