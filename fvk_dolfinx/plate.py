"""The Föppl–von Kármán plate problem: the mixed functional Pi(w, Phi), its derivatives, the
boundary conditions and the point sources, on a tagged geometry (SPEC §1–§5).

:class:`FvKPlate` writes Pi once (CIP bending and membrane parts, the coupling and every
source), takes the residual ``F = dPi/du`` and the Jacobian with ``ufl.derivative``, and offers
the operations a Newton or continuation solver needs: ``residual``, ``jacobian``, ``dF_dlam``,
``functionals`` and ``stability`` on PETSc vectors, at a strength parameter ``lam`` that scales
every source at once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from collections.abc import Sequence
from typing import Any, NamedTuple

from mpi4py import MPI
from petsc4py import PETSc

import basix.ufl
import dolfinx
import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem.petsc import (
    apply_lifting,
    assemble_matrix,
    assemble_vector,
    create_matrix,
    set_bc,
)

from fvk_dolfinx import compat, energy
from fvk_dolfinx.defects import Defect, FoldLine
from fvk_dolfinx.material import Material
from fvk_dolfinx.point_sources import PointSource

EDGE_KINDS = ("free", "clamped", "simply_supported")
FIELDS = {"deflection": 0, "airy": 1}
_ON_FIELD = {"deflection": "on the deflection w", "airy": "on the Airy function Phi"}
COUPLING_FACET_SIGN = -1.0  # see energy.coupling_energy
# J is symmetric (a Hessian): MUMPS LDL^T (Cholesky, symmetric indefinite) factors it in about
# 0.4 x the time of LU (docs/PERFORMANCE.md), and with null-pivot detection (ICNTL 24) and the
# root node without ScaLAPACK (ICNTL 13) the same factor gives the inertia for the stability
# count (SPEC §5), so Newton's factorisation and the stability count share one KSP.
DEFAULT_LINEAR_SOLVER = {
    "ksp_type": "preonly",
    "pc_type": "cholesky",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_24": 1,
    "mat_mumps_icntl_13": 1,
}
INERTIA_OPTIONS = DEFAULT_LINEAR_SOLVER


def _gives_inertia(options: dict) -> bool:
    """Whether a KSP with these options factors by MUMPS LDL^T with a reliable inertia."""
    return all(str(options.get(k, "")) == str(v) for k, v in INERTIA_OPTIONS.items())


class Measures(NamedTuple):
    """The plate's integration measures over its mesh, with its cell and facet tags."""

    dx: ufl.Measure
    dS: ufl.Measure
    ds: ufl.Measure


class SolveWarning(UserWarning):
    """A solve succeeded but its result may not be what was asked for (issue 10)."""


def _finite_strength(value) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"strength lam = {value!r} is not allowed; it must be a finite number")
    return value


def _global_sum(comm, value):
    return comm.allreduce(value, op=MPI.SUM)


def _parameter_derivative(form: ufl.Form, variable) -> ufl.Form | None:
    """d(form)/d(variable) for a form whose integrands contain the ufl.variable ``variable``."""
    integrals = [ig.reconstruct(integrand=ufl.diff(ig.integrand(), variable))
                 for ig in form.integrals()]
    return ufl.Form(integrals) if integrals else None


def _point_segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances (n_points, n_segments) from 2D points to segments (n, 2, 2)."""
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("psk,sk->ps", rel, ab) / np.maximum(np.einsum("sk,sk->s", ab, ab),
                                                              1e-300), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * ab[None, :, :], axis=2)


def cell_size(mesh: dolfinx.mesh.Mesh) -> fem.Function:
    """DG0 cell size: the largest distance between a cell's vertices, on owned and ghost cells.

    On straight triangles it is exactly ufl.CellDiameter (so affine results do not change); it
    also serves curved (order-2) cells, where CellDiameter is not defined. The vertices are the
    first three geometry nodes of each cell.
    """
    DG0 = fem.functionspace(mesh, ("DG", 0))
    x = mesh.geometry.x[mesh.geometry.dofmap[:, :3], :2]  # (cells, 3, 2), ghosts included
    sides = np.linalg.norm(x - np.roll(x, 1, axis=1), axis=2)
    h = fem.Function(DG0, name="cell_size")
    cells = np.arange(len(x), dtype=np.int32)
    h.x.array[DG0.dofmap.list[cells, 0]] = sides.max(axis=1)
    return h


class _MeshOnly:
    """A geometry made from a bare dolfinx mesh: one boundary edge named "boundary"."""

    def __init__(self, mesh: dolfinx.mesh.Mesh):
        self.mesh = mesh
        tdim = mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        self.facet_tags = dolfinx.mesh.meshtags(
            mesh, tdim - 1, facets, np.full(len(facets), 1, dtype=np.int32))
        self.cell_tags = None
        self.edges = {"boundary": 1}
        self.curves: dict[str, int] = {}
        self.regions: dict[str, int] = {}
        self.points: dict[str, np.ndarray] = {}


def _names(kind: str, table: dict) -> str:
    return ", ".join(sorted(table)) or f"(the geometry has no {kind})"


class FvKPlate:
    """A Föppl–von Kármán plate (or shallow shell) with defects on a tagged geometry.

    Args:
        geometry: a :class:`fvk_dolfinx.geometry.Geometry` (mesh ghosted by shared facets,
            cell and facet tags, named points/curves/edges/regions) or a bare dolfinx mesh
            (then the whole boundary is one edge, "boundary").
        material: the elastic constants.
        defects: the sources (see :mod:`fvk_dolfinx.defects`).
        edges: edge name -> "free" | "clamped" | "simply_supported". Unnamed edges are free.
            Free: ``Phi = d_n Phi = 0``, natural for w. Clamped: also ``w = 0`` (strong) and
            ``d_n w = 0`` (Nitsche). Simply supported: also ``w = 0``.
        pins: points (names or ``(x, y)``, mesh nodes) where ``w = 0``, to remove the rigid
            modes ``{1, x, y}`` of a free plate (the paper pins three or four corners).
        degree: Lagrange degree of w and Phi (>= 2).
        beta: interior-penalty parameter; default ``2 degree^2`` (8 for P2, 18 for P3; the
            membrane block loses definiteness below about 10 for P3). Results must not
            depend on it beyond discretisation error.
        strength: the load parameter lam that multiplies every source.
        petsc_options: options of the linear solves (Newton, stability), under
            ``options_prefix``; default: MUMPS LDL^T (it also gives the inertia).
        options_prefix: PETSc options prefix, the same on all ranks.

    Units are the user's (the paper's: lengths l, forces f; E in f/l, D in f l); signs of the
    sources as in :mod:`fvk_dolfinx.defects` (``Theta > 0`` a saddle, the 2b convention of
    dislocations).

    Example::

        geometry = paper_plate(MPI.COMM_WORLD, "centre_point", h=0.1,
                               refine={"centre": (0.03, 0.3)})
        plate = FvKPlate(geometry, Material(E=40.0, D=0.01),
                         [EdgeDislocation("centre", burgers=(0.025, 0.0))],
                         pins=["bottom_left", "bottom_right", "top_left"])
        flat = plate.solve()        # w = 0 solves it, but flat.stability > 0 (unstable)
    """

    def __init__(
        self,
        geometry,
        material: Material,
        defects: Sequence[Defect] = (),
        *,
        edges: dict[str, str] | None = None,
        pins: Sequence[Any] = (),
        degree: int = 2,
        beta: float | None = None,
        strength: float = 1.0,
        petsc_options: dict | None = None,
        options_prefix: str = "fvk_",
    ):
        if isinstance(geometry, dolfinx.mesh.Mesh):
            geometry = _MeshOnly(geometry)
        if not isinstance(material, Material):
            raise TypeError(f"material must be a fvk_dolfinx.Material, not {type(material)}")
        if int(degree) != degree or degree < 2:
            raise ValueError(f"degree = {degree!r} is not allowed; C0 interior penalty needs "
                             "Lagrange degree >= 2")
        beta = 2.0 * degree**2 if beta is None else beta
        if not beta > 0:
            raise ValueError(f"beta = {beta!r} is not allowed; the penalty must be > 0")
        for d in defects:
            if not isinstance(d, Defect):
                raise TypeError(f"unknown defect {d!r}: use the classes of fvk_dolfinx.defects")
        if geometry.mesh.geometry.cmap.degree not in (1, 2):
            raise ValueError(f"a mesh of geometric order {geometry.mesh.geometry.cmap.degree} "
                             "is not supported: the point sources pull back through "
                             "triangles of order 1 or 2; build with order=1 or order=2")
        self.geometry = geometry
        self.mesh = geometry.mesh
        self.comm = self.mesh.comm
        self.material = material
        self.defects = tuple(defects)
        self.degree = int(degree)
        self.beta = float(beta)
        self.options_prefix = options_prefix
        self.petsc_options = DEFAULT_LINEAR_SOLVER | dict(petsc_options or {})
        self.edge_kinds = self._check_edges(edges or {})
        self.pins = tuple(pins)  # kept: a plate of another degree is built alike (adaptivity)

        msh = self.mesh
        element = basix.ufl.element("Lagrange", msh.basix_cell(), self.degree)
        self.W = fem.functionspace(msh, basix.ufl.mixed_element([element, element]))
        self.V = [compat.collapse(self.W.sub(i)) for i in range(2)]  # (space, dofs in W) per field
        # Two Functions: ``u`` is the plate's current state (what the next solve starts from,
        # changed only by a solve or by the user); the forms are compiled on ``_at``, the
        # evaluation point every operation loads its (x, lam) into, so that evaluating
        # anything (a residual, an energy, a state's stability) never changes ``u`` or ``lam``.
        self.u = fem.Function(self.W, name="state")
        self.evaluation_point = fem.Function(self.W, name="evaluation_point")
        self.deflection, self.airy = ufl.split(self.evaluation_point)
        self.x = ufl.SpatialCoordinate(msh)
        # Numbers enter the forms as Constants: one compiled form serves every value.
        self.E, self.D, self.nu = (self.constant(v) for v in (material.E, material.D, material.nu))
        self._beta = self.constant(self.beta)
        self._lam_value = _finite_strength(strength)
        self._lam = fem.Constant(msh, PETSc.ScalarType(strength))  # the forms' lam
        self.strength = ufl.variable(self._lam)

        qdeg = 2 * self.degree + 2
        dx_all = ufl.Measure("dx", msh, subdomain_data=geometry.cell_tags)
        self._dx_src = ufl.Measure("dx", msh, subdomain_data=geometry.cell_tags,
                                   metadata={"quadrature_degree": qdeg})
        self.measures = Measures(dx_all, ufl.Measure("dS", msh, subdomain_data=geometry.facet_tags),
                                 ufl.Measure("ds", msh, subdomain_data=geometry.facet_tags))
        self.cell_size = cell_size(msh)  # h of the penalties (CellDiameter fails on curved cells)

        self._newton = None  # fvk_dolfinx.newton.NewtonWorkspace, made at the first solve
        self._inertia_ksp = None  # only for linear solvers that give no inertia
        self._weights = None  # residual weights of Newton's stopping test (residual_weights)
        self._check_point_terms()
        self.bcs, self.n_free_airy = self._boundary_conditions(pins)
        self.psi = self._solve_psi()
        self._build_forms()
        self.point_sources = self._build_point_sources()

    # --- what defects ask of the plate -----------------------------------------------------
    @property
    def lam(self) -> float:
        """The current strength parameter (the next solve's; evaluations do not change it)."""
        return self._lam_value

    @lam.setter
    def lam(self, value: float):
        self._lam_value = _finite_strength(value)

    @contextlib.contextmanager
    def preserved(self):
        """A context in which the plate's current state ``u`` and strength ``lam`` may change:
        both are put back on exit (also on an exception).

        Example::

            with plate.preserved():
                plate.u.x.array[:] = 0.0
                flat = plate.solve()
            # plate.u, plate.lam as before
        """
        saved_u, saved_lam = self.u.x.array.copy(), self._lam_value
        try:
            yield self
        finally:
            self.u.x.array[:] = saved_u
            self._lam_value = saved_lam

    def constant(self, value: float) -> fem.Constant:
        """A number as a dolfinx Constant on this plate's mesh."""
        return fem.Constant(self.mesh, PETSc.ScalarType(value))

    def site(self, site) -> np.ndarray:
        """A defect site: a point name of the geometry or coordinates ``(x, y)``."""
        if isinstance(site, str):
            if site not in self.geometry.points:
                raise ValueError(f"unknown defect site {site!r}; the geometry's points are: "
                                 f"{_names('points', self.geometry.points)}")
            return np.asarray(self.geometry.points[site], dtype=float)
        xy = np.asarray(site, dtype=float).ravel()
        if xy.shape not in ((2,), (3,)) or not np.all(np.isfinite(xy)):
            raise ValueError(f"a defect site must be a point name or (x, y), not {site!r}")
        return np.array([xy[0], xy[1], 0.0])

    def dx(self, region: str | None = None):
        """Cell measure for sources, over a named region or everywhere."""
        if region is None:
            return self._dx_src
        if region not in self.geometry.regions:
            raise ValueError(f"unknown region {region!r}; the geometry's regions are: "
                             f"{_names('regions', self.geometry.regions)}")
        return self._dx_src(self.geometry.regions[region])

    def curve_measure(self, curve: str):
        if curve in self.geometry.edges:
            raise ValueError(f"curve {curve!r} is a boundary edge; fold lines must be interior "
                             "curves of the geometry")
        if curve not in self.geometry.curves:
            raise ValueError(f"unknown curve {curve!r}; the geometry's tagged curves are: "
                             f"{_names('curves', self.geometry.curves)}")
        return self.measures.dS(self.geometry.curves[curve])

    def bending_moments(self, w):
        return energy.bending_moments(w, self.D, self.nu)

    def membrane_compliance(self, phi):
        return energy.membrane_compliance(phi, self.E, self.nu)

    def fold_energy(self, curve: str, kink):
        """Pi term of a prescribed ``[[d_n w]] = kink`` on the named curve."""
        return energy.fold_energy(self.deflection, self.bending_moments, self.D,
                                  self._beta, kink, self.curve_measure(curve), self.cell_size)

    # --- set-up -----------------------------------------------------------------------------
    def _check_edges(self, edges: dict[str, str]) -> dict[str, str]:
        known = self.geometry.edges
        for name, kind in edges.items():
            if name not in known:
                raise ValueError(f"unknown edge {name!r}; the geometry's edges are: "
                                 f"{_names('edges', known)}")
            if kind not in EDGE_KINDS:
                raise ValueError(f"edge {name!r}: unknown condition {kind!r}; allowed: "
                                 f"{', '.join(EDGE_KINDS)}")
        return {name: edges.get(name, "free") for name in known}

    def _edge_facets(self, kinds: Sequence[str]) -> np.ndarray:
        tags = [self.geometry.edges[n] for n, k in self.edge_kinds.items() if k in kinds]
        ft = self.geometry.facet_tags
        return ft.indices[np.isin(ft.values, tags)].astype(np.int32)

    def edge_tags(self, kinds: Sequence[str]) -> tuple[int, ...]:
        return tuple(self.geometry.edges[n] for n, k in self.edge_kinds.items() if k in kinds)

    def _boundary_segments(self) -> tuple[np.ndarray, np.ndarray]:
        """This rank's exterior facets as segments (n, 2, 2) and their facet tags (-1: none)."""
        msh = self.mesh
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, fdim + 1)
        facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
        ft = self.geometry.facet_tags
        imap = msh.topology.index_map(fdim)
        tag_of = np.full(imap.size_local + imap.num_ghosts, -1, dtype=np.int64)
        tag_of[ft.indices] = ft.values
        return self._segments_of(facets), tag_of[facets]

    def boundary_chords(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole boundary (every rank's facets, once) as segments (n, 2, 2), and for each
        the distance within which a point outside it still counts as on the true boundary.

        That distance is the chord's sagitta on a curved boundary: the facet of length l between
        boundary vertices where the boundary turns by theta is a chord of a circle of radius
        about l/theta, l theta / 8 away from it at its middle; used with a factor 1.5 for uneven
        facets. Turns above 30 degrees are corners of the true domain (no tolerance), and
        straight edges get 1e-10 x the plate size (round-off). Collective; cached.
        """
        if getattr(self, "_chords", None) is None:
            local, _ = self._boundary_segments()
            segs = np.concatenate(self.comm.allgather(local)).reshape(-1, 2, 2)
            size = self._box()[1]
            key = np.round(segs / (1e-9 * size)).astype(np.int64).reshape(-1, 2, 2)
            # unique segments (a facet may be known to two ranks), endpoints in sorted order
            flip = (key[:, 0, 0] > key[:, 1, 0]) | ((key[:, 0, 0] == key[:, 1, 0])
                                                   & (key[:, 0, 1] > key[:, 1, 1]))
            key[flip] = key[flip][:, ::-1]
            segs[flip] = segs[flip][:, ::-1]
            _, first = np.unique(key.reshape(-1, 4), axis=0, return_index=True)
            segs, key = segs[first], key[first]
            vertices, index = np.unique(key.reshape(-1, 2), axis=0, return_inverse=True)
            index = index.reshape(-1, 2)
            # turning angle at each vertex from its (two) facets
            far = {}
            for f, (a, b) in enumerate(index):
                far.setdefault(a, []).append(segs[f, 1] - segs[f, 0])
                far.setdefault(b, []).append(segs[f, 0] - segs[f, 1])
            turn = np.zeros(len(vertices))
            for v, d in far.items():
                if len(d) == 2:
                    c = d[0] @ d[1] / (np.linalg.norm(d[0]) * np.linalg.norm(d[1]))
                    turn[v] = np.pi - np.arccos(np.clip(c, -1.0, 1.0))
            turn[turn > np.pi / 6] = 0.0
            length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
            tol = 1.5 * length * turn[index].max(axis=1) / 8.0
            self._chords = (segs, np.maximum(tol, 1e-10 * size))
        return self._chords

    def curve_vertices(self, name: str) -> np.ndarray:
        """The mesh vertices on a named curve or edge, in order along it (n, 2); collective.

        A closed curve starts and ends at the same vertex. Raises ValueError for an unknown
        name or a curve that branches.
        """
        tags = {**self.geometry.curves, **self.geometry.edges}
        if name not in tags:
            raise ValueError(f"unknown curve {name!r}; the geometry's curves and edges are: "
                             f"{_names('curves or edges', tags)}")
        ft = self.geometry.facet_tags
        local = self._segments_of(ft.indices[ft.values == tags[name]].astype(np.int32))
        segs = np.concatenate(self.comm.allgather(local)).reshape(-1, 2, 2)
        if len(segs) == 0:
            raise ValueError(f"curve {name!r} has no facets in the mesh")
        key = np.round(segs / (1e-9 * self._box()[1])).astype(np.int64)
        vertices, index = np.unique(key.reshape(-1, 2), axis=0, return_inverse=True)
        coords = np.zeros((len(vertices), 2))
        coords[index] = segs.reshape(-1, 2)
        edges = {tuple(sorted(e)) for e in index.reshape(-1, 2).tolist()}
        links: dict[int, list[int]] = {}
        for a, b in edges:
            links.setdefault(a, []).append(b)
            links.setdefault(b, []).append(a)
        if any(len(v) > 2 for v in links.values()):
            raise ValueError(f"curve {name!r} branches (a vertex with more than two facets); "
                             "ask for its parts separately")
        ends = [v for v, n in links.items() if len(n) == 1]
        start = min(ends) if ends else min(links)
        path, previous = [start], None
        while True:
            nxt = [v for v in links[path[-1]] if v != previous]
            if not nxt or (not ends and nxt[0] == start and len(path) > 2):
                break
            previous = path[-1]
            path.append(nxt[0])
        if not ends:
            path.append(start)
        return coords[path]

    def _on_curved_boundary(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which points lie on a (curved) exterior facet of a cell owned here, and its tag.

        The point is pulled back to the reference triangle of each owned cell whose bounding
        box holds it (a point on a curved facet may lie outside the hull of the cell's nodes,
        which the collision test uses); it is on the cell's local facet j (opposite vertex j)
        if its barycentric coordinates are >= -tol and the j-th is <= tol, tol = 1e-9 x plate
        size / cell size."""
        msh, tdim = self.mesh, self.mesh.topology.dim
        fdim = tdim - 1
        msh.topology.create_connectivity(tdim, fdim)
        cell_facets = msh.topology.connectivity(tdim, fdim)
        exterior = np.zeros(msh.topology.index_map(fdim).size_local
                            + msh.topology.index_map(fdim).num_ghosts, dtype=bool)
        exterior[dolfinx.mesh.exterior_facet_indices(msh.topology)] = True
        ft = self.geometry.facet_tags
        tag_of = np.full(len(exterior), -1, dtype=np.int64)
        tag_of[ft.indices] = ft.values
        pts = np.zeros((len(points), 3))
        pts[:, :2] = points
        owned = np.arange(msh.topology.index_map(tdim).size_local, dtype=np.int32)
        tree = dolfinx.geometry.bb_tree(msh, tdim, entities=owned)
        cells = dolfinx.geometry.compute_collisions_points(tree, pts)
        gdim, size = msh.geometry.dim, self._box()[1]
        on, tag = np.zeros(len(points), dtype=bool), np.full(len(points), -1, dtype=np.int64)
        for i in range(len(points)):
            for c in cells.links(i):
                x = msh.geometry.x[msh.geometry.dofmap[c], :gdim]
                X = msh.geometry.cmap.pull_back(pts[i : i + 1, :gdim], x)[0]
                bary = np.array([1.0 - X[0] - X[1], X[0], X[1]])
                tol = 1e-9 * size / np.max(np.linalg.norm(x[:3, None] - x[None, :3], axis=2))
                if np.min(bary) < -tol:
                    continue
                for j, f in enumerate(cell_facets.links(c)):
                    if exterior[f] and bary[j] <= tol:
                        on[i], tag[i] = True, tag_of[f]
        return on, tag

    def _check_point_terms(self) -> None:
        """Refuse point sources on the boundary, or within round-off of it (issue 10).

        Phi = 0 is imposed strongly on the whole boundary: a Dirac term on a boundary node lands
        on a Dirichlet row and is overwritten, so the source silently vanishes (a flat, stress
        free plate). Tolerance: 1e-9 x the plate's size from any boundary facet.
        """
        terms = [(d, t) for d in self.defects for t in d.point_terms(self)]
        if not self.comm.allreduce(len(terms), op=MPI.MAX):
            return
        segments, tags = self._boundary_segments()
        points = np.array([t.point[:2] for _, t in terms])
        local = np.full(len(points), np.inf)
        nearest = np.full(len(points), -1, dtype=np.int64)
        if len(segments):
            dist = _point_segment_distances(points, segments)
            local, nearest = dist.min(axis=1), tags[dist.argmin(axis=1)]
        if self.mesh.geometry.cmap.degree > 1:  # curved facets: their chords are not enough
            on, tag = self._on_curved_boundary(points)
            local, nearest = np.where(on, 0.0, local), np.where(on, tag, nearest)
        gathered = self.comm.allgather((local, nearest))
        distance = np.min([g[0] for g in gathered], axis=0)
        owner = np.argmin([g[0] for g in gathered], axis=0)
        edge_tag = np.array([gathered[r][1][i] for i, r in enumerate(owner)])
        tol = 1e-9 * self._box()[1]
        names = {tag: name for name, tag in self.geometry.edges.items()}
        for (defect, term), d, tag in zip(terms, distance, edge_tag):
            if d > tol:
                continue
            where = f"on edge {names[tag]!r}" if tag in names else "on the boundary"
            site = getattr(defect, "site", None)
            xy = f"({term.point[0]:.6g}, {term.point[1]:.6g})"
            site = f"site {site!r} = {xy}" if isinstance(site, str) else f"site {xy}"
            raise ValueError(
                f"{type(defect).__name__} at {site} "
                f"lies {where} (distance {d:.1e}, tolerance {tol:.1e} = 1e-9 x the plate "
                f"size): a point source {_ON_FIELD[term.field]} there is refused, since the "
                "Airy function is pinned on the boundary (Phi = 0 on its Dirichlet rows, and w "
                "= 0 on supported edges): the source would be overwritten and the plate would "
                "come out flat and stress free. Move the site inside the plate.")

    def _boundary_conditions(self, pins):
        msh = self.mesh
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, fdim + 1)
        exterior = dolfinx.mesh.exterior_facet_indices(msh.topology)
        (V0, _), (V1, _) = self.V
        airy_dofs = fem.locate_dofs_topological((self.W.sub(1), V1), fdim, exterior)
        bcs = [fem.dirichletbc(fem.Function(V1), airy_dofs, self.W.sub(1))]
        held = []  # the collapsed w dofs each condition on w fixes (for the rigid-mode check)

        supported = self._edge_facets(("clamped", "simply_supported"))
        if _global_sum(self.comm, len(supported)) > 0:
            dofs = fem.locate_dofs_topological((self.W.sub(0), V0), fdim, supported)
            bcs.append(fem.dirichletbc(fem.Function(V0), dofs, self.W.sub(0)))
            held.append(dofs[1])

        points = [self.site(p) for p in pins]
        for p, xy in zip(pins, points):
            dofs = fem.locate_dofs_geometrical(
                (self.W.sub(0), V0),
                lambda x, xy=xy: np.isclose(x[0], xy[0]) & np.isclose(x[1], xy[1]))
            owned = np.count_nonzero(dofs[1] < V0.dofmap.index_map.size_local)
            if _global_sum(self.comm, owned) == 0:
                raise ValueError(f"pin {p!r} at {tuple(xy[:2])} is not a node of the mesh; pins "
                                 "must sit on mesh vertices (use a geometry point)")
            bcs.append(fem.dirichletbc(fem.Function(V0), dofs, self.W.sub(0)))
            held.append(dofs[1])

        self._check_rigid_modes(held, pins)

        # Free Phi dofs: the Phi block of the Hessian is negative definite on them (SPEC §5).
        imap = V1.dofmap.index_map
        n_airy = imap.size_global
        n_fixed = _global_sum(self.comm, int(np.count_nonzero(airy_dofs[1] < imap.size_local)))
        return bcs, n_airy - n_fixed

    def _check_rigid_modes(self, held: list[np.ndarray], pins) -> None:
        """Refuse constraints of w that leave a rigid mode ``a + b x + c y`` free (issue 10).

        The rows are every constraint w's Dirichlet conditions put on span{1, x, y}: its value
        ``(1, x, y)`` at each constrained w dof (supported and clamped edges, pins) and, on
        clamped facets, its normal slope ``(0, n_x, n_y)`` (the Nitsche ``d_n w = 0``). Their
        Gram matrix is summed over all ranks; a null vector is a free mode.
        """
        centre, size = self._box()
        V0 = self.V[0][0]
        n_owned = V0.dofmap.index_map.size_local
        coords = V0.tabulate_dof_coordinates()[:, :2]
        rows = []
        for dofs in held:
            xy = (coords[dofs[dofs < n_owned]] - centre) / size
            rows.append(np.column_stack((np.ones(len(xy)), xy)))
        for a, b in self._segments_of(self._edge_facets(("clamped",))):
            t = b - a
            rows.append(np.array([[0.0, -t[1], t[0]]]) / np.linalg.norm(t))
        rows = np.vstack(rows) if rows else np.zeros((0, 3))
        gram = self.comm.allreduce(rows.T @ rows, op=MPI.SUM)
        eigenvalues, vectors = np.linalg.eigh(gram)
        free = vectors[:, eigenvalues <= 1e-12 * max(np.trace(gram), 1e-300)]
        if free.shape[1] == 0:
            return
        kinds = {n: k for n, k in self.edge_kinds.items() if k != "free"}
        held = ", ".join([f"{k.replace('_', ' ')} edge {n!r}" for n, k in kinds.items()]
                         + ([f"pins {list(pins)!r}"] if len(pins) else [])) or "nothing"
        raise ValueError(
            f"w's constraints ({held}) leave rigid modes of w free: {self._free_modes(free)}; "
            "Newton would converge to an arbitrary rigid motion. Pin at least three "
            "non-collinear points in all (e.g. three corners; pins on a supported edge count), "
            "or clamp an edge")

    def _free_modes(self, free: np.ndarray) -> str:
        """Words for the null space of the rigid-mode Gram matrix (columns a + b x' + c y')."""
        if free.shape[1] == 3:
            return "w is constrained nowhere (translation and the tilts about x and y)"
        centre, size = self._box()
        if free.shape[1] == 2:
            # Only one point is held: it is where every free mode vanishes.
            a = free.T
            point = centre + size * np.linalg.lstsq(a[:, 1:], -a[:, 0], rcond=None)[0]
            return (f"w is held at one point, ({point[0]:.6g}, {point[1]:.6g}), only: the tilts "
                    "about two axes through it")
        a, b, c = free[:, 0]
        normal = np.array([b, c]) / np.hypot(b, c)
        point = centre - size * a / np.hypot(b, c) * normal
        direction = np.array([-normal[1], normal[0]])
        direction *= np.sign(direction[np.argmax(np.abs(direction))])
        point, direction = (np.where(np.abs(v) < 1e-12 * s, 0.0, v) + 0.0
                            for v, s in ((point, size), (direction, 1.0)))
        edges = self._edges_on_line(point, normal, size)
        on = f" (the {', '.join(edges)} edge{'s' if len(edges) > 1 else ''})" if edges else ""
        return (f"the rotation about the line through ({point[0]:.6g}, {point[1]:.6g}) along "
                f"({direction[0]:.6g}, {direction[1]:.6g}){on}, on which every constraint lies")

    def _edges_on_line(self, point, normal, size) -> list[str]:
        """Names of the geometry's edges that lie on the line (point, normal)."""
        ft = self.geometry.facet_tags
        out = []
        for name, tag in self.geometry.edges.items():
            segments = self._segments_of(ft.indices[ft.values == tag].astype(np.int32))
            gaps = [abs((x - point) @ normal) for seg in segments for x in seg]
            far = self.comm.allreduce(max(gaps, default=0.0), op=MPI.MAX)
            count = self.comm.allreduce(len(gaps), op=MPI.SUM)
            if count and far <= 1e-9 * size:
                out.append(name)
        return out

    def _segments_of(self, facets: np.ndarray) -> np.ndarray:
        """The (local) facets as segments, shape (n, 2, 2)."""
        fdim = self.mesh.topology.dim - 1
        nodes = compat.entities_to_geometry(self.mesh, fdim, facets)[:, :2]  # vertices
        return self.mesh.geometry.x[nodes][:, :, :2].reshape(-1, 2, 2)

    def _box(self) -> tuple[np.ndarray, float]:
        """Centre and diameter of the mesh's bounding box (global, cached)."""
        if getattr(self, "_box_cache", None) is None:
            x = self.mesh.geometry.x[:, :2]
            # (numpy-array buffers: the pickle-based allreduce compares arrays with min/max)
            lo = np.array(x.min(axis=0) if len(x) else np.full(2, np.inf))
            hi = np.array(x.max(axis=0) if len(x) else np.full(2, -np.inf))
            self.comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
            self.comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
            self._box_cache = (0.5 * (lo + hi), float(np.linalg.norm(hi - lo)))
        return self._box_cache

    def _solve_psi(self):
        sources = [s for d in self.defects if (s := d.psi_source(self)) is not None]
        if not sources:
            return None
        V = self.V[0][0]
        fdim = self.mesh.topology.dim - 1
        self.mesh.topology.create_connectivity(fdim, fdim + 1)
        dofs = fem.locate_dofs_topological(
            V, fdim, dolfinx.mesh.exterior_facet_indices(self.mesh.topology))
        return self._poisson(V, sources, dofs)

    def _poisson(self, V, sources, dofs):
        """Solve ``Lap psi = sum(sources)``, ``psi = 0`` on the boundary (unit strength)."""
        psi, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        a = fem.form(ufl.inner(ufl.grad(psi), ufl.grad(v)) * ufl.dx)
        L = fem.form(-sum(sources) * v * self._dx_src)
        bc = fem.dirichletbc(PETSc.ScalarType(0), dofs, V)
        A = assemble_matrix(a, bcs=[bc])
        A.assemble()
        b = assemble_vector(L)
        apply_lifting(b, [a], bcs=[[bc]])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(b, [bc])
        out = fem.Function(V, name="psi")
        ksp = self.create_ksp(A, "psi_")
        ksp.solve(b, out.x.petsc_vec)
        out.x.scatter_forward()
        for obj in (ksp, A, b):
            obj.destroy()
        return out

    def _build_forms(self):
        w, phi, lam = self.deflection, self.airy, self.strength
        D, E, beta = self.D, self.E, self._beta
        shapes = [s for d in self.defects if (s := d.reference_shape(self)) is not None]
        w0 = lam * sum(shapes) if shapes else None
        clamped = self.edge_tags(("clamped",))
        ds_clamped = self.measures.ds(clamped) if clamped else None

        # Fold lines change the bending energy itself (the slope jump is prescribed plastic
        # curvature): count them in it, so that an exact fold reports zero bending energy.
        folds = [d.energy(self) for d in self.defects if isinstance(d, FoldLine)]
        others = [d.energy(self) for d in self.defects if not isinstance(d, FoldLine)]
        dx, dS, ds = self.measures
        bending = energy.cip_energy(w - w0 if w0 is not None else w, self.bending_moments,
                                    D, beta, dx, dS, ds_clamped,
                                    h=self.cell_size) + sum(folds)
        stretching = energy.cip_energy(phi, self.membrane_compliance, 1.0 / E, beta,
                                       dx, dS, ds, h=self.cell_size)

        def coupling(f):
            return energy.coupling_energy(f, phi, dx, dS, ds, sign=COUPLING_FACET_SIGN)

        Pi = bending - stretching + coupling(w)
        for f in ([w0] if w0 is not None else []) + ([lam * self.psi] if self.psi else []):
            Pi -= coupling(f)
        Pi += sum(e for e in others if e is not None)
        self.Pi = Pi

        v, du = ufl.TestFunction(self.W), ufl.TrialFunction(self.W)
        F = ufl.derivative(Pi, self.evaluation_point, v)
        J = ufl.derivative(F, self.evaluation_point, du)
        dPi = _parameter_derivative(Pi, lam)
        self._F = fem.form(F)
        self._J = fem.form(J)
        self._F_lam = (fem.form(ufl.derivative(dPi, self.evaluation_point, v))
                       if dPi is not None else None)
        self._energy_forms = {
            "bending": fem.form(bending),
            "stretching": fem.form(stretching),
            "pi_fields": fem.form(Pi),
        }

    def _build_point_sources(self):
        terms = [t for d in self.defects for t in d.point_terms(self)]
        sources = []
        for field, index in FIELDS.items():
            mine = [t for t in terms if t.field == field]
            if mine:
                sources.append(PointSource(
                    self.W.sub(index),
                    np.array([t.point for t in mine]),
                    values=np.array([t.value for t in mine]),
                    gradients=np.array([t.gradient for t in mine]),
                ))
        return sources

    def create_ksp(self, A: PETSc.Mat, suffix: str, options: dict | None = None) -> PETSc.KSP:
        """A KSP on A under ``options_prefix + suffix`` with this plate's solver options."""
        prefix = self.options_prefix + suffix
        opts = PETSc.Options()
        for key, value in (options if options is not None else self.petsc_options).items():
            opts[prefix + key] = value
        ksp = PETSc.KSP().create(self.comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(A)
        ksp.setFromOptions()
        ksp.setUp()  # the factorisation reads its options (MUMPS ICNTL) here
        for key in (options if options is not None else self.petsc_options):
            opts.delValue(prefix + key)
        return ksp

    # --- the operations a Newton or continuation solver needs ---------------------------------
    def create_state(self) -> PETSc.Vec:
        """A state vector (ghosted, laid out as the mixed space's dofs)."""
        return self.u.x.petsc_vec.duplicate()

    def create_jacobian(self) -> PETSc.Mat:
        A = create_matrix(self._J)
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return A

    def create_residual(self) -> PETSc.Vec:
        return compat.create_vector(self._F.function_spaces[0])

    def set_state(self, x: PETSc.Vec | None, lam: float | None) -> None:
        """Load (x, lam) into the forms' evaluation point; None: the plate's current state.

        Never changes ``plate.u`` or ``plate.lam``.
        """
        x = self.u.x.petsc_vec if x is None else x
        if x.handle != self.evaluation_point.x.petsc_vec.handle:
            x.copy(self.evaluation_point.x.petsc_vec)
        self.evaluation_point.x.scatter_forward()
        self._lam.value = self._lam_value if lam is None else lam

    def residual(self, x: PETSc.Vec, lam: float, F: PETSc.Vec) -> None:
        """F(x, lam) = dPi/du, with Dirichlet rows ``x - 0`` so that the system stays square."""
        self.set_state(x, lam)
        with F.localForm() as f:
            f.set(0.0)
        assemble_vector(F, self._F)
        with F.localForm() as f:
            for source in self.point_sources:
                source.add_to_local(f.array_w, scale=float(self._lam.value))
        apply_lifting(F, [self._J], bcs=[self.bcs], x0=[self.evaluation_point.x.petsc_vec],
                      alpha=-1.0)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(F, self.bcs, self.evaluation_point.x.petsc_vec, -1.0)

    def jacobian(self, x: PETSc.Vec, lam: float, J: PETSc.Mat) -> None:
        """The symmetric, indefinite Hessian of Pi, identity rows/columns on Dirichlet dofs."""
        self.set_state(x, lam)
        J.zeroEntries()
        assemble_matrix(J, self._J, bcs=self.bcs)
        J.assemble()

    def dF_dlam(self, x: PETSc.Vec, lam: float, out: PETSc.Vec) -> None:
        """dF/dlam at (x, lam); zero on Dirichlet rows."""
        self.set_state(x, lam)
        with out.localForm() as o:
            o.set(0.0)
        if self._F_lam is not None:
            assemble_vector(out, self._F_lam)
        with out.localForm() as o:
            for source in self.point_sources:
                source.add_to_local(o.array_w, scale=1.0)
        out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(out, self.bcs, alpha=0.0)

    def residual_weights(self) -> PETSc.Vec:
        """Weights r of Newton's symmetric scaling (``newton.newton_solve``), cached.

        ``r = 1/sqrt(D)`` on w's rows and ``sqrt(E)`` on Phi's, so that the scaled residual
        ``r F`` and the scaled state ``x / r`` (``sqrt(D) w``, ``Phi / sqrt(E)``) both scale by
        sqrt(c) when E and D change by a factor c (w stays, Phi and the forces on w scale by
        c): Newton's iterates and tests then do not depend on the units. A Dirichlet row holds
        a value (``x - 0``): weighted as the force it stands for, ``1 / (r h^2)`` with h the
        mean cell size.
        """
        if self._weights is None:
            r = self.create_state()
            n = r.getLocalSize()
            D, E = self.material.D, self.material.E
            ra = np.empty(n)
            for (_, dofs), weight in ((self.V[0], D**-0.5), (self.V[1], E**0.5)):
                dofs = np.asarray(dofs)
                ra[dofs[dofs < n]] = weight
            cells = self.mesh.topology.index_map(self.mesh.topology.dim).size_global
            area = _global_sum(self.comm, fem.assemble_scalar(fem.form(
                fem.Constant(self.mesh, PETSc.ScalarType(1.0)) * ufl.dx(domain=self.mesh))))
            h2 = area / cells
            for bc in self.bcs:
                dofs, n_owned = bc.dof_indices()
                rows = dofs[:n_owned]
                ra[rows] = 1.0 / (ra[rows] * h2)
            r.array_w[:] = ra
            self._weights = r
        return self._weights

    def energies(self, x: PETSc.Vec | None = None, lam: float | None = None) -> dict:
        """Bending and stretching energies and Pi (global values) at (x, lam), by default at
        the plate's current state."""
        self.set_state(x, lam)
        values = {k: _global_sum(self.comm, fem.assemble_scalar(f))
                  for k, f in self._energy_forms.items()}
        points = sum(s.evaluate(self.evaluation_point) for s in self.point_sources)
        return {"bending": values["bending"], "stretching": values["stretching"],
                "pi": values["pi_fields"] + float(self._lam.value) * points}

    def functionals(self, x: PETSc.Vec, lam: float) -> dict:
        """What a continuation path records: energies and max |w|, |Phi|."""
        out = self.energies(x, lam)
        for name, index in FIELDS.items():
            dofs = self.V[index][1]
            n_owned = self.V[index][0].dofmap.index_map.size_local
            local = self.evaluation_point.x.array[dofs[:n_owned]]
            out[f"max_abs_{name}"] = self.comm.allreduce(
                float(np.max(np.abs(local))) if len(local) else 0.0, op=MPI.MAX)
        w_dofs = self.V[0][1][: self.V[0][0].dofmap.index_map.size_local]
        out["signed_w_max"] = self.signed_extreme(self.evaluation_point.x.array[w_dofs])
        return out

    def signed_extreme(self, values: np.ndarray) -> float:
        """The value of largest magnitude, with its sign (tells the w and -w branches apart)."""
        local = values[np.argmax(np.abs(values))] if len(values) else 0.0
        pairs = self.comm.allgather(float(local))
        return max(pairs, key=abs)

    def stability(self, x: PETSc.Vec | None = None, lam: float | None = None) -> int:
        """Number of unstable directions: #negative eigenvalues of J minus #free Phi dofs.

        MUMPS LDL^T inertia (SPEC §5); 0 means stable. The matrix is Newton's, and so is the
        factorisation (with the default linear solver): only the numeric factorisation is
        redone, MUMPS's analysis is kept.
        """
        from fvk_dolfinx.newton import DEFAULT_SNES_OPTIONS, workspace

        ws = workspace(self)
        self.jacobian(x, lam, ws.J)
        if ws.snes is None:
            ws.snes_for(self.options_prefix, DEFAULT_SNES_OPTIONS | dict(self.petsc_options))
        if _gives_inertia(ws.settings):
            ksp = ws.snes.getKSP()
        else:
            if getattr(self, "_inertia_ksp", None) is None:
                self._inertia_ksp = self.create_ksp(ws.J, "inertia_", INERTIA_OPTIONS)
            ksp = self._inertia_ksp
        negative = self.inertia_of(ksp, ws.J)[0]
        return int(negative) - self.n_free_airy

    @staticmethod
    def inertia_of(ksp: PETSc.KSP, J: PETSc.Mat) -> tuple[int, int, int]:
        """(negative, zero, positive) of J from a MUMPS LDL^T KSP (refactored numerically)."""
        ksp.setOperators(J)
        ksp.setUp()
        return tuple(int(n) for n in ksp.getPC().getFactorMatrix().getInertia())

    def stability_from_inertia(self, negative: int, zero: int, positive: int) -> int:
        """The stability count from the inertia of this plate's J (for a solver that has it)."""
        return int(negative) - self.n_free_airy

    def destroy(self) -> None:
        """Free the PETSc objects kept between solves (SNES, matrix, factors)."""
        ws = getattr(self, "_newton", None)
        if ws is not None:
            ws.destroy()
            self._newton = None
        if getattr(self, "_inertia_ksp", None) is not None:
            self._inertia_ksp.destroy()
            self._inertia_ksp = None
        if getattr(self, "_weights", None) is not None:
            self._weights.destroy()
            self._weights = None

    # --- checkpoints ----------------------------------------------------------------------
    def _owned_dof_keys(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For this rank's owned dofs of W: local index, field (0: w, 1: Phi), coordinates."""
        if getattr(self, "_dof_keys", None) is None:
            n = self.W.dofmap.index_map.size_local * self.W.dofmap.index_map_bs
            index, field, xy = [], [], []
            for k, (V, dofs) in enumerate(self.V):
                dofs = np.asarray(dofs)
                mine = dofs < n
                index.append(dofs[mine])
                field.append(np.full(np.count_nonzero(mine), k, dtype=np.int8))
                xy.append(V.tabulate_dof_coordinates()[mine, :2])
            self._dof_keys = tuple(np.concatenate(a) for a in (index, field, xy))
        return self._dof_keys

    def checkpoint_layout(self) -> dict:
        """What identifies this discretisation in a checkpoint (collective, cached): global
        vertex, cell and dof counts, the degree, and a hash of the sorted vertex coordinates
        (rounded to 1e-9 of the plate size). State files are written by dof coordinates, so
        they can be read with any number of ranks ("partition_independent")."""
        if getattr(self, "_layout", None) is None:
            msh, tdim = self.mesh, self.mesh.topology.dim
            n_vertices = msh.topology.index_map(0).size_local
            msh.topology.create_connectivity(0, tdim)
            nodes = compat.entities_to_geometry(
                msh, 0, np.arange(n_vertices, dtype=np.int32)).ravel()
            grid = 1e-9 * self._box()[1]
            key = np.round(msh.geometry.x[nodes, :2] / grid).astype(np.int64)
            gathered = self.comm.gather(key, root=0)
            digest = None
            if self.comm.rank == 0:
                allkeys = np.concatenate(gathered)
                allkeys = allkeys[np.lexsort(allkeys.T[::-1])]
                digest = hashlib.sha256(np.ascontiguousarray(allkeys).tobytes()).hexdigest()[:16]
            self._layout = {
                "vertices": msh.topology.index_map(0).size_global,
                "cells": msh.topology.index_map(tdim).size_global,
                "degree": self.degree,
                "dofs": self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs,
                "mesh_hash": self.comm.bcast(digest, root=0),
                "partition_independent": True,
            }
        return dict(self._layout)

    def write_state(self, x: PETSc.Vec, lam: float, path: str) -> None:
        """Write (x, lam) atomically, keyed by dof coordinates (collective): the file can be
        read with any number of ranks (:meth:`read_state`). numpy ``.npz`` content. Rank 0
        writes (:func:`fvk_dolfinx.io.atomic_write`: a failure is raised on every rank)."""
        from fvk_dolfinx.io import atomic_write

        index, field, xy = self._owned_dof_keys()
        layout = json.dumps(self.checkpoint_layout())  # collective: not under the rank test
        parts = self.comm.gather((field, xy, x.array_r[index].copy()), root=0)

        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, field=np.concatenate([p[0] for p in parts]),
                         xy=np.concatenate([p[1] for p in parts]),
                         values=np.concatenate([p[2] for p in parts]), lam=float(lam),
                         layout=layout)
                f.flush()
                os.fsync(f.fileno())

        atomic_write(self.comm, path, write, collective=False)

    def read_state(self, path: str) -> tuple[PETSc.Vec, float]:
        """Read a :meth:`write_state` file into a new state vector (any number of ranks).

        Every owned dof takes the value written at its coordinates (the nearest written dof
        of its field, which must lie within 1e-9 of the plate size); raises ValueError if the
        file was written for another mesh or degree."""
        from scipy.spatial import cKDTree

        with np.load(path) as data:
            field, xy, values = data["field"], data["xy"], data["values"]
            lam, layout = float(data["lam"]), json.loads(str(data["layout"]))
        mine = self.checkpoint_layout()
        if any(layout.get(k) != mine[k] for k in ("vertices", "cells", "degree", "mesh_hash")):
            raise ValueError(f"{path} was written for another mesh or degree ({layout}); this "
                             f"plate: {mine}")
        index, own_field, own_xy = self._owned_dof_keys()
        x = self.create_state()
        out = x.array_w
        tol = 1e-9 * self._box()[1]
        worst = 0.0
        for k in (0, 1):
            tree = cKDTree(xy[field == k])
            dist, where = tree.query(own_xy[own_field == k])
            out[index[own_field == k]] = values[field == k][where]
            worst = max(worst, float(np.max(dist, initial=0.0)))
        worst = self.comm.allreduce(worst, op=MPI.MAX)
        if worst > tol:
            raise ValueError(f"{path}: a dof of this plate is {worst:.2e} from every written "
                             "dof; the file belongs to another mesh")
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return x, lam

    # --- solving ------------------------------------------------------------------------------
    def solve(self, initial=None, *, perturbation=None, amplitude: float = 1e-2,
              snes_options: dict | None = None, verbose: bool = False,
              warn_unstable: bool = False):
        """Newton (PETSc SNES) from an initial state, at ``plate.lam``; returns an
        :class:`FvKState`. On success ``plate.u`` is the solution.

        Args:
            initial: a previous FvKState, a Function of the mixed space, or None (the current
                state of the plate, zero at first).
            perturbation: a callable ``x -> w(x)`` (numpy, shape (3, N) -> (N,)) added to the
                deflection of the initial state, scaled so that its max is ``amplitude``; the
                way to leave the flat state for a buckled branch. If Newton comes back to the
                start (``max|w - w_start| <= 1e-6 max(amplitude, max|w_start|)``: the
                perturbation decayed), the state says so (``returned_to_start``) and a
                :class:`SolveWarning` is issued (rank 0).
            snes_options: overrides of the SNES defaults (``newton.DEFAULT_SNES_OPTIONS``).
            verbose: print Newton's residuals (rank 0).
            warn_unstable: also count the unstable directions of the result (one LDL^T
                factorisation, cached on the state) and warn if there are any.

        Raises:
            NewtonError: then ``plate.u`` is the initial guess (with the perturbation) and
            ``plate.lam`` the strength of that guess: ``initial.lam`` for an FvKState, else
            unchanged.
        """
        from fvk_dolfinx.newton import NewtonError, newton_solve
        from fvk_dolfinx.state import FvKState

        start_lam = self.lam
        if initial is not None:
            source = initial.u if isinstance(initial, FvKState) else initial
            self.u.x.array[:] = source.x.array
            if isinstance(initial, FvKState):
                start_lam = initial.lam
        V0, w_dofs = self.V[0]
        start_w = None
        if perturbation is not None:
            bump = fem.Function(V0)
            bump.interpolate(perturbation)
            peak = self.comm.allreduce(float(np.max(np.abs(bump.x.array), initial=0.0)),
                                       op=MPI.MAX)
            if peak == 0:
                raise ValueError("the perturbation is zero on the mesh")
            start_w = self.u.x.array[w_dofs].copy()
            self.u.x.array[w_dofs] += amplitude / peak * bump.x.array
        try:
            iterations, residual = newton_solve(self, snes_options, verbose)
        except NewtonError:
            self._lam_value = start_lam
            raise
        finally:
            self.u.x.scatter_forward()  # newton_solve wrote the owned values only
        state = FvKState(self, self.u.copy(), self.lam, iterations, residual)
        if start_w is not None:
            state.returned_to_start = self._back_at(start_w, amplitude)
            if state.returned_to_start:
                self._warn(f"the perturbation (amplitude {amplitude:g}) decayed: Newton came "
                           f"back to the start state at lam = {self.lam:g}; the start is "
                           "stable against it there, or the amplitude is too small to leave "
                           "its basin (try a larger amplitude or another shape)")
        if warn_unstable and state.stability > 0:
            self._warn(f"the state found at lam = {self.lam:g} has {state.stability} unstable "
                       "direction(s): it is a saddle of Pi, not what a physical plate settles "
                       "into (perturb it, e.g. along the buckling mode, and solve again)")
        return state

    def _back_at(self, start_w: np.ndarray, amplitude: float) -> bool:
        """Whether w is (numerically) the start's w again (collective)."""
        w = self.u.x.array[self.V[0][1]]
        n = self.V[0][0].dofmap.index_map.size_local
        gap = self.comm.allreduce(float(np.max(np.abs(w[:n] - start_w[:n]), initial=0.0)),
                                  op=MPI.MAX)
        size = self.comm.allreduce(float(np.max(np.abs(start_w[:n]), initial=0.0)), op=MPI.MAX)
        return gap <= 1e-6 * max(abs(amplitude), size)

    def _warn(self, message: str) -> None:
        if self.comm.rank == 0:
            warnings.warn(message, SolveWarning, stacklevel=3)
