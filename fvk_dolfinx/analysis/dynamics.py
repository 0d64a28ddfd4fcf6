"""Defect dynamics: point defects moving in physical time with kinetic laws (issue 21).

Each point defect moves with the velocity ``v = M F`` of its configurational force ``F =
-dPi/dx_o`` (:func:`~fvk_dolfinx.analysis.forces.defect_forces`, at the equilibrium of the
current positions): an edge dislocation glides along its Burgers vector ``m`` with mobility
``M_g`` and climbs across it with ``M_c`` (``v = M_g (F.m) m + M_c (F.p) p``, ``p = e3 x m``;
glide only by default, ``M_c = 0``, as in crystals), a wedge disclination moves isotropically
with ``M_d`` (:class:`Mobility`).

The positions are integrated by the embedded Heun/Euler pair: a step ``dt`` takes the Euler
point ``x_E = x + dt v(x)``, solves there (warm-started from the last equilibrium), and moves to
the Heun point ``x_H = x + dt (v(x) + v(x_E)) / 2``; ``|x_H - x_E|`` estimates the Euler
error, the step is rejected above ``tol`` and the next one scaled by ``0.8 sqrt(tol / err)``
(between 0.2 and 2). No defect moves more than a quarter of its gap to the nearest obstacle
or other defect in one step.

Events, not errors, at every accepted step (docs/derivations/dynamics.md): two opposite
defects (Burgers vectors or Frank angles summing to zero) closer than ``capture_radius``
annihilate (both removed, the run goes on); a defect within ``exit_distance`` of a free edge
leaves the sheet; a defect within ``stop_distance`` of a clamped or simply supported edge or a
pin stops the run with that event. Where the force can no longer be measured
(:class:`~fvk_dolfinx.analysis.annulus.ForceLimitError`) the same events fire with cause
"force"; two defects that are not opposite stop the run with "collision".
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import weakref
from collections.abc import Callable, Sequence

import numpy as np
from dolfinx import fem

from fvk_dolfinx.analysis.annulus import POINT_DEFECTS, ForceLimitError, distance_to_boundary
from fvk_dolfinx.analysis.equilibria import buckling_mode, perturbed
from fvk_dolfinx.analysis.forces import background_state, defect_forces
from fvk_dolfinx.analysis.search import find_stable_state
from fvk_dolfinx.analysis.trajectory import Trajectory, checkpoint_data, read_checkpoint
from fvk_dolfinx.defects import EdgeDislocation
from fvk_dolfinx.io import write_fields, write_json
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.supports import edge_facets
from fvk_dolfinx.utils import facet_segments, point_segment_distances

__all__ = ["GAP_FRACTION", "MAX_REJECTIONS", "Mobility", "checkpoint_files", "evolve_defects",
           "opposite"]

# The largest displacement of a defect in one step, as a fraction of its gap to the nearest
# other defect, pin or edge (a pair closes by at most half its gap per step).
GAP_FRACTION = 0.25
# Rejected steps in a row before the run stops ("step_failed").
MAX_REJECTIONS = 30
# Bisections of the fraction of a step at which a defect reaches its force's limit.
LANDING_BISECTIONS = 40
# The limit is approached by ordinary steps ending short of it (0.9 of the way) until it lies
# within this many tol of the defects; the last stretch is one Euler step (error ~ its length
# over the gap, on a stretch this short).
LANDING_REACH = 4.0
# Rounds of leaving an unstable equilibrium down its softest mode (stability=True).
BRANCH_ROUNDS = 3
# Step-size controller: safety factor and the bounds of the factor per step.
SAFETY, SHRINK_MIN, GROW_MAX = 0.8, 0.2, 2.0


@dataclasses.dataclass(frozen=True)
class Mobility:
    """Kinetic law ``v = M F`` per defect: dislocations glide (along ``m``, mobility
    ``glide``) and climb (across, ``climb``; 0: glide only), disclinations move isotropically
    (``disclination``). All finite and >= 0."""

    glide: float = 1.0
    climb: float = 0.0
    disclination: float = 1.0

    def __post_init__(self):
        for name in ("glide", "climb", "disclination"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"Mobility: {name} = {v!r} is not allowed; it must be a "
                                 "finite number >= 0")

    def velocity(self, defect, force) -> np.ndarray:
        """``v = M F`` for one defect."""
        F = np.asarray(force, dtype=float)
        if isinstance(defect, EdgeDislocation):
            m = np.asarray(defect.burgers, dtype=float)
            m = m / np.linalg.norm(m)
            p = np.array([-m[1], m[0]])
            return self.glide * (F @ m) * m + self.climb * (F @ p) * p
        return self.disclination * F


def opposite(a, b) -> bool:
    """Whether two point defects annihilate: Burgers vectors (or Frank angles) summing to
    zero (to 1e-9 of their size)."""
    if isinstance(a, EdgeDislocation) and isinstance(b, EdgeDislocation):
        s = np.add(a.burgers, b.burgers)
        return bool(np.linalg.norm(s) <= 1e-9 * np.linalg.norm(a.burgers))
    if isinstance(a, POINT_DEFECTS) and isinstance(b, POINT_DEFECTS) and \
            not isinstance(a, EdgeDislocation) and not isinstance(b, EdgeDislocation):
        return abs(a.angle + b.angle) <= 1e-9 * abs(a.angle)
    return False


_EDGES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _edge_segments(plate) -> dict[str, np.ndarray]:
    """Edge kind -> the boundary segments (n, 2, 2) of the edges of that kind, every rank's
    (collective, cached per geometry)."""
    key = plate.geometry
    if key not in _EDGES:
        out = {}
        for kind in ("free", "clamped", "simply_supported"):
            segs = facet_segments(plate.mesh, edge_facets(plate.geometry, plate.edge_kinds,
                                                          (kind,)))
            out[kind] = np.concatenate(plate.comm.allgather(segs))
        _EDGES[key] = out
    return _EDGES[key]


def _edge_distances(plate, site) -> dict[str, float]:
    """Edge kind -> distance from the site to the nearest edge of that kind (inf: none)."""
    p = np.asarray(site, dtype=float)[:2]
    return {k: float(np.min(point_segment_distances(p, s))) if len(s) else math.inf
            for k, s in _edge_segments(plate).items()}


def _check_settings(t_end, tol, capture_radius, exit_distance, stop_distance, max_steps,
                    dt, dt_max) -> None:
    checks = (("t_end", t_end, False), ("tol", tol, False), ("capture_radius", capture_radius,
                                                              False),
              ("exit_distance", exit_distance, True), ("stop_distance", stop_distance, True),
              ("dt", dt, False), ("dt_max", dt_max, False))
    for name, value, zero in checks:
        if value is None or (name == "dt_max" and value == math.inf):
            continue
        ok = isinstance(value, int | float) and math.isfinite(value) and (
            value >= 0 if zero else value > 0)
        if not ok:
            raise ValueError(f"evolve_defects: {name} = {value!r} is not allowed; it must be "
                             f"a finite number {'>= 0' if zero else '> 0'}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"evolve_defects: max_steps = {max_steps!r} is not allowed; it must "
                         "be an integer >= 1")


def _named(defects: list) -> list:
    """The defects with every point defect named (``d{i}`` where it has no name), names
    distinct."""
    out, seen = [], set()
    for i, d in enumerate(defects):
        if isinstance(d, POINT_DEFECTS):
            if d.name is None:
                d = dataclasses.replace(d, name=f"d{i}")
            if d.name in seen:
                raise ValueError(f"evolve_defects: two defects are named {d.name!r}; names "
                                 "address defects in the trajectory and must be distinct")
            seen.add(d.name)
        out.append(d)
    return out


def evolve_defects(factory: Callable, defects: Sequence, t_end: float, *,
                   mobility: Mobility | None = None, tol: float = 1e-3,
                   capture_radius: float = 0.05, exit_distance: float | None = None,
                   stop_distance: float | None = None, dt: float | None = None,
                   dt_max: float = math.inf, max_steps: int = 500,
                   solve: Callable | None = None, field_times: Sequence[float] = (),
                   output=None, name: str = "dynamics", resume: bool = False,
                   stability: bool = False, branch_amplitude: float = 0.05,
                   log: Callable[[str], None] | None = None) -> Trajectory:
    """Move the point defects in physical time with ``v = M F`` until ``t_end`` (collective).

    Args:
        factory: ``defects -> FvKPlate``, the plate for a defect list (the same mesh and
            degree each time; Dirac defects are cheapest: no core to resolve on the way).
        defects: the initial list; point defects (WedgeDisclination, EdgeDislocation) move,
            the other sources stay. Point defects are addressed by ``name`` (``d{i}`` if
            unnamed).
        t_end: the final time (> 0).
        mobility: the kinetic law (default :class:`Mobility`: glide 1, no climb,
            disclinations 1).
        tol: the local error allowed per step, a length (the Heun/Euler estimate).
        capture_radius: opposite defects closer than this annihilate.
        exit_distance: a defect closer than this to a free edge leaves the sheet (default
            capture_radius).
        stop_distance: closer than this to a clamped or simply supported edge or a pin the run
            stops (default capture_radius).
        dt: the first step (default from ``tol`` and the first velocities).
        dt_max: the largest step.
        max_steps: the limit of accepted steps.
        solve: ``solve(plate, initial) -> FvKState`` (default ``plate.solve(initial)``).
        field_times: times at which the fields are written (``output`` needed); the steps
            land on them.
        output: a folder for ``NAME_trajectory.csv`` (rewritten every step), ``NAME.json``,
            ``NAME_paths.png``, ``NAME_checkpoint.json`` + ``NAME_state.npz`` (every step)
            and the fields ``NAME_t{k}``; None: nothing written.
        name: the files' stem.
        resume: go on from ``output``'s checkpoint (``defects`` is the initial list of the
            run that wrote it: its fixed sources and its point defects by name).
        stability: count the unstable directions of every accepted equilibrium (a column
            ``stability``); an unstable one is left down its softest mode (Newton from it
            plus ``branch_amplitude`` x the mode, both signs, up to BRANCH_ROUNDS times while
            the count falls; far above threshold, where that fails, by the ramp search of
            ``find_stable_state``), recorded as a "branch_switch" event. Where Newton fails
            from the last state after an event, the sites are solved once more from flat.
        branch_amplitude: the size (max |w|) of that perturbation.
        log: a callable for progress lines.

    Returns:
        A :class:`~fvk_dolfinx.analysis.trajectory.Trajectory`.
    """
    _check_settings(t_end, tol, capture_radius, exit_distance, stop_distance, max_steps, dt,
                    dt_max)
    if field_times and output is None:
        raise ValueError("evolve_defects: field_times needs an output folder")
    run = _Run(factory, _named(list(defects)), mobility or Mobility(), solve, log)
    run.limits = (capture_radius,
                  capture_radius if exit_distance is None else exit_distance,
                  capture_radius if stop_distance is None else stop_distance)
    run.output = None if output is None else pathlib.Path(output)
    run.stem, run.tol, run.dt_max = name, float(tol), float(dt_max)
    run.field_times = sorted(float(t) for t in field_times if 0 <= t <= t_end)
    run.stability, run.amplitude = bool(stability), float(branch_amplitude)
    if resume:
        run.restore()
    run.dt = dt if run.dt is None else run.dt
    run.loop(float(t_end), int(max_steps))
    return run.traj



def checkpoint_files(output: pathlib.Path, name: str) -> tuple[pathlib.Path, pathlib.Path]:
    """The checkpoint of the run ``name`` in the folder ``output``: its JSON and its state."""
    return output / f"{name}_checkpoint.json", output / f"{name}_state.npz"


class _Run:
    """One dynamics run: the defects, the clock, the records."""

    def __init__(self, factory, defects, mobility, solve, log):
        self.factory, self.defects, self.mobility = factory, defects, mobility
        self.solve = solve or (lambda p, start: p.solve(start))
        self.log = log
        names = [d.name for d in defects if isinstance(d, POINT_DEFECTS)]
        self.traj = Trajectory(names)
        self.t, self.dt, self.step = 0.0, None, 0
        self.state, self.start_vec, self.background = None, None, None
        self.fields_done: list[int] = []
        self.rejected = 0
        self.stability, self.amplitude = False, 0.0

    # --- the defects ---------------------------------------------------------------------
    def points(self) -> list[int]:
        return [i for i, d in enumerate(self.defects) if isinstance(d, POINT_DEFECTS)]

    def sites(self) -> dict[str, np.ndarray]:
        return {self.defects[i].name: np.asarray(self.defects[i].site, dtype=float)[:2]
                for i in self.points()}

    def moved(self, sites: dict) -> list:
        out = []
        for d in self.defects:
            if isinstance(d, POINT_DEFECTS) and d.name in sites:
                xy = sites[d.name]
                d = dataclasses.replace(d, site=(float(xy[0]), float(xy[1])))
            out.append(d)
        return out

    def remove(self, names) -> None:
        self.defects = [d for d in self.defects if getattr(d, "name", None) not in names]

    # --- one evaluation: solve and forces ------------------------------------------------
    def evaluate(self, defects, start):
        """(state, plate, forces by name) at the positions of ``defects`` (collective);
        raises ForceLimitError or NewtonError."""
        plate = self.factory(defects)
        guess = None
        if start is not None:
            guess = fem.Function(plate.W)
            if guess.x.array.shape != start.shape:
                raise ValueError("evolve_defects: the factory must build every plate on the "
                                 "same mesh and degree (the last state warm-starts the next)")
            guess.x.array[:] = start
        state = self.solve(plate, guess)
        if self.background is None:
            self.background = background_state(plate, state.lam, initial=state) or False
        found = defect_forces(state, background=self.background)
        names = {f["index"]: defects[f["index"]].name for f in found}
        return state, plate, {names[f["index"]]: np.array(f["force"]) for f in found}

    def evaluate_here(self):
        """:meth:`evaluate` at the current sites from the last equilibrium; where Newton fails
        from it (an annihilation or exit changed the state too much for a warm start), once
        more from the new plate's own start (flat; with ``stability`` the branch is then found
        again by :meth:`down_the_mode`)."""
        try:
            return self.evaluate(self.defects, self.start_vec)
        except NewtonError as e:
            if self.start_vec is None:
                raise
            self.say(f"t = {self.t:.6g}: Newton failed from the last state ({str(e)[:80]}); "
                     "solving from the flat state")
            return self.evaluate(self.defects, None)

    def down_the_mode(self, state, plate, forces):
        """An unstable equilibrium left down its softest mode (both signs, BRANCH_ROUNDS
        rounds while the count falls), else (far above threshold, where Newton from a
        perturbed flat state lands on other unstable stationary points) by the ramp search
        (:func:`~fvk_dolfinx.analysis.search.find_stable_state`); the "branch_switch" event
        with the counts."""
        first, best = state.stability, self.mode_rounds(state, plate)
        how = "down its softest mode"
        if best.stability > 0:
            try:
                ramp, _ = find_stable_state(plate, initial="ramp", log=self.say)
            except (NewtonError, RuntimeError) as e:
                self.say(f"branch switch: the ramp search failed ({str(e)[:100]})")
            else:
                if ramp.stability < best.stability:
                    best, how = ramp, "by a ramp of the defects' strength (the softest mode " \
                        "alone does not reach a stable state this far above threshold)"
        if best is state:
            return state, forces
        self.record("branch_switch", [], math.nan, "stability",
                    f"unstable equilibrium ({first} direction(s)) left {how}: "
                    f"{best.stability} unstable direction(s), max|w| = "
                    f"{best.max_abs_deflection():.4g}")
        found = defect_forces(best, background=self.background)
        return best, {self.defects[f["index"]].name: np.array(f["force"]) for f in found}

    def mode_rounds(self, state, plate):
        """Newton from the state plus +-branch_amplitude x its softest mode, BRANCH_ROUNDS
        rounds while the count of unstable directions falls; the best state found."""
        best = state
        for _ in range(BRANCH_ROUNDS):
            _, mode = buckling_mode(plate, best)
            found = []
            for sign in (1.0, -1.0):
                try:
                    found.append(self.solve(plate, perturbed(plate, best, mode,
                                                             sign * self.amplitude)))
                except NewtonError:
                    continue
            better = [s for s in found if s.stability < best.stability]
            if not better:
                break
            best = min(better, key=lambda s: (s.stability, s.energies()["pi"]))
            if best.stability == 0:
                break
        return best

    def velocities(self, forces: dict) -> dict[str, np.ndarray]:
        by_name = {self.defects[i].name: self.defects[i] for i in self.points()}
        return {n: self.mobility.velocity(by_name[n], F) for n, F in forces.items()}

    # --- the run ---------------------------------------------------------------------------
    def loop(self, t_end: float, max_steps: int) -> None:
        self.plate = None
        self.dt_taken = 0.0 if not self.traj.rows else self.dt_taken
        while True:
            if self.plate is None:  # the geometry, edges and pins the events are judged on
                self.plate = self.factory(self.defects)
            if self.events_at_sites():
                break
            try:
                state, plate, forces = self.evaluate_here()
            except ForceLimitError as e:
                if self.limit_event(e):
                    continue
                break
            except NewtonError as e:
                self.stop("solve_failed", [], math.nan, "solver", f"Newton failed: {e}")
                break
            if self.stability and state.stability > 0:
                state, forces = self.down_the_mode(state, plate, forces)
            self.accept(state, plate, forces)
            if not self.points():
                self.traj.reason = "empty"
                break
            if self.t >= t_end * (1 - 1e-12):
                self.traj.reason = "t_end"
                break
            if self.step >= max_steps:
                self.traj.reason = "steps"
                break
            if not self.advance(forces, t_end):
                break
        self.finish()

    def advance(self, forces: dict, t_end: float) -> bool:
        """One accepted Heun/Euler step (rejected ones retried with a smaller dt); False when
        no step is accepted after MAX_REJECTIONS tries."""
        v1 = self.velocities(forces)
        x = self.sites()
        vmax = max((np.linalg.norm(v) for v in v1.values()), default=0.0)
        if vmax == 0.0:
            dt = min(t_end - self.t, self.dt_max)
        else:
            dt = self.dt if self.dt is not None else self.gap_cap(x, v1)
        tries = 0
        while tries < MAX_REJECTIONS:
            dt = min(dt, self.dt_max, t_end - self.t, self.gap_cap(x, v1))
            upcoming = [t for t in self.field_times if t > self.t * (1 + 1e-12)]
            if upcoming and self.t + dt > upcoming[0]:
                dt = upcoming[0] - self.t
            xe = {n: x[n] + dt * v1[n] for n in x}
            try:
                _, plate, f2 = self.evaluate(self.moved(xe), self.start_vec)
            except (ForceLimitError, NewtonError) as e:
                f = self.landing(x, v1, dt, e) if isinstance(e, ForceLimitError) else None
                reach = None if f is None else max(f * dt * np.linalg.norm(v1[n]) for n in x)
                if reach is not None and reach > LANDING_REACH * self.tol:
                    dt, tries = 0.9 * f * dt, tries + 1  # a step to just short of the limit
                    continue
                if f is not None:  # the limit is within reach: go there (Euler), the event
                    self.defects = self.moved({n: x[n] + f * dt * v1[n] for n in x})
                    self.t += f * dt
                    self.step += 1
                    self.dt_taken = f * dt
                    return self.limit_event(ForceLimitError(
                        f"{self.defects[e.index].name} reached the distance its force needs "
                        f"({e.limit:.4g}); a step further: {e}", e.kind, e.index, e.other,
                        e.limit, e.limit))
                self.say(f"step rejected at dt = {dt:.3g}: {str(e)[:100]}")
                dt, tries = 0.25 * dt, tries + 1
                continue
            plate.destroy()
            v2 = self.velocities(f2)
            err = max((0.5 * dt * np.linalg.norm(v2[n] - v1[n]) for n in x), default=0.0)
            factor = GROW_MAX if err == 0 else min(GROW_MAX, max(
                SHRINK_MIN, SAFETY * math.sqrt(self.tol / err)))
            if err <= self.tol:
                self.defects = self.moved({n: x[n] + 0.5 * dt * (v1[n] + v2[n]) for n in x})
                self.t += dt
                self.step += 1
                self.dt_taken, self.dt = dt, dt * factor
                return True
            dt, tries = dt * min(factor, 1.0), tries + 1
            self.rejected += 1
        self.stop("step_failed", list(x), math.nan, "solver",
                  f"no step accepted after {MAX_REJECTIONS} tries (last dt = {dt:.3g})")
        return False

    def landing(self, x: dict, v: dict, dt: float, e: ForceLimitError) -> float | None:
        """The fraction of the Euler step ``x + dt v`` at which the obstacle of ``e`` comes to
        the distance its force needs (bisection on the distance, no solve), or None where the
        step does not cross it (the trial failed for another reason: the step is rejected)."""
        name = self.defects[e.index].name
        other = None if e.other is None else self.defects[e.other].name
        pins = [self.plate.site(p)[:2] for p in self.plate.pins]

        def gap(f):
            xi = x[name] + f * dt * v[name]
            if other is not None:
                return float(np.linalg.norm(xi - x[other] - f * dt * v[other])) - e.limit
            if e.kind == "boundary":
                return distance_to_boundary(self.plate, xi) - e.limit
            return min((float(np.linalg.norm(xi - p)) for p in pins), default=math.inf) \
                - e.limit

        if gap(1.0) > 0:
            return None
        if gap(0.0) <= 0:
            return 0.0
        lo, hi = 0.0, 1.0
        for _ in range(LANDING_BISECTIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if gap(mid) > 0 else (lo, mid)
        return hi

    def gap_cap(self, x: dict, v: dict) -> float:
        """The largest dt moving no defect more than GAP_FRACTION of its gap to the nearest
        other defect, pin or edge."""
        cap = math.inf
        pins = [self.plate.site(p)[:2] for p in self.plate.pins]
        for n, xy in x.items():
            speed = float(np.linalg.norm(v[n]))
            if speed == 0:
                continue
            gaps = [distance_to_boundary(self.plate, xy)]
            gaps += [float(np.linalg.norm(xy - y)) for m, y in x.items() if m != n]
            gaps += [float(np.linalg.norm(xy - p)) for p in pins]
            cap = min(cap, GAP_FRACTION * min(gaps) / speed)
        return cap

    # --- events ----------------------------------------------------------------------------
    def events_at_sites(self) -> bool:
        """Annihilations, exits and stops at the current sites; True if the run stops."""
        cap, exit_d, stop_d = self.limits
        sites = self.sites()
        by_name = {self.defects[i].name: self.defects[i] for i in self.points()}
        pairs = sorted((float(np.linalg.norm(sites[a] - sites[b])), a, b)
                       for a in sites for b in sites
                       if a < b and opposite(by_name[a], by_name[b]))
        gone: set[str] = set()
        for dist, a, b in pairs:
            if dist < cap and a not in gone and b not in gone:
                gone |= {a, b}
                self.record("annihilation", [a, b], dist, "capture",
                            f"{a} and {b} annihilated at distance {dist:.4g} (capture radius "
                            f"{cap:.4g})")
        for n, xy in sites.items():
            if n in gone:
                continue
            edges = _edge_distances(self.plate, xy)
            if edges["free"] < exit_d:
                gone.add(n)
                self.record("exit", [n], edges["free"], "capture",
                            f"{n} left the sheet at a free edge (distance {edges['free']:.4g}"
                            f" < {exit_d:.4g})")
        self.remove(gone)
        for n, xy in self.sites().items():
            edges = _edge_distances(self.plate, xy)
            for kind in ("clamped", "simply_supported"):
                if edges[kind] < stop_d:
                    self.stop(f"{kind}_edge", [n], edges[kind], "capture",
                              f"{n} reached a {kind.replace('_', ' ')} edge (distance "
                              f"{edges[kind]:.4g} < {stop_d:.4g})")
                    return True
            for p in self.plate.pins:
                d = float(np.linalg.norm(xy - self.plate.site(p)[:2]))
                if d < stop_d:
                    self.stop("pin", [n], d, "capture", f"{n} reached the pin at "
                              f"{tuple(map(float, self.plate.site(p)[:2]))} (distance {d:.4g})")
                    return True
        return False

    def limit_event(self, e: ForceLimitError) -> bool:
        """The event of a force that cannot be measured; True if the run goes on."""
        name = self.defects[e.index].name
        if e.kind == "collision":
            other = self.defects[e.other]
            if opposite(self.defects[e.index], other):
                self.record("annihilation", sorted([name, other.name]), e.distance, "force",
                            str(e))
                self.remove({name, other.name})
                return True
            self.stop("collision", sorted([name, other.name]), e.distance, "force", str(e))
            return False
        if e.kind == "boundary":
            edges = _edge_distances(self.plate, self.defects[e.index].site)
            kind = min(edges, key=edges.get)
            if kind == "free":
                self.record("exit", [name], e.distance, "force", str(e))
                self.remove({name})
                return True
            self.stop(f"{kind}_edge", [name], e.distance, "force", str(e))
            return False
        self.stop("pin" if "pin" in str(e) else "obstacle", [name], e.distance, "force", str(e))
        return False

    def record(self, kind, names, distance, cause, message) -> None:
        self.traj.events.append({"kind": kind, "t": self.t, "step": self.step,
                                 "defects": list(names), "distance": float(distance),
                                 "cause": cause, "message": message})
        self.say(f"t = {self.t:.6g}: {kind}: {message}")

    def stop(self, kind, names, distance, cause, message) -> None:
        self.record(kind, names, distance, cause, message)
        self.traj.reason = kind

    def say(self, message: str) -> None:
        if self.log is not None:
            self.log(message)

    # --- records and files -----------------------------------------------------------------
    def accept(self, state, plate, forces: dict) -> None:
        """Keep the equilibrium of an accepted step: its row, the files, the checkpoint."""
        if self.state is not None and self.state.plate is not plate:
            self.state.plate.destroy()
        self.state, self.plate = state, plate
        self.start_vec = state.u.x.array.copy()
        row = {"step": self.step, "t": self.t, "dt": self.dt_taken,
               "pi": state.energies()["pi"], "max_abs_w": state.max_abs_deflection(),
               "alive": len(self.points()), "rejected": self.rejected}
        if self.stability:
            row["stability"] = state.stability
        sites = self.sites()
        for n in self.traj.names:
            xy, F = sites.get(n), forces.get(n)
            row.update({f"x_{n}": math.nan if xy is None else float(xy[0]),
                        f"y_{n}": math.nan if xy is None else float(xy[1]),
                        f"Fx_{n}": math.nan if F is None else float(F[0]),
                        f"Fy_{n}": math.nan if F is None else float(F[1])})
        self.traj.rows.append(row)
        self.rejected = 0
        self.say(f"step {self.step}: t = {self.t:.6g}, dt = {self.dt_taken:.3g}, "
                 f"{row['alive']} defect(s), Pi = {row['pi']:.6g}")
        if self.output is None:
            return
        comm = plate.comm
        for k, tk in enumerate(self.field_times):
            if k not in self.fields_done and abs(self.t - tk) <= 1e-12 * max(1.0, abs(tk)):
                write_fields(state, self.output / f"{self.stem}_t{k}")
                self.fields_done.append(k)
        self.traj.write_csv(comm, self.output / f"{self.stem}_trajectory.csv")
        checkpoint, state_file = checkpoint_files(self.output, self.stem)
        plate.write_state(state.u.x.petsc_vec, state.lam, str(state_file))
        write_json(comm, checkpoint_data(self.traj, self.t, self.dt, sites, self.fields_done,
                                         state_file.name), checkpoint)

    def finish(self) -> None:
        self.traj.state = self.state
        self.traj.defects = list(self.defects)
        if self.output is None or self.state is None:
            return
        comm = self.state.plate.comm
        self.traj.write_json(comm, self.output / f"{self.stem}.json")
        boundary = np.concatenate(list(_edge_segments(self.state.plate).values()))
        self.traj.plot_paths(comm, self.output / f"{self.stem}_paths.png", boundary=boundary)

    def restore(self) -> None:
        """The run so far from ``output``'s checkpoint: rows, events, clock, the defects left
        at their sites, the last state as the first guess (collective)."""
        if self.output is None:
            raise ValueError("evolve_defects: resume needs the output folder of the run")
        plate = self.factory(self.defects)
        data = read_checkpoint(plate.comm, checkpoint_files(self.output, self.stem)[0])
        if data["names"] != self.traj.names:
            raise ValueError(f"evolve_defects: the checkpoint's defects {data['names']} are "
                             f"not those given {self.traj.names}; resume with the run's "
                             "initial defect list")
        sites = {n: np.asarray(xy, dtype=float) for n, xy in data["sites"].items()}
        self.remove(set(self.traj.names) - set(sites))
        self.defects = self.moved(sites)
        last = data["rows"].pop()  # recomputed by the first evaluation
        self.traj.rows, self.traj.events = data["rows"], data["events"]
        self.t, self.dt, self.step = float(data["t"]), float(data["dt"]), int(last["step"])
        self.dt_taken, self.rejected = float(last["dt"]), int(last["rejected"])
        self.fields_done = list(data["fields_done"])
        x, _ = plate.read_state(str(self.output / data["state_file"]))
        u = fem.Function(plate.W)
        u.x.petsc_vec.array[:] = x.array_r
        u.x.scatter_forward()
        self.start_vec = u.x.array.copy()
        x.destroy()
        plate.destroy()
