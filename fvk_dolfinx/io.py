"""Files out of a solved plate: fields for ParaView (VTX or XDMF) and JSON summaries.

Every writer here is collective and never leaves half a file over a good one: the data go to a
temporary name in the destination folder (the same name on every rank), and after a barrier
rank 0 renames it over the destination. A run that dies while writing leaves the previous file
intact, plus a ``.tmp-*`` leftover.

Fields written by :func:`write_fields` (names as ParaView shows them):

* ``w`` and ``Phi`` (Lagrange, the plate's degree; P1 in XDMF),
* ``sigma_11 = Phi_22``, ``sigma_22 = Phi_11``, ``sigma_12 = -Phi_12`` and the Gaussian
  curvature ``K = det(Hess w)`` (discontinuous, degree ``2 (k - 2)``; DG0 in XDMF).

Example::

    state = plate.solve()
    write_fields(state, "out/edge1")           # out/edge1_w.bp, out/edge1_stress.bp
    write_json(comm, state.summary(), "out/edge1.json")
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import pathlib
import shutil
import uuid
from collections.abc import Callable
from typing import Any

from mpi4py import MPI

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.io import VTXWriter, XDMFFile

from fvk_dolfinx import compat, energy
from fvk_dolfinx.utils import on_root

__all__ = [
    "FORMATS",
    "OutputFolderError",
    "atomic_write",
    "check_output_folder",
    "clear_earlier_run",
    "earlier_run_files",
    "derived_fields",
    "jsonable",
    "write_fields",
    "write_json",
]

FORMATS = ("vtx", "xdmf")


def _temporary_name(comm: MPI.Comm, path: pathlib.Path) -> pathlib.Path:
    """A temporary sibling of ``path``, the same on every rank."""
    token = comm.bcast(f"{os.getpid()}-{uuid.uuid4().hex[:12]}" if comm.rank == 0 else None,
                       root=0)
    return path.with_name(f".{path.name}.tmp-{token}")


def _remove(path: pathlib.Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def atomic_write(comm: MPI.Comm, path: str | os.PathLike,
                 write: Callable[[pathlib.Path], Any], *, collective: bool = True,
                 siblings: tuple[str, ...] = ()) -> pathlib.Path:
    """Write ``path`` through a temporary name, then rename it (collective).

    Args:
        comm: Communicator; every rank must call.
        path: Destination (a file or, for VTX, a folder).
        write: Called as ``write(tmp_path)``: on every rank if ``collective`` (a parallel
            writer), else on rank 0 only.
        collective: See ``write``.
        siblings: Suffixes of companion files the writer makes next to ``tmp_path`` (e.g.
            ``".h5"`` for XDMF): renamed along, with their references inside the main file.

    Returns:
        The destination path. An error in ``write`` is raised on every rank and the
        destination is left as it was.
    """
    path = pathlib.Path(path)
    if comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    tmp = _temporary_name(comm, path)
    error = None
    try:
        if collective or comm.rank == 0:
            write(tmp)
    except Exception as exc:  # noqa: BLE001 - reported on every rank below, no deadlock
        error = f"{type(exc).__name__}: {exc}"
    errors = comm.allgather(error)
    comm.barrier()
    failed = next((e for e in errors if e is not None), None)
    if comm.rank == 0:
        if failed is not None:
            for p in [tmp] + [tmp.with_suffix(s) for s in siblings]:
                if p.exists():
                    _remove(p)
        else:
            for suffix in siblings:
                part = tmp.with_suffix(suffix)
                final = path.with_suffix(suffix)
                if part.exists():
                    _replace(part, final)
            if siblings and tmp.is_file():
                text = tmp.read_text()
                for suffix in siblings:
                    text = text.replace(tmp.with_suffix(suffix).name, path.with_suffix(suffix).name)
                tmp.write_text(text)
            _replace(tmp, path)
    comm.barrier()
    if failed is not None:
        raise RuntimeError(f"writing {path} failed: {failed}")
    return path


def _replace(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Rename ``src`` over ``dst``; a folder destination is moved aside first, then removed."""
    if dst.is_dir() and not dst.is_symlink():
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            _remove(old)
        os.replace(dst, old)
        os.replace(src, dst)
        _remove(old)
    else:
        os.replace(src, dst)


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays as Python numbers/lists and non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, pathlib.Path):
        return str(value)
    return value


def write_json(comm: MPI.Comm, data: dict, path: str | os.PathLike) -> pathlib.Path:
    """Write ``data`` (rank 0's copy) as indented JSON, atomically (collective)."""

    def write(tmp: pathlib.Path):
        with open(tmp, "w") as f:
            json.dump(jsonable(data), f, indent=2, sort_keys=False)
            f.write("\n")

    return atomic_write(comm, path, write, collective=False)


def derived_fields(state, degree: int | None = None) -> dict[str, fem.Function]:
    """The stress components and the Gaussian curvature as DG Functions of one space.

    Args:
        state: An :class:`~fvk_dolfinx.state.FvKState`.
        degree: DG degree (default ``2 (k - 2)``, exact for all four on affine cells).

    Returns:
        ``{"sigma_11", "sigma_22", "sigma_12", "K"}`` -> Function.
    """
    plate = state.plate
    k = plate.degree
    degree = 2 * (k - 2) if degree is None else degree
    w, phi = ufl.split(state.u)
    sigma = energy.airy_stress(phi)
    exprs = {
        "sigma_11": sigma[0, 0],
        "sigma_22": sigma[1, 1],
        "sigma_12": sigma[0, 1],
        "K": energy.gaussian_curvature(w),
    }
    V = fem.functionspace(plate.mesh, ("DG", degree))
    out = {}
    for name, expr in exprs.items():
        f = fem.Function(V, name=name)
        f.interpolate(fem.Expression(expr, compat.interpolation_points(V)))
        out[name] = f
    return out


def _primary_fields(state) -> list[fem.Function]:
    w, phi = state.deflection, state.airy
    w.name, phi.name = "w", "Phi"
    return [w, phi]


def _to_space(functions: list[fem.Function], V) -> list[fem.Function]:
    out = []
    for f in functions:
        g = fem.Function(V, name=f.name)
        g.interpolate(f)
        out.append(g)
    return out


def write_fields(state, stem: str | os.PathLike, fmt: str = "vtx") -> list[pathlib.Path]:
    """Write w, Phi, the stresses and the Gaussian curvature for ParaView (collective).

    Args:
        state: An :class:`~fvk_dolfinx.state.FvKState`.
        stem: Path without suffix; VTX gives ``STEM_w.bp`` (w, Phi) and ``STEM_stress.bp``
            (sigma_11, sigma_22, sigma_12, K), XDMF gives ``STEM.xdmf`` and ``STEM.h5`` with w, Phi
            in P1 and the rest in DG0 (XDMF takes fields of the mesh's own degree only).
        fmt: "vtx" or "xdmf".

    Returns:
        The paths written.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown field format {fmt!r}; allowed: {', '.join(FORMATS)}")
    comm = state.plate.comm
    stem = pathlib.Path(stem)
    primary, derived = _primary_fields(state), list(derived_fields(state).values())
    if fmt == "vtx":
        paths = []
        for suffix, fields in (("_w.bp", primary), ("_stress.bp", derived)):
            def write(tmp, fields=fields):
                with VTXWriter(comm, str(tmp), fields, engine="BP4") as vtx:
                    vtx.write(0.0)
            paths.append(atomic_write(comm, stem.with_name(stem.name + suffix), write))
        return paths

    msh = state.plate.mesh
    p1 = _to_space(primary, fem.functionspace(msh, ("Lagrange", 1)))
    dg0 = _to_space(derived, fem.functionspace(msh, ("DG", 0)))

    def write(tmp):
        with XDMFFile(comm, str(tmp), "w") as xdmf:
            xdmf.write_mesh(msh)
            for f in p1 + dg0:
                xdmf.write_function(f, 0.0)

    # with_name, not with_suffix: a stem with a dot ("edge2.v2") keeps its whole name
    xdmf = atomic_write(comm, stem.with_name(stem.name + ".xdmf"), write, siblings=(".h5",))
    return [xdmf, xdmf.with_suffix(".h5")]


# --- the output folder of a run ------------------------------------------------------------------


class OutputFolderError(OSError):
    """An output folder that cannot take a run's files (found before any work is done)."""


# The files a run called NAME writes (run_case: summary, fields, pictures; the continuation
# engine: NAME_path*, NAME_branch*): what ``--overwrite`` removes even without a summary.
_RUN_PATTERNS = ("{n}.json", "{n}.png", "{n}_w.png", "{n}_w.bp", "{n}_stress.bp", "{n}.xdmf",
                 "{n}.h5", "{n}_path.*", "{n}_path_*", "{n}_branch.*", "{n}_branch_*",
                 ".{n}*.tmp-*")


def earlier_run_files(folder: str | os.PathLike, name: str) -> list[pathlib.Path]:
    """The files of an earlier run called ``name`` in ``folder`` (local, not collective): those
    listed in its summary ``NAME.json`` (key ``files``) and those matching the run's names."""
    folder = pathlib.Path(folder)
    found: set[pathlib.Path] = set()
    summary = folder / f"{name}.json"
    if summary.is_file():
        try:
            listed = json.loads(summary.read_text()).get("files", [])
        except (OSError, ValueError, AttributeError):
            listed = []
        for f in listed if isinstance(listed, list) else []:
            p = folder / str(f)
            # only names inside the folder: a summary must not send us elsewhere
            if p.parent == folder and (p.exists() or p.is_symlink()):
                found.add(p)
    for pattern in _RUN_PATTERNS:
        found.update(folder.glob(pattern.format(n=glob.escape(name))))
    return sorted(found)


def _check_folder(path: pathlib.Path, name: str, overwrite: bool) -> str | None:
    """Rank 0: create and test-write ``path``; the problem as a sentence, or None."""
    for parent in [path, *path.parents]:
        if parent.exists() and not parent.is_dir():
            where = "is a file" if parent == path else f"is under {str(parent)!r}, a file"
            return f"output folder {str(path)!r} {where}, not a folder; give another -o/--output"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return (f"cannot create the output folder {str(path)!r}: {e.strerror}; give a folder "
                "you can write (-o/--output)")
    probe = path / f".fvk-write-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        with open(probe, "w") as f:
            f.write("test\n")
        probe.unlink()
    except OSError as e:
        return (f"cannot write in the output folder {str(path)!r}: {e.strerror}; give a folder "
                "you can write (-o/--output)")
    others = [p for p in path.iterdir() if not p.name.startswith(".fvk-write-test-")]
    if others and not overwrite:
        mine = earlier_run_files(path, name)
        what = (f"holds an earlier run of {name!r} ({len(mine)} file(s), e.g. {mine[0].name})"
                if mine else f"is not empty ({len(others)} entries, e.g. {others[0].name})")
        return (f"output folder {str(path)!r} {what}; give --overwrite to replace that run "
                "(its files are removed first, other files are kept), or another "
                "-o/--output")
    return None


def check_output_folder(comm: MPI.Comm, path: str | os.PathLike, name: str, *,
                        overwrite: bool = False) -> pathlib.Path:
    """Make sure a run called ``name`` can write into ``path``, before any work (collective).

    The folder is created (with its parents) and a test file is written and removed. A
    non-empty folder is refused unless ``overwrite``. Raises :class:`OutputFolderError` on
    every rank, with the reason and what to do.
    """
    path = pathlib.Path(path)
    problem = on_root(comm, lambda: _check_folder(path, name, overwrite), "checking the output "
                      "folder")
    if problem:
        raise OutputFolderError(problem)
    return path


def clear_earlier_run(comm: MPI.Comm, path: str | os.PathLike, name: str) -> list[str]:
    """Remove the files of an earlier run called ``name`` from ``path`` (see
    :func:`earlier_run_files`) and return their names (collective; rank 0 removes, an error
    there is raised on every rank)."""

    def remove():
        removed = []
        for p in earlier_run_files(path, name):
            _remove(p)
            removed.append(p.name)
        return removed

    return on_root(comm, remove)


def demo_parser(demo_file: str, h: float, description: str | None = None
                ) -> argparse.ArgumentParser:
    """The demos' command line: ``--h`` (env FVK_DEMO_H) and ``-o``/``--output`` (env
    FVK_DEMO_OUTPUT, a root folder; default ``output/`` beside the demo), the folder being
    ``<root>/<demo name>``.

    Add arguments to the parser as a demo needs; parse with ``parse_args()``, which refuses an
    unknown argument or a typo (argparse's usage message naming it, exit status 2) instead of
    running into the default folder. There is no pass-through of PETSc options: petsc4py is
    initialised without the command line (``-snes_monitor`` there never reached PETSc), and the
    solvers' options are the plate's ``petsc_options`` / ``snes_options``, set in the demo.
    """
    demo = pathlib.Path(demo_file)
    root = pathlib.Path(os.environ.get("FVK_DEMO_OUTPUT", demo.parent / "output"))
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--h", type=float, default=float(os.environ.get("FVK_DEMO_H", h)),
                        help="mesh size (env FVK_DEMO_H)")
    parser.add_argument("-o", "--output", type=pathlib.Path, default=root / demo.stem,
                        help="output folder (env FVK_DEMO_OUTPUT: the root of the folders)")
    return parser
