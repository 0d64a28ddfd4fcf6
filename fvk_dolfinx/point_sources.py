"""Point sources (Dirac measures and their first derivatives) as assembled linear functionals.

DOLFINx 0.9 has no UFL measure for a point, so a source such as a wedge disclination
(``-Om Phi(o)`` in the energy) or an edge dislocation (``-2b (m1 d_2 Phi - m2 d_1 Phi)(o)``)
is added by hand to an assembled residual. :class:`PointSource` represents

    l(v) = sum_i [ c_i v(x_i) + g_i . grad v(x_i) ]

for v over the basis of a scalar Lagrange space V, which may be a subspace of a mixed space
(``W.sub(1)``): the entries land in the parent space's dof numbering.

How it is computed (docs/theory.md, "How each defect enters"):

* Each point is located once, at construction, among the cells each rank OWNS (ghost cells are
  left out of the search so that no cell is seen by two ranks).
* A point on an edge or a vertex lies in several cells; each contributes with weight
  ``1 / (global number of cells containing the point)``. Values are continuous, so this changes
  nothing for ``c_i``; gradients are multivalued there, and the rule gives their average over the
  cells touching the point. The contribution of every point is thus counted
  exactly once globally, however the cells are distributed over ranks.
* The point is pulled back to the reference cell: exactly with the affine map of a
  straight-sided triangle, by Newton on the coordinate map of a curved (degree-2) one, whose
  Jacobian at the pulled-back point maps the gradients (higher degrees: a clear error).
* The basix element of V is tabulated there (values and first derivatives), derivatives are
  mapped with ``J^{-T}``, and the element's dof transformations are applied if it needs any.
  (Lagrange elements never do in DOLFINx 0.9: the edge-orientation permutations of P3 and
  higher are built into the dofmap, so the reference ordering already matches ``cell_dofs``.)

The result is a list of (parent dof index, coefficient) pairs, so that adding the functional to
a vector is a single ``np.add.at``.

Example:
    A wedge disclination of strength ``Om`` at ``o`` in the Airy subspace of W::

        disc = PointSource(W.sub(1), [o], values=[-Om])
        with F.localForm() as f_local:        # F assembled, before the reverse ghost update
            disc.add_to_local(f_local.array)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
"""

from __future__ import annotations

from collections.abc import Sequence

from mpi4py import MPI
from petsc4py import PETSc

import basix
import dolfinx
import numpy as np
import numpy.typing as npt

from fvk_dolfinx import compat
from fvk_dolfinx.utils import owned_cells_containing, points_found

__all__ = ["PointSource", "owned_cells_containing_exactly"]

_GDIM = 2  # plates: 2D triangle meshes


def _as_points(points: npt.ArrayLike) -> np.ndarray:
    """Points as an (n, 3) float array (padded with z = 0), as dolfinx.geometry wants them."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or pts.shape[0] == 0:
        raise ValueError(f"points must be an (n, 2) or (n, 3) array with n >= 1, got {pts.shape}")
    padded = np.zeros((pts.shape[0], 3), dtype=np.float64)
    padded[:, : pts.shape[1]] = pts
    return padded


def _as_coefficients(
    values: npt.ArrayLike | None, gradients: npt.ArrayLike | None, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Checked (n,) values and (n, 2) gradient coefficients, zeros where not given."""
    if values is None and gradients is None:
        raise ValueError("a PointSource needs values, gradients or both")
    c = np.zeros(n) if values is None else np.asarray(values, dtype=np.float64)
    g = np.zeros((n, _GDIM)) if gradients is None else np.asarray(gradients, dtype=np.float64)
    if c.shape != (n,):
        raise ValueError(f"values must have shape ({n},) for {n} points, got {c.shape}")
    if g.shape != (n, _GDIM):
        raise ValueError(f"gradients must have shape ({n}, {_GDIM}) for {n} points, got {g.shape}")
    return c, g


def _check_same_on_all_ranks(comm: MPI.Comm, *arrays: np.ndarray) -> None:
    """Raise on every rank if the arrays differ from rank 0's (the points would be miscounted)."""
    same = all(np.array_equal(a, comm.bcast(a, root=0)) for a in arrays)
    if not comm.allreduce(same, op=MPI.LAND):
        raise ValueError("PointSource: points, values and gradients must be the same on all ranks")


def _check_space(V: dolfinx.fem.FunctionSpace) -> None:
    """Only scalar spaces on triangle meshes of geometric degree 1 or 2 are supported."""
    mesh = V.mesh
    if mesh.topology.cell_type != dolfinx.mesh.CellType.triangle:
        raise NotImplementedError(
            f"PointSource needs a triangle mesh, got {mesh.topology.cell_type}"
        )
    degree = compat.coordinate_degree(mesh)
    if degree not in (1, 2):
        raise NotImplementedError(
            "PointSource pulls points back through triangles of geometric degree 1 or 2; "
            f"this mesh has a degree-{degree} coordinate element"
        )
    if V.dofmap.bs != 1 or V.ufl_element().reference_value_size != 1:
        raise ValueError("PointSource needs a scalar (sub)space, e.g. W.sub(1) of a mixed space")


def owned_cells_containing_exactly(mesh: dolfinx.mesh.Mesh, points) -> list[np.ndarray]:
    """For each point ((n, 2) or (n, 3)), the owned (not ghost) local cells that contain it,
    on this rank; on curved cells exactly (by pull-back), not by the hull of their nodes.

    The global number of cells found per point is ``utils.points_found(comm, cells)``.
    """
    cells = owned_cells_containing(mesh, points)
    if compat.coordinate_degree(mesh) == 1:
        return cells
    # dolfinx tests curved cells against the convex hull of their nodes: keep only the cells
    # whose (Newton) pull-back of the point lies in the reference triangle.
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    return [np.array([c for c in cs if _inside_reference(_cell_map(mesh, c, p)[0])],
                     dtype=np.int32) for cs, p in zip(cells, pts)]


def _coordinate_element(mesh: dolfinx.mesh.Mesh) -> basix.finite_element.FiniteElement:
    """The scalar basix Lagrange element of the mesh's coordinate map (any degree)."""
    cmap = compat.coordinate_map(mesh)
    return basix.create_element(basix.ElementFamily.P, basix.CellType.triangle, cmap.degree,
                                basix.LagrangeVariant(cmap.variant))


def _cell_map(mesh: dolfinx.mesh.Mesh, cell: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference point X of the physical point x in the cell, and the Jacobian dx/dX there.

    Affine cells invert ``x = x0 + J X`` exactly; curved (degree-2) cells use dolfinx's Newton
    pull-back of the coordinate map, and J is the map's derivative at X (it varies in the cell).
    """
    nodes = mesh.geometry.x[compat.geometry_dofmap(mesh)[cell], :_GDIM]
    if compat.coordinate_degree(mesh) == 1:
        # basix reference triangle (0,0), (1,0), (0,1): columns are the edge vectors from x0
        J = np.column_stack((nodes[1] - nodes[0], nodes[2] - nodes[0]))
        return np.linalg.solve(J, x[:_GDIM] - nodes[0]), J
    X = compat.pull_back(mesh, x[None, :_GDIM], nodes)[0]
    dphi = _coordinate_element(mesh).tabulate(1, X.reshape(1, _GDIM))[1:, 0, :, 0]  # (2, n)
    return X, nodes.T @ dphi.T


def _inside_reference(X: np.ndarray, tol: float = 1e-10) -> bool:
    """Whether X lies in the reference triangle (a candidate cell may only touch x's box)."""
    return bool(X[0] >= -tol and X[1] >= -tol and X[0] + X[1] <= 1.0 + tol)


def _cell_permutation(mesh: dolfinx.mesh.Mesh, cell: int) -> np.ndarray:
    """The cell's permutation info word, as T_apply takes it."""
    mesh.topology.create_entity_permutations()
    return np.array([mesh.topology.get_cell_permutation_info()[cell]], dtype=np.uint32)


def _basis_at(V: dolfinx.fem.FunctionSpace, cell: int, x: np.ndarray) -> np.ndarray:
    """Values and physical gradients of the cell's basis functions at x, shape (ndofs, 3).

    Columns: phi_j(x), d_1 phi_j(x), d_2 phi_j(x), rows in the order of ``V.dofmap.cell_dofs``.
    """
    X, J = _cell_map(V.mesh, cell, x)
    tab = V.ufl_element().basix_element.tabulate(1, X.reshape(1, _GDIM))  # (3, 1, ndofs, 1)
    ref = np.ascontiguousarray(tab[:, 0, :, 0].T)  # (ndofs, 3): value, d_X, d_Y
    if V.element.needs_dof_transformations:
        # T acts on the basis functions (rows), the same for values and reference derivatives
        V.element.T_apply(ref.reshape(-1), _cell_permutation(V.mesh, cell), ref.shape[1])
    phys = np.empty_like(ref)
    phys[:, 0] = ref[:, 0]
    phys[:, 1:] = ref[:, 1:] @ np.linalg.inv(J)  # row j: (J^{-T} grad_X phi_j)^T
    return phys


class PointSource:
    """l(v) = sum_i c_i v(x_i) + g_i . grad v(x_i) over the basis of V (a subspace of a parent).

    Each rank handles the cells it owns that contain a point, weighted by one over the global
    number of cells containing that point: every point counts once, and on an edge or a vertex
    the gradient is the average over the cells touching the point. Triangle meshes of
    geometric degree 1 (affine) or 2 (curved, pulled back by Newton) are supported.

    Args:
        V: Scalar Lagrange space or subspace (e.g. ``W.sub(1)``); its dofmap indexes the
            parent space's dofs, and the functional is assembled in the parent's numbering.
        points: (n, 2) or (n, 3) coordinates, the same on all ranks.
        values: (n,) coefficients c_i of the point values, or None for zeros.
        gradients: (n, 2) coefficients g_i of the point gradients, or None for zeros.

    Raises:
        ValueError: On all ranks, for wrong shapes, for inputs that differ between ranks, or
            for points that lie outside the mesh (named in the message).
        NotImplementedError: For non-triangle meshes or geometric degree above 2.
    """

    def __init__(
        self,
        V: dolfinx.fem.FunctionSpace,
        points: npt.ArrayLike,
        values: npt.ArrayLike | None = None,
        gradients: npt.ArrayLike | None = None,
    ) -> None:
        self.V = V
        self.comm = V.mesh.comm
        self.points = _as_points(points)
        self.values, self.gradients = _as_coefficients(values, gradients, len(self.points))
        _check_same_on_all_ranks(self.comm, self.points, self.values, self.gradients)
        _check_space(V)
        cells = owned_cells_containing_exactly(V.mesh, self.points)
        counts = points_found(self.comm, cells)
        self._raise_if_outside(counts)
        self._dofs, self._coeffs = self._precompute(cells, counts)

    def _raise_if_outside(self, counts: np.ndarray) -> None:
        """counts are global, so every rank raises the same error (no rank is left waiting)."""
        outside = self.points[counts == 0, :_GDIM]
        if len(outside) > 0:
            listed = ", ".join(f"({p[0]:.6g}, {p[1]:.6g})" for p in outside)
            raise ValueError(f"PointSource: point(s) outside the mesh: {listed}")

    def _precompute(
        self, cells: Sequence[np.ndarray], counts: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(parent dof index, coefficient) pairs of this rank's share of l (points are few)."""
        dofs, coeffs = [np.empty(0, dtype=np.int32)], [np.empty(0)]
        for i, point_cells in enumerate(cells):
            weights = np.concatenate(([self.values[i]], self.gradients[i])) / counts[i]
            for cell in point_cells:
                dofs.append(self.V.dofmap.cell_dofs(cell).astype(np.int32))
                coeffs.append(_basis_at(self.V, cell, self.points[i]) @ weights)
        return np.concatenate(dofs), np.concatenate(coeffs)

    @property
    def local_size(self) -> int:
        """Length of a local (owned + ghost) array of the parent space."""
        index_map = self.V.dofmap.index_map
        return (index_map.size_local + index_map.num_ghosts) * self.V.dofmap.index_map_bs

    def add_to_local(self, array: np.ndarray, scale: float = 1.0) -> None:
        """Add ``scale * l(phi_j)`` to ``array[j]`` for this rank's share of the dofs j.

        Call it on the local (owned + ghost) form of an assembled parent-space vector BEFORE
        ``ghostUpdate(ADD, REVERSE)``: the entries written to ghost dofs then reach their owners.

        Args:
            array: Local array of a parent-space vector, e.g. ``vec.localForm().array``.
            scale: Factor on the functional (e.g. a continuation parameter).
        """
        if array.shape != (self.local_size,):
            raise ValueError(
                f"add_to_local needs the local (owned + ghost) array of the parent space, of "
                f"length {self.local_size}, got shape {array.shape}"
            )
        np.add.at(array, self._dofs, scale * self._coeffs)

    def vector(self, scale: float = 1.0) -> PETSc.Vec:
        """A new parent-space PETSc vector holding ``scale * l``, ghosts updated.

        The caller destroys it (``vec.destroy()``).
        """
        vec = compat.create_vector(self.V)
        with vec.localForm() as local:
            local.set(0.0)
            self.add_to_local(local.array, scale)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return vec

    def evaluate(self, u: dolfinx.fem.Function) -> float:
        """l(u) for a function of the parent space: the global value, on all ranks (collective).

        The ghost values of u are refreshed first (scatter_forward), since this rank's cells
        may read dofs owned by another rank.
        """
        if u.x.array.shape != (self.local_size,):
            raise ValueError("evaluate needs a Function of the parent space of V")
        u.x.scatter_forward()
        local = float(np.dot(self._coeffs, u.x.array[self._dofs]))
        return self.comm.allreduce(local, op=MPI.SUM)
