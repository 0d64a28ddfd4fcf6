"""Deflated continuation (Farrell, Beentjes & Birkisson): the bifurcation diagram over a grid
of strengths, each branch continued by the pseudo-arclength engine
(:class:`fvk_dolfinx.continuation.Continuation`), new ones (isolas too) found by deflated Newton
(:mod:`fvk_dolfinx.solvers.deflation`) at every grid point; resumable from its checkpoints.
Method and measurements: docs/EQUILIBRIA.md.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fvk_dolfinx.analysis.buckling import buckling_modes
from fvk_dolfinx.analysis.equilibria import as_state, equilibria, is_w_symmetric, perturbed
from fvk_dolfinx.analysis.symmetry import OrbitKey, same_orbit, symmetry_centre
from fvk_dolfinx.continuation import (
    Continuation,
    ContinuationError,
    PathPoint,
    Settings,
    plot_diagram,
)
from fvk_dolfinx.io import atomic_write
from fvk_dolfinx.solvers.deflation import Deflation, DeflationNorm, as_vec, deflated_newton
from fvk_dolfinx.utils import on_root

__all__ = [
    "Branch",
    "DeflatedContinuationOptions",
    "DeflatedContinuationResult",
    "deflated_continuation",
]


@dataclasses.dataclass
class Branch:
    """A branch of a deflated continuation: id, where it was found (``born``: the strength;
    ``how``), its points (:class:`~fvk_dolfinx.continuation.PathPoint`, for the diagram), its
    last state ``x`` at ``lam`` and whether it is still continued (``active``; a branch ends
    at a fold, a failed continuation, or on meeting another branch). ``soft_modes``: the
    near-zero eigenvalues of the reduced Hessian where it was found (a Goldstone mode: the
    branch stands for a continuous orbit of states, whose copies are not made branches;
    -1: not computed); ``copies``: how many such copies deflation found and dropped."""

    id: int
    born: float
    how: str
    points: list
    x: Any = None
    lam: float = math.nan
    active: bool = True
    end: str = ""
    soft_modes: int = -1
    copies: int = 0
    key: Any = dataclasses.field(default=None, repr=False)  # (lam, OrbitKey) cache


@dataclasses.dataclass
class DeflatedContinuationResult:
    """Branches and files of :func:`deflated_continuation`."""

    branches: list
    lams: list
    csv_path: pathlib.Path
    png_path: pathlib.Path
    checkpoint_path: pathlib.Path

    def solutions_at(self, lam: float, tol: float = 1e-12) -> list[tuple[int, Any]]:
        """``(branch id, PathPoint)`` of every branch point at strength ``lam``."""
        return [(b.id, p) for b in self.branches for p in b.points
                if abs(p.lam - lam) <= tol * max(1.0, abs(lam)) and p.kind != "bifurcation"]


@dataclasses.dataclass
class DeflatedContinuationOptions:
    """Options of :func:`deflated_continuation` (each may also be given as a keyword there).

    Attributes:
        initial: Guesses at ``lams[0]`` (vectors, Functions or states; for a plate with none
            given: :func:`~fvk_dolfinx.analysis.equilibria.equilibria` there).
        settings: :class:`~fvk_dolfinx.continuation.Settings` of the engine (default: steps
            of the grid spacing).
        norm: Deflation norm (default: :class:`~fvk_dolfinx.solvers.deflation.DeflationNorm`
            of the plate; required for other problems).
        power, shift: Of the deflation.
        repeat: Extra deflated solves from a start that converged.
        max_it: Newton iterations per deflated solve.
        max_branches: Stop discovering beyond this many branches.
        segment_steps: Largest number of engine steps per branch and grid step.
        mirror: ``x -> image`` of a solution that is a solution too (a symmetry; default for
            a plate symmetric under w -> -w: that map).
        functional: Vertical axis of the diagram (default ``signed_w_max`` if the problem
            records it, else its first functional).
    """

    initial: Sequence = ()
    settings: Any = None
    norm: DeflationNorm | None = None
    power: float = 2.0
    shift: float = 1.0
    repeat: int = 2
    max_it: int = 30
    max_branches: int = 40
    segment_steps: int = 40
    mirror: Callable | None = None
    functional: str | None = None


_COLUMNS = ("step", "lam", "branch", "kind", "stability", "newton_its", "soft_modes")


class _Table:
    """The CSV of a deflated continuation (rank 0 writes, appends and flushes; an error there
    is raised on every rank)."""

    def __init__(self, comm, path: pathlib.Path):
        self.comm, self.path, self.rows = comm, path, 0
        self.header: list[str] | None = None

    def start(self):
        on_root(self.comm, lambda: self.path.unlink(missing_ok=True))
        self.rows, self.header = 0, None

    def row(self, step, branch, p, names, kind=None, soft=None):
        def append():
            new = self.header is None
            if new:
                self.header = list(_COLUMNS) + list(names)
            with open(self.path, "a", newline="") as f:
                w = csv.writer(f)
                if new and self.rows == 0:
                    w.writerow(self.header)
                w.writerow([step, repr(float(p.lam)), branch, kind or p.kind,
                            "" if p.stability is None else p.stability, p.newton_its,
                            "" if soft is None or soft < 0 else soft]
                           + [repr(float(p.functionals[n])) for n in names])

        on_root(self.comm, append)
        self.rows += 1


def _checked_grid(lams: Sequence[float]) -> list[float]:
    lams = [float(v) for v in lams]
    if len(lams) < 2:
        raise ValueError(f"lams = {lams!r}: give at least two strengths")
    steps = np.diff(lams)
    if not (np.all(steps > 0) or np.all(steps < 0)):
        raise ValueError(f"lams = {lams!r} must be strictly monotone")
    return lams


def _flip_w(plate) -> Callable:
    """The map w -> -w on state vectors of a plate."""
    dofs = plate.V[0][1]

    def mirror(x):
        y = x.copy()
        with y.localForm() as loc:
            loc.array[dofs] *= -1.0
        return y

    return mirror


class _Run:
    """One deflated continuation: the branches, the table, the files."""

    def __init__(self, problem, lams, output_dir, name, opts: DeflatedContinuationOptions, log):
        self.problem, self.lams, self.name, self.opts = problem, lams, name, opts
        self.log = log or (lambda _m: None)
        self.comm = problem.comm
        self.out = pathlib.Path(output_dir)
        if self.comm.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
        self.comm.barrier()
        self.csv_path, self.png_path = self.out / f"{name}.csv", self.out / f"{name}.png"
        self.ck_path = self.out / f"{name}_checkpoint.json"
        h = float(np.min(np.abs(np.diff(lams))))
        self.settings = opts.settings or Settings(ds=h, ds_max=h, ds_min=1e-4 * h)
        self.direction = 1 if lams[1] > lams[0] else -1
        self.is_plate = hasattr(problem, "material")
        self.norm = opts.norm
        if self.is_plate and self.norm is None:
            self.norm = DeflationNorm(problem)
        if self.norm is None:
            raise ValueError("a problem that is not a plate needs a deflation norm (norm=...)")
        self.mirror = opts.mirror
        if self.mirror is None and self.is_plate and is_w_symmetric(problem):
            self.mirror = _flip_w(problem)
        self.saved = (problem.u.x.array.copy(), problem.lam) if self.is_plate else None
        self.table = _Table(self.comm, self.csv_path)
        self.branches: list[Branch] = []
        self.names: list[str] = []
        self.centre = symmetry_centre(problem) if self.is_plate else None

    def point(self, kind, lam, x, stability, its=0, step=0) -> PathPoint:
        f = self.problem.functionals(x, lam)
        self.names[:] = self.names or list(f)
        return PathPoint(step=step, kind=kind, lam=lam, ds=0.0, newton_its=its,
                         stability=stability, arclength=0.0, functionals=f)

    def add_branch(self, x, lam, how, stability, its, k, kind, key=None) -> Branch:
        b = Branch(len(self.branches), lam, how, [], x, lam)
        if key is not None:
            b.key, b.soft_modes = (lam, key), key.spectrum.soft
        self.branches.append(b)
        p = self.point(kind, lam, x, stability, its, k)
        b.points.append(p)
        self.table.row(k, b.id, p, self.names, soft=b.soft_modes)
        self.log(f"lam = {lam:.6g}: branch {b.id} {kind} ({how}), {stability} unstable"
                 + (f", {b.soft_modes} near-zero eigenvalue(s): stands for its orbit"
                    if b.soft_modes > 0 else ""))
        return b

    def orbit_key(self, x, lam, stability) -> OrbitKey | None:
        """The orbit key of a plate's state (None for another problem). Collective."""
        if not self.is_plate:
            return None
        return OrbitKey.of(as_state(self.problem, x, lam, stability=stability), self.centre)

    def orbit_branch(self, key: OrbitKey | None, lam) -> Branch | None:
        """The active branch at ``lam`` whose orbit the state of ``key`` lies on, if any: a
        copy of it along a continuous symmetry
        (:func:`~fvk_dolfinx.analysis.symmetry.same_orbit`). Collective."""
        if key is None or not key.spectrum.soft:
            return None
        signs = (1.0, -1.0) if self.mirror is not None else (1.0,)
        for b in self.branches:
            if not (b.active and b.lam == lam and b.x is not None):
                continue
            if b.key is None or b.key[0] != lam:
                b.key = (lam, self.orbit_key(b.x, lam, b.points[-1].stability))
            if same_orbit(self.comm, key, b.key[1], signs):
                return b
        return None

    def discover(self, starts, lam, k) -> None:
        """New solutions at lam from the given start vectors, deflating every known one."""
        o = self.opts
        d = Deflation(self.problem, power=o.power, shift=o.shift, norm=self.norm)
        for b in self.branches:
            if b.active and b.lam == lam:
                d.add(b.x)
        try:
            for label, x0 in starts:
                for _ in range(1 + o.repeat):
                    if len(self.branches) >= o.max_branches:
                        return
                    r = deflated_newton(self.problem, x0, lam, d, max_it=o.max_it)
                    if not r.converged:
                        r.x.destroy()
                        break
                    key = self.orbit_key(r.x, lam, r.stability)
                    b = self.orbit_branch(key, lam)
                    d.add(r.x)
                    if b is not None:  # a copy: deflated, no branch, no more from this start
                        b.copies += 1
                        self.log(f"lam = {lam:.6g}: deflation from {label} found a copy of "
                                 f"branch {b.id} along its orbit ({r.stability} unstable); "
                                 "not a new branch")
                        break
                    self.add_branch(r.x, lam, f"deflation from {label}", r.stability,
                                    r.iterations, k, "found", key)
                    if self.mirror is not None and not (key and key.spectrum.soft):
                        self.add_mirror(r.x, lam, k, d)  # (a soft state's is on its orbit)
        finally:
            d.known_destroy()  # (the norm is shared: not destroyed with d)

    def add_mirror(self, x, lam, k, d: Deflation) -> None:
        """The mirror image of a new solution, as a branch too unless it is a known one."""
        y = self.mirror(x)
        if min(d.distances(y), default=1.0) > 1e-8:
            stab = self.problem.stability(y, lam)
            self.add_branch(y, lam, f"mirror of branch {len(self.branches) - 1}", stab, 0, k,
                            "found")
            d.add(y)
        else:
            y.destroy()

    def start(self) -> int:
        """The branches at the first strength (committed as step 0)."""
        self.table.start()
        lam0, problem = self.lams[0], self.problem
        if self.opts.initial:
            self.discover([(f"initial guess {i}", as_vec(g))
                           for i, g in enumerate(self.opts.initial)], lam0, 0)
        elif self.is_plate:
            res = equilibria(problem, lam=lam0, starts=("flat", "modes"), log=self.log)
            orbits: dict[int, int] = {}  # family -> branch (one per continuous orbit)
            for e in res.found:  # (stable first, then by Pi: an orbit's lowest member)
                if e.orbit and e.family in orbits:
                    self.branches[orbits[e.family]].copies += 1
                    continue
                x = problem.create_state()
                e.state.u.x.petsc_vec.copy(x)
                key = OrbitKey.of(e.state, self.centre) if e.soft_modes > 0 else None
                b = self.add_branch(x, lam0, e.start, e.stability, e.iterations, 0, "start", key)
                b.soft_modes = e.soft_modes
                if e.orbit:
                    orbits[e.family] = b.id
        else:
            raise ValueError("give initial guesses for a problem that is not a plate")
        self.commit(0)
        return 0

    def restore(self) -> int:
        k0 = _restore(self.problem, self.ck_path, self.out, self.branches, self.table,
                      self.names, self.lams)
        self.log(f"resuming {self.name} after step {k0} (lam = {self.lams[k0]:.6g}), "
                 f"{len(self.branches)} branches")
        return k0

    def follow(self, b: Branch, lam_a: float, lam_b: float, k: int) -> None:
        """Continue branch b from lam_a to lam_b with the engine (or end it)."""
        engine = Continuation(self.problem, self.out, name=f"{self.name}_path{b.id}",
                              settings=self.settings, verbosity=0)
        try:
            res = engine.run(u0=b.x, lam0=lam_a, direction=self.direction, lam_target=lam_b,
                             max_steps=self.opts.segment_steps)
            status, pts = res.status, res.points
        except ContinuationError as e:
            res, status = e.result, "failed"
            pts = res.points if res is not None else []
        for p in pts[1:]:
            p.step = k + 1
            b.points.append(p)
            self.table.row(k + 1, b.id, p, self.names,
                           kind=p.kind if p.kind != "regular" else "path")
        if status == "target":
            b.x.destroy()
            b.x, b.lam = res.u.copy(), lam_b
        else:
            b.active = False
            b.end = "fold" if any(p.kind == "fold" for p in pts) else status
            self.log(f"branch {b.id} ends between lam = {lam_a:.6g} and {lam_b:.6g} ({b.end})")
        if res is not None:
            res.destroy()
        engine.destroy()

    def step(self, k: int) -> None:
        """Grid step k -> k + 1: follow every active branch, merge, discover, commit."""
        lam_a, lam_b = self.lams[k], self.lams[k + 1]
        previous = [(f"branch {b.id}", b.x.copy()) for b in self.branches if b.lam == lam_a]
        for b in [b for b in self.branches if b.active and b.lam == lam_a]:
            self.follow(b, lam_a, lam_b, k)
        _merge(self.problem, self.norm, self.branches, lam_b, self.log)
        extra = _bifurcation_starts(self.problem, self.branches, lam_b,
                                    self.mirror is not None) if self.is_plate else []
        self.discover(extra + previous, lam_b, k + 1)
        for _, x in extra + previous:
            x.destroy()
        self.commit(k + 1)
        axis = self.opts.functional or ("signed_w_max" if "signed_w_max" in self.names
                                        else None)
        on_root(self.comm, functools.partial(
            plot_diagram, [b.points for b in self.branches], self.png_path, axis,
            labels=[f"branch {b.id}" for b in self.branches], title=self.name))

    def commit(self, k: int) -> None:
        """Each branch's last state, then the checkpoint json (atomically, renamed last)."""
        files = {}
        for b in self.branches:
            if b.x is not None:
                f = f"{self.name}_branch_{b.id}.dat"
                self.problem.write_state(b.x, b.lam, str(self.out / f))
                files[b.id] = f
        data = {"step": k, "lams": self.lams, "rows": self.table.rows, "ranks": self.comm.size,
                "header": self.table.header,
                "branches": [{"id": b.id, "born": b.born, "how": b.how, "lam": b.lam,
                              "active": b.active, "end": b.end, "state": files.get(b.id),
                              "soft_modes": b.soft_modes, "copies": b.copies}
                             for b in self.branches]}

        def write(tmp):
            with open(tmp, "w") as f:
                json.dump(data, f, indent=1)

        atomic_write(self.comm, self.ck_path, write, collective=False)

    def result(self) -> DeflatedContinuationResult:
        if self.saved is not None:
            self.problem.u.x.array[:] = self.saved[0]
            self.problem.lam = self.saved[1]
        return DeflatedContinuationResult(self.branches, self.lams, self.csv_path,
                                          self.png_path, self.ck_path)


def deflated_continuation(problem, lams: Sequence[float], output_dir, name: str = "deflated",
                          *, options: DeflatedContinuationOptions | None = None,
                          resume: bool = False, log: Callable[[str], None] | None = None,
                          **fields) -> DeflatedContinuationResult:
    """The bifurcation diagram over ``lams`` by deflated continuation (collective).

    At the first strength, the branches are the solutions reached from ``initial`` (for a
    plate with none given: :func:`~fvk_dolfinx.analysis.equilibria.equilibria` there). At each
    step ``lam_k -> lam_k+1``:

    1. every active branch is continued to ``lam_k+1`` with the pseudo-arclength engine
       (:class:`~fvk_dolfinx.continuation.Continuation`, one path per branch and step; its
       points, bifurcations included, go into the diagram); a branch whose path turns at a fold
       before ``lam_k+1`` or fails ends there; two branches that arrive at the same solution
       merge (the later one ends);
    2. deflated Newton (:func:`~fvk_dolfinx.solvers.deflation.deflated_newton`) at
       ``lam_k+1`` from every branch's state at ``lam_k``, deflating every solution known at
       ``lam_k+1``, up to ``1 + repeat`` times per start: each solution found starts a new
       branch (with its ``mirror`` image, if any). This finds branches that are not connected
       to the known ones (isolas, the far ends of folds).

    A continuous symmetry (a Goldstone mode: :func:`~fvk_dolfinx.analysis.symmetry.same_orbit`)
    gives a circle of solutions: one branch stands for it; a solution deflation finds on the
    orbit of an active branch (a rotated copy) is deflated but not made a branch, and no more
    solves start from where it was found (``Branch.copies`` counts them).

    Files in ``output_dir``: ``NAME.csv`` (one row per branch point: step, lam, branch, kind =
    start | path | found | fold | bifurcation | end, stability, Newton iterations, soft_modes
    (near-zero eigenvalues where a branch is found) and the problem's functionals),
    ``NAME.png`` (the diagram, engine style: stable solid, unstable dashed),
    ``NAME_checkpoint.json`` with ``NAME_branch_ID.dat`` (the last state of each
    branch), committed after each step; ``NAME_pathID.*`` are the engine's files of the last
    segment. ``resume=True`` restarts after the last committed step (same number of ranks;
    ``lams`` may extend the earlier run's, whose steps so far must be the same).

    Args:
        problem: A plate or any problem with the continuation protocol plus ``create_residual``,
            ``options_prefix`` and ``petsc_options`` (for Newton's workspace).
        lams: The strengths, monotone.
        output_dir, name: Where the files go.
        options: :class:`DeflatedContinuationOptions`.
        resume: Continue a run from its checkpoint.
        log: Progress lines.
        **fields: Fields of :class:`DeflatedContinuationOptions` (override ``options``).
    """
    opts = dataclasses.replace(options or DeflatedContinuationOptions(), **fields)
    lams = _checked_grid(lams)
    run = _Run(problem, lams, output_dir, name, opts, log)
    k0 = run.restore() if resume else run.start()
    for k in range(k0, len(lams) - 1):
        run.step(k)
    return run.result()


def _bifurcation_starts(plate, branches, lam, symmetric) -> list:
    """Starts off the branches that passed a bifurcation in the last step: the state at
    ``lam`` plus its newest unstable mode (eigenvalue nearest 0) at the pitchfork estimate
    ``10 sqrt(D/E) sqrt(lam/lam_b - 1)`` and twice that. A symmetric start (w = 0 of a
    w-symmetric plate) stays in its invariant subspace under (deflated) Newton, so the
    branches born there can only be reached off it."""
    starts = []
    m = plate.material
    for b in branches:
        last = b.points[-1].step
        bifs = [p.lam for p in b.points if p.kind == "bifurcation" and p.step == last]
        if not (b.active and b.lam == lam and bifs and b.points[-1].stability):
            continue
        lam_b = bifs[-1]
        state = as_state(plate, b.x, lam)
        k = b.points[-1].stability
        modes = [mo for mo in buckling_modes(plate, state, nev=k) if mo[0] < 0]
        if not modes or not lam / lam_b > 1.0:
            continue
        _mu, shape = max(modes, key=lambda mo: mo[0])  # the newest: nearest 0
        a = 10.0 * math.sqrt(m.D / m.E) * math.sqrt(lam / lam_b - 1.0)
        flat = symmetric and state.max_abs_deflection() == 0.0
        for factor in (1.0, 2.0):
            for s in (1.0,) if flat else (1.0, -1.0):
                u = perturbed(plate, state, shape, s * factor * a)
                x = plate.create_state()
                u.x.petsc_vec.copy(x)
                starts.append((f"branch {b.id} {s * factor * a:+.3g} x its newest mode", x))
    return starts


def _merge(problem, norm, branches, lam, log, tol: float = 1e-6):
    """End the later of two active branches that arrived at the same solution."""
    d = problem.create_state()
    live = [b for b in branches if b.active and b.lam == lam]
    for i, a in enumerate(live):
        for b in live[i + 1:]:
            if not b.active:
                continue
            a.x.copy(d)
            d.axpy(-1.0, b.x)
            if math.sqrt(norm.squared(d)) < tol:
                b.active, b.end = False, f"meets branch {a.id}"
                log(f"lam = {lam:.6g}: branch {b.id} meets branch {a.id}; it ends")
    d.destroy()


def _read_checkpoint(comm, ck_path: pathlib.Path, table: _Table, lams) -> tuple[dict, list]:
    """The checkpoint's data and the CSV's rows (read on rank 0: a missing or bad file fails
    on every rank, none left waiting), checked against this run."""
    def read():
        with open(table.path, newline="") as f:
            return json.loads(ck_path.read_text()), list(csv.reader(f))

    try:
        data, rows = on_root(comm, read)
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot resume from {ck_path}: {e}") from None
    if data["ranks"] != comm.size:
        raise ValueError(f"{ck_path} was written with {data['ranks']} rank(s); resume with as "
                         f"many (now {comm.size})")
    done = [float(v) for v in data["lams"]][: int(data["step"]) + 1]
    if lams[: len(done)] != done:
        raise ValueError(f"{ck_path}: the strengths up to step {data['step']} ({done}) differ "
                         f"from the run's ({lams[:len(done)]})")
    return data, rows


def _restore(problem, ck_path, out, branches, table, names, lams) -> int:
    """Branches from a checkpoint; the CSV trimmed to its committed rows. Returns the step."""
    comm = problem.comm
    data, rows = _read_checkpoint(comm, ck_path, table, lams)
    header, rows = rows[0], rows[1:1 + data["rows"]]

    def trim(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)

    atomic_write(comm, table.path, trim, collective=False)
    table.header, table.rows = data["header"], data["rows"]
    names[:] = table.header[len(_COLUMNS):]
    for info in data["branches"]:
        b = Branch(info["id"], info["born"], info["how"], [], None, info["lam"], info["active"],
                   info["end"], info.get("soft_modes", -1), info.get("copies", 0))
        if info["state"] is not None:
            b.x, _ = problem.read_state(str(out / info["state"]))
        branches.append(b)
    for r in rows:
        step, lam, bid, kind, stab, its = r[:6]  # (then soft_modes, the functionals)
        branches[int(bid)].points.append(PathPoint(
            step=int(step), kind=kind if kind in ("fold", "bifurcation") else "regular",
            lam=float(lam), ds=0.0, newton_its=int(its), stability=int(stab) if stab else None,
            arclength=0.0, functionals={n: float(v) for n, v in zip(names, r[len(_COLUMNS):])}))
    return int(data["step"])
