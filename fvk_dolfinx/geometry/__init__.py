"""Plates with named, gmsh-tagged subdomains: where the defects and the boundary conditions live.

Every builder returns a :class:`Geometry`, the mesh with its named regions (cells), boundary
edges and interior curves (facets) and points (vertices):

* :func:`rectangle`, :func:`disc`, :func:`polygon` and the paper's plates :func:`paper_plate`
  (gmsh, :mod:`~fvk_dolfinx.geometry.meshing`);
* :func:`annulus` and ``holes=`` of the builders and of :func:`from_gmsh`: plates with meshed
  holes, a :class:`HoledGeometry` (:mod:`~fvk_dolfinx.geometry.holes`);
* :func:`from_gmsh`: a user's gmsh model or ``.msh`` / ``.geo`` file
  (:mod:`~fvk_dolfinx.geometry.gmsh_model`);
* :func:`refine_geometry`: a Geometry refined, names and tags kept
  (:mod:`~fvk_dolfinx.geometry.refine`); :func:`size_field`: a size field from one mesh, for
  a builder's ``mesh_size`` (remeshing the same domain to a predicted size).

The modules, lowest first: :mod:`~fvk_dolfinx.geometry.curves` (Segment, Polyline, Circle),
:mod:`~fvk_dolfinx.geometry.domain` (the shape maths without a mesh, shared with the case
validator), :mod:`~fvk_dolfinx.geometry.geometry` (Geometry, locate_vertex), then the gmsh
readers and builders, and refinement (:mod:`~fvk_dolfinx.geometry.refine`).
"""

from fvk_dolfinx.geometry.curves import Circle, CurveSpec, Polyline, Segment
from fvk_dolfinx.geometry.domain import PAPER_CASES, PAPER_POINTS, RECTANGLE_EDGES
from fvk_dolfinx.geometry.geometry import (
    Geometry,
    UnknownNameError,
    boundary_distance,
    locate_vertex,
    owned_vertex_coordinates,
)
from fvk_dolfinx.geometry.gmsh_model import from_gmsh
from fvk_dolfinx.geometry.holes import Hole, HoledGeometry, UnmeshedHoleError, declare_holes
from fvk_dolfinx.geometry.meshing import (
    SizeField,
    annulus,
    disc,
    paper_plate,
    polygon,
    rectangle,
)
from fvk_dolfinx.geometry.refine import circle_projection, refine_geometry, size_field

__all__ = [
    "PAPER_CASES",
    "PAPER_POINTS",
    "RECTANGLE_EDGES",
    "Circle",
    "CurveSpec",
    "Geometry",
    "Hole",
    "HoledGeometry",
    "Polyline",
    "Segment",
    "SizeField",
    "UnknownNameError",
    "UnmeshedHoleError",
    "annulus",
    "boundary_distance",
    "circle_projection",
    "declare_holes",
    "disc",
    "from_gmsh",
    "locate_vertex",
    "owned_vertex_coordinates",
    "paper_plate",
    "polygon",
    "rectangle",
    "refine_geometry",
    "size_field",
]
