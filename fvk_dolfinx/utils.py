"""Small helpers every layer shares: MPI (rank-0 work and printing, global reductions), the
mesh's extent, owned dofs of a sub-space, point location and distances to segments.

Each exists once here; modules call these rather than writing their own. They depend on
DOLFINx and numpy only (never on another module of the package but :mod:`compat`), so any
module may import them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mpi4py import MPI

import dolfinx
import numpy as np

from fvk_dolfinx import compat

__all__ = [
    "boundary_segments",
    "bounding_box",
    "diameter",
    "facet_segments",
    "global_max",
    "global_min",
    "global_sum",
    "on_root",
    "owned_cells_containing",
    "owned_cells_near",
    "owned_subspace_dofs",
    "point_segment_distances",
    "points_found",
    "rank0_print",
]


# --- MPI ------------------------------------------------------------------------------------
def on_root(comm: MPI.Comm, work: Callable[[], Any], what: str = "rank 0") -> Any:
    """``work()`` on rank 0, its result broadcast (collective); an error in it is raised on
    every rank, so that no rank is left waiting: a ValueError (bad input) or an OSError (a
    file) as itself, anything else as a RuntimeError naming ``what`` and the error."""
    payload = None
    if comm.rank == 0:
        try:
            payload = (None, work())
        except ValueError as exc:
            payload = (ValueError, str(exc))
        except OSError as exc:
            payload = (OSError, str(exc))
        except Exception as exc:  # noqa: BLE001 - raised on every rank below
            payload = (RuntimeError, f"{what} failed: {type(exc).__name__}: {exc}")
    kind, value = comm.bcast(payload, root=0)
    if kind is not None:
        raise kind(value)
    return value


def rank0_print(comm: MPI.Comm) -> Callable[..., None]:
    """A ``print`` that prints on rank 0 only (flushed); every rank may call it."""

    def say(*args, **kwargs):
        if comm.rank == 0:
            print(*args, flush=True, **kwargs)

    return say


def _reduce(comm: MPI.Comm, value, op):
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        return comm.allreduce(float(array), op=op)
    # Buffer reductions: the pickle-based allreduce cannot take MIN/MAX of arrays.
    out = np.empty_like(array)
    comm.Allreduce(np.ascontiguousarray(array), out, op=op)
    return out


def global_sum(comm: MPI.Comm, value):
    """Sum over ranks of a number or an array (elementwise)."""
    return _reduce(comm, value, MPI.SUM)


def global_max(comm: MPI.Comm, value):
    """Maximum over ranks of a number or an array (elementwise)."""
    return _reduce(comm, value, MPI.MAX)


def global_min(comm: MPI.Comm, value):
    """Minimum over ranks of a number or an array (elementwise)."""
    return _reduce(comm, value, MPI.MIN)


# --- the mesh's extent ----------------------------------------------------------------------
def bounding_box(mesh: dolfinx.mesh.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners of the mesh's nodes in the plane, over all ranks (collective)."""
    x = mesh.geometry.x[:, :2]
    lo = np.min(x, axis=0) if len(x) else np.full(2, np.inf)
    hi = np.max(x, axis=0) if len(x) else np.full(2, -np.inf)
    return global_min(mesh.comm, lo), global_max(mesh.comm, hi)


def diameter(mesh: dolfinx.mesh.Mesh, directions: int = 360) -> float:
    """The largest distance between two mesh nodes, as the largest width over ``directions``
    directions (within 1 - cos(pi / (2 directions)), 4e-5 relative for 360; collective)."""
    angles = np.linspace(0.0, np.pi, directions, endpoint=False)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    x = mesh.geometry.x[:, :2]
    lo, hi = np.full(directions, np.inf), np.full(directions, -np.inf)
    for i in range(0, len(x), 100_000):  # bounded memory on large meshes
        proj = x[i:i + 100_000] @ dirs.T
        lo, hi = np.minimum(lo, proj.min(axis=0)), np.maximum(hi, proj.max(axis=0))
    return float(np.max(global_max(mesh.comm, hi) - global_min(mesh.comm, lo)))


# --- dofs -----------------------------------------------------------------------------------
def owned_subspace_dofs(W: dolfinx.fem.FunctionSpace, V: dolfinx.fem.FunctionSpace,
                        dofs) -> tuple[np.ndarray, np.ndarray]:
    """(local, global) indices in the mixed space W of the owned dofs of a collapsed sub-space
    V (``V, dofs = W.sub(i).collapse()``), in the order of V's owned dofs."""
    n_owned = V.dofmap.index_map.size_local
    local = np.asarray(dofs, dtype=np.int32)[:n_owned]
    imap, bs = W.dofmap.index_map, W.dofmap.index_map_bs
    if np.any(local >= imap.size_local * bs):
        raise RuntimeError("an owned dof of the collapsed space is a ghost of the mixed space")
    return local, (imap.local_range[0] * bs + local).astype(np.int64)


# --- points ---------------------------------------------------------------------------------
def _as_points3(points) -> np.ndarray:
    p = np.atleast_2d(np.asarray(points, dtype=float))
    out = np.zeros((p.shape[0], 3))
    out[:, : min(p.shape[1], 3)] = p[:, :3]
    return out


def _owned_bounding_box_collisions(mesh: dolfinx.mesh.Mesh, pts: np.ndarray):
    tdim = mesh.topology.dim
    owned = np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32)
    tree = dolfinx.geometry.bb_tree(mesh, tdim, entities=owned)
    return dolfinx.geometry.compute_collisions_points(tree, pts)


def owned_cells_containing(mesh: dolfinx.mesh.Mesh, points) -> list[np.ndarray]:
    """For each point (2D or 3D coordinates), the owned (not ghost) local cells whose
    bounding geometry contains it, on this rank. Curved cells are tested against the convex
    hull of their nodes (DOLFINx's test): callers that need the exact cell pull back."""
    pts = _as_points3(points)
    candidates = _owned_bounding_box_collisions(mesh, pts)
    colliding = dolfinx.geometry.compute_colliding_cells(mesh, candidates, pts)
    return [np.asarray(colliding.links(i), dtype=np.int32) for i in range(len(pts))]


def points_found(comm: MPI.Comm, cells: list[np.ndarray]) -> np.ndarray:
    """Global number of owned cells that contain each point, from
    :func:`owned_cells_containing` (each cell is owned by one rank; collective)."""
    local = np.array([len(c) for c in cells], dtype=np.int64)
    total = np.empty_like(local)
    comm.Allreduce(local, total, op=MPI.SUM)
    return total


def point_segment_distances(points, segments) -> np.ndarray:
    """Distances (n_points, n_segments) from 2D points (n, 2) to segments (m, 2, 2)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
    s = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    a, ab = s[:, 0], s[:, 1] - s[:, 0]
    rel = p[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("psk,sk->ps", rel, ab) / np.maximum(np.einsum("sk,sk->s", ab, ab),
                                                              1e-300), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab[None, :, :], axis=2)


def boundary_segments(mesh: dolfinx.mesh.Mesh, gather: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The exterior facets as straight segments between their end vertices, (n, 2, 2), and
    their local facet indices. ``gather``: every rank's segments on every rank (collective;
    the indices are then this rank's only)."""
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    segs = facet_segments(mesh, facets)
    if gather:
        segs = np.concatenate(mesh.comm.allgather(segs))
    return segs, facets


def facet_segments(mesh: dolfinx.mesh.Mesh, facets) -> np.ndarray:
    """The local facets as straight segments between their end vertices, (n, 2, 2) (a curved
    facet's chord); (0, 2, 2) for no facets. Not collective."""
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, fdim + 1)
    nodes = compat.entities_to_geometry(mesh, fdim, facets)[:, :2]  # the end vertices
    return mesh.geometry.x[nodes][:, :, :2].reshape(-1, 2, 2)


def owned_cells_near(mesh: dolfinx.mesh.Mesh, points) -> list[np.ndarray]:
    """For each point (2D or 3D coordinates), the owned local cells whose bounding box
    contains it, on this rank: candidates for a pull-back (a point on a curved boundary facet
    may lie outside the hull of its cell's nodes, where :func:`owned_cells_containing` misses
    it)."""
    pts = _as_points3(points)
    candidates = _owned_bounding_box_collisions(mesh, pts)
    return [np.asarray(candidates.links(i), dtype=np.int32) for i in range(len(pts))]
