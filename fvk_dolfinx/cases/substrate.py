"""The case-file tables of a sheet on a substrate and of applied membrane loads.

::

    [foundation]      stiffness (k > 0, required), shape (number or expression of x, y;
                      default 0: a flat substrate), region (a region name: the adhesion
                      region; default everywhere)
    [membrane_load]   exactly one of  uniaxial = s (with angle, default 0) | biaxial = s or
                      [sxx, syy] | shear = tau | stress = [sxx, syy, sxy]; tension positive,
                      scaled by the strength like every source

The foundation is :class:`fvk_dolfinx.foundation.Foundation` (docs/theory.md, "Elastic
foundation"), the load :class:`fvk_dolfinx.loads.MembraneLoad` (docs/theory.md, "Applied
membrane loads"). A foundation holds w's rigid modes: a case with one needs no pins.
"""

from __future__ import annotations

from typing import Any

from fvk_dolfinx.cases.schema import Checker, type_name
from fvk_dolfinx.foundation import Foundation, parse_expression
from fvk_dolfinx.loads import MembraneLoad

__all__ = ["FOUNDATION_KEYS", "LOAD_KINDS", "MEMBRANE_LOAD_KEYS", "build_foundation",
           "build_membrane_load", "check_foundation", "check_membrane_load"]

FOUNDATION_KEYS = ("stiffness", "shape", "region")
LOAD_KINDS = ("uniaxial", "biaxial", "shear", "stress")
MEMBRANE_LOAD_KEYS = LOAD_KINDS + ("angle",)


def check_foundation(ck: Checker, data: Any, names: dict | None,
                     check_name=None) -> dict | None:
    """The ``[foundation]`` table checked (None if absent); ``check_name`` checks a region
    name against the geometry's (the validator's)."""
    if data is None:
        return None
    path = ("foundation",)
    data = ck.table(data, path, FOUNDATION_KEYS)
    out = {"stiffness": ck.number(data, path, "stiffness", required=True, low=0.0,
                                  low_open=True, rule="Winkler stiffness k > 0: force per "
                                  "unit area per unit deflection"),
           "shape": 0.0, "region": None}
    shape = data.get("shape", 0.0)
    if isinstance(shape, str):
        try:
            parse_expression(shape)
        except ValueError as e:
            ck.fail(path + ("shape",), str(e))
        else:
            out["shape"] = shape
    elif isinstance(shape, int | float) and not isinstance(shape, bool):
        out["shape"] = ck.number(data, path, "shape", 0.0)
    else:
        ck.fail(path + ("shape",), f"must be a number or an expression string of x and y "
                f"(e.g. \"0.1*sin(pi*x)\"), got {type_name(shape)} {shape!r}")
    if "region" in data and check_name is not None:
        out["region"] = check_name(ck, data["region"], path + ("region",), "region", names)
    return out


def check_membrane_load(ck: Checker, data: Any) -> dict | None:
    """The ``[membrane_load]`` table checked: ``{"sxx", "syy", "sxy"}`` (None if absent)."""
    if data is None:
        return None
    path = ("membrane_load",)
    data = ck.table(data, path, MEMBRANE_LOAD_KEYS)
    kinds = [k for k in LOAD_KINDS if k in data]
    if len(kinds) != 1:
        ck.fail(path, f"give exactly one of {', '.join(LOAD_KINDS)} (got "
                f"{', '.join(kinds) or 'none'})")
        return None
    kind = kinds[0]
    if "angle" in data and kind != "uniaxial":
        ck.fail(path + ("angle",), f"angle is the direction of a uniaxial load; not allowed "
                f"with {kind}")
        return None
    value = data[kind]
    if kind == "uniaxial":
        s = ck.number(data, path, kind)
        angle = ck.number(data, path, "angle", 0.0)
        load = None if s is None or angle is None else MembraneLoad.uniaxial(s, angle)
    elif kind == "shear":
        tau = ck.number(data, path, kind)
        load = None if tau is None else MembraneLoad.shear(tau)
    elif kind == "biaxial" and not isinstance(value, list):
        s = ck.number(data, path, kind)
        load = None if s is None else MembraneLoad.biaxial(s)
    else:
        n = 2 if kind == "biaxial" else 3
        values = ck.point(value, path + (kind,), n)
        load = None if values is None else MembraneLoad(*values)
    if load is None:
        return None
    return {"sxx": load.sxx, "syy": load.syy, "sxy": load.sxy}


def build_foundation(spec: dict | None) -> Foundation | None:
    """The :class:`~fvk_dolfinx.foundation.Foundation` of a checked ``[foundation]`` table."""
    if spec is None:
        return None
    return Foundation(spec["stiffness"], spec["shape"], spec["region"])


def build_membrane_load(spec: dict | None) -> MembraneLoad | None:
    """The :class:`~fvk_dolfinx.loads.MembraneLoad` of a checked ``[membrane_load]`` table."""
    return None if spec is None else MembraneLoad(spec["sxx"], spec["syy"], spec["sxy"])
