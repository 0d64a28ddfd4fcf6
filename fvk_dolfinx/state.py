"""A converged state of a plate and the quantities users need out of it: fields, energies,
the stability count, point values and profiles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import compat, energy
from fvk_dolfinx.defects import energy_mesh_dependence
from fvk_dolfinx.utils import (
    global_max,
    global_sum,
    owned_cells_containing,
    point_segment_distances,
    points_found,
)

__all__ = ["FvKState", "Profile", "SoftSpectrum", "evaluate"]


def evaluate(f: fem.Function, points, boundary=None) -> np.ndarray:
    """Point values of a Function (or a sub-function), the same on every rank (collective).

    Each rank evaluates the points that lie in cells it owns; a point on a partition boundary
    found by several ranks gets the mean. Returns shape (n,) for scalars, (n, value size)
    otherwise; raises ValueError for points outside the mesh.

    Args:
        f: the Function.
        points: (n, 2) or (n, 3) coordinates.
        boundary: optional ``(segments, tolerances)`` (``FvKPlate.boundary_chords()``): a point
            outside the mesh within a boundary facet's tolerance of it is evaluated at its
            nearest point on that facet (points on a curved true boundary that fall between the
            mesh's boundary vertices).
    """
    msh = f.function_space.mesh
    pts = np.zeros((len(np.atleast_2d(points)), 3))
    given = np.atleast_2d(np.asarray(points, dtype=float))
    pts[:, : given.shape[1]] = given
    cells, counts = _located(msh, pts)
    if np.any(counts == 0) and boundary is not None:
        outside = np.flatnonzero(counts == 0)
        pts[outside, :2] = _snap_to_boundary(pts[outside, :2], *boundary)
        cells, counts = _located(msh, pts)
    if np.any(counts == 0):
        raise ValueError(f"points outside the mesh: {pts[counts == 0][:, :2].tolist()}")
    size = int(np.prod(f.ufl_shape)) if f.ufl_shape else 1
    values = np.zeros((len(pts), size))
    for i, links in enumerate(cells):
        if len(links):
            values[i] = f.eval(pts[i], links[:1]).reshape(-1)
    values = global_sum(msh.comm, values)
    values /= counts[:, None]
    return values[:, 0] if not f.ufl_shape else values


def _located(msh, pts: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """The owned cells containing each point, and how many ranks found it (global): each rank
    evaluates a point in one of its cells, so the mean is over ranks."""
    cells = owned_cells_containing(msh, pts)
    return cells, global_sum(msh.comm, np.array([float(len(c) > 0) for c in cells]))


def _snap_to_boundary(points: np.ndarray, segments: np.ndarray, tolerances: np.ndarray):
    """Nearest points on the boundary facets; ValueError for points beyond the tolerance."""
    dist = point_segment_distances(points, segments)
    nearest = dist.argmin(axis=1)
    gap = dist[np.arange(len(points)), nearest]
    far = gap > tolerances[nearest]
    if np.any(far):
        raise ValueError(
            "points outside the mesh: " + ", ".join(
                f"{tuple(np.round(p, 12).tolist())} ({d:.2e} from the boundary, tolerance "
                f"{tol:.2e})" for p, d, tol in zip(points[far], gap[far],
                                                    tolerances[nearest][far])))
    a, ab = segments[nearest, 0], segments[nearest, 1] - segments[nearest, 0]
    t = np.einsum("pk,pk->p", points - a, ab) / np.einsum("pk,pk->p", ab, ab)
    # a hair inside the facet's end points, so that the point lies in one of its cells
    t = np.clip(t, 1e-12, 1 - 1e-12)
    return a + t[:, None] * ab


_FIELDS = {"deflection": 0, "airy": 1}


@dataclasses.dataclass
class Profile:
    """A field along a path: ``s`` (arclength, or the angle along a circle), ``points``
    (n, 2), ``values`` (n,) and ``slopes`` (n,): the derivative along the line (``d/ds``) or
    across the circle (radial), None along a curve."""

    s: np.ndarray
    points: np.ndarray
    values: np.ndarray
    slopes: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class SoftSpectrum:
    """The eigenvalues nearest zero of a state's reduced Hessian, and how many of them are
    near zero relative to the rest: a Goldstone (or near-Goldstone) mode, a direction in which
    the energy is (nearly) flat, e.g. the rotation of a buckled shape about a defect at the
    centre of a disc (docs/EQUILIBRIA.md, "Continuous symmetries").

    Attributes:
        eigenvalues: The eigenvalues mu of the reduced Hessian (Schur complement in w,
            Euclidean dof metric) of smallest ``|mu|``, in that order.
        soft: How many of them are near zero: the largest j with ``|mu_j| <= ratio *
            |mu_(j+1)|`` (0 when no such gap among those computed).
        ratio: The criterion's ratio (a gap of at least ``1/ratio`` in ``|mu|``).
    """

    eigenvalues: tuple
    soft: int
    ratio: float

    @property
    def gap(self) -> float:
        """``|mu_soft| / |mu_next|`` of the last soft eigenvalue (nan when none is soft)."""
        if not self.soft:
            return math.nan
        return abs(self.eigenvalues[self.soft - 1]) / abs(self.eigenvalues[self.soft])

    def as_dict(self) -> dict:
        """JSON-ready: ``count``, ``eigenvalues``, ``gap``, ``ratio`` and ``goldstone``."""
        return {"count": self.soft, "goldstone": self.soft > 0,
                "eigenvalues": [float(v) for v in self.eigenvalues],
                "gap": None if not self.soft else self.gap, "ratio": self.ratio}


class FvKState:
    """Deflection, Airy function and derived fields of one solution.

    Attributes:
        plate: the :class:`~fvk_dolfinx.plate.FvKPlate` it solves.
        u: the mixed-space Function (w, Phi), a copy owned by this state.
        lam: the strength parameter it was computed at.
        iterations, residual: Newton iterations and final residual norm.
        stability: the stability count when the solver already knows it (else computed at
            the first read).
        returned_to_start: True if it was solved from a perturbed start and Newton came back
            to the unperturbed start (the perturbation decayed; see ``FvKPlate.solve``).
        spectrum: The :class:`SoftSpectrum` once an analysis computed it
            (:func:`fvk_dolfinx.analysis.symmetry.soft_spectrum`), else None.

    Reading a state (energies, stability, summary, evaluate, profiles) never changes the
    plate's current state ``plate.u`` or strength ``plate.lam``.
    """

    def __init__(self, plate, u: fem.Function, lam: float, iterations: int = 0,
                 residual: float = float("nan"), stability: int | None = None):
        self.plate, self.u, self.lam = plate, u, float(lam)
        self.iterations, self.residual = iterations, residual
        self.returned_to_start = False
        self.spectrum: SoftSpectrum | None = None
        self._stability = stability  # computed at the first read when not known

    # --- fields ----------------------------------------------------------------------------
    @property
    def deflection(self) -> fem.Function:
        """w as a Function of the scalar Lagrange space."""
        f = self.u.sub(0).collapse()
        f.name = "w"
        return f

    @property
    def airy(self) -> fem.Function:
        """Phi as a Function of the scalar Lagrange space."""
        f = self.u.sub(1).collapse()
        f.name = "Phi"
        return f

    def _dg(self, expr, shape=(), name: str = "", degree: int | None = None) -> fem.Function:
        msh = self.plate.mesh
        deg = self.plate.degree - 2 if degree is None else degree
        V = fem.functionspace(msh, ("DG", deg, shape))
        f = fem.Function(V, name=name)
        f.interpolate(fem.Expression(expr, compat.interpolation_points(V)))
        return f

    def stresses(self) -> fem.Function:
        """Membrane stress ``sigma = cof(Hess Phi)`` (2x2 tensor, DG degree k-2)."""
        return self._dg(energy.airy_stress(ufl.split(self.u)[1]), (2, 2), "sigma")

    def moments(self) -> fem.Function:
        """Bending moments ``M(w)`` (2x2 tensor, DG degree k-2)."""
        return self._dg(self.plate.bending_moments(ufl.split(self.u)[0]), (2, 2), "M")

    def gaussian_curvature(self) -> fem.Function:
        """``det(Hess w)`` (DG degree 2(k-2))."""
        return self._dg(energy.gaussian_curvature(ufl.split(self.u)[0]), (), "K",
                        degree=2 * (self.plate.degree - 2))

    # --- numbers ---------------------------------------------------------------------------
    def energies(self) -> dict:
        """Bending, stretching energies and Pi (global)."""
        return self.plate.energies(self.u.x.petsc_vec, self.lam)

    @property
    def stability(self) -> int:
        """Number of unstable directions (0: stable), from the Hessian's inertia."""
        if self._stability is None:
            self._stability = self.plate.stability(self.u.x.petsc_vec, self.lam)
        return self._stability

    def max_abs_deflection(self) -> float:
        w = self.deflection
        n = w.function_space.dofmap.index_map.size_local
        return global_max(self.plate.comm, float(np.max(np.abs(w.x.array[:n]), initial=0.0)))

    def peak_deflection(self) -> tuple[float, np.ndarray]:
        """The largest |w| of the finite-element deflection over the whole plate, not only at
        its nodes, and where it is (collective; the same on every rank).

        From the node of largest |w|, six rounds of 11 x 11 point grids centred on the best
        point so far, each 5 x narrower (the first four cells wide): an interior peak falls
        between nodes, and the largest nodal value misses it by about ``|w''| d^2 / 2`` at a
        distance d (``max_abs_deflection``, the nodal maximum, stays as it was).
        """
        w = self.deflection
        V = w.function_space
        n = V.dofmap.index_map.size_local
        if n:
            i = int(np.argmax(np.abs(w.x.array[:n])))
            x = V.tabulate_dof_coordinates()[i]
            mine = (float(abs(w.x.array[i])), float(x[0]), float(x[1]),
                    1.0 if w.x.array[i] >= 0 else -1.0)
        else:
            mine = (-1.0, 0.0, 0.0, 1.0)
        # the largest |w|; ties (mirror images) broken by the coordinates, whatever the partition
        best = max(self.plate.comm.allgather(mine), key=lambda c: (round(c[0], 12), c[1], c[2]))
        value, point, sign = best[0], np.array(best[1:3]), best[3]
        msh = self.plate.mesh
        half = 2.0 * float(evaluate(self.plate.cell_size, [point])[0])
        offsets = np.linspace(-1.0, 1.0, 11)
        grid = np.stack(np.meshgrid(offsets, offsets), axis=-1).reshape(-1, 2)
        for _ in range(6):
            pts = np.zeros((len(grid), 3))
            pts[:, :2] = point + half * grid
            inside = points_found(msh.comm, owned_cells_containing(msh, pts)) > 0
            values = sign * evaluate(w, pts[inside])
            k = int(np.argmax(values))
            if values[k] > value:
                value, point = float(values[k]), pts[inside][k, :2]
            half /= 5.0
        return value, point

    def slope_jump(self, curve: str) -> float:
        """Mean slope jump across a named curve, ``-[[d_n w]]`` (> 0 for a valley)."""
        measure = self.plate.curve_measure(curve)
        n = ufl.FacetNormal(self.plate.mesh)
        w = ufl.split(self.u)[0]
        comm = self.plate.comm
        jump = global_sum(comm, fem.assemble_scalar(fem.form(energy.slope_jump(w, n) * measure)))
        length = global_sum(comm, fem.assemble_scalar(fem.form(
            fem.Constant(self.plate.mesh, 1.0) * measure)))
        return -jump / length

    def evaluate(self, field, points) -> np.ndarray:
        """Values of "deflection", "airy" or any Function at points (n, 2); on every rank.

        Tolerant at the boundary: a point outside the (polygonal) mesh within a boundary
        chord's sagitta of it (on a curved boundary, the true curve between boundary vertices;
        see ``FvKPlate.boundary_chords``) is evaluated at its nearest boundary point; farther
        points raise ValueError.
        """
        return evaluate(self._function(field), points, self.plate.boundary_chords())

    def _function(self, field) -> fem.Function:
        if isinstance(field, str):
            if field not in _FIELDS:
                raise ValueError(f"unknown field {field!r}; use one of {list(_FIELDS)} or a "
                                 "Function")
            return self.u.sub(_FIELDS[field])
        return field

    def _gradient(self, field) -> fem.Function:
        """grad of a scalar field as a DG vector Function (exact for Lagrange fields)."""
        if isinstance(field, str):
            expr, degree = ufl.split(self.u)[self._index(field)], self.plate.degree
        else:
            expr, degree = field, field.function_space.ufl_element().embedded_superdegree
        return self._dg(ufl.grad(expr), (2,), "grad", degree=max(degree - 1, 0))

    def _index(self, field: str) -> int:
        self._function(field)  # checks the name
        return _FIELDS[field]

    def profile(self, field, start, end, n: int = 51) -> Profile:
        """Values and slopes ``d/ds`` of a field at n equally spaced points from start to end.

        ``s`` is the distance from start. Points on the boundary are allowed (see
        :meth:`evaluate`); on a facet the slope is that of one of its cells.
        """
        a, b = (np.asarray(p, dtype=float)[:2] for p in (start, end))
        length = float(np.linalg.norm(b - a))
        if int(n) != n or n < 2 or length == 0:
            raise ValueError(f"a profile needs n >= 2 points (n = {n!r}) and start != end")
        s = np.linspace(0.0, length, int(n))
        t = (b - a) / length
        points = a + s[:, None] * t
        return Profile(s, points, self.evaluate(field, points),
                       self.evaluate(self._gradient(field), points) @ t)

    def along_circle(self, field, centre, radius: float, n: int = 64) -> Profile:
        """Values and radial slopes ``d/dr`` of a field at n points of a circle (angles
        ``s = 2 pi k / n`` from the x axis). The true boundary of a disc is allowed."""
        if not radius > 0 or int(n) != n or n < 1:
            raise ValueError(f"radius = {radius!r} must be > 0 and n = {n!r} >= 1")
        theta = 2 * np.pi * np.arange(int(n)) / int(n)
        e_r = np.column_stack((np.cos(theta), np.sin(theta)))
        points = np.asarray(centre, dtype=float)[:2] + radius * e_r
        slopes = np.einsum("ij,ij->i", self.evaluate(self._gradient(field), points), e_r)
        return Profile(theta, points, self.evaluate(field, points), slopes)

    def along_curve(self, field, curve: str) -> Profile:
        """Values of a field at the mesh vertices of a named curve or edge, in order along
        it; ``s`` is the arclength along the vertices."""
        points = self.plate.curve_vertices(curve)
        s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))))
        return Profile(s, points, self.evaluate(field, points))

    def edge_mean(self, field, edge: str, normal_derivative: bool = False) -> float:
        """Mean of a field over a boundary edge, ``int_e f ds / |e|``, or of its outward
        normal derivative ``d_n f`` (a rim slope)."""
        if edge not in self.plate.geometry.edges:
            raise ValueError(f"unknown edge {edge!r}; the geometry's edges are: "
                             f"{', '.join(sorted(self.plate.geometry.edges))}")
        f = ufl.split(self.u)[self._index(field)] if isinstance(field, str) else field
        if normal_derivative:
            f = ufl.dot(ufl.grad(f), ufl.FacetNormal(self.plate.mesh))
        ds = self.plate.measures.ds(self.plate.geometry.edges[edge])
        comm = self.plate.comm
        total = global_sum(comm, fem.assemble_scalar(fem.form(f * ds)))
        length = global_sum(comm, fem.assemble_scalar(fem.form(
            fem.Constant(self.plate.mesh, 1.0) * ds)))
        return total / length

    def summary(self) -> dict:
        """Numbers for a case summary (JSON-ready)."""
        out = {"lam": self.lam, "max_abs_w": self.max_abs_deflection(),
               "newton_iterations": self.iterations, "stability": self.stability}
        out.update(self.energies())
        # Dirac point defects: energies that grow like ln(1/h) (issue 16); false, or the reason
        out["energy_depends_on_mesh"] = energy_mesh_dependence(self.plate.defects) or False
        if self.spectrum is not None:
            out["soft_modes"] = self.spectrum.as_dict()
        for name in self.plate.geometry.curves:
            out[f"slope_jump[{name}]"] = self.slope_jump(name)
        return out
