"""Curves and regions to embed in a plate: :class:`Segment`, :class:`Polyline`, :class:`Circle`.

Plain values (no mesh, no gmsh), checked when made: a named curve of a geometry is one of these
(its mesh facets lie exactly on it), a named region a :class:`Circle` (the disc) or a closed
:class:`Polyline` (the polygon).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Circle", "CurveSpec", "Polyline", "Segment", "as_sequence", "as_xy"]


def as_xy(value: Any, what: str) -> tuple[float, float]:
    """A 2D point as a tuple of two finite floats (a third coordinate must be 0).

    Raises:
        ValueError: Not a point, naming ``what``.
    """
    try:
        xy = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a point (x, y), got {value!r}") from None
    if xy.size == 3 and xy[2] == 0.0:
        xy = xy[:2]
    if xy.size != 2 or not np.all(np.isfinite(xy)):
        raise ValueError(f"{what} must be a point (x, y) with finite coordinates, got {value!r}")
    return (float(xy[0]), float(xy[1]))


def as_sequence(value: Any) -> Sequence:
    """``value`` as a sequence of points (a numpy array becomes a list of its rows).

    Raises:
        ValueError: Not a sequence (a string is not one here).
    """
    if isinstance(value, np.ndarray):
        return list(value)
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ValueError(f"expected a sequence of points, got {value!r}")
    return value


@dataclass(frozen=True)
class Segment:
    """The straight segment from ``start`` to ``end``.

    Args:
        start, end: The end points ``(x, y)`` [l], distinct.

    Example::

        Segment((0.0, 1.0), (2.0, 1.0))   # the paper's line Y = 1 across the 2 x 2 plate
    """

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self):
        object.__setattr__(self, "start", as_xy(self.start, "Segment start"))
        object.__setattr__(self, "end", as_xy(self.end, "Segment end"))
        if self.start == self.end:
            raise ValueError(f"Segment has zero length: start = end = {self.start}")

    @property
    def length(self) -> float:
        """Euclidean length."""
        return math.dist(self.start, self.end)


@dataclass(frozen=True)
class Polyline:
    """The polygonal line through ``vertices``; repeat the first vertex last to close it.

    As a region, the polygon through the vertices (closed automatically).

    Args:
        vertices: At least 2 points ``(x, y)`` [l], consecutive ones distinct.
    """

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self):
        vertices = tuple(
            as_xy(v, f"Polyline vertex {i}") for i, v in enumerate(as_sequence(self.vertices))
        )
        if len(vertices) < 2:
            raise ValueError(f"Polyline needs at least 2 vertices, got {len(vertices)}")
        for i, (a, b) in enumerate(itertools.pairwise(vertices)):
            if a == b:
                raise ValueError(f"Polyline vertices {i} and {i + 1} coincide: {a}")
        object.__setattr__(self, "vertices", vertices)

    @property
    def closed(self) -> bool:
        """Whether the last vertex repeats the first."""
        return len(self.vertices) > 2 and self.vertices[0] == self.vertices[-1]

    @property
    def length(self) -> float:
        """Sum of the segment lengths."""
        return sum(math.dist(a, b) for a, b in itertools.pairwise(self.vertices))


@dataclass(frozen=True)
class Circle:
    """The circle of centre ``centre`` and radius ``radius`` (as a region: the disc).

    Args:
        centre: ``(x, y)`` [l].
        radius: > 0 [l].
    """

    centre: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "centre", as_xy(self.centre, "Circle centre"))
        radius = float(self.radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"Circle radius must be positive, got {self.radius!r}")
        object.__setattr__(self, "radius", radius)

    @property
    def length(self) -> float:
        """Circumference."""
        return 2 * math.pi * self.radius


CurveSpec = Segment | Polyline | Circle
