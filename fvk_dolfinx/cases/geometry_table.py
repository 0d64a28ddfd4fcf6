"""The ``[geometry]`` table of a case file: the builder's keys, the names it makes, the domain's
shape and the estimated cell count, all checked before any meshing.

The shape is the one the builders mesh (:mod:`fvk_dolfinx.geometry.domain`): named points must
lie in it, and the cell estimate integrates over its area and its edges' lengths.
"""

from __future__ import annotations

import math
import os
import pathlib
from typing import Any

import numpy as np

from fvk_dolfinx.cases.schema import (
    BUILDERS,
    CELLS_PER_H2,
    GEOMETRY_KEYS,
    MAX_CELLS,
    PAPER_CASES,
    PAPER_CURVES,
    Checker,
    type_name,
)
from fvk_dolfinx.geometry.domain import (
    ANNULUS_EDGES,
    BULK,
    DISC_EDGE,
    GRADING,
    PAPER_POINTS,
    RECTANGLE_EDGES,
    DiscDomain,
    Domain,
    PolygonDomain,
    inside,
    paper_inputs,
    rectangle_domain,
)
from fvk_dolfinx.geometry.holes import DEFAULT_HOLE_NAME

__all__ = ["check_cells", "check_geometry", "domain_text", "estimate_cells"]


def domain_text(domain: Domain | None) -> str:
    """The domain in words for a message, e.g. " (the disc of radius 1 about (0, 0))"."""
    return f" ({domain.describe()})" if domain is not None else ""


def check_geometry(ck: Checker, data: Any, base: pathlib.Path) -> tuple[dict, dict | None]:
    """The checked ``[geometry]`` table and the names the geometry will have: ``points`` (name
    -> (x, y)), ``curves`` (name -> kind), ``regions``, ``edges`` and ``domain`` (the shape);
    None for a mesh file (its names are known once it is read)."""
    path = ("geometry",)
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table, got {type_name(data)}")
        return {}, None
    builder = ck.string(data, path, "builder", required=True, choices=BUILDERS)
    if builder is None:
        return {}, None
    ck.table(data, path, GEOMETRY_KEYS[builder], f" for builder {builder!r}")
    if builder == "msh":
        return _check_mesh_file(ck, data, path, base), None
    out: dict[str, Any] = {
        "builder": builder,
        "h": ck.number(data, path, "h", 0.1, low=0.0, low_open=True, rule="the mesh size"),
        "order": ck.number(data, path, "order", 1, integer=True, low=1, high=2,
                           rule="geometry order 1 or 2"),
        "max_cells": ck.number(data, path, "max_cells", MAX_CELLS, integer=True, low=1,
                               rule="the largest estimated number of cells meshed"),
    }
    if builder == "paper_plate":
        names = _paper_names(ck, data, path, out)
    else:
        names = _shape_names(ck, data, path, builder, out)
    refine = _check_refine(ck, data.get("refine", {}), path + ("refine",), names)
    if refine:
        out["refine"] = refine
    for pname, xy in names["points"].items():
        if not inside(names["domain"], xy):
            ck.fail(path + ("points", pname), f"point {list(xy)} lies outside the domain"
                    + domain_text(names["domain"]))
    if not ck.problems:
        check_cells(ck, out, names, path)
    return out, names


def _check_mesh_file(ck: Checker, data: dict, path: tuple, base: pathlib.Path) -> dict:
    out: dict[str, Any] = {"builder": "msh"}
    p = ck.string(data, path, "path", required=True)
    if p is not None:
        full = (base / p) if not os.path.isabs(p) else pathlib.Path(p)
        if not full.is_file():
            ck.fail(path + ("path",), f"mesh file {str(full)!r} does not exist")
        out["path"] = str(full)
    holes = data.get("holes", [])  # --- holes hook: physical surfaces that are holes
    if not isinstance(holes, list) or not all(isinstance(v, str) and v for v in holes):
        ck.fail(path + ("holes",), f"must be a list of physical surface names, got {holes!r}")
    else:
        out["holes"] = list(holes)
    return out


def _paper_names(ck: Checker, data: dict, path: tuple, out: dict) -> dict:
    """The names of one of the paper's plates (``case``)."""
    case = ck.string(data, path, "case", required=True, choices=PAPER_CASES)
    out["case"] = case
    regions = paper_inputs(case).get("regions", {}) if case else {}
    return {"points": dict(PAPER_POINTS), "curves": dict(PAPER_CURVES.get(case, {})),
            "regions": {BULK} | set(regions), "edges": RECTANGLE_EDGES,
            "domain": rectangle_domain((0.0, 0.0), (2.0, 2.0))}


def _shape_names(ck: Checker, data: dict, path: tuple, builder: str, out: dict) -> dict:
    """The domain of a rectangle, disc or polygon, and its named points, curves, regions."""
    domain = {"rectangle": _rectangle, "disc": _disc, "polygon": _polygon,
              "annulus": _annulus}[builder](ck, data, path, out)
    out["points"] = _check_named_points(ck, data.get("points", {}), path + ("points",))
    out["curves"], curve_kinds = _check_curves(ck, data.get("curves", {}), path + ("curves",))
    out["regions"] = _check_regions(ck, data.get("regions", {}), path + ("regions",))
    out["holes"] = _check_holes(ck, data.get("holes", {}), path + ("holes",))  # holes hook
    names = {"points": dict(out["points"]), "curves": curve_kinds,
             "regions": {BULK} | set(out["regions"]), "domain": domain}
    edges = _edge_names(builder, out)
    everything = (list(out["points"]) + list(out["curves"]) + list(out["regions"])
                  + list(out["holes"]))
    for n in set(everything):
        if everything.count(n) > 1 or n in edges or n == BULK:
            ck.fail(path, f"name {n!r} is used twice (points, curves, regions, holes and edges "
                    "share one namespace)")
    return names | {"edges": edges + tuple(out["holes"])}  # a hole's edge: its name


def _edge_names(builder: str, out: dict) -> tuple[str, ...]:
    if builder == "rectangle":
        return RECTANGLE_EDGES
    if builder == "disc":
        return (DISC_EDGE,)
    if builder == "annulus":
        return ANNULUS_EDGES
    return tuple(f"edge{i}" for i in range(len(_polygon_corners(out["vertices"]))))


def _rectangle(ck: Checker, data: dict, path: tuple, out: dict) -> Domain | None:
    corner = ck.point(data["corner"], path + ("corner",)) if "corner" in data else (0.0, 0.0)
    size = ck.point(data["size"], path + ("size",)) if "size" in data else (2.0, 2.0)
    if size is not None and not (size[0] > 0 and size[1] > 0):
        ck.fail(path + ("size",), f"{list(size)} is not allowed; width and height must be > 0")
        size = None
    out["corner"], out["size"] = corner, size
    return rectangle_domain(corner, size) if corner and size else None


def _disc(ck: Checker, data: dict, path: tuple, out: dict) -> Domain | None:
    centre = ck.point(data["centre"], path + ("centre",)) if "centre" in data else (0.0, 0.0)
    radius = ck.number(data, path, "radius", 1.0, low=0.0, low_open=True, rule="the disc radius")
    out["centre"], out["radius"] = centre, radius
    return DiscDomain(centre, radius) if centre and radius else None


def _annulus(ck: Checker, data: dict, path: tuple, out: dict) -> Domain | None:
    """The annulus's outer disc (its hole is meshed: points may lie in it)."""
    centre = ck.point(data["centre"], path + ("centre",)) if "centre" in data else (0.0, 0.0)
    inner = ck.number(data, path, "inner_radius", 0.3, low=0.0, low_open=True,
                      rule="the hole's radius")
    outer = ck.number(data, path, "outer_radius", 1.0, low=0.0, low_open=True,
                      rule="the outer radius")
    if inner is not None and outer is not None and not inner < outer:
        ck.fail(path + ("inner_radius",), f"{inner!r} is not allowed; it must be less than "
                f"outer_radius = {outer!r}")
        inner = None
    out.update(centre=centre, inner_radius=inner, outer_radius=outer)
    if not (centre and inner and outer):
        return None
    return DiscDomain(centre, outer, ANNULUS_EDGES[:1])


def _check_holes(ck: Checker, data: Any, path: tuple) -> dict:
    """``holes``: a table NAME = { circle | polygon } as for regions, or a list of such tables
    (named "hole", "hole_1", ...)."""
    if isinstance(data, list):
        data = {(DEFAULT_HOLE_NAME if i == 0 else f"{DEFAULT_HOLE_NAME}_{i}"): v
                for i, v in enumerate(data)}
    return _check_regions(ck, data, path)


def _polygon(ck: Checker, data: dict, path: tuple, out: dict) -> Domain | None:
    if "vertices" not in data:
        ck.fail(path + ("vertices",), "missing; the polygon's vertices [[x, y], ...]")
        verts = None
    else:
        verts = ck.points(data["vertices"], path + ("vertices",), 3)
    out["vertices"] = verts
    corners = _polygon_corners(verts)
    if len(corners) < 3:
        return None
    return PolygonDomain(tuple(corners), tuple(f"edge{i}" for i in range(len(corners))))


def _polygon_corners(verts: list | None) -> list:
    """The polygon's vertices without a repeated closing one."""
    if not verts:
        return []
    return verts[:-1] if verts[0] == verts[-1] else verts


def _check_refine(ck: Checker, refine: Any, path: tuple, names: dict) -> dict:
    if not isinstance(refine, dict):
        ck.fail(path, f"must be a table NAME = [h_local, radius], got {type_name(refine)}")
        return {}
    out = {}
    known = set(names["points"]) | set(names["curves"]) | set(names["edges"])
    for key, value in refine.items():
        p = path + (key,)
        if key not in known:
            ck.fail(p, f"refines unknown name {key!r}; known points, curves and edges: "
                    f"{', '.join(sorted(known)) or '(none)'}")
            continue
        pair = ck.point(value, p)
        if pair is not None:
            if not (pair[0] > 0 and pair[1] > 0):
                ck.fail(p, f"{list(pair)} is not allowed; [h_local, radius] must be > 0")
            else:
                out[key] = pair
    return out


def _check_named_points(ck: Checker, data: Any, path: tuple) -> dict:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table NAME = [x, y], got {type_name(data)}")
        return {}
    out = {}
    for key, value in data.items():
        xy = ck.point(value, path + (key,))
        if xy is not None:
            out[key] = xy
    return out


def _one_entry(ck: Checker, value: Any, path: tuple, kinds: tuple[str, ...], hint: str):
    """The single (kind, value) of a curve's or region's table, or None."""
    spec = ck.table(value, path, kinds)
    if len(spec) != 1:
        ck.fail(path, f"give exactly one of {hint}")
        return None
    ((kind, v),) = spec.items()
    return kind, v


def _circle(ck: Checker, value: Any, path: tuple) -> tuple | None:
    c = ck.point(value, path, 3)
    if c is not None and not c[2] > 0:
        ck.fail(path, f"radius {c[2]!r} is not allowed; it must be > 0")
        return None
    return c


def _check_curves(ck: Checker, data: Any, path: tuple) -> tuple[dict, dict]:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table of curves, got {type_name(data)}")
        return {}, {}
    out, kinds = {}, {}
    hint = "segment = [[x, y], [x, y]], polyline = [[x, y], ...], circle = [x, y, radius]"
    for key, value in data.items():
        p = path + (key,)
        entry = _one_entry(ck, value, p, ("segment", "polyline", "circle"), hint)
        if entry is None:
            continue
        kind, v = entry
        if kind == "circle":
            c = _circle(ck, v, p + (kind,))
            if c is not None:
                out[key], kinds[key] = ("circle", c), "circle"
            continue
        pts = ck.points(v, p + (kind,), 2)
        if pts is not None and kind == "segment" and len(pts) != 2:
            ck.fail(p + (kind,), "a segment has exactly 2 end points")
        elif pts is not None:
            closed = kind == "polyline" and len(pts) > 2 and pts[0] == pts[-1]
            out[key] = (kind, pts)
            kinds[key] = "closed" if closed else kind
    return out, kinds


def _check_regions(ck: Checker, data: Any, path: tuple) -> dict:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table of regions, got {type_name(data)}")
        return {}
    out = {}
    hint = "circle = [x, y, radius], polygon = [[x, y], ...]"
    for key, value in data.items():
        p = path + (key,)
        entry = _one_entry(ck, value, p, ("circle", "polygon"), hint)
        if entry is None:
            continue
        kind, v = entry
        shape = _circle(ck, v, p + (kind,)) if kind == "circle" else ck.points(v, p + (kind,), 3)
        if shape is not None:
            out[key] = (kind, shape)
    return out


# --- the cell estimate ------------------------------------------------------------------------


def _lengths(geometry: dict, names: dict) -> dict[str, float]:
    """Lengths of the named curves and edges (for the cell estimate of their refinement)."""
    out: dict[str, float] = {}
    if geometry.get("builder") == "paper_plate":
        curves = paper_inputs(geometry["case"]).get("curves", {})
        out.update({k: spec.length for k, spec in curves.items()})
    for k, (kind, v) in geometry.get("curves", {}).items():
        if kind == "circle":
            out[k] = 2.0 * math.pi * v[2]
        else:
            out[k] = sum(math.dist(a, b) for a, b in zip(v, v[1:]))
    out.update(names["domain"].edge_lengths())
    holes = dict(geometry.get("holes", {}))
    if geometry.get("builder") == "annulus":
        holes[ANNULUS_EDGES[1]] = ("circle", (0.0, 0.0, geometry["inner_radius"]))
    for k, (kind, v) in holes.items():  # a hole's edge: its circle or closed polygon
        out[k] = (2.0 * math.pi * v[2] if kind == "circle"
                  else sum(math.dist(a, b) for a, b in zip(v, v[1:] + v[:1])))
    return out


def estimate_cells(geometry: dict, names: dict | None) -> float | None:
    """About how many triangles gmsh makes for a case's geometry (None for a mesh file).

    ``CELLS_PER_H2 / size^2`` per unit area, integrated: the domain at size h, plus for each
    ``refine`` entry the excess of its zone (a disc about a point, a band along a curve or
    inside an edge) at size h_local within the radius and graded linearly up to h beyond, as
    :func:`fvk_dolfinx.geometry.rectangle` sets it. Measured against gmsh on 8 geometries
    (paper plate h 0.2 and 0.05, edge1's refined core at h 0.1 and 0.3, a refined loop, a disc
    with and without a refined rim, a triangle; 231 to 5138 cells): 0.88 to 1.00 of the count.
    """
    if names is None or geometry.get("h") is None or names.get("domain") is None:
        return None
    h = geometry["h"]
    total = CELLS_PER_H2 * names["domain"].area / h**2
    lengths = _lengths(geometry, names)
    for key, (h_local, radius) in geometry.get("refine", {}).items():
        if h_local >= h:
            continue
        # distance d from the entity: size s(d) = h_local up to radius, then graded up to h
        d = np.linspace(0.0, radius + GRADING * (h - h_local), 2001)
        size = np.minimum(h_local + np.maximum(d - radius, 0.0) / GRADING, h)
        excess = CELLS_PER_H2 * (1.0 / size**2 - 1.0 / h**2)
        if key in names["points"]:
            width = 2.0 * math.pi * d  # circumference at distance d
        else:
            width = np.full_like(d, (1.0 if key in names["edges"] else 2.0) * lengths.get(key, 0))
        f = excess * width
        total += float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(d)))
    return total


def check_cells(ck: Checker, geometry: dict, names: dict | None, path: tuple) -> None:
    """A problem if the estimated cell count is above the geometry's ``max_cells``."""
    n = estimate_cells(geometry, names)
    limit = geometry.get("max_cells", MAX_CELLS)
    if n is not None and n > limit:
        refine = geometry.get("refine")
        ck.fail(path + ("h",), f"h = {geometry['h']:g}" + (f" with refine = {refine}" if refine
                else "") + f" would mesh about {n:.3g} cells, more than max_cells = {limit:g}; "
                "use a larger h (or a coarser refine), or raise the limit ([geometry] "
                "max_cells, or --max-cells on the command line) if you mean it")
