"""What a defect-dynamics run records (issue 21): the trajectory table, its events, the CSV,
JSON and picture of the paths, and the checkpoint a run resumes from.

:func:`~fvk_dolfinx.analysis.dynamics.evolve_defects` fills a :class:`Trajectory`; every
accepted step is a row with the physical time ``t`` and, per defect (by name), its site and
force (NaN once it has annihilated or left the sheet). Files are written atomically
(:func:`fvk_dolfinx.io.atomic_write`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
from typing import Any

from mpi4py import MPI

import numpy as np

from fvk_dolfinx.io import atomic_write, write_json

__all__ = ["Trajectory", "read_checkpoint"]


@dataclasses.dataclass
class Trajectory:
    """A defect-dynamics run: one row per accepted step, the events, how it ended.

    Attributes:
        names: every point defect's name, in the order of the initial list.
        rows: dicts with ``step``, ``t``, ``dt`` (the step that led here), ``pi``,
            ``max_abs_w``, ``alive`` (the number of point defects left), ``rejected`` (the
            steps rejected before this one), ``stability`` (with ``stability=True``: the
            unstable directions of the step's equilibrium), then per name ``x_NAME``, ``y_NAME``,
            ``Fx_NAME``, ``Fy_NAME`` (NaN once removed).
        events: dicts with ``kind`` ("annihilation", "exit", "clamped_edge",
            "simply_supported_edge", "pin", "collision", "obstacle", "branch_switch",
            "solve_failed", "step_failed"), ``t``,
            ``step``, ``defects`` (names), ``distance``, ``cause`` ("capture" within the
            capture radius or exit distance, "force" where the force could no longer be
            measured), ``message``.
        reason: "t_end", "steps" (the step limit), "empty" (no point defect left), or the
            kind of the event that stopped the run.
        state: the last equilibrium.
        defects: the defects left (the fixed sources and the surviving point defects).
    """

    names: list[str]
    rows: list[dict] = dataclasses.field(default_factory=list)
    events: list[dict] = dataclasses.field(default_factory=list)
    reason: str = "steps"
    state: Any = None
    defects: list = dataclasses.field(default_factory=list)

    def times(self) -> np.ndarray:
        """The times of the rows."""
        return np.array([r["t"] for r in self.rows])

    def positions(self, name: str) -> np.ndarray:
        """The path (n, 2) of a defect by name (NaN rows once it is gone)."""
        if name not in self.names:
            raise KeyError(f"no defect named {name!r}; the trajectory's defects are "
                           f"{', '.join(self.names)}")
        return np.array([[r[f"x_{name}"], r[f"y_{name}"]] for r in self.rows])

    def forces(self, name: str) -> np.ndarray:
        """The force (n, 2) on a defect by name along the run."""
        return np.array([[r[f"Fx_{name}"], r[f"Fy_{name}"]] for r in self.rows])

    def event(self, kind: str) -> dict | None:
        """The first event of a kind, or None."""
        return next((e for e in self.events if e["kind"] == kind), None)

    def survivors(self) -> np.ndarray:
        """(t, number of point defects left) along the run."""
        return np.array([[r["t"], r["alive"]] for r in self.rows])

    def summary(self) -> dict:
        """The run as a JSON-able dict."""
        return {"reason": self.reason, "names": self.names, "events": self.events,
                "steps": len(self.rows) - 1, "t": self.rows[-1]["t"] if self.rows else 0.0,
                "rejected": sum(r["rejected"] for r in self.rows), "rows": self.rows}

    def write_csv(self, comm: MPI.Comm, path) -> pathlib.Path:
        """The rows as a CSV table (rank 0 writes, atomically; collective)."""
        rows = self.rows

        def write(tmp):
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)

        return atomic_write(comm, path, write, collective=False)

    def write_json(self, comm: MPI.Comm, path) -> pathlib.Path:
        """:meth:`summary` as JSON (rank 0 writes, atomically; collective)."""
        return write_json(comm, self.summary(), path)

    def plot_paths(self, comm: MPI.Comm, path, *, title: str = "", boundary=None
                   ) -> pathlib.Path:
        """A picture of the paths (rank 0 draws, atomically; collective): each defect's path,
        a dot where it started, a cross where it annihilated or left; ``boundary`` (n, 2, 2)
        segments drawn in grey."""
        path = pathlib.Path(path)
        if comm.rank == 0:
            _draw_paths(self, path, title, boundary)
        comm.barrier()
        return path


def _draw_paths(traj: Trajectory, path: pathlib.Path, title: str, boundary) -> None:
    import matplotlib  # an optional dependency, needed only for pictures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5.0))
    if boundary is not None:
        for a, b in np.asarray(boundary):
            ax.plot([a[0], b[0]], [a[1], b[1]], color="0.6", lw=0.8)
    for k, name in enumerate(traj.names):
        xy = traj.positions(name)
        ok = np.isfinite(xy[:, 0])
        if not ok.any():
            continue
        color = f"C{k % 10}"
        ax.plot(xy[ok, 0], xy[ok, 1], "-", color=color, lw=1.2)
        ax.plot(xy[ok][0, 0], xy[ok][0, 1], "o", color=color, ms=4)
        if not ok[-1]:
            ax.plot(xy[ok][-1, 0], xy[ok][-1, 1], "x", color="k", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    n_ann = sum(e["kind"] == "annihilation" for e in traj.events)
    n_exit = sum(e["kind"] == "exit" for e in traj.events)
    end = traj.rows[-1]["t"] if traj.rows else 0.0
    ax.set_title(title or f"defect paths to t = {end:.4g}: {n_ann} annihilation(s), "
                 f"{n_exit} exit(s)", fontsize=9)
    fig.tight_layout()
    try:
        atomic_write(MPI.COMM_SELF, path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    finally:
        plt.close(fig)


def checkpoint_data(traj: Trajectory, t: float, dt: float, sites: dict, fields_done: list,
                    state_file: str) -> dict:
    """What a checkpoint holds: the run so far, the next step and the defects left."""
    return {"t": t, "dt": dt, "sites": {k: [float(v[0]), float(v[1])] for k, v in sites.items()},
            "names": traj.names, "rows": traj.rows, "events": traj.events,
            "fields_done": list(fields_done), "state_file": state_file}


def read_checkpoint(comm: MPI.Comm, path) -> dict:
    """A checkpoint written by a run (rank 0 reads, broadcast; collective). NaN values come
    back from JSON's null."""

    path = pathlib.Path(path)

    def load():
        try:
            return json.loads(path.read_text()), None
        except (OSError, ValueError) as e:
            return None, f"cannot resume from {str(path)!r}: {e}"

    data, error = comm.bcast(load() if comm.rank == 0 else None, root=0)
    if error is not None:
        raise ValueError(error)
    for row in data["rows"]:
        for k, v in row.items():
            if v is None:
                row[k] = math.nan
    return data
