"""Where the force integral of :mod:`fvk_dolfinx.analysis.forces` may be taken: the annulus
``r1 < r < r2`` about a defect, the obstacles that bound it (the boundary, pins, fold lines,
other point defects) and the limits below which no annulus fits (issue 25;
docs/derivations/forces.md, section 11).

The documented minimum: an annulus is at least :data:`MIN_WIDTH_CELLS` cells wide (h the
largest cell within r2) and its r2 stays below the nearest obstacle (for another point defect:
below its own ``4 r_c`` exclusion); the widest one left near an obstacle keeps ``r1 >=
max(4 r_c, MIN_R1_CELLS h)`` (the core, and the cell of a Dirac, inside) and stops
:data:`CLEARANCE_CELLS` cell short of the obstacle. Where no annulus fits, the force cannot be
measured: :class:`ForceLimitError` names the defect, the obstacle and the distance. So a cored
defect needs about ``max(4 r_c, h) + 3 h`` from the boundary (4.75 r_c with the cells of r_c/4
its core asks for), two cored defects ``8 r_c + 3 h`` between their sites, a Dirac ``4 h``.

The annulus taken is the default ``r2 = 0.8 f``, ``r1 = max(0.4 r2, 4 r_c)``, f the free
distance (to the boundary, a pin or a fold line, or half-way to another point defect), where it
is :data:`MIN_CELLS_ACROSS` cells wide; else a smaller one of the same shape in finer cells
that is; else the default if it is MIN_WIDTH_CELLS wide; else the widest one left (it shrinks
with the distance down to the minimum).
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from collections.abc import Sequence

import dolfinx
import numpy as np

from fvk_dolfinx.defects import (
    CORE_FORCE_EXCLUSION,
    EdgeDislocation,
    FoldLine,
    WedgeDisclination,
)
from fvk_dolfinx.utils import boundary_segments, global_max, point_segment_distances

__all__ = [
    "CLEARANCE_CELLS",
    "CORE_EXCLUSION",
    "MIN_CELLS_ACROSS",
    "MIN_R1_CELLS",
    "MIN_WIDTH_CELLS",
    "POINT_DEFECTS",
    "Annulus",
    "ForceLimitError",
    "Obstacle",
    "check_annulus",
    "choose_annulus",
    "default_radii",
    "distance_to_boundary",
    "local_cell_size",
    "obstacles",
    "point_defects",
]

POINT_DEFECTS = (WedgeDisclination, EdgeDislocation)
# Default annulus: r2 is this fraction of the free distance around the site (to the boundary
# or half-way to the nearest other defect), r1 = R1_FRACTION * r2.
R2_FRACTION = 0.8
R1_FRACTION = 0.4
# A Gaussian core (defects.core_kernel, radius r_c) must lie inside r1: beyond 4 r_c it holds
# exp(-16) = 1e-7 of its charge.
CORE_EXCLUSION = CORE_FORCE_EXCLUSION
# Cells across the annulus width below which defect_forces warns: with 1.4 the force between two
# dislocations was 4% off, with 5 or more 0.3% (P2, measured; tests/test_forces.py).
MIN_CELLS_ACROSS = 4.0
# The smallest annulus: r2 - r1 >= MIN_WIDTH_CELLS cells; the widest one near an obstacle keeps
# r1 >= MIN_R1_CELLS cells (a Dirac's own cell stays out) and r2 CLEARANCE_CELLS cell short of
# the obstacle. At the limit the force is ~2% off the derivative of the discrete energy
# (measured with ~1.5 cells: tests/test_relaxation.py, docs/VALIDATION.md), hence 2 cells.
MIN_WIDTH_CELLS = 2.0
MIN_R1_CELLS = 1.0
CLEARANCE_CELLS = 1.0
# A default annulus less than MIN_CELLS_ACROSS wide is compared with SHRINK_STEPS smaller ones
# (r2 x 0.85^k, the same shape), which may lie in finer cells: a well resolved one is taken.
SHRINK_STEPS = 12
SHRINK_FACTOR = 0.85


class ForceLimitError(ValueError):
    """No annulus fits about a defect: it is too close to an obstacle for its force.

    Attributes:
        kind: "boundary" (the plate's edge), "collision" (another point defect) or
            "obstacle" (a pin or a fold line).
        index: the defect (in plate.defects, or in ``sites``), or None.
        other: the other defect's index for a collision, else None.
        distance: from the site to the obstacle (for a collision: between the sites).
        limit: the distance the force needs there.
    """

    def __init__(self, message: str, kind: str, index, other, distance: float, limit: float):
        super().__init__(message)
        self.kind, self.index, self.other = kind, index, other
        self.distance, self.limit = float(distance), float(limit)


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """What bounds the annulus about a site.

    Attributes:
        kind: "boundary", "collision" (a point defect) or "obstacle" (a pin, a fold line).
        label: how messages name it.
        distance: from the site (to the other defect's site for a collision).
        free: the free distance it leaves for the default annulus.
        reach: r2 must stay below it (a defect's site minus its core exclusion).
        other: the other defect's index (collisions).
        exclusion: the part of ``distance`` the other defect keeps (its ``4 r_c``).
    """

    kind: str
    label: str
    distance: float
    free: float
    reach: float
    other: int | None = None
    exclusion: float = 0.0


@dataclasses.dataclass(frozen=True)
class Annulus:
    """The annulus of one force: radii, the cell size it was judged with, how it was chosen
    ("default", "widest": the widest left near an obstacle, or "given")."""

    r1: float
    r2: float
    h: float
    mode: str
    nearest: Obstacle | None = None

    @property
    def cells_across(self) -> float:
        return (self.r2 - self.r1) / self.h


# --- distances --------------------------------------------------------------------------------


_SEGMENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CELLS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CURVES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def distance_to_boundary(plate, point) -> float:
    """Distance from a point to the plate's boundary (the mesh's boundary facets, and the
    edges of its holes; collective at the first call for a mesh, which gathers them)."""
    if plate.mesh not in _SEGMENTS:
        _SEGMENTS[plate.mesh] = boundary_segments(plate.mesh)[0]
        if getattr(plate, "holes", None) is not None:  # --- holes hook: hole edges bound too
            _SEGMENTS[plate.mesh] = np.concatenate([_SEGMENTS[plate.mesh],
                                                    plate.holes.edge_segments(plate)])
    p = np.asarray(point, dtype=float).ravel()[:2]
    return float(np.min(point_segment_distances(p, _SEGMENTS[plate.mesh])))


def local_cell_size(plate, site, radius: float) -> float:
    """Largest diameter of the cells whose midpoints lie within ``radius`` of the site; if
    there are none, of the cells touching that disc (or containing the site). Collective;
    never zero for a site in the plate."""
    msh = plate.mesh
    if msh not in _CELLS:
        tdim = msh.topology.dim
        cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
        _CELLS[msh] = (dolfinx.mesh.compute_midpoints(msh, tdim, cells)[:, :2],
                       msh.h(tdim, cells))
    mid, diam = _CELLS[msh]
    dist = np.linalg.norm(mid - np.asarray(site, dtype=float).ravel()[:2], axis=1)
    radius = max(float(radius), 0.0)
    inside, touching = dist < radius, dist < radius + diam
    h = global_max(plate.comm, float(diam[inside].max()) if inside.any() else 0.0)
    if h > 0:
        return h
    return global_max(plate.comm, float(diam[touching].max()) if touching.any() else 0.0)


def _fold_polylines(plate) -> list[tuple[str, np.ndarray]]:
    """(curve name, segments (n, 2, 2)) of the plate's fold lines (collective, cached)."""
    if plate not in _CURVES:
        out = []
        for name in sorted({d.curve for d in plate.defects if isinstance(d, FoldLine)}):
            v = plate.curve_vertices(name)
            out.append((name, np.stack([v[:-1], v[1:]], axis=1)))
        _CURVES[plate] = out
    return _CURVES[plate]


def point_defects(plate) -> list[tuple[int, object, np.ndarray]]:
    """(index in plate.defects, defect, site (x, y)) of every point defect of the plate; a
    source in a hole is the hole's Frank angle or Burgers vector, not a movable defect
    (collective on a plate with holes)."""
    out = [(i, d, plate.site(d.site)[:2]) for i, d in enumerate(plate.defects)
           if isinstance(d, POINT_DEFECTS)]
    if getattr(plate, "holes", None) is not None and out:  # --- holes hook: skip the holes'
        inside = plate.holes.in_hole(plate, np.array([s for _, _, s in out]))
        out = [e for e, hole in zip(out, inside, strict=True) if not hole]
    return out


def _where(site) -> tuple[float, ...]:
    return tuple(float(c) for c in np.round(np.asarray(site)[:2], 6))


def obstacles(plate, site, others: Sequence = ()) -> list[Obstacle]:
    """Everything that bounds the annulus about ``site``: the boundary, the pins, the fold
    lines, and ``others``, tuples (site, core radius[, index]) of the other point defects
    (collective)."""
    site = np.asarray(site, dtype=float).ravel()[:2]
    d_b = distance_to_boundary(plate, site)
    out = [Obstacle("boundary", "the boundary", d_b, d_b, d_b)]
    for pin in plate.pins:
        d = float(np.linalg.norm(plate.site(pin)[:2] - site))
        out.append(Obstacle("obstacle", f"the pin at {_where(plate.site(pin))}", d, d, d))
    for name, segs in _fold_polylines(plate):
        d = float(np.min(point_segment_distances(site, segs)))
        out.append(Obstacle("obstacle", f"the fold line {name!r}", d, d, d))
    for o in others:
        xy, rc = np.asarray(o[0], dtype=float).ravel()[:2], float(o[1] or 0.0)
        index = o[2] if len(o) > 2 else None
        d = float(np.linalg.norm(xy - site))
        excl = CORE_EXCLUSION * rc
        who = f"defect {index} " if index is not None else ""
        out.append(Obstacle("collision", f"another defect ({who}at {_where(xy)}, core {rc:g})",
                            d, min(0.5 * d, d - excl), d - excl, index, excl))
    return out


# --- the choice ---------------------------------------------------------------------------


def choose_annulus(plate, site, core: float = 0.0, others: Sequence = (),
                   index=None) -> Annulus:
    """The annulus about ``site`` (collective): the default (``r2 = 0.8 f``,
    ``r1 = max(0.4 r2, 4 r_c)``) where it is at least :data:`MIN_WIDTH_CELLS` cell wide, else
    the widest annulus left near the obstacle (module docstring).

    Args:
        plate: the plate (its mesh, boundary, pins, fold lines).
        site: the centre ``(x, y)``.
        core: the defect's core radius (0 for a Dirac).
        others: tuples (site, core radius[, index]) of the other point defects.
        index: the defect's index, for messages.

    Raises:
        ForceLimitError: where no annulus fits (a ValueError).
    """
    obs = obstacles(plate, site, others)
    binding = min(obs, key=lambda o: o.reach)
    reach = binding.reach
    h_site = local_cell_size(plate, site, 0.0)
    if h_site <= 0:
        raise ValueError(f"the site {_where(site)} is not in the plate (no cell near it)")

    def make(r1, r2, mode):
        return Annulus(r1, r2, local_cell_size(plate, site, r2), mode, binding)

    def valid(a):  # the default shapes keep 20% of the free distance clear by construction
        return a.r2 - a.r1 >= MIN_WIDTH_CELLS * a.h and a.r2 < reach

    r2 = R2_FRACTION * min(o.free for o in obs)
    r1 = max(R1_FRACTION * r2, CORE_EXCLUSION * core)
    default, smaller = None, []
    if r2 > r1:
        default = make(r1, r2, "default")
        if valid(default) and default.cells_across >= MIN_CELLS_ACROSS:
            return default
        # smaller annuli of the same shape may lie in finer cells (a refined zone about the
        # defect): a well resolved one is taken instead
        for k in range(1, SHRINK_STEPS + 1):
            r2k = r2 * SHRINK_FACTOR**k
            r1k = max(R1_FRACTION * r2k, CORE_EXCLUSION * core)
            if r2k <= r1k or r1k < MIN_R1_CELLS * local_cell_size(plate, site, r1k):
                break
            if valid(a := make(r1k, r2k, "smaller")):
                smaller.append(a)
        resolved = [a for a in smaller if a.cells_across >= MIN_CELLS_ACROSS]
        if resolved:
            return max(resolved, key=_score)
        if valid(default):
            return default
    # the widest annulus left: r2 one cell short of the obstacle, r1 = 0.4 r2 brought down
    # (to keep MIN_CELLS_ACROSS cells) as far as the minimum max(4 r_c, MIN_R1_CELLS cells)
    h = local_cell_size(plate, site, reach)
    r1_min = max(CORE_EXCLUSION * core, MIN_R1_CELLS * h_site)
    r2 = reach - CLEARANCE_CELLS * h
    widest = make(max(r1_min, min(R1_FRACTION * r2, r2 - MIN_CELLS_ACROSS * h)), r2, "widest")
    good = smaller + ([widest] if valid(widest) else [])
    if good:
        return max(good, key=_score)
    limit = r1_min + (MIN_WIDTH_CELLS + CLEARANCE_CELLS) * h + binding.exclusion
    who = f"defect {index} at {_where(site)}" if index is not None else f"the site {_where(site)}"
    raise ForceLimitError(
        f"{who}: no annulus for its force fits: {binding.label} is at distance "
        f"{binding.distance:.4g}, and the force needs about {limit:.4g} there (r1 >= "
        f"{r1_min:.3g} = max({CORE_EXCLUSION:g} r_c, {MIN_R1_CELLS:g} cell), "
        f"{MIN_WIDTH_CELLS:g} cells across and {CLEARANCE_CELLS:g} clear, cells of {h:.3g} "
        "here" + (f", and the other core's {binding.exclusion:.3g}" if binding.exclusion
                  else "")
        + "); keep it farther away, refine the mesh there, or take a smaller core_radius",
        binding.kind, index, binding.other, binding.distance, limit)


def _score(a: Annulus) -> float:
    """Resolution first (up to twice MIN_CELLS_ACROSS), then size."""
    return min(a.cells_across, 2 * MIN_CELLS_ACROSS) + 1e-3 * a.r2 / max(a.h, 1e-300)


def default_radii(plate, site, others: Sequence, core: float = 0.0) -> tuple[float, float]:
    """The annulus ``(r1, r2)`` about ``site`` (:func:`choose_annulus`); ``others`` are pairs
    (site, core radius) of the other point defects. Raises :class:`ForceLimitError` where no
    annulus fits."""
    a = choose_annulus(plate, site, core, others)
    return a.r1, a.r2


def check_annulus(plate, site, r1, r2, others, core=0.0, index=None) -> None:
    """Refuse given radii that are not ``0 < r1 < r2`` or cut the core (ValueError), or that
    reach an obstacle (:class:`ForceLimitError`)."""
    where = _where(site)
    if not (0 < r1 < r2 and math.isfinite(r2)):
        raise ValueError(f"annulus about {where}: r1 = {r1!r}, r2 = {r2!r} are not allowed; "
                         "0 < r1 < r2 is required (is the defect too close to the boundary or "
                         "to another defect for its core?)")
    if r1 < CORE_EXCLUSION * core:
        raise ValueError(f"annulus about {where}: r1 = {r1:g} cuts the core (core_radius "
                         f"{core:g}); r1 >= {CORE_EXCLUSION:g} core_radius is required")
    for o in obstacles(plate, site, others):
        if r2 < o.reach:
            continue
        if o.kind == "boundary":
            message = (f"annulus r2 = {r2:g} about {where} reaches the boundary "
                       f"(distance {o.distance:g}); choose r2 < {o.reach:g}")
        elif o.kind == "collision":
            message = (f"annulus r2 = {r2:g} about {where} holds {o.label} (distance "
                       f"{o.distance:g}); the annulus must hold no other source: "
                       f"choose r2 < {o.reach:g}")
        else:
            message = (f"annulus r2 = {r2:g} about {where} reaches {o.label} (distance "
                       f"{o.distance:g}), a source fixed in space; choose r2 < {o.reach:g}")
        raise ForceLimitError(message, o.kind, index, o.other, o.distance, r2 + o.exclusion)
