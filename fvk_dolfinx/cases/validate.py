"""Validation of a case file: every table checked at once, before any meshing.

:func:`load_case` reads a TOML file, :func:`parse_case` a dict; each returns a :class:`Case`
or raises :class:`~fvk_dolfinx.cases.schema.CaseError` listing every problem, with its key, its
line and what is allowed. Names (sites, curves, regions, edges) are checked against those the
geometry will have, sites and pins against the domain's shape
(:mod:`fvk_dolfinx.cases.geometry_table`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import re
import tomllib
from collections.abc import Sequence
from typing import Any

import numpy as np

from fvk_dolfinx.analysis.adaptivity import INDICATORS
from fvk_dolfinx.cases.dynamics_table import check_dynamics
from fvk_dolfinx.cases.ensembles_table import check_ensembles
from fvk_dolfinx.cases.geometry_table import (
    check_cells,
    check_geometry,
    domain_text,
    estimate_cells,
)
from fvk_dolfinx.cases.schema import (
    CASE_KEYS,
    CONTINUATION_KEYS,
    DEFECT_KEYS,
    EDGE_KINDS,
    INITIAL,
    MATERIAL_KEYS,
    OUTPUT_KEYS,
    REFINEMENT_KEYS,
    SOLVER_KEYS,
    SUPPORT_KEYS,
    TABLES,
    CaseError,
    Checker,
    Lines,
    type_name,
    typed_tables,
)
from fvk_dolfinx.cases.substrate import check_foundation, check_membrane_load
from fvk_dolfinx.geometry.domain import boundary_tol, inside

__all__ = ["Case", "check_name", "load_case", "on_boundary_message", "parse_case"]


@dataclasses.dataclass
class Case:
    """A validated case (the schema: :mod:`fvk_dolfinx.cases.schema`).

    Attributes:
        name, title, description, figure, claim: the ``[case]`` table.
        geometry: builder name and its arguments (numbers and names checked).
        material: ``{"E", "D", "nu"}``.
        defects: one dict per defect, ``type`` plus its keys (numbers evaluated).
        ensembles: one dict per ``[[ensembles]]`` table (cases.ensembles_table).
        dynamics: the ``[dynamics]`` settings (cases.dynamics_table), or None.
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
    ensembles: list[dict] = dataclasses.field(default_factory=list)  # [[ensembles]] tables
    dynamics: dict | None = None  # [dynamics] settings, or None
    foundation: dict | None = None  # [foundation] (fvk_dolfinx.cases.substrate), or None
    membrane_load: dict | None = None  # [membrane_load]: {"sxx", "syy", "sxy"}, or None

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
        ck = Checker(Lines(None))
        check_cells(ck, self.geometry, self.names, ("geometry",))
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
    ck = Checker(Lines(text))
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

    geometry, names = check_geometry(ck, data.get("geometry", {}), pathlib.Path(base))
    material = _check_material(ck, data.get("material", {}))
    defects = _check_defects(ck, data.get("defects", []), names)
    ensembles = check_ensembles(ck, data.get("ensembles", []), names, defects)
    foundation = check_foundation(ck, data.get("foundation"), names, check_name)
    membrane_load = check_membrane_load(ck, data.get("membrane_load"))
    pins, edges = _check_supports(ck, data.get("supports", {}), names,
                                  held=foundation is not None)
    solver = _check_solver(ck, data.get("solver", {}), names)
    output = _check_output(ck, data.get("output", {}))
    continuation = _check_continuation(ck, data.get("continuation"), solver)
    refinement = _check_refinement(ck, data.get("refinement"))
    dynamics = check_dynamics(ck, data.get("dynamics"), continuation is not None)
    if ck.problems:
        raise CaseError(ck.problems, source)
    return Case(name=name, title=strings["title"] or name, description=strings["description"],
                figure=strings["figure"], claim=strings["claim"], geometry=geometry,
                material=material, defects=defects, pins=pins, edges=edges, solver=solver,
                output=output, continuation=continuation, source=source, names=names,
                refinement=refinement, foundation=foundation, membrane_load=membrane_load,
                ensembles=ensembles, dynamics=dynamics)


def _check_material(ck: Checker, data: Any) -> dict:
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


def check_name(ck: Checker, value: Any, path: tuple, kind: str, names: dict | None) -> Any:
    """A site/curve/region name (or a site's [x, y]) checked against the geometry's names."""
    if kind == "site" and isinstance(value, list):
        xy = ck.point(value, path)
        domain = None if names is None else names.get("domain")
        if xy is not None and not inside(domain, xy):
            what = "pin" if "pins" in path else "site"
            ck.fail(path, f"{what} {list(xy)} lies outside the domain" + domain_text(domain))
        return xy
    if not isinstance(value, str):
        what = "a point name or [x, y]" if kind == "site" else f"a {kind.replace('_', ' ')} name"
        ck.fail(path, f"must be {what}, got {type_name(value)} {value!r}")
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


def _check_defects(ck: Checker, data: Any, names: dict | None) -> list[dict]:
    out = []
    for i, path, d, kind, spec in typed_tables(ck, data, "defects", DEFECT_KEYS):
        item: dict[str, Any] = {"type": kind}
        for key, (k, required) in spec.items():
            p = path + (key,)
            if key not in d:
                if required:
                    needed = ", ".join(x for x, (_, r) in spec.items() if r)
                    ck.fail(p, f"missing; a {kind} needs {needed}")
                continue
            if k in ("site", "curve", "closed_curve", "region"):
                item[key] = check_name(ck, d[key], p, k, names)
            elif k == "vector":
                item[key] = ck.point(d[key], p)
            elif k == "positive":
                item[key] = ck.number(d, path, key, low=0.0, low_open=True)
            elif k == "name":
                item[key] = ck.string(d, path, key)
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
            domain = names.get("domain")
            d = None if xy is None or domain is None else domain.signed_distance(xy)
            if d is not None and abs(d) <= boundary_tol(domain):
                ck.fail(path + ("site",), on_boundary_message(kind, i, site, xy, d))
        if kind == "dislocation_line" and item.get("burgers") and item.get("tangent"):
            b, t = np.array(item["burgers"]), np.array(item["tangent"])
            if np.linalg.norm(t) == 0:
                ck.fail(path + ("tangent",), "[0, 0] is not allowed; the tangent must be nonzero")
            elif abs(b @ t) > 1e-12 * max(1.0, float(np.linalg.norm(b))) * np.linalg.norm(t):
                ck.fail(path + ("burgers",), f"{list(b)} is not perpendicular to the tangent "
                        f"{list(t)}; an in-plane edge dislocation line needs burgers ⊥ tangent")
        out.append(item)
    return out


def on_boundary_message(kind: str, i: int, site: Any, xy: Sequence[float], d: float) -> str:
    """Why a point source at distance ``d`` from the boundary is refused."""
    where = f"{site!r} = {list(xy)}" if isinstance(site, str) else f"{list(xy)}"
    return (f"the {kind} defects[{i}] sits at {where}, on the boundary (distance {abs(d):.1e}): "
            "the Airy function is pinned to 0 with zero slope on the boundary, so a source "
            "there would be overwritten and the plate come out flat; move the site inside "
            "the plate (pins on the boundary are fine)")


def _check_supports(ck: Checker, data: Any, names: dict | None,
                    held: bool = False) -> tuple[list, dict]:
    """[supports]; ``held``: a foundation holds w's rigid modes (no pins needed)."""
    path = ("supports",)
    data = ck.table(data, path, SUPPORT_KEYS)
    pins_raw = data.get("pins", [])
    pins = []
    if not isinstance(pins_raw, list):
        ck.fail(path + ("pins",), f"must be a list of point names or [x, y], got "
                f"{type_name(pins_raw)}")
    else:
        for i, p in enumerate(pins_raw):
            v = check_name(ck, p, path + ("pins", i), "site", names)
            if v is not None:
                pins.append(v)
    edges_raw = data.get("edges", {})
    edges = {}
    if not isinstance(edges_raw, dict):
        ck.fail(path + ("edges",), f"must be a table EDGE = kind, got {type_name(edges_raw)}")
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
    if not held and isinstance(pins_raw, list) and names is not None and all(
            k == "free" for k in edges.values()) and len(pins) == len(pins_raw):
        xy = [names["points"][p] if isinstance(p, str) else p for p in pins]
        spans = len(xy) >= 3 and np.linalg.matrix_rank(
            np.array(xy[1:]) - np.array(xy[0]), tol=1e-10) == 2
        if not spans:
            ck.fail(path + ("pins",), f"{pins_raw!r} leaves rigid modes {{1, x, y}} of w on a "
                    "plate free on every edge: pin at least three non-collinear points (the "
                    "paper pins three or four corners) or clamp / simply support an edge")
    return pins, edges


def _check_solver(ck: Checker, data: Any, names: dict | None) -> dict:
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
        out["bump_site"] = check_name(ck, data["bump_site"], path + ("bump_site",), "site",
                                       names)
    elif out["initial"] == "bump":
        if names is not None and "centre" not in names["points"]:
            ck.fail(path + ("bump_site",), "missing; initial = \"bump\" needs a bump_site (the "
                    "geometry has no point 'centre')")
        out["bump_site"] = "centre"
    snes = data.get("snes", {})
    if not isinstance(snes, dict):
        ck.fail(path + ("snes",), f"must be a table of PETSc SNES options, got {type_name(snes)}")
    else:
        for key, value in snes.items():
            if not key.startswith("snes_"):
                ck.fail(path + ("snes", key), f"unknown option {key!r}; only snes_* options "
                        "(e.g. snes_max_it, snes_rtol) are allowed here")
            elif not isinstance(value, str | int | float | bool):
                ck.fail(path + ("snes", key), f"must be a string, number or boolean, got "
                        f"{type_name(value)}")
            else:
                out["snes"][key] = value
    return out


def _check_output(ck: Checker, data: Any) -> dict:
    path = ("output",)
    data = ck.table(data, path, OUTPUT_KEYS)
    return {
        "fields": ck.boolean(data, path, "fields", True),
        "pictures": ck.boolean(data, path, "pictures", True),
        "format": ck.string(data, path, "format", "vtx", choices=("vtx", "xdmf")),
        "probe_radius": ck.number(data, path, "probe_radius", 0.25, low=0.0, low_open=True),
    }


def _check_refinement(ck: Checker, data: Any) -> dict | None:
    if data is None:
        return None
    path = ("refinement",)
    data = ck.table(data, path, REFINEMENT_KEYS)
    return {"indicator": ck.string(data, path, "indicator", "residual",
                                      choices=INDICATORS),
            "steps": ck.number(data, path, "steps", 4, integer=True, low=1),
            "fraction": ck.number(data, path, "fraction", 0.5, low=0.0, low_open=True, high=1.0),
            "max_dofs": ck.number(data, path, "max_dofs", None, integer=True, low=1)}


def _check_continuation(ck: Checker, data: Any, solver: dict) -> dict | None:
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


