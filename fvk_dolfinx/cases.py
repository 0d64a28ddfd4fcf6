"""Case files: a plate problem in TOML, checked in full before any meshing, then run.

``python3 -m fvk_dolfinx run CASE.toml`` reads a case, builds the geometry, the plate and its
defects, looks for a stable equilibrium (see :func:`find_stable_state`), and writes into the
output folder (default ``output/NAME/``)::

    NAME.json        summary: max |w|, energies, stability count and "stable", "shallow",
                     slope jumps, Newton iterations, wall times, the files written, and the
                     numbers the paper's claims are checked on
    NAME_w.bp        w, Phi (VTX, for ParaView); NAME_stress.bp: sigma_11, sigma_22, sigma_12, K
    NAME.png         the paper-style figure (warped w + the three stress maps)
    NAME_w.png       the warped surface alone
    NAME_path.csv    with [continuation]: the path (and NAME_branch.csv), checkpoints, diagrams

The schema (every table but ``[geometry]``, ``[material]`` and ``[supports]`` is optional)::

    [case]            name, title, description, figure (the paper's label), claim
    [geometry]        builder = "paper_plate" | "rectangle" | "disc" | "polygon" | "msh"
                      paper_plate: case, h, refine, order, max_cells
                      rectangle:   corner, size, h, points, curves, regions, refine, order,
                                   max_cells
                      disc:        centre, radius, h, points, curves, regions, refine, order,
                                   max_cells
                      polygon:     vertices, h, points, curves, regions, refine, order,
                                   max_cells
                      msh:         path (relative to the case file)
                      points  = { NAME = [x, y] }
                      curves  = { NAME = { segment = [[x, y], [x, y]] }
                                       | { polyline = [[x, y], ...] } | { circle = [x, y, r] } }
                      regions = { NAME = { circle = [x, y, r] } | { polygon = [[x, y], ...] } }
                      refine  = { NAME = [h_local, radius] }
                      max_cells (2e6): the largest estimated cell count (estimate_cells)
    [material]        E, D, nu (default 0.3)
    [[defects]]       type = one of DEFECT_TYPES, with its keys (see DEFECT_KEYS)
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
                      adaptive mark-and-refine after the solve (fvk_dolfinx.adaptivity)

Numbers may be written as expressions of ``pi`` (``angle = "pi/3"``). Every problem found is
reported at once, each with the key, the TOML line and what is allowed (:class:`CaseError`).
Checked before meshing, besides types, ranges and names: named points, sites and pins inside
the domain (rectangle, disc, polygon); no defect site on the boundary or within round-off of
it (``BOUNDARY_TOL`` x the diameter: the Airy function is pinned there and a source would be
overwritten); the estimated cell count at most ``max_cells``. Pins given as ``[x, y]`` become
geometry points (mesh vertices). For a mesh file the same site and pin checks run once it is
read, before the plate is built (a pin off its vertices is refused with the nearest vertex).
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
from collections.abc import Sequence
from typing import Any

from mpi4py import MPI

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx.adaptivity import INDICATORS
from fvk_dolfinx.analysis.forces import defect_forces
from fvk_dolfinx.equilibria import (  # the stable-state search and the modes live there
    STRATEGIES,
    _deflection_dofs,
    buckling_mode,
    buckling_modes,
    find_stable_state,
    is_w_symmetric,
)

__all__ = [
    "BUILDERS",
    "DEFECT_KEYS",
    "DEFECT_TYPES",
    "Case",
    "CaseError",
    "SolveError",
    "buckling_mode",
    "buckling_modes",
    "build_defects",
    "build_geometry",
    "build_plate",
    "find_stable_state",
    "is_w_symmetric",
    "load_case",
    "parse_case",
    "estimate_cells",
    "run_case",
    "state_summary",
]

# --- the schema --------------------------------------------------------------------------------

BUILDERS = ("paper_plate", "rectangle", "disc", "polygon", "msh")
EDGE_KINDS = ("free", "clamped", "simply_supported")
INITIAL = STRATEGIES  # [solver] initial: the strategies of equilibria.find_stable_state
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
PAPER_CURVE_LENGTHS = {"line_y1": 2.0, "line_x1": 2.0, "loop": math.pi}
MAX_CELLS = 2_000_000  # default limit of the estimated cell count ([geometry] max_cells)
# gmsh's triangles of size h: about CELLS_PER_H2 / h^2 per unit area (an equilateral triangle
# of side h has area sqrt(3)/4 h^2); see estimate_cells for how close that is
CELLS_PER_H2 = 4.0 / math.sqrt(3.0)
BOUNDARY_TOL = 1e-8  # relative to the domain's diameter: closer to the boundary is "on" it
GRADING = 2.0  # as geometry._GRADING: refine's size grows by 1/GRADING per unit distance

TABLES = ("case", "geometry", "material", "defects", "supports", "solver", "output",
          "continuation", "refinement")
CASE_KEYS = ("name", "title", "description", "figure", "claim")
GEOMETRY_KEYS = {
    "paper_plate": ("builder", "case", "h", "refine", "order", "max_cells"),
    "rectangle": ("builder", "corner", "size", "h", "points", "curves", "regions", "refine",
                  "order", "max_cells"),
    "disc": ("builder", "centre", "radius", "h", "points", "curves", "regions", "refine",
             "order", "max_cells"),
    "polygon": ("builder", "vertices", "h", "points", "curves", "regions", "refine", "order",
                "max_cells"),
    "msh": ("builder", "path"),
}
MATERIAL_KEYS = ("E", "D", "nu")
SUPPORT_KEYS = ("pins", "edges")
SOLVER_KEYS = ("degree", "beta", "strength", "initial", "amplitude", "bump_site", "bump_width",
               "search_rounds", "ramp_steps", "snes")
OUTPUT_KEYS = ("fields", "pictures", "format", "probe_radius")
CONTINUATION_KEYS = ("start", "target", "ds", "ds_max", "max_steps", "switch_branch")
REFINEMENT_KEYS = ("indicator", "steps", "fraction", "max_dofs")

# defect type -> {key: (kind, required)}; kinds: site, curve, region, number, vector
DEFECT_KEYS: dict[str, dict[str, tuple[str, bool]]] = {
    "wedge_disclination": {"site": ("site", True), "angle": ("number", False),
                           "s": ("number", False), "core_radius": ("positive", False)},
    "edge_dislocation": {"site": ("site", True), "burgers": ("vector", True),
                         "core_radius": ("positive", False)},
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
    refinement: dict | None = None  # [refinement] settings, or None

    @property
    def h(self) -> float | None:
        """The mesh size (None for a mesh file)."""
        return self.geometry.get("h")

    @property
    def cells_estimate(self) -> float | None:
        """About how many cells the mesh will have (:func:`estimate_cells`; None: a mesh
        file)."""
        return estimate_cells(self.geometry, self.names)

    def with_h(self, h: float) -> Case:
        """A copy with mesh size ``h`` (refine sizes capped at h), its cell count checked
        against ``max_cells``. Raises :class:`CaseError` for a mesh file (its cells are given)."""
        if self.geometry["builder"] == "msh":
            raise CaseError([("geometry.h", None, "a mesh size does not apply to a mesh file "
                              "(builder = \"msh\"): its cells are given; drop --h, or mesh the "
                              "file again with gmsh")], self.source)
        if not (isinstance(h, int | float) and h > 0 and math.isfinite(h)):
            raise CaseError([("geometry.h", None, f"{h!r} is not allowed; it must be > 0")],
                            self.source)
        geometry = dict(self.geometry, h=float(h))
        if "refine" in geometry:
            geometry["refine"] = {k: (min(hl, h), r) for k, (hl, r) in geometry["refine"].items()}
        return dataclasses.replace(self, geometry=geometry)._checked_size()

    def with_max_cells(self, max_cells: int) -> Case:
        """A copy with another limit of the estimated cell count (ignored for a mesh file)."""
        if self.geometry["builder"] == "msh":
            return self
        if isinstance(max_cells, bool) or not isinstance(max_cells, int) or max_cells < 1:
            raise CaseError([("geometry.max_cells", None, f"{max_cells!r} is not allowed; it "
                              "must be an integer >= 1")], self.source)
        geometry = dict(self.geometry, max_cells=max_cells)
        return dataclasses.replace(self, geometry=geometry)._checked_size()

    def _checked_size(self) -> Case:
        ck = _Checker(_Lines(None))
        _check_cells(ck, self.geometry, self.names, ("geometry",))
        if ck.problems:
            raise CaseError(ck.problems, self.source)
        return self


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
    refinement = _check_refinement(ck, data.get("refinement"))
    if ck.problems:
        raise CaseError(ck.problems, source)
    return Case(name=name, title=strings["title"] or name, description=strings["description"],
                figure=strings["figure"], claim=strings["claim"], geometry=geometry,
                material=material, defects=defects, pins=pins, edges=edges, solver=solver,
                output=output, continuation=continuation, source=source, names=names,
                refinement=refinement)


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
    out["max_cells"] = ck.number(data, path, "max_cells", MAX_CELLS, integer=True, low=1,
                                 rule="the largest estimated number of cells meshed")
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
            if n >= 3:
                names["polygon"] = tuple(verts[:n])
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
            ck.fail(path + ("points", pname), f"point {list(xy)} lies outside the domain"
                    + _domain_text(names))
    if not ck.problems:
        _check_cells(ck, out, names, path)
    return out, names


def _area(names: dict) -> float | None:
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        return (x1 - x0) * (y1 - y0)
    if names.get("disc"):
        return math.pi * names["disc"][1] ** 2
    if names.get("polygon"):
        v = np.array(names["polygon"])
        return 0.5 * abs(float(np.dot(v[:, 0], np.roll(v[:, 1], -1))
                               - np.dot(v[:, 1], np.roll(v[:, 0], -1))))
    return None


def _lengths(geometry: dict, names: dict) -> dict[str, float]:
    """Lengths of the named curves and edges (for the cell estimate of their refinement)."""
    out: dict[str, float] = {}
    if geometry.get("builder") == "paper_plate":
        out.update({k: PAPER_CURVE_LENGTHS[k] for k in names["curves"]})
    for k, (kind, v) in geometry.get("curves", {}).items():
        if kind == "circle":
            out[k] = 2.0 * math.pi * v[2]
        else:
            out[k] = sum(math.dist(a, b) for a, b in zip(v, v[1:]))
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        out.update(bottom=x1 - x0, top=x1 - x0, left=y1 - y0, right=y1 - y0)
    elif names.get("disc"):
        out["boundary"] = 2.0 * math.pi * names["disc"][1]
    elif names.get("polygon"):
        v = names["polygon"]
        out.update({f"edge{i}": math.dist(a, b) for i, (a, b) in enumerate(zip(v, v[1:] + v[:1]))})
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
    if names is None or geometry.get("h") is None:
        return None
    area = _area(names)
    if area is None:
        return None
    h = geometry["h"]
    total = CELLS_PER_H2 * area / h**2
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


def _check_cells(ck: _Checker, geometry: dict, names: dict, path: tuple,
                 max_cells: int | None = None) -> None:
    n = estimate_cells(geometry, names)
    limit = max_cells if max_cells is not None else geometry.get("max_cells", MAX_CELLS)
    if n is not None and n > limit:
        refine = geometry.get("refine")
        ck.fail(path + ("h",), f"h = {geometry['h']:g}" + (f" with refine = {refine}" if refine
                else "") + f" would mesh about {n:.3g} cells, more than max_cells = {limit:g}; "
                "use a larger h (or a coarser refine), or raise the limit ([geometry] "
                "max_cells, or --max-cells on the command line) if you mean it")


def _signed_distance(names: dict, xy: Sequence[float]) -> float | None:
    """Distance from ``xy`` to the domain's boundary: > 0 inside, < 0 outside (None: the
    shape is not known before meshing, a mesh file)."""
    x, y = float(xy[0]), float(xy[1])
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        dx, dy = min(x - x0, x1 - x), min(y - y0, y1 - y)
        return min(dx, dy) if dx >= 0 and dy >= 0 else -math.hypot(min(dx, 0.0), min(dy, 0.0))
    if names.get("disc"):
        (cx, cy), r = names["disc"]
        return r - math.hypot(x - cx, y - cy)
    if names.get("polygon"):
        verts = names["polygon"]
        sides = list(zip(verts, verts[1:] + verts[:1]))
        d = min(_segment_distance((x, y), a, b) for a, b in sides)
        # even-odd rule: a ray to +x crosses the boundary an odd number of times from inside
        inside = False
        for (ax, ay), (bx, by) in sides:
            if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
                inside = not inside
        return d if inside else -d
    return None


def _segment_distance(p, a, b) -> float:
    p, a, b = (np.asarray(v, dtype=float)[:2] for v in (p, a, b))
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _diameter(names: dict) -> float | None:
    """The domain's diameter (None if unknown before meshing)."""
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        return math.hypot(x1 - x0, y1 - y0)
    if names.get("disc"):
        return 2.0 * names["disc"][1]
    if names.get("polygon"):
        v = np.array(names["polygon"])
        return float(np.max(np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)))
    return None


def _boundary_tol(names: dict) -> float:
    """Distances to the boundary below this are round-off (gmsh merges points closer than
    about 1e-8 of the model size): such a point is on the boundary."""
    return BOUNDARY_TOL * (_diameter(names) or 1.0)


def _domain_text(names: dict) -> str:
    if names.get("bbox"):
        (x0, y0), (x1, y1) = names["bbox"]
        return f" [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]"
    if names.get("disc"):
        (cx, cy), r = names["disc"]
        return f" (the disc of radius {r:g} about ({cx:g}, {cy:g}))"
    if names.get("polygon"):
        return f" (the polygon {[list(v) for v in names['polygon']]})"
    return ""


def _inside(names: dict, xy: Sequence[float]) -> bool:
    """Inside the domain or on its boundary (True when the shape is not known yet)."""
    d = _signed_distance(names, xy)
    return d is None or d >= -_boundary_tol(names)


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
            what = "pin" if "pins" in path else "site"
            ck.fail(path, f"{what} {list(xy)} lies outside the domain" + _domain_text(names))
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
        site = item.get("site")
        if site is not None and names is not None:
            xy = names["points"].get(site) if isinstance(site, str) else site
            d = None if xy is None else _signed_distance(names, xy)
            if d is not None and abs(d) <= _boundary_tol(names):
                ck.fail(path + ("site",), _on_boundary(kind, i, site, xy, d))
        if kind == "dislocation_line" and item.get("burgers") and item.get("tangent"):
            b, t = np.array(item["burgers"]), np.array(item["tangent"])
            if np.linalg.norm(t) == 0:
                ck.fail(path + ("tangent",), "[0, 0] is not allowed; the tangent must be nonzero")
            elif abs(b @ t) > 1e-12 * max(1.0, float(np.linalg.norm(b))) * np.linalg.norm(t):
                ck.fail(path + ("burgers",), f"{list(b)} is not perpendicular to the tangent "
                        f"{list(t)}; an in-plane edge dislocation line needs burgers ⊥ tangent")
        out.append(item)
    return out


def _on_boundary(kind: str, i: int, site: Any, xy: Sequence[float], d: float) -> str:
    where = f"{site!r} = {list(xy)}" if isinstance(site, str) else f"{list(xy)}"
    return (f"the {kind} defects[{i}] sits at {where}, on the boundary (distance {abs(d):.1e}): "
            "the Airy function is pinned to 0 with zero slope on the boundary, so a source "
            "there would be overwritten and the plate come out flat; move the site inside "
            "the plate (pins on the boundary are fine)")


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
        "initial": ck.string(data, path, "initial", "deflation", choices=INITIAL),
        "amplitude": ck.number(data, path, "amplitude", None, low=0.0, low_open=True),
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


def _check_refinement(ck: _Checker, data: Any) -> dict | None:
    if data is None:
        return None
    path = ("refinement",)
    data = ck.table(data, path, REFINEMENT_KEYS)
    return {"indicator": ck.string(data, path, "indicator", "residual",
                                      choices=INDICATORS),
            "steps": ck.number(data, path, "steps", 4, integer=True, low=1),
            "fraction": ck.number(data, path, "fraction", 0.5, low=0.0, low_open=True, high=1.0),
            "max_dofs": ck.number(data, path, "max_dofs", None, integer=True, low=1)}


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
    # cored defects at named sites: the mesh resolves their cores by default (issue 16)
    refine = _core_refinement(build_defects(case), spec.get("refine"))
    common = {"h": spec["h"], "refine": refine, "order": spec["order"]}
    if builder == "paper_plate":
        inputs = g._paper_inputs(spec["case"])
        inputs["points"] = {**inputs["points"], **_pin_points(case, inputs["points"])}
        return g.rectangle(comm, **common, **inputs)
    curves = {k: _curve_spec(g, *v) for k, v in spec["curves"].items()}
    regions = {k: _region_spec(g, *v) for k, v in spec["regions"].items()}
    points = {**spec["points"], **_pin_points(case, spec["points"])}
    common.update(points=points, curves=curves, regions=regions)
    if builder == "rectangle":
        return g.rectangle(comm, corner=spec["corner"], size=spec["size"], **common)
    if builder == "disc":
        return g.disc(comm, centre=spec["centre"], radius=spec["radius"], **common)
    return g.polygon(comm, spec["vertices"], **common)


def _pin_points(case: Case, points: dict) -> dict:
    """Pins given as [x, y] as extra geometry points ``pin<i>``, so that they are mesh vertices
    (unless a named point is there already)."""
    out = {}
    known = [np.asarray(xy[:2], dtype=float) for xy in points.values()]
    for i, p in enumerate(case.pins):
        if isinstance(p, str) or any(np.allclose(p[:2], q, rtol=0, atol=1e-12) for q in known):
            continue
        name = f"pin{i}"
        taken = {*points, *out, *(case.names or {}).get("curves", {}),
                 *(case.names or {}).get("regions", ()), *(case.names or {}).get("edges", ())}
        while name in taken:
            name = "_" + name
        out[name] = tuple(p[:2])
        known.append(np.asarray(p[:2], dtype=float))
    return out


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
        if isinstance(p, str):  # coordinates: checked against the vertices below
            _check_name(ck, p, ("supports", "pins", i), "site", names)
    for key in case.edges:
        if key not in names["edges"]:
            ck.fail(("supports", "edges", key), f"unknown edge {key!r}; the mesh's edges are: "
                    f"{', '.join(names['edges']) or '(none)'}")
    if not ck.problems:
        _check_on_mesh(ck, case, geo, names)
    if ck.problems:
        raise CaseError(ck.problems, case.source)


def _check_on_mesh(ck: _Checker, case: Case, geo, names: dict) -> None:
    """Mesh file (collective): defect sites on the boundary, coordinate pins off the vertices."""
    from fvk_dolfinx import geometry as g

    x = geo.mesh.geometry.x
    lo = np.min(geo.comm.allgather(np.min(x[:, :2], axis=0, initial=np.inf)), axis=0)
    hi = np.max(geo.comm.allgather(np.max(x[:, :2], axis=0, initial=-np.inf)), axis=0)
    tol = BOUNDARY_TOL * float(np.linalg.norm(hi - lo))
    for i, d in enumerate(case.defects):
        site = d.get("site")
        if site is None:
            continue
        xy = names["points"][site][:2] if isinstance(site, str) else site
        dist = _mesh_boundary_distance(geo, xy)
        if dist <= tol:
            ck.fail(("defects", i, "site"), _on_boundary(d["type"], i, site, xy, dist))
    coords = g._owned_vertex_coordinates(geo.mesh)[:, :2]
    for i, p in enumerate(case.pins):
        if isinstance(p, str):
            continue
        dist = np.linalg.norm(coords - np.asarray(p[:2]), axis=1) if len(coords) else []
        k = int(np.argmin(dist)) if len(coords) else -1
        best = geo.comm.allgather((float(dist[k]), coords[k].tolist()) if k >= 0
                                  else (math.inf, None))
        gap, nearest = min(best, key=lambda b: b[0])
        if gap > tol:
            ck.fail(("supports", "pins", i), f"pin {list(p)} is not a vertex of the mesh "
                    f"{case.geometry['path']!r}; the nearest vertex is {nearest} (at distance "
                    f"{gap:.3g}): pin that point, or a named point of the mesh")


def _mesh_boundary_distance(geo, xy: Sequence[float]) -> float:
    """Distance from ``xy`` to the mesh's boundary facets (collective)."""
    import dolfinx

    from fvk_dolfinx import compat

    msh = geo.mesh
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, fdim + 1)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    nodes = compat.entities_to_geometry(msh, fdim, facets)  # none on a rank without boundary
    best = math.inf
    x = msh.geometry.x
    for ends in nodes:
        best = min(best, _segment_distance(xy, x[ends[0]], x[ends[1]]))  # the end vertices
    return msh.comm.allreduce(best, op=MPI.MIN)


def _core_refinement(defects, refine):
    from fvk_dolfinx.defects import core_refinement

    return core_refinement(defects, refine) or None


def build_defects(case: Case) -> list:
    """The defect objects of :mod:`fvk_dolfinx.defects`."""
    from fvk_dolfinx import defects as df

    out = []
    for d in case.defects:
        t = d["type"]
        site = d.get("site")
        site = tuple(site) if isinstance(site, tuple | list) else site
        if t == "wedge_disclination":
            out.append(df.WedgeDisclination(site, d["angle"], d.get("core_radius")))
        elif t == "edge_dislocation":
            out.append(df.EdgeDislocation(site, d["burgers"], d.get("core_radius")))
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


# --- numbers out ---------------------------------------------------------------------------------


def _integrate(plate, expr, measure) -> float:
    return plate.comm.allreduce(fem.assemble_scalar(fem.form(expr * measure)), op=MPI.SUM)


def state_summary(state, probe_radius: float = 0.25) -> dict:
    """Numbers of a state: everything of ``state.summary()`` plus what the paper's claims are
    checked on (collective).

    Keys: ``max_abs_w`` (at the nodes), ``peak_abs_w`` (the peak of the finite-element w,
    between the nodes: ``FvKState.peak_deflection``), ``w_extreme`` (the signed nodal value of
    largest magnitude), energies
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
        "peak_abs_w": state.peak_deflection()[0],
        "w_extreme": plate.signed_extreme(_owned_w(state)),
        "bending": base["bending"], "stretching": base["stretching"], "pi": base["pi"],
        "energy_depends_on_mesh": base["energy_depends_on_mesh"],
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


SHALLOW_LIMIT = 0.3  # max|w| above this fraction of the plate's diameter: not a shallow shell


class SolveError(RuntimeError):
    """No state to report: Newton or the continuation's corrector failed.

    Attributes: ``reason`` (the solver's message), ``advice`` (what to try next)."""

    def __init__(self, reason: str, advice: str):
        self.reason, self.advice = reason, advice
        super().__init__(f"{reason}\n{advice}")


def _newton_advice(case: Case) -> str:
    if case.continuation is not None:
        return ("try: a smaller [continuation] ds or ds_max (now "
                f"{case.continuation['ds']:g}, {case.continuation['ds_max']:g}), another mesh "
                "size (--h), or more corrector iterations ([solver] snes = { snes_max_it = 100 })")
    return ("try: [solver] initial = \"ramp\" (the strength raised in steps; now "
            f"{case.solver['initial']!r}), a smaller [solver] strength (now "
            f"{case.solver['strength']:g}), another mesh size (--h), or more Newton iterations "
            "([solver] snes = { snes_max_it = 100 })")


def _unstable_advice(case: Case, k: int) -> str:
    head = (f"no stable state found: the state written has {k} unstable direction(s) "
            f"(\"stable\": false in {case.name}.json); ")
    if case.continuation is not None:
        return head + ("try: switch_branch = true in [continuation], a smaller ds, or a run "
                       "without [continuation] (the stable-state search)")
    s = case.solver
    return head + (f"try: a finer or coarser mesh (--h; now {case.h:g}), "
                   if case.h else "try: ") + (
        f"[solver] initial = \"shapes\" or \"ramp\" (now {s['initial']!r}), another "
        "[solver] amplitude (now " + (f"{s['amplitude']:g}" if s["amplitude"] is not None
                                      else "automatic") + "; about the expected max|w|), or more "
        f"search_rounds (now {s['search_rounds']})")


def _mesh_diameter(mesh) -> float:
    """The largest distance between two mesh points: the largest width over 360 directions
    (within 4e-5 relative; collective)."""
    angles = np.linspace(0.0, np.pi, 360, endpoint=False)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    x = mesh.geometry.x[:, :2]
    lo, hi = np.full(len(dirs), np.inf), np.full(len(dirs), -np.inf)
    for i in range(0, len(x), 100_000):
        proj = x[i:i + 100_000] @ dirs.T
        lo, hi = np.minimum(lo, proj.min(axis=0)), np.maximum(hi, proj.max(axis=0))
    # gathered, not allreduce(op=MIN): mpi4py's object MIN compares whole arrays (an error on
    # one rank, a hang on the others)
    lo = np.min(mesh.comm.allgather(lo), axis=0)
    hi = np.max(mesh.comm.allgather(hi), axis=0)
    return float(np.max(hi - lo))


def _is_solver_failure(e: Exception) -> bool:
    from fvk_dolfinx.continuation import ContinuationError
    from fvk_dolfinx.newton import NewtonError

    # the search raises RuntimeError("Newton does not converge ...") when no start converges
    return isinstance(e, NewtonError | ContinuationError) or (
        type(e) is RuntimeError and "Newton" in str(e))


def run_case(case: Case | str | os.PathLike, comm: MPI.Comm = MPI.COMM_WORLD, *,
             output: str | os.PathLike | None = None, quiet: bool = False,
             h: float | None = None, pictures: bool | None = None,
             fields: bool | None = None, overwrite: bool = False,
             max_cells: int | None = None, resume: bool = False) -> dict:
    """Run a case: mesh, plate, stable state (or continuation), files (collective).

    Before any meshing the output folder is made and test-written
    (:func:`fvk_dolfinx.io.check_output_folder`) and the cell count estimated.

    Args:
        case: A :class:`Case` or the path of a case file.
        comm: Communicator.
        output: Output folder (default ``output/NAME``); it must be empty unless
            ``overwrite`` (then the earlier run's files are removed first) or ``resume``.
        quiet: No progress lines.
        h: Override of the mesh size (not for a mesh file).
        pictures, fields: Overrides of ``[output]``.
        overwrite: Replace an earlier run in ``output``.
        max_cells: Override of ``[geometry] max_cells``.
        resume: Continue the ``[continuation]`` path from its checkpoint in ``output``.

    Returns:
        The summary (also written to ``OUTPUT/NAME.json``); ``stable`` (no unstable
        direction), ``shallow`` (max|w| <= ``SHALLOW_LIMIT`` x the plate's diameter).

    Raises:
        CaseError: bad case (or override); OutputFolderError: an output folder that cannot
        take the files (before meshing); SolveError: Newton failed, with what to try.
    """
    from fvk_dolfinx.io import (
        OutputFolderError,
        check_output_folder,
        clear_earlier_run,
        write_fields,
        write_json,
    )

    if not isinstance(case, Case):
        case = load_case(case)
    if h is not None:
        case = case.with_h(h)
    if max_cells is not None:
        case = case.with_max_cells(max_cells)
    if resume and case.continuation is None:
        raise CaseError([("continuation", None, "resume needs a [continuation] table: only a "
                          "continuation path has a checkpoint to go on from")], case.source)
    out_dir = pathlib.Path(output if output is not None else pathlib.Path("output") / case.name)
    check_output_folder(comm, out_dir, case.name, overwrite=overwrite or resume)
    log = _Progress(comm, quiet, case.name)
    if resume:
        checkpoint = out_dir / f"{case.name}_path_checkpoint.json"
        if not comm.bcast(checkpoint.is_file() if comm.rank == 0 else None, root=0):
            raise OutputFolderError(f"nothing to resume: {str(checkpoint)!r} does not exist; "
                                    f"start the path with 'run {case.source}' first")
    elif overwrite:
        removed = clear_earlier_run(comm, out_dir, case.name)
        if removed:
            log(f"overwrite: removed {len(removed)} file(s) of the earlier run in {out_dir}")
    times: dict[str, float] = {}
    t = time.perf_counter()
    n_cells = case.cells_estimate
    log(f"{case.title}: meshing " + (f"~{n_cells:.0f} cells " if n_cells else "")
        + f"({case.geometry['builder']}" + (f", h = {case.h:g}" if case.h else "")
        + f", {comm.size} rank(s))")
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
    try:
        if case.continuation is not None:
            state, info, continuation = _run_continuation(case, plate, out_dir, log, resume)
        else:
            state, info = find_stable_state(
                plate, initial=s["initial"], amplitude=s["amplitude"], bump_site=s["bump_site"],
                bump_width=s["bump_width"], rounds=s["search_rounds"], ramp_steps=s["ramp_steps"],
                snes_options=s["snes"] or None, log=log)
            if case.refinement is not None:  # [refinement]: graded meshes (issue 15)
                from fvk_dolfinx.adaptivity import refine_case

                geo, plate, state, info["refinement"] = refine_case(case, geo, plate, state, log)
    except Exception as e:
        if not _is_solver_failure(e):
            raise
        raise SolveError(f"{case.name}: {e}", _newton_advice(case)) from e
    times["solve"] = time.perf_counter() - t
    numbers = state_summary(state, case.output["probe_radius"])
    try:  # configurational forces -dPi/dx_o on the point defects (issue 11)
        numbers["defect_forces"] = defect_forces(state)
    except (ValueError, NotImplementedError) as e:  # raised on every rank alike
        numbers["defect_forces"] = f"not computed: {e}"
    diameter = _mesh_diameter(plate.mesh)
    stable = numbers["stability"] == 0
    shallow = numbers["max_abs_w"] <= SHALLOW_LIMIT * diameter
    log(f"state: max|w| = {numbers['max_abs_w']:.5g}, Pi = {numbers['pi']:.6g}, unstable "
        f"directions {numbers['stability']}"
        + "".join(f", slope jump [{c}] = {v:.4g}" for c, v in numbers["slope_jumps"].items()))
    advice = None if stable else _unstable_advice(case, numbers["stability"])
    if advice:
        log("warning: " + advice)
    if not shallow:
        log(f"warning: max|w| = {numbers['max_abs_w']:.4g} is more than {SHALLOW_LIMIT:g} x the "
            f"plate's diameter {diameter:.4g}: far outside the shallow-shell (small-slope) "
            "regime of the FvK equations (\"shallow\": false in the JSON)")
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
    if case.continuation is not None:
        files += comm.bcast(_path_files(out_dir, case.name) if comm.rank == 0 else None, root=0)
    times["output"] = time.perf_counter() - t
    summary = {
        "name": case.name, "title": case.title, "figure": case.figure, "claim": case.claim,
        "source": case.source, "ranks": comm.size, "h": case.h, "degree": plate.degree,
        "dofs": ndofs, "material": case.material, "defects": case.defects,
        "pins": list(case.pins), "stable": stable, "shallow": shallow, "diameter": diameter,
        **numbers, "advice": advice,
        "search": info, "continuation": continuation,
        "wall_time": {**times, "total": sum(times.values())},
        "files": files + [f"{case.name}.json"],
    }
    write_json(comm, summary, out_dir / f"{case.name}.json")
    log(f"done in {summary['wall_time']['total']:.1f} s; files in {out_dir}")
    return summary


def _path_files(out_dir: pathlib.Path, name: str) -> list[str]:
    """The continuation engine's files of a case (tables, diagrams, checkpoints, states)."""
    pats = (f"{name}_path.*", f"{name}_path_*", f"{name}_branch.*", f"{name}_branch_*")
    return sorted({p.name for pat in pats for p in out_dir.glob(pat)})


def _run_continuation(case: Case, plate, out_dir: pathlib.Path, log, resume: bool = False):
    """Continuation in the strength from ``start`` to ``target``; branch switch at the first
    bifurcation. Returns (final state, search info, path info).

    With ``resume``, the path (``NAME_path``) goes on from its checkpoint in ``out_dir``
    (:meth:`~fvk_dolfinx.continuation.Continuation.resume`; at once done if it had stopped on
    the target); the branch (``NAME_branch``) from its checkpoint if it had started, else it
    is started from the path's first bifurcation as in a fresh run."""
    from fvk_dolfinx.continuation import Continuation, Settings
    from fvk_dolfinx.state import FvKState

    c = case.continuation
    settings = Settings(ds=c["ds"], ds_max=c["ds_max"])
    direction = 1 if c["target"] > c["start"] else -1
    plate.u.x.array[:] = 0.0
    engine = Continuation(plate, out_dir, name=f"{case.name}_path", settings=settings,
                          verbosity=0 if log.quiet else 1)
    if resume:
        log(f"resuming the continuation from {engine.checkpoint_path.name}")
        result = engine.resume(lam_target=c["target"], max_steps=c["max_steps"])
    else:
        u0 = plate.create_state()
        u0.set(0.0)
        log(f"continuation in the strength from {c['start']:g} to {c['target']:g}")
        result = engine.run(u0=u0, lam0=c["start"], direction=direction,
                            lam_target=c["target"], max_steps=c["max_steps"])
    info = {"path": result.csv_path.name, "diagram": result.png_path.name, "status": result.status,
            "points": len(result.points), "bifurcations": [p.lam for p in result.bifurcations],
            "folds": [p.lam for p in result.folds], "branch": None}
    final_u, final_lam = result.u, result.lam
    if c["switch_branch"] and result.bifurcations:
        first = result.bifurcations[0]
        branch = Continuation(plate, out_dir, name=f"{case.name}_branch", settings=settings,
                              verbosity=0 if log.quiet else 1)
        started = resume and plate.comm.bcast(
            branch.checkpoint_path.is_file() if plate.comm.rank == 0 else None, root=0)
        if started:
            log(f"resuming the branch from {branch.checkpoint_path.name}")
            res2 = branch.resume(lam_target=c["target"], max_steps=c["max_steps"])
        else:
            log(f"switching branch at the bifurcation lam = {first.lam:.6g}")
            start = engine.switch_branch(first, sign=1)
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
