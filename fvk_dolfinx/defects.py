"""Defects and metric anomalies, named in the paper's terms (SPEC §4).

Each source is a small frozen dataclass. A :class:`~fvk_dolfinx.plate.FvKPlate` asks it for
its contribution through four optional hooks, all evaluated at unit *load* and scaled by the
plate's strength parameter ``lam`` (``plate.strength``, one number for the whole list, which is
what continuation varies):

- ``energy(plate)``: a UFL form added to Pi (it writes ``plate.strength`` itself, since some
  sources are quadratic in it);
- ``point_terms(plate)``: Dirac terms ``c v(o) + g . grad v(o)`` on the deflection or the
  Airy function, linear in the strength;
- ``psi_source(plate)``: the right-hand side ``f`` of ``Lap psi = f`` (psi = 0 on the
  boundary) for screw dislocations and twist disclinations;
- ``reference_shape(plate)``: a shallow-shell reference shape ``w0``.

Sites are a geometry's point names or coordinates ``(x, y)``; curves and regions are names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import ufl

__all__ = [
    "BendingGrowth",
    "Defect",
    "DisclinationDensity",
    "DislocationLine",
    "DislocationLoop",
    "EdgeDislocation",
    "FoldLine",
    "PlasticDensities",
    "PointTerm",
    "ReferenceShape",
    "ScrewDislocation",
    "StretchingGrowth",
    "TwistDisclination",
    "WedgeDisclination",
]


@dataclass(frozen=True)
class PointTerm:
    """A Dirac term ``value * v(point) + gradient . grad v(point)`` of the energy.

    ``field`` is "airy" or "deflection": the field whose test functions it acts on.
    """

    field: str
    point: np.ndarray
    value: float = 0.0
    gradient: tuple[float, float] = (0.0, 0.0)


def _finite(name: str, value: float, owner: str) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value)):
        raise ValueError(f"{owner}: {name} = {value!r} is not allowed; it must be a finite number")
    return float(value)


def _vector(name: str, value, owner: str) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}: {name} = {value!r} is not allowed; it must be a finite "
                         "2-vector")
    return float(arr[0]), float(arr[1])


class Defect:
    """Base class: every hook contributes nothing."""

    def energy(self, plate) -> Any:
        return None

    def point_terms(self, plate) -> list[PointTerm]:
        return []

    def psi_source(self, plate) -> Any:
        return None

    def reference_shape(self, plate) -> Any:
        return None


def _field(value, plate):
    """A number, a UFL expression, or a callable ``x -> UFL`` of the SpatialCoordinate."""
    if isinstance(value, int | float):
        return plate.constant(value)  # a Constant: no recompilation for another value
    if callable(value) and not isinstance(value, ufl.core.expr.Expr):
        return value(plate.x)
    return value


@dataclass(frozen=True)
class WedgeDisclination(Defect):
    """Wedge disclination ``Theta = angle * delta_o`` at a site.

    The paper's hexagonal-lattice disclinations have ``angle = s pi/3``: ``s = +1`` (Theta > 0,
    a "negative" disclination) buckles into a saddle, ``s = -1`` into a cone.
    Energy term: ``-angle * Phi(o)``.
    """

    site: Any
    angle: float

    def __post_init__(self):
        _finite("angle", self.angle, "WedgeDisclination")

    def point_terms(self, plate):
        return [PointTerm("airy", plate.site(self.site), value=-self.angle)]


@dataclass(frozen=True)
class DisclinationDensity(Defect):
    """A continuous wedge-disclination density ``Theta`` (number, UFL expression or callable).

    Energy term ``-int Theta Phi`` (Firstvk-discl); screened exactly by a stretching growth
    with ``Lap Q = -Theta``.
    """

    density: Any
    region: str | None = None

    def energy(self, plate):
        return -plate.strength * _field(self.density, plate) * plate.airy * plate.dx(self.region)


@dataclass(frozen=True)
class EdgeDislocation(Defect):
    """Edge dislocation, line normal to the sheet, Burgers vector ``burgers = b m`` at a site.

    ``J^a = b m^a delta_o``; energy term
    ``<2 e_ab J^a_,b, Phi> = -2b (m1 d_2 Phi - m2 d_1 Phi)(o)``.
    The paper's first example has ``burgers = (b, 0)``.
    """

    site: Any
    burgers: tuple[float, float]

    def __post_init__(self):
        object.__setattr__(self, "burgers", _vector("burgers", self.burgers, "EdgeDislocation"))

    def point_terms(self, plate):
        b1, b2 = self.burgers
        return [PointTerm("airy", plate.site(self.site), gradient=(2.0 * b2, -2.0 * b1))]


@dataclass(frozen=True)
class FoldLine(Defect):
    """A prescribed slope jump ``slope_jump`` of the deflection across a tagged curve.

    Crossing the curve along its normal m, ``d_m w`` jumps by ``slope_jump`` (> 0: a valley,
    < 0: a ridge, seen from +z). The CIP facet terms on the curve use ``[[d_n w]] - k`` with
    ``k = -slope_jump`` (SPEC §4).
    """

    curve: str
    slope_jump: float

    def __post_init__(self):
        _finite("slope_jump", self.slope_jump, type(self).__name__)

    def energy(self, plate):
        return plate.fold_energy(self.curve, -plate.constant(self.slope_jump) * plate.strength)


class DislocationLine(FoldLine):
    """In-plane edge dislocation line ``alpha = delta_L t (x) b`` (Burgers vector b ⊥ t, in-plane).

    The paper's ``alpha12 = b delta_L`` on Y = 1 is ``tangent = (1, 0), burgers = (0, b)``; its
    ``alpha21 = -b delta_L'`` on X = 1 is ``tangent = (0, 1), burgers = (-b, 0)``. Either gives a
    plastic curvature ``2 (t x b).e3 delta_L m (x) m``: a slope jump ``2 (t1 b2 - t2 b1)``.
    """

    def __init__(self, curve: str, burgers, tangent):
        b = np.array(_vector("burgers", burgers, "DislocationLine"))
        t = np.array(_vector("tangent", tangent, "DislocationLine"))
        if np.linalg.norm(t) == 0:
            raise ValueError("DislocationLine: tangent = (0, 0) is not allowed")
        t = t / np.linalg.norm(t)
        if abs(b @ t) > 1e-12 * max(1.0, np.linalg.norm(b)):
            raise ValueError(f"DislocationLine: burgers = {tuple(b)} is not perpendicular to "
                             f"tangent = {tuple(t)}; an in-plane edge dislocation line needs b ⊥ t")
        super().__init__(curve, 2.0 * float(t[0] * b[1] - t[1] * b[0]))


class DislocationLoop(FoldLine):
    """Edge dislocation loop ``alpha = b delta_C e_theta (x) e_r`` on a closed curve.

    With the paper's ``e_theta = sin(th) e1 - cos(th) e2`` this is a slope jump ``2b`` outward
    (``d_r w`` grows by 2b crossing the loop from inside).
    """

    def __init__(self, curve: str, b: float):
        super().__init__(curve, 2.0 * _finite("b", b, "DislocationLoop"))


@dataclass(frozen=True)
class StretchingGrowth(Defect):
    """Isotropic stretching growth (or point-defect density) ``q0 = Q I`` given by ``Lap Q``.

    ``laplacian``: Lap Q as a number, a UFL expression or a callable of x; on a named
    region or everywhere. Energy term ``-int Lap Q Phi``.
    """

    laplacian: Any
    region: str | None = None

    def energy(self, plate):
        return -plate.strength * _field(self.laplacian, plate) * plate.airy * plate.dx(self.region)


@dataclass(frozen=True)
class BendingGrowth(Defect):
    """Isotropic bending growth ``Lambda_p = -P I`` given by ``Lap P``.

    Energy term ``+D (1 + nu) int Lap P w`` (Secvk-discl: ``-D(1+nu) Lap P`` on the right).
    """

    laplacian: Any
    region: str | None = None

    def energy(self, plate):
        g = _field(self.laplacian, plate)
        w = plate.deflection
        return plate.strength * plate.D * (1 + plate.nu) * g * w * plate.dx(self.region)


@dataclass(frozen=True)
class PlasticDensities(Defect):
    """General continuous sources: ``lambda_p`` (first equation) and ``Omega_p`` (second).

    Energy terms ``-int lambda_p Phi + D int Omega_p w`` (SPEC §2). Numbers, UFL expressions
    or callables of x.
    """

    lambda_p: Any = None
    Omega_p: Any = None
    region: str | None = None

    def energy(self, plate):
        terms = []
        dx = plate.dx(self.region)
        if self.lambda_p is not None:
            terms.append(-_field(self.lambda_p, plate) * plate.airy * dx)
        if self.Omega_p is not None:
            terms.append(plate.D * _field(self.Omega_p, plate) * plate.deflection * dx)
        return plate.strength * sum(terms) if terms else None


@dataclass(frozen=True)
class ScrewDislocation(Defect):
    """Screw dislocation ``J = b delta_o`` (line and Burgers vector normal to the sheet).

    A point J makes psi (``Lap psi = 2J``) logarithmic and ``[psi, psi]`` non-integrable, so
    the core is spread as a Gaussian ``J = b/(pi r_c^2) exp(-|x - o|^2 / r_c^2)`` of total
    strength b; ``core_radius`` r_c must be resolved by the mesh near the site.
    """

    site: Any
    b: float
    core_radius: float = 0.05

    def __post_init__(self):
        _finite("b", self.b, "ScrewDislocation")
        if not self.core_radius > 0:
            raise ValueError(f"ScrewDislocation: core_radius = {self.core_radius!r} must be > 0")

    def psi_source(self, plate):
        o = [plate.constant(c) for c in plate.site(self.site)[:2]]
        r2 = (plate.x[0] - o[0]) ** 2 + (plate.x[1] - o[1]) ** 2
        rc2 = self.core_radius**2
        return plate.constant(2.0 * self.b / (math.pi * rc2)) * ufl.exp(-r2 / plate.constant(rc2))


@dataclass(frozen=True)
class TwistDisclination(Defect):
    """Twist disclination density ``vartheta`` (a number, UFL expression or callable of x).

    ``Lap psi = 2 vartheta`` and the energy term ``-<vartheta^2, Phi>`` (Firstvk-discl).
    """

    density: Any
    region: str | None = None

    def psi_source(self, plate):
        return 2.0 * _field(self.density, plate)

    def energy(self, plate):
        theta = _field(self.density, plate)
        return -(plate.strength**2) * theta**2 * plate.airy * plate.dx(self.region)


@dataclass(frozen=True)
class ReferenceShape(Defect):
    """Shallow-shell reference shape ``w0`` (a UFL expression, callable of x, or Function).

    The bending energy is that of ``w - w0`` and the coupling gains
    ``-1/2 int cof(Hess Phi) grad w0 . grad w0``; scaled as ``lam * w0``.
    """

    w0: Any

    def reference_shape(self, plate):
        return _field(self.w0, plate)
