"""Plates with named, gmsh-tagged subdomains: where the defects and the boundary conditions live.

A defect sits on a tagged entity of the mesh: a disclination or an edge dislocation on a named
point (a mesh vertex), a dislocation line or loop (a fold line) on a named curve (mesh facets lie
exactly on it), growth on a named region (cells), boundary conditions on a named boundary edge.
Every builder returns a :class:`Geometry` holding the mesh and the tags:

* :func:`rectangle`, :func:`disc`, :func:`polygon` build the domain with gmsh's OpenCASCADE
  kernel and embed the named points, curves and regions with a boolean ``fragment`` (which also
  handles curves that cross each other or end on the boundary);
* :func:`from_gmsh` takes a user's gmsh model or a ``.msh`` / ``.geo`` file, names taken from
  the physical groups;
* :func:`paper_plate` gives the paper's 2 x 2 plates.

gmsh runs on rank 0 only; the mesh is distributed with ghost mode ``shared_facet`` (interior
facet integrals). Bad input raises a ``ValueError`` on every rank: the verdict is reached on
rank 0 and broadcast, so no rank is left waiting in a collective call.

Example:
    The paper's plate with a fold line on Y = 1::

        geo = rectangle(MPI.COMM_WORLD, h=0.05, curves={"fold": Segment((0, 1), (2, 1))})
        dx, ds, dS = geo.measures()  # the fold's facets: dS(geo.curve_tag("fold"))
        assert abs(geo.length("fold") - 2) < 1e-12
"""

from __future__ import annotations

import inspect
import itertools
import math
import os
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from mpi4py import MPI

import dolfinx
import gmsh
import numpy as np
import numpy.typing as npt
import ufl

from fvk_dolfinx import compat
from fvk_dolfinx.utils import on_root

__all__ = [
    "PAPER_CASES",
    "Circle",
    "Geometry",
    "Polyline",
    "Segment",
    "UnknownNameError",
    "disc",
    "from_gmsh",
    "locate_vertex",
    "paper_plate",
    "polygon",
    "rectangle",
]

BULK = "bulk"
RECTANGLE_EDGES = ("bottom", "right", "top", "left")
DISC_EDGE = "boundary"
PAPER_CASES = ("centre_point", "line_y1", "lines_x1_y1", "loop")

# gmsh options this module sets; their previous values are restored afterwards, so that a gmsh
# session the user opened is left as it was found.
_GMSH_OPTIONS = (
    "General.Terminal",
    "Mesh.MeshSizeMax",
    "Mesh.MeshSizeFromPoints",
    "Mesh.MeshSizeFromCurvature",
    "Mesh.MeshSizeExtendFromBoundary",
)
_model_counter = itertools.count()
_GRADING = 2.0  # width of the size transition of `refine`, per unit of size difference


# --- curve and region specifications ----------------------------------------------------------


def _as_xy(value: Any, what: str) -> tuple[float, float]:
    """A 2D point as a tuple of two finite floats (a third coordinate must be 0)."""
    try:
        xy = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a point (x, y), got {value!r}") from None
    if xy.size == 3 and xy[2] == 0.0:
        xy = xy[:2]
    if xy.size != 2 or not np.all(np.isfinite(xy)):
        raise ValueError(f"{what} must be a point (x, y) with finite coordinates, got {value!r}")
    return (float(xy[0]), float(xy[1]))


@dataclass(frozen=True)
class Segment:
    """The straight segment from ``start`` to ``end``.

    Args:
        start, end: The end points ``(x, y)`` [l], distinct.

    Example::

        Segment((0.0, 1.0), (2.0, 1.0))   # the paper's line Y = 1 across the 2 x 2 plate
    """

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self):
        object.__setattr__(self, "start", _as_xy(self.start, "Segment start"))
        object.__setattr__(self, "end", _as_xy(self.end, "Segment end"))
        if self.start == self.end:
            raise ValueError(f"Segment has zero length: start = end = {self.start}")

    @property
    def length(self) -> float:
        """Euclidean length."""
        return math.dist(self.start, self.end)


@dataclass(frozen=True)
class Polyline:
    """The polygonal line through ``vertices``; repeat the first vertex last to close it.

    As a region, the polygon through the vertices (closed automatically).

    Args:
        vertices: At least 2 points ``(x, y)`` [l], consecutive ones distinct.
    """

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self):
        vertices = tuple(
            _as_xy(v, f"Polyline vertex {i}") for i, v in enumerate(_as_sequence(self.vertices))
        )
        if len(vertices) < 2:
            raise ValueError(f"Polyline needs at least 2 vertices, got {len(vertices)}")
        for i, (a, b) in enumerate(itertools.pairwise(vertices)):
            if a == b:
                raise ValueError(f"Polyline vertices {i} and {i + 1} coincide: {a}")
        object.__setattr__(self, "vertices", vertices)

    @property
    def closed(self) -> bool:
        """Whether the last vertex repeats the first."""
        return len(self.vertices) > 2 and self.vertices[0] == self.vertices[-1]

    @property
    def length(self) -> float:
        """Sum of the segment lengths."""
        return sum(math.dist(a, b) for a, b in itertools.pairwise(self.vertices))


@dataclass(frozen=True)
class Circle:
    """The circle of centre ``centre`` and radius ``radius`` (as a region: the disc).

    Args:
        centre: ``(x, y)`` [l].
        radius: > 0 [l].
    """

    centre: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "centre", _as_xy(self.centre, "Circle centre"))
        radius = float(self.radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"Circle radius must be positive, got {self.radius!r}")
        object.__setattr__(self, "radius", radius)

    @property
    def length(self) -> float:
        """Circumference."""
        return 2 * math.pi * self.radius


CurveSpec = Segment | Polyline | Circle


def _as_sequence(value: Any) -> Sequence:
    if isinstance(value, np.ndarray):
        return list(value)
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"expected a sequence of points, got {value!r}")
    return value


# --- the result -------------------------------------------------------------------------------


class UnknownNameError(KeyError, ValueError):
    """A name that the geometry does not know (both a KeyError and a ValueError)."""

    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0])


@dataclass(eq=False)
class Geometry:
    """A distributed mesh with named regions, boundary edges, interior curves and points.

    Attributes:
        mesh: The mesh (2D, ghost mode ``shared_facet``).
        cell_tags: Cell tags, one value per region.
        facet_tags: ONE facet MeshTags for the boundary edges and the interior curves (UFL takes
            one ``subdomain_data`` per integral type); edge and curve tag values are distinct.
        regions: Region name -> cell tag value.
        edges: Boundary-edge name -> facet tag value (integrate with ``ds``).
        curves: Interior-curve name -> facet tag value (integrate with ``dS``).
        points: Point name -> coordinates, shape (3,), identical on all ranks; each is a mesh
            vertex.
        point_vertices: Point name -> (rank owning the vertex, local vertex index on that rank,
            -1 on the others).
    """

    mesh: dolfinx.mesh.Mesh
    cell_tags: dolfinx.mesh.MeshTags
    facet_tags: dolfinx.mesh.MeshTags
    regions: dict[str, int]
    edges: dict[str, int]
    curves: dict[str, int]
    points: dict[str, np.ndarray]
    point_vertices: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def comm(self) -> MPI.Comm:
        """The mesh communicator."""
        return self.mesh.comm

    def region_tag(self, name: str) -> int:
        """Cell tag value of region ``name``."""
        return self._lookup(name, "region", self.regions)

    def edge_tag(self, name: str) -> int:
        """Facet tag value of boundary edge ``name``."""
        return self._lookup(name, "edge", self.edges)

    def curve_tag(self, name: str) -> int:
        """Facet tag value of interior curve ``name``."""
        return self._lookup(name, "curve", self.curves)

    def point(self, name: str) -> np.ndarray:
        """Coordinates (shape (3,)) of point ``name``."""
        return self._lookup(name, "point", self.points)

    def vertex(self, name: str) -> tuple[int, int]:
        """(owning rank, local vertex index on this rank or -1) of point ``name``."""
        self._lookup(name, "point", self.points)
        return self.point_vertices[name]

    def _lookup(self, name: str, kind: str, table: Mapping[str, Any]):
        if name in table:
            return table[name]
        others = {
            "region": self.regions,
            "edge": self.edges,
            "curve": self.curves,
            "point": self.points,
        }
        hint = "".join(f"; '{name}' is a {k}" for k, t in others.items() if name in t)
        raise UnknownNameError(f"unknown {kind} {name!r}; known {kind}s: {sorted(table)}{hint}")

    def boundary_facets(self, names: str | Iterable[str] | None = None) -> np.ndarray:
        """Owned local indices of the facets of the named edges (all exterior facets if None).

        Collective when ``names`` is None. The indices suit ``locate_dofs_topological``.
        """
        tdim = self.mesh.topology.dim
        if names is None:
            self.mesh.topology.create_connectivity(tdim - 1, tdim)
            return dolfinx.mesh.exterior_facet_indices(self.mesh.topology)
        if isinstance(names, str):
            names = [names]
        found = [self.facet_tags.find(self.edge_tag(n)) for n in names]
        facets = np.unique(np.concatenate(found)) if found else np.empty(0, np.int32)
        num_owned = self.mesh.topology.index_map(tdim - 1).size_local
        return facets[facets < num_owned].astype(np.int32)

    def measures(
        self, metadata: dict | None = None
    ) -> tuple[ufl.Measure, ufl.Measure, ufl.Measure]:
        """(dx, ds, dS) carrying the cell and facet tags, e.g. ``dS(geo.curve_tag("fold"))``."""
        kw = {"domain": self.mesh, "metadata": metadata or {}}
        return (
            ufl.Measure("dx", subdomain_data=self.cell_tags, **kw),
            ufl.Measure("ds", subdomain_data=self.facet_tags, **kw),
            ufl.Measure("dS", subdomain_data=self.facet_tags, **kw),
        )

    def length(self, name: str) -> float:
        """Length of a boundary edge or interior curve from its facets (collective)."""
        _, ds, dS = self.measures()
        measure = ds(self.edge_tag(name)) if name in self.edges else dS(self.curve_tag(name))
        return self._integrate_one(measure)

    def area(self, name: str | None = None) -> float:
        """Area of region ``name`` (the whole mesh if None) (collective)."""
        dx = self.measures()[0]
        return self._integrate_one(dx if name is None else dx(self.region_tag(name)))

    def _integrate_one(self, measure: ufl.Measure) -> float:
        one = dolfinx.fem.Constant(self.mesh, dolfinx.default_scalar_type(1.0))
        local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure))
        return float(self.comm.allreduce(local, op=MPI.SUM))


# --- vertices ---------------------------------------------------------------------------------


def _owned_vertex_coordinates(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Coordinates (n_owned, 3) of the vertices this rank owns, in local vertex order."""
    tdim = mesh.topology.dim
    vmap = mesh.topology.index_map(0)
    c_to_v = mesh.topology.connectivity(tdim, 0)
    cells = c_to_v.array.reshape(-1, len(c_to_v.links(0))) if c_to_v.num_nodes else None
    node_of_vertex = np.zeros(vmap.size_local + vmap.num_ghosts, dtype=np.int64)
    if cells is not None:
        # The first nodes of each cell's geometry dofmap are its vertices, in topology order.
        node_of_vertex[cells] = mesh.geometry.dofmap[:, : cells.shape[1]]
    return mesh.geometry.x[node_of_vertex[: vmap.size_local]]


def _locate_vertices(mesh: dolfinx.mesh.Mesh, xs: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Collective: for each row of ``xs``, (owner rank, local index or -1); (-1, -1) if none."""
    coords = _owned_vertex_coordinates(mesh)
    best = []
    for x in xs:
        if len(coords):
            dist = np.linalg.norm(coords - x, axis=1)
            i = int(np.argmin(dist))
            best.append((float(dist[i]), i))
        else:
            best.append((math.inf, -1))
    every = mesh.comm.allgather(best)  # small: one (distance, index) pair per point and rank
    result = []
    for k in range(len(xs)):
        dists = [every[r][k][0] for r in range(mesh.comm.size)]
        owner = int(np.argmin(dists))
        if dists[owner] > tol:
            result.append((-1, -1))
        else:
            result.append((owner, every[owner][k][1] if mesh.comm.rank == owner else -1))
    return result


def locate_vertex(mesh: dolfinx.mesh.Mesh, x: npt.ArrayLike, tol: float = 1e-10) -> tuple[int, int]:
    """Find the mesh vertex at ``x`` (collective).

    Args:
        mesh: The mesh.
        x: Coordinates, 2 or 3 numbers (same on all ranks).
        tol: Largest distance accepted between ``x`` and the vertex.

    Returns:
        ``(owner, index)``: the rank that owns the vertex, and its local vertex index on that
        rank (-1 on the other ranks). ``(-1, -1)`` if no vertex lies within ``tol``.
    """
    point = np.zeros(3)
    xs = np.asarray(x, dtype=np.float64).ravel()
    point[: xs.size] = xs
    return _locate_vertices(mesh, point[None, :], tol)[0]


# --- collective error handling and gmsh sessions ----------------------------------------------


# gmsh runs on rank 0 (fvk_dolfinx.utils.on_root); a ValueError (bad input) stays one, a gmsh
# error is raised on every rank as a RuntimeError naming this stage
_GMSH_STAGE = "gmsh stage on rank 0"


@contextmanager
def _gmsh_model(comm: MPI.Comm, verbose: bool):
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


def _inspect_model(model, describe: Mapping[str, str] | None = None) -> dict[str, dict]:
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


def _make_geometry(comm: MPI.Comm, mesh, cell_tags, facet_tags, meta: dict) -> Geometry:
    """Collective: the Geometry, after checking that every named point is a mesh vertex."""
    cell_tags.name, facet_tags.name = "regions", "edges and curves"
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    names = list(meta["points"])
    xs = np.array([meta["points"][n] for n in names]).reshape(-1, 3)
    found = _locate_vertices(mesh, xs, tol=1e-10)
    lost = [n for n, (owner, _) in zip(names, found, strict=True) if owner < 0]
    if lost:  # the same verdict on every rank: `found` comes from an allgather
        raise ValueError(f"named points {lost} are not vertices of the distributed mesh")
    return Geometry(
        mesh=mesh,
        cell_tags=cell_tags,
        facet_tags=facet_tags,
        regions=meta["regions"],
        edges=meta["edges"],
        curves=meta["curves"],
        points=meta["points"],
        point_vertices=dict(zip(names, found, strict=True)),
    )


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

    Returns:
        The Geometry.

    Raises:
        ValueError: On every rank, for a missing file, a model without physical surface,
            repeated names, missing required names, or a curve/point not on the mesh.
    """
    is_path = comm.bcast(isinstance(model_or_path, (str, os.PathLike)), root=0)
    if is_path:
        with _gmsh_model(comm, verbose) as model:
            meta = on_root(comm, lambda: _read_file(model, model_or_path, require), _GMSH_STAGE)
            mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim)
    else:
        model = model_or_path if comm.rank == 0 else None
        meta = on_root(comm, lambda: _read_user_model(model, require), _GMSH_STAGE)
        mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim)
    return _make_geometry(comm, mesh, cell_tags, facet_tags, meta)


def _read_file(model, path, require: Iterable[str]) -> dict:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"gmsh file {path!r} does not exist")
    gmsh.merge(path)
    if not _is_meshed(model):
        model.mesh.generate(2)
    meta = _inspect_model(model)
    _check_required(meta, require)
    return meta


def _read_user_model(model, require: Iterable[str]) -> dict:
    if model is None or not hasattr(model, "getPhysicalGroups"):
        raise ValueError(f"expected gmsh.model or a file path on rank 0, got {model!r}")
    if not _is_meshed(model):
        model.mesh.generate(2)
    meta = _inspect_model(model)
    _check_required(meta, require)
    return meta


# --- builders ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Polygon:
    """A polygonal domain with one named edge per side (edge i from vertex i to i + 1)."""

    vertices: tuple[tuple[float, float], ...]
    edge_names: tuple[str, ...]

    def add(self, occ) -> int:
        pts = [occ.addPoint(x, y, 0) for x, y in self.vertices]
        lines = [occ.addLine(a, b) for a, b in zip(pts, pts[1:] + pts[:1], strict=True)]
        return occ.addPlaneSurface([occ.addCurveLoop(lines)])

    def edge_of(self, x: np.ndarray) -> str:
        """Name of the side nearest to the point ``x`` (a point of a boundary curve)."""
        ends = zip(self.vertices, self.vertices[1:] + self.vertices[:1], strict=True)
        dists = [_distance_to_segment(x[:2], np.array(a), np.array(b)) for a, b in ends]
        return self.edge_names[int(np.argmin(dists))]


@dataclass(frozen=True)
class _Disc:
    centre: tuple[float, float]
    radius: float
    edge_names: tuple[str, ...] = (DISC_EDGE,)

    def add(self, occ) -> int:
        return occ.addDisk(*self.centre, 0, self.radius, self.radius)

    def edge_of(self, x: np.ndarray) -> str:
        return DISC_EDGE


def _distance_to_segment(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(x - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(x - (a + t * (b - a))))


def _check_h(h: Any) -> float:
    try:
        value = float(h)
    except (TypeError, ValueError):
        raise ValueError(f"h must be a positive number, got {h!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"h must be a positive number, got {h!r}")
    return value


def _check_names(domain, points, curves, regions) -> None:
    """Names are non-empty strings, unique over edges, 'bulk', points, curves and regions."""
    seen = {name: "boundary edge" for name in domain.edge_names}
    seen[BULK] = "region (the rest of the domain)"
    for kind, table in (("point", points), ("curve", curves), ("region", regions)):
        for name in table:
            if not isinstance(name, str) or not name:
                raise ValueError(f"{kind} names must be non-empty strings, got {name!r}")
            if name in seen:
                raise ValueError(
                    f"name {name!r} is used twice (as a {seen[name]} and as a {kind}); "
                    "names must be unique"
                )
            seen[name] = kind


def _check_specs(curves: Mapping, regions: Mapping) -> None:
    for name, spec in curves.items():
        if not isinstance(spec, (Segment, Polyline, Circle)):
            raise ValueError(f"curve {name!r} must be a Segment, Polyline or Circle, got {spec!r}")
    for name, spec in regions.items():
        if isinstance(spec, Polyline):
            if len(set(spec.vertices)) < 3:
                raise ValueError(f"region {name!r} needs a Polyline of >= 3 vertices, got {spec!r}")
        elif not isinstance(spec, Circle):
            raise ValueError(f"region {name!r} must be a Circle or a closed Polyline, got {spec!r}")


def _check_refine(refine: Mapping, points: Mapping, curves: Mapping, domain) -> dict:
    known = [*points, *curves, *domain.edge_names]
    out = {}
    for name, value in refine.items():
        if name not in known:
            raise ValueError(f"refine: unknown name {name!r}; points, curves and edges: {known}")
        try:
            h_local, radius = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"refine[{name!r}] must be (h_local, radius), got {value!r}") from None
        if not (h_local > 0 and radius > 0 and math.isfinite(h_local + radius)):
            raise ValueError(f"refine[{name!r}] = {value!r}: h_local and radius must be positive")
        out[name] = (h_local, radius)
    return out


def _add_curve(occ, spec: CurveSpec) -> list[tuple[int, int]]:
    if isinstance(spec, Circle):
        return [(1, occ.addCircle(*spec.centre, 0, spec.radius))]
    vertices = [spec.start, spec.end] if isinstance(spec, Segment) else list(spec.vertices)
    closed = len(vertices) > 2 and vertices[0] == vertices[-1]
    pts = [occ.addPoint(x, y, 0) for x, y in (vertices[:-1] if closed else vertices)]
    ends = (
        list(zip(pts, pts[1:] + pts[:1], strict=True)) if closed else list(itertools.pairwise(pts))
    )
    return [(1, occ.addLine(a, b)) for a, b in ends]


def _add_region(occ, spec: CurveSpec) -> int:
    if isinstance(spec, Circle):
        return occ.addDisk(*spec.centre, 0, spec.radius, spec.radius)
    vertices = list(dict.fromkeys(spec.vertices))  # drop the repeated closing vertex
    pts = [occ.addPoint(x, y, 0) for x, y in vertices]
    lines = [occ.addLine(a, b) for a, b in zip(pts, pts[1:] + pts[:1], strict=True)]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _fragment(occ, domain_tag: int, points, curves, regions):
    """Embed everything in the domain; returns the pieces of the domain and of each named item."""
    tools, owners = [], []
    for name, spec in regions.items():
        tools.append((2, _add_region(occ, spec)))
        owners.append(("region", name))
    for name, spec in curves.items():
        for dimtag in _add_curve(occ, spec):
            tools.append(dimtag)
            owners.append(("curve", name))
    for name, xy in points.items():
        tools.append((0, occ.addPoint(*xy, 0)))
        owners.append(("point", name))
    pieces: dict[tuple[str, str], list[int]] = {key: [] for key in owners}
    if not tools:
        occ.synchronize()
        return [domain_tag], pieces
    _, out_map = occ.fragment([(2, domain_tag)], tools)
    occ.synchronize()
    for key, out in zip(owners, out_map[1:], strict=True):
        pieces[key].extend(tag for _, tag in out)
    return [tag for _, tag in out_map[0]], pieces


def _group_surfaces(domain_pieces: list[int], pieces: dict, regions: Mapping) -> dict[str, list]:
    """Region -> its surfaces; the domain pieces in no region are 'bulk'."""
    taken: dict[int, str] = {}
    for name, spec in regions.items():
        for tag in pieces[("region", name)]:
            if tag not in domain_pieces:
                raise ValueError(f"region {name!r} = {spec!r} is not inside the domain")
            if tag in taken:
                raise ValueError(f"regions {taken[tag]!r} and {name!r} overlap")
            taken[tag] = name
    bulk = [t for t in domain_pieces if t not in taken]
    out = {BULK: bulk} if bulk else {}
    out.update({name: [t for t, n in taken.items() if n == name] for name in regions})
    return out


def _group_edges(model, domain, surfaces: list[int]) -> dict[str, list[int]]:
    """Boundary curves of the whole domain, sorted into the domain's named edges."""
    boundary = model.getBoundary([(2, t) for t in surfaces], combined=True, oriented=False)
    edges: dict[str, list[int]] = {name: [] for name in domain.edge_names}
    for _, tag in boundary:
        lo, hi = model.getParametrizationBounds(1, tag)
        mid = np.asarray(model.getValue(1, tag, [0.5 * (lo[0] + hi[0])]))
        edges[domain.edge_of(mid)].append(tag)
    return edges


def _group_curves(pieces: dict, curves: Mapping, edges: Mapping) -> dict[str, list[int]]:
    """Curve -> its gmsh curves, rejecting curves along the boundary or along each other."""
    on_edge = {tag: name for name, tags in edges.items() for tag in tags}
    taken: dict[int, str] = {}
    for name, spec in curves.items():
        for tag in pieces[("curve", name)]:
            if tag in on_edge:
                raise ValueError(
                    f"curve {name!r} = {spec!r} runs along the boundary edge {on_edge[tag]!r}; "
                    "curves may end on the boundary but must lie inside the domain"
                )
            if tag in taken:
                raise ValueError(f"curves {taken[tag]!r} and {name!r} overlap")
            taken[tag] = name
    return {name: pieces[("curve", name)] for name in curves}


def _add_groups(model, dim: int, groups: Mapping[str, list[int]], first_tag: int) -> dict:
    tags = {}
    for i, (name, entities) in enumerate(groups.items()):
        tags[name] = model.addPhysicalGroup(dim, sorted(set(entities)), first_tag + i, name=name)
    return tags


def _set_sizes(model, h: float, refine: Mapping, entities: Mapping[str, tuple[int, list]]) -> None:
    """Size h everywhere; h_local within `radius` of a refined entity, then graded up to h.

    The size grows by 1/_GRADING per unit distance: a refined zone narrower than the coarse size
    h would be missed by the mesher (it samples the size field at the coarse triangles).
    """
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    if not refine:
        return
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    thresholds = []
    for name, (h_local, radius) in refine.items():
        dim, tags = entities[name]
        distance = model.mesh.field.add("Distance")
        model.mesh.field.setNumbers(distance, "PointsList" if dim == 0 else "CurvesList", tags)
        model.mesh.field.setNumber(distance, "Sampling", 200)
        threshold = model.mesh.field.add("Threshold")
        model.mesh.field.setNumber(threshold, "InField", distance)
        model.mesh.field.setNumber(threshold, "SizeMin", h_local)
        model.mesh.field.setNumber(threshold, "SizeMax", h)
        model.mesh.field.setNumber(threshold, "DistMin", radius)
        model.mesh.field.setNumber(threshold, "DistMax", radius + _GRADING * (h - h_local))
        thresholds.append(threshold)
    smallest = model.mesh.field.add("Min")
    model.mesh.field.setNumbers(smallest, "FieldsList", thresholds)
    model.mesh.field.setAsBackgroundMesh(smallest)


def _describe_inputs(points: Mapping, curves: Mapping) -> dict[str, str]:
    out = {name: f"point {name!r} at {tuple(xy)}" for name, xy in points.items()}
    out.update({name: f"curve {name!r} = {spec!r}" for name, spec in curves.items()})
    return out


def _build_model(model, domain, h, points, curves, regions, refine, order) -> dict:
    """Rank 0: check the input, build, tag and mesh the model; returns the Geometry meta data."""
    h = _check_h(h)
    points, curves, regions, refine = (dict(d or {}) for d in (points, curves, regions, refine))
    _check_names(domain, points, curves, regions)
    points = {name: _as_xy(xy, f"point {name!r}") for name, xy in points.items()}
    _check_specs(curves, regions)
    refine = _check_refine(refine, points, curves, domain)
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order!r}")

    occ = model.occ
    domain_pieces, pieces = _fragment(occ, domain.add(occ), points, curves, regions)
    surfaces = _group_surfaces(domain_pieces, pieces, regions)
    edges = _group_edges(model, domain, domain_pieces)
    curve_groups = _group_curves(pieces, curves, edges)
    point_groups = {name: pieces[("point", name)] for name in points}

    _add_groups(model, 2, surfaces, 1)
    _add_groups(model, 1, edges, 1)
    _add_groups(model, 1, curve_groups, len(edges) + 1)
    _add_groups(model, 0, point_groups, 1)

    entities = {n: (1, t) for n, t in {**edges, **curve_groups}.items()}
    entities.update({n: (0, t) for n, t in point_groups.items()})
    _set_sizes(model, h, refine, entities)
    model.mesh.generate(2)
    if order > 1:
        model.mesh.setOrder(order)
    return _inspect_model(model, _describe_inputs(points, curves))


def _build(comm: MPI.Comm, domain, h, points, curves, regions, refine, order, verbose) -> Geometry:
    with _gmsh_model(comm, verbose) as model:
        meta = on_root(
            comm, lambda: _build_model(model, domain, h, points, curves, regions, refine, order),
            _GMSH_STAGE)
        mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim=2)
    return _make_geometry(comm, mesh, cell_tags, facet_tags, meta)


_BUILDER_ARGS = """
        h: Mesh size (positive).
        points: Name -> (x, y): each becomes a mesh vertex.
        curves: Name -> Segment, Polyline or Circle, embedded in the mesh (facets on the curve);
            curves may cross each other and end on the boundary, not run along it.
        regions: Name -> Circle or Polyline (a closed polygon) inside the domain; the rest of
            the domain is region "bulk".
        refine: Name of a point, curve or edge -> (h_local, radius): size h_local within
            radius of it, growing linearly to h over a further distance 2 (h - h_local).
        order: Geometry order of the mesh, 1 or 2 (curved facets on circles).
        verbose: Let gmsh print (rank 0 only).

    Returns:
        The Geometry.

    Raises:
        ValueError: On every rank, for bad input, naming it: non-positive h, a point or curve
            outside the domain, a region outside the domain or overlapping another, a name used
            twice or unknown (in refine), a curve along the boundary or along another curve."""


def rectangle(
    comm: MPI.Comm,
    corner: Sequence[float] = (0.0, 0.0),
    size: Sequence[float] = (2.0, 2.0),
    h: float = 0.1,
    points: Mapping[str, Sequence[float]] | None = None,
    curves: Mapping[str, CurveSpec] | None = None,
    regions: Mapping[str, CurveSpec] | None = None,
    refine: Mapping[str, tuple[float, float]] | None = None,
    order: int = 1,
    *,
    verbose: bool = False,
) -> Geometry:
    """The rectangle ``corner + [0, size[0]] x [0, size[1]]``, edges bottom, right, top, left.

    The default is the paper's 2 x 2 plate with the origin at a corner.

    Args:
        comm: Communicator of the mesh.
        corner: Lower-left corner.
        size: Width and height (positive)."""
    (x0, y0), (w, hh) = _as_xy(corner, "corner"), _as_xy(size, "size")
    if comm.bcast(not (w > 0 and hh > 0), root=0):
        raise ValueError(f"rectangle size must be positive, got {tuple(size)!r}")
    vertices = ((x0, y0), (x0 + w, y0), (x0 + w, y0 + hh), (x0, y0 + hh))
    domain = _Polygon(vertices, RECTANGLE_EDGES)
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose)


def disc(
    comm: MPI.Comm,
    centre: Sequence[float] = (0.0, 0.0),
    radius: float = 1.0,
    h: float = 0.1,
    points: Mapping[str, Sequence[float]] | None = None,
    curves: Mapping[str, CurveSpec] | None = None,
    regions: Mapping[str, CurveSpec] | None = None,
    refine: Mapping[str, tuple[float, float]] | None = None,
    order: int = 1,
    *,
    verbose: bool = False,
) -> Geometry:
    """The disc of centre ``centre`` and radius ``radius``; its edge is named "boundary".

    Args:
        comm: Communicator of the mesh.
        centre: Centre.
        radius: Radius (positive)."""
    if comm.bcast(not (float(radius) > 0), root=0):
        raise ValueError(f"disc radius must be positive, got {radius!r}")
    domain = _Disc(_as_xy(centre, "centre"), float(radius))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose)


def polygon(
    comm: MPI.Comm,
    vertices: Sequence[Sequence[float]],
    h: float = 0.1,
    points: Mapping[str, Sequence[float]] | None = None,
    curves: Mapping[str, CurveSpec] | None = None,
    regions: Mapping[str, CurveSpec] | None = None,
    refine: Mapping[str, tuple[float, float]] | None = None,
    order: int = 1,
    *,
    verbose: bool = False,
) -> Geometry:
    """The simple polygon through ``vertices``; edge "edge<i>" runs from vertex i to i + 1.

    Args:
        comm: Communicator of the mesh.
        vertices: At least 3 distinct vertices, in order (either orientation)."""
    verts = tuple(_as_xy(v, f"polygon vertex {i}") for i, v in enumerate(_as_sequence(vertices)))
    if verts and verts[0] == verts[-1]:
        verts = verts[:-1]
    if comm.bcast(len(set(verts)) != len(verts) or len(verts) < 3, root=0):
        raise ValueError(f"polygon needs >= 3 distinct vertices, got {vertices!r}")
    domain = _Polygon(verts, tuple(f"edge{i}" for i in range(len(verts))))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose)


for _builder in (rectangle, disc, polygon):
    # Python >= 3.13 dedents docstrings when compiling, a plain string it does not: dedent both
    _builder.__doc__ = (inspect.cleandoc(_builder.__doc__) + "\n"
                        + textwrap.dedent(_BUILDER_ARGS).strip("\n"))


# --- the paper's plates -------------------------------------------------------------------------


def _paper_inputs(case: str) -> dict:
    corners = {
        "centre": (1.0, 1.0),
        "bottom_left": (0.0, 0.0),
        "bottom_right": (2.0, 0.0),
        "top_right": (2.0, 2.0),
        "top_left": (0.0, 2.0),
    }
    line_y1 = Segment((0.0, 1.0), (2.0, 1.0))
    line_x1 = Segment((1.0, 0.0), (1.0, 2.0))
    loop = Circle((1.0, 1.0), 0.5)
    return {
        "centre_point": {"points": corners},
        "line_y1": {"points": corners, "curves": {"line_y1": line_y1}},
        "lines_x1_y1": {"points": corners, "curves": {"line_y1": line_y1, "line_x1": line_x1}},
        "loop": {"points": corners, "curves": {"loop": loop}, "regions": {"inside": loop}},
    }[case]


def paper_plate(
    comm: MPI.Comm,
    case: str,
    h: float = 0.1,
    *,
    refine: Mapping[str, tuple[float, float]] | None = None,
    order: int = 1,
    verbose: bool = False,
) -> Geometry:
    """The paper's 2 x 2 plate (origin at a corner) for one of its defect layouts.

    Every case names the points "centre" (1, 1) and the corners "bottom_left", "bottom_right",
    "top_right", "top_left" (for pinning), and the edges bottom, right, top, left.

    Args:
        comm: Communicator of the mesh.
        case: "centre_point" (edge1 and the disclination cases), "line_y1" (edge2: curve
            "line_y1" on Y = 1), "lines_x1_y1" (edge3: curves "line_y1" and "line_x1", crossing
            at the centre) or "loop" (edge4: curve "loop", the circle of unit diameter about
            the centre, bounding region "inside").
        h: Mesh size.
        refine: As for :func:`rectangle`.
        order: Geometry order, 1 or 2.
        verbose: Let gmsh print (rank 0 only).

    Returns:
        The Geometry.
    """
    if comm.bcast(case not in PAPER_CASES, root=0):
        raise ValueError(f"unknown paper case {case!r}; cases: {list(PAPER_CASES)}")
    return rectangle(comm, h=h, refine=refine, order=order, verbose=verbose, **_paper_inputs(case))
