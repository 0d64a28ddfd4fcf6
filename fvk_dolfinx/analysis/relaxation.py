"""Relaxation of point defects: a damped gradient flow of their positions along the
configurational forces of :mod:`fvk_dolfinx.analysis.forces` (issue 11)."""

from __future__ import annotations

import csv
import dataclasses
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

from mpi4py import MPI

import numpy as np
from dolfinx import fem

from fvk_dolfinx.analysis.forces import POINT_DEFECTS, defect_forces, distance_to_boundary
from fvk_dolfinx.io import atomic_write
from fvk_dolfinx.plate import FvKPlate

__all__ = ["RelaxationPath", "relax_defects"]


@dataclasses.dataclass
class RelaxationPath:
    """What :func:`relax_defects` did: one row per step.

    Attributes:
        rows: dicts with ``step``, ``pi``, ``max_abs_w``, and per moving defect ``x{i}``,
            ``y{i}``, ``Fx{i}``, ``Fy{i}``.
        reason: "converged" (all forces below the tolerance), "boundary" (a defect came within
            ``margin`` of the boundary), "collision" (two defects came within ``margin``),
            "steps" (the step limit).
        state: the last equilibrium.
    """

    rows: list[dict]
    reason: str
    state: Any

    def write_csv(self, comm: MPI.Comm, path) -> pathlib.Path:
        """The path as a CSV table (rank 0 writes, atomically; collective: a failure is raised
        on every rank)."""

        def write(tmp):
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(self.rows[0]))
                writer.writeheader()
                writer.writerows(self.rows)

        return atomic_write(comm, path, write, collective=False)

    def positions(self, i: int) -> np.ndarray:
        """The path (n, 2) of moving defect i."""
        return np.array([[r[f"x{i}"], r[f"y{i}"]] for r in self.rows])


def relax_defects(plate_or_factory, moving: Sequence[int], *, defects: Sequence | None = None,
                  mobility: float = 1.0, max_step: float = 0.05, tol: float = 1e-8,
                  margin: float | None = None, steps: int = 50, initial=None,
                  solve: Callable | None = None, radii: tuple[float, float] | None = None,
                  log: Callable[[str], None] | None = None) -> RelaxationPath:
    """Move chosen point defects along their forces until they vanish (damped gradient flow).

    Each step solves the plate with the defects where they are (from the previous state, so
    that a buckled branch is followed), measures the forces with
    :func:`~fvk_dolfinx.analysis.forces.defect_forces`, and
    moves every moving defect by ``mobility * F`` (explicit Euler), the largest displacement
    capped at ``max_step``. The mesh is not changed: a point defect may sit anywhere in a cell.

    Args:
        plate_or_factory: an FvKPlate whose moving defects have a ``core_radius`` (they are
            moved in place: their site is a Constant of the forms, no rebuilding), or a
            callable ``defects -> FvKPlate`` building the plate for a defect list (the same
            mesh and degree each time; needed for Dirac defects).
        moving: indices of the moving defects (WedgeDisclination or EdgeDislocation) in the
            plate's defect list (or in ``defects``).
        defects: the initial defect list, with a factory.
        mobility: step = mobility * F.
        max_step: the largest displacement of any defect per step.
        tol: stop when every moving defect's |F| is below it.
        margin: stop when a moving defect comes closer than this to the boundary or to
            another point defect (default: 2 max_step).
        steps: the step limit.
        initial: a state to start the first solve from (None: the plate's current state).
        solve: ``solve(plate, initial) -> FvKState`` (default ``plate.solve(initial)``).
        radii: the annulus (r1, r2) for all defects (default
            :func:`~fvk_dolfinx.analysis.forces.default_radii`).
        log: a callable for progress lines (printing on rank 0 is the caller's business).

    Returns:
        A :class:`RelaxationPath`.
    """
    factory = None if isinstance(plate_or_factory, FvKPlate) else plate_or_factory
    if factory is None:
        plate = plate_or_factory
        defects = list(plate.defects)
    elif defects is None:
        raise ValueError("relax_defects: with a factory, give the initial defects= list")
    defects = list(defects)
    _check_moving(defects, moving, built=factory is None)
    if not (mobility > 0 and max_step > 0 and steps >= 1):
        raise ValueError(f"mobility = {mobility!r}, max_step = {max_step!r}, steps = {steps!r}: "
                         "all must be positive")
    margin = 2 * max_step if margin is None else margin
    solve = solve or (lambda p, start: p.solve(start))
    rows: list[dict] = []
    state, reason = initial, "steps"
    for step in range(steps + 1):
        if factory is not None:
            plate = factory(defects)
        state = solve(plate, _transfer(state, plate))
        forces = {f["index"]: np.array(f["force"]) for f in defect_forces(state, radii=radii)}
        rows.append(_row(step, state, plate, defects, moving, forces, log))
        if max(np.linalg.norm(forces[i]) for i in moving) < tol:
            reason = "converged"
            break
        if step == steps:
            break
        hit = _too_close(plate, defects, moving, margin)
        if hit:
            reason = hit
            break
        _move(plate, defects, {i: mobility * forces[i] for i in moving}, max_step,
              in_place=factory is None)
        if factory is not None:
            plate.destroy()
    return RelaxationPath(rows, reason, state)


def _check_moving(defects: list, moving: Sequence[int], built: bool) -> None:
    """Refuse moving indices that are no point defect, and Dirac defects on a built plate."""
    for i in moving:
        if not (0 <= i < len(defects)) or not isinstance(defects[i], POINT_DEFECTS):
            raise ValueError(f"moving = {list(moving)!r}: index {i!r} is not a point defect "
                             f"(WedgeDisclination or EdgeDislocation) of the {len(defects)} given")
        if built and getattr(defects[i], "core_radius", None) is None:
            raise ValueError(f"relax_defects: defect {i} is a Dirac ({defects[i]!r}); on a built "
                             "plate only defects with a core_radius can move: give it one, or "
                             "pass a factory that builds a plate per step")


def _row(step: int, state, plate, defects, moving, forces, log) -> dict:
    """The path's row of one step (and its progress line)."""
    row = {"step": step, "pi": state.energies()["pi"], "max_abs_w": state.max_abs_deflection()}
    for i in moving:
        xy = plate.site(defects[i].site)[:2]
        row.update({f"x{i}": xy[0], f"y{i}": xy[1], f"Fx{i}": forces[i][0],
                    f"Fy{i}": forces[i][1]})
    if log is not None:
        log(f"step {step}: Pi = {row['pi']:.6g}, " + ", ".join(
            f"defect {i} at ({row[f'x{i}']:.4f}, {row[f'y{i}']:.4f}) F = "
            f"({row[f'Fx{i}']:.3e}, {row[f'Fy{i}']:.3e})" for i in moving))
    return row


def _move(plate, defects: list, move: dict, max_step: float, in_place: bool) -> None:
    """Move the defects by ``move`` (index -> displacement), the longest capped at max_step:
    in place (a cored site is a Constant of the plate's forms) or as new defects."""
    longest = max(np.linalg.norm(v) for v in move.values())
    scale = min(1.0, max_step / longest) if longest > 0 else 1.0
    for i, d in move.items():
        xy = plate.site(defects[i].site)[:2] + scale * d
        site = (float(xy[0]), float(xy[1]))
        if in_place:
            defects[i].site = site  # moves the core's Constant in the plate's forms
        else:
            defects[i] = dataclasses.replace(defects[i], site=site)


def _too_close(plate, defects, moving, margin) -> str | None:
    sites = {i: plate.site(d.site)[:2] for i, d in enumerate(defects)
             if isinstance(d, POINT_DEFECTS)}
    for i in moving:
        if distance_to_boundary(plate, sites[i]) < margin:
            return "boundary"
        if any(np.linalg.norm(sites[i] - s) < margin for j, s in sites.items() if j != i):
            return "collision"
    return None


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
