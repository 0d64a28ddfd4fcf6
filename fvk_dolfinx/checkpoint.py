"""State files of a plate: (x, lam) written by dof coordinates, readable with any number of
ranks, and the layout that identifies the discretisation they belong to.

:class:`Checkpoint` is what :meth:`FvKPlate.checkpoint_layout`, :meth:`FvKPlate.write_state`
and :meth:`FvKPlate.read_state` (the checkpoint part of the continuation problem protocol)
delegate to.
"""

from __future__ import annotations

import hashlib
import json
import os

from petsc4py import PETSc

import numpy as np

from fvk_dolfinx import compat
from fvk_dolfinx.io import atomic_write
from fvk_dolfinx.supports import extent
from fvk_dolfinx.utils import global_max

__all__ = ["Checkpoint"]

_LAYOUT_KEYS = ("vertices", "cells", "degree", "mesh_hash")  # what must match on reading


class Checkpoint:
    """Writes and reads the state files of one plate (an
    :class:`~fvk_dolfinx.plate.FvKPlate`: its mesh, mixed space W, collapsed spaces V, degree,
    and ``create_state``). The dof keys and the layout are computed once.
    """

    def __init__(self, plate):
        self.plate = plate
        self._keys: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._layout: dict | None = None

    def owned_dof_keys(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For this rank's owned dofs of W: local index, field (0: w, 1: Phi), coordinates."""
        if self._keys is None:
            W = self.plate.W
            n = W.dofmap.index_map.size_local * W.dofmap.index_map_bs
            index, field, xy = [], [], []
            for k, (V, dofs) in enumerate(self.plate.V):
                dofs = np.asarray(dofs)
                mine = dofs < n
                index.append(dofs[mine])
                field.append(np.full(np.count_nonzero(mine), k, dtype=np.int8))
                xy.append(V.tabulate_dof_coordinates()[mine, :2])
            self._keys = tuple(np.concatenate(a) for a in (index, field, xy))
        return self._keys

    def layout(self) -> dict:
        """What identifies the discretisation (collective, cached): global vertex, cell and
        dof counts, the degree, and a hash of the sorted vertex coordinates (rounded to 1e-9
        of the plate size). Files are written by dof coordinates, so they can be read with any
        number of ranks ("partition_independent")."""
        if self._layout is None:
            msh, tdim, W = self.plate.mesh, self.plate.mesh.topology.dim, self.plate.W
            self._layout = {
                "vertices": msh.topology.index_map(0).size_global,
                "cells": msh.topology.index_map(tdim).size_global,
                "degree": self.plate.degree,
                "dofs": W.dofmap.index_map.size_global * W.dofmap.index_map_bs,
                "mesh_hash": self._mesh_hash(),
                "partition_independent": True,
            }
        return dict(self._layout)

    def _mesh_hash(self) -> str:
        """A hash of the sorted, rounded vertex coordinates, the same on every rank."""
        msh, tdim = self.plate.mesh, self.plate.mesh.topology.dim
        n_vertices = msh.topology.index_map(0).size_local
        msh.topology.create_connectivity(0, tdim)
        nodes = compat.entities_to_geometry(msh, 0, np.arange(n_vertices, dtype=np.int32)).ravel()
        grid = 1e-9 * extent(msh)[1]
        key = np.round(msh.geometry.x[nodes, :2] / grid).astype(np.int64)
        gathered = msh.comm.gather(key, root=0)
        digest = None
        if msh.comm.rank == 0:
            allkeys = np.concatenate(gathered)
            allkeys = allkeys[np.lexsort(allkeys.T[::-1])]
            digest = hashlib.sha256(np.ascontiguousarray(allkeys).tobytes()).hexdigest()[:16]
        return msh.comm.bcast(digest, root=0)

    def write(self, x: PETSc.Vec, lam: float, path: str) -> None:
        """Write (x, lam) atomically, keyed by dof coordinates (collective; numpy ``.npz``
        content). Rank 0 writes (:func:`fvk_dolfinx.io.atomic_write`: a failure is raised on
        every rank)."""
        comm = self.plate.comm
        index, field, xy = self.owned_dof_keys()
        layout = json.dumps(self.layout())  # collective: not under the rank test
        parts = comm.gather((field, xy, x.array_r[index].copy()), root=0)

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, field=np.concatenate([p[0] for p in parts]),
                         xy=np.concatenate([p[1] for p in parts]),
                         values=np.concatenate([p[2] for p in parts]), lam=float(lam),
                         layout=layout)
                f.flush()
                os.fsync(f.fileno())

        atomic_write(comm, path, write, collective=False)

    def read(self, path: str) -> tuple[PETSc.Vec, float]:
        """Read a :meth:`write` file into a new state vector (any number of ranks).

        Every owned dof takes the value written at its coordinates (the nearest written dof of
        its field, which must lie within 1e-9 of the plate size); raises ValueError if the file
        was written for another mesh or degree."""
        from scipy.spatial import cKDTree  # an optional dependency, needed only here

        with np.load(path) as data:
            field, xy, values = data["field"], data["xy"], data["values"]
            lam, layout = float(data["lam"]), json.loads(str(data["layout"]))
        mine = self.layout()
        if any(layout.get(k) != mine[k] for k in _LAYOUT_KEYS):
            raise ValueError(f"{path} was written for another mesh or degree ({layout}); this "
                             f"plate: {mine}")
        index, own_field, own_xy = self.owned_dof_keys()
        x = self.plate.create_state()
        out = x.array_w
        worst = 0.0
        for k in (0, 1):
            tree = cKDTree(xy[field == k])
            dist, where = tree.query(own_xy[own_field == k])
            out[index[own_field == k]] = values[field == k][where]
            worst = max(worst, float(np.max(dist, initial=0.0)))
        worst = global_max(self.plate.comm, worst)
        if worst > 1e-9 * extent(self.plate.mesh)[1]:
            raise ValueError(f"{path}: a dof of this plate is {worst:.2e} from every written "
                             "dof; the file belongs to another mesh")
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return x, lam
