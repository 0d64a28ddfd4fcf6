"""The stable-state search of the case runner (:func:`find_stable_state`).

Strategy ``"deflation"`` (the default) is :func:`~fvk_dolfinx.analysis.equilibria.equilibria`
stopped at the first stable state; ``"search"``, ``"flat"``, ``"bump"``, ``"shapes"`` and
``"ramp"`` are the earlier heuristics (Newton from chosen starts, then down the unstable modes).
One small function per strategy, chosen from :data:`STRATEGIES`. Measurements:
docs/EQUILIBRIA.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from dolfinx import fem

from fvk_dolfinx.analysis.equilibria import (
    buckling_modes,
    default_amplitudes,
    equilibria,
    is_w_symmetric,
    perturbed,
    typical_shapes,
)
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.utils import bounding_box

__all__ = ["STRATEGIES", "find_stable_state"]


def _better(a, b):
    """The preferred of two states: fewer unstable directions, then lower Pi."""
    ka, kb = a.stability, b.stability
    if ka != kb:
        return a if ka < kb else b
    return a if a.energies()["pi"] <= b.energies()["pi"] else b


def _bump(plate, site, width: float):
    xy = plate.site(site)
    return lambda x: np.exp(-((x[0] - xy[0]) ** 2 + (x[1] - xy[1]) ** 2) / width**2)


class _Heuristic:
    """What the heuristic strategies share: Newton from a start, counted in ``info``, and
    the descent down the unstable modes of a state."""

    def __init__(self, plate, strategy: str, amplitude, site, width, rounds, ramp_steps,
                 snes_options, exhaustive, log):
        self.plate, self.site, self.width = plate, site, width
        self.amplitude = 0.05 if amplitude is None else amplitude
        self.rounds, self.ramp_steps = rounds, ramp_steps
        self.snes_options, self.exhaustive, self.log = snes_options, exhaustive, log
        self.info = {"flat_stability": None, "rounds": 0, "newton_solves": 0,
                     "newton_iterations": 0, "failed_solves": 0, "eigenvalues": [],
                     "strategy": strategy}
        plate.u.x.array[:] = 0.0
        self.symmetric = is_w_symmetric(plate)
        self.target = plate.lam
        self.zero = plate.u.copy()

    def attempt(self, u0: fem.Function | None, perturbation=None):
        """``plate.solve`` from ``u0`` (plus a perturbation); None if Newton fails."""
        info = self.info
        info["newton_solves"] += 1
        try:
            s = self.plate.solve(u0, perturbation=perturbation, amplitude=self.amplitude,
                                 snes_options=self.snes_options)
        except NewtonError as e:
            info["failed_solves"] += 1
            info["newton_iterations"] += e.iterations
            return None
        info["newton_iterations"] += s.iterations
        return s

    def flat(self):
        """Newton from w = Phi = 0 (the state, or None)."""
        state = self.attempt(self.zero)
        if state is not None:
            self.info["flat_stability"] = state.stability
            ramp = self.info["strategy"] == "ramp"
            self.log(f"flat start{f' at strength {self.plate.lam:.4g}' if ramp else ''}: "
                     f"{state.iterations} Newton iterations, max|w| = "
                     f"{state.max_abs_deflection():.4g}, unstable directions: {state.stability}")
        return state

    def flat_or_fail(self):
        state = self.flat()
        if state is None:
            self.plate.lam = self.target
            raise RuntimeError("Newton does not converge from the flat state w = Phi = 0")
        return state

    def round(self, state, r: int):
        """One round of the descent: the best result from ``state`` perturbed along each of
        its (at most 3) unstable modes, both signs; None if there is none."""
        modes = [m for m in buckling_modes(self.plate, state, nev=min(state.stability, 3))
                 if m[0] < 0]
        self.info["eigenvalues"].append([m[0] for m in modes])
        if not modes:
            self.log("search: no negative eigenvalue of the reduced Hessian found; stopping")
            return None
        best = None
        # From w = 0 of a problem symmetric under w -> -w, +mode and -mode mirror each other.
        mirrored = self.symmetric and state.max_abs_deflection() == 0.0
        for i, (value, shape) in enumerate(modes):
            for sign in (1.0,) if mirrored else (1.0, -1.0):
                s = self.attempt(perturbed(self.plate, state, shape, sign * self.amplitude))
                if s is None:
                    continue
                self.log(f"search round {r + 1}: mode {i} (eigenvalue {value:.3e}) x "
                         f"{sign:+.0f}: unstable directions {s.stability}, Pi = "
                         f"{s.energies()['pi']:.6g}, max|w| = {s.max_abs_deflection():.4g}")
                best = s if best is None else _better(s, best)
                if best.stability == 0 and not self.exhaustive:
                    return best
        if best is None:
            self.log("search: every perturbed Newton solve failed; stopping")
        return best

    def descend(self, state):
        """Rounds down the unstable modes while the state is unstable (at most ``rounds``)."""
        for r in range(self.rounds):
            if state.stability == 0:
                break
            self.info["rounds"] += 1
            best = self.round(state, r)
            if best is None:
                break
            state = _better(best, state) if best.stability >= state.stability else best
        return state


def _flat(h: _Heuristic):
    return h.flat_or_fail()


def _search(h: _Heuristic):
    return h.descend(h.flat_or_fail())


def _bumped(h: _Heuristic):
    state = h.flat_or_fail()
    bumped = h.attempt(h.zero, _bump(h.plate, h.site, h.width))
    if bumped is not None:
        h.log(f"bump start: max|w| = {bumped.max_abs_deflection():.4g}, unstable "
              f"directions: {bumped.stability}")
        state = _better(bumped, state)
    return h.descend(state)


def _shapes(h: _Heuristic):
    state = h.flat()
    for name, shape in typical_shapes(h.plate, h.site).items():
        if h.symmetric and name.endswith("-"):
            continue  # the mirror image of the "+" shape's result
        s = h.attempt(h.zero, shape)
        if s is None:
            continue
        h.log(f"shape {name}: unstable directions {s.stability}, Pi = "
              f"{s.energies()['pi']:.6g}, max|w| = {s.max_abs_deflection():.4g}")
        state = s if state is None else _better(s, state)
    if state is None:
        h.plate.lam = h.target
        raise RuntimeError("Newton converges neither from w = Phi = 0 nor from any of the "
                           "typical shapes; try initial = \"ramp\"")
    return h.descend(state)


def _ramp_step(h: _Heuristic, state, lam: float):
    """Newton at ``lam`` from ``state`` (with a half step first if that fails)."""
    plate = h.plate
    plate.lam = lam
    nxt = h.attempt(state.u)
    if nxt is None:  # a smaller step from the last good state
        plate.lam = 0.5 * (lam + state.lam)
        mid = h.attempt(state.u)
        plate.lam = lam
        nxt = h.attempt(mid.u) if mid is not None else None
    return nxt


def _ramp(h: _Heuristic):
    plate, target, steps = h.plate, h.target, h.ramp_steps
    lams = [target * (i + 1) / steps for i in range(steps)]
    plate.lam = lams[0]
    state = h.descend(h.flat_or_fail())
    for lam in lams[1:]:
        nxt = _ramp_step(h, state, lam)
        if nxt is None:
            h.log(f"ramp: Newton fails at strength {lam:.4g}; stopping at {state.lam:.4g}")
            break
        # Search only to leave the flat branch; on a buckled branch, Newton follows it.
        off_flat = nxt.max_abs_deflection() > 0.0
        state = h.descend(nxt) if nxt.stability and not off_flat else nxt
        h.log(f"ramp: strength {lam:.4g}: max|w| = {state.max_abs_deflection():.4g}, "
              f"unstable directions {state.stability}")
    if state.stability:
        state = h.descend(state)
    if abs(state.lam - target) > 1e-12 * max(1.0, abs(target)):
        h.log(f"warning: the ramp stopped at strength {state.lam:.4g} < {target:.4g}")
    return state


_HEURISTICS = {"search": _search, "flat": _flat, "bump": _bumped, "shapes": _shapes,
               "ramp": _ramp}
STRATEGIES = ("deflation", *_HEURISTICS)


def _deflation(plate, amplitude, site, snes_options, exhaustive, log):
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
    info = {"flat_stability": flat[0].stability if flat else None, "rounds": 0,
            "newton_solves": res.newton_solves, "newton_iterations": res.newton_iterations,
            "failed_solves": res.failed_solves, "eigenvalues": [], "strategy": "deflation",
            "equilibria": res.table(),
            "amplitudes": list(amplitudes) if amplitudes else "pitchfork estimates, then "
            + ", ".join(f"{a:.3g}" for a in default_amplitudes(plate))}
    return res.found[0].state, info


def find_stable_state(plate, *, initial: str = "deflation", amplitude: float | None = None,
                      bump_site: Any = None, bump_width: float = 0.3, rounds: int = 3,
                      ramp_steps: int = 8, snes_options: dict | None = None,
                      exhaustive: bool = False, log: Callable[[str], None] | None = None):
    """Look for a stable equilibrium: Newton from the flat state, then down unstable modes.

    0. ``initial = "deflation"`` (the default): ``equilibria`` (of
       :mod:`fvk_dolfinx.analysis.equilibria`) with ``stop_at_stable``: Newton from the flat
       state, then deflated Newton from it plus each unstable mode times each amplitude of
       ``default_amplitudes`` (and ``amplitude``, if given), then from the typical shapes,
       then down the unstable modes of each unstable state found. Every state found is
       deflated, so a perturbed start cannot fall back to it (the failure of the heuristic
       search on the paper's edge1 at h >= 0.2). If none is stable, the least unstable of
       lowest Pi is returned. The strategies below are the earlier heuristics.

    1. Newton from ``w = Phi = 0`` (``initial = "flat"`` stops here), or from a Gaussian bump
       of height ``amplitude`` at ``bump_site`` (``initial = "bump"``, then the search).
    2. The search, while the state is unstable (at most ``rounds`` times): take its unstable
       eigenmodes of the w-block of the Hessian (``buckling_modes``), perturb the state
       along each, both signs, by ``amplitude`` (max norm), and run Newton; keep the stable
       result of lowest energy Pi, or else the least unstable of lowest Pi, and go on from it.
       Unless ``exhaustive``, a round stops at its first stable result; from ``w = 0`` of a
       problem symmetric under ``w -> -w`` (``is_w_symmetric``) only the + sign is tried
       (the - sign gives the mirror image).
    3. ``initial = "shapes"``: Newton from ``Phi = 0`` and a set of typical buckled shapes
       about ``bump_site`` (saddle, cone, cap, cone with a saddle far field, both signs;
       height ``amplitude``, best about the expected deflection, 0.5 for the paper's
       disclinations); keep the stable result of lowest Pi, then the search from it if none
       is stable. Far above threshold this beats small perturbations of the flat state,
       whose compressed Airy field sends Newton to unstable stationary points (measured: all
       22 disclination-growth cases at h = 0.2).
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
        initial: One of :data:`STRATEGIES`.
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
    if initial not in STRATEGIES:
        raise ValueError(f"initial = {initial!r} is not allowed; use one of "
                         f"{', '.join(STRATEGIES)}")
    log = log or (lambda _m: None)
    if bump_site is None:  # (the case runner passes None when the case file names no site)
        points = getattr(plate.geometry, "points", {})
        bump_site = ("centre" if "centre" in points
                     else tuple(0.5 * sum(bounding_box(plate.mesh))))
    if initial == "deflation":
        state, info = _deflation(plate, amplitude, bump_site, snes_options, exhaustive, log)
    else:
        h = _Heuristic(plate, initial, amplitude, bump_site, bump_width, rounds, ramp_steps,
                       snes_options, exhaustive, log)
        state, info = _HEURISTICS[initial](h), h.info
    if state.stability != 0:
        log(f"warning: no stable state found; returning one with {state.stability} unstable "
            "directions")
    # Leave the plate holding the returned state (what the summary reads).
    plate.u.x.array[:] = state.u.x.array
    plate.lam = state.lam
    return state, info
