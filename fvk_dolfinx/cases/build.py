"""From a validated case to objects: its geometry (meshed), defects and plate.

A mesh file's names are checked here, once it is read (:func:`build_geometry`), with the same
messages as the checks before meshing: the defects' and supports' names against the mesh's
groups, defect sites off the boundary, pins given as ``[x, y]`` on mesh vertices.
"""

from __future__ import annotations

import math

from mpi4py import MPI

import numpy as np

from fvk_dolfinx import defects as df
from fvk_dolfinx import geometry as g  # its builders by attribute (tests replace them)
from fvk_dolfinx.cases.ensembles_table import build_ensembles
from fvk_dolfinx.cases.schema import DEFECT_KEYS, CaseError, Checker, Lines
from fvk_dolfinx.cases.substrate import build_foundation, build_membrane_load
from fvk_dolfinx.cases.validate import Case, check_name, on_boundary_message
from fvk_dolfinx.geometry.curves import Circle, Polyline, Segment
from fvk_dolfinx.geometry.domain import BOUNDARY_TOL, paper_inputs
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import bounding_box

__all__ = ["build_defects", "build_geometry", "build_plate"]


def build_geometry(case: Case, comm: MPI.Comm = MPI.COMM_WORLD):
    """The case's :class:`~fvk_dolfinx.geometry.Geometry` (collective); mesh-file names are
    checked here, raising :class:`CaseError` like the file checks."""
    spec = case.geometry
    builder = spec["builder"]
    if builder == "msh":
        geo = g.from_gmsh(comm, spec["path"], holes=spec.get("holes", ()))
        _check_names_against(case, geo)
        return geo
    # cored defects at named sites: the mesh resolves their cores by default (issue 16)
    refine = df.core_refinement(build_defects(case), spec.get("refine")) or None
    common = {"h": spec["h"], "refine": refine, "order": spec["order"]}
    if builder == "paper_plate":
        inputs = paper_inputs(spec["case"])
        inputs["points"] = {**inputs["points"], **_pin_points(case, inputs["points"])}
        return g.rectangle(comm, **common, **inputs)
    curves = {k: _curve_spec(*v) for k, v in spec["curves"].items()}
    regions = {k: _region_spec(*v) for k, v in spec["regions"].items()}
    points = {**spec["points"], **_pin_points(case, spec["points"])}
    common.update(points=points, curves=curves, regions=regions)
    if builder == "annulus":  # --- holes hook (fvk_dolfinx.geometry.annulus)
        return g.annulus(comm, spec["inner_radius"], spec["outer_radius"],
                         centre=spec["centre"], **common)
    common["holes"] = {k: _region_spec(*v) for k, v in spec["holes"].items()} or None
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


def _curve_spec(kind: str, value):
    if kind == "segment":
        return Segment(*value)
    if kind == "polyline":
        return Polyline(tuple(value))
    return Circle(value[:2], value[2])


def _region_spec(kind: str, value):
    if kind == "circle":
        return Circle(value[:2], value[2])
    return Polyline(tuple(value))


def _check_names_against(case: Case, geo) -> None:
    """For a mesh file: the defects' and supports' names against the mesh's groups."""
    names = {"points": dict(geo.points), "curves": {k: "closed" for k in geo.curves},
             "regions": set(geo.regions) | {"bulk"}, "edges": tuple(geo.edges)}
    ck = Checker(Lines(None))
    for i, d in enumerate(case.defects):
        for key, (kind, _) in DEFECT_KEYS[d["type"]].items():
            if kind in ("site", "curve", "closed_curve", "region") and key in d \
                    and isinstance(d[key], str):
                if kind == "region" and not geo.regions:
                    continue
                check_name(ck, d[key], ("defects", i, key), kind, names)
    for i, p in enumerate(case.pins):
        if isinstance(p, str):  # coordinates: checked against the vertices below
            check_name(ck, p, ("supports", "pins", i), "site", names)
    region = (case.foundation or {}).get("region")
    if isinstance(region, str) and geo.regions:  # the adhesion region (cases.substrate)
        check_name(ck, region, ("foundation", "region"), "region", names)
    for key in case.edges:
        if key not in names["edges"]:
            ck.fail(("supports", "edges", key), f"unknown edge {key!r}; the mesh's edges are: "
                    f"{', '.join(names['edges']) or '(none)'}")
    if not ck.problems:
        _check_on_mesh(ck, case, geo, names)
    if ck.problems:
        raise CaseError(ck.problems, case.source)


def _check_on_mesh(ck: Checker, case: Case, geo, names: dict) -> None:
    """Mesh file (collective): defect sites on the boundary, coordinate pins off the vertices."""
    lo, hi = bounding_box(geo.mesh)
    tol = BOUNDARY_TOL * float(np.linalg.norm(hi - lo))
    for i, d in enumerate(case.defects):
        site = d.get("site")
        if site is None:
            continue
        xy = names["points"][site][:2] if isinstance(site, str) else site
        dist = g.boundary_distance(geo.mesh, xy)
        if dist <= tol:
            ck.fail(("defects", i, "site"), on_boundary_message(d["type"], i, site, xy, dist))
    coords = g.owned_vertex_coordinates(geo.mesh)[:, :2]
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


def build_defects(case: Case) -> list:
    """The defect objects of :mod:`fvk_dolfinx.defects`: the ``[[defects]]`` tables, then the
    members of the ``[[ensembles]]`` (:mod:`fvk_dolfinx.cases.ensembles_table`)."""
    out = []
    for d in case.defects:
        t = d["type"]
        site = d.get("site")
        site = tuple(site) if isinstance(site, tuple | list) else site
        if t == "wedge_disclination":
            out.append(df.WedgeDisclination(site, d["angle"], d.get("core_radius"),
                                            name=d.get("name")))
        elif t == "edge_dislocation":
            out.append(df.EdgeDislocation(site, d["burgers"], d.get("core_radius"),
                                          name=d.get("name")))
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
    return out + build_ensembles(case.ensembles, (case.names or {}).get("domain"))


def build_plate(case: Case, geometry, options_prefix: str = "fvk_case_", defects=None):
    """The :class:`~fvk_dolfinx.plate.FvKPlate` of a case on its geometry (collective), with
    its defects or the given ones (a dynamics run's current list)."""
    s = case.solver
    pins = [tuple(p) if isinstance(p, tuple | list) else p for p in case.pins]
    defects = build_defects(case) if defects is None else defects
    return FvKPlate(geometry, Material(**case.material), defects, edges=case.edges,
                    pins=pins, degree=s["degree"], beta=s["beta"], strength=s["strength"],
                    options_prefix=options_prefix, foundation=build_foundation(case.foundation),
                    membrane_load=build_membrane_load(case.membrane_load))
