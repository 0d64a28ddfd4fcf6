"""Defect ensembles: many point defects at once, as ordinary named defect lists (issue 21).

Each builder returns a list of :class:`~fvk_dolfinx.defects.EdgeDislocation` or
:class:`~fvk_dolfinx.defects.WedgeDisclination` whose ``name`` fields address them in results
(forces, trajectories, events): a wall (line) of dislocations with a spacing, a glide or climb
dipole, a lattice, a random ensemble with a seed and a density. Lists are joined with ``+``;
:func:`check_ensemble` refuses repeated names and, given the plate's domain
(:mod:`fvk_dolfinx.geometry.domain`), sites outside it. The case files' ``[[ensembles]]``
tables build through the same functions (docs/derivations/dynamics.md, "Ensembles").
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fvk_dolfinx.defects import EULER_GAMMA, EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry.domain import Domain, boundary_tol

__all__ = [
    "HEXAGONAL_DIRECTIONS",
    "MAX_DRAWS",
    "check_ensemble",
    "defect_lattice",
    "dislocation_dipole",
    "dislocation_wall",
    "random_dislocations",
    "read_shockley_constant",
    "symmetric_tilt_wall",
    "tilt_wall_energy",
]

# Burgers vector directions of a triangular lattice (radians; each with either sign).
HEXAGONAL_DIRECTIONS = (0.0, math.pi / 3, 2 * math.pi / 3)
# Draws per defect before a random ensemble gives up on its min_distance.
MAX_DRAWS = 1000


def _xy(value, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} = {value!r} is not allowed; it must be a finite 2-vector")
    return arr


def _positive(value, what: str, integer: bool = False) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if integer:
        ok = ok and int(value) == value and value >= 1
    elif ok:
        ok = value > 0
    if not ok:
        rule = "an integer >= 1" if integer else "a finite number > 0"
        raise ValueError(f"{what} = {value!r} is not allowed; it must be {rule}")
    return int(value) if integer else float(value)


def _dislocation(site, burgers, core_radius, name) -> EdgeDislocation:
    return EdgeDislocation((float(site[0]), float(site[1])),
                           (float(burgers[0]), float(burgers[1])), core_radius, name=name)


def dislocation_wall(start, direction, spacing: float, count: int, burgers, *,
                     core_radius: float | None = None, name: str = "wall") -> list:
    """``count`` edge dislocations on a line from ``start`` along ``direction``, ``spacing``
    apart, all with the Burgers vector ``burgers`` (perpendicular to the line: a symmetric
    tilt grain boundary of misorientation ``|b| / spacing`` in the small-angle limit).

    Names ``{name}0``, ``{name}1``, ...
    """
    x0, t = _xy(start, "dislocation_wall: start"), _xy(direction, "dislocation_wall: direction")
    if np.linalg.norm(t) == 0:
        raise ValueError("dislocation_wall: direction = [0, 0] is not allowed; it must be "
                         "nonzero")
    b = _xy(burgers, "dislocation_wall: burgers")
    d = _positive(spacing, "dislocation_wall: spacing")
    n = _positive(count, "dislocation_wall: count", integer=True)
    t = t / np.linalg.norm(t)
    return [_dislocation(x0 + k * d * t, b, core_radius, f"{name}{k}") for k in range(n)]


def symmetric_tilt_wall(x: float, y0: float, y1: float, spacing: float, burgers: float, *,
                        core_radius: float | None = None, name: str = "wall") -> list:
    """A symmetric tilt grain boundary across a sheet: edge dislocations ``(burgers, 0)`` on the
    vertical line ``x`` from ``y0`` to ``y1``, ``spacing`` apart, the first and the last half a
    spacing inside (so that the smeared wall ends on ``y0`` and ``y1``: a wall from free edge
    to free edge carries no long-range stress; docs/derivations/grain_boundary.md, §4).

    ``round((y1 - y0) / spacing)`` dislocations (at least one; ValueError unless the height is
    a whole number of spacings within 1e-9). Tilt angle ``2 |burgers| / spacing`` (the 2b
    convention). Names ``{name}0``, ``{name}1``, ... from the bottom.
    """
    d = _positive(spacing, "symmetric_tilt_wall: spacing")
    height = _positive(float(y1) - float(y0), "symmetric_tilt_wall: y1 - y0")
    n = max(1, int(round(height / d)))
    if abs(n * d - height) > 1e-9 * height:
        raise ValueError(f"symmetric_tilt_wall: y1 - y0 = {height:g} is not a whole number of "
                         f"spacings {d:g}; the wall's ends would not meet the edges")
    return dislocation_wall((float(x), float(y0) + 0.5 * d), (0.0, 1.0), d, n,
                            (float(burgers), 0.0), core_radius=core_radius, name=name)


def tilt_wall_energy(E: float, b: float, spacing: float, core_radius: float) -> float:
    """Flat stretching energy per unit length of an infinite wall of Gaussian-cored edge
    dislocations, Burgers vectors ``b`` (the paper's b; ``c = 2b``) normal to the wall, in an
    unbounded sheet (docs/derivations/grain_boundary.md, §2)::

        gamma = (E c^2 / 8 pi d) sum_{m >= 1} j(m eps) / m,   eps = 2 pi r_c / d,
        j(t) = (1 - t^2) erfc(t / sqrt 2) + sqrt(2/pi) t exp(-t^2/2),

    exact for the Gaussian core; the Read–Shockley form ``(E c / 8 pi) theta (A - ln theta)``,
    ``theta = c/d``, :func:`read_shockley_constant`, is its small-``r_c/d`` limit.
    """
    d = _positive(spacing, "tilt_wall_energy: spacing")
    eps = 2 * math.pi * _positive(core_radius, "tilt_wall_energy: core_radius") / d
    m = np.arange(1, int(12.0 / eps) + 2, dtype=float)  # j(t) < 1e-30 beyond t = 12
    t = m * eps
    erfc = np.array([math.erfc(v / math.sqrt(2)) for v in t])
    j = (1 - t**2) * erfc + math.sqrt(2 / math.pi) * t * np.exp(-0.5 * t**2)
    return E * (2 * b) ** 2 / (8 * math.pi * d) * float(np.sum(j / m))


def read_shockley_constant(b: float, core_radius: float) -> float:
    """The constant A of ``gamma = (E c / 8 pi) theta (A - ln theta)`` (``c = 2b``,
    ``theta = c / d``) for the Gaussian core of radius r_c:
    ``A = ln(c / 2 pi r_c) + (gamma_E - ln 2)/2 + 1/2``; the exact energy
    (:func:`tilt_wall_energy`) exceeds the form by ``(E c^2 / 8 pi d) (2 pi r_c/d)^2 / 12``
    (docs/derivations/grain_boundary.md, §3)."""
    c = 2 * abs(b)
    return math.log(c / (2 * math.pi * core_radius)) + 0.5 * (EULER_GAMMA - math.log(2)) + 0.5


def dislocation_dipole(centre, separation: float, burgers, *, axis=None,
                       core_radius: float | None = None, name: str = "dipole") -> list:
    """Two opposite edge dislocations ``separation`` apart about ``centre``: ``{name}+`` (the
    Burgers vector ``burgers``) at ``centre - separation/2 e`` and ``{name}-`` (``-burgers``)
    at ``centre + separation/2 e``, ``e`` the unit ``axis`` (default along ``burgers``: a glide
    dipole, which attracts along the glide line; ``axis`` perpendicular: a climb dipole)."""
    c = _xy(centre, "dislocation_dipole: centre")
    b = _xy(burgers, "dislocation_dipole: burgers")
    if np.linalg.norm(b) == 0:
        raise ValueError("dislocation_dipole: burgers = [0, 0] is not allowed; it must be "
                         "nonzero")
    e = b if axis is None else _xy(axis, "dislocation_dipole: axis")
    if np.linalg.norm(e) == 0:
        raise ValueError("dislocation_dipole: axis = [0, 0] is not allowed; it must be nonzero")
    e = e / np.linalg.norm(e)
    half = 0.5 * _positive(separation, "dislocation_dipole: separation") * e
    return [_dislocation(c - half, b, core_radius, f"{name}+"),
            _dislocation(c + half, -b, core_radius, f"{name}-")]


def defect_lattice(origin, vectors, counts, *, burgers=None, angle: float | None = None,
                   alternate: bool = False, core_radius: float | None = None,
                   name: str = "lattice") -> list:
    """Point defects on the lattice ``origin + i a1 + j a2`` (``vectors = (a1, a2)``,
    ``counts = (n1, n2)``): edge dislocations with ``burgers``, or wedge disclinations with
    ``angle`` (exactly one of the two). ``alternate``: the sign flips with ``i + j`` (a
    checkerboard, neutral for an even count). Names ``{name}{i}_{j}``."""
    if (burgers is None) == (angle is None):
        raise ValueError("defect_lattice: give exactly one of burgers= (dislocations) or "
                         "angle= (disclinations)")
    x0 = _xy(origin, "defect_lattice: origin")
    if len(vectors) != 2 or len(counts) != 2:
        raise ValueError(f"defect_lattice: vectors = {vectors!r}, counts = {counts!r}: two of "
                         "each are required")
    a1, a2 = (_xy(v, "defect_lattice: vectors") for v in vectors)
    if abs(a1[0] * a2[1] - a1[1] * a2[0]) <= 1e-14 * np.linalg.norm(a1) * np.linalg.norm(a2):
        raise ValueError(f"defect_lattice: vectors = {vectors!r} are parallel; a lattice needs "
                         "two independent vectors")
    n1, n2 = (_positive(c, "defect_lattice: counts", integer=True) for c in counts)
    if angle is not None and not (isinstance(angle, int | float) and math.isfinite(angle)):
        raise ValueError(f"defect_lattice: angle = {angle!r} is not allowed; it must be a "
                         "finite number")
    b = None if burgers is None else _xy(burgers, "defect_lattice: burgers")
    out = []
    for i in range(n1):
        for j in range(n2):
            sign = -1.0 if alternate and (i + j) % 2 else 1.0
            site = x0 + i * a1 + j * a2
            label = f"{name}{i}_{j}"
            if b is not None:
                out.append(_dislocation(site, sign * b, core_radius, label))
            else:
                out.append(WedgeDisclination((float(site[0]), float(site[1])),
                                             sign * float(angle), core_radius, name=label))
    return out


def random_dislocations(region: Domain, density: float, magnitude: float, *, seed: int,
                        directions: Sequence[float] = HEXAGONAL_DIRECTIONS,
                        neutral: bool = True, min_distance: float = 0.0, margin: float = 0.0,
                        core_radius: float | None = None, name: str = "random") -> list:
    """A random ensemble of edge dislocations in ``region`` (a domain of
    :mod:`fvk_dolfinx.geometry.domain`), reproducible from ``seed``.

    ``round(density * area)`` dislocations, uniform in the region at least ``margin`` inside
    its boundary and ``min_distance`` apart; each Burgers vector has length ``magnitude`` and
    one of ``directions`` (radians) with a random sign; ``neutral``: the count is made even
    and the second half carries the opposite Burgers vectors of the first (total zero). Names
    ``{name}0``, ``{name}1``, ...
    """
    rho = _positive(density, "random_dislocations: density")
    b = _positive(magnitude, "random_dislocations: magnitude")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"random_dislocations: seed = {seed!r} is not allowed; it must be an "
                         "integer >= 0")
    for what, value in (("min_distance", min_distance), ("margin", margin)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise ValueError(f"random_dislocations: {what} = {value!r} is not allowed; it must "
                             "be a finite number >= 0")
    if len(directions) == 0:
        raise ValueError("random_dislocations: directions = [] names no Burgers direction")
    n = int(round(rho * region.area))
    n += n % 2 if neutral else 0
    if n == 0:
        raise ValueError(f"random_dislocations: density = {rho:g} in {region.describe()} (area "
                         f"{region.area:.4g}) gives no dislocation; raise the density")
    rng = np.random.default_rng(int(seed))
    lo, hi = _box(region)
    sites: list[np.ndarray] = []
    for _ in range(MAX_DRAWS * n):
        if len(sites) == n:
            break
        p = lo + rng.random(2) * (hi - lo)
        if region.signed_distance(p) > margin and all(
                np.linalg.norm(p - q) >= min_distance for q in sites):
            sites.append(p)
    if len(sites) < n:
        raise ValueError(f"random_dislocations: only {len(sites)} of {n} dislocations fit "
                         f"{min_distance:g} apart and {margin:g} inside {region.describe()}; "
                         "lower the density, min_distance or margin")
    half = n // 2 if neutral else n
    angles = np.asarray(directions, dtype=float)[rng.integers(len(directions), size=half)]
    signs = rng.choice([-1.0, 1.0], size=half)
    vecs = b * signs[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    if neutral:
        vecs = np.concatenate([vecs, -vecs])
    return [_dislocation(s, v, core_radius, f"{name}{k}")
            for k, (s, v) in enumerate(zip(sites, vecs, strict=True))]


def _box(region: Domain) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(region, "vertices"):
        v = np.asarray(region.vertices, dtype=float)
        return v.min(axis=0), v.max(axis=0)
    c, r = np.asarray(region.centre, dtype=float), float(region.radius)
    return c - r, c + r


def check_ensemble(defects: Sequence, domain: Domain | None = None) -> list:
    """The list itself, after refusing repeated names and (given the domain) point defects
    whose sites lie outside it or on its boundary (ValueError naming the defect, its site and
    the domain)."""
    seen: dict[str, int] = {}
    for i, d in enumerate(defects):
        name = getattr(d, "name", None)
        if name is None:
            continue
        if name in seen:
            raise ValueError(f"defects {seen[name]} and {i} share the name {name!r}; names "
                             "address defects in results and must be distinct")
        seen[name] = i
    if domain is None:
        return list(defects)
    for i, d in enumerate(defects):
        site = getattr(d, "site", None)
        if site is None or isinstance(site, str):
            continue
        dist = domain.signed_distance(site)
        if dist <= boundary_tol(domain):
            label = f"{d.name!r} " if getattr(d, "name", None) else ""
            where = "outside" if dist < 0 else "on the boundary of"
            raise ValueError(f"defect {i} {label}at {list(map(float, site))} lies {where} "
                             f"{domain.describe()}; every site must lie inside the plate")
    return list(defects)
