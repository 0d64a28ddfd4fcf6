"""Relaxation of point defects: a damped gradient flow of their positions along the
configurational forces of :mod:`fvk_dolfinx.analysis.forces` (issues 11, 25).

The path survives the interesting part: as defects near each other or the boundary the
annulus of their force shrinks (:func:`~fvk_dolfinx.analysis.annulus.choose_annulus`, down to
its documented minimum); a step that would go below that minimum, or below the user's
``margin``, is shortened so that the defect lands at the limit, and the path then ends with a
named event ("collision" of defects i, j, "boundary" for defect i, "obstacle" for a pin or
fold line), every step kept in the table. A step whose energy rises is flagged.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

from mpi4py import MPI

import numpy as np
from dolfinx import fem

from fvk_dolfinx.analysis.annulus import (
    POINT_DEFECTS,
    ForceLimitError,
    check_annulus,
    choose_annulus,
    distance_to_boundary,
    obstacles,
)
from fvk_dolfinx.analysis.forces import background_state, defect_forces
from fvk_dolfinx.io import atomic_write, write_json
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.solvers.newton import NewtonError

__all__ = ["ENERGY_RISE_TOL", "RelaxationPath", "relax_defects"]

# A step's Pi counts as a rise above the previous step's when it exceeds it by more than this
# fraction of |Pi| (Newton's energies agree to ~1e-12 relative; a Dirac dislocation's Pi jitters
# by ~1e-3 with its place in a cell, issue 16).
ENERGY_RISE_TOL = 1e-9
# Bisection steps for the longest allowed fraction of a step (2^-40 of max_step).
CAP_BISECTIONS = 40


@dataclasses.dataclass
class RelaxationPath:
    """What :func:`relax_defects` did: one row per step.

    Attributes:
        rows: dicts with ``step``, ``pi``, ``max_abs_w``, per moving defect ``x{i}``,
            ``y{i}``, ``Fx{i}``, ``Fy{i}``, then per moving defect the annulus ``r1{i}``,
            ``r2{i}``, and ``energy_rose`` (1 where Pi rose above the previous step's).
        reason: "converged" (all forces below the tolerance), "boundary" (a defect reached
            the boundary's limit: ``margin``, or the distance its force needs), "collision"
            (two defects reached theirs), "obstacle" (a pin or a fold line), "steps" (the step
            limit), "solve_failed" (Newton failed; the rows before it are kept), "mesh" (a
            cored defect's new site is not resolved by the mesh).
        state: the last equilibrium.
        event: for every reason but "converged" and "steps": ``kind`` (the reason),
            ``defects`` ([i] or [i, j]), ``distance``, ``limit``, ``cause`` ("margin" or
            "force"), ``message``.
        energy_rises: the steps whose Pi rose above the previous step's (a step too long for
            the flow, or the mesh noise of a Dirac dislocation's core energy).
    """

    rows: list[dict]
    reason: str
    state: Any
    event: dict | None = None
    energy_rises: list[int] = dataclasses.field(default_factory=list)

    @property
    def energy_rose(self) -> bool:
        """Whether Pi rose at any step (a gradient flow should lower it)."""
        return bool(self.energy_rises)

    def write_csv(self, comm: MPI.Comm, path) -> pathlib.Path:
        """The path as a CSV table (rank 0 writes, atomically; collective: a failure is raised
        on every rank)."""

        def write(tmp):
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(self.rows[0]))
                writer.writeheader()
                writer.writerows(self.rows)

        return atomic_write(comm, path, write, collective=False)

    def summary(self) -> dict:
        """The path as a JSON-able dict: reason, event, energy_rose, energy_rises, steps and
        the rows."""
        return {"reason": self.reason, "event": self.event, "energy_rose": self.energy_rose,
                "energy_rises": list(self.energy_rises), "steps": len(self.rows) - 1,
                "rows": self.rows}

    def write_json(self, comm: MPI.Comm, path) -> pathlib.Path:
        """:meth:`summary` as a JSON file (rank 0 writes, atomically; collective)."""
        return write_json(comm, self.summary(), path)

    def positions(self, i: int) -> np.ndarray:
        """The path (n, 2) of moving defect i."""
        return np.array([[r[f"x{i}"], r[f"y{i}"]] for r in self.rows])


def _check_numbers(mobility, max_step, tol, margin, steps) -> None:
    for name, value in (("mobility", mobility), ("max_step", max_step)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"relax_defects: {name} = {value!r} is not allowed; it must be a "
                             "finite number > 0")
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol >= 0):
        raise ValueError(f"relax_defects: tol = {tol!r} is not allowed; it must be a finite "
                         "number >= 0")
    if margin is not None and not (isinstance(margin, int | float) and math.isfinite(margin)
                                   and margin >= 0):
        raise ValueError(f"relax_defects: margin = {margin!r} is not allowed; it must be a "
                         "finite distance >= 0 (or None: 2 max_step)")
    if int(steps) != steps or steps < 1:
        raise ValueError(f"relax_defects: steps = {steps!r} is not allowed; it must be an "
                         "integer >= 1")


def relax_defects(plate_or_factory, moving: Sequence[int], *, defects: Sequence | None = None,
                  mobility: float = 1.0, max_step: float = 0.05, tol: float = 1e-8,
                  margin: float | None = None, steps: int = 50, initial=None,
                  solve: Callable | None = None, radii: tuple[float, float] | None = None,
                  log: Callable[[str], None] | None = None,
                  csv_path=None) -> RelaxationPath:
    """Move chosen point defects along their forces until they vanish (damped gradient flow).

    Each step solves the plate with the defects where they are (from the previous state, so
    that a buckled branch is followed), measures the forces with
    :func:`~fvk_dolfinx.analysis.forces.defect_forces`, and moves every moving defect by
    ``mobility * F`` (explicit Euler), the largest displacement capped at ``max_step``. A step
    that would take a defect closer than its limit (``margin``, or the distance its force
    needs: :mod:`fvk_dolfinx.analysis.annulus`) to the boundary, a pin, a fold line or another
    point defect is shortened to end there, and the path stops after it with that event. The
    mesh is not changed: a point defect may sit anywhere in a cell.

    Args:
        plate_or_factory: an FvKPlate whose moving defects have a ``core_radius`` (they are
            moved in place: their site is a Constant of the forms, no rebuilding), or a
            callable ``defects -> FvKPlate`` building the plate for a defect list (the same
            mesh and degree each time; needed for Dirac defects).
        moving: indices of the moving defects (WedgeDisclination or EdgeDislocation) in the
            plate's defect list (or in ``defects``).
        defects: the initial defect list, with a factory.
        mobility: step = mobility * F (finite, > 0).
        max_step: the largest displacement of any defect per step (finite, > 0).
        tol: stop when every moving defect's |F| is below it (>= 0).
        margin: the closest a moving defect may come to the boundary or another point defect
            (>= 0; default 2 max_step); the force's own limit applies as well.
        steps: the step limit.
        initial: a state to start the first solve from (None: the plate's current state).
        solve: ``solve(plate, initial) -> FvKState`` (default ``plate.solve(initial)``).
        radii: the annulus (r1, r2) for all defects (default
            :func:`~fvk_dolfinx.analysis.annulus.choose_annulus`, which shrinks near
            obstacles).
        log: a callable for progress lines (printing on rank 0 is the caller's business).
        csv_path: if given, the table is rewritten there after every step (a crash keeps it).

    Returns:
        A :class:`RelaxationPath`.

    Raises:
        ValueError: bad arguments, or a start where a moving defect's force cannot be measured
            (:class:`~fvk_dolfinx.analysis.annulus.ForceLimitError`).
    """
    factory = None if isinstance(plate_or_factory, FvKPlate) else plate_or_factory
    if factory is None:
        plate = plate_or_factory
        defects = list(plate.defects)
    elif defects is None:
        raise ValueError("relax_defects: with a factory, give the initial defects= list")
    defects = list(defects)
    _check_moving(defects, moving, built=factory is None)
    _check_numbers(mobility, max_step, tol, margin, steps)
    run = _Run(factory, defects, list(moving), 2 * max_step if margin is None else margin,
               radii, log, csv_path)
    solve = solve or (lambda p, start: p.solve(start))
    state, pending = initial, None
    for step in range(int(steps) + 1):
        if factory is not None:
            plate = factory(defects)
        run.plate = plate
        if step == 0:
            run.check_start()
        try:
            state = solve(plate, _transfer(state, plate))
        except NewtonError as e:
            run.stop("solve_failed", message=f"step {step}: Newton failed: {e}")
            break
        forces = run.measure(state, step)
        if forces is None:  # the force could not be measured: the event says why
            break
        if max(np.linalg.norm(forces[i]) for i in run.moving) < tol:
            run.reason = "converged"
            break
        if pending is not None:
            run.stop_at(pending)
            break
        if step == steps:
            break
        pending = run.advance(forces, mobility, max_step)
        if run.reason != "steps":
            break
        if factory is not None:
            plate.destroy()
    run.finish()
    return RelaxationPath(run.rows, run.reason, state, run.event, run.rises)


class _Run:
    """The bookkeeping of one relaxation: rows, limits, events."""

    def __init__(self, factory, defects, moving, margin, radii, log, csv_path):
        self.factory, self.defects, self.moving = factory, defects, moving
        self.margin, self.radii, self.log, self.csv_path = margin, radii, log, csv_path
        self.plate = None
        self.rows: list[dict] = []
        self.rises: list[int] = []
        self.reason, self.event = "steps", None
        self.background = None

    # --- positions and their limits ---------------------------------------------------------
    def sites(self, moved: dict | None = None) -> dict[int, np.ndarray]:
        """Sites of every point defect, with ``moved`` (index -> displacement) applied."""
        out = {i: self.plate.site(d.site)[:2] for i, d in enumerate(self.defects)
               if isinstance(d, POINT_DEFECTS)}
        for i, dx in (moved or {}).items():
            out[i] = out[i] + dx
        return out

    def violation(self, sites: dict) -> dict | None:
        """The first limit the positions break (an event dict), or None (collective)."""
        cores = {i: float(getattr(self.defects[i], "core_radius", None) or 0.0) for i in sites}
        for i in self.moving:
            d_b = distance_to_boundary(self.plate, sites[i])
            if d_b < self.margin:
                return _event("boundary", [i], d_b, self.margin, "margin",
                              f"defect {i} at distance {d_b:.4g} from the boundary (margin "
                              f"{self.margin:.4g})")
            for j, s in sites.items():
                dist = float(np.linalg.norm(sites[i] - s))
                if j != i and dist < self.margin:
                    return _event("collision", sorted([i, j]), dist, self.margin, "margin",
                                  f"defects {i} and {j} at distance {dist:.4g} (margin "
                                  f"{self.margin:.4g})")
            others = [(s, cores[j], j) for j, s in sites.items() if j != i]
            try:
                if self.radii is None:
                    choose_annulus(self.plate, sites[i], cores[i], others, i)
                else:
                    check_annulus(self.plate, sites[i], *self.radii, others, cores[i])
            except ForceLimitError as e:  # also given radii that no longer fit
                who = [i] if e.other is None else sorted([i, e.other])
                return _event(e.kind, who, e.distance, e.limit, "force", str(e))
        return None

    def check_start(self) -> None:
        hit = self.violation(self.sites())
        if hit is not None and hit["cause"] == "force":
            raise ValueError(f"relax_defects: the path cannot start: {hit['message']}")

    # --- one step -------------------------------------------------------------------------
    def measure(self, state, step) -> dict | None:
        """The moving defects' forces and the step's row (None: the force failed)."""
        indices = set(self.moving)
        background = None  # a built plate keeps its background state (forces.py's cache)
        if self.factory is not None:  # one background for the path: the fixed sources stay
            if self.background is None:
                self.background = background_state(state.plate, state.lam, initial=state) or False
            background = self.background
        try:
            found = defect_forces(state, radii=self.radii, indices=indices,
                                  background=background)
        except ForceLimitError as e:
            who = [e.index] if e.other is None else sorted([e.index, e.other])
            self.stop(e.kind, who, e.distance, e.limit, "force", str(e))
            found = [{"index": i, "force": [math.nan, math.nan], "radii": [math.nan] * 2}
                     for i in self.moving]
        items = {f["index"]: f for f in found}
        self.add_row(step, state, items)
        if self.reason != "steps":
            return None
        return {i: np.array(items[i]["force"]) for i in self.moving}

    def add_row(self, step, state, items) -> None:
        row = {"step": step, "pi": state.energies()["pi"],
               "max_abs_w": state.max_abs_deflection()}
        sites = self.sites()
        for i in self.moving:
            row.update({f"x{i}": float(sites[i][0]), f"y{i}": float(sites[i][1]),
                        f"Fx{i}": items[i]["force"][0], f"Fy{i}": items[i]["force"][1]})
        for i in self.moving:
            row.update({f"r1{i}": items[i]["radii"][0], f"r2{i}": items[i]["radii"][1]})
        prev = self.rows[-1]["pi"] if self.rows else None
        rose = prev is not None and row["pi"] - prev > ENERGY_RISE_TOL * max(
            abs(row["pi"]), abs(prev), 1e-300)
        row["energy_rose"] = int(rose)
        if rose:
            self.rises.append(step)
        self.rows.append(row)
        if self.log is not None:
            self.log(f"step {step}: Pi = {row['pi']:.6g}" + (" (rose)" if rose else "") + ", "
                     + ", ".join(f"defect {i} at ({row[f'x{i}']:.4f}, {row[f'y{i}']:.4f}) F = "
                                 f"({row[f'Fx{i}']:.3e}, {row[f'Fy{i}']:.3e})"
                                 for i in self.moving))
        if self.csv_path is not None:
            RelaxationPath(self.rows, self.reason, state).write_csv(self.plate.comm,
                                                                    self.csv_path)

    def advance(self, forces, mobility, max_step) -> dict | None:
        """Move the defects along their forces, as far as the limits allow; the event of the
        limit reached (the path stops after the next solve), or None."""
        move = {i: mobility * forces[i] for i in self.moving}
        longest = max(np.linalg.norm(v) for v in move.values())
        scale = min(1.0, max_step / longest) if longest > 0 else 1.0
        move = {i: scale * v for i, v in move.items()}
        hit = self.violation(self.sites())
        if hit is not None:  # already at a limit (within the margin at the start)
            self.reason, self.event = hit["kind"], hit
            return None
        hit = self.violation(self.sites(move))
        fraction = 1.0
        if hit is not None:
            fraction = self.longest_fraction(move)
            if fraction * scale * longest <= 1e-9 * max_step:
                self.stop_at(hit)
                return None
        self.move({i: fraction * v for i, v in move.items()})
        return hit

    def longest_fraction(self, move) -> float:
        """The largest t in [0, 1] (bisection) for which ``t * move`` breaks no limit."""
        lo, hi = 0.0, 1.0
        for _ in range(CAP_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self.violation(self.sites({i: mid * v for i, v in move.items()})) is None:
                lo = mid
            else:
                hi = mid
        return lo

    def move(self, move: dict) -> None:
        """Move the defects: in place (a cored site is a Constant of the plate's forms; a site
        the mesh cannot resolve ends the path, the others put back) or as new defects."""
        before = {i: self.defects[i].site for i in move}
        done = []
        for i, d in move.items():
            xy = self.plate.site(self.defects[i].site)[:2] + d
            site = (float(xy[0]), float(xy[1]))
            if self.factory is not None:
                self.defects[i] = dataclasses.replace(self.defects[i], site=site)
                continue
            try:
                self.defects[i].site = site  # refills the plate's core field (no new forms)
            except ValueError as e:
                for k in done:
                    self.defects[k].site = before[k]
                self.stop("mesh", [i], math.nan, math.nan, "mesh", str(e))
                return
            done.append(i)

    # --- the end ----------------------------------------------------------------------------
    def stop(self, kind, defects=(), distance=math.nan, limit=math.nan, cause="", message=""):
        self.reason = kind
        self.event = _event(kind, list(defects), distance, limit, cause, message)

    def stop_at(self, hit: dict) -> None:
        """End with the event ``hit`` (found for the positions a step further), its distance
        measured at the final positions."""
        d = _distance(self.plate, self.sites(), hit)
        who = " and ".join(f"defect {i}" for i in hit["defects"])
        self.reason, self.event = hit["kind"], dict(hit)
        self.event["distance"] = d
        self.event["message"] = (f"{who} stopped at distance {d:.4g} (the {hit['cause']} "
                                 f"limit); a step further: {hit['message']}")

    def finish(self) -> None:
        if self.log is not None:
            if self.event is not None:
                self.log(f"stopped: {self.reason}: {self.event['message']}")
            if self.rises:
                self.log(f"warning: Pi rose at steps {self.rises}: the steps are too long for "
                         "the flow (lower mobility or max_step), or Pi carries the mesh noise "
                         "of a Dirac dislocation's core (give it a core_radius)")


def _event(kind, defects, distance, limit, cause, message) -> dict:
    return {"kind": kind, "defects": [int(i) for i in defects], "distance": float(distance),
            "limit": float(limit), "cause": cause, "message": message}


def _distance(plate, sites, hit) -> float:
    """The distance of the event ``hit`` at the given sites."""
    i = hit["defects"][0]
    if len(hit["defects"]) == 2:
        return float(np.linalg.norm(sites[i] - sites[hit["defects"][1]]))
    found = [o.distance for o in obstacles(plate, sites[i])
             if o.kind == hit["kind"] and o.label in hit["message"]]
    return min(found) if found else float(hit["distance"])


def _check_moving(defects: list, moving: Sequence[int], built: bool) -> None:
    """Refuse moving indices that are no point defect, and Dirac defects on a built plate."""
    if len(moving) == 0:
        raise ValueError("relax_defects: moving = [] names no defect to move")
    for i in moving:
        if not (0 <= i < len(defects)) or not isinstance(defects[i], POINT_DEFECTS):
            raise ValueError(f"moving = {list(moving)!r}: index {i!r} is not a point defect "
                             f"(WedgeDisclination or EdgeDislocation) of the {len(defects)} given")
        if built and getattr(defects[i], "core_radius", None) is None:
            raise ValueError(f"relax_defects: defect {i} is a Dirac ({defects[i]!r}); on a built "
                             "plate only defects with a core_radius can move: give it one, or "
                             "pass a factory that builds a plate per step")


def _transfer(state, plate):
    """The previous state's fields as the initial guess on a new plate (same mesh and space)."""
    if state is None:
        return None
    if state.plate is plate:
        return state
    u = fem.Function(plate.W)
    if u.x.array.shape != state.u.x.array.shape:
        raise ValueError("relax_defects: the factory must build every plate on the same mesh "
                         "and degree (the previous state is the next initial guess)")
    u.x.array[:] = state.u.x.array
    return u
