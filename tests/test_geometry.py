"""The geometry layer: named points are vertices, tagged facets form their curves, gmsh round trips.

Every check is global (reduced over ranks), so the same assertions hold serially and on 2 ranks.
"""

import itertools
import math
import pathlib
import re

from mpi4py import MPI

import gmsh
import numpy as np
import pytest

from fvk_dolfinx import compat
from fvk_dolfinx import geometry as g
from fvk_dolfinx.geometry import Circle, Polyline, Segment

MESHES = pathlib.Path(__file__).resolve().parent.parent / "meshes"
EPS = np.finfo(np.float64).eps


def _sum(comm, value):
    return comm.allreduce(value, op=MPI.SUM)


def _owned_tagged_facets(geo, tag):
    """Global number of facets carrying ``tag`` (each counted by its owner only)."""
    num_owned = geo.mesh.topology.index_map(1).size_local
    local = geo.facet_tags.find(tag)
    return _sum(geo.comm, int(np.count_nonzero(local < num_owned)))


def _vertex_coordinates(mesh):
    """Coordinates of all local (owned and ghost) vertices."""
    c_to_v = mesh.topology.connectivity(2, 0).array.reshape(-1, 3)
    vertex_map = mesh.topology.index_map(0)
    nodes = np.zeros(vertex_map.size_local + vertex_map.num_ghosts, int)
    nodes[c_to_v] = compat.geometry_dofmap(mesh)[:, :3]
    return mesh.geometry.x[nodes]


def _local_vertices_at(mesh, x):
    """Local (owned and ghost) vertex indices whose coordinates equal ``x``."""
    return np.flatnonzero(np.linalg.norm(_vertex_coordinates(mesh) - x, axis=1) == 0.0)


def _summary(geo):
    """Global counts that must not depend on the number of ranks."""
    tdim = geo.mesh.topology.dim
    facets = {n: _owned_tagged_facets(geo, t) for n, t in {**geo.edges, **geo.curves}.items()}
    found = sum(1 for owner, _ in geo.point_vertices.values() if owner >= 0)
    return {
        "cells": geo.mesh.topology.index_map(tdim).size_global,
        "vertices": geo.mesh.topology.index_map(0).size_global,
        "facets": facets,
        "points found": found,
        "names": (geo.regions, geo.edges, geo.curves, list(geo.points)),
    }


# --- named points are vertices ------------------------------------------------------------------


@pytest.mark.parametrize("case", g.PAPER_CASES)
def test_paper_points_are_owned_vertices(comm, case):
    geo = g.paper_plate(comm, case, h=0.25)
    assert set(geo.points) == {"centre", "bottom_left", "bottom_right", "top_right", "top_left"}
    for name, x in geo.points.items():
        assert x.shape == (3,)
        assert all(np.array_equal(x, y) for y in comm.allgather(x)), "points differ between ranks"
        owner, local = geo.vertex(name)
        assert comm.allgather(owner) == [owner] * comm.size
        assert _sum(comm, int(local >= 0)) == 1, f"{name} must be found on exactly one rank"
        if comm.rank == owner:
            assert local < geo.mesh.topology.index_map(0).size_local
            coords = g.owned_vertex_coordinates(geo.mesh)[local]
            assert np.linalg.norm(coords - x) <= 10 * EPS
    assert np.allclose(geo.points["centre"], [1, 1, 0], atol=0)


def test_locate_vertex_misses_a_non_vertex(comm):
    geo = g.rectangle(comm, h=0.5, points={"p": (0.7, 0.3)})
    assert g.locate_vertex(geo.mesh, (0.7, 0.3))[0] == geo.vertex("p")[0] >= 0
    assert g.locate_vertex(geo.mesh, (0.7 + 1e-3, 0.3)) == (-1, -1)

    finer = g.rectangle(comm, h=0.5, points={"p": (0.7, 0.3)}, refine={"p": (0.05, 0.1)})
    mesh = finer.mesh
    mesh.topology.create_connectivity(0, 1)
    x, f_to_v = _vertex_coordinates(mesh), mesh.topology.connectivity(1, 0)
    lengths = [
        np.linalg.norm(np.subtract(*x[f_to_v.links(f)]))
        for v in _local_vertices_at(mesh, finer.points["p"])
        for f in mesh.topology.connectivity(0, 1).links(v)
    ]
    assert _sum(comm, len(lengths)) > 0
    assert comm.allreduce(max(lengths, default=0.0), op=MPI.MAX) < 1.5 * 0.05


# --- tagged facets form their curves --------------------------------------------------------------


def test_curve_and_edge_lengths_are_exact(comm):
    curves = {
        "inside": Segment((0.3, 0.2), (1.7, 1.6)),  # ends inside
        "to_edge": Segment((0.5, 1.5), (2.0, 1.5)),  # ends on the right edge
        "zigzag": Polyline([(0.2, 1.8), (0.6, 1.2), (1.0, 1.8), (1.4, 1.2)]),  # crosses "inside"
        "triangle": Polyline([(1.2, 0.2), (1.8, 0.2), (1.5, 0.6), (1.2, 0.2)]),  # closed
    }
    points = {"p": (0.4, 0.7), "on_edge": (1.3, 0.0), "on_curve": (1.0, 0.9)}
    geo = g.rectangle(comm, h=0.2, curves=curves, points=points)
    assert all(geo.vertex(name)[0] >= 0 for name in points)
    assert list(geo.edges) == list(g.RECTANGLE_EDGES) and list(geo.curves) == list(curves)
    for name, spec in curves.items():
        assert geo.length(name) == pytest.approx(spec.length, rel=50 * EPS, abs=0)
    for name in geo.edges:
        assert geo.length(name) == pytest.approx(2.0, rel=50 * EPS, abs=0)
    assert geo.area() == pytest.approx(4.0, rel=50 * EPS)
    assert _sum(comm, len(geo.boundary_facets())) == sum(
        _owned_tagged_facets(geo, t) for t in geo.edges.values()
    )


def test_polygon_and_disc(comm):
    vertices = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]  # an L
    geo = g.polygon(
        comm,
        vertices,
        h=0.25,
        points={"re-entrant": (1, 1)},
        regions={"patch": Polyline([(0.2, 0.2), (0.8, 0.2), (0.8, 0.8), (0.2, 0.8)])},
    )
    lengths = [2, 1, 1, 1, 1, 2]
    assert list(geo.edges) == [f"edge{i}" for i in range(6)]
    for i, length in enumerate(lengths):
        assert geo.length(f"edge{i}") == pytest.approx(length, rel=50 * EPS)
    assert geo.area("patch") == pytest.approx(0.36, rel=50 * EPS)
    assert geo.area("bulk") == pytest.approx(3 - 0.36, rel=50 * EPS)

    geo = g.disc(comm, centre=(1, 1), radius=1, h=0.2, curves={"cut": Segment((0, 1), (2, 1))})
    assert list(geo.edges) == ["boundary"]
    assert geo.length("cut") == pytest.approx(2.0, rel=50 * EPS)
    # an inscribed polygon of ~2 pi / 0.2 sides: shorter than 2 pi by about (2 pi)^3 / (6 N^2)
    assert 0 < 2 * math.pi - geo.length("boundary") < 0.02


def test_crossing_curves_share_the_crossing_vertex(comm):
    geo = g.paper_plate(comm, "lines_x1_y1", h=0.25)
    mesh = geo.mesh
    mesh.topology.create_connectivity(0, 1)
    v_to_f = mesh.topology.connectivity(0, 1)
    num_owned = mesh.topology.index_map(1).size_local
    values = dict(zip(geo.facet_tags.indices, geo.facet_tags.values, strict=True))
    at_centre = {geo.curve_tag("line_x1"): 0, geo.curve_tag("line_y1"): 0}
    for v in _local_vertices_at(mesh, geo.points["centre"]):
        for f in v_to_f.links(v):
            if f < num_owned and values.get(f) in at_centre:
                at_centre[values[f]] += 1
    # two facets of each line meet at the crossing
    assert {t: _sum(comm, n) for t, n in at_centre.items()} == dict.fromkeys(at_centre, 2)
    assert geo.length("line_x1") == pytest.approx(2.0, rel=50 * EPS)


@pytest.mark.convergence
@pytest.mark.parametrize("order, rate", [(1, 2), (2, 4)])
def test_circle_length_converges(comm, order, rate):
    errors = []
    sizes = (0.2, 0.1, 0.05, 0.025)
    for h in sizes:
        curves = {"loop": Circle((1, 1), 0.5)}
        geo = g.rectangle(comm, h=0.25, curves=curves, refine={"loop": (h, 0.05)}, order=order)
        errors.append(math.pi - geo.length("loop"))
    if order == 1:
        assert all(e > 0 for e in errors), "an inscribed polygon is shorter than the circle"
    rates = [math.log(abs(a / b)) / math.log(2) for a, b in itertools.pairwise(errors)]
    assert all(abs(r - rate) < 0.25 for r in rates), (errors, rates)


# --- parallel runs agree with serial ones ---------------------------------------------------------


@pytest.mark.parametrize("case", ["lines_x1_y1", "loop"])
def test_counts_do_not_depend_on_ranks(comm, case):
    here = _summary(g.paper_plate(comm, case, h=0.2))
    alone = _summary(g.paper_plate(MPI.COMM_SELF, case, h=0.2))
    assert here == alone
    assert here["points found"] == 5


# --- gmsh models and files ----------------------------------------------------------------


def _user_model(groups=True):
    """On rank 0 in an open gmsh session: the unit square, a fold line, a point."""
    gmsh.model.add("user")
    occ = gmsh.model.occ
    square = occ.addRectangle(0, 0, 0, 1, 1)
    fold = occ.addLine(occ.addPoint(0, 0.5, 0), occ.addPoint(1, 0.5, 0))
    point = occ.addPoint(0.25, 0.25, 0)
    occ.fragment([(2, square)], [(1, fold), (0, point)])
    occ.synchronize()
    if groups:
        model = gmsh.model
        eps = 1e-6
        bottom = model.getEntitiesInBoundingBox(-eps, -eps, -eps, 1 + eps, eps, eps, 1)
        boundary = model.getBoundary(model.getEntities(2), combined=True, oriented=False)
        fold_parts = model.getEntitiesInBoundingBox(
            -eps, 0.5 - eps, -eps, 1 + eps, 0.5 + eps, eps, 1
        )
        free = [t for _, t in boundary if (1, t) not in bottom]
        o = model.getEntitiesInBoundingBox(
            0.25 - eps, 0.25 - eps, -eps, 0.25 + eps, 0.25 + eps, eps, 0
        )
        model.addPhysicalGroup(2, [t for _, t in model.getEntities(2)], 11, name="plate")
        model.addPhysicalGroup(1, [t for _, t in bottom], 21, name="clamped")
        model.addPhysicalGroup(1, free, 22, name="free")
        model.addPhysicalGroup(1, [t for _, t in fold_parts], 31, name="fold")
        model.addPhysicalGroup(0, [t for _, t in o], 41, name="o")
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.1)
    gmsh.model.mesh.generate(2)


def _write_user_msh(comm, path, groups=True):
    if comm.rank == 0:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.option.setNumber("Mesh.SaveAll", 0 if groups else 1)
            _user_model(groups)
            gmsh.write(str(path))
        finally:
            gmsh.finalize()
    comm.barrier()


def _check_user_geometry(geo):
    assert geo.regions == {"plate": 11}
    assert geo.edges == {"clamped": 21, "free": 22}
    assert geo.curves == {"fold": 31}
    assert list(geo.points) == ["o"] and np.array_equal(geo.points["o"], [0.25, 0.25, 0])
    assert geo.vertex("o")[0] >= 0
    assert geo.length("fold") == pytest.approx(1.0, rel=50 * EPS)
    assert geo.length("clamped") == pytest.approx(1.0, rel=50 * EPS)
    assert geo.length("free") == pytest.approx(3.0, rel=50 * EPS)
    assert geo.area("plate") == pytest.approx(1.0, rel=50 * EPS)


def test_msh_round_trip(comm, mpi_tmp_path):
    path = mpi_tmp_path / "user.msh"
    _write_user_msh(comm, path)
    from_file = g.from_gmsh(comm, path, require=["plate", "fold", "o"])
    _check_user_geometry(from_file)

    # the same model handed over live: the caller's gmsh session stays open
    if comm.rank == 0:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        _user_model()
    try:
        live = g.from_gmsh(comm, gmsh.model if comm.rank == 0 else None)
        g.rectangle(comm, h=0.5)  # a builder inside the caller's session leaves it as it was
        if comm.rank == 0:
            assert gmsh.isInitialized() and gmsh.model.getCurrent() == "user"
            assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 0.1
    finally:
        if comm.rank == 0:
            gmsh.finalize()
    _check_user_geometry(live)
    assert _summary(live) == _summary(from_file)


@pytest.mark.parametrize("case", g.PAPER_CASES)
def test_geo_files_match_paper_plate(comm, case):
    geo = g.from_gmsh(comm, MESHES / f"square_{case}.geo")
    ref = g.paper_plate(comm, case, h=0.1)
    assert (geo.regions, geo.edges, geo.curves) == (ref.regions, ref.edges, ref.curves)
    assert {n: x.tolist() for n, x in geo.points.items()} == {
        n: x.tolist() for n, x in ref.points.items()
    }
    for name in [*geo.edges, *geo.curves]:
        assert geo.length(name) == pytest.approx(ref.length(name), rel=1e-12)
    for name in geo.regions:
        assert geo.area(name) == pytest.approx(ref.area(name), rel=1e-12)


# --- bad input: a ValueError on every rank, naming the culprit ------------------------------


def _no_physical_surface(comm):
    if comm.rank == 0:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        _user_model(groups=False)
    try:
        g.from_gmsh(comm, gmsh.model if comm.rank == 0 else None)
    finally:
        if comm.rank == 0:
            gmsh.finalize()


def _square(**kw):
    return lambda comm: g.rectangle(comm, h=kw.pop("h", 0.5), **kw)


BAD_INPUT = {
    "point outside": (_square(points={"p": (3, 3)}), "point 'p' at (3.0, 3.0) is outside"),
    "point on no plate": (_square(points={"p": (-1e-3, 1)}), "'p' at (-0.001, 1.0)"),
    "zero h": (_square(h=0), "h must be a positive number, got 0"),
    "negative h": (_square(h=-0.1), "got -0.1"),
    "unknown refine name": (_square(refine={"nowhere": (0.1, 0.1)}), "unknown name 'nowhere'"),
    "bad refine value": (_square(points={"p": (1, 1)}, refine={"p": (0, 0.1)}), "refine['p']"),
    "edge name reused": (_square(points={"bottom": (1, 1)}), "name 'bottom' is used twice"),
    "name reused": (
        _square(points={"a": (1, 1)}, curves={"a": Segment((0, 0.5), (1, 0.5))}),
        "name 'a' is used twice",
    ),
    "bulk reused": (_square(regions={"bulk": Circle((1, 1), 0.2)}), "name 'bulk'"),
    "curve outside": (_square(curves={"c": Segment((3, 3), (4, 4))}), "curve 'c' = Segment"),
    "curve leaving": (_square(curves={"c": Segment((1, 1), (3, 1))}), "not inside the domain"),
    "curve on the boundary": (
        _square(curves={"c": Segment((0.5, 0), (1.5, 0))}),
        "runs along the boundary edge 'bottom'",
    ),
    "curves overlapping": (
        _square(curves={"a": Segment((0.2, 1), (1.2, 1)), "b": Segment((0.8, 1), (1.8, 1))}),
        "curves 'a' and 'b' overlap",
    ),
    "region outside": (_square(regions={"r": Circle((2, 2), 0.5)}), "region 'r' = Circle"),
    "regions overlapping": (
        _square(regions={"r": Circle((1, 1), 0.5), "s": Circle((1.4, 1), 0.3)}),
        "regions 'r' and 's' overlap",
    ),
    "not a curve": (_square(curves={"c": [(0, 0), (1, 1)]}), "curve 'c' must be a Segment"),
    "bad order": (_square(order=3), "order must be 1 or 2, got 3"),
    "bad polygon": (lambda comm: g.polygon(comm, [(0, 0), (1, 0)]), "polygon needs >= 3"),
    "bad case": (lambda comm: g.paper_plate(comm, "edge9"), "unknown paper case 'edge9'"),
    "no physical surface": (_no_physical_surface, "no physical surface"),
    "missing file": (lambda comm: g.from_gmsh(comm, "no/such.msh"), "'no/such.msh' does not exist"),
}


@pytest.mark.parametrize("name", BAD_INPUT)
def test_bad_input_raises_on_every_rank(comm, name):
    build, message = BAD_INPUT[name]
    with pytest.raises(ValueError, match=re.escape(message)):
        build(comm)


def test_msh_without_the_named_groups(comm, mpi_tmp_path):
    path = mpi_tmp_path / "user.msh"
    _write_user_msh(comm, path)
    with pytest.raises(ValueError, match=r"named groups \['crease'\] not found"):
        g.from_gmsh(comm, path, require=["fold", "crease"])
    bare = mpi_tmp_path / "bare.msh"
    _write_user_msh(comm, bare, groups=False)
    with pytest.raises(ValueError, match="no physical surface"):
        g.from_gmsh(comm, bare)


def test_unknown_names_list_the_known_ones(comm):
    geo = g.paper_plate(comm, "line_y1", h=0.5)
    message = "unknown curve 'fold'; known curves: ['line_y1']"
    with pytest.raises(KeyError, match=re.escape(message)):
        geo.curve_tag("fold")
    with pytest.raises(ValueError, match="'line_y1' is a curve"):
        geo.edge_tag("line_y1")
    with pytest.raises(KeyError, match="known regions: \\['bulk'\\]"):
        geo.region_tag("inside")
    with pytest.raises(KeyError, match="unknown point 'o'"):
        geo.vertex("o")
    assert len(geo.boundary_facets(["bottom", "top"])) == len(geo.boundary_facets("bottom")) + len(
        geo.boundary_facets("top")
    )


@pytest.mark.no_mpi
def test_curve_specs_validate_themselves():
    with pytest.raises(ValueError, match="zero length"):
        Segment((1, 1), (1, 1))
    with pytest.raises(ValueError, match="radius must be positive, got -1"):
        Circle((0, 0), -1)
    with pytest.raises(ValueError, match="at least 2 vertices"):
        Polyline([(0, 0)])
    with pytest.raises(ValueError, match="Segment end"):
        Segment((0, 0), (1, 2, 3))
