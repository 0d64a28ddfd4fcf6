"""The case-file schema: its tables and keys, the problems' report, the TOML line tracking.

A case file is a plate problem in TOML, checked in full before any meshing, then run.

The schema (every table but ``[geometry]``, ``[material]`` and ``[supports]`` is optional)::

    [case]            name, title, description, figure (the paper's label), claim
    [geometry]        builder = "paper_plate" | "rectangle" | "disc" | "polygon" | "annulus"
                                | "msh"
                      paper_plate: case, h, refine, order, max_cells
                      rectangle:   corner, size, h, points, curves, regions, holes, refine,
                                   order, max_cells
                      disc:        centre, radius, h, points, curves, regions, holes, refine,
                                   order, max_cells
                      polygon:     vertices, h, points, curves, regions, holes, refine, order,
                                   max_cells
                      annulus:     centre, inner_radius, outer_radius, h, points, curves,
                                   regions, refine, order, max_cells (edges "inner", "outer")
                      msh:         path (relative to the case file), holes = [NAME, ...]
                                   (physical surfaces that are holes)
                      points  = { NAME = [x, y] }
                      curves  = { NAME = { segment = [[x, y], [x, y]] }
                                       | { polyline = [[x, y], ...] } | { circle = [x, y, r] } }
                      regions = { NAME = { circle = [x, y, r] } | { polygon = [[x, y], ...] } }
                      holes   = the same as regions (each hole's edge is the edge NAME), or a
                                list [{ circle = ...}, ...] (edges "hole", "hole_1", ...)
                      refine  = { NAME = [h_local, radius] }
                      max_cells (2e6): the largest estimated cell count
                                   (cases.geometry_table.estimate_cells)
    [material]        E, D, nu (default 0.3)
    [[defects]]       type = one of DEFECT_TYPES, with its keys (see DEFECT_KEYS); point
                      defects take a name
    [[ensembles]]     type = "wall" | "dipole" | "lattice" | "random", with its keys
                      (fvk_dolfinx.cases.ensembles_table: ENSEMBLE_KEYS)
    [supports]        pins = [point name or [x, y], ...]; edges = { EDGE = "free" |
                      "clamped" | "simply_supported" }
    [solver]          degree (2), beta, strength (1.0), initial = "deflation" | "search"
                      | "flat" | "bump" | "shapes" | "ramp", amplitude (0.05 for the
                      heuristics; one more rung for deflation), bump_site, bump_width (0.3),
                      search_rounds (3), ramp_steps (8),
                      snes = { option = value }
    [output]          fields (true), pictures (true), format = "vtx" | "xdmf",
                      probe_radius (0.25)
    [continuation]    start, target, ds, ds_max, max_steps, switch_branch (true)
    [refinement]      indicator ("residual" | "residual_h1" | "max_deflection"), steps (4),
                      fraction (0.5),
                      max_dofs (none):
                      adaptive mark-and-refine after the solve
                      (fvk_dolfinx.analysis.adaptivity)
    [foundation]      stiffness (k > 0), shape (number or expression of x, y; 0), region:
                      a Winkler foundation k/2 (w - f)^2 (fvk_dolfinx.cases.substrate)
    [membrane_load]   uniaxial = s (angle) | biaxial = s or [sxx, syy] | shear = tau |
                      stress = [sxx, syy, sxy]: a far-field stress on the outer boundary

Numbers may be written as expressions of ``pi`` (``angle = "pi/3"``). Every problem found is
reported at once, each with the key, the TOML line and what is allowed (:class:`CaseError`).
Checked before meshing, besides types, ranges and names: named points, sites and pins inside
the domain (rectangle, disc, polygon); no defect site on the boundary or within round-off of
it (:data:`fvk_dolfinx.geometry.domain.BOUNDARY_TOL` x the diameter: the Airy function is
pinned there and a source would be overwritten); the estimated cell count at most
``max_cells``. Pins given as ``[x, y]`` become geometry points (mesh vertices). For a mesh file
the same site and pin checks run once it is read, before the plate is built (a pin off its
vertices is refused with the nearest vertex).
"""

from __future__ import annotations

import ast
import math
import operator
import re
from collections.abc import Sequence
from typing import Any

from fvk_dolfinx.analysis.search import STRATEGIES
from fvk_dolfinx.geometry.curves import Circle, CurveSpec, Polyline
from fvk_dolfinx.geometry.domain import PAPER_CASES, PAPER_POINTS, paper_inputs

__all__ = [
    "BUILDERS",
    "CASE_KEYS",
    "CELLS_PER_H2",
    "CONTINUATION_KEYS",
    "DEFECT_KEYS",
    "DEFECT_TYPES",
    "EDGE_KINDS",
    "GEOMETRY_KEYS",
    "INITIAL",
    "MATERIAL_KEYS",
    "MAX_CELLS",
    "OUTPUT_KEYS",
    "PAPER_CASES",
    "PAPER_CURVES",
    "PAPER_POINTS",
    "REFINEMENT_KEYS",
    "SOLVER_KEYS",
    "SUPPORT_KEYS",
    "TABLES",
    "CaseError",
    "Checker",
    "Lines",
    "curve_kind",
    "dotted",
    "eval_number",
    "type_name",
    "typed_tables",
]


def curve_kind(spec: CurveSpec) -> str:
    """The kind of a curve as the case validator names it: "segment", "polyline", "closed" (a
    closed polyline) or "circle"."""
    if isinstance(spec, Circle):
        return "circle"
    if isinstance(spec, Polyline):
        return "closed" if spec.closed else "polyline"
    return "segment"


# --- the schema --------------------------------------------------------------------------------

BUILDERS = ("paper_plate", "rectangle", "disc", "polygon", "annulus", "msh")
EDGE_KINDS = ("free", "clamped", "simply_supported")
INITIAL = STRATEGIES  # [solver] initial: the strategies of equilibria.find_stable_state
# the paper's plates: case -> {curve name: kind} (the points are PAPER_POINTS)
PAPER_CURVES = {case: {name: curve_kind(spec) for name, spec in
                       paper_inputs(case).get("curves", {}).items()} for case in PAPER_CASES}
MAX_CELLS = 2_000_000  # default limit of the estimated cell count ([geometry] max_cells)
# gmsh's triangles of size h: about CELLS_PER_H2 / h^2 per unit area (an equilateral triangle
# of side h has area sqrt(3)/4 h^2); see estimate_cells for how close that is
CELLS_PER_H2 = 4.0 / math.sqrt(3.0)

TABLES = ("case", "geometry", "material", "defects", "ensembles", "supports", "solver",
          "output", "continuation", "refinement", "foundation", "membrane_load", "dynamics")
CASE_KEYS = ("name", "title", "description", "figure", "claim")
GEOMETRY_KEYS = {
    "paper_plate": ("builder", "case", "h", "refine", "order", "max_cells"),
    "rectangle": ("builder", "corner", "size", "h", "points", "curves", "regions", "holes",
                  "refine", "order", "max_cells"),
    "disc": ("builder", "centre", "radius", "h", "points", "curves", "regions", "holes",
             "refine", "order", "max_cells"),
    "polygon": ("builder", "vertices", "h", "points", "curves", "regions", "holes", "refine",
                "order", "max_cells"),
    "annulus": ("builder", "centre", "inner_radius", "outer_radius", "h", "points", "curves",
                "regions", "refine", "order", "max_cells"),
    "msh": ("builder", "path", "holes"),
}
MATERIAL_KEYS = ("E", "D", "nu")
SUPPORT_KEYS = ("pins", "edges")
SOLVER_KEYS = ("degree", "beta", "strength", "initial", "amplitude", "bump_site", "bump_width",
               "search_rounds", "ramp_steps", "snes")
OUTPUT_KEYS = ("fields", "pictures", "format", "probe_radius")
CONTINUATION_KEYS = ("start", "target", "ds", "ds_max", "max_steps", "switch_branch")
REFINEMENT_KEYS = ("indicator", "steps", "fraction", "max_dofs")

# defect type -> {key: (kind, required)}; kinds: site, curve, region, number, vector,
# positive, name
DEFECT_KEYS: dict[str, dict[str, tuple[str, bool]]] = {
    "wedge_disclination": {"site": ("site", True), "angle": ("number", False),
                           "s": ("number", False), "core_radius": ("positive", False),
                           "name": ("name", False)},
    "edge_dislocation": {"site": ("site", True), "burgers": ("vector", True),
                         "core_radius": ("positive", False), "name": ("name", False)},
    "dislocation_line": {"curve": ("curve", True), "burgers": ("vector", True),
                         "tangent": ("vector", True)},
    "dislocation_loop": {"curve": ("closed_curve", True), "b": ("number", True)},
    "fold_line": {"curve": ("curve", True), "slope_jump": ("number", True)},
    "stretching_growth": {"laplacian": ("number", True), "region": ("region", False)},
    "bending_growth": {"laplacian": ("number", True), "region": ("region", False)},
    "screw_dislocation": {"site": ("site", True), "b": ("number", True),
                          "core_radius": ("positive", False)},
    "twist_disclination": {"density": ("number", True), "region": ("region", False)},
}
DEFECT_TYPES = tuple(DEFECT_KEYS)


class CaseError(ValueError):
    """A case file that cannot be run. ``problems`` lists (key, line, message) for each fault.

    ``str()`` gives one line per problem: ``FILE:LINE: KEY: what is wrong; allowed: ...``.
    """

    def __init__(self, problems: list[tuple[str, int | None, str]], source: str = "<case>"):
        self.problems = list(problems)
        self.source = source
        self.key = problems[0][0] if problems else ""
        self.line = problems[0][1] if problems else None
        lines = []
        for key, line, message in self.problems:
            where = f"{source}:{line}" if line else source
            lines.append(f"{where}: {key}: {message}")
        n = len(self.problems)
        head = f"{n} problem{'s' if n != 1 else ''} in case file {source}:\n  "
        super().__init__(head + "\n  ".join(lines))


# --- numbers that may be written with pi --------------------------------------------------------

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.USub: operator.neg,
        ast.UAdd: operator.pos}


def eval_number(text: str) -> float:
    """A number from an arithmetic expression of numbers and ``pi`` (nothing else)."""

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float) \
                and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.Name) and node.id == "pi":
            return math.pi
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError(text)

    return float(ev(ast.parse(text.strip(), mode="eval")))


# --- where keys are in the TOML text -------------------------------------------------------------

_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_\-\.\" ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+(?:\s*\.\s*[A-Za-z0-9_\-]+)*)\s*=")


class Lines:
    """Line numbers of tables and keys in a TOML text (best effort, for error messages)."""

    def __init__(self, text: str | None):
        self.lines: dict[tuple, int] = {}
        if not text:
            return
        table: tuple = ()
        counts: dict[tuple, int] = {}
        for number, line in enumerate(text.splitlines(), start=1):
            m = _HEADER.match(line)
            if m and "=" not in line.split("]")[0]:
                parts = tuple(p.strip().strip('"') for p in m.group(2).split("."))
                if m.group(1) == "[[":
                    i = counts.get(parts, 0)
                    counts[parts] = i + 1
                    table = parts + (i,)
                else:
                    table = parts
                self.lines.setdefault(table, number)
                continue
            m = _KEY.match(line)
            if m:
                key = tuple(p.strip() for p in m.group(1).split("."))
                self.lines.setdefault(table + key, number)

    def of(self, path: tuple) -> int | None:
        for n in range(len(path), 0, -1):
            if path[:n] in self.lines:
                return self.lines[path[:n]]
        return None


def dotted(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


class Checker:
    """Collects problems while reading a case dict."""

    def __init__(self, lines: Lines):
        self.lines = lines
        self.problems: list[tuple[str, int | None, str]] = []

    def fail(self, path: tuple, message: str) -> None:
        self.problems.append((dotted(path), self.lines.of(path), message))

    def table(self, data: Any, path: tuple, allowed: Sequence[str], what: str = "") -> dict:
        if not isinstance(data, dict):
            self.fail(path, f"must be a table, got {type_name(data)}")
            return {}
        for key in data:
            if key not in allowed:
                self.fail(path + (key,), f"unknown key {key!r}{what}; allowed: "
                          f"{', '.join(allowed)}")
        return data

    def number(self, data: dict, path: tuple, key: str, default: Any = None, *,
               required: bool = False, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False, integer: bool = False,
               rule: str = "") -> Any:
        p = path + (key,)
        if key not in data:
            if required:
                self.fail(p, f"missing; {rule or 'a number is required'}")
            return default
        value = data[key]
        if isinstance(value, bool):
            self.fail(p, f"must be a number, got a boolean {value!r}")
            return default
        if integer:
            if not isinstance(value, int):
                self.fail(p, f"must be an integer, got {type_name(value)} {value!r}")
                return default
        elif isinstance(value, str):
            try:
                value = eval_number(value)
            except (ValueError, SyntaxError, ZeroDivisionError, OverflowError):
                self.fail(p, f"{value!r} is not a number; write a number or an expression "
                          "of numbers and pi, e.g. \"pi/3\"")
                return default
        elif not isinstance(value, int | float):
            self.fail(p, f"must be a number, got {type_name(value)} {value!r}")
            return default
        value = int(value) if integer else float(value)
        if not math.isfinite(value):
            self.fail(p, f"must be finite, got {value!r}")
            return default
        bad_low = low is not None and (value <= low if low_open else value < low)
        bad_high = high is not None and (value >= high if high_open else value > high)
        if bad_low or bad_high:
            lo = "" if low is None else (f"> {low:g}" if low_open else f">= {low:g}")
            hi = "" if high is None else (f"< {high:g}" if high_open else f"<= {high:g}")
            bounds = " and ".join(b for b in (lo, hi) if b)
            self.fail(p, f"{value!r} is not allowed; it must be {bounds}"
                      + (f" ({rule})" if rule else ""))
            return default
        return value

    def string(self, data: dict, path: tuple, key: str, default: Any = None, *,
               required: bool = False, choices: Sequence[str] | None = None) -> Any:
        p = path + (key,)
        if key not in data:
            if required:
                allowed = f"; allowed: {', '.join(choices)}" if choices else ""
                self.fail(p, f"missing{allowed}")
            return default
        value = data[key]
        if not isinstance(value, str):
            self.fail(p, f"must be a string, got {type_name(value)} {value!r}")
            return default
        if choices is not None and value not in choices:
            self.fail(p, f"{value!r} is not allowed; allowed: {', '.join(choices)}")
            return default
        return value

    def boolean(self, data: dict, path: tuple, key: str, default: bool) -> bool:
        if key not in data:
            return default
        value = data[key]
        if not isinstance(value, bool):
            self.fail(path + (key,), f"must be true or false, got {type_name(value)} {value!r}")
            return default
        return value

    def point(self, value: Any, path: tuple, n: int = 2) -> tuple | None:
        ok = isinstance(value, list) and len(value) == n and all(
            isinstance(v, int | float | str) and not isinstance(v, bool) for v in value)
        if ok:
            try:
                out = tuple(eval_number(v) if isinstance(v, str) else float(v) for v in value)
            except (ValueError, SyntaxError, ZeroDivisionError, OverflowError):
                ok = False
            else:
                if all(math.isfinite(v) for v in out):
                    return out
                ok = False
        self.fail(path, f"must be a list of {n} finite numbers, got {value!r}")
        return None

    def points(self, value: Any, path: tuple, minimum: int) -> list | None:
        if not isinstance(value, list) or len(value) < minimum:
            self.fail(path, f"must be a list of at least {minimum} points [x, y], got {value!r}")
            return None
        pts = [self.point(v, path + (i,)) for i, v in enumerate(value)]
        return None if any(p is None for p in pts) else pts


def type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)


def typed_tables(ck: Checker, data: Any, table: str, keys: dict, what: str = "") -> list:
    """The entries of an array of tables ``[[table]]`` whose ``type`` is one of ``keys``:
    ``(i, path, entry, type, its key spec)`` for each, their unknown keys reported; problems
    (not an array, not a table, an unknown type) go to ``ck``."""
    if not isinstance(data, list):
        ck.fail((table,), f"must be an array of tables [[{table}]], got " + type_name(data))
        return []
    out = []
    for i, d in enumerate(data):
        path = (table, i)
        if not isinstance(d, dict):
            ck.fail(path, f"must be a table, got {type_name(d)}")
            continue
        kind = ck.string(d, path, "type", required=True, choices=tuple(keys))
        if kind is None:
            continue
        ck.table(d, path, ("type",) + tuple(keys[kind]), f" for a {kind}{what}")
        out.append((i, path, d, kind, keys[kind]))
    return out
