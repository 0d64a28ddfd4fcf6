"""What the continuation engine asks of a problem F(u, lam) = 0, where a path starts, and state
files for problems whose states are plain PETSc vectors."""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Protocol, runtime_checkable

from mpi4py import MPI
from petsc4py import PETSc

from fvk_dolfinx.io import atomic_write

__all__ = ["ContinuationProblem", "PathStart", "read_vec_state", "write_vec_state"]


@runtime_checkable
class ContinuationProblem(Protocol):
    """What the continuation engine needs from a problem F(u, lam) = 0.

    Every vector the engine passes in was made by `create_state` (same parallel layout, ghosted
    if the problem's vectors are). All methods are collective on `comm`. Dirichlet conditions
    enter as rows F = u - g (with identity rows in J and zero rows in dF/dlam) so that the
    system stays square.

    Optional members the engine uses when present:
        options_prefix (str): PETSc options prefix, the same on every rank; the engine's own
            solvers live under OPTIONS_PREFIX + "cont_".
        inner(x, y) -> float: the state inner product used in the arclength norm (default:
            x.y / global size).
        petsc_options (dict): the linear solver of J (default: MUMPS LU);
            `Settings.solver_options` override it.
        stability_from_inertia(negative, zero, positive) -> int: the stability count from the
            inertia of J. With it, and a MUMPS LDL^T solver (`solvers.la.MUMPS_LDLT`), the
            count at a new point comes from the factor of its tangent solve (one factorisation
            fewer per step); `stability` is still called where no such factor is at hand.
        checkpoint_layout() -> dict: JSON-ready numbers that identify the discretisation (e.g.
            a mesh fingerprint), recorded in checkpoints and compared on `resume`. With the key
            "partition_independent": True the problem's state files may be read with another
            number of ranks; otherwise `resume` refuses a different rank count.
    """

    comm: MPI.Comm

    def create_state(self) -> PETSc.Vec:
        """A new state vector (its values are not used)."""
        ...

    def create_jacobian(self) -> PETSc.Mat:
        """A new matrix with the Jacobian's layout and sparsity."""
        ...

    def residual(self, u: PETSc.Vec, lam: float, F: PETSc.Vec) -> None:
        """Assemble F(u, lam) into F (overwritten)."""
        ...

    def jacobian(self, u: PETSc.Vec, lam: float, J: PETSc.Mat) -> None:
        """Assemble dF/du(u, lam) into J (overwritten and assembled); symmetric for us."""
        ...

    def dF_dlam(self, u: PETSc.Vec, lam: float, out: PETSc.Vec) -> None:
        """Assemble dF/dlam(u, lam) into out (overwritten)."""
        ...

    def functionals(self, u: PETSc.Vec, lam: float) -> dict[str, float]:
        """Global scalar values to record (the same keys, in the same order, every call)."""
        ...

    def stability(self, u: PETSc.Vec, lam: float) -> int | None:
        """Number of unstable directions at a converged state (None: cannot tell)."""
        ...

    def write_state(self, u: PETSc.Vec, lam: float, path: str) -> None:
        """Write (u, lam) to path (the engine never passes the path of a good file)."""
        ...

    def read_state(self, path: str) -> tuple[PETSc.Vec, float]:
        """Read what `write_state` wrote, as a new vector (with the same number of ranks)."""
        ...


@dataclasses.dataclass
class PathStart:
    """Where a path starts: a converged state and the tangent of its first step.

    Attributes:
        u: converged state.
        lam: its parameter.
        tangent_u, tangent_lam: unit tangent (in the arclength norm) of the first step.
        ds: first step (None: `Settings.ds`).
        skip_first_bifurcation: do not look for a stability change in the first step (the
            start is a bifurcation point itself, whose count is ambiguous).
    """

    u: PETSc.Vec
    lam: float
    tangent_u: PETSc.Vec
    tangent_lam: float
    ds: float | None = None
    skip_first_bifurcation: bool = True


def _lam_vec(u: PETSc.Vec) -> PETSc.Vec:
    """A one-entry vector (on rank 0) next to u, for lam in a state file."""
    rank = u.getComm().tompi4py().rank
    return PETSc.Vec().createMPI((1 if rank == 0 else 0, 1), comm=u.getComm())


def write_vec_state(u: PETSc.Vec, lam: float, path: str | os.PathLike) -> None:
    """Write (u, lam) to a PETSc binary file, atomically (`io.atomic_write`).

    Collective. The vector is stored in PETSc's global order, so reading it back into a vector
    with the same parallel layout (same number of ranks, same partition) restores it exactly.
    """
    comm = u.getComm().tompi4py()

    def write(tmp: pathlib.Path) -> None:
        viewer = PETSc.Viewer().createBinary(str(tmp), mode="w", comm=u.getComm())
        u.view(viewer)
        lam_vec = _lam_vec(u)
        if comm.rank == 0:
            lam_vec.setValue(0, lam)
        lam_vec.assemble()
        lam_vec.view(viewer)
        viewer.destroy()  # rank 0 has closed the file (and its .info) here
        lam_vec.destroy()
        if comm.rank == 0:  # PETSc's options file beside it: not needed to read the vectors
            pathlib.Path(str(tmp) + ".info").unlink(missing_ok=True)

    atomic_write(comm, path, write)


def read_vec_state(u: PETSc.Vec, path: str | os.PathLike) -> float:
    """Load the vector of a `write_vec_state` file into u (same layout); returns lam."""
    viewer = PETSc.Viewer().createBinary(str(path), mode="r", comm=u.getComm())
    u.load(viewer)
    comm = u.getComm().tompi4py()
    lam_vec = _lam_vec(u)
    lam_vec.load(viewer)
    lam = comm.bcast(float(lam_vec.getArray()[0]) if comm.rank == 0 else None, root=0)
    viewer.destroy()
    lam_vec.destroy()
    return lam
