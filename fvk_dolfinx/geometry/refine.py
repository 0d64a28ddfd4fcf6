"""Refinement of a Geometry that keeps its tags and names, straight or curved.

:func:`refine_geometry` gathers the mesh on rank 0, bisects the marked cells with DOLFINx's
(serial) Plaza refinement, and distributes the refined mesh again (ghosted by shared facets, as
every Geometry). Cell and facet tags follow their parent cells and facets (DOLFINx 0.9 transfers
tags on a serial mesh only, hence the gather), named points stay vertices (refinement only adds
vertices). A curved (order-2) mesh is refined through its straight skeleton: every node of a
child cell is placed by its parent's quadratic map, so that new boundary vertices and the
children's edge midpoints lie on the curved parent edges. A ``boundary`` map (e.g.
:func:`circle_projection`) moves the new boundary nodes onto the true boundary.
"""

from __future__ import annotations

from collections.abc import Callable

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import ufl

from fvk_dolfinx import compat
from fvk_dolfinx.geometry.geometry import Geometry, make_geometry
from fvk_dolfinx.geometry.holes import HoledGeometry, with_holes

__all__ = ["circle_projection", "refine_geometry"]


def _coordinate_mesh(order: int) -> ufl.Mesh:
    return ufl.Mesh(basix.ufl.element("Lagrange", "triangle", order, shape=(2,)))


def _gather(geometry: Geometry, marked: np.ndarray):
    """Rank 0: the global cells (vertex ids, node coordinates, tag, marker) and tagged facets."""
    msh = geometry.mesh
    tdim = msh.topology.dim
    n_owned = msh.topology.index_map(tdim).size_local
    gids = msh.geometry.input_global_indices
    nodes = compat.geometry_dofmap(msh)[:n_owned]
    tag = np.full(n_owned, -1, dtype=np.int32)
    ct = geometry.cell_tags
    if ct is not None:
        keep = ct.indices < n_owned
        tag[ct.indices[keep]] = ct.values[keep]
    flag = np.zeros(n_owned, dtype=bool)
    flag[marked] = True
    ft = geometry.facet_tags
    n_owned_f = msh.topology.index_map(tdim - 1).size_local
    keep = ft.indices < n_owned_f
    fnodes = compat.entities_to_geometry(msh, 1, ft.indices[keep])[:, :2]
    local = (gids[nodes[:, :3]], msh.geometry.x[nodes][:, :, :2], tag, flag,
             np.sort(gids[fnodes], axis=1), ft.values[keep])
    parts = msh.comm.gather(local, root=0)
    if msh.comm.rank != 0:
        return None
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(6))


def _serial_mesh(vertex_ids, coords):
    """The straight (P1) skeleton on COMM_SELF, and the input cell of each of its cells."""
    ids, cells = np.unique(vertex_ids, return_inverse=True)
    cells = cells.reshape(-1, 3).astype(np.int64)
    x = np.zeros((len(ids), 2))
    x[cells.ravel()] = coords[:, :3].reshape(-1, 2)
    skeleton = dolfinx.mesh.create_mesh(MPI.COMM_SELF, cells, x=x, e=_coordinate_mesh(1))
    return skeleton, ids


def _serial_tags(skeleton, ids, cell_tag, facet_keys, facet_values):
    """Cell and facet MeshTags of the serial skeleton from the gathered data."""
    tdim = 2
    input_cell = skeleton.topology.original_cell_index
    n = len(input_cell)
    have = cell_tag[input_cell] >= 0
    ct = dolfinx.mesh.meshtags(skeleton, tdim, np.arange(n, dtype=np.int32)[have],
                               cell_tag[input_cell][have])
    skeleton.topology.create_entities(tdim - 1)
    skeleton.topology.create_connectivity(tdim - 1, tdim)
    nf = skeleton.topology.index_map(tdim - 1).size_local
    fnodes = compat.entities_to_geometry(skeleton, 1, np.arange(nf, dtype=np.int32))
    # skeleton node -> its input node i -> the gathered (global) vertex id ids[i]
    keys = np.sort(ids[skeleton.geometry.input_global_indices[fnodes]], axis=1)
    base = int(ids.max()) + 1  # a facet's key: its two vertex ids as one integer
    code, tagged = keys[:, 0] * base + keys[:, 1], facet_keys[:, 0] * base + facet_keys[:, 1]
    order = np.argsort(tagged)
    pos = np.minimum(np.searchsorted(tagged[order], code), max(len(tagged) - 1, 0))
    found = np.flatnonzero(tagged[order][pos] == code) if len(tagged) else np.zeros(0, int)
    ft = dolfinx.mesh.meshtags(skeleton, tdim - 1, found.astype(np.int32),
                               facet_values[order][pos[found]].astype(np.int32))
    return ct, ft


def _curved_nodes(fine, parent, parent_nodes) -> tuple[np.ndarray, np.ndarray]:
    """Order-2 cells (DOLFINx node order) and node coordinates of the refined mesh.

    Each child node (vertex or edge midpoint of the straight child) is placed by the quadratic
    map of its parent cell, evaluated at the node's reference coordinates in the straight parent.
    """
    element = basix.create_element(basix.ElementFamily.P, basix.CellType.triangle, 2,
                                   basix.LagrangeVariant.equispaced)
    fine.topology.create_entities(1)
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
    x = np.zeros((n_vertices + fine.topology.index_map(1).size_local, 2))
    x[cells.ravel()] = curved.reshape(-1, 2)
    return cells, x


def _facet_midpoints(fine, cells: np.ndarray, facets) -> np.ndarray:
    """The midpoint node of each facet of the refined order-2 mesh (int64, one per facet):
    column 3 + (the facet's local index) of its first cell's row in ``cells``."""
    e_of, c2e = fine.topology.connectivity(1, 2), fine.topology.connectivity(2, 1)
    mids = []
    for f in facets:
        c = e_of.links(f)[0]
        mids.append(cells[c, 3 + list(c2e.links(c)).index(f)])
    return np.array(mids, dtype=np.int64).reshape(-1)


def _project_boundary(fine, cells, x, order, boundary) -> None:
    """Move the refined mesh's boundary nodes (vertices, and midpoints if curved) by
    ``boundary`` (x (n, 2) -> points on the true boundary), in place."""
    fine.topology.create_connectivity(1, 2)
    exterior = dolfinx.mesh.exterior_facet_indices(fine.topology)
    nodes = [compat.entities_to_geometry(fine, 1, exterior).ravel()]
    if order == 2:
        nodes.append(_facet_midpoints(fine, cells, exterior))
    nodes = np.unique(np.concatenate(nodes))
    x[nodes] = np.asarray(boundary(x[nodes]), dtype=float).reshape(-1, 2)


def circle_projection(centre=(0.0, 0.0), radius: float = 1.0) -> Callable:
    """The ``boundary`` map of :func:`refine_geometry` for a disc: radial projection."""
    c = np.asarray(centre, dtype=float)[:2]

    def project(x):
        d = x - c
        return c + radius * d / np.linalg.norm(d, axis=1)[:, None]

    return project


def _refine_on_root(data, order, boundary=None):
    """Rank 0: the refined mesh as (cells, x, cell tags per cell, tagged facets' nodes, values)."""
    vertex_ids, coords, cell_tag, flag, facet_keys, facet_values = data
    skeleton, ids = _serial_mesh(vertex_ids, coords)
    ct, ft = _serial_tags(skeleton, ids, cell_tag, facet_keys, facet_values)
    input_cell = skeleton.topology.original_cell_index
    skeleton.topology.create_entities(1)
    c2e = skeleton.topology.connectivity(2, 1)
    marked = np.flatnonzero(flag[input_cell])
    edges = np.unique(c2e.array.reshape(-1, 3)[marked].ravel())
    fine, parent, parent_facet = compat.refine_serial(skeleton, edges.astype(np.int32))
    fine.topology.create_entities(1)
    ct1 = compat.transfer_tags(ct, fine, parent)
    ct1_values = np.full(fine.topology.index_map(2).size_local, -1, dtype=np.int32)
    ct1_values[ct1.indices] = ct1.values
    ft1 = compat.transfer_tags(ft, fine, parent, parent_facet)
    if order == 1:
        cells, x = compat.geometry_dofmap(fine).astype(np.int64), fine.geometry.x[:, :2]
    else:
        # refine's parent array is in the order of the cells before create_mesh reordered them
        # (the tag transfer accounts for it): index it by the refined cells' input order.
        parent = parent[fine.topology.original_cell_index]
        cells, x = _curved_nodes(fine, parent, coords[input_cell])
    if boundary is not None:
        x = np.array(x, dtype=float)
        _project_boundary(fine, cells, x, order, boundary)
    fine.topology.create_connectivity(1, 2)
    fnodes = compat.entities_to_geometry(fine, 1, ft1.indices)  # vertex nodes (P1 skeleton)
    if order == 2:
        fnodes = np.column_stack([fnodes, _facet_midpoints(fine, cells, ft1.indices)])
    return cells, x, ct1_values, fnodes.astype(np.int64), ft1.values.astype(np.int32)


def _distribute(comm, order, root_data):
    """Every rank: the refined mesh distributed (shared-facet ghosts) with its tags."""
    nn = 3 if order == 1 else 6
    if comm.rank == 0:
        cells, x, cell_values, fnodes, fvalues = root_data
    else:
        cells, x = np.zeros((0, nn), np.int64), np.zeros((0, 2))
        cell_values, fvalues = np.zeros(0, np.int32), np.zeros(0, np.int32)
        fnodes = np.zeros((0, nn // 2), np.int64)
    # Keywords: 0.11 swapped the positions of x and e.
    mesh = dolfinx.mesh.create_mesh(comm, cells, x=x, e=_coordinate_mesh(order),
                                    partitioner=compat.shared_facet_partitioner())
    tagged = cell_values >= 0
    tags = []
    for dim, entities, values in ((2, cells[tagged], cell_values[tagged]), (1, fnodes, fvalues)):
        local, local_values = dolfinx.io.distribute_entity_data(mesh, dim, entities, values)
        mesh.topology.create_connectivity(dim, 0)
        mesh.topology.create_connectivity(dim, 2)
        tags.append(dolfinx.mesh.meshtags_from_entities(
            mesh, dim, dolfinx.graph.adjacencylist(local), local_values.astype(np.int32)))
    return mesh, tags[0], tags[1]


def refine_geometry(geometry: Geometry, marked: np.ndarray | None = None,
                    boundary: Callable | None = None) -> Geometry:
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

    Returns:
        A new Geometry (distributed again, ghosted by shared facets) with the same regions,
        edges, curves and points (still vertices), and the same holes (a HoledGeometry).
        Collective.
    """
    msh = geometry.mesh
    order = compat.coordinate_degree(msh)
    if order not in (1, 2):
        raise ValueError(f"refine_geometry: geometric order {order} is not supported (1 or 2)")
    n_owned = msh.topology.index_map(msh.topology.dim).size_local
    marked = np.arange(n_owned, dtype=np.int32) if marked is None else np.asarray(marked)
    if len(marked) and (marked.min() < 0 or marked.max() >= n_owned):
        raise ValueError(f"marked cells must be owned local cells in [0, {n_owned})")
    data = _gather(geometry, marked)
    root, error = None, None
    if msh.comm.rank == 0:
        try:
            root = _refine_on_root(data, order, boundary)
        except Exception as e:  # raised on every rank below, not left waiting in create_mesh
            error = f"{type(e).__name__}: {e}"
    error = msh.comm.bcast(error, root=0)
    if error is not None:
        raise RuntimeError(f"refine_geometry: the refinement on rank 0 failed: {error}")
    mesh, cell_tags, facet_tags = _distribute(msh.comm, order, root)
    meta = {"regions": dict(geometry.regions), "edges": dict(geometry.edges),
            "curves": dict(geometry.curves), "points": dict(geometry.points)}
    refined = make_geometry(msh.comm, mesh, cell_tags, facet_tags, meta)
    if isinstance(geometry, HoledGeometry):  # --- holes hook: the same tags, the same holes
        return with_holes(refined, geometry.holes)
    return refined


