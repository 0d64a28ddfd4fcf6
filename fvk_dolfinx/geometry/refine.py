"""Refinement of a Geometry that keeps its tags and names, straight or curved, distributed.

:func:`refine_geometry` refines the mesh where it lies, rank by rank; no rank ever holds more
than its share. Each rank builds the straight (P1) skeleton of its owned cells (same rank, no
ghosts: :func:`fvk_dolfinx.compat.keep_partition`), bisects the marked cells with DOLFINx's
Plaza refinement without redistributing (the refinement is made conforming across ranks by
DOLFINx), and hands the refined local cells to ``create_mesh`` with the shared-facet
partitioner, which balances them again and rebuilds the ghost layer (DOLFINx 0.9's refinement
returns meshes without ghosts and transfers tags on a serial mesh only; 0.11 could refine a
ghosted straight mesh in place, but keeping the partition piles new cells onto the ranks that
hold the defects, docs/PERFORMANCE.md). Cell and facet tags follow their parent cells and
facets through the parent maps Plaza returns (a child cell: its parent's tag; a child facet:
the tag of the parent's facet it lies on; composed over the passes when cells are bisected
twice), carried as node lists into the new distribution; named points stay vertices
(refinement only adds vertices). A curved (order-2) mesh is refined through its skeleton:
every node of a child cell is placed by its parent's quadratic map, so that new boundary
vertices and the children's edge midpoints lie on the curved parent edges. A ``boundary`` map (e.g.
:func:`circle_projection`) moves the new boundary nodes onto the true boundary.
"""

from __future__ import annotations

from collections.abc import Callable

import basix.ufl
import dolfinx
import numpy as np
import ufl

from fvk_dolfinx import compat
from fvk_dolfinx.geometry.geometry import Geometry, make_geometry
from fvk_dolfinx.geometry.holes import HoledGeometry, with_holes
from fvk_dolfinx.geometry.meshing import SizeField
from fvk_dolfinx.utils import global_max

__all__ = ["circle_projection", "refine_geometry", "size_field"]


def _coordinate_mesh(order: int) -> ufl.Mesh:
    return ufl.Mesh(basix.ufl.element("Lagrange", "triangle", order, shape=(2,)))


def _local_input_index(msh) -> np.ndarray:
    """Each owned cell's row in the cell list this rank passed to ``create_mesh`` (the
    topology's original index is global: the rows of the ranks before are counted)."""
    n = msh.topology.index_map(msh.topology.dim).size_local
    offset = msh.comm.exscan(n) or 0
    return (np.asarray(msh.topology.original_cell_index[:n]) - offset).astype(np.int64)


def _skeleton(msh):
    """The straight skeleton of the owned cells, on their own rank without ghosts, and the
    local cell of ``msh`` of each skeleton cell."""
    n = msh.topology.index_map(2).size_local
    imap = compat.geometry_index_map(msh)
    vertices = compat.geometry_dofmap(msh)[:n, :3]
    cells = imap.local_to_global(np.ascontiguousarray(vertices).ravel()).reshape(-1, 3)
    x = msh.geometry.x[: imap.size_local, :2]
    skeleton = dolfinx.mesh.create_mesh(msh.comm, cells, x=x, e=_coordinate_mesh(1),
                                        partitioner=compat.keep_partition(msh.comm))
    return skeleton, _local_input_index(skeleton)


def _facet_table(geometry: Geometry, n_owned: int) -> np.ndarray:
    """(owned cells, 3): the facet tag of each owned cell's local facet j (-1: untagged);
    facet j is opposite vertex j, in the cell's own vertex order, on the skeleton as here."""
    msh = geometry.mesh
    msh.topology.create_connectivity(2, 1)
    imap = msh.topology.index_map(1)
    values = np.full(imap.size_local + imap.num_ghosts, -1, dtype=np.int32)
    values[geometry.facet_tags.indices] = geometry.facet_tags.values
    c2f = msh.topology.connectivity(2, 1).array.reshape(-1, 3)[:n_owned]
    return values[c2f]


def _cell_table(geometry: Geometry, n_owned: int) -> np.ndarray:
    tag = np.full(n_owned, -1, dtype=np.int32)
    ct = geometry.cell_tags
    if ct is not None:
        keep = ct.indices < n_owned
        tag[ct.indices[keep]] = ct.values[keep]
    return tag


def _plaza_pass(mesh, flag, facet_table):
    """One Plaza bisection of the flagged cells of a straight mesh without ghosts: (refined
    mesh, the parent cell of each refined cell in cell order, the refined cells' facet table)."""
    mesh.topology.create_entities(1)
    c2e = mesh.topology.connectivity(2, 1).array.reshape(-1, 3)
    edges = np.unique(c2e[flag].ravel()).astype(np.int32)
    fine, parent_cell, parent_facet = compat.refine_serial(mesh, edges)
    fine.topology.create_entities(1)
    k = _local_input_index(fine)  # refine's parent arrays follow its own (input) cell order
    parent = np.asarray(parent_cell)[k]
    local = np.asarray(parent_facet, dtype=np.int64).reshape(-1, 3)[k]  # (cells, 3), -1: inside
    table = np.where(local >= 0, facet_table[parent[:, None], np.maximum(local, 0)], -1)
    return fine, parent, table


def _owned_facet_tags(fine, table):
    """(indices, values) of the tagged owned facets from a per-cell facet table."""
    fine.topology.create_connectivity(2, 1)
    c2f = fine.topology.connectivity(2, 1).array.reshape(-1, 3)
    keep = (table >= 0) & (c2f < fine.topology.index_map(1).size_local)
    facets, first = np.unique(c2f[keep], return_index=True)
    return facets.astype(np.int32), table[keep][first].astype(np.int32)


def _curved_nodes(fine, parent, parent_nodes) -> tuple[np.ndarray, np.ndarray]:
    """Order-2 cells (local node numbers: geometry vertices, then n_vertices + edge index) and
    node coordinates of the refined mesh.

    Each child node (vertex or edge midpoint of the straight child) is placed by the quadratic
    map of its parent cell, evaluated at the node's reference coordinates in the straight parent.
    """
    element = basix.create_element(basix.ElementFamily.P, basix.CellType.triangle, 2,
                                   basix.LagrangeVariant.equispaced)
    c2e = fine.topology.connectivity(2, 1)
    n_cells = fine.topology.index_map(2).size_local
    n_vertices = len(fine.geometry.x)
    dofmap = compat.geometry_dofmap(fine)
    xc = fine.geometry.x[dofmap][:, :, :2]  # (cells, 3, 2) straight children
    mid = 0.5 * (xc[:, [1, 0, 0]] + xc[:, [2, 2, 1]])  # midpoints of edges (1,2), (0,2), (0,1)
    straight = np.concatenate([xc, mid], axis=1)  # (cells, 6, 2)
    p = parent_nodes[parent]  # (cells, 6, 2): the curved parents' nodes
    x0, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]  # straight parents
    J = np.stack([e1, e2], axis=2)  # (cells, 2, 2)
    X = np.linalg.solve(J[:, None], (straight - x0[:, None])[..., None])[..., 0]
    phi = element.tabulate(0, X.reshape(-1, 2))[0, :, :, 0].reshape(n_cells, 6, 6)
    curved = np.einsum("cqk,ckd->cqd", phi, p)
    edges = c2e.array.reshape(n_cells, 3)
    cells = np.concatenate([dofmap, n_vertices + edges], axis=1).astype(np.int64)
    emap = fine.topology.index_map(1)
    x = np.zeros((n_vertices + emap.size_local + emap.num_ghosts, 2))
    x[cells.ravel()] = curved.reshape(-1, 2)
    return cells, x


def _facet_nodes(fine, facets, order) -> np.ndarray:
    """Local node numbers of facets: their vertices, and (order 2) their midpoint node."""
    nodes = compat.entities_to_geometry(fine, 1, facets)
    if order == 2:
        nodes = np.column_stack([nodes, len(fine.geometry.x) + np.asarray(facets)])
    return nodes.astype(np.int64)


def _project_boundary(fine, x, order, boundary) -> None:
    """Move the refined mesh's boundary nodes (vertices, and midpoints if curved) by
    ``boundary`` (x (n, 2) -> points on the true boundary), in place."""
    fine.topology.create_connectivity(1, 2)
    exterior = dolfinx.mesh.exterior_facet_indices(fine.topology)
    nodes = np.unique(_facet_nodes(fine, exterior, order).ravel())
    x[nodes] = np.asarray(boundary(x[nodes]), dtype=float).reshape(-1, 2)


def circle_projection(centre=(0.0, 0.0), radius: float = 1.0) -> Callable:
    """The ``boundary`` map of :func:`refine_geometry` for a disc: radial projection."""
    c = np.asarray(centre, dtype=float)[:2]

    def project(x):
        d = x - c
        return c + radius * d / np.linalg.norm(d, axis=1)[:, None]

    return project


def _global_nodes(fine, order):
    """(local node -> global node number, the owned nodes' local numbers): the nodes of the
    refined local mesh numbered rank by rank (owned vertices, then, order 2, owned edge
    midpoints), the numbering ``create_mesh`` expects of distributed coordinates; a shared
    node gets its owner's number."""
    comm = fine.comm
    maps = [compat.geometry_index_map(fine)] + ([fine.topology.index_map(1)] if order == 2
                                                else [])
    sizes = [m.size_local for m in maps]
    base = comm.exscan(sum(sizes)) or 0
    table = np.array(comm.allgather([base] + [m.local_range[0] for m in maps]
                                    + sizes), dtype=np.int64)  # per rank
    out, owned, start = [], [], 0
    for i, m in enumerate(maps):
        n = m.size_local + m.num_ghosts
        owner = np.concatenate([np.full(m.size_local, comm.rank), m.owners]).astype(np.int64)
        g = m.local_to_global(np.arange(n, dtype=np.int32))
        shift = table[owner, 0] + table[owner, 1 + len(maps):1 + len(maps) + i].sum(axis=1)
        out.append(shift + g - table[owner, 1 + i])
        owned.append(start + np.arange(m.size_local))
        start += n
    return np.concatenate(out), np.concatenate(owned)


def _refine_local(geometry: Geometry, depth: np.ndarray, order: int, boundary):
    """This rank's refined cells (each owned cell bisected ``depth`` times: its children
    ``depth - 1`` times more): (cells and tagged facets as global node numbers, owned node
    coordinates in that numbering, cell tag per cell, facet values). Collective."""
    msh = geometry.mesh
    n_owned = msh.topology.index_map(2).size_local
    fine, src = _skeleton(msh)  # src: the cell of msh of each skeleton cell
    table = _facet_table(geometry, n_owned)[src]
    depth = depth[src]
    for _ in range(int(global_max(msh.comm, float(depth.max(initial=0))))):  # same on all ranks
        fine, parent, table = _plaza_pass(fine, depth > 0, table)
        src, depth = src[parent], np.maximum(depth[parent] - 1, 0)
    cell_values = _cell_table(geometry, n_owned)[src]
    facets, facet_values = _owned_facet_tags(fine, table)
    if order == 1:
        cells, x = compat.geometry_dofmap(fine).astype(np.int64), fine.geometry.x[:, :2].copy()
    else:
        parent_nodes = msh.geometry.x[compat.geometry_dofmap(msh)[:n_owned]][:, :, :2]
        cells, x = _curved_nodes(fine, src, parent_nodes)
    if boundary is not None:
        _project_boundary(fine, x, order, boundary)
    fine.topology.create_connectivity(1, 2)
    numbers, owned = _global_nodes(fine, order)
    return (numbers[cells], x[owned], cell_values, numbers[_facet_nodes(fine, facets, order)],
            facet_values)


def _distribute(comm, order, local):
    """Every rank: the refined mesh balanced again (shared-facet ghosts) with its tags."""
    cells, x, cell_values, fnodes, fvalues = local
    # Keywords: 0.11 swapped the positions of x and e.
    mesh = dolfinx.mesh.create_mesh(comm, cells, x=x, e=_coordinate_mesh(order),
                                    partitioner=compat.shared_facet_partitioner())
    tagged = cell_values >= 0
    tags = []
    for dim, entities, values in ((2, cells[tagged], cell_values[tagged]), (1, fnodes, fvalues)):
        local, local_values = dolfinx.io.distribute_entity_data(
            mesh, dim, np.ascontiguousarray(entities), np.ascontiguousarray(values))
        mesh.topology.create_connectivity(dim, 0)
        mesh.topology.create_connectivity(dim, 2)
        tags.append(dolfinx.mesh.meshtags_from_entities(
            mesh, dim, dolfinx.graph.adjacencylist(local), local_values.astype(np.int32)))
    return mesh, tags[0], tags[1]


def refine_geometry(geometry: Geometry, marked: np.ndarray | None = None,
                    boundary: Callable | None = None,
                    twice: np.ndarray | None = None) -> Geometry:
    """The Geometry with the marked cells bisected (all cells if None), tags and names kept.

    Args:
        geometry: a :class:`fvk_dolfinx.geometry.Geometry`, order 1 or 2.
        marked: local indices of owned cells to refine (e.g. from :func:`dorfler_mark`); the
            Plaza algorithm refines their edges and closes the refinement conformingly.
        boundary: optional map ``x (n, 2) -> (n, 2)`` onto the true boundary (e.g.
            :func:`circle_projection`): the boundary nodes of the refined mesh are moved by it,
            so that refinement also refines the boundary's geometry (without it, new boundary
            nodes stay on the coarse mesh's boundary: the geometric error stays that of the
            first mesh).
        twice: optional local indices of owned cells refined twice (their children bisected
            again before the mesh is rebuilt: h / 4 there in one call; e.g. the cells that
            carry most of the indicator, :func:`fvk_dolfinx.analysis.adaptivity.adapt`'s
            ``deep``).

    Returns:
        A new Geometry (distributed again, ghosted by shared facets) with the same regions,
        edges, curves and points (still vertices), and the same holes (a HoledGeometry).
        Collective; the mesh stays distributed throughout (no rank gathers it).
    """
    msh = geometry.mesh
    order = compat.coordinate_degree(msh)
    if order not in (1, 2):
        raise ValueError(f"refine_geometry: geometric order {order} is not supported (1 or 2)")
    n_owned = msh.topology.index_map(msh.topology.dim).size_local
    marked = np.arange(n_owned, dtype=np.int32) if marked is None else np.asarray(marked)
    twice = np.zeros(0, dtype=np.int32) if twice is None else np.asarray(twice)
    for cells in (marked, twice):
        if len(cells) and (cells.min() < 0 or cells.max() >= n_owned):
            raise ValueError(f"marked cells must be owned local cells in [0, {n_owned})")
    depth = np.zeros(n_owned, dtype=np.int32)
    depth[marked] = 1
    depth[twice] = 2
    mesh, cell_tags, facet_tags = _distribute(
        msh.comm, order, _refine_local(geometry, depth, order, boundary))
    meta = {"regions": dict(geometry.regions), "edges": dict(geometry.edges),
            "curves": dict(geometry.curves), "points": dict(geometry.points)}
    refined = make_geometry(msh.comm, mesh, cell_tags, facet_tags, meta)
    if isinstance(geometry, HoledGeometry):  # --- holes hook: the same tags, the same holes
        return with_holes(refined, geometry.holes)
    return refined


# --- a size field for remeshing (fvk_dolfinx.analysis.adaptivity, strategy "remesh") ----------


def _vertex_sizes(vertices: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """(cells, 3) sizes at the cells' vertices (global numbers ``vertices``): the geometric mean
    of the sizes of the cells around each vertex."""
    ids, inverse = np.unique(vertices.ravel(), return_inverse=True)
    logs = np.bincount(inverse, np.repeat(np.log(sizes), 3), len(ids))
    counts = np.bincount(inverse, minlength=len(ids))
    return np.exp(logs / counts)[inverse].reshape(-1, 3)


def _padded(vertices: np.ndarray, x: np.ndarray, values: np.ndarray):
    """The triangles with one more across each boundary edge (the cell reflected through the
    edge's midpoint, its values carried along): the size field then also covers the true
    boundary outside the straight cells' chords (a curved boundary's sagitta)."""
    edges = np.concatenate([vertices[:, [1, 2]], vertices[:, [2, 0]], vertices[:, [0, 1]]])
    keys = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    boundary = np.flatnonzero(counts[inverse.ravel()] == 1)
    # row j * n + c of `edges` is edge j of cell c, the one opposite its vertex j
    cell, opposite = boundary % len(vertices), boundary // len(vertices)
    a, b = (opposite + 1) % 3, (opposite + 2) % 3
    xa, xb, xc = x[cell, a], x[cell, b], x[cell, opposite]
    va, vb, vc = values[cell, a], values[cell, b], values[cell, opposite]
    extra_x = np.stack([xa, xb, xa + xb - xc], axis=1)
    extra_v = np.stack([va, vb, vc], axis=1)
    return np.concatenate([x, extra_x]), np.concatenate([values, extra_v])


def size_field(geometry: Geometry, ratios: np.ndarray) -> SizeField:
    """A size field to remesh ``geometry``'s domain with (a builder's ``mesh_size``): in each
    owned cell K the new size is ``ratios[K]`` times K's mean edge length, at each vertex the
    geometric mean over its cells, linear in between (straight cells, padded by one reflected
    cell across each boundary edge so that a curved boundary is covered).

    Collective: every rank's cells are gathered to rank 0, where gmsh runs (the old mesh's
    vertices and one size per cell; rank 0's SizeField holds them, the others' are empty).
    """
    msh = geometry.mesh
    n = msh.topology.index_map(2).size_local
    ratios = np.asarray(ratios, dtype=float)
    if ratios.shape != (n,):
        raise ValueError(f"size_field: one ratio per owned cell needed ({n}), got {ratios.shape}")
    if not (np.isfinite(ratios).all() and (ratios > 0).all()):
        raise ValueError("size_field: the ratios must be finite and positive")
    imap = compat.geometry_index_map(msh)
    nodes = compat.geometry_dofmap(msh)[:n, :3]
    vertices = imap.local_to_global(np.ascontiguousarray(nodes).ravel()).reshape(-1, 3)
    x = msh.geometry.x[nodes][:, :, :2]
    edges = np.linalg.norm(x - np.roll(x, 1, axis=1), axis=2).mean(axis=1)
    parts = msh.comm.gather((vertices, x, ratios * edges), root=0)
    if msh.comm.rank != 0:
        return SizeField(np.zeros((0, 3, 2)), np.zeros((0, 3)))
    vertices, x, sizes = (np.concatenate(p) for p in zip(*parts, strict=True))
    return SizeField(*_padded(vertices, x, _vertex_sizes(vertices, sizes)))
