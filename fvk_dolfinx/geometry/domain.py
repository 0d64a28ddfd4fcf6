"""The plate's domain as pure shape maths, without a mesh: area, diameter, edge lengths, signed
distance to the boundary, inside test, the edge nearest to a boundary point.

One model of each shape, shared by the gmsh builders (:mod:`fvk_dolfinx.geometry.meshing`, which
name the boundary curves by :meth:`edge_of`) and the case validator (:mod:`fvk_dolfinx.cases`,
which checks sites and pins and estimates the cell count before any meshing). Also the names
and layouts the builders share: the edges of a rectangle and of a disc, the paper's plates, the
grading of refined zones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fvk_dolfinx.geometry.curves import Circle, Segment
from fvk_dolfinx.utils import point_segment_distances

__all__ = [
    "ANNULUS_EDGES",
    "BOUNDARY_TOL",
    "BULK",
    "DISC_EDGE",
    "GRADING",
    "PAPER_CASES",
    "PAPER_POINTS",
    "RECTANGLE_EDGES",
    "DiscDomain",
    "Domain",
    "PolygonDomain",
    "RectangleDomain",
    "boundary_tol",
    "inside",
    "paper_inputs",
    "rectangle_domain",
]

BULK = "bulk"  # the region of the cells in no named region
RECTANGLE_EDGES = ("bottom", "right", "top", "left")
DISC_EDGE = "boundary"
ANNULUS_EDGES = ("outer", "inner")  # the annulus's edges: the outer circle, the hole's edge
GRADING = 2.0  # width of the size transition of a refined zone, per unit of size difference
BOUNDARY_TOL = 1e-8  # relative to the domain's diameter: closer to the boundary is "on" it

PAPER_CASES = ("centre_point", "line_y1", "lines_x1_y1", "loop")
PAPER_POINTS = {
    "centre": (1.0, 1.0),
    "bottom_left": (0.0, 0.0),
    "bottom_right": (2.0, 0.0),
    "top_right": (2.0, 2.0),
    "top_left": (0.0, 2.0),
}


def paper_inputs(case: str) -> dict:
    """The named points, curves and regions of one of the paper's 2 x 2 plates (see
    :func:`fvk_dolfinx.geometry.paper_plate`), as keyword arguments of ``rectangle``."""
    line_y1 = Segment((0.0, 1.0), (2.0, 1.0))
    line_x1 = Segment((1.0, 0.0), (1.0, 2.0))
    loop = Circle((1.0, 1.0), 0.5)
    points = dict(PAPER_POINTS)
    return {
        "centre_point": {"points": points},
        "line_y1": {"points": points, "curves": {"line_y1": line_y1}},
        "lines_x1_y1": {"points": points, "curves": {"line_y1": line_y1, "line_x1": line_x1}},
        "loop": {"points": points, "curves": {"loop": loop}, "regions": {"inside": loop}},
    }[case]


@dataclass(frozen=True)
class PolygonDomain:
    """A simple polygon with one named edge per side (edge i from vertex i to i + 1).

    Attributes:
        vertices: The corners, in order (either orientation), the first not repeated.
        edge_names: One name per side.
    """

    vertices: tuple[tuple[float, float], ...]
    edge_names: tuple[str, ...]

    @property
    def sides(self) -> np.ndarray:
        """The sides as segments, (n, 2, 2)."""
        v = np.asarray(self.vertices, dtype=float)
        return np.stack([v, np.roll(v, -1, axis=0)], axis=1)

    @property
    def area(self) -> float:
        """The enclosed area (shoelace formula)."""
        v = np.asarray(self.vertices, dtype=float)
        return 0.5 * abs(float(np.dot(v[:, 0], np.roll(v[:, 1], -1))
                               - np.dot(v[:, 1], np.roll(v[:, 0], -1))))

    @property
    def diameter(self) -> float:
        """The largest distance between two vertices."""
        v = np.asarray(self.vertices, dtype=float)
        return float(np.max(np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)))

    def edge_lengths(self) -> dict[str, float]:
        """Edge name -> length."""
        lengths = np.linalg.norm(self.sides[:, 1] - self.sides[:, 0], axis=1)
        return dict(zip(self.edge_names, map(float, lengths), strict=True))

    def signed_distance(self, xy: Sequence[float]) -> float:
        """Distance from ``xy`` to the boundary: > 0 inside, < 0 outside."""
        x, y = float(xy[0]), float(xy[1])
        d = float(np.min(point_segment_distances([(x, y)], self.sides)))
        # even-odd rule: a ray to +x crosses the boundary an odd number of times from inside
        crossings = 0
        for (ax, ay), (bx, by) in self.sides:
            if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
                crossings += 1
        return d if crossings % 2 else -d

    def edge_of(self, x: Sequence[float]) -> str:
        """Name of the side nearest to the point ``x`` (a point of a boundary curve)."""
        return self.edge_names[int(np.argmin(point_segment_distances([x[:2]], self.sides)))]

    def describe(self) -> str:
        """The shape in words, for messages."""
        return f"the polygon {[list(v) for v in self.vertices]}"


@dataclass(frozen=True)
class RectangleDomain(PolygonDomain):
    """An axis-aligned rectangle, edges bottom, right, top, left (:func:`rectangle_domain`)."""

    def describe(self) -> str:
        """The shape in words, for messages."""
        (x0, y0), _, (x1, y1), _ = self.vertices
        return f"the rectangle [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]"


def rectangle_domain(corner: Sequence[float], size: Sequence[float]) -> RectangleDomain:
    """The rectangle ``corner + [0, size[0]] x [0, size[1]]``."""
    (x0, y0), (w, h) = (float(corner[0]), float(corner[1])), (float(size[0]), float(size[1]))
    vertices = ((x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h))
    return RectangleDomain(vertices, RECTANGLE_EDGES)


@dataclass(frozen=True)
class DiscDomain:
    """The disc of centre ``centre`` and radius ``radius``; its edge is named "boundary"."""

    centre: tuple[float, float]
    radius: float
    edge_names: tuple[str, ...] = (DISC_EDGE,)

    @property
    def area(self) -> float:
        """pi r^2."""
        return math.pi * self.radius**2

    @property
    def diameter(self) -> float:
        """2 r."""
        return 2.0 * self.radius

    def edge_lengths(self) -> dict[str, float]:
        """Edge name -> length (the circumference)."""
        return {self.edge_names[0]: 2.0 * math.pi * self.radius}

    def signed_distance(self, xy: Sequence[float]) -> float:
        """Distance from ``xy`` to the circle: > 0 inside, < 0 outside."""
        return self.radius - math.hypot(float(xy[0]) - self.centre[0],
                                        float(xy[1]) - self.centre[1])

    def edge_of(self, x: Sequence[float]) -> str:
        """The one edge ("boundary", or the name given: the annulus's "outer")."""
        return self.edge_names[0]

    def describe(self) -> str:
        """The shape in words, for messages."""
        (cx, cy), r = self.centre, self.radius
        return f"the disc of radius {r:g} about ({cx:g}, {cy:g})"


Domain = PolygonDomain | DiscDomain


def boundary_tol(domain: Domain | None) -> float:
    """Distances to the boundary below this are round-off (gmsh merges points closer than
    about 1e-8 of the model size): a point that close is on the boundary."""
    return BOUNDARY_TOL * (domain.diameter if domain is not None else 1.0)


def inside(domain: Domain | None, xy: Sequence[float]) -> bool:
    """Inside the domain or on its boundary, up to :func:`boundary_tol` (True when the shape is
    not known, ``domain`` None: a mesh file before it is read)."""
    return domain is None or domain.signed_distance(xy) >= -boundary_tol(domain)
