"""PETSc linear algebra in one place: options under a prefix, KSPs, MUMPS LDL^T and inertia.

J, the Hessian of Pi, is symmetric and indefinite. MUMPS LDL^T (PETSc's Cholesky with MUMPS,
symmetric indefinite) factors it in about 0.4 x the time of LU (docs/PERFORMANCE.md); with
null-pivot detection (ICNTL(24) = 1) and the root node factored without ScaLAPACK
(ICNTL(13) = 1, needed in parallel) the same factor gives the inertia, from which the
stability count follows (docs/theory.md, "Stability"). :data:`MUMPS_LDLT` is that set of
options, written once.

:class:`MumpsFactor` says how that factor is stored: full rank in memory (the default),
Block Low-Rank (BLR, ICNTL(35) = 2, dropping tolerance CNTL(7); the default from
:data:`BLR_MIN_UNKNOWNS` unknowns, which is None: it won at no measured size) or out of core
(ICNTL(22) = 1: the factor is written to files, 0.17-0.28 of the memory).
Measured in docs/PERFORMANCE.md ("Memory of the direct solver").
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

__all__ = [
    "BLR_MIN_UNKNOWNS",
    "BLR_TOLERANCE",
    "MUMPS_LDLT",
    "MumpsFactor",
    "MumpsInertia",
    "clear_options",
    "create_ksp",
    "enlarge_workspace",
    "gives_inertia",
    "inertia",
    "push_options",
    "set_mumps_controls",
    "set_up",
]

MUMPS_LDLT: dict[str, Any] = {
    "ksp_type": "preonly",
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_24": 1,
    "mat_mumps_icntl_13": 1,
}


#: Unknowns from which :class:`MumpsFactor` uses BLR by default; None: never. BLR won per
#: Newton solve at no measured size (2.6e5 and 1e6 unknowns, 1 and 2 ranks; 1.1-1.3 x and
#: 1.8 x the full-rank solve time): its inexact Newton steps cost more iterations than its
#: cheaper factorisations save (docs/PERFORMANCE.md, "Memory of the direct solver").
BLR_MIN_UNKNOWNS: int | None = None
#: BLR's default dropping tolerance CNTL(7): the largest at which every measured inertia was
#: still exact, with a margin (docs/PERFORMANCE.md).
BLR_TOLERANCE = 1e-8

#: The out-of-core folder's key among the options (PETSc reads its own
#: ``mat_mumps_ooc_tmpdir`` only at the first factorisation, after the options are gone).
OOC_DIR = "mat_mumps_ooc_tmpdir"


@dataclass(frozen=True)
class MumpsFactor:
    """How MUMPS computes and stores the LDL^T factor (memory against time).

    Args:
        low_rank: Block Low-Rank factorisation (ICNTL(35) = 2): off-diagonal blocks of the
            fronts compressed to low rank up to ``low_rank_tolerance``; less memory and fewer
            flops, the factor of a matrix within about that relative distance of J. None
            (default): on from :data:`BLR_MIN_UNKNOWNS` unknowns (None: off).
        low_rank_tolerance: BLR dropping tolerance CNTL(7), in (0, 1e-2]. A BLR step is
            inexact to about this relative accuracy times J's conditioning: Newton then
            converges linearly at the end (the results are the residual's, unchanged), and
            the inertia is that of a perturbed J (exact as long as no eigenvalue is within
            the perturbation of zero: measured exact at the default, not a guarantee at a
            bifurcation point).
        out_of_core: write the factor to files (ICNTL(22) = 1): the memory falls to the
            active fronts; each solve reads the factor back.
        scratch_dir: folder of the out-of-core files (it must exist; default: the
            environment's MUMPS_OOC_TMPDIR, else /tmp). Set for the whole process.
        workspace_percent: ICNTL(14), the percentage by which MUMPS enlarges its estimated
            workspace (for delayed pivots); None: MUMPS's default.
    """

    low_rank: bool | None = None
    low_rank_tolerance: float = BLR_TOLERANCE
    out_of_core: bool = False
    scratch_dir: str | None = None
    workspace_percent: int | None = None

    def __post_init__(self):
        if self.low_rank not in (None, True, False):
            raise ValueError(f"MumpsFactor.low_rank must be True, False or None (automatic), "
                             f"not {self.low_rank!r}")
        tol = self.low_rank_tolerance
        if not isinstance(tol, (int, float)) or not 0.0 < tol <= 1e-2:
            raise ValueError(f"MumpsFactor.low_rank_tolerance must be a number in (0, 1e-2], "
                             f"not {tol!r} (above 1e-2 the factor no longer gives a usable "
                             f"Newton step)")
        if self.out_of_core not in (True, False):
            raise ValueError(f"MumpsFactor.out_of_core must be True or False, "
                             f"not {self.out_of_core!r}")
        if self.scratch_dir is not None:
            if not self.out_of_core:
                raise ValueError("MumpsFactor.scratch_dir is for out_of_core=True only")
            if not os.path.isdir(self.scratch_dir):
                raise ValueError(f"MumpsFactor.scratch_dir {self.scratch_dir!r} is not an "
                                 f"existing folder")
        pct = self.workspace_percent
        if pct is not None and (isinstance(pct, bool) or not isinstance(pct, int) or pct < 0):
            raise ValueError(f"MumpsFactor.workspace_percent must be an integer >= 0 or None, "
                             f"not {pct!r}")

    def uses_low_rank(self, unknowns: int) -> bool:
        """Whether a matrix of ``unknowns`` rows is factored with BLR."""
        if self.low_rank is None:
            return BLR_MIN_UNKNOWNS is not None and unknowns >= BLR_MIN_UNKNOWNS
        return self.low_rank

    def options(self, unknowns: int) -> dict[str, Any]:
        """The ``mat_mumps_*`` options for a matrix of ``unknowns`` rows."""
        out: dict[str, Any] = {}
        if self.uses_low_rank(unknowns):
            out |= {"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": self.low_rank_tolerance}
        if self.out_of_core:
            out["mat_mumps_icntl_22"] = 1
            if self.scratch_dir is not None:
                out[OOC_DIR] = self.scratch_dir
        if self.workspace_percent is not None:
            out["mat_mumps_icntl_14"] = self.workspace_percent
        return out


#: MUMPS errors (INFOG(1)) that a larger workspace relaxation ICNTL(14) cures: the integer and
#: real workspace of the factorisation (-8, -9) and of the solve (-11, -12, -14, -15), the MPI
#: send and receive buffers (-17, -20). In parallel the LDL^T's delayed pivots and MUMPS's
#: dynamic scheduling make the need vary between runs of the same matrix.
WORKSPACE_ERRORS = (-8, -9, -11, -12, -14, -15, -17, -20)
# The controls a factor made again must keep (this package's, and the ordering).
_KEPT_ICNTL = (7, 13, 14, 22, 24, 35)


def enlarge_workspace(ksp: PETSc.KSP, A: PETSc.Mat) -> bool:
    """If the KSP's MUMPS factorisation failed for want of workspace (:data:`WORKSPACE_ERRORS`),
    make its factor again with ICNTL(14) doubled (at least 50): the KSP is reset (MUMPS fixes
    the workspace at its analysis) and its controls are kept; the next set-up refactors (with
    a new analysis). Returns whether it did (the same on every rank: INFOG is global)."""
    pc = ksp.getPC()
    if pc.getType() not in ("lu", "cholesky") or pc.getFactorSolverType() != "mumps":
        return False
    F = pc.getFactorMatrix()
    if F.getMumpsInfog(1) not in WORKSPACE_ERRORS:
        return False
    controls = {f"mat_mumps_icntl_{i}": F.getMumpsIcntl(i) for i in _KEPT_ICNTL}
    controls["mat_mumps_cntl_7"] = F.getMumpsCntl(7)
    controls["mat_mumps_icntl_14"] = max(50, 2 * controls["mat_mumps_icntl_14"])
    db = PETSc.Options(ksp.getOptionsPrefix())
    for key, value in controls.items():  # PETSc reads the database again at the analysis
        if db.hasName(key):
            db[key] = value
    ksp.reset()
    ksp.setOperators(A)
    set_mumps_controls(ksp, A, controls)
    return True


def set_up(ksp: PETSc.KSP, A: PETSc.Mat, retries: int = 2) -> None:
    """``ksp.setUp()`` (the factorisation), made again with more workspace if it ran out
    (:func:`enlarge_workspace`, at most ``retries`` times)."""
    ksp.setUp()
    for _ in range(retries):
        if not enlarge_workspace(ksp, A):
            return
        ksp.setUp()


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
    if OOC_DIR in options:  # read by MUMPS at the factorisation when PETSc sets none
        os.environ["MUMPS_OOC_TMPDIR"] = str(options[OOC_DIR])
    controls = [(k, v) for k, v in options.items()
                if k.startswith(("mat_mumps_icntl_", "mat_mumps_cntl_"))]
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
            set_up(ksp, A)
    finally:
        clear_options(prefix, options)
    return ksp


def inertia(ksp: PETSc.KSP, J: PETSc.Mat) -> tuple[int, int, int]:
    """(negative, zero, positive) eigenvalue counts of the symmetric J from a MUMPS LDL^T KSP
    (refactored numerically for J's current values)."""
    J.setOption(PETSc.Mat.Option.SYMMETRIC, True)
    ksp.setOperators(J)
    set_up(ksp, J)
    if ksp.getPC().getFailedReason() != 0:
        raise RuntimeError(f"the MUMPS LDL^T factorisation for the inertia failed (INFOG(1) = "
                           f"{ksp.getPC().getFactorMatrix().getMumpsInfog(1)})")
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
