"""PETSc linear algebra in one place: options under a prefix, KSPs, MUMPS LDL^T and inertia.

J, the Hessian of Pi, is symmetric and indefinite. MUMPS LDL^T (PETSc's Cholesky with MUMPS,
symmetric indefinite) factors it in about 0.4 x the time of LU (docs/PERFORMANCE.md); with
null-pivot detection (ICNTL(24) = 1) and the root node factored without ScaLAPACK
(ICNTL(13) = 1, needed in parallel) the same factor gives the inertia, from which the
stability count follows (docs/theory.md, "Stability"). :data:`MUMPS_LDLT` is that set of
options, written once.
"""

from __future__ import annotations

from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

__all__ = [
    "MUMPS_LDLT",
    "MumpsInertia",
    "clear_options",
    "create_ksp",
    "gives_inertia",
    "inertia",
    "push_options",
    "set_mumps_controls",
]

MUMPS_LDLT: dict[str, Any] = {
    "ksp_type": "preonly",
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_24": 1,
    "mat_mumps_icntl_13": 1,
}


def gives_inertia(options: dict) -> bool:
    """Whether a KSP with these options factors by MUMPS LDL^T with a reliable inertia."""
    return all(str(options.get(k, "")) == str(v) for k, v in MUMPS_LDLT.items())


def push_options(prefix: str, options: dict[str, Any]) -> None:
    """Put options into PETSc's database under ``prefix`` (a value None is a flag)."""
    db = PETSc.Options(prefix)
    for key, value in options.items():
        db[key] = "" if value is None else value


def clear_options(prefix: str, options: dict[str, Any]) -> None:
    """Take the keys of ``options`` out of PETSc's database under ``prefix`` again."""
    db = PETSc.Options(prefix)
    for key in options:
        db.delValue(key)


def set_mumps_controls(ksp: PETSc.KSP, A: PETSc.Mat, options: dict) -> None:
    """Give the ``mat_mumps_icntl_N`` / ``mat_mumps_cntl_N`` of ``options`` to the KSP's factor.

    MUMPS reads its controls from the options database at the first factorisation, which may
    come long after the options were taken out again (:func:`create_ksp`); so they are set on
    the factor itself.
    """
    controls = [(k, v) for k, v in options.items() if k.startswith("mat_mumps_")]
    pc = ksp.getPC()
    if not controls or pc.getType() not in ("lu", "cholesky"):
        return
    ksp.setOperators(A)
    pc.setFactorSetUpSolverType()
    if pc.getFactorSolverType() != "mumps":
        return
    factor = pc.getFactorMatrix()
    for key, value in controls:
        kind, _, number = key[len("mat_mumps_"):].partition("_")
        if kind == "icntl":
            factor.setMumpsIcntl(int(number), int(value))
        elif kind == "cntl":
            factor.setMumpsCntl(int(number), float(value))


def create_ksp(comm: MPI.Comm, prefix: str, options: dict[str, Any],
               A: PETSc.Mat | None = None) -> PETSc.KSP:
    """A KSP configured from ``options`` under ``prefix`` (the same on every rank). With an
    operator ``A`` it is also set up (factored), with the MUMPS controls given to the factor.
    The options are removed from the database afterwards: nothing leaks to other solvers."""
    push_options(prefix, options)
    try:
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        if A is not None:
            ksp.setOperators(A)
        ksp.setFromOptions()
        if A is not None:
            set_mumps_controls(ksp, A, options)
            ksp.setUp()
    finally:
        clear_options(prefix, options)
    return ksp


def inertia(ksp: PETSc.KSP, J: PETSc.Mat) -> tuple[int, int, int]:
    """(negative, zero, positive) eigenvalue counts of the symmetric J from a MUMPS LDL^T KSP
    (refactored numerically for J's current values)."""
    J.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp.setOperators(J)
    ksp.setUp()
    return tuple(int(n) for n in ksp.getPC().getFactorMatrix().getInertia())


class MumpsInertia:
    """Inertia of symmetric matrices by MUMPS LDL^T, with a KSP kept between calls.

    Args:
        comm: communicator of the matrices.
        options_prefix: PETSc options prefix (the same on every rank).
        options: extra options under that prefix (added to :data:`MUMPS_LDLT`).
    """

    def __init__(self, comm: MPI.Comm, options_prefix: str, options: dict | None = None):
        # The options stay in the database under this (own) prefix: the KSP is reset after
        # each call and reads them again.
        self._options = MUMPS_LDLT | (options or {})
        push_options(options_prefix, self._options)
        self._ksp = PETSc.KSP().create(comm)
        self._ksp.setOptionsPrefix(options_prefix)
        self._ksp.setFromOptions()

    def __call__(self, J: PETSc.Mat) -> tuple[int, int, int]:
        """(negative, zero, positive) counts for the assembled symmetric matrix J."""
        counts = inertia(self._ksp, J)
        self._ksp.reset()  # release the factor (and the reference to J) until the next call
        self._ksp.setFromOptions()
        return counts

    def destroy(self) -> None:
        """Free the KSP."""
        self._ksp.destroy()
