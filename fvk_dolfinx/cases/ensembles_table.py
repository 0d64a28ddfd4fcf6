"""The ``[[ensembles]]`` tables of a case file: many point defects at once (issue 21).

Each table is one ensemble of :mod:`fvk_dolfinx.ensembles`, checked before any meshing: its
keys and numbers (each bad value named with what is allowed), then the members built and every
site checked against the domain (a member outside the plate or on its boundary is refused with
its name and site) and every name against the others (also the ``[[defects]]`` names)::

    [[ensembles]]
    type = "wall"      start = [x, y], direction = [x, y], spacing, count, burgers = [b1, b2]
    type = "dipole"    centre = [x, y], separation, burgers = [b1, b2], axis = [x, y] (glide)
    type = "lattice"   origin = [x, y], vectors = [[x, y], [x, y]], counts = [n1, n2],
                       burgers = [b1, b2] | angle, alternate (false)
    type = "random"    density, magnitude, seed, region = { circle = [x, y, r] } |
                       { box = [[x0, y0], [x1, y1]] } (default: the plate's domain),
                       neutral (true), min_distance (0), margin (0)
    every type:        name (its type), core_radius (none: Dirac defects)
"""

from __future__ import annotations

from typing import Any

from fvk_dolfinx import ensembles as ens
from fvk_dolfinx.cases.schema import Checker, typed_tables
from fvk_dolfinx.geometry.domain import DiscDomain, rectangle_domain

__all__ = ["ENSEMBLE_KEYS", "ENSEMBLE_TYPES", "build_ensembles", "check_ensembles"]

COMMON = {"name": ("string", False), "core_radius": ("positive", False)}
# ensemble type -> {key: (kind, required)}
ENSEMBLE_KEYS: dict[str, dict[str, tuple[str, bool]]] = {
    "wall": {"start": ("point", True), "direction": ("point", True),
             "spacing": ("positive", True), "count": ("count", True),
             "burgers": ("point", True), **COMMON},
    "dipole": {"centre": ("point", True), "separation": ("positive", True),
               "burgers": ("point", True), "axis": ("point", False), **COMMON},
    "lattice": {"origin": ("point", True), "vectors": ("points2", True),
                "counts": ("counts", True), "burgers": ("point", False),
                "angle": ("number", False), "alternate": ("boolean", False), **COMMON},
    "random": {"density": ("positive", True), "magnitude": ("positive", True),
               "seed": ("seed", True), "region": ("random_region", False),
               "neutral": ("boolean", False), "min_distance": ("nonnegative", False),
               "margin": ("nonnegative", False), **COMMON},
}
ENSEMBLE_TYPES = tuple(ENSEMBLE_KEYS)


def _value(ck: Checker, d: dict, path: tuple, key: str, kind: str) -> Any:
    p = path + (key,)
    v = d[key]
    if kind == "point":
        return ck.point(v, p)
    if kind == "points2":
        pts = ck.points(v, p, 2)
        if pts is not None and len(pts) != 2:
            ck.fail(p, f"must be two vectors [[x, y], [x, y]], got {len(pts)}")
            return None
        return pts
    if kind in ("positive", "nonnegative", "number"):
        low = None if kind == "number" else 0.0
        return ck.number(d, path, key, low=low, low_open=kind == "positive")
    if kind in ("count", "seed"):
        return ck.number(d, path, key, integer=True, low=1 if kind == "count" else 0)
    if kind == "counts":
        ok = isinstance(v, list) and len(v) == 2 and all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in v)
        if not ok:
            ck.fail(p, f"must be two integers >= 1 [n1, n2], got {v!r}")
        return list(v) if ok else None
    if kind == "boolean":
        return ck.boolean(d, path, key, False)
    if kind == "string":
        return ck.string(d, path, key)
    return _region(ck, v, p)


def _region(ck: Checker, v: Any, p: tuple) -> Any:
    if not isinstance(v, dict) or len(v) != 1 or next(iter(v)) not in ("circle", "box"):
        ck.fail(p, f"must be {{ circle = [x, y, r] }} or {{ box = [[x0, y0], [x1, y1]] }}, got "
                f"{v!r}")
        return None
    kind, value = next(iter(v.items()))
    if kind == "circle":
        c = ck.point(value, p + ("circle",), n=3)
        if c is not None and not c[2] > 0:
            ck.fail(p + ("circle",), f"radius {c[2]!r} is not allowed; it must be > 0")
            return None
        return None if c is None else ("circle", c)
    pts = ck.points(value, p + ("box",), 2)
    if pts is None:
        return None
    if len(pts) != 2 or not (pts[1][0] > pts[0][0] and pts[1][1] > pts[0][1]):
        ck.fail(p + ("box",), f"{value!r} is not allowed; it must be [[x0, y0], [x1, y1]] with "
                "x1 > x0 and y1 > y0")
        return None
    return ("box", pts)


def check_ensembles(ck: Checker, data: Any, names: dict | None, defects: list[dict]
                    ) -> list[dict]:
    """The ``[[ensembles]]`` tables as dicts (``type`` plus its keys), each built once to check
    its members against the domain and the names (problems go to ``ck``)."""
    out = []
    taken = {d["name"]: ("defects", i) for i, d in enumerate(defects) if d.get("name")}
    domain = None if names is None else names.get("domain")
    for i, path, d, kind, spec in typed_tables(ck, data, "ensembles", ENSEMBLE_KEYS,
                                               " ensemble"):
        item: dict[str, Any] = {"type": kind}
        before = len(ck.problems)
        for key, (k, required) in spec.items():
            if key in d:
                item[key] = _value(ck, d, path, key, k)
            elif required:
                needed = ", ".join(x for x, (_, r) in spec.items() if r)
                ck.fail(path + (key,), f"missing; a {kind} ensemble needs {needed}")
        if kind == "lattice" and ("burgers" in d) == ("angle" in d):
            ck.fail(path, "give exactly one of burgers (dislocations) or angle (disclinations)")
        item.setdefault("name", f"{kind}{i}" if sum(e.get("type") == kind for e in data
                                                    if isinstance(e, dict)) > 1 else kind)
        if len(ck.problems) > before:
            continue
        _check_members(ck, path, item, domain, taken)
        out.append(item)
    return out


def _check_members(ck: Checker, path: tuple, item: dict, domain, taken: dict) -> None:
    try:
        members = build_ensembles([item], domain)
    except ValueError as e:
        ck.fail(path, str(e))
        return
    for m in members:
        if m.name in taken:
            where, j = taken[m.name]
            ck.fail(path + ("name",), f"the member {m.name!r} has the name of {where}[{j}]; "
                    "names address defects in results and must be distinct")
            return
        taken[m.name] = ("ensembles", path[1])
        if domain is not None:
            dist = domain.signed_distance(m.site)
            if dist <= 1e-8 * domain.diameter:
                where = "outside" if dist < 0 else "on the boundary of"
                ck.fail(path, f"the member {m.name!r} at {[round(c, 12) for c in m.site]} lies "
                        f"{where} {domain.describe()}; every site must lie inside the plate "
                        "(move or shrink the ensemble)")
                return


def _region_domain(spec, domain):
    if spec is None:
        if domain is None:
            raise ValueError("a random ensemble on a mesh file needs a region = { circle = "
                             "[x, y, r] } or { box = [[x0, y0], [x1, y1]] }")
        return domain
    kind, value = spec
    if kind == "circle":
        return DiscDomain((value[0], value[1]), value[2])
    (x0, y0), (x1, y1) = value
    return rectangle_domain((x0, y0), (x1 - x0, y1 - y0))


def build_ensembles(items: list[dict], domain=None) -> list:
    """The defects of validated ``[[ensembles]]`` dicts (``domain``: the plate's shape, the
    default region of a random ensemble)."""
    out = []
    for e in items:
        common = {"core_radius": e.get("core_radius"), "name": e["name"]}
        t = e["type"]
        if t == "wall":
            out += ens.dislocation_wall(e["start"], e["direction"], e["spacing"], e["count"],
                                        e["burgers"], **common)
        elif t == "dipole":
            out += ens.dislocation_dipole(e["centre"], e["separation"], e["burgers"],
                                          axis=e.get("axis"), **common)
        elif t == "lattice":
            out += ens.defect_lattice(e["origin"], e["vectors"], e["counts"],
                                      burgers=e.get("burgers"), angle=e.get("angle"),
                                      alternate=e.get("alternate", False), **common)
        else:
            out += ens.random_dislocations(
                _region_domain(e.get("region"), domain), e["density"], e["magnitude"],
                seed=e["seed"], neutral=e.get("neutral", True),
                min_distance=e.get("min_distance", 0.0), margin=e.get("margin", 0.0),
                **common)
    return out

