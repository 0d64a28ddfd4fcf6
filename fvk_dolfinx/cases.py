"""Case files: a plate problem in TOML, checked in full before any meshing, then run.

``python3 -m fvk_dolfinx run CASE.toml`` reads a case, builds the geometry, the plate and its
defects, looks for a stable equilibrium (see :func:`find_stable_state`), and writes into the
output folder (default ``output/NAME/``)::

    NAME.json        summary: max |w|, energies, stability count, slope jumps, Newton
                     iterations, wall times, and the numbers the paper's claims are checked on
    NAME_w.bp        w, Phi (VTX, for ParaView); NAME_stress.bp: sigma_11, sigma_22, sigma_12, K
    NAME.png         the paper-style figure (warped w + the three stress maps)
    NAME_w.png       the warped surface alone

The schema (every table but ``[geometry]``, ``[material]`` and ``[supports]`` is optional)::

    [case]            name, title, description, figure (the paper's label), claim
    [geometry]        builder = "paper_plate" | "rectangle" | "disc" | "polygon" | "msh"
                      paper_plate: case, h, refine, order
                      rectangle:   corner, size, h, points, curves, regions, refine, order
                      disc:        centre, radius, h, points, curves, regions, refine, order
                      polygon:     vertices, h, points, curves, regions, refine, order
                      msh:         path (relative to the case file)
                      points  = { NAME = [x, y] }
                      curves  = { NAME = { segment = [[x, y], [x, y]] }
                                       | { polyline = [[x, y], ...] } | { circle = [x, y, r] } }
                      regions = { NAME = { circle = [x, y, r] } | { polygon = [[x, y], ...] } }
                      refine  = { NAME = [h_local, radius] }
    [material]        E, D, nu (default 0.3)
    [[defects]]       type = one of DEFECT_TYPES, with its keys (see DEFECT_KEYS)
    [supports]        pins = [point name or [x, y], ...]; edges = { EDGE = "free" |
                      "clamped" | "simply_supported" }
    [solver]          degree (2), beta, strength (1.0), initial = "search" | "flat" | "bump"
                      | "shapes" | "ramp", amplitude (0.05), bump_site, bump_width (0.3),
                      search_rounds (3), ramp_steps (8),
                      snes = { option = value }
    [output]          fields (true), pictures (true), format = "vtx" | "xdmf",
                      probe_radius (0.25)
    [continuation]    start, target, ds, ds_max, max_steps, switch_branch (true)

Numbers may be written as expressions of ``pi`` (``angle = "pi/3"``). Every problem found is
reported at once, each with the key, the TOML line and what is allowed (:class:`CaseError`).
"""

from __future__ import annotations

import ast
import dataclasses
import math
import operator
import os
import pathlib
import re
import time
import tomllib
from collections.abc import Callable, Sequence
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import ufl
from dolfinx import fem

__all__ = [
    "BUILDERS",
    "DEFECT_KEYS",
    "DEFECT_TYPES",
    "Case",
    "CaseError",
    "buckling_mode",
    "buckling_modes",
    "build_defects",
    "build_geometry",
    "build_plate",
    "find_stable_state",
    "is_w_symmetric",
    "load_case",
    "parse_case",
    "run_case",
    "state_summary",
]

# --- the schema --------------------------------------------------------------------------------

BUILDERS = ("paper_plate", "rectangle", "disc", "polygon", "msh")
EDGE_KINDS = ("free", "clamped", "simply_supported")
INITIAL = ("search", "flat", "bump", "shapes", "ramp")
PAPER_CASES = ("centre_point", "line_y1", "lines_x1_y1", "loop")
PAPER_POINTS = {
    "centre": (1.0, 1.0),
    "bottom_left": (0.0, 0.0),
    "bottom_right": (2.0, 0.0),
    "top_right": (2.0, 2.0),
    "top_left": (0.0, 2.0),
}
PAPER_CURVES = {
    "centre_point": {},
    "line_y1": {"line_y1": "segment"},
    "lines_x1_y1": {"line_y1": "segment", "line_x1": "segment"},
    "loop": {"loop": "circle"},
}
RECTANGLE_EDGES = ("bottom", "right", "top", "left")

TABLES = ("case", "geometry", "material", "defects", "supports", "solver", "output",
          "continuation")
CASE_KEYS = ("name", "title", "description", "figure", "claim")
GEOMETRY_KEYS = {
    "paper_plate": ("builder", "case", "h", "refine", "order"),
    "rectangle": ("builder", "corner", "size", "h", "points", "curves", "regions", "refine",
                  "order"),
    "disc": ("builder", "centre", "radius", "h", "points", "curves", "regions", "refine",
             "order"),
    "polygon": ("builder", "vertices", "h", "points", "curves", "regions", "refine", "order"),
    "msh": ("builder", "path"),
}
MATERIAL_KEYS = ("E", "D", "nu")
SUPPORT_KEYS = ("pins", "edges")
SOLVER_KEYS = ("degree", "beta", "strength", "initial", "amplitude", "bump_site", "bump_width",
               "search_rounds", "ramp_steps", "snes")
OUTPUT_KEYS = ("fields", "pictures", "format", "probe_radius")
CONTINUATION_KEYS = ("start", "target", "ds", "ds_max", "max_steps", "switch_branch")

# defect type -> {key: (kind, required)}; kinds: site, curve, region, number, vector
DEFECT_KEYS: dict[str, dict[str, tuple[str, bool]]] = {
    "wedge_disclination": {"site": ("site", True), "angle": ("number", False),
                           "s": ("number", False)},
    "edge_dislocation": {"site": ("site", True), "burgers": ("vector", True)},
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


def _eval_number(text: str) -> float:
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


class _Lines:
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


def _dotted(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


class _Checker:
    """Collects problems while reading a case dict."""

    def __init__(self, lines: _Lines):
        self.lines = lines
        self.problems: list[tuple[str, int | None, str]] = []

    def fail(self, path: tuple, message: str) -> None:
        self.problems.append((_dotted(path), self.lines.of(path), message))

    def table(self, data: Any, path: tuple, allowed: Sequence[str], what: str = "") -> dict:
        if not isinstance(data, dict):
            self.fail(path, f"must be a table, got {_type(data)}")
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
                self.fail(p, f"must be an integer, got {_type(value)} {value!r}")
                return default
        elif isinstance(value, str):
            try:
                value = _eval_number(value)
            except (ValueError, SyntaxError, ZeroDivisionError, OverflowError):
                self.fail(p, f"{value!r} is not a number; write a number or an expression "
                          "of numbers and pi, e.g. \"pi/3\"")
                return default
        elif not isinstance(value, int | float):
            self.fail(p, f"must be a number, got {_type(value)} {value!r}")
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
            self.fail(p, f"must be a string, got {_type(value)} {value!r}")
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
            self.fail(path + (key,), f"must be true or false, got {_type(value)} {value!r}")
            return default
        return value

    def point(self, value: Any, path: tuple, n: int = 2) -> tuple | None:
        ok = isinstance(value, list) and len(value) == n and all(
            isinstance(v, int | float | str) and not isinstance(v, bool) for v in value)
        if ok:
            try:
                out = tuple(_eval_number(v) if isinstance(v, str) else float(v) for v in value)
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


def _type(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a table"}.get(type(value), type(value).__name__)


# --- the validated case --------------------------------------------------------------------------


@dataclasses.dataclass
class Case:
    """A validated case (see the module docstring for the schema).

    Attributes:
        name, title, description, figure, claim: the ``[case]`` table.
        geometry: builder name and its arguments (numbers and names checked).
        material: ``{"E", "D", "nu"}``.
        defects: one dict per defect, ``type`` plus its keys (numbers evaluated).
        pins, edges: the supports.
        solver, output: settings with defaults filled in.
        continuation: settings, or None.
        source: the file it came from (or "<dict>").
        names: the points, curves, regions and edges the geometry will have (None: unknown
            before the mesh file is read).
    """

    name: str
    title: str
    description: str
    figure: str
    claim: str
    geometry: dict
    material: dict
    defects: list[dict]
    pins: list
    edges: dict
    solver: dict
    output: dict
    continuation: dict | None
    source: str = "<dict>"
    names: dict | None = None

    @property
    def h(self) -> float | None:
        """The mesh size (None for a mesh file)."""
        return self.geometry.get("h")

    def with_h(self, h: float) -> Case:
        """A copy with mesh size ``h`` (for coarse runs); ignored for mesh files."""
        if self.geometry["builder"] == "msh":
            return self
        if not (isinstance(h, int | float) and h > 0 and math.isfinite(h)):
            raise CaseError([("geometry.h", None, f"{h!r} is not allowed; it must be > 0")],
                            self.source)
        geometry = dict(self.geometry, h=float(h))
        if "refine" in geometry:
            geometry["refine"] = {k: (min(hl, h), r) for k, (hl, r) in geometry["refine"].items()}
        return dataclasses.replace(self, geometry=geometry)


def load_case(path: str | os.PathLike) -> Case:
    """Read and validate a TOML case file (no meshing). Raises :class:`CaseError`."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise CaseError([("(file)", None, f"cannot read the case file: {e.strerror}")],
                        str(path)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        line = getattr(e, "lineno", None)
        if line is None:
            m = re.search(r"line (\d+)", str(e))
            line = int(m.group(1)) if m else None
        raise CaseError([("(syntax)", line, f"not valid TOML: {e}")], str(path)) from None
    return parse_case(data, source=str(path), text=text, base=path.parent,
                      default_name=path.stem)


def parse_case(data: dict, *, source: str = "<dict>", text: str | None = None,
               base: str | os.PathLike = ".", default_name: str = "case") -> Case:
    """Validate a case given as a dict (as ``tomllib`` returns it). Raises :class:`CaseError`."""
    ck = _Checker(_Lines(text))
    ck.table(data, (), TABLES, " (a top-level table)")
    for required in ("geometry", "material", "supports"):
        if required not in data:
            ck.fail((required,), f"missing table [{required}]")

    meta = ck.table(data.get("case", {}), ("case",), CASE_KEYS)
    strings = {k: ck.string(meta, ("case",), k, "") for k in CASE_KEYS}
    name = strings["name"] or default_name
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
        ck.fail(("case", "name"), f"{name!r} is not allowed; use letters, digits, '_', '-', '.'"
                " (it names the output files)")

    geometry, names = _check_geometry(ck, data.get("geometry", {}), pathlib.Path(base))
    material = _check_material(ck, data.get("material", {}))
    defects = _check_defects(ck, data.get("defects", []), names)
    pins, edges = _check_supports(ck, data.get("supports", {}), names)
    solver = _check_solver(ck, data.get("solver", {}), names)
    output = _check_output(ck, data.get("output", {}))
    continuation = _check_continuation(ck, data.get("continuation"), solver)
    if ck.problems:
        raise CaseError(ck.problems, source)
    return Case(name=name, title=strings["title"] or name, description=strings["description"],
                figure=strings["figure"], claim=strings["claim"], geometry=geometry,
                material=material, defects=defects, pins=pins, edges=edges, solver=solver,
                output=output, continuation=continuation, source=source, names=names)


def _check_geometry(ck: _Checker, data: Any, base: pathlib.Path) -> tuple[dict, dict | None]:
    path = ("geometry",)
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table, got {_type(data)}")
        return {}, None
    builder = ck.string(data, path, "builder", required=True, choices=BUILDERS)
    if builder is None:
        return {}, None
    ck.table(data, path, GEOMETRY_KEYS[builder], f" for builder {builder!r}")
    out: dict[str, Any] = {"builder": builder}
    if builder == "msh":
        p = ck.string(data, path, "path", required=True)
        if p is not None:
            full = (base / p) if not os.path.isabs(p) else pathlib.Path(p)
            if not full.is_file():
                ck.fail(path + ("path",), f"mesh file {str(full)!r} does not exist")
            out["path"] = str(full)
        return out, None

    out["h"] = ck.number(data, path, "h", 0.1, low=0.0, low_open=True, rule="the mesh size")
    out["order"] = ck.number(data, path, "order", 1, integer=True, low=1, high=2,
                             rule="geometry order 1 or 2")
    names: dict[str, Any] = {"points": {}, "curves": {}, "regions": {"bulk"}, "edges": (),
                             "bbox": None}
    if builder == "paper_plate":
        case = ck.string(data, path, "case", required=True, choices=PAPER_CASES)
        out["case"] = case
        names["points"] = dict(PAPER_POINTS)
        names["curves"] = dict(PAPER_CURVES.get(case, {}))
        if case == "loop":
            names["regions"] = {"bulk", "inside"}
        names["edges"] = RECTANGLE_EDGES
        names["bbox"] = ((0.0, 0.0), (2.0, 2.0))
    else:
        if builder == "rectangle":
            corner = ck.point(data["corner"], path + ("corner",)) if "corner" in data \
                else (0.0, 0.0)
            size = ck.point(data["size"], path + ("size",)) if "size" in data else (2.0, 2.0)
            if size is not None and not (size[0] > 0 and size[1] > 0):
                ck.fail(path + ("size",), f"{list(size)} is not allowed; width and height must "
                        "be > 0")
                size = None
            out["corner"], out["size"] = corner, size
            names["edges"] = RECTANGLE_EDGES
            if corner and size:
                names["bbox"] = (corner, (corner[0] + size[0], corner[1] + size[1]))
        elif builder == "disc":
            centre = ck.point(data["centre"], path + ("centre",)) if "centre" in data \
                else (0.0, 0.0)
            radius = ck.number(data, path, "radius", 1.0, low=0.0, low_open=True,
                               rule="the disc radius")
            out["centre"], out["radius"] = centre, radius
            names["edges"] = ("boundary",)
            if centre and radius:
                names["disc"] = (centre, radius)
        else:
            if "vertices" not in data:
                ck.fail(path + ("vertices",), "missing; the polygon's vertices [[x, y], ...]")
                verts = None
            else:
                verts = ck.points(data["vertices"], path + ("vertices",), 3)
            out["vertices"] = verts
            n = len(verts) if verts else 0
            if verts and verts[0] == verts[-1]:
                n -= 1
            names["edges"] = tuple(f"edge{i}" for i in range(n))
        out["points"] = _check_named_points(ck, data.get("points", {}), path + ("points",))
        out["curves"], curve_kinds = _check_curves(ck, data.get("curves", {}), path + ("curves",))
        out["regions"] = _check_regions(ck, data.get("regions", {}), path + ("regions",))
        names["points"] = dict(out["points"])
        names["curves"] = curve_kinds
        names["regions"] = {"bulk"} | set(out["regions"])
        everything = list(out["points"]) + list(out["curves"]) + list(out["regions"])
        for n_ in set(everything):
            if everything.count(n_) > 1 or n_ in names["edges"] or n_ == "bulk":
                ck.fail(path, f"name {n_!r} is used twice (points, curves, regions and edges "
                        "share one namespace)")
    refine = data.get("refine", {})
    out_refine = {}
    if not isinstance(refine, dict):
        ck.fail(path + ("refine",), f"must be a table NAME = [h_local, radius], got "
                f"{_type(refine)}")
    else:
        known = set(names["points"]) | set(names["curves"]) | set(names["edges"])
        for key, value in refine.items():
            p = path + ("refine", key)
            if key not in known:
                ck.fail(p, f"refines unknown name {key!r}; known points, curves and edges: "
                        f"{', '.join(sorted(known)) or '(none)'}")
                continue
            pair = ck.point(value, p)
            if pair is not None:
                if not (pair[0] > 0 and pair[1] > 0):
                    ck.fail(p, f"{list(pair)} is not allowed; [h_local, radius] must be > 0")
                else:
                    out_refine[key] = pair
    if out_refine:
        out["refine"] = out_refine
    for pname, xy in names["points"].items():
        if not _inside(names, xy):
            ck.fail(path + ("points", pname), f"point {list(xy)} lies outside the domain")
    return out, names


def _inside(names: dict, xy: Sequence[float], tol: float = 1e-12) -> bool:
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        return x0 - tol <= xy[0] <= x1 + tol and y0 - tol <= xy[1] <= y1 + tol
    if names.get("disc"):
        (cx, cy), r = names["disc"]
        return math.hypot(xy[0] - cx, xy[1] - cy) <= r + tol
    return True


def _check_named_points(ck: _Checker, data: Any, path: tuple) -> dict:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table NAME = [x, y], got {_type(data)}")
        return {}
    out = {}
    for key, value in data.items():
        xy = ck.point(value, path + (key,))
        if xy is not None:
            out[key] = xy
    return out


def _check_curves(ck: _Checker, data: Any, path: tuple) -> tuple[dict, dict]:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table of curves, got {_type(data)}")
        return {}, {}
    out, kinds = {}, {}
    for key, value in data.items():
        p = path + (key,)
        spec = ck.table(value, p, ("segment", "polyline", "circle"))
        if len(spec) != 1:
            ck.fail(p, "give exactly one of segment = [[x, y], [x, y]], polyline = [[x, y], ...],"
                    " circle = [x, y, radius]")
            continue
        (kind, v), = spec.items()
        if kind == "segment":
            pts = ck.points(v, p + (kind,), 2)
            if pts is not None and len(pts) != 2:
                ck.fail(p + (kind,), "a segment has exactly 2 end points")
                pts = None
            if pts is not None:
                out[key], kinds[key] = ("segment", pts), "segment"
        elif kind == "polyline":
            pts = ck.points(v, p + (kind,), 2)
            if pts is not None:
                closed = len(pts) > 2 and pts[0] == pts[-1]
                out[key], kinds[key] = ("polyline", pts), ("closed" if closed else "polyline")
        elif kind == "circle":
            c = ck.point(v, p + (kind,), 3)
            if c is not None:
                if not c[2] > 0:
                    ck.fail(p + (kind,), f"radius {c[2]!r} is not allowed; it must be > 0")
                else:
                    out[key], kinds[key] = ("circle", c), "circle"
    return out, kinds


def _check_regions(ck: _Checker, data: Any, path: tuple) -> dict:
    if not isinstance(data, dict):
        ck.fail(path, f"must be a table of regions, got {_type(data)}")
        return {}
    out = {}
    for key, value in data.items():
        p = path + (key,)
        spec = ck.table(value, p, ("circle", "polygon"))
        if len(spec) != 1:
            ck.fail(p, "give exactly one of circle = [x, y, radius], polygon = [[x, y], ...]")
            continue
        (kind, v), = spec.items()
        if kind == "circle":
            c = ck.point(v, p + (kind,), 3)
            if c is not None and c[2] > 0:
                out[key] = ("circle", c)
            elif c is not None:
                ck.fail(p + (kind,), f"radius {c[2]!r} is not allowed; it must be > 0")
        else:
            pts = ck.points(v, p + (kind,), 3)
            if pts is not None:
                out[key] = ("polygon", pts)
    return out


def _check_material(ck: _Checker, data: Any) -> dict:
    path = ("material",)
    data = ck.table(data, path, MATERIAL_KEYS)
    return {
        "E": ck.number(data, path, "E", required=True, low=0.0, low_open=True,
                       rule="2D Young's modulus"),
        "D": ck.number(data, path, "D", required=True, low=0.0, low_open=True,
                       rule="bending modulus"),
        "nu": ck.number(data, path, "nu", 0.3, low=-1.0, high=1.0, low_open=True,
                        high_open=True, rule="Poisson ratio of a 2D isotropic sheet"),
    }


def _check_name(ck: _Checker, value: Any, path: tuple, kind: str, names: dict | None) -> Any:
    """A site/curve/region name (or a site's [x, y]) checked against the geometry's names."""
    if kind == "site" and isinstance(value, list):
        xy = ck.point(value, path)
        if xy is not None and names is not None and not _inside(names, xy):
            ck.fail(path, f"site {list(xy)} lies outside the domain")
        return xy
    if not isinstance(value, str):
        what = "a point name or [x, y]" if kind == "site" else f"a {kind.replace('_', ' ')} name"
        ck.fail(path, f"must be {what}, got {_type(value)} {value!r}")
        return None
    if names is None:
        return value  # a mesh file: its names are checked once it is read
    table = {"site": "points", "curve": "curves", "closed_curve": "curves",
             "region": "regions"}[kind]
    known = names[table]
    if value not in known:
        ck.fail(path, f"unknown {table[:-1]} {value!r}; the geometry's {table} are: "
                f"{', '.join(sorted(known)) or '(none)'}")
        return None
    if kind == "closed_curve" and known[value] not in ("circle", "closed"):
        ck.fail(path, f"curve {value!r} is a {known[value]}, not a closed curve; a loop needs a "
                "circle or a closed polyline")
        return None
    return value


def _check_defects(ck: _Checker, data: Any, names: dict | None) -> list[dict]:
    if not isinstance(data, list):
        ck.fail(("defects",), "must be an array of tables [[defects]], got " + _type(data))
        return []
    out = []
    for i, d in enumerate(data):
        path = ("defects", i)
        if not isinstance(d, dict):
            ck.fail(path, f"must be a table, got {_type(d)}")
            continue
        kind = ck.string(d, path, "type", required=True, choices=DEFECT_TYPES)
        if kind is None:
            continue
        spec = DEFECT_KEYS[kind]
        ck.table(d, path, ("type",) + tuple(spec), f" for a {kind}")
        item: dict[str, Any] = {"type": kind}
        for key, (k, required) in spec.items():
            p = path + (key,)
            if key not in d:
                if required:
                    needed = ", ".join(x for x, (_, r) in spec.items() if r)
                    ck.fail(p, f"missing; a {kind} needs {needed}")
                continue
            if k in ("site", "curve", "closed_curve", "region"):
                item[key] = _check_name(ck, d[key], p, k, names)
            elif k == "vector":
                item[key] = ck.point(d[key], p)
            elif k == "positive":
                item[key] = ck.number(d, path, key, low=0.0, low_open=True)
            else:
                item[key] = ck.number(d, path, key)
        if kind == "wedge_disclination":
            if ("angle" in d) == ("s" in d):
                ck.fail(path, "give exactly one of angle (the Frank angle) or s (angle = "
                        "s pi/3, the paper's hexagonal-lattice units)")
            elif "s" in d and item.get("s") is not None:
                item["angle"] = item.pop("s") * math.pi / 3
        if kind == "dislocation_line" and item.get("burgers") and item.get("tangent"):
            b, t = np.array(item["burgers"]), np.array(item["tangent"])
            if np.linalg.norm(t) == 0:
                ck.fail(path + ("tangent",), "[0, 0] is not allowed; the tangent must be nonzero")
            elif abs(b @ t) > 1e-12 * max(1.0, float(np.linalg.norm(b))) * np.linalg.norm(t):
                ck.fail(path + ("burgers",), f"{list(b)} is not perpendicular to the tangent "
                        f"{list(t)}; an in-plane edge dislocation line needs burgers ⊥ tangent")
        out.append(item)
    return out


def _check_supports(ck: _Checker, data: Any, names: dict | None) -> tuple[list, dict]:
    path = ("supports",)
    data = ck.table(data, path, SUPPORT_KEYS)
    pins_raw = data.get("pins", [])
    pins = []
    if not isinstance(pins_raw, list):
        ck.fail(path + ("pins",), f"must be a list of point names or [x, y], got "
                f"{_type(pins_raw)}")
    else:
        for i, p in enumerate(pins_raw):
            v = _check_name(ck, p, path + ("pins", i), "site", names)
            if v is not None:
                pins.append(v)
    edges_raw = data.get("edges", {})
    edges = {}
    if not isinstance(edges_raw, dict):
        ck.fail(path + ("edges",), f"must be a table EDGE = kind, got {_type(edges_raw)}")
    else:
        for key, kind in edges_raw.items():
            p = path + ("edges", key)
            if names is not None and key not in names["edges"]:
                ck.fail(p, f"unknown edge {key!r}; the geometry's edges are: "
                        f"{', '.join(names['edges'])}")
                continue
            if kind not in EDGE_KINDS:
                ck.fail(p, f"{kind!r} is not allowed; allowed: {', '.join(EDGE_KINDS)}")
                continue
            edges[key] = kind
    if isinstance(pins_raw, list) and names is not None and all(
            k == "free" for k in edges.values()) and len(pins) == len(pins_raw):
        xy = [names["points"][p] if isinstance(p, str) else p for p in pins]
        spans = len(xy) >= 3 and np.linalg.matrix_rank(
            np.array(xy[1:]) - np.array(xy[0]), tol=1e-10) == 2
        if not spans:
            ck.fail(path + ("pins",), f"{pins_raw!r} leaves rigid modes {{1, x, y}} of w on a "
                    "plate free on every edge: pin at least three non-collinear points (the "
                    "paper pins three or four corners) or clamp / simply support an edge")
    return pins, edges


def _check_solver(ck: _Checker, data: Any, names: dict | None) -> dict:
    path = ("solver",)
    data = ck.table(data, path, SOLVER_KEYS)
    out = {
        "degree": ck.number(data, path, "degree", 2, integer=True, low=2, high=6,
                            rule="Lagrange degree of w and Phi; C0 interior penalty needs >= 2"),
        "beta": ck.number(data, path, "beta", None, low=0.0, low_open=True,
                          rule="interior penalty"),
        "strength": ck.number(data, path, "strength", 1.0),
        "initial": ck.string(data, path, "initial", "search", choices=INITIAL),
        "amplitude": ck.number(data, path, "amplitude", 0.05, low=0.0, low_open=True),
        "bump_width": ck.number(data, path, "bump_width", 0.3, low=0.0, low_open=True),
        "search_rounds": ck.number(data, path, "search_rounds", 3, integer=True, low=0, high=20),
        "ramp_steps": ck.number(data, path, "ramp_steps", 8, integer=True, low=1, high=200),
        "bump_site": None,
        "snes": {},
    }
    if "bump_site" in data:
        out["bump_site"] = _check_name(ck, data["bump_site"], path + ("bump_site",), "site",
                                       names)
    elif out["initial"] == "bump":
        if names is not None and "centre" not in names["points"]:
            ck.fail(path + ("bump_site",), "missing; initial = \"bump\" needs a bump_site (the "
                    "geometry has no point 'centre')")
        out["bump_site"] = "centre"
    snes = data.get("snes", {})
    if not isinstance(snes, dict):
        ck.fail(path + ("snes",), f"must be a table of PETSc SNES options, got {_type(snes)}")
    else:
        for key, value in snes.items():
            if not key.startswith("snes_"):
                ck.fail(path + ("snes", key), f"unknown option {key!r}; only snes_* options "
                        "(e.g. snes_max_it, snes_rtol) are allowed here")
            elif not isinstance(value, str | int | float | bool):
                ck.fail(path + ("snes", key), f"must be a string, number or boolean, got "
                        f"{_type(value)}")
            else:
                out["snes"][key] = value
    return out


def _check_output(ck: _Checker, data: Any) -> dict:
    path = ("output",)
    data = ck.table(data, path, OUTPUT_KEYS)
    return {
        "fields": ck.boolean(data, path, "fields", True),
        "pictures": ck.boolean(data, path, "pictures", True),
        "format": ck.string(data, path, "format", "vtx", choices=("vtx", "xdmf")),
        "probe_radius": ck.number(data, path, "probe_radius", 0.25, low=0.0, low_open=True),
    }


def _check_continuation(ck: _Checker, data: Any, solver: dict) -> dict | None:
    if data is None:
        return None
    path = ("continuation",)
    data = ck.table(data, path, CONTINUATION_KEYS)
    out = {
        "start": ck.number(data, path, "start", 0.0),
        "target": ck.number(data, path, "target", solver.get("strength", 1.0)),
        "ds": ck.number(data, path, "ds", 0.1, low=0.0, low_open=True),
        "ds_max": ck.number(data, path, "ds_max", 0.5, low=0.0, low_open=True),
        "max_steps": ck.number(data, path, "max_steps", 200, integer=True, low=1),
        "switch_branch": ck.boolean(data, path, "switch_branch", True),
    }
    if out["start"] is not None and out["target"] is not None and out["start"] == out["target"]:
        ck.fail(path + ("target",), f"{out['target']!r} equals start; the path needs a range")
    return out


# --- building ------------------------------------------------------------------------------------


def build_geometry(case: Case, comm: MPI.Comm = MPI.COMM_WORLD):
    """The case's :class:`~fvk_dolfinx.geometry.Geometry` (collective); mesh-file names are
    checked here, raising :class:`CaseError` like the file checks."""
    from fvk_dolfinx import geometry as g

    spec = case.geometry
    builder = spec["builder"]
    if builder == "msh":
        geo = g.from_gmsh(comm, spec["path"])
        _check_names_against(case, geo)
        return geo
    common = {"h": spec["h"], "refine": spec.get("refine"), "order": spec["order"]}
    if builder == "paper_plate":
        return g.paper_plate(comm, spec["case"], **common)
    curves = {k: _curve_spec(g, *v) for k, v in spec["curves"].items()}
    regions = {k: _region_spec(g, *v) for k, v in spec["regions"].items()}
    common.update(points=spec["points"], curves=curves, regions=regions)
    if builder == "rectangle":
        return g.rectangle(comm, corner=spec["corner"], size=spec["size"], **common)
    if builder == "disc":
        return g.disc(comm, centre=spec["centre"], radius=spec["radius"], **common)
    return g.polygon(comm, spec["vertices"], **common)


def _curve_spec(g, kind: str, value):
    if kind == "segment":
        return g.Segment(*value)
    if kind == "polyline":
        return g.Polyline(tuple(value))
    return g.Circle(value[:2], value[2])


def _region_spec(g, kind: str, value):
    if kind == "circle":
        return g.Circle(value[:2], value[2])
    return g.Polyline(tuple(value))


def _check_names_against(case: Case, geo) -> None:
    """For a mesh file: the defects' and supports' names against the mesh's groups."""
    names = {"points": dict(geo.points), "curves": {k: "closed" for k in geo.curves},
             "regions": set(geo.regions) | {"bulk"}, "edges": tuple(geo.edges)}
    ck = _Checker(_Lines(None))
    for i, d in enumerate(case.defects):
        for key, (kind, _) in DEFECT_KEYS[d["type"]].items():
            if kind in ("site", "curve", "closed_curve", "region") and key in d \
                    and isinstance(d[key], str):
                if kind == "region" and not geo.regions:
                    continue
                _check_name(ck, d[key], ("defects", i, key), kind, names)
    for i, p in enumerate(case.pins):
        _check_name(ck, p, ("supports", "pins", i), "site", names)
    for key in case.edges:
        if key not in names["edges"]:
            ck.fail(("supports", "edges", key), f"unknown edge {key!r}; the mesh's edges are: "
                    f"{', '.join(names['edges']) or '(none)'}")
    if ck.problems:
        raise CaseError(ck.problems, case.source)


def build_defects(case: Case) -> list:
    """The defect objects of :mod:`fvk_dolfinx.defects`."""
    from fvk_dolfinx import defects as df

    out = []
    for d in case.defects:
        t = d["type"]
        site = d.get("site")
        site = tuple(site) if isinstance(site, tuple | list) else site
        if t == "wedge_disclination":
            out.append(df.WedgeDisclination(site, d["angle"]))
        elif t == "edge_dislocation":
            out.append(df.EdgeDislocation(site, d["burgers"]))
        elif t == "dislocation_line":
            out.append(df.DislocationLine(d["curve"], d["burgers"], d["tangent"]))
        elif t == "dislocation_loop":
            out.append(df.DislocationLoop(d["curve"], d["b"]))
        elif t == "fold_line":
            out.append(df.FoldLine(d["curve"], d["slope_jump"]))
        elif t == "stretching_growth":
            out.append(df.StretchingGrowth(d["laplacian"], d.get("region")))
        elif t == "bending_growth":
            out.append(df.BendingGrowth(d["laplacian"], d.get("region")))
        elif t == "screw_dislocation":
            kw = {"core_radius": d["core_radius"]} if "core_radius" in d else {}
            out.append(df.ScrewDislocation(site, d["b"], **kw))
        elif t == "twist_disclination":
            out.append(df.TwistDisclination(d["density"], d.get("region")))
    return out


def build_plate(case: Case, geometry, options_prefix: str = "fvk_case_"):
    """The :class:`~fvk_dolfinx.plate.FvKPlate` of a case on its geometry (collective)."""
    from fvk_dolfinx.material import Material
    from fvk_dolfinx.plate import FvKPlate

    s = case.solver
    pins = [tuple(p) if isinstance(p, tuple | list) else p for p in case.pins]
    return FvKPlate(geometry, Material(**case.material), build_defects(case), edges=case.edges,
                    pins=pins, degree=s["degree"], beta=s["beta"], strength=s["strength"],
                    options_prefix=options_prefix)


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
    ksp = plate._ksp(J, "mode_")  # the plate's MUMPS factorisation (LDL^T), solves only
    ctx = _SchurInverse(ksp, J, iset)
    n_global = iset.getSizes()[1] if hasattr(iset, "getSizes") else comm.allreduce(n0)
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


def find_stable_state(plate, *, initial: str = "search", amplitude: float = 0.05,
                      bump_site: Any = "centre", bump_width: float = 0.3, rounds: int = 3,
                      ramp_steps: int = 8, snes_options: dict | None = None,
                      exhaustive: bool = False, log: Callable[[str], None] | None = None):
    """Look for a stable equilibrium: Newton from the flat state, then down unstable modes.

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
        initial: "search", "flat", "bump", "shapes" or "ramp".
        amplitude: Size of the perturbations (a length, like w).
        bump_site, bump_width: Where and how wide the bump is.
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

    log = log or (lambda _m: None)
    info = {"flat_stability": None, "rounds": 0, "newton_solves": 0, "newton_iterations": 0,
            "failed_solves": 0, "eigenvalues": [], "strategy": initial}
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


# --- numbers out ---------------------------------------------------------------------------------


def _integrate(plate, expr, measure) -> float:
    return plate.comm.allreduce(fem.assemble_scalar(fem.form(expr * measure)), op=MPI.SUM)


def state_summary(state, probe_radius: float = 0.25) -> dict:
    """Numbers of a state: everything of ``state.summary()`` plus what the paper's claims are
    checked on (collective).

    Keys: ``max_abs_w``, ``w_extreme`` (the signed value of largest magnitude), energies
    (``bending``, ``stretching``, ``pi``), ``stability``, ``newton_iterations``,
    ``slope_jumps`` (curve -> mean ``-[[d_n w]]``), ``points`` (name -> w there),
    ``gaussian_curvature_near`` (point name -> mean of det(Hess w) over the disc of radius
    ``probe_radius`` about it), ``w_spread`` (region -> RMS deviation of w from its mean
    there), ``curvature_rms`` (region -> RMS of |Hess w| over its cells; folds on facets do not
    count), ``max_abs_sigma`` and ``rms_sigma`` (per stress component).
    """
    from fvk_dolfinx import energy
    from fvk_dolfinx.io import derived_fields

    plate = state.plate
    geo = plate.geometry
    comm = plate.comm
    base = state.summary()
    out: dict[str, Any] = {
        "max_abs_w": base["max_abs_w"],
        "w_extreme": plate._signed_extreme(_owned_w(state)),
        "bending": base["bending"], "stretching": base["stretching"], "pi": base["pi"],
        "stability": base["stability"], "newton_iterations": base["newton_iterations"],
        "lam": base["lam"],
        "slope_jumps": {c: state.slope_jump(c) for c in geo.curves},
    }
    pts = dict(geo.points)
    out["points"] = {}
    if pts:
        values = state.evaluate("deflection", np.array([p[:2] for p in pts.values()]))
        out["points"] = {n: float(v) for n, v in zip(pts, values)}
    w = ufl.split(state.u)[0]
    K = energy.gaussian_curvature(w)
    x = ufl.SpatialCoordinate(plate.mesh)
    dx = ufl.Measure("dx", plate.mesh, metadata={"quadrature_degree": 4})
    out["gaussian_curvature_near"] = {}
    for n, p in pts.items():
        inside = ufl.conditional(ufl.lt((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2,
                                        probe_radius**2), 1.0, 0.0)
        area = _integrate(plate, inside, dx)
        if area > 0:
            out["gaussian_curvature_near"][n] = _integrate(plate, inside * K, dx) / area
    out["w_spread"], out["curvature_rms"] = {}, {}
    if geo.cell_tags is not None:
        dxr = ufl.Measure("dx", plate.mesh, subdomain_data=geo.cell_tags)
        for n, tag in geo.regions.items():
            area = _integrate(plate, fem.Constant(plate.mesh, 1.0), dxr(tag))
            if area > 0:
                mean = _integrate(plate, w, dxr(tag)) / area
                var = _integrate(plate, (w - mean) ** 2, dxr(tag)) / area
                out["w_spread"][n] = math.sqrt(max(var, 0.0))
                hess = ufl.grad(ufl.grad(w))
                curv = _integrate(plate, ufl.inner(hess, hess), dxr(tag)) / area
                out["curvature_rms"][n] = math.sqrt(max(curv, 0.0))
    fields = derived_fields(state)
    area = _integrate(plate, fem.Constant(plate.mesh, 1.0), dx)
    out["max_abs_sigma"], out["rms_sigma"] = {}, {}
    for name in ("sigma_11", "sigma_22", "sigma_12"):
        f = fields[name]
        n_owned = f.function_space.dofmap.index_map.size_local
        out["max_abs_sigma"][name] = comm.allreduce(
            float(np.max(np.abs(f.x.array[:n_owned]), initial=0.0)), op=MPI.MAX)
        out["rms_sigma"][name] = math.sqrt(max(_integrate(plate, f * f, dx) / area, 0.0))
    return out


def _owned_w(state) -> np.ndarray:
    _, dofs, n0 = _deflection_dofs(state.plate)
    return state.u.x.array[dofs[:n0]]


# --- running ----------------------------------------------------------------------------------


class _Progress:
    """Progress lines on rank 0, with the time since the start."""

    def __init__(self, comm: MPI.Comm, quiet: bool, name: str):
        self.comm, self.quiet, self.name, self.t0 = comm, quiet, name, time.perf_counter()

    def __call__(self, message: str) -> None:
        if not self.quiet and self.comm.rank == 0:
            print(f"[{self.name} {time.perf_counter() - self.t0:7.2f}s] {message}", flush=True)


def run_case(case: Case | str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD, *,
             output: str | os.PathLike | None = None, quiet: bool = False,
             h: float | None = None, pictures: bool | None = None,
             fields: bool | None = None) -> dict:
    """Run a case: mesh, plate, stable state (or continuation), files (collective).

    Args:
        case: A :class:`Case` or the path of a case file.
        comm: Communicator.
        output: Output folder (default ``output/NAME``).
        quiet: No progress lines.
        h: Override of the mesh size.
        pictures, fields: Overrides of ``[output]``.

    Returns:
        The summary (also written to ``OUTPUT/NAME.json``).
    """
    from fvk_dolfinx.io import write_fields, write_json

    if not isinstance(case, Case):
        case = load_case(case)
    if h is not None:
        case = case.with_h(h)
    out_dir = pathlib.Path(output if output is not None else pathlib.Path("output") / case.name)
    log = _Progress(comm, quiet, case.name)
    times: dict[str, float] = {}
    t = time.perf_counter()
    log(f"{case.title}: meshing ({case.geometry['builder']}"
        + (f", h = {case.h:g}" if case.h else "") + f", {comm.size} rank(s))")
    geo = build_geometry(case, comm)
    times["mesh"] = time.perf_counter() - t
    t = time.perf_counter()
    plate = build_plate(case, geo)
    ndofs = plate.W.dofmap.index_map.size_global
    times["setup"] = time.perf_counter() - t
    log(f"plate: {ndofs} dofs, {len(plate.defects)} defect(s), pins {list(case.pins)}")
    t = time.perf_counter()
    continuation = None
    s = case.solver
    if case.continuation is not None:
        state, info, continuation = _run_continuation(case, plate, out_dir, log)
    else:
        state, info = find_stable_state(
            plate, initial=s["initial"], amplitude=s["amplitude"], bump_site=s["bump_site"],
            bump_width=s["bump_width"], rounds=s["search_rounds"], ramp_steps=s["ramp_steps"],
            snes_options=s["snes"] or None, log=log)
    times["solve"] = time.perf_counter() - t
    numbers = state_summary(state, case.output["probe_radius"])
    log(f"state: max|w| = {numbers['max_abs_w']:.5g}, Pi = {numbers['pi']:.6g}, unstable "
        f"directions {numbers['stability']}"
        + "".join(f", slope jump [{c}] = {v:.4g}" for c, v in numbers["slope_jumps"].items()))
    t = time.perf_counter()
    files = []
    do_fields = case.output["fields"] if fields is None else fields
    do_pictures = case.output["pictures"] if pictures is None else pictures
    if do_fields:
        files += [p.name for p in write_fields(state, out_dir / case.name, case.output["format"])]
    if do_pictures:
        from fvk_dolfinx import plotting

        title = case.title + (f" ({case.figure})" if case.figure else "")
        files.append(plotting.plot_figure(state, out_dir / f"{case.name}.png", title=title).name)
        files.append(plotting.plot_deflection(state, out_dir / f"{case.name}_w.png",
                                              title=title).name)
    times["output"] = time.perf_counter() - t
    summary = {
        "name": case.name, "title": case.title, "figure": case.figure, "claim": case.claim,
        "source": case.source, "ranks": comm.size, "h": case.h, "degree": plate.degree,
        "dofs": ndofs, "material": case.material, "defects": case.defects,
        "pins": list(case.pins), **numbers,
        "search": info, "continuation": continuation,
        "wall_time": {**times, "total": sum(times.values())},
        "files": files + [f"{case.name}.json"],
    }
    write_json(comm, summary, out_dir / f"{case.name}.json")
    log(f"done in {summary['wall_time']['total']:.1f} s; files in {out_dir}")
    return summary


def _run_continuation(case: Case, plate, out_dir: pathlib.Path, log):
    """Continuation in the strength from ``start`` to ``target``; branch switch at the first
    bifurcation. Returns (final state, search info, path info)."""
    try:
        from fvk_dolfinx.continuation import Continuation, Settings
    except ImportError as e:  # the engine is missing in this installation
        raise NotImplementedError("[continuation] is not available yet: "
                                  f"fvk_dolfinx.continuation cannot be imported ({e})") from None
    from fvk_dolfinx.state import FvKState

    c = case.continuation
    settings = Settings(ds=c["ds"], ds_max=c["ds_max"])
    direction = 1 if c["target"] > c["start"] else -1
    plate.u.x.array[:] = 0.0
    engine = Continuation(plate, out_dir, name=f"{case.name}_path", settings=settings,
                          verbosity=0 if log.quiet else 1)
    u0 = plate.create_state()
    u0.set(0.0)
    log(f"continuation in the strength from {c['start']:g} to {c['target']:g}")
    result = engine.run(u0=u0, lam0=c["start"], direction=direction, lam_target=c["target"],
                        max_steps=c["max_steps"])
    info = {"path": result.csv_path.name, "diagram": result.png_path.name, "status": result.status,
            "points": len(result.points), "bifurcations": [p.lam for p in result.bifurcations],
            "folds": [p.lam for p in result.folds], "branch": None}
    final_u, final_lam = result.u, result.lam
    if c["switch_branch"] and result.bifurcations:
        first = result.bifurcations[0]
        log(f"switching branch at the bifurcation lam = {first.lam:.6g}")
        start = engine.switch_branch(first, sign=1)
        branch = Continuation(plate, out_dir, name=f"{case.name}_branch", settings=settings,
                              verbosity=0 if log.quiet else 1)
        res2 = branch.run(start=start, lam_target=c["target"], max_steps=c["max_steps"])
        info["branch"] = {"path": res2.csv_path.name, "status": res2.status,
                          "points": len(res2.points)}
        final_u, final_lam = res2.u, res2.lam
        branch.destroy()
    engine.destroy()
    final_u.copy(plate.u.x.petsc_vec)
    plate.u.x.scatter_forward()
    plate.lam = final_lam
    state = FvKState(plate, plate.u.copy(), final_lam, 0, float("nan"))
    search = {"flat_stability": None, "rounds": 0, "newton_solves": 0,
              "newton_iterations": 0, "failed_solves": 0, "eigenvalues": []}
    return state, search, info
