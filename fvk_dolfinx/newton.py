"""Newton's method with PETSc SNES on a problem object (residual / jacobian on PETSc objects)."""

from __future__ import annotations

import weakref

from petsc4py import PETSc

DEFAULT_SNES_OPTIONS = {
    "snes_type": "newtonls",
    # Backtracking on the merit |F|^2 (for which the Newton step is a descent direction even
    # though Pi is a saddle): reaches buckled states from far-off guesses where the full step
    # diverges (measured: wedge disclination pi/3 from a 0.5 saddle/cone guess, 5 iterations).
    "snes_linesearch_type": "bt",
    # Stop at a relative residual drop of 1e-8 (P3 and fine meshes have a round-off floor
    # near 4e-9 after one exact step), or once the Newton update is 1e-8 of the state: the
    # residual after such a step is at round-off (quadratic convergence).
    "snes_rtol": 1e-8,
    "snes_atol": 1e-12,
    "snes_stol": 1e-8,
    "snes_max_it": 40,
    # PETSc's default stops at a residual growth of 1e4, too early for buckling paths
    # (PETSc 3.22 reads -1 as "the default", so switch it off with a huge value).
    "snes_divergence_tolerance": 1e300,
}


class NewtonError(RuntimeError):
    """Newton did not converge. The problem's state was put back to the initial guess.

    Attributes: reason (SNES converged reason), iterations, residual (last residual norm),
    history (residual norms).
    """

    def __init__(self, reason: int, iterations: int, residual: float, history, where: str):
        self.reason, self.iterations, self.residual, self.history = (
            reason, iterations, residual, list(history))
        name = _reason_name(reason)
        super().__init__(
            f"Newton failed {where}: {name} (SNES reason {reason}) after {iterations} "
            f"iterations, residual norm {residual:.3e} (history: "
            + ", ".join(f"{r:.2e}" for r in self.history[-6:])
            + "); the state was reset to the initial guess")


def _reason_name(reason: int) -> str:
    for name in dir(PETSc.SNES.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.SNES.ConvergedReason, name) == reason:
            return name
    return "unknown reason"


class NewtonWorkspace:
    """What a problem's Newton solves keep between calls: the SNES (with its KSP and MUMPS
    factor), the residual vector, the Jacobian matrix and two work vectors.

    Made once per problem (``workspace(problem)``), so the sparsity pattern is built once and
    MUMPS's analysis (ordering, symbolic factorisation) is done once: later Newton iterations
    and solves only refactor numerically (measured in docs/PERFORMANCE.md). The SNES is made
    again only when the options of a solve differ from the previous solve's.
    """

    def __init__(self, problem):
        self.comm = problem.comm
        self.F, self.J = problem.create_residual(), problem.create_jacobian()
        self.work, self.initial = self.F.duplicate(), self.F.duplicate()
        self.snes: PETSc.SNES | None = None
        self.settings: dict | None = None
        self.lam = 0.0
        self.history: list[float] = []
        self.verbose = False
        # The callbacks hold the problem weakly: the problem owns this workspace.
        self._problem = weakref.ref(problem)

    def snes_for(self, prefix: str, settings: dict) -> PETSc.SNES:
        """The SNES configured with ``settings`` (under ``prefix``), made again if they changed."""
        if self.snes is not None and settings == self.settings:
            return self.snes
        if self.snes is not None:
            self.snes.destroy()
        opts = PETSc.Options()
        for key, value in settings.items():
            opts[prefix + key] = value
        snes = PETSc.SNES().create(self.comm)
        snes.setOptionsPrefix(prefix)
        problem = self._problem
        snes.setFunction(lambda _s, y, b: problem().residual(y, self.lam, b), self.F)
        snes.setJacobian(lambda _s, y, A, _P: problem().jacobian(y, self.lam, A), self.J)
        snes.setMonitor(self._monitor)
        snes.setFromOptions()
        _mumps_controls(snes.getKSP(), self.J, settings)
        for key in settings:
            opts.delValue(prefix + key)
        self.snes, self.settings = snes, dict(settings)
        return snes

    def _monitor(self, _snes, its, norm):
        self.history.append(norm)
        if self.verbose:
            PETSc.Sys.Print(f"  Newton {its:2d}: |F| = {norm:.3e}", comm=self.comm)

    def destroy(self) -> None:
        for obj in (self.snes, self.F, self.J, self.work, self.initial):
            if obj is not None:
                obj.destroy()
        self.snes = None


def _mumps_controls(ksp: PETSc.KSP, J: PETSc.Mat, settings: dict) -> None:
    """Give ``mat_mumps_icntl_N`` / ``mat_mumps_cntl_N`` of ``settings`` to the KSP's factor.

    MUMPS reads its controls from the options database at the first factorisation, long after
    the options of a solve have been taken out again; so they are set on the factor now.
    """
    controls = [(k, v) for k, v in settings.items() if k.startswith("mat_mumps_")]
    pc = ksp.getPC()
    if not controls or pc.getType() not in ("lu", "cholesky"):
        return
    ksp.setOperators(J)
    pc.setFactorSetUpSolverType()
    if pc.getFactorSolverType() != "mumps":
        return
    factor = pc.getFactorMatrix()
    for key, value in controls:
        kind, _, number = key[len("mat_mumps_"):].partition("_")
        if kind == "icntl":
            factor.setMumpsIcntl(int(number), int(value))
        elif kind == "cntl":
            factor.setMumpsCntl(int(number), float(value))


def workspace(problem) -> NewtonWorkspace:
    """The problem's Newton workspace (made at the first call, kept as ``problem._newton``)."""
    ws = getattr(problem, "_newton", None)
    if ws is None:
        ws = NewtonWorkspace(problem)
        problem._newton = ws
    return ws


def newton_solve(problem, options: dict | None = None, verbose: bool = False,
                 x: PETSc.Vec | None = None, lam: float | None = None) -> tuple[int, float]:
    """Solve ``problem.residual(x, lam) = 0`` in place with SNES.

    ``problem`` offers ``comm``, ``options_prefix``, ``petsc_options`` (linear solver),
    ``create_residual()``, ``create_jacobian()``, ``residual(x, lam, F)``,
    ``jacobian(x, lam, J)``; by default ``x`` is ``problem.u.x.petsc_vec`` and ``lam`` is
    ``problem.lam``. The SNES, matrix and vectors are kept on the problem between solves
    (:class:`NewtonWorkspace`). Returns (iterations, final residual norm); raises
    :class:`NewtonError`.
    """
    x = problem.u.x.petsc_vec if x is None else x
    lam = problem.lam if lam is None else lam
    settings = DEFAULT_SNES_OPTIONS | dict(problem.petsc_options) | dict(options or {})
    ws = workspace(problem)
    snes = ws.snes_for(problem.options_prefix, settings)
    ws.lam, ws.history, ws.verbose = lam, [], verbose

    # SNES iterates on its own vector: the problem's callbacks load trial points into the
    # problem's fields, which must not alias the iterate (the line search would see them move).
    work, initial = ws.work, ws.initial
    x.copy(work)
    x.copy(initial)
    snes.solve(None, work)
    reason, its = snes.getConvergedReason(), snes.getIterationNumber()
    history = list(ws.history)
    norm = history[-1] if history else float("nan")
    (work if reason > 0 else initial).copy(x)
    problem.residual(x, lam, ws.F)  # leaves the problem's fields at x (solution or initial)
    if reason <= 0:
        raise NewtonError(reason, its, norm, history, f"at lam = {lam:g}")
    return its, norm
