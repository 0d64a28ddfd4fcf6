"""The Bratu problem, a small test problem for the continuation engine (tests only).

    -Lap u = lam exp(u) in the unit square,  u = 0 on the boundary.

Its solution branch leaves (u, lam) = (0, 0), is stable (the Jacobian is positive definite) up
to a fold at lam* = 6.80812 (continuum value), and continues past it, unstable with one
negative eigenvalue, towards lam -> 0 with max u -> infinity. It implements the
`fvk_dolfinx.continuation.ContinuationProblem` protocol with DOLFINx forms, and its stability
count comes from the MUMPS LDL^T inertia of the Jacobian, the same route the plate problem
takes.
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl

from fvk_dolfinx.continuation import read_vec_state, write_vec_state
from fvk_dolfinx.solvers.la import MumpsInertia


class BratuProblem:
    """Bratu's problem on the unit square with Lagrange elements.

    Args:
        comm: MPI communicator.
        n: cells per side of the (triangle) mesh.
        degree: Lagrange degree.
        options_prefix: PETSc options prefix, the same on every rank.
    """

    def __init__(
        self, comm: MPI.Comm, n: int = 16, degree: int = 2, options_prefix: str = "bratu_"
    ):
        self.comm = comm
        self.options_prefix = options_prefix
        mesh = dolfinx.mesh.create_unit_square(comm, n, n)
        self.V = dolfinx.fem.functionspace(mesh, ("Lagrange", degree))
        self._u = dolfinx.fem.Function(self.V)
        self._lam = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        v, du = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        u, lam = self._u, self._lam
        F = ufl.inner(ufl.grad(u), ufl.grad(v)) * ufl.dx - lam * ufl.exp(u) * v * ufl.dx
        self._F = dolfinx.fem.form(F)
        self._J = dolfinx.fem.form(ufl.derivative(F, u, du))
        self._F_lam = dolfinx.fem.form(-ufl.exp(u) * v * ufl.dx)
        self._energy = dolfinx.fem.form(
            0.5 * ufl.inner(ufl.grad(u), ufl.grad(u)) * ufl.dx - lam * ufl.exp(u) * ufl.dx
        )
        self._l2 = dolfinx.fem.form(u * u * ufl.dx)
        fdim = mesh.topology.dim - 1
        mesh.topology.create_connectivity(fdim, mesh.topology.dim)
        facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        dofs = dolfinx.fem.locate_dofs_topological(self.V, fdim, facets)
        self.bcs = [dolfinx.fem.dirichletbc(PETSc.ScalarType(0.0), dofs, self.V)]
        self._inertia = MumpsInertia(comm, options_prefix + "inertia_")

    # -- state handling --------------------------------------------------------------------------
    def create_state(self) -> PETSc.Vec:
        """A zero state vector (ghosted, the layout of the DOLFINx Function)."""
        x = self._u.x.petsc_vec.duplicate()
        x.zeroEntries()
        return x

    def create_jacobian(self) -> PETSc.Mat:
        """An unassembled matrix with the Jacobian's sparsity."""
        return dolfinx.fem.petsc.create_matrix(self._J)

    def _set(self, u: PETSc.Vec, lam: float) -> None:
        u.copy(self._u.x.petsc_vec)
        self._u.x.scatter_forward()
        self._lam.value = lam

    # -- the equations ---------------------------------------------------------------------------
    def residual(self, u: PETSc.Vec, lam: float, F: PETSc.Vec) -> None:
        """F(u, lam), with rows u - g on the Dirichlet dofs."""
        self._set(u, lam)
        with F.localForm() as f_local:
            f_local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(F, self._F)
        # The Jacobian has the Dirichlet columns removed; lifting keeps the Newton step exact.
        dolfinx.fem.petsc.apply_lifting(F, [self._J], bcs=[self.bcs], x0=[u], alpha=-1.0)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(F, self.bcs, u, -1.0)

    def jacobian(self, u: PETSc.Vec, lam: float, J: PETSc.Mat) -> None:
        """dF/du, identity on the Dirichlet rows and columns (symmetric)."""
        self._set(u, lam)
        J.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(J, self._J, bcs=self.bcs)
        J.assemble()

    def dF_dlam(self, u: PETSc.Vec, lam: float, out: PETSc.Vec) -> None:
        """dF/dlam = -exp(u) v dx, zero on the Dirichlet rows (g does not depend on lam)."""
        self._set(u, lam)
        with out.localForm() as o_local:
            o_local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(out, self._F_lam)
        out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(out, self.bcs, None, 0.0)

    # -- what is recorded ------------------------------------------------------------------------
    def functionals(self, u: PETSc.Vec, lam: float) -> dict[str, float]:
        """max u (nodal), the L2 norm of u and the energy 1/2|grad u|^2 - lam exp(u)."""
        self._set(u, lam)

        def total(form) -> float:
            return self.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)

        return {
            "u_max": u.max()[1],
            "u_l2": float(np.sqrt(total(self._l2))),
            "energy": total(self._energy),
        }

    def stability(self, u: PETSc.Vec, lam: float) -> int:
        """Negative eigenvalues of the Jacobian (the Dirichlet rows add only ones)."""
        J = self.create_jacobian()
        self.jacobian(u, lam, J)
        negative, _, _ = self._inertia(J)
        J.destroy()
        return negative

    def write_state(self, u: PETSc.Vec, lam: float, path: str) -> None:
        """PETSc binary file; read it back with the same number of ranks (dof order)."""
        write_vec_state(u, lam, path)

    def read_state(self, path: str) -> tuple[PETSc.Vec, float]:
        """The (u, lam) written by `write_state`."""
        u = self.create_state()
        lam = read_vec_state(u, path)
        u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return u, lam

    def destroy(self) -> None:
        """Free the PETSc objects held by the problem."""
        self._inertia.destroy()
