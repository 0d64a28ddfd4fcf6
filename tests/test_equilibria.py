"""Equilibria by deflation (issue 12): deflated Newton, the stable-state search that cannot miss
edge1's stable state (issue 10 item 2), deflated continuation on a problem with a known
disconnected diagram, mode signs independent of the partition, and buckling.py's fallbacks.

The known diagram: on the unit interval, ``-kappa u'' + f(u + lam, lam) = 0`` (Neumann) with
``f(s, lam) = s (s + 1) ((s - A)^2 + (lam - 1)^2 - R^2)``. Since ``kappa pi^2`` exceeds
``|f_s|`` on the solutions, every solution is constant, a root of f: the lines ``s = 0`` and
``s = -1`` for every lam, and an isola (a circle of radius R about ``(lam, s) = (1, A)``)
disconnected from both for ``|lam - 1| < R``. A constant root is unstable (one negative
eigenvalue, the constant mode) iff ``f_s < 0`` there.
"""

import math
import pathlib

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl

from fvk_dolfinx import cases
from fvk_dolfinx.analysis import deflated_continuation as dc
from fvk_dolfinx.analysis import equilibria as eq
from fvk_dolfinx.analysis.buckling import (
    buckled_state,
    critical_strength,
    fix_mode_sign,
    flat_state,
)
from fvk_dolfinx.continuation import read_vec_state, write_vec_state
from fvk_dolfinx.solvers import deflation
from fvk_dolfinx.solvers.la import MumpsInertia
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.state import evaluate

comm = MPI.COMM_WORLD
EDGE1 = pathlib.Path(__file__).parent.parent / "cases" / "edge1.toml"
A, R, KAPPA = 0.6, 0.4, 1.0


# ------------------------------------------------------------------------------------------------
# The problem with a known disconnected diagram
# ------------------------------------------------------------------------------------------------
def f_isola(s, lam):
    return s * (s + 1.0) * ((s - A) ** 2 + (lam - 1.0) ** 2 - R * R)


def exact_roots(lam: float) -> list[float]:
    """The constant solutions ``s`` (u = s - lam), ascending."""
    s = [0.0, -1.0]
    c = R * R - (lam - 1.0) ** 2
    if c > 0:
        s += [A - math.sqrt(c), A + math.sqrt(c)]
    return sorted(s)


def f_s(s, lam, eps=1e-7):
    return (f_isola(s + eps, lam) - f_isola(s - eps, lam)) / (2 * eps)


class IsolaProblem:
    """The continuation protocol (and Newton's workspace needs) on DOLFINx forms."""

    def __init__(self, comm, n: int = 8):
        self.comm = comm
        self.options_prefix = "isola_"
        self.petsc_options = {"ksp_type": "preonly", "pc_type": "lu",
                              "pc_factor_mat_solver_type": "mumps"}
        mesh = dolfinx.mesh.create_unit_interval(comm, n)
        self.V = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
        self._u = dolfinx.fem.Function(self.V)
        self._lam = dolfinx.fem.Constant(mesh, PETSc.ScalarType(0.0))
        u, v, du = self._u, ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        lam = ufl.variable(self._lam)
        F = (KAPPA * ufl.inner(ufl.grad(u), ufl.grad(v)) + f_isola(u + lam, lam) * v) * ufl.dx
        self._F = dolfinx.fem.form(F)
        self._J = dolfinx.fem.form(ufl.derivative(F, u, du))
        self._F_lam = dolfinx.fem.form(ufl.diff(f_isola(u + lam, lam), lam) * v * ufl.dx)
        self._mean = dolfinx.fem.form(u * ufl.dx)
        self._mass = dolfinx.fem.form(du * v * ufl.dx)
        self._inertia = MumpsInertia(comm, "isola_inertia_")

    def norm(self) -> deflation.DeflationNorm:
        M = dolfinx.fem.petsc.assemble_matrix(self._mass)
        M.assemble()
        return deflation.DeflationNorm(None, matrix=M)

    def create_state(self):
        x = self._u.x.petsc_vec.duplicate()
        x.zeroEntries()
        return x

    create_residual = create_state

    def create_jacobian(self):
        return dolfinx.fem.petsc.create_matrix(self._J)

    def _set(self, x, lam):
        x.copy(self._u.x.petsc_vec)
        self._u.x.scatter_forward()
        self._lam.value = lam

    def residual(self, x, lam, F):
        self._set(x, lam)
        with F.localForm() as fl:
            fl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(F, self._F)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def jacobian(self, x, lam, J):
        self._set(x, lam)
        J.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(J, self._J)
        J.assemble()

    def dF_dlam(self, x, lam, out):
        self._set(x, lam)
        with out.localForm() as o:
            o.set(0.0)
        dolfinx.fem.petsc.assemble_vector(out, self._F_lam)
        out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def functionals(self, x, lam):
        self._set(x, lam)
        return {"u_mean": self.comm.allreduce(dolfinx.fem.assemble_scalar(self._mean))}

    def stability(self, x, lam):
        J = self.create_jacobian()
        self.jacobian(x, lam, J)
        negative = self._inertia(J)[0]
        J.destroy()
        return negative

    def write_state(self, x, lam, path):
        write_vec_state(x, lam, path)

    def read_state(self, path):
        x = self.create_state()
        lam = read_vec_state(x, path)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return x, lam


def _mean(p, x, lam):
    return p.functionals(x, lam)["u_mean"]


def test_deflated_newton_finds_every_root_then_fails():
    """From one guess, deflating each root found: all four roots at lam = 1, each a genuine
    solution of F = 0 (the undeflated residual), then a failure (there is no fifth)."""
    p, lam = IsolaProblem(comm), 1.0
    d = deflation.Deflation(p, norm=p.norm())
    guess = p.create_state()
    guess.set(-0.5)
    found = []
    for _ in range(6):
        r = deflation.deflated_newton(p, guess, lam, d, max_it=40)
        if not r.converged:
            break
        F = p.create_residual()
        p.residual(r.x, lam, F)
        assert F.norm() < 1e-10 and r.residual == pytest.approx(F.norm())
        found.append(_mean(p, r.x, lam) + lam)
        d.add(r.x)
    assert not r.converged  # deflation leaves nothing else to converge to
    assert np.allclose(sorted(found), exact_roots(lam), atol=1e-8), found


def test_deflated_step_is_newtons_step_on_the_deflated_residual():
    """Sherman-Morrison: the step d solves G'(x) d = -G(x) for G = M F, so along d the deflated
    residual falls as (1 - eps) G to first order (checked against G(x + eps d))."""
    p, lam = IsolaProblem(comm), 1.0
    d = deflation.Deflation(p, norm=p.norm())
    for value in (0.0, -1.0):  # two known roots (s = 1 and s = 0)
        k = p.create_state()
        k.set(value)
        d.add(k)
    x = p.create_state()
    x.set(-0.3)
    with x.localForm() as loc:  # not constant: every component of the step matters
        loc.array[:] += 0.05 * np.sin(np.arange(len(loc.array)) + comm.rank)
    step = deflation.newton_direction(p, x, lam, d)
    F = p.create_residual()

    def G(y):
        p.residual(y, lam, F)
        out = F.copy()
        out.scale(d.factor(y))
        return out

    g0 = G(x)
    for eps in (1e-4, 1e-5):
        y = x.copy()
        y.axpy(eps, step)
        g = G(y)
        g.axpy(-(1.0 - eps), g0)
        assert g.norm() < 50 * eps**2 * g0.norm() + 1e-13, (eps, g.norm(), g0.norm())


def test_deflated_continuation_finds_the_isola_and_resumes(mpi_tmp_path):
    """Every branch at every strength of the grid, the isola included (it touches no branch
    known at the start), with the right stability counts; the second half is resumed from the
    files of a run over the first half."""
    p = IsolaProblem(comm)
    lams = [0.1 + 0.2 * i for i in range(10)]
    guess = p.create_state()
    guess.set(0.0)
    kw = dict(initial=[guess], norm=p.norm(), repeat=1)
    dc.deflated_continuation(p, lams[:5], mpi_tmp_path, "isola", **kw)
    res = dc.deflated_continuation(p, lams, mpi_tmp_path, "isola", resume=True, **kw)
    for lam in lams:
        points = res.solutions_at(lam)
        got = sorted(pt.functionals["u_mean"] + lam for _, pt in points)
        assert np.allclose(got, exact_roots(lam), atol=1e-7), (lam, got)
        for _, pt in points:
            s = pt.functionals["u_mean"] + lam
            assert pt.stability == int(f_s(s, lam) < 0), (lam, s)
    isola = [b for b in res.branches if 0.5 < b.born < 1.5]
    assert len(isola) == 2 and all(b.end == "fold" for b in isola)  # born at 0.7, end at 1.3
    assert [b.born for b in isola] == pytest.approx([0.7, 0.7])
    if comm.rank == 0:
        rows = res.csv_path.read_text().splitlines()
        assert rows[0].startswith("step,lam,branch,kind,stability,newton_its,soft_modes,u_mean")
        assert res.png_path.exists()


def test_deflated_continuation_resume_without_checkpoint_fails_on_every_rank(mpi_tmp_path):
    """Nothing to resume from: a ValueError naming the checkpoint on every rank (it is read on
    rank 0; under mpirun the other ranks used to wait for it forever)."""
    p = IsolaProblem(comm)
    guess = p.create_state()
    guess.set(0.0)
    with pytest.raises(ValueError, match=r"cannot resume from .*isola_checkpoint\.json"):
        dc.deflated_continuation(p, [0.1, 0.3], mpi_tmp_path, "isola", initial=[guess],
                                 norm=p.norm(), resume=True)


# ------------------------------------------------------------------------------------------------
# edge1: the stable state at every mesh size and Poisson ratio (issue 10 item 2)
# ------------------------------------------------------------------------------------------------
def edge1_plate(h: float, nu: float = 0.3, mesh_comm=comm):
    case = cases.load_case(EDGE1).with_h(h)
    case.material["nu"] = nu
    return cases.build_plate(case, cases.build_geometry(case, mesh_comm))


GRID = [(h, nu) for h in (0.05, 0.1, 0.2, 0.25, 0.3) for nu in (0.0, 0.3, 0.5)]
FAST = {(0.2, 0.3)}  # the reported failure (issue 10 item 2)


@pytest.mark.parametrize("h, nu", [pytest.param(
    h, nu, marks=() if (h, nu) in FAST else (pytest.mark.convergence,)) for h, nu in GRID])
def test_edge1_default_search_finds_the_stable_state(h, nu):
    """The default strategy (deflation) finds the stable buckled state where the heuristic
    search returned the unstable flat state (measured: h >= 0.2 for every nu, and h = 0.1 at
    nu = 0.5): stability 0, max|w| 0.129-0.137 (measured), below the flat state's Pi."""
    plate = edge1_plate(h, nu)
    state, info = cases.find_stable_state(plate)
    assert info["strategy"] == "deflation"
    assert state.stability == 0
    assert 0.12 < state.max_abs_deflection() < 0.145
    flat = [r for r in info["equilibria"] if r["start"] == "w = Phi = 0"]
    assert flat and flat[0]["stability"] > 0 and state.energies()["pi"] < flat[0]["pi"]
    F = plate.create_residual()
    plate.residual(state.u.x.petsc_vec, state.lam, F)
    assert F.norm() < 1e-8 * eq.residual_scale(plate, state.lam)


@pytest.mark.serial
def test_edge1_case_file_runs_to_the_stable_state(mpi_tmp_path):
    """`run cases/edge1.toml --h 0.2` (the reproduction of issue 10 item 2)."""
    summary = cases.run_case(EDGE1, comm, output=mpi_tmp_path / "edge1", quiet=True, h=0.2,
                             pictures=False, fields=False)
    assert summary["stability"] == 0
    assert summary["max_abs_w"] == pytest.approx(0.1306, abs=2e-3)  # measured 0.13056


def test_equilibria_of_edge1(mpi_tmp_path):
    """The set at h = 0.3 (8 Newton solves): pairs w, -w of one family, the flat state alone
    in its own, every state a genuine solution, none with a near-zero eigenvalue (issue 25
    item 4); the table as CSV and the contact sheet."""
    plate = edge1_plate(0.3)
    lam, u0 = plate.lam, plate.u.x.array.copy()
    res = eq.equilibria(plate, max_solves=8)
    assert plate.lam == lam and np.array_equal(plate.u.x.array, u0)  # left alone
    scale = eq.residual_scale(plate, lam)
    assert res.stable and res.found[-1].max_abs_w == 0.0  # the flat one: most unstable
    for e in res.found:
        assert e.residual < 1e-8 * scale
    fams = res.families()
    assert len(fams) == 3  # the flat state, two pairs w, -w (the families stay as they were)
    for e in res.found:  # no continuous symmetry: the softest eigenvalue is >= 3e-2 of the
        assert e.soft_modes == 0 and not e.orbit  # next (measured), no Goldstone flag
    for members in fams.values():
        if members[0].max_abs_w == 0.0:
            assert len(members) == 1
        else:  # w and -w
            assert len(members) % 2 == 0
            assert sorted(m.w_extreme for m in members) == pytest.approx(
                sorted(-m.w_extreme for m in members), rel=1e-8)
            assert len({m.stability for m in members}) == 1
    csv = res.write_csv(mpi_tmp_path / "edge1_equilibria.csv")
    sheet = res.contact_sheet(mpi_tmp_path / "edge1_equilibria.png")
    if comm.rank == 0:
        assert len(csv.read_text().splitlines()) == len(res.found) + 1
        assert sheet.stat().st_size > 0


# ------------------------------------------------------------------------------------------------
# Mode signs: the same on every partition (issue 10, "Also")
# ------------------------------------------------------------------------------------------------
def test_mode_sign_rule():
    """Peak positive where it is unique; for a mode odd under a mirror (tied peaks) the sign
    of its integral against the fixed generic function; f and -f end up the same."""
    plate = edge1_plate(0.3)
    V = plate.V[0][0]
    for expr in (lambda x: np.sin(np.pi * x[0] / 2) * x[1] - 0.3,  # unique peak
                 lambda x: x[0] - 1.0):  # odd about the centre line: peaks +-1 tie
        a, b = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
        a.interpolate(expr)
        b.interpolate(lambda x, e=expr: -e(x))
        fix_mode_sign(plate, a)
        fix_mode_sign(plate, b)
        assert np.allclose(a.x.array, b.x.array)
    c = dolfinx.fem.Function(V)
    c.interpolate(lambda x: -(x[0] - 1.0))
    fix_mode_sign(plate, c)
    # int (x - 1) g > 0 for g = 1 + x/2 + y + 3xy/4 + x^2/4 (x, y in [0, 2]): x - 1 is kept
    assert evaluate(c, [[2.0, 1.0]])[0] == pytest.approx(1.0, abs=1e-8)


def test_modes_and_branch_do_not_depend_on_the_partition():
    """Modes (pencil and reduced Hessian) and the stable branch found on this communicator
    against the same problem on one rank (COMM_SELF): the same functions, the same sign."""
    par, ser = edge1_plate(0.3), edge1_plate(0.3, mesh_comm=MPI.COMM_SELF)
    pts = [[0.3, 0.4], [1.3, 0.7], [0.6, 1.6], [1.7, 1.2], [1.0, 0.2]]
    bp, bs = critical_strength(par, nev=3), critical_strength(ser, nev=3)
    assert np.allclose(bp.strengths, bs.strengths, rtol=1e-8)
    for mp, ms in zip(bp.modes, bs.modes):
        assert np.allclose(evaluate(mp, pts), evaluate(ms, pts), atol=1e-6)
    fp, fs = flat_state(par, 1.0), flat_state(ser, 1.0)
    for (mu_p, mp), (mu_s, ms) in zip(eq.buckling_modes(par, fp, nev=2),
                                      eq.buckling_modes(ser, fs, nev=2)):
        assert mu_p == pytest.approx(mu_s, rel=1e-7)
        scale = np.max(np.abs(evaluate(ms, pts)))
        assert np.allclose(evaluate(mp, pts), evaluate(ms, pts), atol=1e-5 * scale)
    sp, _ = cases.find_stable_state(par)
    ss, _ = cases.find_stable_state(ser)
    assert sp.stability == ss.stability == 0
    assert np.allclose(sp.evaluate("deflection", pts), ss.evaluate("deflection", pts),
                       atol=1e-7)


# ------------------------------------------------------------------------------------------------
# buckling.py: flat_state leaves the plate alone, buckled_state's fallback (issue 10, 11 and 15)
# ------------------------------------------------------------------------------------------------
def test_flat_state_leaves_the_plate_alone():
    plate = edge1_plate(0.3)
    plate.u.x.array[:] = np.linspace(0.0, 1e-3, len(plate.u.x.array))
    plate.lam = 0.7
    before = plate.u.x.array.copy()
    flat = flat_state(plate, 1.0)
    assert plate.lam == 0.7 and np.array_equal(plate.u.x.array, before)
    assert flat.lam == 1.0 and flat.residual < 1e-10 and flat.max_abs_deflection() == 0.0


@pytest.mark.serial
def test_buckled_state_falls_back_to_a_continuation_in_the_strength():
    """With a Newton budget too small to reach the buckled state from the mode in one solve,
    the strength is raised step by step instead (and the log says so): the same state.
    Measured at h = 0.3: 5 Newton iterations from the mode at lam = 1, 4 nearer lam_c
    (lam_c + (1 - lam_c)/4 and closer), 3 for a strength step of 0.1; the budget is 4."""
    plate = edge1_plate(0.3)
    buck = critical_strength(plate, nev=1)
    (ref,) = buckled_state(plate, 1.0, buck, signs=(1,))
    lines = []
    with pytest.raises((NewtonError, RuntimeError)):  # no fallback: the small budget fails
        buckled_state(plate, 1.0, buck, signs=(1,), snes_options={"snes_max_it": 4},
                      fallback=False)
    (got,) = buckled_state(plate, 1.0, buck, signs=(1,), snes_options={"snes_max_it": 4},
                           log=lines.append)
    assert any("falling back to a continuation in the strength" in m for m in lines), lines
    assert got.lam == 1.0 and got.stability == ref.stability == 0
    assert got.energies()["pi"] == pytest.approx(ref.energies()["pi"], rel=1e-9)
    assert np.allclose(got.u.x.array, ref.u.x.array, atol=1e-7)


# ------------------------------------------------------------------------------------------------
# Deflated continuation of edge1, b in [0, 0.04]
# ------------------------------------------------------------------------------------------------
def test_deflated_continuation_of_edge1(mpi_tmp_path):
    """The flat branch with its bifurcations at the critical values of the buckling
    eigenproblem, and a pair w, -w of branches discovered at the first grid point past each
    (h = 0.3: four critical values below 0.04); the first pair is stable."""
    from fvk_dolfinx.defects import EdgeDislocation
    from fvk_dolfinx.geometry import paper_plate
    from fvk_dolfinx.material import Material
    from fvk_dolfinx.plate import FvKPlate

    geo = paper_plate(comm, "centre_point", 0.3)
    plate = FvKPlate(geo, Material(E=40.0, D=0.01, nu=0.3),
                     [EdgeDislocation("centre", (1.0, 0.0))],
                     pins=("bottom_left", "bottom_right", "top_left"), strength=0.0)
    critical = critical_strength(plate, nev=4).strengths
    lams = list(np.linspace(0.0, 0.04, 6))
    res = dc.deflated_continuation(plate, lams, mpi_tmp_path, "edge1")
    flat = res.branches[0]
    assert flat.how == "w = Phi = 0" and flat.active
    located = [p.lam for p in flat.points if p.kind == "bifurcation"]
    assert np.allclose(located, critical, rtol=1e-4), (located, critical)
    others = res.branches[1:]
    assert len(others) == 2 * len(critical)
    for i, lam_c in enumerate(critical):
        pair = others[2 * i: 2 * i + 2]
        born = min(v for v in lams if v > lam_c)
        assert [b.born for b in pair] == [born, born]
        ends = [b.points[-1] for b in pair]
        assert all(b.active and b.lam == lams[-1] for b in pair)
        assert ends[0].functionals["signed_w_max"] == pytest.approx(
            -ends[1].functionals["signed_w_max"], rel=1e-8)
        assert ends[0].stability == ends[1].stability == i  # mode i's pair: i unstable
