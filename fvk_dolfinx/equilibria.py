"""Equilibria of a plate: deflation, the stable-state search, deflated continuation (issue 12).

- :func:`deflated_newton` (with :class:`Deflation`, :class:`DeflationNorm`): Newton on the
  deflated residual of Farrell, Birkisson & Funke (2015), one factorisation of J per iteration
  (Sherman-Morrison), converging to solutions of F = 0 other than the known ones;
- :func:`equilibria`: every equilibrium reachable from the flat state, its buckling modes and
  the typical shapes, with stability count, energy, max|w| and symmetry family; table (CSV)
  and contact sheet;
- :func:`find_stable_state`: the stable-state search of the case runner; strategy
  ``"deflation"`` (the default) is :func:`equilibria` stopped at the first stable state, the
  others are the earlier heuristics;
- :func:`deflated_continuation`: the bifurcation diagram over a strength range, each branch
  continued by :class:`fvk_dolfinx.continuation.Continuation`, new ones (isolas too) found by
  deflation at every grid point; resumable;
- :func:`buckling_modes`: unstable directions of a state (Schur complement of the Phi block).

:mod:`fvk_dolfinx.cases` re-exports the search and the modes. Method and measurements:
docs/EQUILIBRIA.md.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx.buckling import _bounding_box, fix_mode_sign
from fvk_dolfinx.utils import on_root

__all__ = [
    "STRATEGIES",
    "Branch",
    "DeflatedContinuationResult",
    "Deflation",
    "DeflationNorm",
    "Equilibrium",
    "EquilibriaResult",
    "NewtonResult",
    "buckling_mode",
    "buckling_modes",
    "default_amplitudes",
    "deflated_continuation",
    "deflated_newton",
    "equilibria",
    "find_stable_state",
    "newton_direction",
    "is_w_symmetric",
    "plate_scales",
    "residual_scale",
]


# --- looking for a stable state ------------------------------------------------------------------


def _deflection_dofs(plate) -> tuple[Any, np.ndarray, int]:
    V0, dofs = plate.V[0]
    return V0, np.asarray(dofs), V0.dofmap.index_map.size_local


class _SchurInverse:
    """PETSc shell: ``y = (J^{-1})_ww x``, the inverse of the Schur complement of the Phi block
    (one MUMPS factorisation of the full Hessian J, one solve per product)."""

    def __init__(self, ksp: PETSc.KSP, J: PETSc.Mat, iset: PETSc.IS):
        self.ksp, self.iset = ksp, iset
        self.b, self.z = J.createVecRight(), J.createVecRight()

    def mult(self, _mat, x, y):
        self.b.set(0.0)
        sub = self.b.getSubVector(self.iset)
        x.copy(sub)
        self.b.restoreSubVector(self.iset, sub)
        self.ksp.solve(self.b, self.z)
        sub = self.z.getSubVector(self.iset)
        sub.copy(y)
        self.z.restoreSubVector(self.iset, sub)

    def free(self):
        self.b.destroy()
        self.z.destroy()


def buckling_modes(plate, state, nev: int | None = None) -> list[tuple[float, fem.Function]]:
    """The unstable directions of ``state``: eigenpairs of the Schur complement
    ``S = J_ww - J_wPhi J_PhiPhi^{-1} J_Phiw`` of the Hessian, lowest first (collective).

    The Hessian is a saddle (negative definite in Phi); by inertia additivity its extra
    negative eigenvalues (``state.stability``) are those of S, the Hessian of the energy
    reduced to w. On the flat state ``J_wPhi = 0`` and S is the w-block. S is not formed:
    SLEPc (Krylov-Schur) works on ``S^{-1} = (J^{-1})_ww``, one MUMPS factorisation of J, whose
    most negative eigenvalues ``1/mu`` are S's negative eigenvalues ``mu`` (all of them when
    ``nev`` is the stability count). For a stable state the softest modes (smallest
    ``mu > 0``) are returned instead.

    Args:
        plate: The :class:`~fvk_dolfinx.plate.FvKPlate`.
        state: Its :class:`~fvk_dolfinx.state.FvKState`.
        nev: How many eigenpairs (default: the number of unstable directions, at least 1).

    Returns:
        ``[(mu, w as a Function of the deflection space), ...]`` sorted by ``mu``.
    """
    from slepc4py import SLEPc

    comm = plate.comm
    k = state.stability
    nev = max(k, 1) if nev is None else nev
    J = plate.create_jacobian()
    plate.jacobian(state.u.x.petsc_vec, state.lam, J)
    V0, dofs, n0 = _deflection_dofs(plate)
    imap = plate.W.dofmap.index_map
    owned = dofs[:n0].astype(np.int32)
    if np.any(owned >= imap.size_local):
        raise RuntimeError("owned deflection dofs map to ghost dofs of the mixed space")
    iset = PETSc.IS().createGeneral(imap.local_to_global(owned).astype(PETSc.IntType), comm=comm)
    ksp = plate.create_ksp(J, "mode_")  # the plate's MUMPS factorisation (LDL^T), solves only
    ctx = _SchurInverse(ksp, J, iset)
    n_global = iset.getSizes()[1]
    op = PETSc.Mat().createPython(((n0, n_global), (n0, n_global)), ctx, comm=comm)
    op.setUp()
    eps = SLEPc.EPS().create(comm)
    eps.setOptionsPrefix(plate.options_prefix + "mode_")
    eps.setOperators(op)
    eps.setProblemType(SLEPc.EPS.ProblemType.HEP)
    eps.setDimensions(nev=nev)
    eps.setWhichEigenpairs(SLEPc.EPS.Which.SMALLEST_REAL if k > 0
                           else SLEPc.EPS.Which.LARGEST_REAL)
    eps.setTolerances(tol=1e-8, max_it=500)
    eps.setFromOptions()
    eps.solve()
    out = []
    x = op.createVecRight()
    for i in range(min(eps.getConverged(), nev)):
        theta = eps.getEigenpair(i, x).real
        f = fem.Function(V0, name="mode")
        f.x.array[:n0] = x.array_r
        f.x.scatter_forward()
        fix_mode_sign(plate, f)  # SLEPc's sign depends on the partition
        out.append((1.0 / theta if theta != 0 else math.inf, f))
    for obj in (x, eps, op, ksp, J, iset):
        obj.destroy()
    ctx.free()
    return sorted(out, key=lambda p: p[0])


def buckling_mode(plate, state) -> tuple[float, fem.Function]:
    """The lowest eigenpair of the reduced Hessian (in w) at ``state`` (see
    :func:`buckling_modes`); a negative eigenvalue means ``state`` is unstable along it."""
    modes = buckling_modes(plate, state)
    if not modes:
        raise RuntimeError("SLEPc found no eigenpair of the reduced Hessian")
    return modes[0]


def _perturbed(plate, state, shape: fem.Function, amplitude: float) -> fem.Function:
    """``state.u`` with ``amplitude * shape / max|shape|`` added to w."""
    _, dofs, _ = _deflection_dofs(plate)
    peak = plate.comm.allreduce(float(np.max(np.abs(shape.x.array), initial=0.0)), op=MPI.MAX)
    u = state.u.copy()
    if peak > 0:
        u.x.array[dofs] += (amplitude / peak) * shape.x.array
    return u


def _bump(plate, site, width: float):
    xy = plate.site(site)
    return lambda x: np.exp(-((x[0] - xy[0]) ** 2 + (x[1] - xy[1]) ** 2) / width**2)


def find_stable_state(plate, *, initial: str = "deflation", amplitude: float | None = None,
                      bump_site: Any = None, bump_width: float = 0.3, rounds: int = 3,
                      ramp_steps: int = 8, snes_options: dict | None = None,
                      exhaustive: bool = False, log: Callable[[str], None] | None = None):
    """Look for a stable equilibrium: Newton from the flat state, then down unstable modes.

    0. ``initial = "deflation"`` (the default): :func:`equilibria` with ``stop_at_stable``:
       Newton from the flat state, then deflated Newton from it plus each unstable mode times
       each amplitude of :func:`default_amplitudes` (and ``amplitude``, if given), then from
       the typical shapes, then down the unstable modes of each unstable state found. Every
       state found is deflated, so a perturbed start cannot fall back to it (the failure of
       the heuristic search on the paper's edge1 at h >= 0.2). If none is stable, the least
       unstable of lowest Pi is returned. The strategies below are the earlier heuristics.

    1. Newton from ``w = Phi = 0`` (``initial = "flat"`` stops here), or from a Gaussian bump
       of height ``amplitude`` at ``bump_site`` (``initial = "bump"``, then the search).
    2. The search, while the state is unstable (at most ``rounds`` times): take its unstable
       eigenmodes of the w-block of the Hessian (:func:`buckling_modes`), perturb the state
       along each, both signs, by ``amplitude`` (max norm), and run Newton; keep the stable
       result of lowest energy Pi, or else the least unstable of lowest Pi, and go on from it.
       Unless ``exhaustive``, a round stops at its first stable result; from ``w = 0`` of a
       problem symmetric under ``w -> -w`` (:func:`is_w_symmetric`) only the + sign is tried
       (the - sign gives the mirror image).
    3. ``initial = "shapes"``: Newton from ``Phi = 0`` and a set of typical buckled shapes
       about ``bump_site`` (saddle, cone, cap, cone with a saddle far field, both signs;
       height ``amplitude``, best about the expected deflection, 0.5 for the paper's
       disclinations); keep the stable result of
       lowest Pi, then the search from it if none is stable. Far above threshold this beats
       small perturbations of the flat state, whose compressed Airy field sends Newton to
       unstable stationary points (measured: all 22 disclination-growth cases at h = 0.2).
    4. ``initial = "ramp"``: for sources far above their buckling threshold (the paper's
       disclinations: the flat state has tens of unstable directions, and a small
       perturbation of it lands on unstable stationary points) the strength goes up in
       ``ramp_steps`` equal steps to the plate's strength; at each step Newton starts from the
       previous state; the search runs while the state is still flat and unstable, and once
       more at the end if the final state is unstable. Close to the threshold the buckling
       mode is the softest unstable one, and the buckled branch is then followed.

    Args:
        plate: The :class:`~fvk_dolfinx.plate.FvKPlate` (its state is overwritten; its
            strength is restored at the end).
        initial: "deflation", "search", "flat", "bump", "shapes" or "ramp".
        amplitude: Size of the perturbations (a length, like w); default 0.05 for the
            heuristics, and for "deflation" one more rung of its ladder.
        bump_site, bump_width: Where and how wide the bump is (and the centre of the typical
            shapes); None: the point "centre" if the geometry has one, else the bounding-box
            centre.
        rounds: Largest number of search rounds (per ramp step).
        ramp_steps: Steps of the ramp.
        snes_options: Overrides of the Newton options.
        exhaustive: Try every mode and sign of a round even after a stable result.
        log: Called with progress lines (on every rank; print on rank 0 only).

    Returns:
        ``(state, info)``: the best state found and ``{"flat_stability", "rounds",
        "newton_solves", "newton_iterations", "failed_solves", "eigenvalues"}``.
    """
    from fvk_dolfinx.newton import NewtonError

    if initial not in STRATEGIES:
        raise ValueError(f"initial = {initial!r} is not allowed; use one of "
                         f"{', '.join(STRATEGIES)}")
    log = log or (lambda _m: None)
    if bump_site is None:  # (the case runner passes None when the case file names no site)
        points = getattr(plate.geometry, "points", {})
        bump_site = "centre" if "centre" in points else tuple(0.5 * sum(_bounding_box(plate)))
    if initial == "deflation":
        return _deflation_search(plate, amplitude, bump_site, snes_options, exhaustive, log)
    info = {"flat_stability": None, "rounds": 0, "newton_solves": 0, "newton_iterations": 0,
            "failed_solves": 0, "eigenvalues": [], "strategy": initial}
    amplitude = 0.05 if amplitude is None else amplitude
    plate.u.x.array[:] = 0.0
    symmetric = is_w_symmetric(plate)
    target = plate.lam

    def attempt(u0: fem.Function | None, perturbation=None):
        info["newton_solves"] += 1
        try:
            s = plate.solve(u0, perturbation=perturbation, amplitude=amplitude,
                            snes_options=snes_options)
        except NewtonError as e:
            info["failed_solves"] += 1
            info["newton_iterations"] += e.iterations
            return None
        info["newton_iterations"] += s.iterations
        return s

    def descend(state):
        for r in range(rounds):
            if state.stability == 0:
                break
            info["rounds"] += 1
            k = state.stability
            modes = [m for m in buckling_modes(plate, state, nev=min(k, 3)) if m[0] < 0]
            info["eigenvalues"].append([m[0] for m in modes])
            if not modes:
                log("search: no negative eigenvalue of the reduced Hessian found; stopping")
                break
            best = None
            # From w = 0 of a problem symmetric under w -> -w, +mode and -mode mirror each other.
            mirrored = symmetric and state.max_abs_deflection() == 0.0
            for i, (value, shape) in enumerate(modes):
                for sign in (1.0,) if mirrored else (1.0, -1.0):
                    s = attempt(_perturbed(plate, state, shape, sign * amplitude))
                    if s is None:
                        continue
                    pi = s.energies()["pi"]
                    log(f"search round {r + 1}: mode {i} (eigenvalue {value:.3e}) x {sign:+.0f}: "
                        f"unstable directions {s.stability}, Pi = {pi:.6g}, max|w| = "
                        f"{s.max_abs_deflection():.4g}")
                    best = s if best is None else _better(s, best)
                    if best.stability == 0 and not exhaustive:
                        break
                if best is not None and best.stability == 0 and not exhaustive:
                    break
            if best is None:
                log("search: every perturbed Newton solve failed; stopping")
                break
            state = _better(best, state) if best.stability >= state.stability else best
        return state

    zero = plate.u.copy()
    if initial == "ramp":
        lams = [target * (i + 1) / ramp_steps for i in range(ramp_steps)]
        plate.lam = lams[0]
    state = attempt(zero)
    if state is None and initial != "shapes":
        plate.lam = target
        raise RuntimeError("Newton does not converge from the flat state w = Phi = 0")
    if state is not None:
        info["flat_stability"] = state.stability
        log(f"flat start{f' at strength {plate.lam:.4g}' if initial == 'ramp' else ''}: "
            f"{state.iterations} Newton iterations, max|w| = {state.max_abs_deflection():.4g}, "
            f"unstable directions: {state.stability}")
    if initial == "bump":
        bumped = attempt(zero, _bump(plate, bump_site, bump_width))
        if bumped is not None:
            log(f"bump start: max|w| = {bumped.max_abs_deflection():.4g}, unstable "
                f"directions: {bumped.stability}")
            state = _better(bumped, state)
    if initial == "ramp":
        state = descend(state)
        for lam in lams[1:]:
            plate.lam = lam
            nxt = attempt(state.u)
            if nxt is None:  # a smaller step from the last good state
                plate.lam = 0.5 * (lam + state.lam)
                mid = attempt(state.u)
                plate.lam = lam
                nxt = attempt(mid.u) if mid is not None else None
            if nxt is None:
                log(f"ramp: Newton fails at strength {lam:.4g}; stopping at {state.lam:.4g}")
                break
            # Search only to leave the flat branch; on a buckled branch, Newton follows it.
            off_flat = nxt.max_abs_deflection() > 0.0
            state = descend(nxt) if nxt.stability and not off_flat else nxt
            log(f"ramp: strength {lam:.4g}: max|w| = {state.max_abs_deflection():.4g}, "
                f"unstable directions {state.stability}")
        if state.stability:
            state = descend(state)
        if abs(state.lam - target) > 1e-12 * max(1.0, abs(target)):
            log(f"warning: the ramp stopped at strength {state.lam:.4g} < {target:.4g}")
    elif initial == "shapes":
        for name, shape in _typical_shapes(plate, bump_site).items():
            if symmetric and name.endswith("-"):
                continue  # the mirror image of the "+" shape's result
            s = attempt(zero, shape)
            if s is None:
                continue
            log(f"shape {name}: unstable directions {s.stability}, Pi = {s.energies()['pi']:.6g}, "
                f"max|w| = {s.max_abs_deflection():.4g}")
            state = s if state is None else _better(s, state)
        if state is None:
            plate.lam = target
            raise RuntimeError("Newton converges neither from w = Phi = 0 nor from any of the "
                               "typical shapes; try initial = \"ramp\"")
        state = descend(state)
    elif initial != "flat":
        state = descend(state)
    if state.stability != 0:
        log(f"warning: no stable state found; returning one with {state.stability} unstable "
            "directions")
    # Leave the plate holding the returned state (what the summary reads).
    plate.u.x.array[:] = state.u.x.array
    plate.lam = state.lam
    return state, info


STRATEGIES = ("deflation", "search", "flat", "bump", "shapes", "ramp")


def _deflation_search(plate, amplitude, site, snes_options, exhaustive, log):
    """``find_stable_state(initial="deflation")``; returns (state, info)."""
    amplitudes = None  # the pitchfork estimates, then default_amplitudes
    if amplitude is not None:
        amplitudes = tuple(sorted(set(default_amplitudes(plate)) | {float(amplitude)}))
    max_it = int((snes_options or {}).get("snes_max_it", 30))
    res = equilibria(plate, amplitudes=amplitudes, shapes_site=site,
                     stop_at_stable=not exhaustive, max_it=max_it, log=log)
    if not res.found:
        raise RuntimeError("Newton converges neither from w = Phi = 0 nor from any perturbation "
                           "of it or typical shape; try initial = \"ramp\"")
    flat = [e for e in res.found if e.start == "w = Phi = 0"]
    best = res.found[0]
    info = {"flat_stability": flat[0].stability if flat else None, "rounds": 0,
            "newton_solves": res.newton_solves, "newton_iterations": res.newton_iterations,
            "failed_solves": res.failed_solves, "eigenvalues": [], "strategy": "deflation",
            "equilibria": res.table(),
            "amplitudes": list(amplitudes) if amplitudes else "pitchfork estimates, then "
            + ", ".join(f"{a:.3g}" for a in default_amplitudes(plate))}
    if best.stability != 0:
        log(f"warning: no stable state found; returning one with {best.stability} unstable "
            "directions")
    state = best.state
    plate.u.x.array[:] = state.u.x.array
    plate.lam = state.lam
    return state, info


def _typical_shapes(plate, site) -> dict:
    """Saddle, cone, cap and cone with a saddle far field about a site, both signs."""
    o = plate.site(site)
    x = plate.mesh.geometry.x
    radius = plate.comm.allreduce(float(np.max(np.hypot(x[:, 0] - o[0], x[:, 1] - o[1]),
                                                initial=0.0)), op=MPI.MAX)

    def r(p):
        return np.hypot(p[0] - o[0], p[1] - o[1])

    def saddle(p):
        return (p[0] - o[0]) ** 2 - (p[1] - o[1]) ** 2

    def cone(p):
        return np.sqrt(2.0) * radius - r(p)

    base = {
        "saddle": saddle,
        "cone": cone,
        "cap": lambda p: radius**2 - r(p) ** 2,
        # A cone at the core with a saddle far field: a positive disclination screened by
        # Lap Q > 0 (disclgrowth2_i) is stable only there (measured at h = 0.2).
        "cone-saddle": lambda p: cone(p) + 0.5 * saddle(p),
    }
    shapes = {}
    for name, f in base.items():
        shapes[name + "+"] = f
        shapes[name + "-"] = lambda p, f=f: -f(p)
    return shapes


def is_w_symmetric(plate) -> bool:
    """Whether w -> -w maps solutions to solutions: no bending source (bending growth, fold
    or dislocation lines, Omega_p, reference shape) among the plate's defects."""
    from fvk_dolfinx import defects as df

    for d in plate.defects:
        if isinstance(d, df.BendingGrowth | df.FoldLine | df.ReferenceShape):
            return False
        if isinstance(d, df.PlasticDensities) and d.Omega_p is not None:
            return False
    return True


def _better(a, b):
    """The preferred of two states: fewer unstable directions, then lower Pi."""
    ka, kb = a.stability, b.stability
    if ka != kb:
        return a if ka < kb else b
    return a if a.energies()["pi"] <= b.energies()["pi"] else b


# --- deflation ------------------------------------------------------------------------------------
# Farrell, Birkisson & Funke (SIAM J. Sci. Comput. 37, 2015): with known solutions u_1..u_n,
# Newton on G(u) = M(u) F(u), M(u) = prod_i (||u - u_i||^-p + shift), cannot converge to a u_i
# (M blows up there faster than F vanishes) but keeps every other root of F.


def plate_scales(plate) -> tuple[float, float]:
    """Natural scales of w and Phi: the thickness ``t = sqrt(12 D / E)`` (FvK: ``D = E_3 t^3 /
    12 (1 - nu^2)``, ``E = E_3 t``; the Poisson factor is left out) and ``E t^2`` (a deflection
    ``w`` gives a membrane stress ``E (w/L)^2``, hence an Airy function ``E w^2``)."""
    m = plate.material
    t = math.sqrt(12.0 * m.D / m.E)
    return t, m.E * t * t


class DeflationNorm:
    """``||u||^2 = (||w||^2 / w_scale^2 + ||Phi||^2 / phi_scale^2) / |Omega|`` (L2, collective).

    One mass matrix of the mixed space, assembled once; the area makes both terms mean squares,
    so that ``||u|| = 1`` is a root-mean-square deflection of ``w_scale`` (default: the
    thickness) or an Airy function of ``phi_scale`` (default ``E t^2``), see :func:`plate_scales`.
    """

    def __init__(self, plate, w_scale: float | None = None, phi_scale: float | None = None,
                 matrix: PETSc.Mat | None = None):
        from dolfinx.fem.petsc import assemble_matrix

        if matrix is not None:  # any problem: the norm of a given SPD matrix
            self.M, self.w_scale, self.phi_scale = matrix, None, None
            self._work = matrix.createVecLeft()
            return

        t, p = plate_scales(plate)
        self.w_scale = float(w_scale or t)
        self.phi_scale = float(phi_scale or p)
        if not (self.w_scale > 0 and self.phi_scale > 0):
            raise ValueError(f"scales must be > 0, got w_scale = {self.w_scale!r}, phi_scale = "
                             f"{self.phi_scale!r}")
        area = plate.comm.allreduce(fem.assemble_scalar(fem.form(
            fem.Constant(plate.mesh, PETSc.ScalarType(1.0)) * ufl.dx(domain=plate.mesh))))
        (w, phi), (v, psi) = ufl.split(ufl.TrialFunction(plate.W)), ufl.split(
            ufl.TestFunction(plate.W))
        a = (w * v / self.w_scale**2 + phi * psi / self.phi_scale**2) / area * ufl.dx
        self.M = assemble_matrix(fem.form(a))
        self.M.assemble()
        self._work = self.M.createVecLeft()

    def squared(self, d: PETSc.Vec) -> float:
        """``||d||^2``; leaves ``M d`` in :attr:`Md`."""
        self.M.mult(d, self._work)
        return max(self._work.dot(d), 0.0)

    @property
    def Md(self) -> PETSc.Vec:
        return self._work

    def destroy(self):
        self.M.destroy()
        self._work.destroy()


class Deflation:
    """The deflation factor ``M(u) = prod_i (||u - u_i||^-p + shift)`` of known solutions.

    Defaults ``p = 2``, ``shift = 1``: ``M -> 1`` far from every known solution (the deflated
    residual is then F itself, so Newton is unchanged there) and ``M ~ ||u - u_i||^-2`` near
    one, which beats the linear vanishing of F at a simple root.

    Args:
        plate: The plate.
        known: State vectors (or FvKStates / Functions) to deflate.
        power, shift: ``p`` and the shift.
        norm: A :class:`DeflationNorm` (default: the plate's scales).
    """

    def __init__(self, plate, known=(), *, power: float = 2.0, shift: float = 1.0,
                 norm: DeflationNorm | None = None):
        if not power > 0 or not shift >= 0:
            raise ValueError(f"power = {power!r} must be > 0 and shift = {shift!r} >= 0")
        self.plate, self.power, self.shift = plate, float(power), float(shift)
        self.norm = norm or DeflationNorm(plate)
        self.known: list[PETSc.Vec] = []
        self._d = plate.create_state()
        for k in known:
            self.add(k)

    def add(self, u) -> None:
        """Deflate one more solution (copied)."""
        vec = _as_vec(u)
        self.known.append(vec.copy())

    def distances(self, x: PETSc.Vec) -> list[float]:
        out = []
        for k in self.known:
            x.copy(self._d)
            self._d.axpy(-1.0, k)
            out.append(math.sqrt(self.norm.squared(self._d)))
        return out

    def factor(self, x: PETSc.Vec, grad_log: PETSc.Vec | None = None) -> float:
        """``M(x)``; with ``grad_log``, also ``grad log M(x)`` into it (collective)."""
        p, m = self.power, 1.0
        if grad_log is not None:
            grad_log.set(0.0)
        for k in self.known:
            x.copy(self._d)
            self._d.axpy(-1.0, k)
            r2 = self.norm.squared(self._d)
            if r2 == 0.0:
                return math.inf
            term = r2 ** (-p / 2) + self.shift
            m *= term
            if grad_log is not None:  # d/du log(r^-p + s) = -p r^(-p-2) M_norm d / (r^-p + s)
                grad_log.axpy(-p * r2 ** (-p / 2 - 1) / term, self.norm.Md)
        return m

    def known_destroy(self):
        """Free the copies of the known solutions (not the norm, which may be shared)."""
        for v in self.known:
            v.destroy()
        self.known = []
        self._d.destroy()

    def destroy(self):
        self.known_destroy()
        self.norm.destroy()


def _as_vec(u) -> PETSc.Vec:
    if hasattr(u, "u"):  # an FvKState
        u = u.u
    if hasattr(u, "x"):  # a Function
        return u.x.petsc_vec
    return u


@dataclasses.dataclass
class NewtonResult:
    """Outcome of :func:`deflated_newton`: ``x`` (a new vector), ``converged``, ``iterations``,
    ``residual`` (||F(x)||, the undeflated residual), ``history`` (||F|| per iteration),
    ``reason`` (a sentence when not converged), ``stability`` (from the last factorisation's
    inertia when converged, else None)."""

    x: PETSc.Vec
    converged: bool
    iterations: int
    residual: float
    history: list
    reason: str = ""
    stability: int | None = None


def residual_scale(plate, lam: float) -> float:
    """``||F(0, lam)||``, the size of the sources at ``lam``: Newton's tolerances are relative
    to it, so that scaling E, D and the sources together changes nothing."""
    ws = _workspace(plate)
    zero = plate.create_state()
    zero.set(0.0)
    plate.residual(zero, lam, ws.F)
    zero.destroy()
    return ws.F.norm()


def _workspace(plate):
    from fvk_dolfinx.newton import DEFAULT_SNES_OPTIONS, workspace

    ws = workspace(plate)
    if ws.snes is None:
        ws.snes_for(plate.options_prefix, DEFAULT_SNES_OPTIONS | dict(plate.petsc_options))
    return ws


def deflated_newton(plate, x0, lam: float | None = None, deflation: Deflation | None = None, *,
                    max_it: int = 50, rtol: float = 1e-9, stol: float = 1e-10,
                    scale: float | None = None, min_step: float = 1e-10,
                    stagnation: int = 8,
                    log: Callable[[str], None] | None = None) -> NewtonResult:
    """Newton on the deflated residual ``G = M(u) F(u)``, backtracking on ``||G||`` (collective).

    The Jacobian of G is ``M J + F (grad M)^T``, a rank-one update of M J; by Sherman-Morrison
    its Newton step is the plain Newton step ``d = -J^-1 F`` rescaled,
    ``d / (1 - d . grad log M)``: one factorisation of J per iteration (the plate's MUMPS LDL^T
    in its Newton workspace). Without known solutions this is Newton with a line search on
    ``||F||``. Step lengths 1, 1/2, 1/4, ... down to ``min_step`` (1e-10; from a far start the
    Newton step can be huge): the first that lowers
    ``||G||`` is taken (a descent, not a sufficient decrease: far from a root the merit falls
    slowly along the Newton direction of an indefinite Hessian); failed when no step lowers
    it, or when ``stagnation`` iterations lowered it by less than 10% (a minimum of ``||G||``
    that is not a root, where deflated Newton wanders). Converged when
    ``||F|| <= rtol * scale`` (``scale``: :func:`residual_scale`), or when the step is below
    ``stol`` (max norm, relative to the state) with ``||F|| <= 1e-4 scale``, or when no step
    lowers ``||G||`` with ``||F|| <= 1e-7 scale`` (round-off); the residual is F's, so a
    converged state is a genuine solution. Default ``scale``: the larger of ``||F(0)||`` and
    ``||F(x0)||``.

    Args:
        plate: The plate (its ``u`` is used as scratch; ``lam`` is set to the strength).
        x0: Start (vector, Function or FvKState; not changed).
        lam: Strength (default: the plate's).
        deflation: Known solutions (None: plain Newton).
        max_it, rtol, stol, scale, min_step: See above.
        log: Called with one line per iteration.

    Returns:
        A :class:`NewtonResult`.
    """
    lam = plate.lam if lam is None else float(lam)
    ws = _workspace(plate)
    ksp = ws.snes.getKSP()
    given = scale
    scale = residual_scale(plate, lam) if scale is None else scale
    x = plate.create_state()
    _as_vec(x0).copy(x)
    F, J = ws.F, ws.J
    d, g, trial = (plate.create_state() for _ in range(3))
    history = []

    def merit(y):
        plate.residual(y, lam, F)
        nf = F.norm()
        m = deflation.factor(y) if deflation is not None and deflation.known else 1.0
        return nf, m * nf

    nf, G = merit(x)
    if given is None:  # when F(0) vanishes (w = Phi = 0 a solution), the start's residual
        scale = max(scale, nf)
    scale = scale if scale > 0 else 1.0
    merits = [G]
    result = None
    for it in range(max_it + 1):
        history.append(nf)
        if not math.isfinite(G):
            result = NewtonResult(x, False, it, nf, history, "the start is a known solution")
            break
        if nf <= rtol * scale:
            result = NewtonResult(x, True, it, nf, history)
            break
        if it == max_it:
            result = NewtonResult(x, False, it, nf, history, f"{max_it} iterations")
            break
        failure = _direction(plate, ksp, J, F, x, lam, deflation, d, g)
        if failure:
            result = NewtonResult(x, False, it, nf, history, failure)
            break
        step = _max_abs(plate.comm, d.array_r) / max(_max_abs(plate.comm, x.array_r), 1e-300)
        alpha, accepted = 1.0, False
        while alpha >= min_step:
            x.copy(trial)
            trial.axpy(alpha, d)
            nf_t, G_t = merit(trial)
            if math.isfinite(G_t) and G_t < G:
                accepted = True
                break
            alpha *= 0.5
        if log is not None:
            log(f"  deflated Newton {it:2d}: |F| = {nf:.3e}, |G| = {G:.3e}, step {alpha:g}")
        if not accepted:  # at the round-off floor of F that is convergence, else failure
            floor = nf <= 1e-7 * scale
            result = NewtonResult(x, floor, it, nf, history,
                                  "" if floor else "the line search found no descent")
            break
        trial.copy(x)
        nf, G = nf_t, G_t
        merits.append(G)
        if len(merits) > stagnation and merits[-1] > 0.9 * merits[-1 - stagnation]:
            # A local minimum of ||G|| that is no root: deflated Newton wanders there.
            result = NewtonResult(x, False, it + 1, nf, history,
                                  f"||G|| fell by less than 10% in {stagnation} iterations")
            break
        if alpha == 1.0 and step * alpha < stol and nf <= 1e-4 * scale:
            history.append(nf)
            result = NewtonResult(x, True, it + 1, nf, history)
            break
    for v in (d, g, trial):
        v.destroy()
    plate.residual(result.x, lam, F)  # leaves plate.u at the result
    result.residual = F.norm()
    if result.converged:
        result.stability = plate.stability(result.x, lam)
    return result


def _direction(plate, ksp, J, F, x, lam, deflation, d, g) -> str:
    """The deflated Newton step into ``d`` (F holds F(x)); an error sentence or ""."""
    plate.jacobian(x, lam, J)
    ksp.setOperators(J)
    ksp.solve(F, d)
    if ksp.getConvergedReason() <= 0:
        return "the linear solve failed"
    d.scale(-1.0)
    if deflation is not None and deflation.known:
        # (M J + F grad M^T) d = -M F  <=>  (J + F v^T) d = -F, v = grad log M; by
        # Sherman-Morrison d = d0 / (1 - v . d0), d0 = -J^-1 F the undeflated step.
        deflation.factor(x, g)
        denom = 1.0 - d.dot(g)
        if abs(denom) < 1e-14:
            return "the deflated Jacobian is singular"
        d.scale(1.0 / denom)
    return ""


def newton_direction(problem, x, lam: float, deflation: Deflation | None = None) -> PETSc.Vec:
    """The (deflated) Newton step at ``x``: the solution ``d`` of ``G'(x) d = -G(x)``, by one
    factorisation of J and Sherman-Morrison (see :func:`deflated_newton`). Collective."""
    ws = _workspace(problem)
    d, g = problem.create_state(), problem.create_state()
    problem.residual(x, lam, ws.F)
    failure = _direction(problem, ws.snes.getKSP(), ws.J, ws.F, x, lam, deflation, d, g)
    g.destroy()
    if failure:
        d.destroy()
        raise RuntimeError(failure)
    return d


def _max_abs(comm, a: np.ndarray) -> float:
    return comm.allreduce(float(np.max(np.abs(a), initial=0.0)), op=MPI.MAX)


# --- all the equilibria ---------------------------------------------------------------------------


@dataclasses.dataclass
class Equilibrium:
    """One equilibrium found by :func:`equilibria`.

    Attributes:
        state: The :class:`~fvk_dolfinx.state.FvKState`.
        start: How it was reached; ``#k`` there is the discovery ``order`` of another one
            (e.g. ``"#0 +0.13 x pencil mode 0"``, ``"w -> -w of #1"``).
        stability: Number of unstable directions (0: stable).
        pi: The energy Pi.
        max_abs_w: max |w|.
        w_extreme: The value of w of largest magnitude, with its sign.
        family: Symmetry family id (states mapped to each other by w -> -w or a mirror image).
        iterations: Newton iterations of the solve that found it.
        residual: ||F|| at the state (the undeflated residual).
        order: Discovery order (the table is sorted by stability and Pi instead).
    """

    state: Any
    start: str
    stability: int
    pi: float
    max_abs_w: float
    w_extreme: float
    family: int = -1
    iterations: int = 0
    residual: float = float("nan")
    order: int = -1

    def row(self, index: int) -> dict:
        return {"index": index, "order": self.order, "family": self.family,
                "stability": self.stability, "pi": self.pi, "max_abs_w": self.max_abs_w,
                "w_extreme": self.w_extreme,
                "iterations": self.iterations, "residual": self.residual, "start": self.start}


@dataclasses.dataclass
class EquilibriaResult:
    """What :func:`equilibria` returns: the equilibria (stable first, then by energy) and
    counters (``newton_solves``, ``failed_solves``, ``newton_iterations``)."""

    found: list
    newton_solves: int = 0
    failed_solves: int = 0
    newton_iterations: int = 0

    def table(self) -> list[dict]:
        """One dict per equilibrium (see :meth:`Equilibrium.row`)."""
        return [e.row(i) for i, e in enumerate(self.found)]

    @property
    def stable(self) -> list:
        return [e for e in self.found if e.stability == 0]

    def families(self) -> dict[int, list]:
        out: dict[int, list] = {}
        for e in self.found:
            out.setdefault(e.family, []).append(e)
        return out

    def write_csv(self, path, comm=None) -> pathlib.Path:
        """The table as CSV (written on rank 0, atomically; collective over ``comm``, default
        the plates'); a failure is raised on every rank."""
        import csv

        from fvk_dolfinx.io import atomic_write

        comm = comm or (self.found[0].state.plate.comm if self.found else MPI.COMM_WORLD)
        rows = self.table()

        def write(tmp):
            with open(tmp, "w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["index"])
                writer.writeheader()
                writer.writerows(rows)

        return atomic_write(comm, path, write, collective=False)

    def contact_sheet(self, path, *, ncols: int = 4, title: str = "") -> pathlib.Path:
        """Warped-w pictures of every equilibrium, one scale (collective)."""
        from fvk_dolfinx import plotting

        panels = [(plotting.surface_data(e.state),
                   f"#{i} fam {e.family}: {e.stability} unstable, Pi {e.pi:.6g}")
                  for i, e in enumerate(self.found)]
        comm = self.found[0].state.plate.comm
        return plotting.contact_sheet(panels, path, ncols=ncols, title=title, comm=comm)


def _state_of(plate, x: PETSc.Vec, lam: float, iterations: int = 0, residual=float("nan"),
              stability=None):
    from fvk_dolfinx.state import FvKState

    u = fem.Function(plate.W, name="state")
    x.copy(u.x.petsc_vec)
    u.x.scatter_forward()
    return FvKState(plate, u, lam, iterations, residual, stability)


def _mirror_w(plate, state) -> fem.Function:
    """The state with w -> -w (a solution too when :func:`is_w_symmetric`)."""
    _, dofs, _ = _deflection_dofs(plate)
    u = state.u.copy()
    u.x.array[dofs] *= -1.0
    return u


def default_amplitudes(plate, state=None) -> tuple[float, ...]:
    """The perturbation ladder (max norm) along a unit mode: the thickness ``t`` (see
    :func:`plate_scales`), ``3 t`` and a tenth of the plate's size ``L`` (bounding-box
    diagonal); from a buckled state also half its own max|w|; each capped at ``L / 4``.

    Near threshold a buckled pitchfork state is a few thicknesses high (FvK), far above it a
    fraction of the size; deflation keeps a small start from falling back to the state it
    perturbs, so the ladder only has to reach the right basin.
    """
    t, _ = plate_scales(plate)
    lo, hi = _bounding_box(plate)
    size = float(np.hypot(*(hi - lo)))
    ladder = [t, 3.0 * t, 0.1 * size]
    if state is not None and state.max_abs_deflection() > 0:
        ladder.append(0.5 * state.max_abs_deflection())
    out = sorted({min(a, 0.25 * size) for a in ladder})
    return tuple(out)


class _Families:
    """Tell equilibria apart up to the symmetries w -> -w (when :func:`is_w_symmetric`) and
    the mirror images x -> -x, y -> -y about the bounding-box centre (when the mirrored sample
    points are in the plate): two states are one family when they have the same stability
    count and Pi (relative 1e-7) and w of one, mapped, equals w of the other at sample points
    (relative 1e-3, after removing the best affine fit: with pins a mirror image differs from
    the mirrored solution by a rigid motion)."""

    def __init__(self, plate, w_symmetric: bool, n: int = 9):
        lo, hi = _bounding_box(plate)
        c = 0.5 * (lo + hi)
        g = np.linspace(-0.9, 0.9, n)
        X, Y = np.meshgrid(c[0] + 0.5 * (hi[0] - lo[0]) * g, c[1] + 0.5 * (hi[1] - lo[1]) * g)
        pts = np.column_stack([X.ravel(), Y.ravel()])
        maps = {"id": np.array([1.0, 1.0]), "x": np.array([-1.0, 1.0]),
                "y": np.array([1.0, -1.0]), "xy": np.array([-1.0, -1.0])}
        images = {k: c + (pts - c) * s for k, s in maps.items()}
        inside = np.all([_inside(plate, p) for p in images.values()], axis=0)
        self.images = {k: p[inside] for k, p in images.items()}
        self.signs = (1.0, -1.0) if w_symmetric else (1.0,)
        A = np.column_stack([np.ones(int(inside.sum())), self.images["id"]])
        self._proj = np.eye(len(A)) - A @ np.linalg.pinv(A) if len(A) else np.zeros((0, 0))
        self.samples: list[dict] = []

    def key(self, state) -> dict:
        from fvk_dolfinx.state import evaluate

        w = state.u.sub(0)
        return {k: self._proj @ evaluate(w, np.column_stack([p, np.zeros(len(p))]))
                for k, p in self.images.items()}

    def assign(self, e: Equilibrium) -> int:
        k = self.key(e.state)
        for fam, (other, ok) in enumerate(self.samples):
            if self._same(e, k, other, ok):
                return fam
        self.samples.append((e, k))
        return len(self.samples) - 1

    def _same(self, a, ka, b, kb) -> bool:
        if a.stability != b.stability:
            return False
        if abs(a.pi - b.pi) > 1e-7 * max(abs(a.pi), abs(b.pi), 1e-300):
            return False
        ref = ka["id"]
        norm = max(float(np.linalg.norm(ref)), float(np.linalg.norm(kb["id"])))
        if norm < 1e-12 * max(a.max_abs_w, b.max_abs_w, 1e-300) * math.sqrt(len(ref) or 1) \
                or (a.max_abs_w == 0 and b.max_abs_w == 0):
            return True  # both flat
        return any(np.linalg.norm(ref - s * kb[m]) <= 1e-3 * norm
                   for m in kb for s in self.signs)


def _inside(plate, pts: np.ndarray) -> np.ndarray:
    """Whether each 2D point lies in a cell of the mesh (collective)."""
    from dolfinx import geometry

    msh = plate.mesh
    p3 = np.column_stack([pts, np.zeros(len(pts))])
    tdim = msh.topology.dim
    owned = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    tree = geometry.bb_tree(msh, tdim, entities=owned)
    cells = geometry.compute_colliding_cells(msh, geometry.compute_collisions_points(tree, p3),
                                             p3)
    hit = np.array([len(cells.links(i)) > 0 for i in range(len(p3))], dtype=np.int32)
    return plate.comm.allreduce(hit, op=MPI.SUM) > 0


def equilibria(plate, *, starts: Sequence[str] = ("flat", "modes", "shapes"),
               lam: float | None = None, amplitudes: Sequence[float] | None = None,
               modes: int = 3, shapes_site: Any = None, descend: bool = True,
               repeat: int = 1, stop_at_stable: bool = False, max_solves: int = 200,
               power: float = 2.0, shift: float = 1.0, max_it: int = 30,
               w_scale: float | None = None, phi_scale: float | None = None,
               pitchfork: bool = True,
               log: Callable[[str], None] | None = None) -> EquilibriaResult:
    """All distinct equilibria reachable from a set of starts, by deflated Newton (collective).

    Every solution found is deflated (with its w -> -w mirror when the problem is symmetric
    under it, :func:`is_w_symmetric`), so no start can return to a known state; a start that
    converged is tried again (``repeat`` times) for one more solution. Starts, in this order:

    - ``"flat"``: Newton from ``w = Phi = 0`` (the flat state when there is no bending source);
    - ``"modes"``: the flat state plus ``a`` times each of its ``modes`` unstable buckling modes
      (:func:`buckling_modes`, unit max norm, both signs unless w-symmetric) for every ``a`` of
      ``amplitudes`` (default :func:`default_amplitudes`);
    - ``"shapes"``: ``Phi = 0`` and the typical shapes (saddle, cone, cap, cone-saddle, both
      signs) about ``shapes_site`` (default: the plate's centre), heights ``amplitudes``;
    - then, with ``descend``, the same mode perturbations of every unstable state found, the
      least unstable and lowest in Pi first (this reaches the stable states of a cascade
      flat -> 1 unstable direction -> stable).

    Args:
        plate: The plate (its state and strength are restored at the end).
        starts: Any of "flat", "modes", "shapes".
        lam: Strength (default: the plate's).
        amplitudes: The perturbation ladder (lengths; max norm).
        modes: Unstable modes used per state.
        shapes_site: Site of the typical shapes.
        descend: Also perturb the unstable states found along their unstable modes.
        repeat: Extra solves from a start that converged.
        stop_at_stable: Stop at the first stable state (the stable-state search).
        max_solves: Budget of (deflated) Newton solves.
        power, shift: Of the deflation (:class:`Deflation`).
        w_scale, phi_scale: Of its norm (:class:`DeflationNorm`).
        pitchfork: From a flat state linear in the strength, start along the modes of the
            buckling pencil first, at their pitchfork amplitude estimates (see ``mode_tasks``).
        max_it: Newton iterations per solve.
        log: Progress lines (called on every rank; print on rank 0).

    Returns:
        An :class:`EquilibriaResult`: the equilibria, stable first, then by stability count and
        Pi, each with a symmetry family id.
    """
    bad = [s for s in starts if s not in ("flat", "modes", "shapes")]
    if bad:
        raise ValueError(f"starts {bad!r} are not allowed; use any of 'flat', 'modes', 'shapes'")
    if amplitudes is not None and not all(a > 0 for a in amplitudes):
        raise ValueError(f"amplitudes = {list(amplitudes)!r}: each must be > 0")
    log = log or (lambda _m: None)
    saved_u, saved_lam = plate.u.x.array.copy(), plate.lam
    lam = plate.lam if lam is None else float(lam)
    plate.lam = lam
    symmetric = is_w_symmetric(plate)
    deflation = Deflation(plate, power=power, shift=shift,
                          norm=DeflationNorm(plate, w_scale, phi_scale))
    scale = residual_scale(plate, lam)
    out = EquilibriaResult([])
    done = [False]
    zero = fem.Function(plate.W)

    def record(x, how, r):
        s = _state_of(plate, x, lam, r.iterations, r.residual, r.stability)
        e = _equilibrium(s, how, r.iterations, r.residual)
        out.found.append(e)
        deflation.add(x)
        log(f"#{len(out.found) - 1} from {how}: {e.stability} unstable, Pi = {e.pi:.8g}, "
            f"max|w| = {e.max_abs_w:.4g} ({r.iterations} iterations)")
        if symmetric and e.max_abs_w > 0:
            m = _mirror_w(plate, s)
            mx = m.x.petsc_vec
            plate.residual(mx, lam, _workspace(plate).F)
            res = _workspace(plate).F.norm()
            if res <= max(10 * r.residual, 1e-6 * scale):  # the mirror is a solution too
                ms = _state_of(plate, mx, lam, 0, res, e.stability)
                out.found.append(_equilibrium(ms, f"w -> -w of #{len(out.found) - 1}", 0, res))
                deflation.add(mx)
        if e.stability == 0 and stop_at_stable:
            done[0] = True
        return e

    def attempt(u0, how):
        tries = 1 + repeat
        while tries and not done[0] and out.newton_solves < max_solves:
            tries -= 1
            out.newton_solves += 1
            r = deflated_newton(plate, u0, lam, deflation, max_it=max_it, scale=scale)
            out.newton_iterations += r.iterations
            if not r.converged:
                out.failed_solves += 1
                log(f"from {how}: no new solution ({r.reason}, |F| = {r.residual:.2e})")
                r.x.destroy()
                return
            record(r.x, how, r)

    def mode_tasks(e):
        """[(rung, make, how)]: perturbations of an unstable state along its unstable modes.

        For the flat state of a problem with a linear flat state, the modes of the buckling
        pencil (:func:`~fvk_dolfinx.buckling.critical_strength`) come first, each at the
        pitchfork estimate ``10 sqrt(D/E) sqrt(lam/lam_c - 1)`` of its critical strength
        (measured on edge1: 0.13 for max|w| = 0.1306), then twice and half that; then the
        unstable modes of the reduced Hessian (:func:`buckling_modes`) at ``amplitudes``.
        """
        label = f"#{out.found.index(e)}"
        mirrored = symmetric and e.max_abs_w == 0.0
        signs = (1.0,) if mirrored else (1.0, -1.0)
        tasks = []
        if e.max_abs_w == 0.0 and pitchfork:
            tasks += _pitchfork_tasks(plate, e, lam, min(e.stability, modes), signs, label)
        ms = [m for m in buckling_modes(plate, e.state, nev=min(e.stability, modes)) if m[0] < 0]
        for rung, a in enumerate(amplitudes or default_amplitudes(plate, e.state)):
            for i, (_mu, shape) in enumerate(ms):
                for sign in signs:
                    tasks.append((rung, lambda e=e, shape=shape, b=sign * a: _perturbed(
                        plate, e.state, shape, b), f"{label} {sign * a:+.3g} x mode {i}"))
        return tasks

    def shape_tasks():
        site = shapes_site if shapes_site is not None else 0.5 * sum(_bounding_box(plate))
        flat0 = _state_of(plate, zero.x.petsc_vec, lam)
        tasks = []
        for rung, a in enumerate(amplitudes or default_amplitudes(plate)):
            for name, shape in _typical_shapes(plate, site).items():
                if symmetric and name.endswith("-"):
                    continue  # the mirror image of the "+" shape's result
                f = fem.Function(plate.V[0][0])
                f.interpolate(shape)
                tasks.append((rung, lambda f=f, a=a: _perturbed(plate, flat0, f, a),
                              f"{name} {a:.3g}"))
        return tasks

    try:
        if "flat" in starts:
            attempt(zero, "w = Phi = 0")
        # One pool of starts, taken rung by rung of the amplitude ladders, and within a rung
        # from the least unstable source of lowest Pi (the flat state's modes, then the
        # typical shapes, then the states found): a cascade flat -> 1 unstable direction ->
        # stable is followed without exhausting the flat state's ladder first.
        pool = []  # (rung, source key, order, make, how)

        def add(tasks, key):
            for rung, make, how in tasks:
                pool.append((rung, key, len(pool), make, how))

        if "modes" in starts and out.found and out.found[0].max_abs_w == 0.0 \
                and out.found[0].stability > 0:
            add(mode_tasks(out.found[0]), (out.found[0].stability, out.found[0].pi, 0))
        if "shapes" in starts:
            add(shape_tasks(), (out.found[0].stability if out.found else 0, math.inf, 1))
        seen = {id(out.found[0])} if out.found else set()
        while not done[0] and out.newton_solves < max_solves:
            if descend:
                for e in list(out.found):
                    if id(e) not in seen and e.stability > 0 and e.max_abs_w > 0 \
                            and not e.start.startswith("w -> -w"):
                        seen.add(id(e))
                        add(mode_tasks(e), (e.stability, e.pi, 2))
            if not pool:
                break
            pool.sort(key=lambda q: q[:3])
            _, _, _, make, how = pool.pop(0)
            attempt(make(), how)
    finally:
        deflation.destroy()
        plate.u.x.array[:] = saved_u
        plate.lam = saved_lam
    fam = _Families(plate, symmetric)
    for i, e in enumerate(out.found):
        e.family, e.order = fam.assign(e), i
    out.found.sort(key=lambda e: (e.stability, e.pi))
    return out


def _equilibrium(state, how, iterations, residual) -> Equilibrium:
    plate = state.plate
    _, dofs, n0 = _deflection_dofs(plate)
    return Equilibrium(state, how, state.stability, state.energies()["pi"],
                       state.max_abs_deflection(),
                       plate.signed_extreme(state.u.x.array[dofs[:n0]]),
                       iterations=iterations, residual=residual)


def _pitchfork_tasks(plate, e, lam, n, signs, label):
    """Starts along the buckling pencil's modes of a linear flat state (see ``mode_tasks`` in
    :func:`equilibria`); none when the flat state is not linear in the strength."""
    from fvk_dolfinx.buckling import FlatStateError, critical_strength

    sign = 1 if lam > 0 else -1
    try:
        buck = critical_strength(plate, nev=max(n, 1), sign=sign)
    except (FlatStateError, RuntimeError):
        return []
    m = plate.material
    tasks = []
    for i, (lam_c, mode) in enumerate(zip(buck.strengths, buck.modes)):
        if not lam / lam_c > 1.0:
            continue
        a = 10.0 * math.sqrt(m.D / m.E) * math.sqrt(lam / lam_c - 1.0)
        for rung, factor in enumerate((1.0, 2.0, 0.5)):
            for s in signs:
                tasks.append((rung, lambda b=s * factor * a, mode=mode: _perturbed(
                    plate, e.state, mode, b), f"{label} {s * factor * a:+.3g} x pencil mode {i}"))
    return tasks


# --- deflated continuation ------------------------------------------------------------------------


@dataclasses.dataclass
class Branch:
    """A branch of a deflated continuation: id, where it was found (``born``: the strength;
    ``how``), its points (:class:`~fvk_dolfinx.continuation.PathPoint`, for the diagram), its
    last state ``x`` at ``lam`` and whether it is still continued (``active``; a branch ends
    at a fold, a failed continuation, or on meeting another branch)."""

    id: int
    born: float
    how: str
    points: list
    x: Any = None
    lam: float = math.nan
    active: bool = True
    end: str = ""


@dataclasses.dataclass
class DeflatedContinuationResult:
    """Branches and files of :func:`deflated_continuation`."""

    branches: list
    lams: list
    csv_path: pathlib.Path
    png_path: pathlib.Path
    checkpoint_path: pathlib.Path

    def solutions_at(self, lam: float, tol: float = 1e-12) -> list[tuple[int, Any]]:
        """``(branch id, PathPoint)`` of every branch point at strength ``lam``."""
        return [(b.id, p) for b in self.branches for p in b.points
                if abs(p.lam - lam) <= tol * max(1.0, abs(lam)) and p.kind != "bifurcation"]


_DC_COLUMNS = ("step", "lam", "branch", "kind", "stability", "newton_its")


def deflated_continuation(problem, lams: Sequence[float], output_dir, name: str = "deflated", *,
                          initial: Sequence = (), settings=None, norm: DeflationNorm | None = None,
                          power: float = 2.0, shift: float = 1.0, repeat: int = 2,
                          max_it: int = 30, max_branches: int = 40, segment_steps: int = 40,
                          mirror: Callable | None = None, functional: str | None = None,
                          resume: bool = False, log: Callable[[str], None] | None = None
                          ) -> DeflatedContinuationResult:
    """The bifurcation diagram over ``lams`` by deflated continuation (collective).

    At the first strength, the branches are the solutions reached from ``initial`` (vectors,
    Functions or states; for a plate with none given: :func:`equilibria` there). At each step
    ``lam_k -> lam_k+1``:

    1. every active branch is continued to ``lam_k+1`` with the pseudo-arclength engine
       (:class:`~fvk_dolfinx.continuation.Continuation`, one path per branch and step; its
       points, bifurcations included, go into the diagram); a branch whose path turns at a fold
       before ``lam_k+1`` or fails ends there; two branches that arrive at the same solution
       merge (the later one ends);
    2. deflated Newton (:func:`deflated_newton`) at ``lam_k+1`` from every branch's state at
       ``lam_k``, deflating every solution known at ``lam_k+1``, up to ``1 + repeat`` times per
       start: each solution found starts a new branch (with its ``mirror`` image, if given:
       for a plate symmetric under w -> -w, that map). This finds branches that are not
       connected to the known ones (isolas, the far ends of folds).

    Files in ``output_dir``: ``NAME.csv`` (one row per branch point: step, lam, branch, kind =
    start | path | found | fold | bifurcation | end, stability, Newton iterations and the
    problem's functionals), ``NAME.png`` (the diagram, engine style: stable solid, unstable
    dashed), ``NAME_checkpoint.json`` with ``NAME_branch_ID.dat`` (the last state of each
    branch), committed after each step; ``NAME_pathID.*`` are the engine's files of the last
    segment. ``resume=True`` restarts after the last committed step (same number of ranks;
    ``lams`` may extend the earlier run's, whose steps so far must be the same).

    Args:
        problem: A plate or any problem with the continuation protocol plus ``create_residual``,
            ``options_prefix`` and ``petsc_options`` (for Newton's workspace).
        lams: The strengths, monotone.
        output_dir, name: Where the files go.
        initial: Guesses at ``lams[0]``.
        settings: :class:`~fvk_dolfinx.continuation.Settings` of the engine (default: steps
            of the grid spacing).
        norm: Deflation norm (default: :class:`DeflationNorm` of the plate).
        power, shift, repeat, max_it: Of the deflation and its Newton.
        max_branches: Stop discovering beyond this many branches.
        segment_steps: Largest number of engine steps per branch and grid step.
        mirror: ``x -> image`` of a solution that is a solution too (a symmetry).
        functional: Vertical axis of the diagram (default ``signed_w_max`` if the problem
            records it, else its first functional).
        resume: Continue a run from its checkpoint.
        log: Progress lines.
    """
    from fvk_dolfinx.continuation import (
        Continuation,
        ContinuationError,
        PathPoint,
        Settings,
        plot_diagram,
    )

    lams = [float(v) for v in lams]
    if len(lams) < 2:
        raise ValueError(f"lams = {lams!r}: give at least two strengths")
    steps = np.diff(lams)
    if not (np.all(steps > 0) or np.all(steps < 0)):
        raise ValueError(f"lams = {lams!r} must be strictly monotone")
    log = log or (lambda _m: None)
    comm = problem.comm
    out = pathlib.Path(output_dir)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    csv_path, png_path = out / f"{name}.csv", out / f"{name}.png"
    ck_path = out / f"{name}_checkpoint.json"
    h = float(np.min(np.abs(steps)))
    settings = settings or Settings(ds=h, ds_max=h, ds_min=1e-4 * h)
    direction = 1 if steps[0] > 0 else -1
    is_plate = hasattr(problem, "material")
    if is_plate and norm is None:
        norm = DeflationNorm(problem)
    if norm is None:
        raise ValueError("a problem that is not a plate needs a deflation norm (norm=...)")
    if mirror is None and is_plate and is_w_symmetric(problem):
        def mirror(x):
            y = x.copy()
            _, dofs, _ = _deflection_dofs(problem)
            with y.localForm() as loc:
                loc.array[dofs] *= -1.0
            return y
    saved = (problem.u.x.array.copy(), problem.lam) if is_plate else None
    table = _DCTable(comm, csv_path)
    branches: list[Branch] = []
    names: list[str] = []

    def functionals(x, lam):
        f = problem.functionals(x, lam)
        names[:] = names or list(f)
        return f

    def point(kind, lam, x, stability, its=0, step=0):
        return PathPoint(step=step, kind=kind, lam=lam, ds=0.0, newton_its=its,
                         stability=stability, arclength=0.0, functionals=functionals(x, lam))

    def add_branch(x, lam, how, stability, its, k, kind):
        b = Branch(len(branches), lam, how, [], x, lam)
        branches.append(b)
        p = point(kind, lam, x, stability, its, k)
        b.points.append(p)
        table.row(k, b.id, p, names)
        log(f"lam = {lam:.6g}: branch {b.id} {kind} ({how}), {stability} unstable")
        return b

    def deflation_at(known):
        d = Deflation(problem, power=power, shift=shift, norm=norm)
        d.norm = norm  # shared: not destroyed with d
        for x in known:
            d.add(x)
        return d

    def discover(starts, lam, k):
        """New solutions at lam from the given start vectors, deflating every known one."""
        known = [b.x for b in branches if b.active and b.lam == lam]
        d = deflation_at(known)
        scale = residual_scale(problem, lam)
        try:
            for label, x0 in starts:
                for _ in range(1 + repeat):
                    if len(branches) >= max_branches:
                        return
                    r = deflated_newton(problem, x0, lam, d, max_it=max_it, scale=scale)
                    if not r.converged:
                        r.x.destroy()
                        break
                    add_branch(r.x, lam, f"deflation from {label}", r.stability, r.iterations,
                               k, "found")
                    d.add(r.x)
                    if mirror is not None:
                        y = mirror(r.x)
                        if min(d.distances(y), default=1.0) > 1e-8:
                            stab = problem.stability(y, lam)
                            add_branch(y, lam, f"mirror of branch {len(branches) - 1}", stab, 0,
                                       k, "found")
                            d.add(y)
                        else:
                            y.destroy()
        finally:
            d.known_destroy()

    k0 = 0
    if resume:
        k0 = _dc_restore(problem, ck_path, out, branches, table, names, lams)
        log(f"resuming {name} after step {k0} (lam = {lams[k0]:.6g}), {len(branches)} branches")
    else:
        table.start()
        lam0 = lams[0]
        if initial:
            discover([(f"initial guess {i}", _as_vec(g)) for i, g in enumerate(initial)], lam0, 0)
        elif is_plate:
            res = equilibria(problem, lam=lam0, starts=("flat", "modes"), log=log)
            for e in res.found:
                x = problem.create_state()
                e.state.u.x.petsc_vec.copy(x)
                add_branch(x, lam0, e.start, e.stability, e.iterations, 0, "start")
        else:
            raise ValueError("give initial guesses for a problem that is not a plate")
        _dc_commit(comm, problem, ck_path, out, name, 0, lams, branches, table)

    for k in range(k0, len(lams) - 1):
        lam_a, lam_b = lams[k], lams[k + 1]
        previous = [(f"branch {b.id}", b.x.copy()) for b in branches if b.lam == lam_a]
        for b in [b for b in branches if b.active and b.lam == lam_a]:
            engine = Continuation(problem, out, name=f"{name}_path{b.id}", settings=settings,
                                  verbosity=0)
            try:
                res = engine.run(u0=b.x, lam0=lam_a, direction=direction, lam_target=lam_b,
                                 max_steps=segment_steps)
                status, pts = res.status, res.points
            except ContinuationError as e:
                res, status = e.result, "failed"
                pts = res.points if res is not None else []
            for p in pts[1:]:
                p.step = k + 1
                b.points.append(p)
                table.row(k + 1, b.id, p, names, kind=p.kind if p.kind != "regular" else "path")
            if status == "target":
                b.x.destroy()
                b.x, b.lam = res.u.copy(), lam_b
            else:
                b.active = False
                b.end = "fold" if any(p.kind == "fold" for p in pts) else status
                log(f"branch {b.id} ends between lam = {lam_a:.6g} and {lam_b:.6g} ({b.end})")
            if res is not None:
                res.destroy()
            engine.destroy()
        _merge(problem, norm, branches, lam_b, log)
        extra = _bifurcation_starts(problem, branches, lam_b, mirror is not None) \
            if is_plate else []
        discover(extra + previous, lam_b, k + 1)
        for _, x in extra:
            x.destroy()
        for _, x in previous:
            x.destroy()
        _dc_commit(comm, problem, ck_path, out, name, k + 1, lams, branches, table)
        axis = functional or ("signed_w_max" if "signed_w_max" in names else None)
        on_root(comm, functools.partial(plot_diagram, [b.points for b in branches], png_path,
                                        axis, labels=[f"branch {b.id}" for b in branches],
                                        title=name))
    if saved is not None:
        problem.u.x.array[:] = saved[0]
        problem.lam = saved[1]
    return DeflatedContinuationResult(branches, lams, csv_path, png_path, ck_path)


def _bifurcation_starts(plate, branches, lam, symmetric) -> list:
    """Starts off the branches that passed a bifurcation in the last step: the state at
    ``lam`` plus its newest unstable mode (eigenvalue nearest 0) at the pitchfork estimate
    ``10 sqrt(D/E) sqrt(lam/lam_b - 1)`` and twice that. A symmetric start (w = 0 of a
    w-symmetric plate) stays in its invariant subspace under (deflated) Newton, so the
    branches born there can only be reached off it."""
    starts = []
    m = plate.material
    for b in branches:
        last = b.points[-1].step
        bifs = [p.lam for p in b.points if p.kind == "bifurcation" and p.step == last]
        if not (b.active and b.lam == lam and bifs and b.points[-1].stability):
            continue
        lam_b = bifs[-1]
        state = _state_of(plate, b.x, lam)
        k = b.points[-1].stability
        modes = [mo for mo in buckling_modes(plate, state, nev=k) if mo[0] < 0]
        if not modes or not lam / lam_b > 1.0:
            continue
        _mu, shape = max(modes, key=lambda mo: mo[0])  # the newest: nearest 0
        a = 10.0 * math.sqrt(m.D / m.E) * math.sqrt(lam / lam_b - 1.0)
        flat = symmetric and state.max_abs_deflection() == 0.0
        for factor in (1.0, 2.0):
            for s in (1.0,) if flat else (1.0, -1.0):
                u = _perturbed(plate, state, shape, s * factor * a)
                x = plate.create_state()
                u.x.petsc_vec.copy(x)
                starts.append((f"branch {b.id} {s * factor * a:+.3g} x its newest mode", x))
    return starts


def _merge(problem, norm, branches, lam, log, tol: float = 1e-6):
    """End the later of two active branches that arrived at the same solution."""
    d = problem.create_state()
    live = [b for b in branches if b.active and b.lam == lam]
    for i, a in enumerate(live):
        for b in live[i + 1:]:
            if not b.active:
                continue
            a.x.copy(d)
            d.axpy(-1.0, b.x)
            if math.sqrt(norm.squared(d)) < tol:
                b.active, b.end = False, f"meets branch {a.id}"
                log(f"lam = {lam:.6g}: branch {b.id} meets branch {a.id}; it ends")
    d.destroy()


class _DCTable:
    """The CSV of a deflated continuation (rank 0 writes, appends and flushes; an error there
    is raised on every rank)."""

    def __init__(self, comm, path: pathlib.Path):
        self.comm, self.path, self.rows = comm, path, 0
        self.header: list[str] | None = None

    def start(self):
        on_root(self.comm, lambda: self.path.unlink(missing_ok=True))
        self.rows, self.header = 0, None

    def row(self, step, branch, p, names, kind=None):
        import csv

        def append():
            new = self.header is None
            if new:
                self.header = list(_DC_COLUMNS) + list(names)
            with open(self.path, "a", newline="") as f:
                w = csv.writer(f)
                if new and self.rows == 0:
                    w.writerow(self.header)
                w.writerow([step, repr(float(p.lam)), branch, kind or p.kind,
                            "" if p.stability is None else p.stability, p.newton_its]
                           + [repr(float(p.functionals[n])) for n in names])

        on_root(self.comm, append)
        self.rows += 1


def _dc_commit(comm, problem, ck_path, out, name, k, lams, branches, table):
    """Write each branch's last state and the checkpoint json (atomically, renamed last)."""
    import json

    from fvk_dolfinx.io import atomic_write

    files = {}
    for b in branches:
        if b.x is not None:
            f = f"{name}_branch_{b.id}.dat"
            problem.write_state(b.x, b.lam, str(out / f))
            files[b.id] = f
    data = {"step": k, "lams": lams, "rows": table.rows, "ranks": comm.size,
            "header": table.header,
            "branches": [{"id": b.id, "born": b.born, "how": b.how, "lam": b.lam,
                          "active": b.active, "end": b.end, "state": files.get(b.id)}
                         for b in branches]}

    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1)

    atomic_write(comm, ck_path, write, collective=False)


def _dc_restore(problem, ck_path, out, branches, table, names, lams) -> int:
    """Branches from a checkpoint; the CSV trimmed to its committed rows. Returns the step."""
    import csv
    import json

    from fvk_dolfinx.continuation import PathPoint

    comm = problem.comm
    def read():
        with open(table.path, newline="") as f:
            return json.loads(ck_path.read_text()), list(csv.reader(f))

    try:  # read on rank 0: a missing or bad file fails on every rank, none left waiting
        data, rows = on_root(comm, read)
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot resume from {ck_path}: {e}") from None
    if data["ranks"] != comm.size:
        raise ValueError(f"{ck_path} was written with {data['ranks']} rank(s); resume with as "
                         f"many (now {comm.size})")
    done = [float(v) for v in data["lams"]][: int(data["step"]) + 1]
    if lams[: len(done)] != done:
        raise ValueError(f"{ck_path}: the strengths up to step {data['step']} ({done}) differ "
                         f"from the run's ({lams[:len(done)]})")
    header, rows = rows[0], rows[1:1 + data["rows"]]

    def trim():
        with open(table.path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)

    on_root(comm, trim)
    table.header, table.rows = data["header"], data["rows"]
    names[:] = table.header[len(_DC_COLUMNS):]
    for info in data["branches"]:
        b = Branch(info["id"], info["born"], info["how"], [], None, info["lam"], info["active"],
                   info["end"])
        if info["state"] is not None:
            b.x, _ = problem.read_state(str(out / info["state"]))
        branches.append(b)
    for r in rows:
        step, lam, bid, kind, stab, its = r[:6]
        branches[int(bid)].points.append(PathPoint(
            step=int(step), kind=kind if kind in ("fold", "bifurcation") else "regular",
            lam=float(lam), ds=0.0, newton_its=int(its), stability=int(stab) if stab else None,
            arclength=0.0, functionals={n: float(v) for n, v in zip(names, r[6:])}))
    return int(data["step"])
