"""Pictures like the paper's figures, with pyvista off-screen.

* :func:`plot_deflection`: the warped surface w, coloured by w (3D view);
* :func:`plot_stresses`: the maps of sigma_11, sigma_22, sigma_12 (top view);
* :func:`plot_figure`: the paper's figure layout, w and the three stresses side by side;
* :func:`contact_sheet`: a grid of warped-w panels with captions (the paper's
  disclination-growth study), from :func:`surface_data` of each state.

Every function is collective: each rank turns its owned cells into VTK arrays
(``dolfinx.plot.vtk_mesh``), rank 0 gathers them, renders and writes the PNG (through a
temporary name, renamed when complete). Off-screen rendering with the system VTK needs an X
display; ``./fvk-env`` runs commands under ``xvfb-run``. Without a display the functions raise
:class:`NoDisplayError` on every rank (this module never starts a virtual display itself).
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Sequence

from mpi4py import MPI

import dolfinx.plot
import numpy as np
from dolfinx import fem

from fvk_dolfinx.io import atomic_write, derived_fields
from fvk_dolfinx.utils import on_root

__all__ = [
    "NoDisplayError",
    "contact_sheet",
    "gather_field",
    "is_flat",
    "plot_deflection",
    "plot_figure",
    "plot_stresses",
    "surface_data",
    "warp_label",
]

STRESS_LABELS = {"sigma_11": "sigma_11", "sigma_22": "sigma_22", "sigma_12": "sigma_12"}
CLIP_PERCENTILE = 99.0  # stress maps: colour range up to this percentile of |sigma|
# A deflection below this fraction of the plate's size is round-off (a flat state's w is
# ~1e-13): drawn flat, unscaled, never warped up to look buckled.
FLAT_FRACTION = 1e-10
WINDOW_PANEL = (600, 520)


class NoDisplayError(RuntimeError):
    """Off-screen pictures need an X display (e.g. ``xvfb-run``) and there is none."""


def _display_problem() -> str | None:
    """Why pictures cannot be rendered here (no pyvista, no display), or None."""
    try:
        import pyvista  # noqa: F401  (optional: imported only for pictures)
    except ImportError as e:
        return f"pyvista cannot be imported ({e}); install python3-pyvista"
    if not os.environ.get("DISPLAY") and not os.environ.get("FVK_NO_DISPLAY_OK"):
        return ("pictures need an X display for pyvista/VTK off-screen rendering and "
                "DISPLAY is not set: run under xvfb-run (./fvk-env does), e.g. "
                "'xvfb-run -a python3 ...', or switch pictures off "
                "([output] pictures = false, --no-pictures). Set FVK_NO_DISPLAY_OK=1 "
                "if your VTK renders without X (EGL/OSMesa build).")
    return None


def _check_display(comm: MPI.Comm) -> None:
    """Raise NoDisplayError on every rank if rank 0 has no display or no pyvista."""
    problem = on_root(comm, _display_problem, "checking the display")
    if problem:
        raise NoDisplayError(problem)


# --- gathering --------------------------------------------------------------------------------


def _cells(topology: np.ndarray) -> np.ndarray:
    """VTK topology [n, i_1..i_n, n, ...] of one cell type as an (N, n) array."""
    if topology.size == 0:
        return np.empty((0, 0), dtype=np.int64)
    n = int(topology[0])
    return topology.reshape(-1, n + 1)[:, 1:].astype(np.int64)


def gather_field(f: fem.Function, root: int = 0, keep: np.ndarray | None = None) -> dict | None:
    """The owned cells of a scalar Lagrange / DG Function as VTK arrays on ``root`` (collective).

    ``keep``: a mask of the owned cells to draw (None: all; a plate's holes are left out by
    :func:`sheet_cells`).

    Returns, on ``root``: ``{"points" (N, 3), "cells" (M, n), "cell_type", "values", "where"}``
    with ``where`` "point" (values per point) or "cell" (DG0, values per cell); None elsewhere.
    """
    V = f.function_space
    msh = V.mesh
    degree = V.ufl_element().basix_element.degree
    if degree == 0:
        topology, types, x = dolfinx.plot.vtk_mesh(msh)
        n_cells = msh.topology.index_map(msh.topology.dim).size_local
        values = f.x.array[:n_cells].real.copy()
        where = "cell"
    else:
        topology, types, x = dolfinx.plot.vtk_mesh(V)
        values = f.x.array[: len(x)].real.copy()
        where = "point"
    cells = _cells(np.asarray(topology))
    if keep is not None:  # --- holes hook: the sheet's cells only
        cells = cells[keep[: len(cells)]]
        values = values[keep[: len(values)]] if where == "cell" else values
    cell_type = int(types[0]) if len(types) else -1
    parts = msh.comm.gather((np.asarray(x, dtype=np.float64), cells, cell_type, values), root=root)
    if msh.comm.rank != root:
        return None
    points, all_cells, all_values, offset, ctype = [], [], [], 0, -1
    for xs, cs, ct, vs in parts:
        if len(cs):
            ctype = ct
            all_cells.append(cs + offset)
        points.append(xs)
        all_values.append(vs)
        offset += len(xs)
    points = np.concatenate(points)
    points = np.column_stack([points[:, :2], np.zeros(len(points))]) if points.shape[1] < 3 \
        else points.copy()
    points[:, 2] = 0.0
    return {"points": points, "cells": np.concatenate(all_cells), "cell_type": ctype,
            "values": np.concatenate(all_values), "where": where}


def _grid(data: dict, name: str):
    import pyvista

    cells = data["cells"]
    n = cells.shape[1]
    vtk_cells = np.column_stack([np.full(len(cells), n), cells]).ravel()
    grid = pyvista.UnstructuredGrid(vtk_cells, np.full(len(cells), data["cell_type"]),
                                    data["points"])
    if data["where"] == "cell":
        grid.cell_data[name] = data["values"]
    else:
        grid.point_data[name] = data["values"]
    grid.set_active_scalars(name)
    return grid


def surface_data(state, root: int = 0) -> dict | None:
    """The deflection of a state gathered on ``root`` (see :func:`gather_field`), for
    :func:`contact_sheet`; collective. Plain numpy arrays: keep many, the states can go."""
    return gather_field(state.deflection, root, keep=sheet_cells(state.plate))


def sheet_cells(plate) -> np.ndarray | None:
    """Mask of the owned cells a picture draws: the sheet's (None: all, a plate without
    holes; :meth:`fvk_dolfinx.holes.HoleModel.sheet_cells`)."""
    model = getattr(plate, "holes", None)
    return None if model is None else model.sheet_cells()


# --- drawing ----------------------------------------------------------------------------------


def _size_and_peak(data: dict) -> tuple[float, float]:
    pts = data["points"]
    size = float(np.max(np.ptp(pts[:, :2], axis=0))) if len(pts) else 1.0
    return size, float(np.max(np.abs(data["values"]), initial=0.0))


def is_flat(data: dict) -> bool:
    """Whether the gathered w (:func:`surface_data`) is flat: max|w| below ``FLAT_FRACTION``
    of the plate's size (round-off)."""
    size, peak = _size_and_peak(data)
    return peak <= FLAT_FRACTION * size


def _warp_factor(data: dict, warp: float | None, fraction: float = 0.25) -> float:
    """``warp``, or a factor that makes the largest |w| ``fraction`` of the plate's size
    (1 for a flat w: round-off is not magnified)."""
    if warp is not None:
        return float(warp)
    size, peak = _size_and_peak(data)
    if peak == 0.0 or is_flat(data):
        return 1.0
    factor = fraction * size / peak
    # a round number, and never flatten a visibly deformed plate
    return max(1.0, float(f"{factor:.1g}"))


def warp_label(data: dict, warp: float | None = None) -> tuple[float, str]:
    """The warp factor of w and the words for it: "w flat (max|w| = ...)" for round-off,
    "w scaled xF" when magnified, "w" otherwise."""
    factor = _warp_factor(data, warp)
    if warp is None and is_flat(data):
        return factor, f"w flat (max|w| = {_size_and_peak(data)[1]:.1e}, not magnified)"
    return factor, "w" + (f" scaled x{factor:g}" if factor != 1 else "")


def _add_surface(plotter, data: dict, factor: float, clim=None, cmap: str = "viridis",
                 bar_title: str = "w"):
    grid = _grid(data, "w")
    warped = grid.warp_by_scalar("w", factor=factor, normal=(0.0, 0.0, 1.0))
    plotter.add_mesh(warped, scalars="w", cmap=cmap, clim=clim, smooth_shading=True,
                     show_scalar_bar=True,
                     scalar_bar_args={"title": bar_title, "vertical": True, "fmt": "%.2e",
                                      "position_x": 0.87, "position_y": 0.1, "height": 0.7,
                                      "width": 0.08, "title_font_size": 14,
                                      "label_font_size": 11})
    rim = warped.extract_surface(nonlinear_subdivision=1).extract_feature_edges(
        boundary_edges=True, feature_edges=False, manifold_edges=False,
        non_manifold_edges=False)
    if rim.n_points:
        plotter.add_mesh(rim, color="black", line_width=1.5)
    plotter.view_isometric()
    plotter.camera.zoom(0.85)


def _add_map(plotter, data: dict, name: str, cmap: str = "coolwarm"):
    grid = _grid(data, name)
    # A point defect's core dominates the maximum: clip the colour range at a percentile so
    # that the far field shows (the scalar bar gives the clipped range).
    values = np.abs(data["values"])
    vmax = float(np.percentile(values, CLIP_PERCENTILE)) if len(values) else 0.0
    vmax = vmax or float(np.max(values, initial=0.0)) or 1.0
    plotter.add_mesh(grid, scalars=name, cmap=cmap, clim=(-vmax, vmax), show_scalar_bar=True,
                     scalar_bar_args={"title": STRESS_LABELS.get(name, name), "vertical": True,
                                      "fmt": "%.2e", "position_x": 0.83, "position_y": 0.1,
                                      "height": 0.75, "width": 0.08, "title_font_size": 14,
                                      "label_font_size": 11})
    plotter.view_xy()
    plotter.camera.zoom(1.15)


def _render(comm: MPI.Comm, path: pathlib.Path, draw, shape: tuple[int, int],
            size: tuple[int, int]) -> pathlib.Path:
    """Rank 0 draws with ``draw(plotter)`` and writes ``path`` atomically (collective)."""

    def write(tmp: pathlib.Path):
        import pyvista

        plotter = pyvista.Plotter(off_screen=True, shape=shape, window_size=size, border=False)
        plotter.set_background("white")
        try:
            draw(plotter)
            plotter.screenshot(str(tmp) + ".png")
        finally:
            plotter.close()
        os.replace(str(tmp) + ".png", tmp)

    return atomic_write(comm, path, write, collective=False)


def plot_deflection(state, path: str | os.PathLike, *, title: str = "", warp: float | None = None,
                    cmap: str = "viridis") -> pathlib.Path:
    """The warped surface w, coloured by w (collective; the PNG is written by rank 0).

    Args:
        state: An :class:`~fvk_dolfinx.state.FvKState`.
        path: PNG file.
        title: Text above the picture.
        warp: Factor of w in the warp (default: automatic, stated in the picture).
        cmap: Colour map.
    """
    comm = state.plate.comm
    _check_display(comm)
    data = surface_data(state)

    def draw(p):
        factor, words = warp_label(data, warp)
        _add_surface(p, data, factor, cmap=cmap)
        label = title + (f"\n({words})" if words != "w" else "")
        p.add_text(label, font_size=11, color="black", position="upper_left")

    return _render(comm, pathlib.Path(path), draw, (1, 1), WINDOW_PANEL)


def _stress_data(state) -> dict[str, dict | None]:
    fields = derived_fields(state)
    keep = sheet_cells(state.plate)
    return {name: gather_field(fields[name], keep=keep) for name in STRESS_LABELS}


def plot_stresses(state, path: str | os.PathLike, *, title: str = "") -> pathlib.Path:
    """Maps of sigma_11, sigma_22, sigma_12 side by side (collective)."""
    comm = state.plate.comm
    _check_display(comm)
    data = _stress_data(state)

    def draw(p):
        for j, name in enumerate(STRESS_LABELS):
            p.subplot(0, j)
            _add_map(p, data[name], name)
            p.add_text(STRESS_LABELS[name] + (f"   {title}" if title and j == 0 else ""),
                       font_size=11, color="black", position="upper_left")

    w, h = WINDOW_PANEL
    return _render(comm, pathlib.Path(path), draw, (1, 3), (3 * w, h))


def plot_figure(state, path: str | os.PathLike, *, title: str = "",
                warp: float | None = None) -> pathlib.Path:
    """The paper's figure layout: warped w, then the sigma_11, sigma_22, sigma_12 maps
    (collective)."""
    comm = state.plate.comm
    _check_display(comm)
    w_data = surface_data(state)
    s_data = _stress_data(state)

    def draw(p):
        p.subplot(0, 0)
        factor, label = warp_label(w_data, warp)
        _add_surface(p, w_data, factor)
        p.add_text((title + "\n" if title else "") + label, font_size=11, color="black",
                   position="upper_left")
        for j, name in enumerate(STRESS_LABELS, start=1):
            p.subplot(0, j)
            _add_map(p, s_data[name], name)
            p.add_text(STRESS_LABELS[name], font_size=12, color="black", position="upper_left")

    w, h = WINDOW_PANEL
    return _render(comm, pathlib.Path(path), draw, (1, 4), (4 * w, h))


def contact_sheet(panels: Sequence[tuple[dict | None, str]], path: str | os.PathLike, *,
                  ncols: int = 3, title: str = "", common_scale: bool = True,
                  comm: MPI.Comm = MPI.COMM_WORLD) -> pathlib.Path:
    """A grid of warped-w panels with captions (collective; data needed on rank 0 only).

    Args:
        panels: ``(surface_data(state), caption)`` per panel, in reading order.
        path: PNG file.
        ncols: Panels per row.
        title: Text at the top.
        common_scale: One warp factor and one colour range for all panels, so that sizes
            compare (else each panel its own).
        comm: Communicator.
    """
    _check_display(comm)
    nrows = max(1, math.ceil(len(panels) / ncols))

    def draw(p):
        datas = [d for d, _ in panels]
        peak = max(float(np.max(np.abs(d["values"]), initial=0.0)) for d in datas)
        common = None
        if common_scale:
            biggest = max(datas, key=lambda d: float(np.max(np.abs(d["values"]), initial=0.0)))
            common = _warp_factor(biggest, None)
        for i, (data, caption) in enumerate(panels):
            p.subplot(i // ncols, i % ncols)
            factor = common if common is not None else _warp_factor(data, None)
            clim = (-peak, peak) if common_scale and peak > 0 else None
            _add_surface(p, data, factor, clim=clim, cmap="viridis")
            extra = "  (flat)" if is_flat(data) else ("" if common_scale else f"  (x{factor:g})")
            p.add_text(f"{caption}{extra}", font_size=10, color="black", position="upper_left")
        if title:
            p.subplot(0, 0)
            scale = f"   [w scaled x{common:g} in every panel]" if common and common != 1 else ""
            p.add_text(title + scale, font_size=12, color="black", position="lower_left")

    w, h = (480, 420)
    return _render(comm, pathlib.Path(path), draw, (nrows, ncols), (ncols * w, nrows * h))
