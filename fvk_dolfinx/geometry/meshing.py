"""The gmsh builders of plates with named points, curves and regions.

* :func:`rectangle`, :func:`disc`, :func:`polygon` build the domain with gmsh's OpenCASCADE
  kernel and embed the named points, curves and regions with a boolean ``fragment`` (which also
  handles curves that cross each other or end on the boundary);
* :func:`annulus`, and ``holes=`` of the three: plates with meshed holes
  (:mod:`fvk_dolfinx.geometry.holes`);
* :func:`paper_plate` gives the paper's 2 x 2 plates.

The domain's shape is the one of :mod:`fvk_dolfinx.geometry.domain` (its ``edge_of`` names the
boundary curves). gmsh runs on rank 0 only (:func:`~fvk_dolfinx.geometry.gmsh_model.gmsh_session`)
and bad input raises a ``ValueError`` on every rank.

Example:
    The paper's plate with a fold line on Y = 1::

        geo = rectangle(MPI.COMM_WORLD, h=0.05, curves={"fold": Segment((0, 1), (2, 1))})
        dx, ds, dS = geo.measures()  # the fold's facets: dS(geo.curve_tag("fold"))
        assert abs(geo.length("fold") - 2) < 1e-12
"""

from __future__ import annotations

import inspect
import itertools
import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI

import gmsh
import numpy as np

from fvk_dolfinx import compat
from fvk_dolfinx.geometry.curves import Circle, CurveSpec, Polyline, Segment, as_sequence, as_xy
from fvk_dolfinx.geometry.domain import (
    ANNULUS_EDGES,
    BULK,
    GRADING,
    PAPER_CASES,
    DiscDomain,
    Domain,
    PolygonDomain,
    paper_inputs,
    rectangle_domain,
)
from fvk_dolfinx.geometry.geometry import Geometry, make_geometry
from fvk_dolfinx.geometry.gmsh_model import GMSH_STAGE, gmsh_session, inspect_model
from fvk_dolfinx.geometry.holes import HOLE_CELLS, HoledGeometry, declare_holes, hole_specs
from fvk_dolfinx.utils import on_root

__all__ = ["SizeField", "annulus", "disc", "paper_plate", "polygon", "rectangle"]

Points = Mapping[str, Sequence[float]] | None
Curves = Mapping[str, CurveSpec] | None
Refine = Mapping[str, tuple[float, float]] | None


# --- checks of the input (rank 0) -------------------------------------------------------------


def _check_h(h: Any) -> float:
    try:
        value = float(h)
    except (TypeError, ValueError):
        raise ValueError(f"h must be a positive number, got {h!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"h must be a positive number, got {h!r}")
    return value


def _check_names(domain, points, curves, regions) -> None:
    """Names are non-empty strings, unique over edges, 'bulk', points, curves and regions."""
    seen = {name: "boundary edge" for name in domain.edge_names}
    seen[BULK] = "region (the rest of the domain)"
    for kind, table in (("point", points), ("curve", curves), ("region", regions)):
        for name in table:
            if not isinstance(name, str) or not name:
                raise ValueError(f"{kind} names must be non-empty strings, got {name!r}")
            if name in seen:
                raise ValueError(
                    f"name {name!r} is used twice (as a {seen[name]} and as a {kind}); "
                    "names must be unique"
                )
            seen[name] = kind


def _check_specs(curves: Mapping, regions: Mapping) -> None:
    for name, spec in curves.items():
        if not isinstance(spec, (Segment, Polyline, Circle)):
            raise ValueError(f"curve {name!r} must be a Segment, Polyline or Circle, got {spec!r}")
    for name, spec in regions.items():
        if isinstance(spec, Polyline):
            if len(set(spec.vertices)) < 3:
                raise ValueError(f"region {name!r} needs a Polyline of >= 3 vertices, got {spec!r}")
        elif not isinstance(spec, Circle):
            raise ValueError(f"region {name!r} must be a Circle or a closed Polyline, got {spec!r}")


def _check_refine(refine: Mapping, points: Mapping, curves: Mapping, domain) -> dict:
    known = [*points, *curves, *domain.edge_names]
    out = {}
    for name, value in refine.items():
        if name not in known:
            raise ValueError(f"refine: unknown name {name!r}; points, curves and edges: {known}")
        try:
            h_local, radius = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"refine[{name!r}] must be (h_local, radius), got {value!r}") from None
        if not (h_local > 0 and radius > 0 and math.isfinite(h_local + radius)):
            raise ValueError(f"refine[{name!r}] = {value!r}: h_local and radius must be positive")
        out[name] = (h_local, radius)
    return out


# --- the gmsh model (rank 0) -------------------------------------------------------------------


def _add_domain(occ, domain: Domain) -> int:
    """The domain's surface in the OpenCASCADE kernel; its gmsh tag."""
    if isinstance(domain, DiscDomain):
        return occ.addDisk(*domain.centre, 0, domain.radius, domain.radius)
    pts = [occ.addPoint(x, y, 0) for x, y in domain.vertices]
    lines = [occ.addLine(a, b) for a, b in zip(pts, pts[1:] + pts[:1], strict=True)]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _add_curve(occ, spec: CurveSpec) -> list[tuple[int, int]]:
    if isinstance(spec, Circle):
        return [(1, occ.addCircle(*spec.centre, 0, spec.radius))]
    vertices = [spec.start, spec.end] if isinstance(spec, Segment) else list(spec.vertices)
    closed = len(vertices) > 2 and vertices[0] == vertices[-1]
    pts = [occ.addPoint(x, y, 0) for x, y in (vertices[:-1] if closed else vertices)]
    ends = (
        list(zip(pts, pts[1:] + pts[:1], strict=True)) if closed else list(itertools.pairwise(pts))
    )
    return [(1, occ.addLine(a, b)) for a, b in ends]


def _add_region(occ, spec: CurveSpec) -> int:
    if isinstance(spec, Circle):
        return occ.addDisk(*spec.centre, 0, spec.radius, spec.radius)
    vertices = list(dict.fromkeys(spec.vertices))  # drop the repeated closing vertex
    pts = [occ.addPoint(x, y, 0) for x, y in vertices]
    lines = [occ.addLine(a, b) for a, b in zip(pts, pts[1:] + pts[:1], strict=True)]
    return occ.addPlaneSurface([occ.addCurveLoop(lines)])


def _fragment(occ, domain_tag: int, points, curves, regions):
    """Embed everything in the domain; returns the pieces of the domain and of each named item."""
    tools, owners = [], []
    for name, spec in regions.items():
        tools.append((2, _add_region(occ, spec)))
        owners.append(("region", name))
    for name, spec in curves.items():
        for dimtag in _add_curve(occ, spec):
            tools.append(dimtag)
            owners.append(("curve", name))
    for name, xy in points.items():
        tools.append((0, occ.addPoint(*xy, 0)))
        owners.append(("point", name))
    pieces: dict[tuple[str, str], list[int]] = {key: [] for key in owners}
    if not tools:
        occ.synchronize()
        return [domain_tag], pieces
    _, out_map = occ.fragment([(2, domain_tag)], tools)
    occ.synchronize()
    for key, out in zip(owners, out_map[1:], strict=True):
        pieces[key].extend(tag for _, tag in out)
    return [tag for _, tag in out_map[0]], pieces


def _group_surfaces(domain_pieces: list[int], pieces: dict, regions: Mapping) -> dict[str, list]:
    """Region -> its surfaces; the domain pieces in no region are 'bulk'."""
    taken: dict[int, str] = {}
    for name, spec in regions.items():
        for tag in pieces[("region", name)]:
            if tag not in domain_pieces:
                raise ValueError(f"region {name!r} = {spec!r} is not inside the domain")
            if tag in taken:
                raise ValueError(f"regions {taken[tag]!r} and {name!r} overlap")
            taken[tag] = name
    bulk = [t for t in domain_pieces if t not in taken]
    out = {BULK: bulk} if bulk else {}
    out.update({name: [t for t, n in taken.items() if n == name] for name in regions})
    return out


def _group_edges(model, domain, surfaces: list[int]) -> dict[str, list[int]]:
    """Boundary curves of the whole domain, sorted into the domain's named edges."""
    boundary = model.getBoundary([(2, t) for t in surfaces], combined=True, oriented=False)
    edges: dict[str, list[int]] = {name: [] for name in domain.edge_names}
    for _, tag in boundary:
        lo, hi = model.getParametrizationBounds(1, tag)
        mid = np.asarray(model.getValue(1, tag, [0.5 * (lo[0] + hi[0])]))
        edges[domain.edge_of(mid)].append(tag)
    return edges


def _group_curves(pieces: dict, curves: Mapping, edges: Mapping) -> dict[str, list[int]]:
    """Curve -> its gmsh curves, rejecting curves along the boundary or along each other."""
    on_edge = {tag: name for name, tags in edges.items() for tag in tags}
    taken: dict[int, str] = {}
    for name, spec in curves.items():
        for tag in pieces[("curve", name)]:
            if tag in on_edge:
                raise ValueError(
                    f"curve {name!r} = {spec!r} runs along the boundary edge {on_edge[tag]!r}; "
                    "curves may end on the boundary but must lie inside the domain"
                )
            if tag in taken:
                raise ValueError(f"curves {taken[tag]!r} and {name!r} overlap")
            taken[tag] = name
    return {name: pieces[("curve", name)] for name in curves}


def _add_groups(model, dim: int, groups: Mapping[str, list[int]], first_tag: int) -> dict:
    tags = {}
    for i, (name, entities) in enumerate(groups.items()):
        tags[name] = model.addPhysicalGroup(dim, sorted(set(entities)), first_tag + i, name=name)
    return tags


def _set_sizes(model, h: float, refine: Mapping, entities: Mapping[str, tuple[int, list]],
               size: SizeField | None = None) -> int | None:
    """Size h everywhere; h_local within `radius` of a refined entity, then graded up to h; the
    smaller of that and ``size`` where it is given (returns its gmsh view, to be removed).

    The size grows by 1/GRADING per unit distance: a refined zone narrower than the coarse size
    h would be missed by the mesher (it samples the size field at the coarse triangles).
    """
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    if not refine and size is None:
        return None
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    thresholds, view = [], None
    if size is not None:
        view, field = _size_view(model, size)
        thresholds.append(field)
    for name, (h_local, radius) in refine.items():
        dim, tags = entities[name]
        distance = model.mesh.field.add("Distance")
        model.mesh.field.setNumbers(distance, "PointsList" if dim == 0 else "CurvesList", tags)
        model.mesh.field.setNumber(distance, "Sampling", 200)
        threshold = model.mesh.field.add("Threshold")
        model.mesh.field.setNumber(threshold, "InField", distance)
        model.mesh.field.setNumber(threshold, "SizeMin", h_local)
        model.mesh.field.setNumber(threshold, "SizeMax", h)
        model.mesh.field.setNumber(threshold, "DistMin", radius)
        model.mesh.field.setNumber(threshold, "DistMax", radius + GRADING * (h - h_local))
        thresholds.append(threshold)
    smallest = model.mesh.field.add("Min")
    model.mesh.field.setNumbers(smallest, "FieldsList", thresholds)
    model.mesh.field.setAsBackgroundMesh(smallest)
    return view


@dataclass(frozen=True)
class SizeField:
    """A mesh size field given on triangles (remeshing, :func:`fvk_dolfinx.geometry.size_field`):
    ``triangles`` (n, 3, 2) vertex coordinates and ``values`` (n, 3) the sizes at them; the
    size is their piecewise-linear interpolant (gmsh's PostView field, evaluated in gmsh), the
    builder's ``h`` where no triangle covers a point. Only rank 0's is read (gmsh runs there)."""

    triangles: np.ndarray
    values: np.ndarray


def _size_view(model, size: SizeField) -> tuple[int, int]:
    """Rank 0: a gmsh list view of the size field and a PostView field of it: (view, field)."""
    tri, val = np.asarray(size.triangles, float), np.asarray(size.values, float)
    if tri.ndim != 3 or tri.shape[1:] != (3, 2) or val.shape != tri.shape[:2] or not len(tri):
        raise ValueError(f"mesh_size: triangles of shape (n, 3, 2) and values (n, 3), n > 0, "
                         f"needed; got {tri.shape} and {val.shape}")
    if not (np.isfinite(tri).all() and np.isfinite(val).all() and (val > 0).all()):
        raise ValueError("mesh_size: the triangles must be finite, the sizes finite and positive")
    view = gmsh.view.add("fvk_dolfinx size field")
    # "ST" list data, per triangle: x1 x2 x3, y1 y2 y3, z1 z2 z3, then the 3 values
    data = np.hstack([tri[:, :, 0], tri[:, :, 1], np.zeros((len(tri), 3)), val])
    gmsh.view.addListData(view, "ST", len(tri), data.ravel().tolist())
    field = model.mesh.field.add("PostView")
    model.mesh.field.setNumber(field, "ViewTag", view)
    return view, field


def _describe_inputs(points: Mapping, curves: Mapping) -> dict[str, str]:
    out = {name: f"point {name!r} at {tuple(xy)}" for name, xy in points.items()}
    out.update({name: f"curve {name!r} = {spec!r}" for name, spec in curves.items()})
    return out


def _build_model(model, domain, h, points, curves, regions, refine, order, size=None) -> dict:
    """Rank 0: check the input, build, tag and mesh the model; returns the Geometry meta data."""
    h = _check_h(h)
    points, curves, regions, refine = (dict(d or {}) for d in (points, curves, regions, refine))
    _check_names(domain, points, curves, regions)
    points = {name: as_xy(xy, f"point {name!r}") for name, xy in points.items()}
    _check_specs(curves, regions)
    refine = _check_refine(refine, points, curves, domain)
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order!r}")

    occ = model.occ
    domain_pieces, pieces = _fragment(occ, _add_domain(occ, domain), points, curves, regions)
    surfaces = _group_surfaces(domain_pieces, pieces, regions)
    edges = _group_edges(model, domain, domain_pieces)
    curve_groups = _group_curves(pieces, curves, edges)
    point_groups = {name: pieces[("point", name)] for name in points}

    _add_groups(model, 2, surfaces, 1)
    _add_groups(model, 1, edges, 1)
    _add_groups(model, 1, curve_groups, len(edges) + 1)
    _add_groups(model, 0, point_groups, 1)

    entities = {n: (1, t) for n, t in {**edges, **curve_groups}.items()}
    entities.update({n: (0, t) for n, t in point_groups.items()})
    view = _set_sizes(model, h, refine, entities, size)
    try:
        model.mesh.generate(2)
    finally:
        if view is not None:
            gmsh.view.remove(view)
    if order > 1:
        model.mesh.setOrder(order)
    return inspect_model(model, _describe_inputs(points, curves))


def _build(comm: MPI.Comm, domain, h, points, curves, regions, refine, order, verbose,
           holes=None, size=None) -> Geometry:
    if holes:  # --- holes hook: each hole a region bounded by its named curve, then declared
        specs = on_root(comm, lambda: hole_specs(holes), GMSH_STAGE)
        curves, regions = dict(curves or {}), dict(regions or {})
        for name, spec in specs.items():
            curves[name] = spec
            regions[HOLE_CELLS.format(name)] = spec
        geometry = _build(comm, domain, h, points, curves, regions, refine, order, verbose,
                          size=size)
        return declare_holes(geometry, {HOLE_CELLS.format(n): n for n in specs})
    with gmsh_session(comm, verbose) as model:
        meta = on_root(
            comm, lambda: _build_model(model, domain, h, points, curves, regions, refine, order,
                                       size),
            GMSH_STAGE)
        mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, 0, gdim=2)
    return make_geometry(comm, mesh, cell_tags, facet_tags, meta)


_BUILDER_ARGS = """
        h: Mesh size (positive).
        points: Name -> (x, y): each becomes a mesh vertex.
        curves: Name -> Segment, Polyline or Circle, embedded in the mesh (facets on the curve);
            curves may cross each other and end on the boundary, not run along it.
        regions: Name -> Circle or Polyline (a closed polygon) inside the domain; the rest of
            the domain is region "bulk".
        refine: Name of a point, curve or edge -> (h_local, radius): size h_local within
            radius of it, growing linearly to h over a further distance 2 (h - h_local).
        order: Geometry order of the mesh, 1 or 2 (curved facets on circles).
        verbose: Let gmsh print (rank 0 only).
        mesh_size: A :class:`SizeField` (rank 0's): the mesh size where it is below h and the
            refined zones' (remeshing to a predicted size,
            :func:`fvk_dolfinx.analysis.adaptivity.adapt` with ``strategy="remesh"``).
        holes: Circles or closed Polylines inside the domain (a list: holes "hole", "hole_1",
            ...; or name -> spec), meshed and declared holes: a HoledGeometry with one
            traction-free edge per hole, named as the hole (docs/theory.md, "Inner edges").

    Returns:
        The Geometry.

    Raises:
        ValueError: On every rank, for bad input, naming it: non-positive h, a point or curve
            outside the domain, a region outside the domain or overlapping another, a name used
            twice or unknown (in refine), a curve along the boundary or along another curve."""


# --- the builders -----------------------------------------------------------------------------


def rectangle(comm: MPI.Comm, corner: Sequence[float] = (0.0, 0.0),
              size: Sequence[float] = (2.0, 2.0), h: float = 0.1, points: Points = None,
              curves: Curves = None, regions: Curves = None, refine: Refine = None,
              order: int = 1, *, verbose: bool = False, holes=None,
              mesh_size: SizeField | None = None) -> Geometry:
    """The rectangle ``corner + [0, size[0]] x [0, size[1]]``, edges bottom, right, top, left.

    The default is the paper's 2 x 2 plate with the origin at a corner.

    Args:
        comm: Communicator of the mesh.
        corner: Lower-left corner.
        size: Width and height (positive)."""
    corner, (w, hh) = as_xy(corner, "corner"), as_xy(size, "size")
    if comm.bcast(not (w > 0 and hh > 0), root=0):
        raise ValueError(f"rectangle size must be positive, got {tuple(size)!r}")
    domain = rectangle_domain(corner, (w, hh))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose, holes,
                  mesh_size)


def disc(comm: MPI.Comm, centre: Sequence[float] = (0.0, 0.0), radius: float = 1.0,
         h: float = 0.1, points: Points = None, curves: Curves = None, regions: Curves = None,
         refine: Refine = None, order: int = 1, *, verbose: bool = False,
         holes=None, mesh_size: SizeField | None = None) -> Geometry:
    """The disc of centre ``centre`` and radius ``radius``; its edge is named "boundary".

    Args:
        comm: Communicator of the mesh.
        centre: Centre.
        radius: Radius (positive)."""
    if comm.bcast(not (float(radius) > 0), root=0):
        raise ValueError(f"disc radius must be positive, got {radius!r}")
    domain = DiscDomain(as_xy(centre, "centre"), float(radius))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose, holes,
                  mesh_size)


def polygon(comm: MPI.Comm, vertices: Sequence[Sequence[float]], h: float = 0.1,
            points: Points = None, curves: Curves = None, regions: Curves = None,
            refine: Refine = None, order: int = 1, *, verbose: bool = False,
            holes=None, mesh_size: SizeField | None = None) -> Geometry:
    """The simple polygon through ``vertices``; edge "edge<i>" runs from vertex i to i + 1.

    Args:
        comm: Communicator of the mesh.
        vertices: At least 3 distinct vertices, in order (either orientation)."""
    verts = tuple(as_xy(v, f"polygon vertex {i}") for i, v in enumerate(as_sequence(vertices)))
    if verts and verts[0] == verts[-1]:
        verts = verts[:-1]
    if comm.bcast(len(set(verts)) != len(verts) or len(verts) < 3, root=0):
        raise ValueError(f"polygon needs >= 3 distinct vertices, got {vertices!r}")
    domain = PolygonDomain(verts, tuple(f"edge{i}" for i in range(len(verts))))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose, holes,
                  mesh_size)


def annulus(comm: MPI.Comm, inner_radius: float = 0.3, outer_radius: float = 1.0,
            h: float = 0.1, centre: Sequence[float] = (0.0, 0.0), points: Points = None,
            curves: Curves = None, regions: Curves = None, refine: Refine = None,
            order: int = 1, *, inner: str = ANNULUS_EDGES[1], outer: str = ANNULUS_EDGES[0],
            verbose: bool = False, mesh_size: SizeField | None = None) -> HoledGeometry:
    """The annulus ``inner_radius < |x - centre| < outer_radius``, its hole meshed.

    Edges: ``outer`` (the outer circle, default "outer") and ``inner`` (the hole's edge,
    default "inner"; also the hole's name in ``holes``). Points may lie in the hole (a
    disclination or dislocation there is a Frank angle or Burgers vector around it).

    Args:
        comm: Communicator of the mesh.
        inner_radius, outer_radius: The radii, ``0 < inner_radius < outer_radius``.
        centre: Centre.
        inner, outer: Names of the two edges.
        h, points, curves, regions, refine, order, verbose, mesh_size: As for :func:`disc`.

    Returns:
        The HoledGeometry (one hole, ``inner``).
    """
    a, b = float(inner_radius), float(outer_radius)
    if comm.bcast(not (0 < a < b and math.isfinite(b)), root=0):
        raise ValueError(f"annulus radii must satisfy 0 < inner_radius < outer_radius, got "
                         f"{inner_radius!r}, {outer_radius!r}")
    c = as_xy(centre, "centre")
    domain = DiscDomain(c, b, (outer,))
    return _build(comm, domain, h, points, curves, regions, refine, order, verbose,
                  {inner: Circle(c, a)}, mesh_size)


for _builder in (rectangle, disc, polygon):
    # Python >= 3.13 dedents docstrings when compiling, a plain string it does not: dedent both
    _builder.__doc__ = (inspect.cleandoc(_builder.__doc__) + "\n"
                        + textwrap.dedent(_BUILDER_ARGS).strip("\n"))


def paper_plate(comm: MPI.Comm, case: str, h: float = 0.1, *, refine: Refine = None,
                order: int = 1, verbose: bool = False,
                mesh_size: SizeField | None = None) -> Geometry:
    """The paper's 2 x 2 plate (origin at a corner) for one of its defect layouts.

    Every case names the points "centre" (1, 1) and the corners "bottom_left", "bottom_right",
    "top_right", "top_left" (for pinning), and the edges bottom, right, top, left.

    Args:
        comm: Communicator of the mesh.
        case: "centre_point" (edge1 and the disclination cases), "line_y1" (edge2: curve
            "line_y1" on Y = 1), "lines_x1_y1" (edge3: curves "line_y1" and "line_x1", crossing
            at the centre) or "loop" (edge4: curve "loop", the circle of unit diameter about
            the centre, bounding region "inside").
        h: Mesh size.
        refine: As for :func:`rectangle`.
        order: Geometry order, 1 or 2.
        verbose: Let gmsh print (rank 0 only).
        mesh_size: As for :func:`rectangle`.

    Returns:
        The Geometry.
    """
    if comm.bcast(case not in PAPER_CASES, root=0):
        raise ValueError(f"unknown paper case {case!r}; cases: {list(PAPER_CASES)}")
    return rectangle(comm, h=h, refine=refine, order=order, verbose=verbose,
                     mesh_size=mesh_size, **paper_inputs(case))
