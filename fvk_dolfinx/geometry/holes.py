"""Plates with holes: meshed holes, tagged and named (docs/derivations/holes.md).

A hole is meshed as a region of its own, so that the mesh stays simply connected: the Airy
function lives on the hole's cells too, where the plate makes it affine
(:mod:`fvk_dolfinx.holes`), and nothing else does. This module declares such holes and checks
meshes for holes that have none:

* :func:`hole_specs` and :data:`HOLE_CELLS`: the ``holes=`` of the builders
  (:func:`~fvk_dolfinx.geometry.annulus`, ``disc``, ``polygon``, ``rectangle``) become curves
  and regions of the gmsh model, then :func:`declare_holes` makes them holes;
* ``holes=`` of :func:`~fvk_dolfinx.geometry.from_gmsh`: physical surfaces of a user's mesh
  declared holes, through :func:`declare_holes`;
* :func:`check_simply_connected`: a mesh with a hole without cells is refused
  (:class:`UnmeshedHoleError`).

The result is a :class:`HoledGeometry`: a :class:`~fvk_dolfinx.geometry.Geometry` whose
``regions`` are the sheet's only, whose ``edges`` also hold one edge per hole (its interior
facets between the sheet and the hole, named "hole", "hole_1", ... or by the user), and whose
``holes`` map each hole's name to its cell tag and edge tag.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from mpi4py import MPI

import dolfinx
import numpy as np

from fvk_dolfinx.geometry.curves import Circle, Polyline
from fvk_dolfinx.geometry.geometry import Geometry
from fvk_dolfinx.utils import facet_segments, global_sum

__all__ = [
    "DEFAULT_HOLE_NAME",
    "HOLE_CELLS",
    "Hole",
    "HoledGeometry",
    "UnmeshedHoleError",
    "boundary_loops",
    "cell_tag_values",
    "check_simply_connected",
    "declare_holes",
    "hole_specs",
    "with_holes",
]

DEFAULT_HOLE_NAME = "hole"
# The name of a hole's cells while gmsh builds it (the hole's own name is its edge's): a space
# and brackets, which no case file or builder name is expected to use.
HOLE_CELLS = "{} (hole cells)"


class UnmeshedHoleError(ValueError):
    """The mesh has a hole without cells: Phi = d_n Phi = 0 would hold on its edge too."""


@dataclass(frozen=True)
class Hole:
    """A meshed hole: the cell tag of its cells and the facet tag of its edge."""

    cell_tag: int
    edge_tag: int


def _integrate_one(geometry, measure) -> float:
    one = dolfinx.fem.Constant(geometry.mesh, dolfinx.default_scalar_type(1.0))
    return float(global_sum(geometry.comm,
                            dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure))))


@dataclass(eq=False)
class HoledGeometry(Geometry):
    """A Geometry with meshed holes (see the module docstring).

    Attributes (besides those of Geometry):
        holes: Hole name -> :class:`Hole`. The name is also the hole's edge in ``edges``
            (interior facets of the mesh, between the sheet and the hole; integrate with dS).
    """

    holes: dict[str, Hole] = field(default_factory=dict)

    @property
    def hole_cell_tags(self) -> tuple[int, ...]:
        return tuple(h.cell_tag for h in self.holes.values())

    def length(self, name: str) -> float:
        """Length of an edge, a hole's edge or a curve from its facets (collective)."""
        if name in self.holes:
            return _integrate_one(self, self.measures()[2](self.holes[name].edge_tag))
        return super().length(name)

    def sheet_area(self) -> float:
        """Area of the sheet: the mesh without its holes (collective)."""
        return _integrate_one(self, self.measures()[0](tuple(self.regions.values())))


# --- hole specifications (the builders' holes=) ---------------------------------------------


def hole_specs(holes: Any) -> dict[str, Any]:
    """Holes as name -> Circle or closed Polyline.

    ``holes`` is one spec, a sequence of specs (named "hole", "hole_1", "hole_2", ...) or a
    mapping name -> spec. Raises ValueError for anything else.
    """
    if holes is None:
        return {}
    if isinstance(holes, Circle | Polyline):
        holes = [holes]
    if isinstance(holes, Mapping):
        out = dict(holes)
    elif isinstance(holes, Sequence) and not isinstance(holes, str):
        out = {(DEFAULT_HOLE_NAME if i == 0 else f"{DEFAULT_HOLE_NAME}_{i}"): s
               for i, s in enumerate(holes)}
    else:
        raise ValueError(f"holes must be a Circle, a closed Polyline, a list of them or a "
                         f"mapping name -> one of them, got {holes!r}")
    for name, spec in out.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"hole names must be non-empty strings, got {name!r}")
        if isinstance(spec, Polyline):
            if len(set(spec.vertices)) < 3:
                raise ValueError(f"hole {name!r} needs a Polyline of >= 3 vertices, got {spec!r}")
            if not spec.closed:  # a hole is bounded by its polygon: close it
                out[name] = Polyline(spec.vertices + spec.vertices[:1])
        elif not isinstance(spec, Circle):
            raise ValueError(f"hole {name!r} must be a Circle or a closed Polyline, got {spec!r}")
    return out


# --- declaring holes on a tagged mesh ---------------------------------------------------------


def cell_tag_values(geometry) -> np.ndarray:
    """The region tag of every local cell (owned and ghost), from the owners (-1: none)."""
    msh = geometry.mesh
    tdim = msh.topology.dim
    DG0 = dolfinx.fem.functionspace(msh, ("DG", 0))
    f = dolfinx.fem.Function(DG0)
    f.x.array[:] = -1.0
    ct = geometry.cell_tags
    f.x.array[DG0.dofmap.list[ct.indices, 0]] = ct.values
    f.x.scatter_forward()  # ghost cells take their owner's tag
    n = msh.topology.index_map(tdim).size_local + msh.topology.index_map(tdim).num_ghosts
    return np.rint(f.x.array[DG0.dofmap.list[np.arange(n), 0]]).astype(np.int64)


def _interface_facets(geometry, hole_tags: Mapping[str, int]) -> dict[str, np.ndarray]:
    """For each hole, the local facets with one hole cell and one sheet cell (both local)."""
    msh = geometry.mesh
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    f2c = msh.topology.connectivity(tdim - 1, tdim)
    tags = cell_tag_values(geometry)
    holes = set(hole_tags.values())
    offsets = f2c.offsets
    two = np.flatnonzero(np.diff(offsets) == 2)
    cells = f2c.array[offsets[two][:, None] + np.arange(2)]
    t = tags[cells]
    out = {}
    for name, tag in hole_tags.items():
        one_hole = (t == tag).sum(axis=1) == 1
        other = np.where(t[:, 0] == tag, t[:, 1], t[:, 0])
        touching = one_hole & np.isin(other, list(holes - {tag}))
        if msh.comm.allreduce(int(touching.sum()), op=MPI.SUM):
            raise ValueError(f"hole {name!r} touches another hole: merge them into one region")
        out[name] = two[one_hole & ~np.isin(other, list(holes))].astype(np.int32)
    return out


def _owned_count(msh, facets: np.ndarray) -> int:
    n_owned = msh.topology.index_map(msh.topology.dim - 1).size_local
    return msh.comm.allreduce(int(np.count_nonzero(facets < n_owned)), op=MPI.SUM)


def _edge_curve(geometry, name: str, facets: np.ndarray, curves: Mapping[str, int]) -> str | None:
    """The interior curve whose facets are exactly the hole's edge facets, if any."""
    ft = geometry.facet_tags
    msh = geometry.mesh
    n_edge = _owned_count(msh, facets)
    tag_of = dict(zip(ft.indices.tolist(), ft.values.tolist(), strict=True))
    for curve, tag in curves.items():
        on_edge = np.array([tag_of.get(int(f), -1) == tag for f in facets], dtype=bool)
        same = _owned_count(msh, facets[on_edge])
        total = _owned_count(msh, ft.indices[ft.values == tag].astype(np.int32))
        if same == n_edge == total:
            return curve
        if same:
            raise ValueError(f"curve {curve!r} runs partly along the edge of hole {name!r}: a "
                             "facet carries one tag only; name the hole's whole edge or none")
    return None


def declare_holes(geometry, holes: Mapping[str, str | None] | Iterable[str]) -> HoledGeometry:
    """Declare regions of a tagged geometry holes (collective).

    Args:
        geometry: A Geometry whose holes are meshed regions (e.g. from ``from_gmsh``).
        holes: Region names, or region name -> the hole's name (None: the region's). A hole's
            edge is the interior curve along its whole boundary if the mesh names one (then
            the hole takes that curve's name), else new facet tags named by the hole.

    Returns:
        The :class:`HoledGeometry`; its ``regions`` no longer hold the holes.

    Raises:
        ValueError: On every rank, for an unknown region, a hole touching another, a hole
            that is the whole mesh, or a curve that runs along part of a hole's edge.
    """
    names = dict(holes) if isinstance(holes, Mapping) else {r: None for r in holes}
    unknown = [r for r in names if r not in geometry.regions]
    if unknown:
        raise ValueError(f"holes {unknown} are not regions of the mesh; its regions (physical "
                         f"surfaces) are: {sorted(geometry.regions)}")
    sheet = {k: v for k, v in geometry.regions.items() if k not in names}
    if not sheet:
        raise ValueError("every region of the mesh is declared a hole: the sheet has no cells")
    interface = _interface_facets(geometry, {r: geometry.regions[r] for r in names})
    curves, edges = dict(geometry.curves), dict(geometry.edges)
    ft = geometry.facet_tags
    taken = [*geometry.edges.values(), *geometry.curves.values(), *ft.values.tolist(), 0]
    next_tag = max(geometry.comm.allgather(max(taken))) + 1
    new_indices, new_values, out = [], [], {}
    for region, name in names.items():
        facets = interface[region]
        if _owned_count(geometry.mesh, facets) == 0:
            raise ValueError(f"region {region!r} has no edge with the sheet: it is not a hole "
                             "in the plate")
        curve = _edge_curve(geometry, region, facets, curves)
        if curve is not None:
            name, edge_tag = (name or curve), curves.pop(curve)
        else:
            name, edge_tag = (name or region), next_tag
            next_tag += 1
            new_indices.append(facets)
            new_values.append(np.full(len(facets), edge_tag, dtype=np.int32))
        if name in edges or name in curves or name in sheet or name in geometry.points:
            raise ValueError(f"hole name {name!r} is used already (edges, curves, regions and "
                             "points share one namespace)")
        edges[name] = edge_tag
        out[name] = Hole(cell_tag=int(geometry.regions[region]), edge_tag=int(edge_tag))
    facet_tags = _with_facets(geometry, new_indices, new_values)
    base = {f.name: getattr(geometry, f.name) for f in fields(Geometry)}
    base.update(regions=sheet, edges=edges, curves=curves, facet_tags=facet_tags)
    return HoledGeometry(**base, holes=out)


def with_holes(geometry, holes: Mapping[str, Hole]) -> HoledGeometry:
    """A Geometry whose tags are a HoledGeometry's (e.g. refined from it), with its holes."""
    base = {f.name: getattr(geometry, f.name) for f in fields(Geometry)}
    return HoledGeometry(**base, holes=dict(holes))


def _with_facets(geometry, indices: list[np.ndarray], values: list[np.ndarray]):
    """The geometry's facet tags with more (index, value) pairs."""
    if not indices:
        return geometry.facet_tags
    ft = geometry.facet_tags
    idx = np.concatenate([ft.indices.astype(np.int32), *indices])
    val = np.concatenate([ft.values.astype(np.int32), *values])
    order = np.argsort(idx, kind="stable")
    msh = geometry.mesh
    tags = dolfinx.mesh.meshtags(msh, msh.topology.dim - 1, idx[order], val[order])
    tags.name = ft.name
    return tags


# --- holes without cells ----------------------------------------------------------------------


def boundary_loops(mesh) -> tuple[int, int, list[np.ndarray]]:
    """(loops of the boundary, holes without cells, one vertex (x, y) per loop); collective.

    Euler's formula for a triangulated plane domain: ``V - E + F = C - H`` with C components
    and H holes, and the boundary has ``L = C + H`` loops; so ``H = (L - (V - E + F)) / 2``.
    The loops are the components of the boundary's vertex graph (global vertex numbers).
    """
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, 0)
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    n_owned = mesh.topology.index_map(tdim - 1).size_local
    facets = facets[facets < n_owned]
    f2v = mesh.topology.connectivity(tdim - 1, 0)
    local = np.array([f2v.links(f) for f in facets], dtype=np.int32).reshape(-1, 2)
    glob = mesh.topology.index_map(0).local_to_global(local.ravel()).reshape(-1, 2)
    x = facet_segments(mesh, facets)
    pairs = np.concatenate(mesh.comm.allgather(glob)).reshape(-1, 2)
    coords = np.concatenate(mesh.comm.allgather(x)).reshape(-1, 2, 2)
    root: dict[int, int] = {}

    def find(v):
        while root.setdefault(v, v) != v:
            root[v] = root[root[v]]
            v = root[v]
        return v

    for a, b in pairs.tolist():
        root[find(a)] = find(b)
    firsts: dict[int, np.ndarray] = {}
    for (a, _), xy in zip(pairs.tolist(), coords[:, 0], strict=True):
        firsts.setdefault(find(a), xy)
    loops = len(firsts)
    euler = sum(mesh.topology.index_map(d).size_global * (-1) ** d for d in range(tdim + 1))
    return loops, (loops - euler) // 2, list(firsts.values())


def check_simply_connected(mesh) -> None:
    """Refuse a mesh with a hole that has no cells (collective); see :class:`UnmeshedHoleError`.

    On such a mesh every boundary loop gets Phi = d_n Phi = 0: traction-free only on a simply
    connected plate. On an inner loop it forces the three constants of the hole's affine Phi
    to zero, which puts a disclination and a dislocation into the hole (issue 25).
    """
    loops, unmeshed, firsts = boundary_loops(mesh)
    if unmeshed <= 0:
        return
    where = ", ".join(f"({p[0]:.4g}, {p[1]:.4g})" for p in firsts)
    raise UnmeshedHoleError(
        f"the mesh has {unmeshed} hole(s) without cells: its boundary has {loops} closed loops "
        f"(through {where}). Phi = d_n Phi = 0 would be imposed on every loop, which is "
        "traction-free only on a simply connected plate: on an inner loop it puts a "
        "disclination and a dislocation into the hole (docs/theory.md, 'Inner edges'). Mesh "
        "each hole as a region of its own and declare it a hole: in gmsh, fill the hole with "
        "a surface and name it, Physical Surface(\"cavity\") = {...}, then "
        "from_gmsh(comm, path, holes=[\"cavity\"]) (case files: [geometry] holes = "
        "[\"cavity\"] with builder = \"msh\"); the builders take holes=[Circle(...), "
        "Polyline(...)], and annulus() builds a ring.")
