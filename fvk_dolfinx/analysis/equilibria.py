"""Equilibria of a plate: the unstable modes of a state, and every equilibrium reachable from a
set of starts by deflation (issue 12).

- :func:`buckling_modes` (and :func:`buckling_mode`): unstable directions of a state (Schur
  complement of the Phi block);
- :func:`equilibria`: every equilibrium reachable from the flat state, its buckling modes and
  the typical shapes, by deflated Newton (:mod:`fvk_dolfinx.solvers.deflation`), with
  stability count, energy, max|w| and symmetry family; table (CSV) and contact sheet;
- the pieces the stable-state search (:mod:`fvk_dolfinx.analysis.search`) and the deflated
  continuation (:mod:`fvk_dolfinx.analysis.deflated_continuation`) share: perturbations along
  a mode, the typical shapes, the amplitude ladder, the w -> -w symmetry.

Method and measurements: docs/EQUILIBRIA.md.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
from dolfinx import fem

from fvk_dolfinx import defects as df
from fvk_dolfinx import plotting
from fvk_dolfinx.analysis.buckling import (
    FlatStateError,
    buckling_mode,
    buckling_modes,
    critical_strength,
)
from fvk_dolfinx.analysis.symmetry import OrbitKey, same_orbit, soft_spectrum, symmetry_centre
from fvk_dolfinx.io import atomic_write
from fvk_dolfinx.solvers.deflation import (
    Deflation,
    DeflationNorm,
    deflated_newton,
    plate_scales,
)
from fvk_dolfinx.solvers.newton import workspace
from fvk_dolfinx.state import FvKState, evaluate
from fvk_dolfinx.utils import (
    bounding_box,
    global_max,
    owned_cells_containing,
    owned_subspace_dofs,
    points_found,
)

__all__ = [
    "Equilibrium",
    "EquilibriaResult",
    "as_state",
    "buckling_mode",
    "buckling_modes",
    "default_amplitudes",
    "equilibria",
    "is_w_symmetric",
    "perturbed",
    "residual_scale",
    "typical_shapes",
]


# --- starts: perturbations, shapes, amplitudes ----------------------------------------------


def perturbed(plate, state, shape: fem.Function, amplitude: float) -> fem.Function:
    """``state.u`` with ``amplitude * shape / max|shape|`` added to w."""
    dofs = plate.V[0][1]
    peak = global_max(plate.comm, float(np.max(np.abs(shape.x.array), initial=0.0)))
    u = state.u.copy()
    if peak > 0:
        u.x.array[dofs] += (amplitude / peak) * shape.x.array
    return u


def typical_shapes(plate, site) -> dict[str, Callable]:
    """Saddle, cone, cap and cone with a saddle far field about a site, both signs
    (``"saddle+"``, ``"saddle-"``, ...; functions of the coordinates)."""
    o = plate.site(site)
    x = plate.mesh.geometry.x
    radius = global_max(plate.comm, float(np.max(np.hypot(x[:, 0] - o[0], x[:, 1] - o[1]),
                                                 initial=0.0)))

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
        # A cone at the core with a saddle far field: a positive disclination screened by a
        # positive Laplacian of the disclination density (the paper's disclination growth,
        # second series) is stable only there (measured at h = 0.2).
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
    for d in plate.defects:
        if isinstance(d, df.BendingGrowth | df.FoldLine | df.ReferenceShape):
            return False
        if isinstance(d, df.PlasticDensities) and d.Omega_p is not None:
            return False
    return True


def default_amplitudes(plate, state=None) -> tuple[float, ...]:
    """The perturbation ladder (max norm) along a unit mode: the thickness ``t`` (see
    :func:`~fvk_dolfinx.solvers.deflation.plate_scales`), ``3 t`` and a tenth of the plate's
    size ``L`` (bounding-box diagonal); from a buckled state also half its own max|w|; each
    capped at ``L / 4``.

    Near threshold a buckled pitchfork state is a few thicknesses high (FvK), far above it a
    fraction of the size; deflation keeps a small start from falling back to the state it
    perturbs, so the ladder only has to reach the right basin.
    """
    t, _ = plate_scales(plate)
    lo, hi = bounding_box(plate.mesh)
    size = float(np.hypot(*(hi - lo)))
    ladder = [t, 3.0 * t, 0.1 * size]
    if state is not None and state.max_abs_deflection() > 0:
        ladder.append(0.5 * state.max_abs_deflection())
    return tuple(sorted({min(a, 0.25 * size) for a in ladder}))


def residual_scale(plate, lam: float) -> float:
    """``||F(0, lam)||``, the size of the sources at ``lam`` (the scale of the residual checks
    on equilibria: scaling E, D and the sources together changes nothing)."""
    F = workspace(plate).F
    zero = plate.create_state()
    zero.set(0.0)
    plate.residual(zero, lam, F)
    zero.destroy()
    return F.norm()


def as_state(plate, x: PETSc.Vec, lam: float, iterations: int = 0, residual=float("nan"),
             stability=None) -> FvKState:
    """An :class:`~fvk_dolfinx.state.FvKState` holding a copy of the vector ``x``."""
    u = fem.Function(plate.W, name="state")
    x.copy(u.x.petsc_vec)
    u.x.scatter_forward()
    return FvKState(plate, u, lam, iterations, residual, stability=stability)


def _mirror_w(plate, state) -> fem.Function:
    """The state with w -> -w (a solution too when :func:`is_w_symmetric`)."""
    u = state.u.copy()
    u.x.array[plate.V[0][1]] *= -1.0
    return u


# --- the equilibria -------------------------------------------------------------------------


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
        family: Symmetry family id (states mapped to each other by w -> -w, a mirror image or
            a continuous symmetry: see :func:`~fvk_dolfinx.analysis.symmetry.same_orbit`).
        iterations: Newton iterations of the solve that found it.
        residual: ||F|| at the state (the undeflated residual).
        order: Discovery order (the table is sorted by stability and Pi instead).
        soft_modes: Near-zero eigenvalues of its reduced Hessian (a Goldstone mode:
            :func:`~fvk_dolfinx.analysis.symmetry.soft_spectrum`; -1: not computed).
        orbit: Its family is a continuous orbit (a member has a soft mode): the members are
            one state in different orientations, their differences (Pi, stability) the mesh's.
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
    soft_modes: int = -1
    orbit: bool = False

    @classmethod
    def of(cls, state, how: str, iterations: int, residual: float) -> Equilibrium:
        """The equilibrium of a state found from ``how``."""
        plate = state.plate
        owned, _ = owned_subspace_dofs(plate.W, *plate.V[0])
        soft = -1 if state.spectrum is None else state.spectrum.soft
        return cls(state, how, state.stability, state.energies()["pi"],
                   state.max_abs_deflection(), plate.signed_extreme(state.u.x.array[owned]),
                   iterations=iterations, residual=residual, soft_modes=soft)

    def row(self, index: int) -> dict:
        return {"index": index, "order": self.order, "family": self.family,
                "stability": self.stability, "pi": self.pi, "max_abs_w": self.max_abs_w,
                "w_extreme": self.w_extreme, "soft_modes": self.soft_modes,
                "soft_gap": (self.state.spectrum.gap if self.state.spectrum is not None
                             and self.soft_modes > 0 else None),
                "orbit": self.orbit, "iterations": self.iterations, "residual": self.residual,
                "start": self.start}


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
        panels = [(plotting.surface_data(e.state),
                   f"#{i} fam {e.family}: {e.stability} unstable, Pi {e.pi:.6g}")
                  for i, e in enumerate(self.found)]
        comm = self.found[0].state.plate.comm
        return plotting.contact_sheet(panels, path, ncols=ncols, title=title, comm=comm)


class _Families:
    """Tell equilibria apart up to the symmetries w -> -w (when :func:`is_w_symmetric`) and
    the mirror images x -> -x, y -> -y about the bounding-box centre (when the mirrored sample
    points are in the plate): two states are one family when they have the same stability
    count and Pi (relative 1e-7) and w of one, mapped, equals w of the other at sample points
    (relative 1e-3, after removing the best affine fit: with pins a mirror image differs from
    the mirrored solution by a rigid motion). Then the continuous symmetries: a state with a
    soft mode on the orbit of a member of a family
    (:func:`~fvk_dolfinx.analysis.symmetry.same_orbit`, about
    :func:`~fvk_dolfinx.analysis.symmetry.symmetry_centre`) joins it."""

    def __init__(self, plate, w_symmetric: bool, n: int = 9):
        lo, hi = bounding_box(plate.mesh)
        c = 0.5 * (lo + hi)
        g = np.linspace(-0.9, 0.9, n)
        X, Y = np.meshgrid(c[0] + 0.5 * (hi[0] - lo[0]) * g, c[1] + 0.5 * (hi[1] - lo[1]) * g)
        pts = np.column_stack([X.ravel(), Y.ravel()])
        maps = {"id": np.array([1.0, 1.0]), "x": np.array([-1.0, 1.0]),
                "y": np.array([1.0, -1.0]), "xy": np.array([-1.0, -1.0])}
        images = {k: c + (pts - c) * s for k, s in maps.items()}
        inside = np.all([points_found(plate.comm, owned_cells_containing(plate.mesh, p)) > 0
                         for p in images.values()], axis=0)
        self.images = {k: p[inside] for k, p in images.items()}
        self.signs = (1.0, -1.0) if w_symmetric else (1.0,)
        A = np.column_stack([np.ones(int(inside.sum())), self.images["id"]])
        self._proj = np.eye(len(A)) - A @ np.linalg.pinv(A) if len(A) else np.zeros((0, 0))
        self.samples: list[tuple] = []
        self.plate, self.centre = plate, symmetry_centre(plate)
        self.orbits: list[tuple[int, OrbitKey]] = []  # (family, key) of the soft states

    def key(self, state) -> dict:
        w = state.u.sub(0)
        return {k: self._proj @ evaluate(w, np.column_stack([p, np.zeros(len(p))]))
                for k, p in self.images.items()}

    def assign(self, e: Equilibrium) -> int:
        """The family of ``e`` (a new one if it matches none); collective."""
        k = self.key(e.state)
        fam = next((f for f, (other, ok) in enumerate(self.samples)
                    if self._same(e, k, other, ok)), None)
        if e.soft_modes > 0:
            ok = OrbitKey.of(e.state, self.centre)
            if fam is None:
                signs = self.signs
                fam = next((f for f, other in self.orbits
                            if same_orbit(self.plate.comm, ok, other, signs)), None)
            self.orbits.append((len(self.samples) if fam is None else fam, ok))
        if fam is None:
            self.samples.append((e, k))
            fam = len(self.samples) - 1
        return fam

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


@dataclasses.dataclass
class _Settings:
    """The options of :func:`equilibria` that the enumeration reads."""

    starts: Sequence[str]
    amplitudes: Sequence[float] | None
    modes: int
    shapes_site: Any
    descend: bool
    repeat: int
    stop_at_stable: bool
    max_solves: int
    max_it: int
    pitchfork: bool


class _Enumeration:
    """The state of one :func:`equilibria` run: the deflation of every solution found, the
    pool of starts, the result."""

    def __init__(self, plate, lam: float, opts: _Settings, deflation: Deflation, log):
        self.plate, self.lam, self.opts, self.deflation, self.log = (
            plate, lam, opts, deflation, log)
        self.symmetric = is_w_symmetric(plate)
        self.scale = residual_scale(plate, lam)
        self.out = EquilibriaResult([])
        self.done = False
        self.zero = fem.Function(plate.W)
        self.pool: list = []  # (rung, source key, order, make, how, orbit family or None)
        self.families = _Families(plate, self.symmetric)
        self.closed: set[int] = set()  # orbit families a copy has joined

    def keep(self, e: Equilibrium) -> bool:
        """Add ``e`` to the result with its family; True when it joined the orbit of a
        family found before (a copy of a known state along a continuous symmetry)."""
        found = self.out.found
        e.order = len(found)
        known = {f.family for f in found}
        e.family = self.families.assign(e)
        found.append(e)
        return e.family in known and e.soft_modes > 0

    def record(self, r, how: str) -> bool:
        """Keep a solution (and its w -> -w mirror if that is one too); deflate them. True
        when it is a copy of a known state along a continuous symmetry (see :meth:`keep`)."""
        plate, lam, found = self.plate, self.lam, self.out.found
        s = as_state(plate, r.x, lam, r.iterations, r.residual, r.stability)
        soft_spectrum(plate, s)
        e = Equilibrium.of(s, how, r.iterations, r.residual)
        on_orbit = self.keep(e)
        if on_orbit:
            self.closed.add(e.family)
        self.deflation.add(r.x)
        self.log(f"#{len(found) - 1} from {how}: {e.stability} unstable, Pi = {e.pi:.8g}, "
                 f"max|w| = {e.max_abs_w:.4g} ({r.iterations} iterations)"
                 + (f"; {e.soft_modes} near-zero eigenvalue(s) (gap {s.spectrum.gap:.2e})"
                    if e.soft_modes > 0 else "")
                 + (f"; on the orbit of family {e.family}" if on_orbit else ""))
        if self.symmetric and e.max_abs_w > 0:
            m = _mirror_w(plate, s)  # (kept: its vector is used below)
            mx = m.x.petsc_vec
            F = workspace(plate).F
            plate.residual(mx, lam, F)
            res = F.norm()
            if res <= max(10 * r.residual, 1e-6 * self.scale):  # the mirror is a solution too
                ms = as_state(plate, mx, lam, 0, res, e.stability)
                ms.spectrum = s.spectrum  # the same under w -> -w
                self.keep(Equilibrium.of(ms, f"w -> -w of #{e.order}", 0, res))
                self.deflation.add(mx)
        if e.stability == 0 and self.opts.stop_at_stable:
            self.done = True
        return on_orbit

    def attempt(self, u0, how: str) -> None:
        """Deflated Newton from ``u0``, again (``repeat`` times) after each success that is not
        a copy of a known state along a continuous symmetry (more would be more copies)."""
        out, tries = self.out, 1 + self.opts.repeat
        while tries and not self.done and out.newton_solves < self.opts.max_solves:
            tries -= 1
            out.newton_solves += 1
            r = deflated_newton(self.plate, u0, self.lam, self.deflation,
                                max_it=self.opts.max_it)
            out.newton_iterations += r.iterations
            if not r.converged:
                out.failed_solves += 1
                self.log(f"from {how}: no new solution ({r.reason}, |F| = {r.residual:.2e})")
                r.x.destroy()
                return
            if self.record(r, how):
                return

    def copy(self, e: Equilibrium) -> bool:
        """Whether ``e`` is a soft state whose family has an earlier member (the orbit is
        already being explored from that one: no descent from its copies)."""
        return e.soft_modes > 0 and any(f.family == e.family and f.order < e.order
                                        for f in self.out.found)

    def add(self, tasks, key) -> None:
        """Queue ``(rung, make, how[, orbit family])`` tasks; the family tags a start along a
        soft mode of an orbit's member, dropped once the orbit is closed."""
        for rung, make, how, *tag in tasks:
            self.pool.append((rung, key, len(self.pool), make, how, tag[0] if tag else None))

    def mode_tasks(self, e: Equilibrium) -> list:
        """[(rung, make, how)]: perturbations of an unstable state along its unstable modes.

        For the flat state of a problem with a linear flat state, the modes of the buckling
        pencil (:func:`~fvk_dolfinx.analysis.buckling.critical_strength`) come first, each at the
        pitchfork estimate ``10 sqrt(D/E) sqrt(lam/lam_c - 1)`` of its critical strength
        (measured on edge1: 0.13 for max|w| = 0.1306), then twice and half that; then the
        unstable modes of the reduced Hessian (:func:`buckling_modes`) at the amplitudes; a
        start along a soft mode (a Goldstone mode: around the orbit) is tagged with the family.
        """
        plate, opts = self.plate, self.opts
        label = f"#{self.out.found.index(e)}"
        signs = (1.0,) if self.symmetric and e.max_abs_w == 0.0 else (1.0, -1.0)
        n = min(e.stability, opts.modes)
        tasks = []
        if e.max_abs_w == 0.0 and opts.pitchfork:
            tasks += _pitchfork_tasks(plate, e, self.lam, n, signs, label)
        ms = [m for m in buckling_modes(plate, e.state, nev=n) if m[0] < 0]
        spec = e.state.spectrum
        soft = spec.eigenvalues[:spec.soft] if spec is not None else ()
        for rung, a in enumerate(opts.amplitudes or default_amplitudes(plate, e.state)):
            for i, (mu, shape) in enumerate(ms):
                tag = e.family if any(abs(mu - v) <= 1e-6 * abs(v) for v in soft) else None
                for sign in signs:
                    tasks.append((rung, lambda e=e, shape=shape, b=sign * a: perturbed(
                        plate, e.state, shape, b), f"{label} {sign * a:+.3g} x mode {i}", tag))
        return tasks

    def shape_tasks(self) -> list:
        """[(rung, make, how)]: Phi = 0 and the typical shapes at each amplitude."""
        plate, opts = self.plate, self.opts
        site = opts.shapes_site
        if site is None:
            site = 0.5 * sum(bounding_box(plate.mesh))
        flat0 = as_state(plate, self.zero.x.petsc_vec, self.lam)
        tasks = []
        for rung, a in enumerate(opts.amplitudes or default_amplitudes(plate)):
            for name, shape in typical_shapes(plate, site).items():
                if self.symmetric and name.endswith("-"):
                    continue  # the mirror image of the "+" shape's result
                f = fem.Function(plate.V[0][0])
                f.interpolate(shape)
                tasks.append((rung, lambda f=f, a=a: perturbed(plate, flat0, f, a),
                              f"{name} {a:.3g}"))
        return tasks

    def run(self) -> None:
        """The flat start, then the pool of starts until it is empty, the budget spent or
        (``stop_at_stable``) a stable state found."""
        found, starts = self.out.found, self.opts.starts
        if "flat" in starts:
            self.attempt(self.zero, "w = Phi = 0")
        # One pool of starts, taken rung by rung of the amplitude ladders, and within a rung
        # from the least unstable source of lowest Pi (the flat state's modes, then the
        # typical shapes, then the states found): a cascade flat -> 1 unstable direction ->
        # stable is followed without exhausting the flat state's ladder first.
        if "modes" in starts and found and found[0].max_abs_w == 0.0 and found[0].stability > 0:
            self.add(self.mode_tasks(found[0]), (found[0].stability, found[0].pi, 0))
        if "shapes" in starts:
            self.add(self.shape_tasks(), (found[0].stability if found else 0, math.inf, 1))
        seen = {id(found[0])} if found else set()
        while not self.done and self.out.newton_solves < self.opts.max_solves:
            if self.opts.descend:
                for e in list(found):
                    if id(e) not in seen and e.stability > 0 and e.max_abs_w > 0 \
                            and not e.start.startswith("w -> -w") and not self.copy(e):
                        seen.add(id(e))
                        self.add(self.mode_tasks(e), (e.stability, e.pi, 2))
            if not self.pool:
                break
            self.pool.sort(key=lambda q: q[:3])
            _, _, _, make, how, tag = self.pool.pop(0)
            if tag in self.closed:
                self.log(f"from {how}: skipped (along the soft mode of the orbit of family "
                         f"{tag}, found already)")
                continue
            self.attempt(make(), how)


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
        power, shift: Of the deflation (:class:`~fvk_dolfinx.solvers.deflation.Deflation`).
        max_it: Newton iterations per solve.
        w_scale, phi_scale: Of its norm (:class:`~fvk_dolfinx.solvers.deflation.DeflationNorm`).
        pitchfork: From a flat state linear in the strength, start along the modes of the
            buckling pencil first, at their pitchfork amplitude estimates.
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
    opts = _Settings(starts, amplitudes, modes, shapes_site, descend, repeat, stop_at_stable,
                     max_solves, max_it, pitchfork)
    saved_u, saved_lam = plate.u.x.array.copy(), plate.lam
    lam = plate.lam if lam is None else float(lam)
    plate.lam = lam
    deflation = Deflation(plate, power=power, shift=shift,
                          norm=DeflationNorm(plate, w_scale, phi_scale))
    run = _Enumeration(plate, lam, opts, deflation, log or (lambda _m: None))
    try:
        run.run()
    finally:
        deflation.destroy()
        plate.u.x.array[:] = saved_u
        plate.lam = saved_lam
    out = run.out
    orbits = {e.family for e in out.found if e.soft_modes > 0}
    for e in out.found:
        e.orbit = e.family in orbits
    out.found.sort(key=lambda e: (e.stability, e.pi))
    return out


def _pitchfork_tasks(plate, e, lam, n, signs, label):
    """Starts along the buckling pencil's modes of a linear flat state (see
    ``_Enumeration.mode_tasks``); none when the flat state is not linear in the strength."""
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
                tasks.append((rung, lambda b=s * factor * a, mode=mode: perturbed(
                    plate, e.state, mode, b), f"{label} {s * factor * a:+.3g} x pencil mode {i}"))
    return tasks
