"""Sphinx configuration of the fvk_dolfinx documentation site.

Build (warnings are errors)::

    ./fvk-env python3 -m sphinx -W -b html docs docs/_build/html

Before Sphinx reads the sources, this file

* brings the demo cache ``docs/_demo_output/`` up to date (``docs/build.py``: reruns the demos
  whose stamp does not match their source, the package and the resolution),
* writes the generated pages into ``docs/_generated/`` (never edited by hand, git-ignored):
  each demo as a literate page (jupytext py:percent -> Markdown) with its pictures and
  measured numbers, the gallery, the case-file schema (from the schema in
  :mod:`fvk_dolfinx.cases`), the API reference (from ``fvk_dolfinx.__all__`` and the
  modules), and a table of contents of the other Markdown files under ``docs/``,
* copies the Debian MathJax 2 (libjs-mathjax) it needs into the site, so that the pages
  render formulas without any network access.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import pathlib
import re
import shutil
import sys

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
GENERATED = DOCS / "_generated"
sys.path.insert(0, str(ROOT))


def _load(name: str, path: pathlib.Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build = _load("fvk_docs_build", DOCS / "build.py")
gallery = _load("fvk_docs_gallery", ROOT / "demos" / "make_gallery.py")

import fvk_dolfinx  # noqa: E402
from fvk_dolfinx import cases  # noqa: E402

# --- Sphinx settings --------------------------------------------------------------------------

project = "fvk_dolfinx"
author = "the fvk_dolfinx authors"
copyright = "the fvk_dolfinx authors"
release = version = fvk_dolfinx.__version__

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build", "_demo_output", "README.md", "**/.*"]
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "substitution"]
myst_heading_anchors = 3
html_theme = "furo"
html_title = f"fvk_dolfinx {release}"
html_static_path = ["_generated/_static"]
# MathJax 2.7 from Debian's libjs-mathjax, copied into the site (see _copy_mathjax).
mathjax_path = "mathjax/MathJax.js?config=TeX-AMS_CHTML"
mathjax2_config = {"tex2jax": {"processEscapes": True}, "messageStyle": "none",
                   "menuSettings": {"zoom": "None"}}
myst_update_mathjax = False  # MyST's setting is MathJax 3's: a window.MathJax that stops 2.7

autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # "Attributes:" as fields: dataclass fields are documented once

# The docstrings are plain text with ASCII mathematics ("max |w|", "u_,k", "PREFIX + "cont_"")
# and Markdown habits (a list right after a sentence); reStructuredText would read "|w|" as a
# substitution, "u_" as a link and the list as an indentation error. _plain_text_docstring
# escapes those outside literals and code blocks, so the docstrings need not be written for
# Sphinx.

# The installation page mentions the Debian unstable tree only where docs/VERSIONS.md says
# what it is (another part of the project adds it).
myst_substitutions = {
    "sid_tree": ("Another tree follows Debian unstable (FVK_ENV_SUITE=sid, see "
                 "[docs/VERSIONS.md](VERSIONS.md))." if (DOCS / "VERSIONS.md").is_file() else ""),
}

MATHJAX = pathlib.Path("/usr/share/javascript/mathjax")
# What config TeX-AMS_CHTML loads: the CommonHTML output, the TeX web fonts, the extensions.
MATHJAX_PARTS = ("MathJax.js", "config/TeX-AMS_CHTML.js", "extensions", "jax/output/CommonHTML",
                 "jax/element", "jax/input/TeX", "fonts/HTML-CSS/TeX/woff", "localization/en")


def _write(path: pathlib.Path, text: str) -> None:
    """Write only if changed, so that Sphinx rebuilds only what changed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)


def _copy_mathjax() -> None:
    target = GENERATED / "_static" / "mathjax"
    if (target / "MathJax.js").is_file():
        return
    if not (MATHJAX / "MathJax.js").is_file():
        raise RuntimeError(f"MathJax is missing ({MATHJAX}); install Debian's libjs-mathjax "
                           "and fonts-mathjax (env/packages.txt pulls them in with python3-sphinx)")
    for part in MATHJAX_PARTS:
        src, dst = MATHJAX / part, target / part
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, dirs_exist_ok=True)
        else:
            shutil.copy2(src, dst)


FAVICON = GENERATED / "_static" / "favicon.svg"
html_favicon = str(FAVICON.relative_to(DOCS))


def _write_favicon() -> None:
    """A small SVG icon (a saddle's contour lines); without one the browser asks for a
    favicon.ico that is not there (a console error)."""
    _write(FAVICON, '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 32 32">'
                    '<rect width="32" height="32" rx="6" fill="#2b5797"/>'
                    '<path d="M4 8 Q16 20 28 8 M4 24 Q16 12 28 24" stroke="#fff" '
                    'stroke-width="2.5" fill="none"/></svg>\n')


def _patch_furo_script() -> None:
    """Debian's furo ships its JavaScript unbundled: ``furo.js`` is an ES module that does
    ``import * as Gumshoe from "./gumshoe-patched.js"``, a UMD script that has no ES export but
    sets ``window.Gumshoe``; ``new Gumshoe(...)`` then throws "Gumshoe is not a constructor"
    (the table of contents loses its scroll spy, and the console shows an error). A copy of
    the installed furo.js that takes the constructor from ``window`` overrides the theme's
    (files of ``html_static_path`` win); nothing is done where the import is not there."""
    import furo

    source = pathlib.Path(furo.__file__).parent / "theme" / "furo" / "static" / "scripts"
    text = (source / "furo.js").read_text()
    bad = 'import * as Gumshoe from "./gumshoe-patched.js";'
    target = GENERATED / "_static" / "scripts" / "furo.js"
    if bad in text:
        _write(target, text.replace(bad, 'import "./gumshoe-patched.js";\n'
                                         "const Gumshoe = window.Gumshoe;"))
    elif target.exists():
        target.unlink()


# --- the demos as literate pages --------------------------------------------------------------


def _literate(path: pathlib.Path) -> str:
    """A py:percent script as Markdown: its Markdown cells as text, its code cells as code."""
    import jupytext

    notebook = jupytext.read(path)
    notebook.metadata = {"jupytext": {"notebook_metadata_filter": "-all",
                                      "cell_metadata_filter": "-all"}}
    return jupytext.writes(notebook, fmt="md")


def _summary_block(summary: dict) -> list[str]:
    text = json.dumps(summary, indent=2)
    return ["<details><summary>The full summary.json</summary>", "", "```json", text, "```", "",
            "</details>", ""]


def _results(demo: str, rel: str) -> list[str]:
    out = build.CACHE / demo
    stamp = json.loads((out / build.STAMP).read_text())
    summary_file = out / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
    default = build.default_h(demo)
    h = stamp["h"] if stamp["h"] is not None else summary.get("h", "(the demo's default)")
    note = ("the demo's default" if stamp["h"] == default else
            f"the demo's default is h = {default}; coarser here to keep the docs build short")
    lines = ["## Results of the documentation run", "",
             f"Run by `docs/build.py` at mesh size h = {h} ({note}), serially, in "
             f"{stamp['wall_time_s']:.0f} s of wall time"
             + (f" ({stamp['cpu_time_s']:.0f} s CPU)" if "cpu_time_s" in stamp else "")
             + " on the build machine. "
             f"Rerun: `./fvk-env python3 demos/{demo}.py --h {h}`.", ""]
    for entry in gallery.ENTRIES:
        if entry[0] == demo:
            lines += [f"**{entry[2]}, the paper:** {entry[3]}", "",
                      f"**Measured:** {gallery.measured_text(entry, summary)}", ""]
    for png in sorted(out.glob("*.png")):
        lines += [f"![{png.stem}]({rel}/{demo}/{png.name})", ""]
    return lines + (_summary_block(summary) if summary else [])


# The paper's figures first, in its order; any other demo after them, by name.
DEMO_ORDER = ("demo_edge_dislocation", "demo_dislocation_line", "demo_crossed_lines",
              "demo_dislocation_loop", "demo_disclination_growth")


def _demo_pages() -> list[str]:
    names = []
    for demo in sorted(build.DEMOS, key=lambda d: (DEMO_ORDER + (d,)).index(d)):
        text = _literate(ROOT / "demos" / f"{demo}.py")
        text += "\n" + "\n".join(_results(demo, "../../_demo_output"))
        _write(GENERATED / "demos" / f"{demo}.md", text)
        names.append(demo)
    return names


def _demos_index(names: list[str]) -> None:
    lines = ["# Demos", "",
             "Each demo is a literate Python script in `demos/` (jupytext py:percent): the text "
             "below is its Markdown cells, the code its code cells, followed by the pictures and "
             "numbers of the run made for this site. Run one with "
             "`./fvk-env python3 demos/NAME.py` (options `--h`, `-o`/`--output`; an unknown one is "
             "refused); under MPI with "
             "`./fvk-env mpirun -n 2 python3 demos/NAME.py`.", "",
             "```{toctree}", ":maxdepth: 1", ""] + [f"demos/{n}" for n in names] + ["```", ""]
    _write(GENERATED / "demos.md", "\n".join(lines))


# --- the case-file schema, from fvk_dolfinx.cases -----------------------------------------------

# What each key means. Keys of the schema are listed from the code; a description here of a key
# the code no longer has is an error (it would document something that does not exist).
KEY_TEXT = {
    "case": {"name": "names the output files (default: the file's stem)",
             "title": "one line for the log and the pictures", "description": "free text",
             "figure": "the paper's figure label, if any", "claim": "what the run should show"},
    "geometry": {"builder": "how the mesh is made", "case": "the paper's defect layout",
                 "h": "mesh size [l]", "refine": "`{ NAME = [h_local, radius] }` about a "
                 "named point, curve or edge", "order": "geometry order, 1 or 2",
                 "corner": "lower-left corner `[x, y]`", "size": "`[width, height]`",
                 "centre": "`[x, y]`", "radius": "disc radius",
                 "vertices": "`[[x, y], ...]`, at least 3, in order",
                 "points": "`{ NAME = [x, y] }`, each becomes a mesh vertex",
                 "curves": "`{ NAME = { segment = [[x, y], [x, y]] } | { polyline = [...] } | "
                           "{ circle = [x, y, r] } }`, meshed conformingly",
                 "regions": "`{ NAME = { circle = [x, y, r] } | { polygon = [...] } }`",
                 "path": "a gmsh `.msh` file, relative to the case file; physical-group names "
                         "become the names",
                 "max_cells": "refuse a mesh whose estimated cell count is larger (before "
                              "meshing)",
                 "holes": "`{ NAME = { circle = [x, y, r] } | { polygon = [...] } }` (or a "
                          "list: names `hole`, `hole_1`, ...), meshed as holes with "
                          "traction-free edges named NAME; for `msh`, `[NAME, ...]` of physical "
                          "surfaces that are holes (docs/derivations/holes.md)",
                 "inner_radius": "the annulus's hole (edge `inner`)",
                 "outer_radius": "the annulus's outer radius (edge `outer`)"},
    "material": {"E": "2D Young's modulus [f/l]", "D": "bending modulus [f l]",
                 "nu": "Poisson ratio"},
    "supports": {"pins": "points (names or `[x, y]`) where w = 0; a plate free on every edge "
                         "needs three non-collinear ones",
                 "edges": "`{ EDGE = KIND }`; unnamed edges are free"},
    "solver": {"degree": "Lagrange degree of w and Phi (>= 2)",
               "beta": "interior penalty (default 2 degree^2)",
               "strength": "the load parameter that scales every source",
               "initial": "how the stable state is looked for",
               "amplitude": "size of the perturbations along unstable modes [l]",
               "bump_site": "where the bump of `initial = \"bump\"` sits",
               "bump_width": "its width [l]", "search_rounds": "rounds of the shape search",
               "ramp_steps": "steps of `initial = \"ramp\"`",
               "snes": "`{ snes_option = value }` for PETSc SNES"},
    "output": {"fields": "write w, Phi, stresses for ParaView", "pictures": "write the PNGs",
               "format": "`vtx` or `xdmf`",
               "probe_radius": "radius about named points for the summary's local values"},
    "continuation": {"start": "first strength", "target": "last strength",
                     "ds": "first arclength step", "ds_max": "largest step",
                     "max_steps": "step limit",
                     "switch_branch": "follow the buckled branch at a pitchfork"},
    "defects": {},
    "ensembles": {},
    "dynamics": {"t_end": "the final time (required)",
                 "glide": "dislocation glide mobility M_g (v = M F along the Burgers vector)",
                 "climb": "dislocation climb mobility M_c (0: glide only)",
                 "disclination": "disclination mobility (isotropic)",
                 "tol": "local error per step, a length (embedded Heun/Euler)",
                 "capture_radius": "opposite defects closer than this annihilate",
                 "exit_distance": "closer than this to a free edge a defect leaves the sheet "
                                  "(default capture_radius)",
                 "stop_distance": "closer than this to a clamped or simply supported edge or a "
                                  "pin the run stops (default capture_radius)",
                 "dt": "the first step (default from the gaps)", "dt_max": "the largest step",
                 "max_steps": "limit of accepted steps",
                 "field_times": "times at which the fields are written",
                 "stability": "count the unstable directions at every step and leave an "
                              "unstable state down its softest mode (the buckled branch)"},
    "refinement": {"indicator": "the error indicator that marks cells",
                   "steps": "mark-and-refine steps after the solve",
                   "fraction": "the fraction of the indicator marked for refinement",
                   "max_dofs": "stop refining above this many unknowns"},
    "foundation": {"stiffness": "Winkler stiffness k > 0 of `k/2 (w - f)^2` [f/l^3]; with a "
                                "foundation no pins are needed",
                   "shape": "the substrate's height f: a number or an expression of `x`, `y`, "
                            "`pi` and sin, cos, exp, sqrt, ... [l]",
                   "region": "the adhesion region (a region name); default everywhere"},
    "membrane_load": {"uniaxial": "a uniaxial far-field stress along `angle` (negative: "
                                  "compression) [f/l], scaled by the strength",
                      "biaxial": "`s` (equibiaxial) or `[sxx, syy]` [f/l]",
                      "shear": "a pure shear stress sigma12 [f/l]",
                      "stress": "`[sxx, syy, sxy]` [f/l]",
                      "angle": "the direction of a uniaxial load from the x axis"},
}


def _table_keys(table: str) -> tuple[str, ...]:
    """The keys of a top-level table: the constant ``<TABLE>_KEYS`` of fvk_dolfinx.cases."""
    for const in (f"{table.upper()}_KEYS", f"{table.upper().removesuffix('S')}_KEYS"):
        if isinstance(getattr(cases, const, None), tuple | list):
            return tuple(getattr(cases, const))
    raise RuntimeError(f"docs/conf.py: fvk_dolfinx.cases has a table [{table}] but no "
                       f"{table.upper()}_KEYS tuple to list its keys")


TABLE_KEYS = {t: _table_keys(t) for t in cases.TABLES
              if t not in ("geometry", "defects", "ensembles")}
KIND_TEXT = {"site": "a point name or `[x, y]`", "curve": "a curve name",
             "closed_curve": "the name of a closed curve", "region": "a region name",
             "number": "a number (or an expression of `pi`)", "vector": "`[x, y]`",
             "positive": "a number > 0", "name": "a string (addresses the defect in results)",
             "point": "`[x, y]`", "points2": "`[[x, y], [x, y]]`", "count": "an integer >= 1",
             "counts": "`[n1, n2]`, integers >= 1", "seed": "an integer >= 0",
             "nonnegative": "a number >= 0", "boolean": "`true` or `false`",
             "string": "a string (the members' names start with it)",
             "random_region": "`{ circle = [x, y, r] }` or `{ box = [[x0, y0], [x1, y1]] }` "
                              "(default: the plate)"}


def _defaults() -> dict:
    """The defaults the code fills in, read off minimal parsed cases (one per optional table)."""
    minimal = {"geometry": {"builder": "paper_plate", "case": "centre_point"},
               "material": {"E": 1.0, "D": 1.0},
               "supports": {"pins": ["bottom_left", "bottom_right", "top_left"]}}
    case = cases.parse_case(minimal)
    out = {t: getattr(case, t) for t in ("geometry", "material", "solver", "output")}
    for table in cases.TABLES:
        if table in minimal or table in out or table in ("case", "defects", "ensembles"):
            continue
        try:  # an optional table given empty: its defaults, if it has no required key
            given = {"t_end": 1.0} if table == "dynamics" else {}  # its one required key
            value = getattr(cases.parse_case(dict(minimal, **{table: given})), table, None)
        except cases.CaseError:
            value = None
        if isinstance(value, dict):
            out[table] = value
    return out


def _fmt(value) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, dict) and not value:
        return "`{}`"
    return f"`{value}`"


def _describe(table: str, key: str) -> str:
    return KEY_TEXT.get(table, {}).get(key, "(not described yet)").replace("|", "\\|")


def _schema_page() -> None:
    geometry_keys = {k for ks in cases.GEOMETRY_KEYS.values() for k in ks}
    stale = {(t, k) for t, keys in KEY_TEXT.items() for k in keys
             if k not in (geometry_keys if t == "geometry" else set(TABLE_KEYS.get(t, ())))}
    if set(KEY_TEXT) - set(cases.TABLES) or stale:
        raise RuntimeError(f"docs/conf.py describes case-file keys the code does not have: "
                           f"{sorted(stale) or sorted(set(KEY_TEXT) - set(cases.TABLES))}")
    defaults = _defaults()
    lines = ["# The case-file schema", "",
             "Generated from `fvk_dolfinx.cases` (`TABLES`, `GEOMETRY_KEYS`, `DEFECT_KEYS`, ...) "
             "when the site is built, so it lists exactly what the code accepts; the defaults are "
             "those `parse_case` fills in. A case file is TOML; `python3 -m fvk_dolfinx check "
             "FILE` checks one without meshing, `python3 -m fvk_dolfinx run FILE` runs it. Every "
             "problem is reported at once, with the key, the line and what is allowed. Numbers "
             "may be expressions of `pi` (`angle = \"pi/3\"`).", "",
             "Top-level tables: " + ", ".join(f"`[{t}]`" for t in cases.TABLES)
             + " (`[geometry]`, `[material]` and `[supports]` are required; defects are an array "
               "of tables `[[defects]]`).", ""]
    for table in cases.TABLES:
        if table == "defects":
            lines += _defect_tables()
            continue
        if table == "ensembles":
            lines += _ensemble_tables()
            continue
        lines += [f"## `[{table}]`", ""]
        if table == "geometry":
            lines += _geometry_tables(defaults["geometry"])
            continue
        lines += ["| key | meaning | default |", "|---|---|---|"]
        for key in TABLE_KEYS[table]:
            default = defaults.get(table, {}).get(key) if table in defaults else None
            if table == "material" and key in ("E", "D") or (table, key) == ("dynamics",
                                                                             "t_end"):
                default = "(required)"
            lines.append(f"| `{key}` | {_describe(table, key)} | "
                         f"{default if default == '(required)' else _fmt(default)} |")
        if table == "solver":
            lines += ["", "`initial` is one of " + ", ".join(f"`{v}`" for v in cases.INITIAL)
                      + "."]
        if table == "supports":
            lines += ["", "Edge kinds: " + ", ".join(f"`{v}`" for v in cases.EDGE_KINDS)
                      + ". Edge names: `bottom`, `right`, `top`, `left` for rectangles and the "
                      "paper's plate, `edge0`, `edge1`, ... for polygons (edge i from vertex i), "
                      "`boundary` for a disc, the physical boundary curves of a mesh file."]
        lines.append("")
    lines += ["## An example", "", "The paper's first case, `cases/edge1.toml`:", "",
              "```{literalinclude} ../../cases/edge1.toml", ":language: toml", "```", ""]
    _write(GENERATED / "schema.md", "\n".join(lines))


def _geometry_tables(defaults: dict) -> list[str]:
    lines = ["`builder` is one of " + ", ".join(f"`{b}`" for b in cases.BUILDERS)
             + "; each takes these keys:", "",
             "| builder | keys |", "|---|---|"]
    for builder, keys in cases.GEOMETRY_KEYS.items():
        lines.append(f"| `{builder}` | " + ", ".join(f"`{k}`" for k in keys) + " |")
    lines += ["", "| key | meaning | default |", "|---|---|---|"]
    seen = []
    for keys in cases.GEOMETRY_KEYS.values():
        seen += [k for k in keys if k not in seen]
    for key in seen:
        default = "(required)" if key in ("builder", "case") else _fmt(defaults.get(key))
        lines.append(f"| `{key}` | {_describe('geometry', key)} | {default} |")
    lines += ["", "`paper_plate` cases: " + ", ".join(f"`{c}`" for c in cases.PAPER_CASES)
              + "; they name the points " + ", ".join(
                  f"`{n}` {list(xy)}" for n, xy in cases.PAPER_POINTS.items())
              + " and the curves " + "; ".join(
                  f"`{c}`: " + (", ".join(f"`{n}`" for n in curves) or "none")
                  for c, curves in cases.PAPER_CURVES.items()) + ".", ""]
    return lines


def _defect_tables() -> list[str]:
    lines = ["## `[[defects]]`", "",
             "Each entry has `type` = one of " + ", ".join(f"`{t}`" for t in cases.DEFECT_TYPES)
             + ", and the keys of its type:", "",
             "| type | key | value | required |", "|---|---|---|---|"]
    for kind, keys in cases.DEFECT_KEYS.items():
        for i, (key, (what, required)) in enumerate(keys.items()):
            lines.append(f"| {'`' + kind + '`' if i == 0 else ''} | `{key}` | "
                         f"{KIND_TEXT.get(what, what)} | {'yes' if required else 'no'} |")
    lines += ["", "What each type means (signs, the 2b convention of dislocations): see the "
              "[theory page](../theory.md) and the classes of `fvk_dolfinx.defects` in the "
              "[API reference](api.md).", ""]
    return lines


def _ensemble_tables() -> list[str]:
    lines = ["## `[[ensembles]]`", "",
             "Many point defects at once (`fvk_dolfinx.ensembles`), named `NAME0`, `NAME1`, ... "
             "(a dipole: `NAME+`, `NAME-`; a lattice: `NAMEi_j`). Each entry has `type` = one "
             "of " + ", ".join(f"`{t}`" for t in cases.ENSEMBLE_TYPES) + ", and the keys of its "
             "type; every member must lie inside the plate:", "",
             "| type | key | value | required |", "|---|---|---|---|"]
    for kind, keys in cases.ENSEMBLE_KEYS.items():
        for i, (key, (what, required)) in enumerate(keys.items()):
            lines.append(f"| {'`' + kind + '`' if i == 0 else ''} | `{key}` | "
                         f"{KIND_TEXT.get(what, what)} | {'yes' if required else 'no'} |")
    lines += ["", "The derivations and the kinetic laws of `[dynamics]`: "
              "`docs/derivations/dynamics.md`.", ""]
    return lines


# --- the API reference -------------------------------------------------------------------------

PRIVATE_MODULES = {"compat", "__main__", "__init__"}


def _public_modules() -> list[str]:
    """The package's modules and subpackages as dotted names below ``fvk_dolfinx`` (e.g.
    ``cases`` and ``cases.schema``), the private ones left out."""
    out = []
    for p in (ROOT / "fvk_dolfinx").rglob("*.py"):
        parts = p.relative_to(ROOT / "fvk_dolfinx").with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts and not any(q in PRIVATE_MODULES or q.startswith("_") for q in parts):
            out.append(".".join(parts))
    return sorted(out)


def _members(modname: str) -> tuple[list[str], list[tuple[str, str]]]:
    """The public names of a module that it defines itself, and those it re-exports.

    Each object is documented once, in the module that defines it: autodoc would document a
    re-exported name again (``__all__`` lists it), a duplicate description.
    """
    module = importlib.import_module(modname)
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n, v in vars(module).items() if not n.startswith("_")
                 and callable(v) and getattr(v, "__module__", None) == modname]
    own, imported = [], []
    for name in names:
        where = getattr(getattr(module, name), "__module__", modname)
        if hasattr(module, "__path__") and (where == modname or not str(where).startswith("fvk_")):
            # data a package re-exports (a tuple has no module of its own): the submodule
            # whose __all__ holds the same object
            where = next((m for m in sorted(sys.modules) if m.startswith(modname + ".")
                          and name in getattr(sys.modules[m], "__all__", ())
                          and getattr(sys.modules[m], name) is getattr(module, name)), modname)
        if where == modname or not isinstance(where, str) or not where.startswith("fvk_"):
            own.append(name)
        else:
            imported.append((name, where))
    return own, imported


def _first_line(obj) -> str:
    doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
    return doc[0].replace("|", "\\|") if doc else "(no docstring)"


def _api_page() -> None:
    lines = ["# API reference", "",
             "Generated from the docstrings. The package exports these names "
             "(`fvk_dolfinx.__all__`); each is documented in its module below.", "",
             "| name | defined in | summary |", "|---|---|---|"]
    for name in fvk_dolfinx.__all__:
        if name == "__version__":
            lines.append(f"| `__version__` | `fvk_dolfinx` | the package version, "
                         f"{fvk_dolfinx.__version__} |")
            continue
        obj = getattr(fvk_dolfinx, name)
        module = obj.__module__
        kind = "class" if isinstance(obj, type) else "func"
        lines.append(f"| {{py:{kind}}}`{name} <{module}.{name}>` | `{module}` | "
                     f"{_first_line(obj)} |")
    lines.append("")
    for module in _public_modules():
        own, imported = _members(f"fvk_dolfinx.{module}")
        lines += [f"## `fvk_dolfinx.{module}`", "", "```{eval-rst}",
                  f".. automodule:: fvk_dolfinx.{module}",
                  f"   :members: {', '.join(own)}" if own else "   :no-members:", "```", ""]
        if imported:
            lines += ["Also exported here: " + ", ".join(
                f"{{py:obj}}`{name} <{where}.{name}>`" for name, where in imported) + ".", ""]
    _write(GENERATED / "api.md", "\n".join(lines))


# --- the other Markdown files of docs/ -------------------------------------------------------

OWN_PAGES = {"index", "install", "tutorial", "theory"}


def _reference_page() -> None:
    others = sorted(p.relative_to(DOCS).with_suffix("").as_posix() for p in DOCS.rglob("*.md")
                    if not p.relative_to(DOCS).parts[0].startswith("_")
                    and p.relative_to(DOCS).parts[0] != "tutorial"
                    and p.stem not in OWN_PAGES)
    lines = ["# Validation, performance, continuation", "",
             "The project's Markdown documents, as they are in `docs/`.", "",
             "```{toctree}", ":maxdepth: 2", ""] + [f"../{o}" for o in others] + ["```", ""]
    _write(GENERATED / "reference.md", "\n".join(lines))


def _gallery_page() -> None:
    text = gallery.gallery_page(build.CACHE, image_prefix="../_demo_output",
                                demo_link="demos/{demo}.md")
    _write(GENERATED / "gallery.md", text)


def _tutorial_numbers() -> str:
    """The tutorial's result: the case file's and the Python script's numbers side by side."""
    out = build.CACHE / "tutorial"
    stamp = json.loads((out / build.STAMP).read_text())
    by_case = json.loads((out / "case" / "hexagon.json").read_text())
    by_python = json.loads((out / "hexagon_python.json").read_text())
    rows = [("max abs w [l]", "max_abs_w", ".6g"), ("signed extreme of w [l]", "w_extreme", ".6g"),
            ("Pi [f l]", "pi", ".8g"), ("bending energy", "bending", ".6g"),
            ("stretching energy", "stretching", ".6g"),
            ("unstable directions", "stability", "d")]
    lines = [f"Measured at h = {stamp['h']:g} (the documentation run, "
             f"{stamp['wall_time_s']:.0f} s for the three steps):", "",
             "| | case file | Python |", "|---|---|---|"]
    for label, key, fmt in rows:
        lines.append(f"| {label} | {format(by_case[key], fmt)} | {format(by_python[key], fmt)} |")
    jumps = by_python.get("slope_jumps", {})
    if "crease" in jumps:
        lines.append(f"| slope jump across the crease (2b = 0.02) | "
                     f"{by_case['slope_jumps']['crease']:.5g} | {jumps['crease']:.5g} |")
    return "\n".join(lines)


_LITERAL = re.compile(r"(``.+?``|`[^`]+`_{0,2}|:[a-z:]+:`[^`]+`)")
_BAR = re.compile(r"(?<!\\)\|")
_TRAILING_UNDERSCORE = re.compile(r"(?<=[A-Za-z0-9])_(?=[\s,.;:)\]'\"}]|$)")
_LIST_ITEM = re.compile(r"^\s*([-*] |\d+\. )")


def _escape_text(text: str) -> str:
    """Escape ``|`` and a word's trailing ``_`` outside inline literals and roles."""
    parts = _LITERAL.split(text)
    for i in range(0, len(parts), 2):  # even parts are outside literals
        parts[i] = _TRAILING_UNDERSCORE.sub(r"\\_", _BAR.sub(r"\\|", parts[i]))
    return "".join(parts)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _plain_text_docstring(app, what, name, obj, options, lines) -> None:
    """autodoc-process-docstring: make plain-text docstrings valid reStructuredText."""
    out: list[str] = []
    literal_indent = None  # indentation of the paragraph that opened a literal block
    list_indent = None  # indentation of the list item the line belongs to
    for line in lines:
        stripped = line.strip()
        if literal_indent is not None:
            if not stripped or _indent(line) > literal_indent:
                out.append(line)
                continue
            literal_indent = None
        if stripped.startswith(".. ") or stripped.startswith(":") and " " not in stripped[:2]:
            if stripped.startswith(".. "):
                out.append(line)
                if stripped.endswith("::") or "code" in stripped:
                    literal_indent = _indent(line)
                continue
        if not stripped:
            list_indent = None
        elif _LIST_ITEM.match(line) and not (out and out[-1].count("``") % 2):
            if (out and out[-1].strip() and list_indent is None
                    and not out[-1].rstrip().endswith("::")):
                out.append("")  # a list needs a blank line before it ...
            list_indent = _indent(line)
        elif list_indent is not None and _indent(line) <= list_indent:
            out.append("")  # ... and after it
            list_indent = None
        out.append(_escape_text(line))
        if stripped.endswith("::"):
            literal_indent = _indent(line)
    lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _plain_text_docstring)


# --- run it before Sphinx reads anything --------------------------------------------------------

build.ensure_demo_cache()
_copy_mathjax()
_write_favicon()
_patch_furo_script()
_demos_index(_demo_pages())
_gallery_page()
_schema_page()
_api_page()
_reference_page()
myst_substitutions["tutorial_numbers"] = _tutorial_numbers()
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
