"""The continuation engine on Bratu's problem (a fold) and a discrete Euler-buckling problem
(a pitchfork), serially and on 2 ranks."""

import csv
import math

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from bratu import BratuProblem

from fvk_dolfinx.continuation import (
    Continuation,
    ContinuationError,
    ContinuationProblem,
    Settings,
    read_vec_state,
    write_vec_state,
)
from fvk_dolfinx.solvers.la import MumpsInertia

BRATU_FOLD = 6.80812  # continuum value of the fold of Bratu's problem on the unit square
# Fold of the P2, 16 x 16 discretisation used below, as measured serially (the 2-rank pass must
# find the same value). Its error is 9e-5; P2 on 8 x 8 gives 6.80949, on 24 x 24 6.80814.
BRATU_FOLD_P2_16 = 6.8082115234


class BucklingProblem:
    """Euler buckling with a hardening spring, 1D, n interior nodes of a uniform grid on (0, 1):

        F(u, lam) = A u - lam B u + h u^3,

    A the P1 stiffness matrix, B the consistent mass matrix, u = 0 at both ends. u = 0 solves
    it for every lam; it loses stability at the smallest generalised eigenvalue of (A, B), where
    the symmetric pair of buckled branches +-u leaves it (a supercritical pitchfork, stable).
    Plain PETSc matrices, distributed by rows.
    """

    def __init__(self, comm: MPI.Comm, n: int = 40):
        self.comm, self.n, self.h = comm, n, 1.0 / (n + 1)
        self.options_prefix = "buckling_"
        self.A = self._tridiagonal(2.0 / self.h, -1.0 / self.h)
        self.B = self._tridiagonal(4.0 * self.h / 6.0, self.h / 6.0)
        self._inertia = MumpsInertia(comm, "buckling_inertia_")

    def _tridiagonal(self, diagonal: float, off: float) -> PETSc.Mat:
        M = PETSc.Mat().createAIJ([self.n, self.n], nnz=3, comm=self.comm)
        r0, r1 = M.getOwnershipRange()
        for i in range(r0, r1):
            M[i, i] = diagonal
            for j in (i - 1, i + 1):
                if 0 <= j < self.n:
                    M[i, j] = off
        M.assemble()
        return M

    def critical_value(self) -> float:
        """The smallest generalised eigenvalue of (A, B), by dense numpy (independently)."""
        n, h = self.n, self.h
        A = (2 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)) / h
        B = (4 * np.eye(n) + np.eye(n, k=1) + np.eye(n, k=-1)) * h / 6
        L = np.linalg.cholesky(B)
        Li = np.linalg.inv(L)
        return float(np.linalg.eigvalsh(Li @ A @ Li.T)[0])

    def create_state(self) -> PETSc.Vec:
        return self.A.createVecRight()

    def create_jacobian(self) -> PETSc.Mat:
        return self.A.duplicate(copy=True)

    def residual(self, u, lam, F) -> None:
        self.A.mult(u, F)
        Bu = F.duplicate()
        self.B.mult(u, Bu)
        F.axpy(-lam, Bu)
        F.array[:] += self.h * u.array_r**3
        Bu.destroy()

    def jacobian(self, u, lam, J) -> None:
        self.A.copy(J, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        J.axpy(-lam, self.B, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        d = u.duplicate()
        d.array[:] = 3.0 * self.h * u.array_r**2
        J.setDiagonal(d, addv=PETSc.InsertMode.ADD_VALUES)
        d.destroy()

    def dF_dlam(self, u, lam, out) -> None:
        self.B.mult(u, out)
        out.scale(-1.0)

    def functionals(self, u, lam) -> dict[str, float]:
        # The mean tells the two buckled branches apart (the first mode has one sign).
        return {"mean": self.h * u.sum(), "u_norm": math.sqrt(self.h * u.dot(u))}

    def stability(self, u, lam) -> int:
        J = self.create_jacobian()
        self.jacobian(u, lam, J)
        negative = self._inertia(J)[0]
        J.destroy()
        return negative

    def write_state(self, u, lam, path) -> None:
        write_vec_state(u, lam, path)

    def read_state(self, path):
        u = self.create_state()
        return u, read_vec_state(u, path)

    def destroy(self) -> None:
        for obj in (self.A, self.B, self._inertia):
            obj.destroy()


class WalledBratu(BratuProblem):
    """Bratu with a wrong Jacobian (10 times too stiff) beyond lam = wall: Newton cannot converge
    in its iterations there."""

    wall = 2.7

    def jacobian(self, u, lam, J) -> None:
        super().jacobian(u, lam, J)
        if lam > self.wall:
            J.scale(10.0)


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _residual(problem, u, lam) -> float:
    F = problem.create_state()
    problem.residual(u, lam, F)
    norm = F.norm()
    F.destroy()
    return norm


def _bratu_settings(**kwargs) -> Settings:
    return Settings(ds=0.5, ds_max=2.0, **kwargs)


def test_protocol_and_inertia(comm):
    """The test problems satisfy the Protocol; MUMPS inertia matches numpy on a 1D matrix."""
    problem = BucklingProblem(comm, n=30)
    assert isinstance(problem, ContinuationProblem)
    u = problem.create_state()
    u.set(0.0)
    lam = 1.5 * problem.critical_value() * 9  # between the 3rd and 4th eigenvalue (~k^2)
    J = problem.create_jacobian()
    problem.jacobian(u, lam, J)
    n, h = problem.n, problem.h
    A = (2 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)) / h
    B = (4 * np.eye(n) + np.eye(n, k=1) + np.eye(n, k=-1)) * h / 6
    expected = int((np.linalg.eigvalsh(A - lam * B) < 0).sum())
    assert expected == 3
    assert problem._inertia(J) == (expected, 0, n - expected)
    J.destroy()
    u.destroy()
    problem.destroy()


def test_bratu_fold(comm, mpi_tmp_path):
    """Bratu 2D, P2 on 16 x 16: the path goes round the fold at lam* = 6.808 (3 digits)."""
    problem = BratuProblem(comm, n=16, degree=2)
    cont = Continuation(problem, mpi_tmp_path, "bratu", _bratu_settings(), verbosity=0)
    u0 = problem.create_state()
    result = cont.run(u0, 0.0, max_steps=16)
    assert result.status == "max_steps"
    assert len(result.folds) == 1 and not result.bifurcations
    fold = result.folds[0]
    assert abs(fold.lam - BRATU_FOLD) < 5e-4  # 6.808 to 3 digits
    assert abs(fold.lam - BRATU_FOLD_P2_16) < 1e-7  # the same on 1 and 2 ranks
    assert abs(fold.tangent_lam) < 1e-6 and fold.bracket < 1e-4
    i = result.points.index(fold)
    before, after = result.points[1:i], result.points[i + 1 :]
    assert all(p.stability == 0 for p in before) and all(p.stability == 1 for p in after)
    assert all(p.lam < fold.lam for p in result.points if p is not fold)
    lams = [p.lam for p in after]
    assert all(b < a for a, b in zip(lams[:-1], lams[1:], strict=True))  # lam decreases
    assert after[-1].functionals["u_max"] > fold.functionals["u_max"]  # on the upper branch
    assert _residual(problem, result.u, result.lam) < 1e-9
    assert len(_rows(result.csv_path)) == len(result.points)
    assert result.png_path.exists()
    result.destroy()
    u0.destroy()
    cont.destroy()
    problem.destroy()


def test_target_landing(comm, mpi_tmp_path):
    """A target value is landed on exactly (final natural-parameter step)."""
    problem = BratuProblem(comm, n=8, degree=2)
    cont = Continuation(problem, mpi_tmp_path, "target", _bratu_settings(), verbosity=0)
    u0 = problem.create_state()
    result = cont.run(u0, 0.0, lam_target=2.0)
    assert result.status == "target"
    assert result.points[-1].kind == "target" and result.lam == 2.0
    assert result.points[-2].lam < 2.0
    assert _residual(problem, result.u, 2.0) < 1e-9
    result.destroy()
    u0.destroy()
    cont.destroy()
    problem.destroy()


def test_pitchfork_and_branch_switching(comm, mpi_tmp_path):
    """The bifurcation off u = 0 is found at the numpy critical value; both branches are
    found by switching and are stable mirror images."""
    problem = BucklingProblem(comm, n=40)
    lam_c = problem.critical_value()
    settings = Settings(ds=1.0, ds_max=2.0)
    cont = Continuation(problem, mpi_tmp_path, "trivial", settings, verbosity=0)
    u0 = problem.create_state()
    u0.set(0.0)
    trivial = cont.run(u0, 0.0, lam_target=15.0)
    assert trivial.status == "target" and len(trivial.bifurcations) == 1
    bif = trivial.bifurcations[0]
    assert abs(bif.lam - lam_c) / lam_c < 1e-5  # asked: 1e-3
    assert abs(bif.eigenvalue) < 1e-3 * lam_c * problem.h  # J's eigenvalues scale as lam h
    assert [p.stability for p in trivial.points if p.kind == "regular"][0] == 0
    assert trivial.points[-1].stability == 1  # the flat state is unstable beyond lam_c

    finals = []
    for sign in (1, -1):
        start = cont.switch_branch(bif, sign, ds=0.2)
        branch_cont = Continuation(problem, mpi_tmp_path, f"branch{sign:+d}", settings, verbosity=0)
        branch = branch_cont.run(start=start, lam_target=15.0)
        assert branch.status == "target" and not branch.bifurcations and not branch.folds
        on_branch = [p for p in branch.points if p.kind != "start"]
        assert all(p.stability == 0 for p in on_branch)
        assert all(p.lam > lam_c for p in on_branch)  # supercritical
        assert all(p.functionals["u_norm"] > 0.01 for p in on_branch)  # not the flat state
        assert _residual(problem, branch.u, 15.0) < 1e-9
        finals.append(branch.u.copy())
        branch.destroy()
        branch_cont.destroy()
        for v in (start.u, start.tangent_u):
            v.destroy()
    difference = finals[0].copy()
    difference.axpy(1.0, finals[1])  # u+ = -u-
    assert difference.norm() < 1e-8 * finals[0].norm()
    assert finals[0].norm() > 0.1
    for v in finals + [difference, u0]:
        v.destroy()
    trivial.destroy()
    cont.destroy()
    problem.destroy()


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize("how", ["callback", "max_steps"])
def test_resume_after_interruption(comm, mpi_tmp_path, how):
    """An interrupted run resumed from its files ends where an uninterrupted one does, and its
    CSV has the same rows (a row appended after the last checkpoint is dropped, not doubled)."""
    problem = BratuProblem(comm, n=8, degree=2)
    u0 = problem.create_state()
    steps, stop_at = 16, 7

    full_cont = Continuation(problem, mpi_tmp_path, "full", _bratu_settings(), verbosity=0)
    full = full_cont.run(u0, 0.0, max_steps=steps)

    def interrupt(point, result):
        if point.step == stop_at:
            raise _Interrupt

    cont = Continuation(problem, mpi_tmp_path, "cut", _bratu_settings(), verbosity=0,
                        callback=interrupt if how == "callback" else None)  # fmt: skip
    if how == "callback":
        with pytest.raises(_Interrupt):
            cont.run(u0, 0.0, max_steps=steps)
    else:
        cont.run(u0, 0.0, max_steps=stop_at).destroy()
    # A kill between the CSV append and the checkpoint leaves one row too many.
    if comm.rank == 0:
        with open(cont.csv_path) as f:
            last = f.readlines()[-1]
        with open(cont.csv_path, "a") as f:
            f.write(last)
    comm.barrier()

    resumed = Continuation(problem, mpi_tmp_path, "cut", _bratu_settings(), verbosity=0)
    result = resumed.resume(max_steps=steps)
    assert result.status == "max_steps"
    assert abs(result.lam - full.lam) < 1e-10
    diff = result.u.copy()
    diff.axpy(-1.0, full.u)
    assert diff.norm() < 1e-9 * full.u.norm()
    full_rows, rows = _rows(full.csv_path), _rows(result.csv_path)
    assert len(rows) == len(full_rows) == len(result.points)
    assert [r["step"] for r in rows] == [r["step"] for r in full_rows]
    assert [r["kind"] for r in rows] == [r["kind"] for r in full_rows]
    assert np.allclose([float(r["lam"]) for r in rows], [float(r["lam"]) for r in full_rows],
                       rtol=1e-10, atol=1e-12)  # fmt: skip
    assert len(result.folds) == 1
    for obj in (diff, u0):
        obj.destroy()
    for obj in (result, full, resumed, full_cont, cont, problem):
        obj.destroy()


def test_corrector_failure(comm, mpi_tmp_path):
    """A corrector that cannot converge raises an error saying where; the files stay good."""
    problem = WalledBratu(comm, n=8, degree=2)
    settings = Settings(ds=0.5, ds_min=0.25, ds_max=0.5, max_its=8)
    cont = Continuation(problem, mpi_tmp_path, "wall", settings, verbosity=0)
    u0 = problem.create_state()
    with pytest.raises(ContinuationError, match=r"lam = 2\.4.*ds = 0\.25") as info:
        cont.run(u0, 0.0, lam_target=6.0)
    error = info.value
    assert error.ds == 0.25 and 2.4 < error.lam < problem.wall and error.residual > 0
    rows = _rows(cont.csv_path)
    assert len(rows) == len(error.result.points) == 6  # start + 5 steps
    assert float(rows[-1]["lam"]) == error.lam
    checkpoint = cont.comm.bcast(cont._read_json() if comm.rank == 0 else None)
    u, lam = problem.read_state(str(mpi_tmp_path / checkpoint["state"]))
    assert lam == error.lam
    u.axpy(-1.0, error.result.u)
    assert u.norm() == 0.0
    assert cont.png_path.exists()
    for obj in (u, u0, error.result, cont, problem):
        obj.destroy()
