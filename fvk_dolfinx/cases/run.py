"""Running a case: mesh, plate, stable state (or continuation), refinement, files.

:func:`run_case` is what ``python3 -m fvk_dolfinx run`` does for each case: the output folder
checked before any meshing, the geometry and plate built (:mod:`fvk_dolfinx.cases.build`), a
stable state looked for (:func:`~fvk_dolfinx.analysis.search.find_stable_state`) or the
``[continuation]`` path followed, the ``[refinement]`` loop (:func:`refine_case`), then the
summary (:func:`~fvk_dolfinx.analysis.summary.state_summary`), fields and pictures.
"""

from __future__ import annotations

import os
import pathlib
import time
from collections.abc import Callable

from mpi4py import MPI

from fvk_dolfinx import plotting
from fvk_dolfinx.analysis.adaptivity import adapt
from fvk_dolfinx.analysis.dynamics import checkpoint_files
from fvk_dolfinx.analysis.forces import defect_forces
from fvk_dolfinx.analysis.search import find_stable_state
from fvk_dolfinx.analysis.summary import state_summary
from fvk_dolfinx.cases.build import build_defects, build_geometry, build_plate
from fvk_dolfinx.cases.dynamics_table import dynamics_name, run_dynamics
from fvk_dolfinx.cases.schema import CaseError
from fvk_dolfinx.cases.validate import Case, load_case
from fvk_dolfinx.continuation import Continuation, ContinuationError, Settings
from fvk_dolfinx.geometry import Geometry, circle_projection
from fvk_dolfinx.io import (
    OutputFolderError,
    check_output_folder,
    clear_earlier_run,
    write_fields,
    write_json,
)
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.state import FvKState
from fvk_dolfinx.utils import diameter, rank0_print

__all__ = ["SHALLOW_LIMIT", "SolveError", "refine_case", "run_case"]


class _Progress:
    """Progress lines on rank 0, with the time since the start."""

    def __init__(self, comm: MPI.Comm, quiet: bool, name: str):
        self.quiet, self.name, self.t0 = quiet, name, time.perf_counter()
        self.say = rank0_print(comm)

    def __call__(self, message: str) -> None:
        if not self.quiet:
            self.say(f"[{self.name} {time.perf_counter() - self.t0:7.2f}s] {message}")


SHALLOW_LIMIT = 0.3  # max|w| above this fraction of the plate's diameter: not a shallow shell


class SolveError(RuntimeError):
    """No state to report: Newton or the continuation's corrector failed.

    Attributes: ``reason`` (the solver's message), ``advice`` (what to try next)."""

    def __init__(self, reason: str, advice: str):
        self.reason, self.advice = reason, advice
        super().__init__(f"{reason}\n{advice}")


def _newton_advice(case: Case) -> str:
    if case.continuation is not None:
        return ("try: a smaller [continuation] ds or ds_max (now "
                f"{case.continuation['ds']:g}, {case.continuation['ds_max']:g}), another mesh "
                "size (--h), or more corrector iterations ([solver] snes = { snes_max_it = 100 })")
    return ("try: [solver] initial = \"ramp\" (the strength raised in steps; now "
            f"{case.solver['initial']!r}), a smaller [solver] strength (now "
            f"{case.solver['strength']:g}), another mesh size (--h), or more Newton iterations "
            "([solver] snes = { snes_max_it = 100 })")


def _unstable_advice(case: Case, k: int) -> str:
    head = (f"no stable state found: the state written has {k} unstable direction(s) "
            f"(\"stable\": false in {case.name}.json); ")
    if case.continuation is not None:
        return head + ("try: switch_branch = true in [continuation], a smaller ds, or a run "
                       "without [continuation] (the stable-state search)")
    s = case.solver
    return head + (f"try: a finer or coarser mesh (--h; now {case.h:g}), "
                   if case.h else "try: ") + (
        f"[solver] initial = \"shapes\" or \"ramp\" (now {s['initial']!r}), another "
        "[solver] amplitude (now " + (f"{s['amplitude']:g}" if s["amplitude"] is not None
                                      else "automatic") + "; about the expected max|w|), or more "
        f"search_rounds (now {s['search_rounds']})")


def _is_solver_failure(e: Exception) -> bool:
    # the search raises RuntimeError("Newton does not converge ...") when no start converges
    return isinstance(e, NewtonError | ContinuationError) or (
        type(e) is RuntimeError and "Newton" in str(e))


def run_case(case: Case | str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD, *,
             output: str | os.PathLike | None = None, quiet: bool = False,
             h: float | None = None, pictures: bool | None = None,
             fields: bool | None = None, overwrite: bool = False,
             max_cells: int | None = None, resume: bool = False) -> dict:
    """Run a case: mesh, plate, stable state (or continuation), files (collective).

    Before any meshing the output folder is made and test-written
    (:func:`fvk_dolfinx.io.check_output_folder`) and the cell count estimated.

    Args:
        case: A :class:`Case` or the path of a case file.
        comm: Communicator.
        output: Output folder (default ``output/NAME``); it must be empty unless
            ``overwrite`` (then the earlier run's files are removed first) or ``resume``.
        quiet: No progress lines.
        h: Override of the mesh size (not for a mesh file).
        pictures, fields: Overrides of ``[output]``.
        overwrite: Replace an earlier run in ``output``.
        max_cells: Override of ``[geometry] max_cells``.
        resume: Continue the ``[continuation]`` path or the ``[dynamics]`` run from its
            checkpoint in ``output``.

    Returns:
        The summary (also written to ``OUTPUT/NAME.json``); ``stable`` (no unstable
        direction), ``shallow`` (max|w| <= ``SHALLOW_LIMIT`` x the plate's diameter).

    Raises:
        CaseError: bad case (or override); OutputFolderError: an output folder that cannot
        take the files (before meshing); SolveError: Newton failed, with what to try.
    """
    case = _with_overrides(case, h, max_cells, resume)
    out_dir = pathlib.Path(output if output is not None else pathlib.Path("output") / case.name)
    log = _Progress(comm, quiet, case.name)
    _prepare_folder(case, comm, out_dir, log, overwrite, resume)
    times: dict[str, float] = {}
    t = time.perf_counter()
    n_cells = case.cells_estimate
    log(f"{case.title}: meshing " + (f"~{n_cells:.0f} cells " if n_cells else "")
        + f"({case.geometry['builder']}" + (f", h = {case.h:g}" if case.h else "")
        + f", {comm.size} rank(s))")
    geo = build_geometry(case, comm)
    times["mesh"] = time.perf_counter() - t
    t = time.perf_counter()
    plate = build_plate(case, geo)
    ndofs = plate.W.dofmap.index_map.size_global
    times["setup"] = time.perf_counter() - t
    log(f"plate: {ndofs} dofs, {len(plate.defects)} defect(s), pins {list(case.pins)}")
    t = time.perf_counter()
    plate, state, info, continuation = _solve(case, geo, plate, out_dir, log, resume)
    times["solve"] = time.perf_counter() - t
    numbers = _judge(case, state, log)
    t = time.perf_counter()
    files = _write_outputs(case, state, out_dir, fields, pictures)
    times["output"] = time.perf_counter() - t
    summary = {
        "name": case.name, "title": case.title, "figure": case.figure, "claim": case.claim,
        "source": case.source, "ranks": comm.size, "h": case.h, "degree": plate.degree,
        "dofs": ndofs, "material": case.material, "defects": case.defects,
        "pins": list(case.pins), **numbers,
        "dynamics": info.pop("dynamics", None), "search": info, "continuation": continuation,
        "wall_time": {**times, "total": sum(times.values())},
        "files": files + [f"{case.name}.json"],
    }
    write_json(comm, summary, out_dir / f"{case.name}.json")
    log(f"done in {summary['wall_time']['total']:.1f} s; files in {out_dir}")
    return summary


def _with_overrides(case: Case | str | os.PathLike, h: float | None, max_cells: int | None,
                    resume: bool) -> Case:
    """The case (read if a path) with the command line's mesh size and cell limit."""
    if not isinstance(case, Case):
        case = load_case(case)
    if h is not None:
        case = case.with_h(h)
    if max_cells is not None:
        case = case.with_max_cells(max_cells)
    if resume and case.continuation is None and case.dynamics is None:
        raise CaseError([("continuation", None, "resume needs a [continuation] or [dynamics] "
                          "table: only a continuation path or a dynamics run has a checkpoint "
                          "to go on from")], case.source)
    return case


def _prepare_folder(case: Case, comm: MPI.Comm, out_dir: pathlib.Path, log, overwrite: bool,
                    resume: bool) -> None:
    """The output folder checked (and an earlier run removed with ``overwrite``) before any
    meshing; with ``resume``, its checkpoint must be there."""
    check_output_folder(comm, out_dir, case.name, overwrite=overwrite or resume)
    if resume:
        what = "path" if case.continuation is not None else "dynamics"
        needed = ([out_dir / f"{case.name}_path_checkpoint.json"] if what == "path"
                  else checkpoint_files(out_dir, dynamics_name(case)))
        missing = comm.bcast([str(f) for f in needed if not f.is_file()] if comm.rank == 0
                             else None, root=0)
        if missing:
            raise OutputFolderError(f"nothing to resume: {' and '.join(map(repr, missing))} "
                                    f"{'does' if len(missing) == 1 else 'do'} not exist (the "
                                    f"{what} checkpoint); start the {what} run with "
                                    f"'run {case.source}' first")
    elif overwrite:
        removed = clear_earlier_run(comm, out_dir, case.name)
        if removed:
            log(f"overwrite: removed {len(removed)} file(s) of the earlier run in {out_dir}")


def _solve(case: Case, geo: Geometry, plate, out_dir: pathlib.Path, log, resume: bool):
    """(plate, state, search info, continuation info) of the case: the continuation path, or
    the stable-state search followed by the ``[refinement]`` loop (whose last plate is
    returned). A solver failure becomes a :class:`SolveError` with advice."""
    s = case.solver
    continuation = None
    try:
        if case.continuation is not None:
            state, info, continuation = _run_continuation(case, plate, out_dir, log, resume)
        elif case.dynamics is not None:  # [dynamics]: the defects move (issue 21)
            state, dynamics = run_dynamics(case, lambda d: build_plate(case, geo, defects=d),
                                           build_defects(case), out_dir, log, resume)
            plate, info = state.plate, {"dynamics": dynamics}
        else:
            state, info = find_stable_state(
                plate, initial=s["initial"], amplitude=s["amplitude"], bump_site=s["bump_site"],
                bump_width=s["bump_width"], rounds=s["search_rounds"], ramp_steps=s["ramp_steps"],
                snes_options=s["snes"] or None, log=log)
            if case.refinement is not None:  # [refinement]: graded meshes (issue 15)
                _, plate, state, info["refinement"] = refine_case(case, geo, plate, state, log)
    except Exception as e:
        if not _is_solver_failure(e):
            raise
        raise SolveError(f"{case.name}: {e}", _newton_advice(case)) from e
    return plate, state, info, continuation


def _judge(case: Case, state, log) -> dict:
    """The state's numbers, with ``stable``, ``shallow``, ``diameter`` and ``advice`` (warnings
    logged)."""
    numbers = state_summary(state, case.output["probe_radius"])
    try:  # configurational forces -dPi/dx_o on the point defects (analysis.forces)
        numbers["defect_forces"] = defect_forces(state)
    except (ValueError, NotImplementedError) as e:  # raised on every rank alike
        numbers["defect_forces"] = f"not computed: {e}"
    size = diameter(state.plate.mesh)
    stable = numbers["stability"] == 0
    shallow = numbers["max_abs_w"] <= SHALLOW_LIMIT * size
    log(f"state: max|w| = {numbers['max_abs_w']:.5g}, Pi = {numbers['pi']:.6g}, unstable "
        f"directions {numbers['stability']}"
        + "".join(f", slope jump [{c}] = {v:.4g}" for c, v in numbers["slope_jumps"].items()))
    advice = None if stable else _unstable_advice(case, numbers["stability"])
    if advice:
        log("warning: " + advice)
    soft = numbers.get("soft_modes")
    if isinstance(soft, dict) and soft["goldstone"]:  # analysis.symmetry.soft_spectrum
        log(f"note: {soft['count']} near-zero eigenvalue(s) of the reduced Hessian "
            f"({soft['eigenvalues'][0]:.3g}, {soft['gap']:.2g} of the next): the state is one of "
            "a continuous family of equilibria (e.g. its rotations about the centre); the "
            "orientation found is set by the mesh (\"soft_modes\" in the JSON)")
    if not shallow:
        log(f"warning: max|w| = {numbers['max_abs_w']:.4g} is more than {SHALLOW_LIMIT:g} x the "
            f"plate's diameter {size:.4g}: far outside the shallow-shell (small-slope) "
            "regime of the FvK equations (\"shallow\": false in the JSON)")
    # the summary's order: these four first, then the numbers
    return {"stable": stable, "shallow": shallow, "diameter": size, **numbers, "advice": advice}


def _write_outputs(case: Case, state, out_dir: pathlib.Path, fields: bool | None,
                   pictures: bool | None) -> list[str]:
    """The fields, pictures and continuation files of the run (collective); their names."""
    comm = state.plate.comm
    files = []
    if case.output["fields"] if fields is None else fields:
        files += [p.name for p in write_fields(state, out_dir / case.name, case.output["format"])]
    if case.output["pictures"] if pictures is None else pictures:
        title = case.title + (f" ({case.figure})" if case.figure else "")
        files.append(plotting.plot_figure(state, out_dir / f"{case.name}.png", title=title).name)
        files.append(plotting.plot_deflection(state, out_dir / f"{case.name}_w.png",
                                              title=title).name)
    if case.continuation is not None:
        files += comm.bcast(_path_files(out_dir, case.name) if comm.rank == 0 else None, root=0)
    return files


def _path_files(out_dir: pathlib.Path, name: str) -> list[str]:
    """The continuation engine's files of a case (tables, diagrams, checkpoints, states)."""
    pats = (f"{name}_path.*", f"{name}_path_*", f"{name}_branch.*", f"{name}_branch_*")
    return sorted({p.name for pat in pats for p in out_dir.glob(pat)})


def _run_continuation(case: Case, plate, out_dir: pathlib.Path, log, resume: bool = False):
    """Continuation in the strength from ``start`` to ``target``; branch switch at the first
    bifurcation. Returns (final state, search info, path info).

    With ``resume``, the path (``NAME_path``) goes on from its checkpoint in ``out_dir``
    (:meth:`~fvk_dolfinx.continuation.Continuation.resume`; at once done if it had stopped on
    the target); the branch (``NAME_branch``) from its checkpoint if it had started, else it
    is started from the path's first bifurcation as in a fresh run."""
    c = case.continuation
    settings = Settings(ds=c["ds"], ds_max=c["ds_max"])
    direction = 1 if c["target"] > c["start"] else -1
    plate.u.x.array[:] = 0.0
    engine = Continuation(plate, out_dir, name=f"{case.name}_path", settings=settings,
                          verbosity=0 if log.quiet else 1)
    if resume:
        log(f"resuming the continuation from {engine.checkpoint_path.name}")
        result = engine.resume(lam_target=c["target"], max_steps=c["max_steps"])
    else:
        u0 = plate.create_state()
        u0.set(0.0)
        log(f"continuation in the strength from {c['start']:g} to {c['target']:g}")
        result = engine.run(u0=u0, lam0=c["start"], direction=direction,
                            lam_target=c["target"], max_steps=c["max_steps"])
    info = {"path": result.csv_path.name, "diagram": result.png_path.name, "status": result.status,
            "points": len(result.points), "bifurcations": [p.lam for p in result.bifurcations],
            "folds": [p.lam for p in result.folds], "branch": None}
    final_u, final_lam = result.u, result.lam
    if c["switch_branch"] and result.bifurcations:
        first = result.bifurcations[0]
        branch = Continuation(plate, out_dir, name=f"{case.name}_branch", settings=settings,
                              verbosity=0 if log.quiet else 1)
        started = resume and plate.comm.bcast(
            branch.checkpoint_path.is_file() if plate.comm.rank == 0 else None, root=0)
        if started:
            log(f"resuming the branch from {branch.checkpoint_path.name}")
            res2 = branch.resume(lam_target=c["target"], max_steps=c["max_steps"])
        else:
            log(f"switching branch at the bifurcation lam = {first.lam:.6g}")
            start = engine.switch_branch(first, sign=1)
            res2 = branch.run(start=start, lam_target=c["target"], max_steps=c["max_steps"])
        info["branch"] = {"path": res2.csv_path.name, "status": res2.status,
                          "points": len(res2.points)}
        final_u, final_lam = res2.u, res2.lam
        branch.destroy()
    engine.destroy()
    final_u.copy(plate.u.x.petsc_vec)
    plate.u.x.scatter_forward()
    plate.lam = final_lam
    state = FvKState(plate, plate.u.copy(), final_lam, 0, float("nan"))
    search = {"flat_stability": None, "rounds": 0, "newton_solves": 0,
              "newton_iterations": 0, "failed_solves": 0, "eigenvalues": []}
    return state, search, info


def refine_case(case: Case, geometry: Geometry, plate, state, log: Callable | None = None):
    """The ``[refinement]`` table of a case: from its solved (plate, state) on the case's mesh,
    mark and refine ``steps - 1`` times (Newton from the transferred state on each new mesh);
    returns the last (geometry, plate, state) and the steps' rows (unknowns, cells, eta,
    seconds). A disc's boundary nodes are projected onto its circle (curved or straight mesh).
    """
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
