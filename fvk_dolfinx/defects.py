"""Defects and metric anomalies, named in the paper's terms (docs/theory.md, "How each defect
enters").

Each source is a small dataclass (frozen, except the sites of point defects). A
:class:`~fvk_dolfinx.plate.FvKPlate` asks it for its contribution through four optional
hooks, all evaluated at unit *load* and scaled by the plate's strength parameter ``lam``
(``plate.strength``, one number for the whole list, which is what continuation varies):

- ``energy(plate)``: a UFL form added to Pi (it writes ``plate.strength`` itself, since some
  sources are quadratic in it);
- ``point_terms(plate)``: Dirac terms ``c v(o) + g . grad v(o)`` on the deflection or the
  Airy function, linear in the strength;
- ``psi_source(plate)``: the right-hand side ``f`` of ``Lap psi = f`` (psi = 0 on the
  boundary) for screw dislocations and twist disclinations;
- ``reference_shape(plate)``: a shallow-shell reference shape ``w0``.

Sites are a geometry's point names or coordinates ``(x, y)``; curves and regions are names.
Point defects (:class:`WedgeDisclination`, :class:`EdgeDislocation`) take an optional
``core_radius``: the Dirac becomes the Gaussian :func:`core_kernel`, and the energies then
converge under mesh refinement (docs/derivations/cores.md).
"""

from __future__ import annotations

import math
import warnings
import weakref
from dataclasses import dataclass, field
from typing import Any

from mpi4py import MPI

import dolfinx
import numpy as np
import ufl

from fvk_dolfinx.core_field import CoreField
from fvk_dolfinx.utils import point_segment_distances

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
    "core_kernel",
    "cored_dipole_interaction",
    "cored_disclination_energy",
    "cored_dislocation_energy",
    "core_refinement",
    "energy_mesh_dependence",
    "plate_cores",
    "CORE_FORCE_EXCLUSION",
    "FORCE_CLEARANCE",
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


def _airy_source_energy(plate, source, region, holes=False):
    """``-lam int source Phi`` over a region: a source of the compatibility equation (over the
    sheet, and its holes too with ``holes``: fvk_dolfinx.holes)."""
    dx = plate.dx(region, holes=True) if holes else plate.dx(region)
    return -plate.strength * _field(source, plate) * plate.airy * dx


# --- finite cores ---------------------------------------------------------------------------
# The kernel must be sampled well: quadrature of degree 2 k + CORE_QUADRATURE_EXTRA on cells no
# larger than r_c / CORE_CELLS_PER_RADIUS near the site (docs/derivations/cores.md, measured).
CORE_QUADRATURE_EXTRA = 4
CORE_CELLS_PER_RADIUS = 4.0
CORE_REFINE_EXTENT = 2.5  # the refined zone: within 2.5 r_c (the kernel's charge beyond: 2e-3)
CORE_MASS_TOL = 1e-3  # refuse a core that loses more of its charge (boundary or quadrature)
# The configurational force (analysis/forces.py) integrates over an annulus outside 4 r_c (the
# kernel's charge beyond: exp(-16)); with two cells more (of r_c/4 near a core) and one clear,
# a cored defect needs about FORCE_CLEARANCE r_c to the boundary (a warning when built closer).
CORE_FORCE_EXCLUSION = 4.0
FORCE_CLEARANCE = 5.0


def core_kernel(x, site, core_radius):
    """The Gaussian core ``g_rc(x - o) = exp(-|x - o|^2 / r_c^2) / (pi r_c^2)``, ``int g = 1``.

    Args:
        x: the SpatialCoordinate.
        site: the centre o (a 2-vector Constant, or numbers).
        core_radius: r_c (a Constant or a number).

    Its second moment is ``int |x|^2 g = r_c^2``; 99.8% of its charge lies within 2.5 r_c.
    A Gaussian keeps the flat energies in closed form (docs/derivations/cores.md) and is
    smooth, so that quadrature converges fast on cells of size ~ r_c / 4.
    """
    r2 = (x[0] - site[0]) ** 2 + (x[1] - site[1]) ** 2
    return ufl.exp(-r2 / core_radius**2) / (math.pi * core_radius**2)


def _named_sites(defects) -> dict[str, float]:
    out: dict[str, float] = {}
    for d in defects:
        rc = getattr(d, "core_radius", None)
        if rc is not None and isinstance(getattr(d, "site", None), str):
            out[d.site] = min(rc, out.get(d.site, rc))
    return out


def core_refinement(defects, refine=None, cells_per_radius: float = CORE_CELLS_PER_RADIUS,
                    extent: float = CORE_REFINE_EXTENT) -> dict[str, tuple[float, float]]:
    """A geometry's ``refine`` table that resolves the cores of the defects at named sites.

    Size ``r_c / cells_per_radius`` within ``extent * r_c`` of each named site of a cored
    defect (then graded to h), merged with ``refine`` (the finer size and the larger radius
    win). Sites given as coordinates are not mesh points: refine around them yourself.
    """
    out = {k: tuple(v) for k, v in dict(refine or {}).items()}
    for name, rc in _named_sites(defects).items():
        h_local, radius = rc / cells_per_radius, extent * rc
        if name in out:
            h_local, radius = min(h_local, out[name][0]), max(radius, out[name][1])
        out[name] = (h_local, radius)
    return out


def energy_mesh_dependence(defects) -> str | None:
    """Why the energies of a plate with these defects depend on the mesh (None: they do not).

    A Dirac edge dislocation's stretching energy grows like ``(E c^2/8 pi) ln(1/h)``
    (measured: 0.94 to 1.10 times that per halving of h, flat and buckled); a ``core_radius``
    makes it converge. A Dirac wedge disclination's energies are finite in FvK theory (flat:
    ``E Om^2 R^2 / 32 pi``; a buckled cone stays flat at its tip, where bending would cost
    more than stretching), and converge without a core.
    """
    reasons = [f"Dirac edge dislocation at {d.site!r}: the stretching energy grows like "
               "(E c^2/8 pi) ln(1/h); set core_radius to converge"
               for d in defects if isinstance(d, EdgeDislocation) and d.core_radius is None]
    return "; ".join(reasons) or None


def core_resolution(plate, site: np.ndarray, core_radius: float) -> float:
    """Largest diameter of the cells near a core (collective): those within 2 r_c of the site,
    or touching that disc, or containing the site."""
    msh = plate.mesh
    tdim = msh.topology.dim
    cells = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
    diam = msh.h(tdim, cells)
    mid = dolfinx.mesh.compute_midpoints(msh, tdim, cells)
    dist = np.hypot(mid[:, 0] - site[0], mid[:, 1] - site[1])
    near = dist < 2.0 * core_radius + diam
    local = float(diam[near].max()) if np.any(near) else 0.0
    return plate.comm.allreduce(local, op=MPI.MAX)


_FIELDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def plate_cores(plate) -> CoreField | None:
    """The plate's :class:`~fvk_dolfinx.core_field.CoreField`: all its cored point defects as
    one source field (made, filled and checked at the first call, collective), or None if it
    has none."""
    if plate not in _FIELDS:
        cored = [d for d in plate.defects
                 if isinstance(d, _CoredPoint) and d.core_radius is not None]
        field = None
        if cored:
            field = CoreField(plate, cored, 2 * plate.degree + CORE_QUADRATURE_EXTRA)
            _check_cores(plate, field, range(len(cored)), stacklevel=6)  # the FvKPlate(...)
            for d in {id(d): d for d in cored}.values():  # each once (it may be listed twice)
                d._link(plate, field)
        _FIELDS[plate] = field
    return _FIELDS[plate]


def _check_cores(plate, field: CoreField, indices, stacklevel=2):
    """Refuse a mesh that cannot resolve a core, or a core cut by the boundary (collective;
    the field's sites must already be those checked)."""
    indices = list(indices)
    h_near = field.resolution(indices)
    masses = field.masses(indices)
    chords = plate.boundary_chords()[0]
    for k, h, mass in zip(indices, h_near, masses, strict=True):
        rc, xy = field.defects[k].core_radius, field.sites[k]
        owner = f"{type(field.defects[k]).__name__} at ({xy[0]:.6g}, {xy[1]:.6g})"
        if h > rc:
            raise ValueError(
                f"{owner}: core_radius = {rc:g} is smaller than the cells "
                f"near the site (diameter {h:.3g}); refine there to <= r_c / "
                f"{CORE_CELLS_PER_RADIUS:g} (make the site a named point of the geometry and "
                f"refine = {{name: ({rc / CORE_CELLS_PER_RADIUS:.3g}, "
                f"{CORE_REFINE_EXTENT * rc:.3g})}}, see defects.core_refinement) or take a "
                "larger core_radius")
        if h > 2.0 * rc / CORE_CELLS_PER_RADIUS and plate.comm.rank == 0:
            warnings.warn(f"{owner}: cells of diameter {h:.3g} near a "
                          f"core of radius {rc:g}; energies are accurate from about r_c / "
                          f"{CORE_CELLS_PER_RADIUS:g}", stacklevel=stacklevel)
        if abs(mass - 1.0) > CORE_MASS_TOL:
            raise ValueError(
                f"{owner}: only {mass:.4f} of the core's charge lies in the "
                f"plate (core_radius = {rc:g}); the core is cut by the boundary (keep the site "
                f"at least {CORE_REFINE_EXTENT:g} r_c inside) or under-resolved")
        gap = float(np.min(point_segment_distances(xy, chords)))
        if gap < FORCE_CLEARANCE * rc and plate.comm.rank == 0:
            warnings.warn(f"{owner}: {gap:.4g} from the boundary, less than {FORCE_CLEARANCE:g} "
                          f"r_c = {FORCE_CLEARANCE * rc:.4g}: its configurational force "
                          f"(defect_forces) needs an annulus outside {CORE_FORCE_EXCLUSION:g} r_c "
                          "and a few cells more inside the plate, and may not be computed here",
                          stacklevel=stacklevel)


class _CoredPoint(Defect):
    """A point defect whose Dirac may be spread over a Gaussian core (see :func:`core_kernel`).

    The cores of a plate are one source field (:func:`plate_cores`); assigning ``site``
    refills it in every plate built with the defect (and checks the mesh again).
    """

    def _check_core(self, owner: str):
        rc = self.core_radius
        if rc is not None and not (isinstance(rc, int | float) and math.isfinite(rc) and rc > 0):
            raise ValueError(f"{owner}: core_radius = {rc!r} is not allowed; it must be a "
                             "number > 0 (or None for a Dirac)")
        if self.name is not None and not isinstance(self.name, str):
            raise ValueError(f"{owner}: name = {self.name!r} is not allowed; it must be a "
                             "string (or None)")
        object.__setattr__(self, "_links", [])  # (weakref to a plate, its CoreField or None)

    def __setattr__(self, name, value):
        if name == "site" and self.__dict__.get("_links"):
            self._move(value)
        object.__setattr__(self, name, value)

    def _link(self, plate, field):
        self._links[:] = [k for k in self._links if k[0]() is not None and k[0]() is not plate]
        self._links.append((weakref.ref(plate), field))

    def _move(self, site):
        for ref, core in self._links:
            plate = ref()
            if plate is None:
                continue
            if core is None:
                raise ValueError(f"{type(self).__name__}: a Dirac defect cannot move once a plate "
                                 "is built with it (its source is assembled at the site); give it "
                                 "a core_radius, or build a new plate")
            xy = plate.site(site)[:2]
            mine = [k for k, d in enumerate(core.defects) if d is self]
            old = core.sites[mine[0]].copy()
            for k in mine:
                core.move(k, xy)
            try:
                _check_cores(plate, core, mine, stacklevel=4)  # the caller's assignment
            except ValueError:
                for k in mine:
                    core.move(k, old)
                raise

    def energy(self, plate):
        """The plate's cores' one term (:func:`plate_cores`) for the first cored defect of the
        plate, None for the others (and for a Dirac)."""
        if self.core_radius is None:
            return None
        field = plate_cores(plate)
        return field.energy(plate) if field.defects[0] is self else None


@dataclass(eq=True)
class WedgeDisclination(_CoredPoint):
    """Wedge disclination ``Theta = angle * delta_o`` at a site, or spread over a core.

    The paper's hexagonal-lattice disclinations have ``angle = s pi/3``: ``s = +1`` (Theta > 0,
    a "negative" disclination) buckles into a saddle, ``s = -1`` into a cone.
    Energy term: ``-angle * Phi(o)``; with ``core_radius`` r_c, ``-angle * int g_rc(x - o) Phi``
    with the Gaussian core :func:`core_kernel` (``int g = 1``: the same total charge).

    ``site`` is a plain attribute: with a core, assigning it moves the defect in every plate
    built with it (the plate's one core field is refilled: no recompilation); a Dirac defect
    cannot be moved after a plate is built (ValueError).

    Args:
        site: A point name of the geometry (a mesh vertex) or coordinates ``(x, y)`` [l].
        angle: The Frank angle Omega [rad] of ``Theta = Omega delta_o``, which enters the
            first FvK equation as ``-Theta``: > 0 a saddle, < 0 a cone (``s pi/3`` for the
            paper's ``s``).
        core_radius: None for a Dirac, or the radius r_c [l] of a Gaussian core (resolve it:
            cells near the site of at most r_c / CORE_CELLS_PER_RADIUS).
        name: an optional label (ensembles name their members; results carry it).

    Example::

        WedgeDisclination("centre", angle=-math.pi / 3)   # s = -1: a cone
    """

    site: Any
    angle: float
    core_radius: float | None = None
    name: str | None = field(default=None, compare=False)  # how results address it

    def __post_init__(self):
        _finite("angle", self.angle, "WedgeDisclination")
        self._check_core("WedgeDisclination")

    def point_terms(self, plate):
        if self.core_radius is not None:
            return []
        self._link(plate, None)
        return [PointTerm("airy", plate.site(self.site), value=-self.angle)]


class _AirySource(Defect):
    """A source of the compatibility equation, ``-int f Phi`` over a region or the plate, with
    ``f`` the value of the dataclass field named by ``FIELD``."""

    FIELD = ""

    def energy(self, plate):
        return _airy_source_energy(plate, getattr(self, self.FIELD), self.region)


@dataclass(frozen=True)
class DisclinationDensity(_AirySource):
    """A continuous wedge-disclination density ``Theta`` (number, UFL expression or callable).

    Energy term ``-int Theta Phi`` (the paper's first FvK equation with disclinations);
    screened exactly by a stretching growth with ``Lap Q = -Theta``.

    Args:
        density: ``Theta`` [1/l^2], the same sign convention as :class:`WedgeDisclination`.
        region: A region name of the geometry, or None for the whole plate.
    """

    FIELD = "density"
    density: Any
    region: str | None = None


@dataclass(eq=True)
class EdgeDislocation(_CoredPoint):
    """Edge dislocation, line normal to the sheet, Burgers vector ``burgers = b m`` at a site.

    ``J^a = b m^a delta_o``; energy term
    ``<2 e_ab J^a_,b, Phi> = -2b (m1 d_2 Phi - m2 d_1 Phi)(o)``.
    The paper's first example has ``burgers = (b, 0)``. With ``core_radius`` r_c,
    ``J = b m g_rc(x - o)`` (the same first moment) and the term is
    ``-2 int g_rc(x - o) (b1 d_2 Phi - b2 d_1 Phi) dx`` (:func:`core_kernel`).

    ``site`` is a plain attribute; see :class:`WedgeDisclination` for moving it.

    The 2b convention: ``b`` is the paper's Burgers vector length and the source is
    ``2 e_ab J^a_,b``, twice that of a source written ``b eps_ij d_j delta``.

    Args:
        site: A point name of the geometry (a mesh vertex) or ``(x, y)`` [l].
        burgers: The Burgers vector ``(b1, b2) = b m`` [l], in the plane of the sheet.
        core_radius: None for a Dirac, or the radius r_c [l] of a Gaussian core.
        name: an optional label (ensembles name their members; results carry it).

    Example::

        EdgeDislocation("centre", burgers=(0.025, 0.0))   # the paper's edge1
    """

    site: Any
    burgers: tuple[float, float]
    core_radius: float | None = None
    name: str | None = field(default=None, compare=False)  # how results address it

    def __post_init__(self):
        object.__setattr__(self, "burgers", _vector("burgers", self.burgers, "EdgeDislocation"))
        self._check_core("EdgeDislocation")

    def point_terms(self, plate):
        if self.core_radius is not None:
            return []
        self._link(plate, None)
        b1, b2 = self.burgers
        return [PointTerm("airy", plate.site(self.site), gradient=(2.0 * b2, -2.0 * b1))]


@dataclass(frozen=True)
class FoldLine(Defect):
    """A prescribed slope jump ``slope_jump`` of the deflection across a tagged curve.

    Crossing the curve along its normal m, ``d_m w`` jumps by ``slope_jump`` (> 0: a valley,
    < 0: a ridge, seen from +z). The CIP facet terms on the curve use ``[[d_n w]] - k`` with
    ``k = -slope_jump`` (docs/theory.md, "How each defect enters").

    Args:
        curve: The name of an interior curve of the geometry (the mesh has facets on it).
        slope_jump: The jump of the slope [-] (dimensionless, like ``grad w``).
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

    Args:
        curve: The name of an interior curve of the geometry (straight or not; ``tangent``
            fixes the orientation, so the sign of the jump, for the whole curve).
        burgers: The Burgers vector ``b`` [l], in-plane and perpendicular to ``tangent``.
        tangent: The line direction ``t`` (normalised here).

    Example::

        DislocationLine("line_y1", burgers=(0.0, 0.0005), tangent=(1.0, 0.0))  # edge2: 2b = 0.001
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

    Args:
        curve: The name of a closed interior curve of the geometry.
        b: The Burgers vector length [l] (the paper's convention: the jump is 2b).

    Example::

        DislocationLoop("loop", b=0.0005)   # edge4, 2b = 0.001
    """

    def __init__(self, curve: str, b: float):
        super().__init__(curve, 2.0 * _finite("b", b, "DislocationLoop"))


@dataclass(frozen=True)
class StretchingGrowth(_AirySource):
    """Isotropic stretching growth (or point-defect density) ``q0 = Q I`` given by ``Lap Q``.

    ``laplacian``: Lap Q as a number, a UFL expression or a callable of x; on a named
    region or everywhere. Energy term ``-int Lap Q Phi``.

    Args:
        laplacian: ``Lap Q`` [1/l^2]: > 0 drives a negative Gaussian curvature (about
            ``K = -Lap Q`` for an inextensible sheet).
        region: A region name of the geometry, or None for the whole plate.
        in_holes: On a plate with holes and ``region=None``: integrate over the holes too
            (default: Q continues smoothly into them, the single-valued growth), or over the
            sheet only (False: a Frank angle ``-int_hole Lap Q`` and the matching Burgers
            vector around each hole; docs/derivations/holes.md).

    Example::

        StretchingGrowth(math.pi / 3)   # the paper's Lap Q = pi/3
    """

    FIELD = "laplacian"
    laplacian: Any
    region: str | None = None
    in_holes: bool = True

    def energy(self, plate):
        return _airy_source_energy(plate, self.laplacian, self.region, holes=self.in_holes)


@dataclass(frozen=True)
class BendingGrowth(Defect):
    """Isotropic bending growth ``Lambda_p = -P I`` given by ``Lap P``.

    Energy term ``+D (1 + nu) int Lap P w`` (the paper's second FvK equation with
    disclinations: ``-D(1+nu) Lap P`` on the right).

    Args:
        laplacian: ``Lap P`` [1/l^2] (number, UFL expression or callable of x): a transverse
            load ``D (1 + nu) Lap P`` that fixes the sign of w.
        region: A region name of the geometry, or None for the whole plate.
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

    Energy terms ``-int lambda_p Phi + D int Omega_p w`` (docs/theory.md, "The functional").
    Numbers, UFL expressions or callables of x.

    Args:
        lambda_p: The source of the compatibility equation [1/l^2] (its right side is
            ``-lambda_p``), or None.
        Omega_p: The source of the equilibrium equation [1/l^3] (its right side is
            ``-D Omega_p``), or None.
        region: A region name of the geometry, or None for the whole plate.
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

    Args:
        site: A point name of the geometry or ``(x, y)`` [l].
        b: The Burgers vector length [l] (normal to the sheet).
        core_radius: The Gaussian core radius r_c [l], > 0.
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

    ``Lap psi = 2 vartheta`` and the energy term ``-<vartheta^2, Phi>`` (the paper's first FvK
    equation with disclinations).

    Args:
        density: ``vartheta`` [1/l] (number, UFL expression or callable of x).
        region: A region name of the geometry, or None for the whole plate.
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

    Args:
        w0: The reference deflection [l], scaled by the plate's strength.

    Example::

        ReferenceShape(lambda x: 0.1 * (x[0] ** 2 + x[1] ** 2))   # a shallow cap
    """

    w0: Any

    def reference_shape(self, plate):
        return _field(self.w0, plate)


# --- closed forms of the flat, cored energies (docs/derivations/cores.md) --------------------
EULER_GAMMA = 0.5772156649015329


def cored_dislocation_energy(E: float, b: float, R: float, core_radius: float) -> float:
    """Flat stretching energy of a cored edge dislocation at the centre of a free disc.

    ``U = (E c^2 / 8 pi) [ln(R/r_c) + (gamma - ln 2)/2 - 1 + 2 (r_c/R)^2 - (r_c/R)^4]`` with
    ``c = 2b`` (Gaussian core, ``Phi = d_n Phi = 0`` on the edge r = R, terms of order
    ``exp(-R^2/r_c^2)`` dropped); gamma is Euler's constant.
    """
    q = (core_radius / R) ** 2
    return E * (2 * b) ** 2 / (8 * math.pi) * (
        math.log(R / core_radius) + 0.5 * (EULER_GAMMA - math.log(2)) - 1 + 2 * q - q * q)


def cored_disclination_energy(E: float, angle: float, R: float, core_radius: float) -> float:
    """Flat stretching energy of a cored wedge disclination at the centre of a free disc.

    ``U = (E Om^2 R^2 / 32 pi) [1 + 4 (r_c/R)^2 (ln(r_c/R) - gamma/2 + ln(2)/2) - (r_c/R)^4]``
    (Gaussian core; the Dirac limit is ``E Om^2 R^2 / 32 pi``).
    """
    q = (core_radius / R) ** 2
    return E * angle**2 * R**2 / (32 * math.pi) * (
        1 + 4 * q * (math.log(core_radius / R) - 0.5 * EULER_GAMMA + 0.5 * math.log(2)) - q * q)


def cored_dipole_interaction(E: float, b: float, separation, core_radius: float) -> float:
    """Interaction energy in the plane of two cored edge dislocations ``b e1`` and ``-b e1``.

    ``U_12 = (E c^2 / 8 pi) [2 ln d + 1 + 2 sin^2 phi + 2 (r_c/d)^2 cos 2 phi]``, ``c = 2b``,
    with ``separation`` the vector d from the second to the first (phi its angle from e1),
    exact up to ``exp(-d^2 / 2 r_c^2)``, for the free-space kernel ``r^2 ln r / 8 pi``. The
    energy of the pair in a disc is this, the two self energies and the image terms
    (docs/derivations/cores.md).
    """
    d = np.asarray(separation, dtype=float)
    r = float(np.hypot(*d))
    phi = math.atan2(d[1], d[0])
    return E * (2 * b) ** 2 / (8 * math.pi) * (
        2 * math.log(r) + 1 + 2 * math.sin(phi) ** 2 + 2 * (core_radius / r) ** 2
        * math.cos(2 * phi))
