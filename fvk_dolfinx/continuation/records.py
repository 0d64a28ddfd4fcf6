"""What a continuation run records: its settings, the points of a path, the CSV table, the
checkpoint, the result and its error, and the bifurcation diagram.

Every file here is written through `io.atomic_write` (a temporary name, then a rename), except
the CSV rows, which are appended and flushed one by one as the run goes; a row appended after
the last checkpoint is dropped again by `read_points` on resume.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import pathlib
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

from fvk_dolfinx.io import atomic_write
from fvk_dolfinx.utils import on_root

__all__ = [
    "CSV_COLUMNS",
    "KINDS",
    "ContinuationError",
    "ContinuationResult",
    "PathPoint",
    "Settings",
    "append_point",
    "check_layout",
    "plot_diagram",
    "point_to_row",
    "read_checkpoint",
    "read_points",
    "row_to_point",
    "write_checkpoint",
    "write_header",
]


@dataclasses.dataclass
class Settings:
    """Parameters of the continuation.

    Attributes:
        ds: initial arclength step.
        ds_min: smallest step before giving up (ContinuationError).
        ds_max: largest step.
        grow: step factor after a fast corrector (at most `fast_its` Newton iterations).
        fast_its: Newton iterations counted as fast.
        max_its: Newton iterations per corrector.
        atol: absolute tolerance on ||F||_2.
        rtol: tolerance on ||F||_2 relative to the predictor's residual.
        max_angle: largest turn of the tangent in one step (radians) before the step is redone
            with half the step.
        state_weight: w in the arclength norm w <x, x> + mu^2.
        event_tol: arclength bracket at which fold/bifurcation location stops.
        fold_tol: |t_lam| at which fold location stops.
        max_event_its: iterations of an event location.
        solver_options: KSP/PC options of the corrector (under PREFIX + "cont_").
        eps_options: SLEPc options of the kernel computation (under PREFIX + "cont_eps_").
        diagram_functional: functional on the diagram's vertical axis (default: the first).
    """

    ds: float = 0.1
    ds_min: float = 1e-4
    ds_max: float = 1.0
    grow: float = 1.5
    fast_its: int = 3
    max_its: int = 10
    atol: float = 1e-9  # the round-off floor of |F| reaches 1.75e-10 at 2.6e5 unknowns
    rtol: float = 1e-10
    max_angle: float = 0.5
    state_weight: float = 1.0
    event_tol: float = 1e-6
    fold_tol: float = 1e-8
    max_event_its: int = 60
    solver_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    eps_options: dict[str, Any] = dataclasses.field(default_factory=dict)
    diagram_functional: str | None = None


KINDS = ("start", "regular", "fold", "bifurcation", "target")


@dataclasses.dataclass
class PathPoint:
    """One point of a path (one CSV row).

    Attributes:
        step: accepted step that produced it (0: the start; events carry their step's number).
        kind: 'start', 'regular', 'fold', 'bifurcation' or 'target' (landed on lam_target).
        lam: parameter value.
        ds: the step's arclength (for an event: the arclength from the previous point).
        newton_its: corrector iterations.
        stability: unstable directions (None if unknown, and at folds, where it is ambiguous).
        arclength: cumulative arclength from the start of the path.
        functionals: the problem's functionals.
        tangent_lam: parameter component of the unit tangent (|t_lam| < fold_tol at a fold).
        eigenvalue: at a bifurcation, the eigenvalue of J nearest 0.
        bracket: arclength width of the final bracket of an event location.
        state_file: file name (in the output folder) of the state at a bifurcation.
    """

    step: int
    kind: str
    lam: float
    ds: float
    newton_its: int
    stability: int | None
    arclength: float
    functionals: dict[str, float]
    tangent_lam: float | None = None
    eigenvalue: float | None = None
    bracket: float | None = None
    state_file: str | None = None


@dataclasses.dataclass
class ContinuationResult:
    """The outcome of a run.

    Attributes:
        points: every point of the path, in path order (the CSV rows).
        u, lam: final state.
        tangent_u, tangent_lam: final unit tangent.
        status: 'target', 'max_steps', 'max_special' or 'failed'.
        csv_path, png_path, output_dir: files.
    """

    points: list[PathPoint]
    u: PETSc.Vec | None
    lam: float
    tangent_u: PETSc.Vec | None
    tangent_lam: float
    status: str
    csv_path: pathlib.Path
    png_path: pathlib.Path
    output_dir: pathlib.Path

    @property
    def folds(self) -> list[PathPoint]:
        """The located folds."""
        return [p for p in self.points if p.kind == "fold"]

    @property
    def bifurcations(self) -> list[PathPoint]:
        """The located bifurcations."""
        return [p for p in self.points if p.kind == "bifurcation"]

    def destroy(self) -> None:
        """Free the final state's vectors."""
        for v in (self.u, self.tangent_u):
            if v is not None:
                v.destroy()


class ContinuationError(RuntimeError):
    """The corrector failed down to the smallest step.

    Attributes:
        lam: parameter of the last good point.
        ds: the last step tried.
        residual: ||F|| of the last corrector iterate.
        result: the path up to the last good point (its files are intact).
    """

    def __init__(self, message: str, lam: float, ds: float, residual: float, result=None):
        super().__init__(message)
        self.lam, self.ds, self.residual, self.result = lam, ds, residual, result


# --- the CSV table --------------------------------------------------------------------------
CSV_COLUMNS = (
    "step", "kind", "lam", "ds", "newton_its", "stability", "arclength",
    "tangent_lam", "eigenvalue", "bracket", "state_file",
)  # fmt: skip


def point_to_row(p: PathPoint, names: list[str]) -> list[str]:
    """The CSV row of a point (`CSV_COLUMNS`, then the functionals `names`)."""
    def num(x):
        return "" if x is None else repr(float(x))

    fixed = [
        str(p.step), p.kind, num(p.lam), num(p.ds), str(p.newton_its),
        "" if p.stability is None else str(p.stability), num(p.arclength),
        num(p.tangent_lam), num(p.eigenvalue), num(p.bracket), p.state_file or "",
    ]  # fmt: skip
    return fixed + [num(p.functionals[n]) for n in names]


def row_to_point(row: dict[str, str], names: list[str]) -> PathPoint:
    """The point of a CSV row read by `csv.DictReader`."""
    def opt(key, kind=float):
        return None if row[key] == "" else kind(row[key])

    return PathPoint(
        step=int(row["step"]), kind=row["kind"], lam=float(row["lam"]), ds=float(row["ds"]),
        newton_its=int(row["newton_its"]), stability=opt("stability", int),
        arclength=float(row["arclength"]), functionals={n: float(row[n]) for n in names},
        tangent_lam=opt("tangent_lam"), eigenvalue=opt("eigenvalue"), bracket=opt("bracket"),
        state_file=row["state_file"] or None,
    )  # fmt: skip


def _write_table(comm: MPI.Comm, path: pathlib.Path, names: list[str],
                 rows: list[dict[str, str]]) -> None:
    """The table at path: its header and rows (rank 0's), atomically (collective)."""
    def write(tmp: pathlib.Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS) + names)
            writer.writeheader()
            writer.writerows(rows)

    atomic_write(comm, path, write, collective=False)


def write_header(comm: MPI.Comm, path: pathlib.Path, names: list[str]) -> None:
    """A new table at path with only its header (collective)."""
    _write_table(comm, path, names, [])


def append_point(comm: MPI.Comm, path: pathlib.Path, point: PathPoint,
                 names: list[str]) -> None:
    """Append a point's row to the table (rank 0, flushed to disk; collective)."""
    def append() -> None:
        with open(path, "a", newline="") as f:
            csv.writer(f).writerow(point_to_row(point, names))
            f.flush()
            os.fsync(f.fileno())

    on_root(comm, append)


def read_points(comm: MPI.Comm, path: pathlib.Path, names: list[str],
                rows: int) -> list[PathPoint]:
    """The first `rows` points of the table; rows after them (appended after the last
    checkpoint) are removed from the file (collective)."""
    def read() -> list[dict[str, str]]:
        with open(path, newline="") as f:
            table = list(csv.DictReader(f))
        if len(table) < rows:
            raise RuntimeError(f"{path} has {len(table)} rows, the checkpoint {rows}")
        return table

    table = on_root(comm, read)
    if len(table) > rows:
        _write_table(comm, path, names, table[:rows])
    return [row_to_point(r, names) for r in table[:rows]]


# --- the checkpoint -------------------------------------------------------------------------
def read_checkpoint(path: pathlib.Path) -> dict:
    """The checkpoint's record (local: any rank that sees the file)."""
    with open(path) as f:
        return json.load(f)


def write_checkpoint(comm: MPI.Comm, path: pathlib.Path, record: dict) -> None:
    """Commit a checkpoint: the json ``record`` at path, atomically; then the state files of
    the previous checkpoint (keys "state" and "tangent", in path's folder) that ``record`` no
    longer names are removed (collective)."""
    old = on_root(comm, lambda: read_checkpoint(path) if path.exists() else None)

    def write(tmp: pathlib.Path) -> None:
        with open(tmp, "w") as f:
            json.dump(record, f, indent=1)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(comm, path, write, collective=False)

    def remove_old() -> None:
        for key in ("state", "tangent"):
            if old[key] != record[key]:
                (path.parent / old[key]).unlink(missing_ok=True)

    if old is not None:
        on_root(comm, remove_old)


def check_layout(path: pathlib.Path, saved: dict, now: dict) -> None:
    """Refuse (ValueError) to resume the checkpoint at path if its layout ``saved`` differs
    from ``now`` (the ranks only count unless both are partition independent)."""
    keys = [k for k in sorted(set(saved) | set(now)) if k != "partition_independent"]
    if saved.get("partition_independent") and now.get("partition_independent"):
        keys.remove("ranks")
    differ = [k for k in keys if saved.get(k) != now.get(k)]
    if differ:
        raise ValueError(
            f"cannot resume {path}: it was written for another "
            + ("number of ranks or " if "ranks" in differ else "") + "discretisation ("
            + "; ".join(f"{k}: checkpoint {saved.get(k)!r}, now {now.get(k)!r}"
                        for k in differ)
            + "). Resume with the run's mesh, degree"
            + (f" and mpirun -n {saved['ranks']}" if "ranks" in differ else "")
            + ", or start the path again")


# --- the diagram ----------------------------------------------------------------------------
def _segment_stable(a: PathPoint, b: PathPoint) -> bool | None:
    """Stability of the path between two points (a special point's own count is ambiguous)."""
    special = ("fold", "bifurcation", "start")
    ref = a if b.kind in special and a.kind not in special else b
    return None if ref.stability is None else ref.stability == 0


def plot_diagram(
    paths: list[list[PathPoint]],
    path: str | os.PathLike,
    functional: str | None = None,
    labels: list[str] | None = None,
    title: str | None = None,
) -> None:
    """Draw lam against a functional: stable solid, unstable dashed, unknown dotted.

    Folds are marked with circles, bifurcations with stars. Call on one rank only (the engine
    calls it on rank 0); the file is written atomically.

    Args:
        paths: one list of points per branch.
        path: PNG file name.
        functional: vertical axis (default: the first functional).
        labels: legend entries, one per branch.
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    styles = {True: "-", False: "--", None: ":"}
    for i, points in enumerate(paths):
        if not points:
            continue
        name = functional or next(iter(points[0].functionals))
        color = f"C{i}"
        for a, b in zip(points[:-1], points[1:], strict=True):
            ax.plot([a.lam, b.lam], [a.functionals[name], b.functionals[name]],
                    styles[_segment_stable(a, b)], color=color, lw=1.5)  # fmt: skip
        ax.plot([], [], "-", color=color, label=labels[i] if labels else None)
        for kind, marker in (("fold", "o"), ("bifurcation", "*")):
            sel = [p for p in points if p.kind == kind]
            ax.plot([p.lam for p in sel], [p.functionals[name] for p in sel], marker,
                    color="k", ms=8, mfc="none" if kind == "fold" else "k", ls="none")  # fmt: skip
        ax.set_ylabel(name)
    ax.set_xlabel("lam")
    ax.plot([], [], "k-", label="stable")
    ax.plot([], [], "k--", label="unstable")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    try:
        atomic_write(MPI.COMM_SELF, path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    finally:
        plt.close(fig)
