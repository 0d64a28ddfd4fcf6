"""A converged state of a plate and the quantities users need out of it (SPEC §6)."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import ufl
from dolfinx import fem, geometry

from fvk_dolfinx import energy


def evaluate(f: fem.Function, points) -> np.ndarray:
    """Point values of a Function (or a sub-function), the same on every rank (collective).

    Each rank evaluates the points that lie in cells it owns; a point on a partition boundary
    found by several ranks gets the mean. Returns shape (n,) for scalars, (n, value size)
    otherwise; raises ValueError for points outside the mesh.
    """
    msh = f.function_space.mesh
    pts = np.zeros((len(np.atleast_2d(points)), 3))
    given = np.atleast_2d(np.asarray(points, dtype=float))
    pts[:, : given.shape[1]] = given
    tdim = msh.topology.dim
    owned = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    tree = geometry.bb_tree(msh, tdim, entities=owned)
    cells = geometry.compute_colliding_cells(
        msh, geometry.compute_collisions_points(tree, pts), pts)
    size = int(np.prod(f.ufl_shape)) if f.ufl_shape else 1
    values, counts = np.zeros((len(pts), size)), np.zeros(len(pts))
    for i in range(len(pts)):
        links = cells.links(i)
        if len(links):
            values[i] = f.eval(pts[i], links[:1]).reshape(-1)
            counts[i] = 1
    values = msh.comm.allreduce(values, op=MPI.SUM)
    counts = msh.comm.allreduce(counts, op=MPI.SUM)
    if np.any(counts == 0):
        raise ValueError(f"points outside the mesh: {pts[counts == 0][:, :2].tolist()}")
    values /= counts[:, None]
    return values[:, 0] if not f.ufl_shape else values


class FvKState:
    """Deflection, Airy function and derived fields of one solution.

    Attributes:
        plate: the :class:`~fvk_dolfinx.plate.FvKPlate` it solves.
        u: the mixed-space Function (w, Phi), a copy owned by this state.
        lam: the strength parameter it was computed at.
        iterations, residual: Newton iterations and final residual norm.
    """

    def __init__(self, plate, u: fem.Function, lam: float, iterations: int = 0,
                 residual: float = float("nan")):
        self.plate, self.u, self.lam = plate, u, float(lam)
        self.iterations, self.residual = iterations, residual
        self._stability: int | None = None

    # --- fields ----------------------------------------------------------------------------
    @property
    def deflection(self) -> fem.Function:
        """w as a Function of the scalar Lagrange space."""
        f = self.u.sub(0).collapse()
        f.name = "w"
        return f

    @property
    def airy(self) -> fem.Function:
        """Phi as a Function of the scalar Lagrange space."""
        f = self.u.sub(1).collapse()
        f.name = "Phi"
        return f

    def _dg(self, expr, shape=(), name: str = "", degree: int | None = None) -> fem.Function:
        msh = self.plate.mesh
        deg = self.plate.degree - 2 if degree is None else degree
        V = fem.functionspace(msh, ("DG", deg, shape))
        f = fem.Function(V, name=name)
        f.interpolate(fem.Expression(expr, V.element.interpolation_points()))
        return f

    def stresses(self) -> fem.Function:
        """Membrane stress ``sigma = cof(Hess Phi)`` (2x2 tensor, DG degree k-2)."""
        return self._dg(energy.airy_stress(ufl.split(self.u)[1]), (2, 2), "sigma")

    def moments(self) -> fem.Function:
        """Bending moments ``M(w)`` (2x2 tensor, DG degree k-2)."""
        return self._dg(self.plate.bending_moments(ufl.split(self.u)[0]), (2, 2), "M")

    def gaussian_curvature(self) -> fem.Function:
        """``det(Hess w)`` (DG degree 2(k-2))."""
        return self._dg(energy.gaussian_curvature(ufl.split(self.u)[0]), (), "K",
                        degree=2 * (self.plate.degree - 2))

    # --- numbers ---------------------------------------------------------------------------
    def energies(self) -> dict:
        """Bending, stretching energies and Pi (global)."""
        return self.plate.energies(self.u.x.petsc_vec, self.lam)

    @property
    def stability(self) -> int:
        """Number of unstable directions (0: stable), from the Hessian's inertia."""
        if self._stability is None:
            self._stability = self.plate.stability(self.u.x.petsc_vec, self.lam)
        return self._stability

    def max_abs_deflection(self) -> float:
        w = self.deflection
        n = w.function_space.dofmap.index_map.size_local
        return self.plate.comm.allreduce(float(np.max(np.abs(w.x.array[:n]), initial=0.0)),
                                         op=MPI.MAX)

    def slope_jump(self, curve: str) -> float:
        """Mean slope jump across a named curve, ``-[[d_n w]]`` (> 0 for a valley)."""
        measure = self.plate._curve_measure(curve)
        n = ufl.FacetNormal(self.plate.mesh)
        w = ufl.split(self.u)[0]
        comm = self.plate.comm
        jump = comm.allreduce(fem.assemble_scalar(fem.form(energy.slope_jump(w, n) * measure)))
        length = comm.allreduce(fem.assemble_scalar(fem.form(
            fem.Constant(self.plate.mesh, 1.0) * measure)))
        return -jump / length

    def evaluate(self, field, points) -> np.ndarray:
        """Values of "deflection", "airy" or any Function at points (n, 2); on every rank."""
        if isinstance(field, str):
            index = {"deflection": 0, "airy": 1}[field]
            return evaluate(self.u.sub(index), points)
        return evaluate(field, points)

    def summary(self) -> dict:
        """Numbers for a case summary (JSON-ready)."""
        out = {"lam": self.lam, "max_abs_w": self.max_abs_deflection(),
               "newton_iterations": self.iterations, "stability": self.stability}
        out.update(self.energies())
        for name in self.plate.geometry.curves:
            out[f"slope_jump[{name}]"] = self.slope_jump(name)
        return out
