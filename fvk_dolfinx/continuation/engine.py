"""The continuation engine: the bordered predictor-corrector, fold and bifurcation location,
branch switching, and the run's table and checkpoints (the method: the package docstring of
:mod:`fvk_dolfinx.continuation`)."""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
from collections.abc import Callable

from petsc4py import PETSc

import numpy as np

from fvk_dolfinx.continuation.problem import ContinuationProblem, PathStart
from fvk_dolfinx.continuation.records import (
    ContinuationError,
    ContinuationResult,
    PathPoint,
    Settings,
    append_point,
    check_layout,
    plot_diagram,
    read_checkpoint,
    read_points,
    write_checkpoint,
    write_header,
)
from fvk_dolfinx.solvers.la import gives_inertia, push_options
from fvk_dolfinx.utils import on_root

__all__ = ["Continuation"]


@dataclasses.dataclass
class _Step:
    """Outcome of one corrector."""

    ok: bool
    u: PETSc.Vec | None
    lam: float
    its: int
    residual: float
    reason: str = ""


class Continuation:
    """Pseudo-arclength continuation of a `ContinuationProblem`.

    Args:
        problem: the problem.
        output_dir: folder for the table, checkpoints and diagram (made if missing).
        name: file name stem of this path's files.
        settings: step and solver parameters.
        options_prefix: PETSc prefix (default: the problem's `options_prefix` or "fvk_");
            the engine's solvers use PREFIX + "cont_" and PREFIX + "cont_eps_".
        verbosity: 0 silent, 1 a line per step and event, 2 also Newton iterations (rank 0).
        callback: called as callback(point, result) on every rank after each accepted step has
            been written; an exception raised there stops the run with the files intact.
    """

    def __init__(
        self,
        problem: ContinuationProblem,
        output_dir: str | os.PathLike,
        name: str = "path",
        settings: Settings | None = None,
        options_prefix: str | None = None,
        verbosity: int = 1,
        callback: Callable[[PathPoint, ContinuationResult], None] | None = None,
    ):
        self.problem = problem
        self.comm = problem.comm
        self.settings = settings or Settings()
        self.output_dir = pathlib.Path(output_dir)
        self.name = name
        self.verbosity = verbosity
        self.callback = callback
        prefix = options_prefix or getattr(problem, "options_prefix", None) or "fvk_"
        self._prefix = prefix + "cont_"
        on_root(self.comm, lambda: self.output_dir.mkdir(parents=True, exist_ok=True))
        self._J = problem.create_jacobian()
        self._ksp = self._make_ksp()
        self._F, self._F_lam = problem.create_state(), problem.create_state()
        self._z1, self._z2, self._tmp = (problem.create_state() for _ in range(3))
        self._size = self._F.getSize()
        self._names: list[str] = []

    # -- files -----------------------------------------------------------------------------------
    @property
    def csv_path(self) -> pathlib.Path:
        """The path table."""
        return self.output_dir / f"{self.name}.csv"

    @property
    def png_path(self) -> pathlib.Path:
        """The bifurcation diagram."""
        return self.output_dir / f"{self.name}.png"

    @property
    def checkpoint_path(self) -> pathlib.Path:
        """The json naming the last accepted step's files."""
        return self.output_dir / f"{self.name}_checkpoint.json"

    def _log(self, message: str, level: int = 1) -> None:
        if self.verbosity >= level and self.comm.rank == 0:
            print(message, flush=True)

    # -- linear algebra --------------------------------------------------------------------------
    def _make_ksp(self) -> PETSc.KSP:
        # The problem's own linear solver when it names one (e.g. MUMPS LDL^T), else MUMPS LU.
        defaults = dict(getattr(self.problem, "petsc_options", None) or
                        {"ksp_type": "preonly", "pc_type": "lu",
                         "pc_factor_mat_solver_type": "mumps"})  # fmt: skip
        options = defaults | self.settings.solver_options
        push_options(self._prefix, options)
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(self._prefix)
        ksp.setFromOptions()
        # A problem that turns an inertia into its stability count gets it from the factor of
        # the tangent solve at each new point (the same J), not from a factorisation of its own.
        self._inertia_ok = (hasattr(self.problem, "stability_from_inertia")
                            and gives_inertia(options))
        self._factored_at = None
        return ksp

    def _factor(self, u: PETSc.Vec, lam: float) -> None:
        self.problem.jacobian(u, lam, self._J)
        self._ksp.setOperators(self._J)
        self._ksp.setUp()
        self._factored_at = (u, u.stateGet(), lam)

    def _stability(self, u: PETSc.Vec, lam: float) -> int | None:
        """The problem's stability count at a converged (u, lam), from the current factor of J
        when it is an LDL^T factor at that very point, else from the problem."""
        at = self._factored_at
        if (self._inertia_ok and at is not None and at[0] is u and u.handle != 0
                and at[1:] == (u.stateGet(), lam)):
            inertia = self._ksp.getPC().getFactorMatrix().getInertia()
            return self.problem.stability_from_inertia(*(int(n) for n in inertia))
        return self.problem.stability(u, lam)

    def _solve(self, b: PETSc.Vec, x: PETSc.Vec) -> bool:
        self._ksp.solve(b, x)
        return self._ksp.getConvergedReason() > 0

    def _dot(self, x: PETSc.Vec, y: PETSc.Vec) -> float:
        """The weighted state inner product of the arclength norm."""
        inner = getattr(self.problem, "inner", None)
        value = inner(x, y) if inner is not None else x.dot(y) / self._size
        return self.settings.state_weight * value

    def _bordered_solve(self, u, lam, tu, tlam, rhs_scalar, with_F=True) -> tuple[bool, float]:
        """With J factored at (u, lam): z1 = -J^-1 F, z2 = -J^-1 F_lam and the scalar update.

        Solves [J F_lam; w tu^T tlam] [du; dlam] = [-F; rhs_scalar]. Returns (ok, dlam); the
        state update is z1 + dlam z2. F must be in self._F (with_F=False: F = 0, z1 = 0).
        """
        ok = True
        if with_F:
            self._F.scale(-1.0)
            ok = self._solve(self._F, self._z1)
            self._F.scale(-1.0)
        self.problem.dF_dlam(u, lam, self._F_lam)
        self._F_lam.scale(-1.0)
        ok = self._solve(self._F_lam, self._z2) and ok
        a1 = self._dot(tu, self._z1) if tu is not None and with_F else 0.0
        a2 = self._dot(tu, self._z2) if tu is not None else 0.0
        denominator = a2 + tlam
        if not ok or denominator == 0.0 or not math.isfinite(denominator):
            return False, 0.0
        return True, (rhs_scalar - a1) / denominator

    def _constraint(self, u, lam, u0, lam0, tu, tlam, ds) -> float:
        value = tlam * (lam - lam0) - ds
        if tu is not None:
            u.copy(self._tmp)
            self._tmp.axpy(-1.0, u0)
            value += self._dot(tu, self._tmp)
        return value

    def _correct(self, u_pred, lam_pred, u0, lam0, tu, tlam, ds) -> _Step:
        """Newton on F = 0 and the arclength constraint, from the predictor (u_pred, lam_pred).

        tu = None with tlam = 1 fixes lam = lam0 + ds (a natural-parameter step).
        """
        s = self.settings
        u, lam = u_pred.copy(), lam_pred
        f0 = None
        fn = math.inf
        for it in range(s.max_its + 1):
            self.problem.residual(u, lam, self._F)
            fn = self._F.norm()
            n = self._constraint(u, lam, u0, lam0, tu, tlam, ds)
            f0 = fn if f0 is None else f0
            self._log(f"      newton {it}: |F| = {fn:.3e}  |N| = {abs(n):.3e}", 2)
            if not math.isfinite(fn):
                return self._fail(u, lam, it, fn, "non-finite residual")
            if fn <= max(s.atol, s.rtol * f0) and abs(n) <= 1e-12 * (1.0 + abs(ds)):
                return _Step(True, u, lam, it, fn)
            if it == s.max_its or fn > 1e8 * max(f0, s.atol):
                break
            self._factor(u, lam)
            ok, dlam = self._bordered_solve(u, lam, tu, tlam, -n)
            if not ok:
                return self._fail(u, lam, it, fn, "linear solve failed")
            u.axpy(1.0, self._z1)
            u.axpy(dlam, self._z2)
            lam += dlam
        return self._fail(u, lam, s.max_its, fn, "no convergence")

    @staticmethod
    def _fail(u, lam, its, fn, reason) -> _Step:
        u.destroy()
        return _Step(False, None, lam, its, fn, reason)

    def _tangent(self, u, lam, tu_prev, tlam_prev) -> tuple[PETSc.Vec | None, float]:
        """Unit tangent at a converged point, oriented by the previous tangent.

        Solves [J F_lam; w t_prev_u^T t_prev_lam] [t_u; t_lam] = [0; 1] by block elimination and
        normalises; returns (None, nan) if the system is singular.
        """
        self._factor(u, lam)
        ok, tlam = self._bordered_solve(u, lam, tu_prev, tlam_prev, 1.0, with_F=False)
        if not ok:
            return None, math.nan
        tu = self._z2.copy()
        tu.scale(tlam)
        norm = math.sqrt(self._dot(tu, tu) + tlam**2)
        tu.scale(1.0 / norm)
        return tu, tlam / norm

    def _point_on_step(self, base, s: float):
        """Correct the step of length s from base = (u, lam, tu, tlam); with its tangent."""
        u0, lam0, tu, tlam = base
        pred = u0.copy()
        pred.axpy(s, tu)
        step = self._correct(pred, lam0 + s * tlam, u0, lam0, tu, tlam, s)
        pred.destroy()
        if not step.ok:
            return step, None, math.nan
        t_u, t_lam = self._tangent(step.u, step.lam, tu, tlam)
        return step, t_u, t_lam

    def _point_and_t_lam(self, base, s: float):
        """:meth:`_point_on_step` without the tangent vector (only its lam component)."""
        step, tu, t_lam = self._point_on_step(base, s)
        if tu is not None:
            tu.destroy()
        return step, t_lam

    # -- events ----------------------------------------------------------------------------------
    def _locate_fold(self, base, ds: float, g_b: float):
        """Illinois iteration on s in (0, ds) for t_lam(s) = 0. Returns (step, s, t_lam, width)."""
        s_cfg = self.settings
        a, ga, b, gb = 0.0, base[3], ds, g_b
        best = None
        for _ in range(s_cfg.max_event_its):
            s = b - gb * (b - a) / (gb - ga)
            step, g = self._point_and_t_lam(base, s)
            if not step.ok:  # fall back to bisection where the secant lands badly
                s = 0.5 * (a + b)
                step, g = self._point_and_t_lam(base, s)
                if not step.ok:
                    break
            if best is not None:
                best[0].u.destroy()
            best = (step, s, g)
            if g * gb < 0:
                a, ga = b, gb
            else:
                ga *= 0.5
            b, gb = s, g
            if abs(g) <= s_cfg.fold_tol or abs(b - a) <= s_cfg.event_tol:
                break
        if best is None:
            return None
        return best[0], best[1], best[2], abs(b - a)

    def _locate_bifurcation(self, base, ds: float, count_a: int):
        """Bisection on s in (0, ds) for the change of the stability count.

        Returns the converged point nearest the change on the changed side, with the bracket
        width. Near a branch point the bordered corrector may fail to converge: then the
        bisection stops with the bracket it has (a failed midpoint is never retried).
        """
        a, b = 0.0, ds
        best = None  # (step, s, t_lam) on the changed side
        for _ in range(self.settings.max_event_its):
            if b - a <= self.settings.event_tol:
                break
            m = 0.5 * (a + b)
            step, t_lam = self._point_and_t_lam(base, m)
            if not step.ok:
                break
            if self._stability(step.u, step.lam) == count_a:
                a = m
                step.u.destroy()
            else:
                b = m
                if best is not None:
                    best[0].u.destroy()
                best = (step, m, t_lam)
        if best is None:  # no midpoint on the changed side converged: the step's own end
            step, t_lam = self._point_and_t_lam(base, b)
            if not step.ok:
                return None
            best = (step, b, t_lam)
        return best[0], best[1], best[2], b - a

    def _kernel(self, u: PETSc.Vec, lam: float, nev: int = 1):
        """Eigenpairs of J(u, lam) nearest 0 by SLEPc shift-and-invert (MUMPS in the ST's KSP).

        Returns a list of (eigenvalue, eigenvector) sorted by |eigenvalue|.
        """
        from slepc4py import SLEPc

        prefix = self._prefix + "eps_"
        defaults = {
            "eps_tol": 1e-10,
            "st_ksp_type": "preonly",
            "st_pc_type": "lu",
            "st_pc_factor_mat_solver_type": "mumps",
        }
        push_options(prefix, defaults | self.settings.eps_options)
        self._factored_at = None  # J is reassembled below, its factor left behind
        self.problem.jacobian(u, lam, self._J)
        eps = SLEPc.EPS().create(self.comm)
        eps.setOptionsPrefix(prefix)
        eps.setOperators(self._J)
        eps.setProblemType(SLEPc.EPS.ProblemType.HEP)
        eps.setDimensions(nev=nev)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
        eps.setTarget(0.0)
        eps.getST().setType(SLEPc.ST.Type.SINVERT)
        eps.setFromOptions()
        eps.solve()
        pairs = []
        for i in range(min(eps.getConverged(), nev)):
            vec = self.problem.create_state()
            value = eps.getEigenpair(i, vec).real
            pairs.append((value, vec))
        eps.destroy()
        if len(pairs) < nev:
            for _, vec in pairs:
                vec.destroy()
            raise RuntimeError(f"SLEPc found {len(pairs)} of {nev} eigenpairs near 0")
        return sorted(pairs, key=lambda p: abs(p[0]))

    # -- table and checkpoints -------------------------------------------------------------------
    def _record(self, point: PathPoint, points: list[PathPoint]) -> None:
        """Append a point to the list and the CSV (rank 0, flushed)."""
        if not self._names:
            self._names = list(point.functionals)
            write_header(self.comm, self.csv_path, self._names)
        points.append(point)
        append_point(self.comm, self.csv_path, point, self._names)
        self._log(self._progress(point))

    def _progress(self, p: PathPoint) -> str:
        values = "  ".join(f"{k} {v:.6g}" for k, v in p.functionals.items())
        extra = ""
        if p.kind == "fold":
            extra = f"  t_lam {p.tangent_lam:.2e}  bracket {p.bracket:.1e}"
        elif p.kind == "bifurcation":
            extra = f"  eig {p.eigenvalue:.3e}  bracket {p.bracket:.1e}"
        stab = "?" if p.stability is None else p.stability
        return (f"{p.kind:>11s} step {p.step:4d}  lam {p.lam:.8g}  ds {p.ds:.3g}  "
                f"its {p.newton_its}  unstable {stab}  {values}{extra}")  # fmt: skip

    def _make_point(self, step, kind, u, lam, ds, its, arclength, stability=None, **extra):
        return PathPoint(
            step=step, kind=kind, lam=lam, ds=ds, newton_its=its, stability=stability,
            arclength=arclength, functionals=self.problem.functionals(u, lam), **extra,
        )  # fmt: skip

    def _checkpoint(self, state: dict, u, lam, tu, tlam) -> None:
        """Write the step's state and tangent, then commit them by renaming the json."""
        k = state["step"]
        files = {"state": f"{self.name}_state_{k}.dat", "tangent": f"{self.name}_tangent_{k}.dat"}
        self.problem.write_state(u, lam, str(self.output_dir / files["state"]))
        self.problem.write_state(tu, tlam, str(self.output_dir / files["tangent"]))
        record = state | files | {"functionals": self._names, "layout": self._layout()}
        write_checkpoint(self.comm, self.checkpoint_path, record)

    def _read_json(self) -> dict:
        return read_checkpoint(self.checkpoint_path)

    def _layout(self) -> dict:
        """What a checkpoint must match to be resumed: ranks, state size, the problem's own
        fingerprint (collective)."""
        own = getattr(self.problem, "checkpoint_layout", None)
        return {"ranks": self.comm.size, "state_size": self._size} | (own() if own else {})

    def _check_layout(self, saved: dict | None) -> None:
        """Refuse to resume a checkpoint written for another layout (before reading states)."""
        if saved is None:  # written before layouts were recorded: nothing to compare
            self._log(f"warning: {self.checkpoint_path.name} records no layout (ranks, sizes, "
                      "mesh); resuming unchecked")
            return
        check_layout(self.checkpoint_path, saved, self._layout())

    # -- the path --------------------------------------------------------------------------------
    def run(
        self,
        u0: PETSc.Vec | None = None,
        lam0: float | None = None,
        start: PathStart | None = None,
        direction: int = 1,
        lam_target: float | None = None,
        max_steps: int | None = None,
        max_special: int | None = None,
    ) -> ContinuationResult:
        """Continue a new path (its files are overwritten).

        Either u0, lam0 (u0 is corrected at fixed lam0 first; the first tangent has the sign of
        `direction` in lam) or `start` (e.g. from `switch_branch`).

        Args:
            u0: initial guess of the first state.
            lam0: first parameter value.
            start: a converged start with its tangent.
            direction: +1 or -1, the initial direction in lam.
            lam_target: stop on this parameter value (landing exactly on it).
            max_steps: stop after this many accepted steps.
            max_special: stop after this many folds and bifurcations.

        Returns:
            The path. Raises ContinuationError (with `.result`) if the corrector fails at the
            smallest step.
        """
        self._check_stops(lam_target, max_steps, max_special)
        self._names = []
        points: list[PathPoint] = []
        if start is None:
            if u0 is None or lam0 is None:
                raise ValueError("give u0 and lam0, or start")
            first = self._correct(u0, lam0, u0, lam0, None, 1.0, 0.0)
            if not first.ok:
                raise ContinuationError(
                    f"the first state does not converge at lam = {lam0:.8g} "
                    f"(|F| = {first.residual:.3e}, {first.reason})", lam0, 0.0, first.residual)
            u, lam = first.u, first.lam
            tu, tlam = self._tangent(u, lam, None, float(np.sign(direction) or 1.0))
            its, ds, skip = first.its, self.settings.ds, False
        else:
            u, lam, tu, tlam = start.u.copy(), start.lam, start.tangent_u.copy(), start.tangent_lam
            its, ds = 0, start.ds or self.settings.ds
            skip = start.skip_first_bifurcation
        stab = self._stability(u, lam)
        self._record(self._make_point(0, "start", u, lam, 0.0, its, 0.0, stab,
                                      tangent_lam=tlam), points)  # fmt: skip
        state = {"step": 0, "ds": ds, "rows": len(points), "n_special": 0, "arclength": 0.0,
                 "stability": stab, "skip_bifurcation": skip}  # fmt: skip
        self._checkpoint(state, u, lam, tu, tlam)
        return self._loop(state, points, u, lam, tu, tlam, lam_target, max_steps, max_special)

    def resume(
        self,
        lam_target: float | None = None,
        max_steps: int | None = None,
        max_special: int | None = None,
    ) -> ContinuationResult:
        """Continue the path from its last committed step.

        Refused (ValueError, before any state is read) if the checkpoint was written for
        another discretisation, or another number of ranks unless the problem's state files
        are partition independent (see `ContinuationProblem.checkpoint_layout`).

        Rows the interrupted run appended after its last checkpoint are dropped from the CSV
        (they are computed again). The stop criteria count from the path's start.
        """
        self._check_stops(lam_target, max_steps, max_special)
        state = on_root(self.comm, self._read_json)
        self._check_layout(state.get("layout"))
        self._names = state["functionals"]
        points = read_points(self.comm, self.csv_path, self._names, state["rows"])
        u, lam = self.problem.read_state(str(self.output_dir / state["state"]))
        tu, tlam = self.problem.read_state(str(self.output_dir / state["tangent"]))
        self._log(f"resuming {self.name} at step {state['step']}, lam {lam:.8g}")
        state = {k: state[k] for k in ("step", "ds", "rows", "n_special", "arclength",
                                       "stability", "skip_bifurcation")}  # fmt: skip
        return self._loop(state, points, u, lam, tu, tlam, lam_target, max_steps, max_special)

    @staticmethod
    def _check_stops(lam_target, max_steps, max_special) -> None:
        if lam_target is None and max_steps is None and max_special is None:
            raise ValueError("give at least one of lam_target, max_steps, max_special")

    def _result(self, points, u, lam, tu, tlam, status) -> ContinuationResult:
        return ContinuationResult(points, u, lam, tu, tlam, status, self.csv_path,
                                  self.png_path, self.output_dir)  # fmt: skip

    def _draw(self, points) -> None:
        on_root(self.comm, lambda: plot_diagram(
            [points], self.png_path, self.settings.diagram_functional, title=self.name))

    def _loop(self, state, points, u, lam, tu, tlam, lam_target, max_steps, max_special):
        """Steps until a stop criterion; checkpoint after each."""
        status = None
        while status is None:
            if max_steps is not None and state["step"] >= max_steps:
                status = "max_steps"
                break
            if points[-1].kind == "target" and points[-1].lam == lam_target:
                status = "target"  # a resumed run that had already landed
                break
            try:
                new = self._advance(state, u, lam, tu, tlam)
                step, t_u, t_lam, ds = new
                state["step"] += 1
                skip = state["skip_bifurcation"]
                state["skip_bifurcation"] = False
                landed = self._events_and_target(
                    state, points, (u, lam, tu, tlam), new, lam_target, skip
                )
            except ContinuationError as error:
                self._draw(points)
                error.result = self._result(points, u, lam, tu, tlam, "failed")
                raise
            if landed is not None:
                step.u.destroy()
                t_u.destroy()
                step, t_u, t_lam = landed
                status = "target"
            u.destroy()
            tu.destroy()
            u, lam, tu, tlam = step.u, step.lam, t_u, t_lam
            state["ds"] = self._next_ds(ds, step.its)
            state["rows"] = len(points)
            self._checkpoint(state, u, lam, tu, tlam)
            if max_special is not None and state["n_special"] >= max_special:
                status = "max_special"
            if self.callback is not None:
                self.callback(points[-1], self._result(points, u, lam, tu, tlam, "running"))
        self._draw(points)
        return self._result(points, u, lam, tu, tlam, status)

    def _next_ds(self, ds: float, its: int) -> float:
        s = self.settings
        return min(ds * s.grow, s.ds_max) if its <= s.fast_its else ds

    def _advance(self, state, u, lam, tu, tlam):
        """One accepted step: (corrector result, tangent_u, tangent_lam, ds used)."""
        s = self.settings
        ds = state["ds"]
        while True:
            step, t_u, t_lam = self._point_on_step((u, lam, tu, tlam), ds)
            if step.ok and t_u is not None:
                cos = self._dot(tu, t_u) + tlam * t_lam
                if math.acos(max(-1.0, min(1.0, cos))) <= s.max_angle:
                    return step, t_u, t_lam, ds
                why = f"tangent turned by {math.degrees(math.acos(max(-1, min(1, cos)))):.1f} deg"
                t_u.destroy()
                step.u.destroy()
            else:
                why = step.reason or "singular tangent system"
                if step.u is not None:
                    step.u.destroy()
            self._log(f"        step {state['step'] + 1} rejected at ds {ds:.3g}: {why}")
            if ds * 0.5 < s.ds_min:
                raise ContinuationError(
                    f"continuation failed after lam = {lam:.10g} (step {state['step']}): the "
                    f"corrector at ds = {ds:.3g} ended with {why} (|F| = {step.residual:.3e}) "
                    f"and ds_min = {s.ds_min:.3g} forbids halving; the last good state is in "
                    f"{self.output_dir / self.checkpoint_path.name}", lam, ds, step.residual)
            ds *= 0.5

    def _events_and_target(self, state, points, base, new, lam_target, skip_bifurcation):
        """Locate events in the step from base, record them, land on the target if crossed.

        Returns None or the landed (step, t_u, t_lam) that replaces the new point.
        """
        step, t_u, t_lam, ds = new
        lam0 = base[1]
        crossed = (
            lam_target is not None
            and lam0 != lam_target
            and (lam0 - lam_target) * (step.lam - lam_target) <= 0
        )
        stab = self._stability(step.u, step.lam)
        events = []
        fold = base[3] * t_lam < 0
        if fold:
            events.append(self._fold_point(state, base, ds, t_lam))
        count_a = state["stability"]
        changed = stab is not None and count_a is not None and stab != count_a
        if changed and not skip_bifurcation and not (fold and abs(stab - count_a) == 1):
            events.append(self._bifurcation_point(state, base, ds, count_a, len(points)))
        for _, point in sorted(events, key=lambda e: e[0]):
            if not crossed or (point.lam - lam_target) * (lam0 - lam_target) > 0:
                self._record(point, points)
                state["n_special"] += 1
        landed = self._land(state, base, step, lam_target) if crossed else None
        if landed is not None:
            l_step, l_tu, l_tlam = landed
            l_ds = math.sqrt(self._dist2(l_step.u, base[0]) + (l_step.lam - lam0) ** 2)
            stab = self._stability(l_step.u, l_step.lam)
            state["arclength"] += l_ds
            self._record(self._make_point(state["step"], "target", l_step.u, l_step.lam, l_ds,
                                          l_step.its, state["arclength"], stab,
                                          tangent_lam=l_tlam), points)  # fmt: skip
        else:
            state["arclength"] += ds
            self._record(self._make_point(state["step"], "regular", step.u, step.lam, ds,
                                          step.its, state["arclength"], stab,
                                          tangent_lam=t_lam), points)  # fmt: skip
        state["stability"] = stab
        return landed

    def _dist2(self, x, y) -> float:
        x.copy(self._tmp)
        self._tmp.axpy(-1.0, y)
        return self._dot(self._tmp, self._tmp)

    @staticmethod
    def _located(found, what: str, state, base, ds):
        """An event location's result, or ContinuationError if it failed (None)."""
        if found is None:
            raise ContinuationError(
                f"{what} location failed in step {state['step']} after lam = {base[1]:.10g}",
                base[1], ds, math.nan)  # fmt: skip
        return found

    def _fold_point(self, state, base, ds, t_lam):
        found = self._locate_fold(base, ds, t_lam)
        f_step, s, g, width = self._located(found, "fold", state, base, ds)
        # The stability count at the fold itself is ambiguous (an eigenvalue of J is ~0).
        point = self._make_point(state["step"], "fold", f_step.u, f_step.lam, s, f_step.its,
                                 state["arclength"] + s, None, tangent_lam=g, bracket=width)
        f_step.u.destroy()
        return s, point

    def _bifurcation_point(self, state, base, ds, count_a, row):
        found = self._locate_bifurcation(base, ds, count_a)
        b_step, s, t_lam, width = self._located(found, "bifurcation", state, base, ds)
        value, vec = self._kernel(b_step.u, b_step.lam)[0]
        vec.destroy()
        state_file = f"{self.name}_point_{row}.dat"
        self.problem.write_state(b_step.u, b_step.lam, str(self.output_dir / state_file))
        point = self._make_point(state["step"], "bifurcation", b_step.u, b_step.lam, s,
                                 b_step.its, state["arclength"] + s,
                                 self._stability(b_step.u, b_step.lam), tangent_lam=t_lam,
                                 eigenvalue=value, bracket=width, state_file=state_file)
        b_step.u.destroy()
        return s, point

    def _land(self, state, base, step, lam_target):
        """Natural-parameter step to lam_target from the secant between base and step."""
        u0, lam0, tu, tlam = base
        theta = (lam_target - lam0) / (step.lam - lam0)
        pred = u0.copy()
        pred.scale(1.0 - theta)
        pred.axpy(theta, step.u)
        landed = self._correct(pred, lam_target, u0, lam0, None, 1.0, lam_target - lam0)
        pred.destroy()
        if not landed.ok:
            raise ContinuationError(
                f"landing on lam_target = {lam_target:.10g} failed from lam = {lam0:.10g} "
                f"(|F| = {landed.residual:.3e})", lam0, lam_target - lam0, landed.residual)
        landed.lam = lam_target  # exactly, not up to round-off
        t_u, t_lam = self._tangent(landed.u, landed.lam, tu, tlam)
        return landed, t_u, t_lam

    # -- branch switching ------------------------------------------------------------------------
    def switch_branch(
        self, point: PathPoint, sign: int = 1, ds: float | None = None, mode: int = 0
    ) -> PathStart:
        """A start on the branch leaving a located bifurcation along J's kernel.

        The tangent is (sign phi, 0) normalised, phi the eigenvector of J nearest 0 there
        (number `mode` in order of |eigenvalue|): the new branch of a pitchfork off a symmetric
        branch. Run it with `Continuation(...).run(start=...)` (another `name`).

        Args:
            point: a bifurcation point of a result of this engine (or one read from its CSV).
            sign: +1 or -1, which of the two new half-branches.
            ds: first step (default `Settings.ds`).
            mode: which eigenvector (0: nearest 0), for multiple kernels.
        """
        if point.kind != "bifurcation" or point.state_file is None:
            raise ValueError("switch_branch needs a located bifurcation point")
        u, lam = self.problem.read_state(str(self.output_dir / point.state_file))
        pairs = self._kernel(u, lam, nev=mode + 1)
        phi = pairs[mode][1]
        for _, vec in pairs[:mode] + pairs[mode + 1 :]:
            vec.destroy()
        phi.scale(float(np.sign(sign) or 1.0) / math.sqrt(self._dot(phi, phi)))
        self._log(f"branch switch at lam {lam:.8g}: eigenvalue {pairs[mode][0]:.3e}, sign {sign}")
        return PathStart(u=u, lam=lam, tangent_u=phi, tangent_lam=0.0, ds=ds)

    def destroy(self) -> None:
        """Free the engine's PETSc objects."""
        for obj in (self._ksp, self._J, self._F, self._F_lam, self._z1, self._z2, self._tmp):
            obj.destroy()
