"""A plate's mesh with named subdomains: where the defects and the boundary conditions live.

A defect sits on a tagged entity of the mesh: a disclination or an edge dislocation on a named
point (a mesh vertex), a dislocation line or loop (a fold line) on a named curve (mesh facets lie
exactly on it), growth on a named region (cells), boundary conditions on a named boundary edge.
:class:`Geometry` holds the mesh and these names; the builders of
:mod:`fvk_dolfinx.geometry.meshing` and :mod:`fvk_dolfinx.geometry.gmsh_model` make one,
:func:`fvk_dolfinx.geometry.refine_geometry` refines one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from mpi4py import MPI

import dolfinx
import numpy as np
import numpy.typing as npt
import ufl

from fvk_dolfinx import compat
from fvk_dolfinx.utils import (
    boundary_segments,
    global_min,
    global_sum,
    point_segment_distances,
)

__all__ = [
    "Geometry",
    "UnknownNameError",
    "boundary_distance",
    "locate_vertex",
    "make_geometry",
    "owned_vertex_coordinates",
]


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
        return float(global_sum(self.comm, local))


# --- vertices and the boundary ---------------------------------------------------------------


def owned_vertex_coordinates(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Coordinates (n_owned, 3) of the vertices this rank owns, in local vertex order."""
    tdim = mesh.topology.dim
    vmap = mesh.topology.index_map(0)
    c_to_v = mesh.topology.connectivity(tdim, 0)
    cells = c_to_v.array.reshape(-1, len(c_to_v.links(0))) if c_to_v.num_nodes else None
    node_of_vertex = np.zeros(vmap.size_local + vmap.num_ghosts, dtype=np.int64)
    if cells is not None:
        # The first nodes of each cell's geometry dofmap are its vertices, in topology order.
        node_of_vertex[cells] = compat.geometry_dofmap(mesh)[:, : cells.shape[1]]
    return mesh.geometry.x[node_of_vertex[: vmap.size_local]]


def _locate_vertices(mesh: dolfinx.mesh.Mesh, xs: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Collective: for each row of ``xs``, (owner rank, local index or -1); (-1, -1) if none."""
    coords = owned_vertex_coordinates(mesh)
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



def boundary_distance(mesh: dolfinx.mesh.Mesh, xy: npt.ArrayLike) -> float:
    """Distance from the point ``xy`` to the mesh's boundary facets, as straight segments
    between their end vertices (collective; a rank without boundary facets takes part)."""
    segments, _ = boundary_segments(mesh, gather=False)
    local = np.min(point_segment_distances(np.asarray(xy, dtype=float)[None, :2], segments),
                   initial=math.inf)
    return float(global_min(mesh.comm, local))


def make_geometry(comm: MPI.Comm, mesh: dolfinx.mesh.Mesh, cell_tags: dolfinx.mesh.MeshTags,
                  facet_tags: dolfinx.mesh.MeshTags, meta: Mapping[str, dict]) -> Geometry:
    """The Geometry of a distributed mesh and its tags (collective).

    Args:
        comm: The mesh communicator.
        mesh, cell_tags, facet_tags: The mesh and its tags (one facet MeshTags for edges and
            curves).
        meta: ``{"regions", "edges", "curves": name -> tag value, "points": name -> (3,)
            coordinates}``, the same on every rank.

    Raises:
        ValueError: On every rank, if a named point is not a vertex of the mesh.
    """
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
        regions=dict(meta["regions"]),
        edges=dict(meta["edges"]),
        curves=dict(meta["curves"]),
        points=dict(meta["points"]),
        point_vertices=dict(zip(names, found, strict=True)),
    )
