"""Newton's method with PETSc SNES on a problem object (residual / jacobian on PETSc objects)."""

from __future__ import annotations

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


def newton_solve(problem, options: dict | None = None, verbose: bool = False,
                 x: PETSc.Vec | None = None, lam: float | None = None) -> tuple[int, float]:
    """Solve ``problem.residual(x, lam) = 0`` in place with SNES.

    ``problem`` offers ``comm``, ``options_prefix``, ``petsc_options`` (linear solver),
    ``create_residual()``, ``create_jacobian()``, ``residual(x, lam, F)``,
    ``jacobian(x, lam, J)``; by default ``x`` is ``problem.u.x.petsc_vec`` and ``lam`` is
    ``problem.lam``. Returns (iterations, final residual norm); raises :class:`NewtonError`.
    """
    x = problem.u.x.petsc_vec if x is None else x
    lam = problem.lam if lam is None else lam
    prefix = problem.options_prefix
    settings = DEFAULT_SNES_OPTIONS | dict(problem.petsc_options) | dict(options or {})
    opts = PETSc.Options()
    for key, value in settings.items():
        opts[prefix + key] = value

    F, J = problem.create_residual(), problem.create_jacobian()
    snes = PETSc.SNES().create(problem.comm)
    snes.setOptionsPrefix(prefix)
    snes.setFunction(lambda _s, y, b: problem.residual(y, lam, b), F)
    snes.setJacobian(lambda _s, y, A, _P: problem.jacobian(y, lam, A), J)
    history: list[float] = []

    def monitor(_snes, its, norm):
        history.append(norm)
        if verbose:
            PETSc.Sys.Print(f"  Newton {its:2d}: |F| = {norm:.3e}", comm=problem.comm)

    snes.setMonitor(monitor)
    snes.setFromOptions()
    for key in settings:
        opts.delValue(prefix + key)

    # SNES iterates on its own vector: the problem's callbacks load trial points into the
    # problem's fields, which must not alias the iterate (the line search would see them move).
    work, initial = x.copy(), x.copy()
    try:
        snes.solve(None, work)
        reason, its = snes.getConvergedReason(), snes.getIterationNumber()
        norm = history[-1] if history else float("nan")
        (work if reason > 0 else initial).copy(x)
        problem.residual(x, lam, F)  # leaves the problem's fields at x (solution or initial)
        if reason <= 0:
            raise NewtonError(reason, its, norm, history, f"at lam = {lam:g}")
        return its, norm
    finally:
        for obj in (snes, F, J, work, initial):
            obj.destroy()
