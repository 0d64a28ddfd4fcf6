"""gmsh models as Geometries: a session on rank 0, and reading a meshed model's physical groups.

:func:`from_gmsh` takes a user's gmsh model or a ``.msh`` / ``.geo`` file, names taken from the
physical groups; the builders of :mod:`fvk_dolfinx.geometry.meshing` read their own models the
same way (:func:`inspect_model`). gmsh runs on rank 0 only (:func:`gmsh_session`); the mesh is
distributed with ghost mode ``shared_facet`` (interior facet integrals). Bad input raises a
``ValueError`` on every rank: the verdict is reached on rank 0 and broadcast, so no rank is left
waiting in a collective call.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Mapping
from contextlib import contextmanager
from typing import Any

from mpi4py import MPI

import gmsh
import numpy as np

from fvk_dolfinx import compat
from fvk_dolfinx.geometry.geometry import Geometry, make_geometry
from fvk_dolfinx.geometry.holes import declare_holes
from fvk_dolfinx.utils import on_root

__all__ = ["GMSH_STAGE", "from_gmsh", "gmsh_session", "inspect_model"]

# gmsh options this package sets; their previous values are restored afterwards, so that a gmsh
# session the user opened is left as it was found.
_GMSH_OPTIONS = (
    "General.Terminal",
    "Mesh.MeshSizeMax",
    "Mesh.MeshSizeFromPoints",
    "Mesh.MeshSizeFromCurvature",
    "Mesh.MeshSizeExtendFromBoundary",
)
_model_counter = itertools.count()

# gmsh runs on rank 0 (fvk_dolfinx.utils.on_root); a ValueError (bad input) stays one, a gmsh
# error is raised on every rank as a RuntimeError naming this stage
GMSH_STAGE = "gmsh stage on rank 0"


@contextmanager
def gmsh_session(comm: MPI.Comm, verbose: bool):
    """On rank 0, a fresh gmsh model (gmsh started if needed), removed on exit; None elsewhere.

    A session the caller had open stays open, with its options and current model restored.
    """
    if comm.rank != 0:
        yield None
        return
    started = not gmsh.isInitialized()
    if started:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    saved = {opt: gmsh.option.getNumber(opt) for opt in _GMSH_OPTIONS}
    previous = None if started else gmsh.model.getCurrent()
    gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
    gmsh.model.add(f"fvk_dolfinx_{next(_model_counter)}")
    try:
        yield gmsh.model
    finally:
        gmsh.model.remove()
        if started:
            gmsh.finalize()
        else:
            for opt, value in saved.items():
                gmsh.option.setNumber(opt, value)
            if previous is not None:
                try:
                    gmsh.model.setCurrent(previous)
                except Exception:  # noqa: BLE001 - the caller's model may have had no name
                    pass


# --- reading a meshed gmsh model (rank 0) ------------------------------------------------------

_KINDS = {0: "point", 1: "curve", 2: "surface"}


def _physical_groups(model) -> dict[int, dict[str, int]]:
    """dim -> {name: physical tag}; unnamed groups are called e.g. 'curve_7'."""
    groups: dict[int, dict[str, int]] = {0: {}, 1: {}, 2: {}}
    seen: dict[str, tuple[int, int]] = {}
    for dim, tag in model.getPhysicalGroups():
        if dim not in groups:
            raise ValueError(
                f"physical group of dimension {dim} (tag {tag}) found: only 2D plates are "
                "supported (physical surfaces, curves and points)"
            )
        name = model.getPhysicalName(dim, tag) or f"{_KINDS[dim]}_{tag}"
        if name in seen:
            raise ValueError(
                f"name {name!r} is used twice (physical groups {seen[name]} and {(dim, tag)}); "
                "names must be unique over points, curves and surfaces"
            )
        seen[name] = (dim, tag)
        groups[dim][name] = tag
    if not groups[2]:
        raise ValueError(
            "the gmsh model has no physical surface: name the plate with e.g. "
            'Physical Surface("plate") = {...} (gmsh.model.addPhysicalGroup(2, tags, name=...)); '
            "cells outside physical surfaces are not part of the mesh"
        )
    return groups


def _check_disjoint_groups(model, groups: dict[int, dict[str, int]]) -> None:
    """An entity in two physical groups of one dimension would need two tags on one facet/cell."""
    for dim in (1, 2):
        owner: dict[int, str] = {}
        for name, tag in groups[dim].items():
            for entity in model.getEntitiesForPhysicalGroup(dim, tag):
                if int(entity) in owner:
                    raise ValueError(
                        f"gmsh {_KINDS[dim]} {int(entity)} is in two physical groups, "
                        f"{owner[int(entity)]!r} and {name!r}: one tag per facet/cell only"
                    )
                owner[int(entity)] = name


def _primary_elements(model, dim: int, entity: int) -> list[np.ndarray]:
    """Node tags of the elements of an entity, vertex nodes only, one array per element type."""
    out = []
    types, _, node_tags = model.mesh.getElements(dim, entity)
    for etype, nodes in zip(types, node_tags, strict=True):
        props = model.mesh.getElementProperties(etype)
        num_nodes, num_primary = props[3], props[5]
        out.append(np.asarray(nodes, dtype=np.int64).reshape(-1, num_nodes)[:, :num_primary])
    return out


def _edge_keys(a: np.ndarray, b: np.ndarray, base: int) -> np.ndarray:
    return np.minimum(a, b) * base + np.maximum(a, b)


def _surface_mesh(model, surfaces: Mapping[str, int]) -> tuple[np.ndarray, np.ndarray, int]:
    """Vertex nodes of the cells dolfinx will keep, their edges (keys) and multiplicities."""
    cells = [
        c
        for tag in surfaces.values()
        for entity in model.getEntitiesForPhysicalGroup(2, tag)
        for c in _primary_elements(model, 2, int(entity))
    ]
    if not cells or sum(len(c) for c in cells) == 0:
        raise ValueError("the physical surfaces hold no mesh cells (was the model meshed?)")
    base = int(max(c.max() for c in cells if len(c))) + 1
    keys = np.concatenate(
        [
            _edge_keys(c[:, i], c[:, (i + 1) % c.shape[1]], base)
            for c in cells
            for i in range(c.shape[1])
        ]
    )
    edge_keys, counts = np.unique(keys, return_counts=True)
    nodes = np.unique(np.concatenate([c.ravel() for c in cells]))
    return nodes, np.stack([edge_keys, counts]), base


def _edge_multiplicity(edges: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Number of cells at each edge key (0 if the edge is not an edge of the cell mesh)."""
    edge_keys, counts = edges
    pos = np.clip(np.searchsorted(edge_keys, keys), 0, len(edge_keys) - 1)
    return np.where(edge_keys[pos] == keys, counts[pos], 0)


def _describe(describe: Mapping[str, str], name: str, default: str) -> str:
    return describe.get(name, default)


def _classify_curves(
    model, groups: Mapping[str, int], edges: np.ndarray, base: int, describe: Mapping[str, str]
) -> tuple[dict[str, int], dict[str, int]]:
    """Physical curves -> (boundary edges, interior curves), by how many cells share each facet."""
    boundary, interior = {}, {}
    for name, tag in groups.items():
        segments = [
            s
            for entity in model.getEntitiesForPhysicalGroup(1, tag)
            for s in _primary_elements(model, 1, int(entity))
        ]
        segments = np.concatenate(segments) if segments else np.empty((0, 2), np.int64)
        what = _describe(describe, name, f"physical curve {name!r} (tag {tag})")
        if len(segments) == 0:
            raise ValueError(f"{what} has no mesh elements")
        counts = _edge_multiplicity(edges, _edge_keys(segments[:, 0], segments[:, 1], base))
        if np.any(counts == 0):
            raise ValueError(
                f"{what} is not inside the domain: it cannot be embedded in the mesh (some of "
                "its mesh segments are not edges of the plate's cells)"
            )
        if np.all(counts == 1):
            boundary[name] = tag
        elif np.all(counts == 2):
            interior[name] = tag
        else:
            raise ValueError(f"{what} lies partly on the boundary and partly inside the domain")
    return boundary, interior


def _point_coordinates(
    model, groups: Mapping[str, int], nodes: np.ndarray, describe: Mapping[str, str]
) -> dict[str, np.ndarray]:
    """Physical points -> coordinates of their mesh node, which must be a vertex of a cell."""
    points = {}
    for name, tag in groups.items():
        entities = model.getEntitiesForPhysicalGroup(0, tag)
        if len(entities) != 1:
            raise ValueError(
                f"physical point {name!r} (tag {tag}) holds {len(entities)} gmsh points; "
                "a named point must be exactly one"
            )
        node_tags, coords, _ = model.mesh.getNodes(0, int(entities[0]))
        what = _describe(describe, name, f"physical point {name!r} (tag {tag})")
        if len(node_tags) != 1 or not np.isin(node_tags, nodes).all():
            raise ValueError(f"{what} is outside the domain: it is not a vertex of the mesh")
        points[name] = np.asarray(coords, dtype=np.float64).reshape(3)
    return points


def inspect_model(model, describe: Mapping[str, str] | None = None) -> dict[str, dict]:
    """Rank 0: names and tags of a meshed model, checked; the meta data Geometry is built from."""
    describe = describe or {}
    groups = _physical_groups(model)
    _check_disjoint_groups(model, groups)
    nodes, edges, base = _surface_mesh(model, groups[2])
    boundary, interior = _classify_curves(model, groups[1], edges, base, describe)
    points = _point_coordinates(model, groups[0], nodes, describe)
    return {"regions": dict(groups[2]), "edges": boundary, "curves": interior, "points": points}


def _check_required(meta: Mapping[str, dict], require: Iterable[str]) -> None:
    known = [n for table in meta.values() for n in table]
    missing = [n for n in require if n not in known]
    if missing:
        raise ValueError(f"named groups {missing} not found; the model has {sorted(known)}")


def _is_meshed(model) -> bool:
    return len(model.mesh.getNodes()[0]) > 0


# --- from_gmsh --------------------------------------------------------------------------------


def from_gmsh(
    comm: MPI.Comm,
    model_or_path: Any,
    gdim: int = 2,
    *,
    require: Iterable[str] = (),
    verbose: bool = False,
    holes: Iterable[str] = (),
) -> Geometry:
    """A Geometry from a user's gmsh model or a ``.msh`` (or ``.geo``) file.

    Naming convention (physical-group names become the names; an unnamed group of tag ``t`` is
    called ``surface_t``, ``curve_t`` or ``point_t``):

    * physical surfaces -> ``regions`` (only their cells make up the mesh);
    * physical curves on the boundary (each mesh segment on one cell) -> ``edges``;
    * physical curves inside (each mesh segment between two cells, i.e. embedded) -> ``curves``;
      a curve partly on the boundary and partly inside is an error;
    * physical points (one gmsh point each, a vertex of the mesh) -> ``points``.

    The tag values are the physical tags. Names must be unique over all groups, and a gmsh
    entity may belong to one physical group of its dimension only (a facet carries one tag).

    Args:
        comm: Communicator of the mesh.
        model_or_path: On rank 0, ``gmsh.model`` (the current model of a session the caller
            opened, meshed or not; meshed in 2D here if not, and left open) or a path to a
            ``.msh`` / ``.geo`` file (read in a session of its own). Ignored on other ranks.
        gdim: Geometric dimension of the mesh coordinates.
        require: Names that must be present (a clear error otherwise).
        verbose: Let gmsh print on rank 0 (file input only).
        holes: Names of physical surfaces that are holes (meshed, so that the mesh is simply
            connected): a HoledGeometry (:func:`fvk_dolfinx.geometry.holes.declare_holes`). A
            plate refuses a mesh with a hole that has no cells.

    Returns:
        The Geometry.

    Raises:
        ValueError: On every rank, for a missing file, a model without physical surface,
            repeated names, missing required names, or a curve/point not on the mesh.
    """
    is_path = comm.bcast(isinstance(model_or_path, (str, os.PathLike)), root=0)
    if is_path:
        with gmsh_session(comm, verbose) as model:
            meta = on_root(comm, lambda: _read_file(model, model_or_path, require), GMSH_STAGE)
            mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim)
    else:
        model = model_or_path if comm.rank == 0 else None
        meta = on_root(comm, lambda: _read_user_model(model, require), GMSH_STAGE)
        mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim)
    geometry = make_geometry(comm, mesh, cell_tags, facet_tags, meta)
    holes = [holes] if isinstance(holes, str) else list(holes)
    if holes:  # --- holes hook: physical surfaces declared holes (fvk_dolfinx.geometry.holes)
        return declare_holes(geometry, holes)
    return geometry


def _read_file(model, path, require: Iterable[str]) -> dict:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"gmsh file {path!r} does not exist")
    gmsh.merge(path)
    return _read_user_model(model, require)


def _read_user_model(model, require: Iterable[str]) -> dict:
    """Rank 0: the meta data of a gmsh model, meshed in 2D here if it is not yet."""
    if model is None or not hasattr(model, "getPhysicalGroups"):
        raise ValueError(f"expected gmsh.model or a file path on rank 0, got {model!r}")
    if not _is_meshed(model):
        model.mesh.generate(2)
    meta = inspect_model(model)
    _check_required(meta, require)
    return meta
