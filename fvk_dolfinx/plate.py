"""The Föppl–von Kármán plate problem: the mixed functional Pi(w, Phi), its derivatives and
the point sources, on a tagged geometry (docs/theory.md, "The functional" and "The
discretisation").

:class:`FvKPlate` writes Pi once (CIP bending and membrane parts, the coupling and every
source), takes the residual ``F = dPi/du`` and the Jacobian with ``ufl.derivative``, and offers
the operations a Newton or continuation solver needs: ``residual``, ``jacobian``, ``dF_dlam``,
``functionals`` and ``stability`` on PETSc vectors, at a strength parameter ``lam`` that scales
every source at once. How the plate is held (edges, pins, rigid modes) is
:mod:`fvk_dolfinx.supports`; its state files are :mod:`fvk_dolfinx.checkpoint`.
"""

from __future__ import annotations

import contextlib
import numbers
import warnings
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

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

from fvk_dolfinx import compat, energy, forms, holes, supports
from fvk_dolfinx.checkpoint import Checkpoint
from fvk_dolfinx.defects import Defect, FoldLine
from fvk_dolfinx.foundation import Foundation, check_foundation
from fvk_dolfinx.loads import BoundaryLoad, MembraneLoad, check_load
from fvk_dolfinx.material import Material
from fvk_dolfinx.point_sources import PointSource
from fvk_dolfinx.solvers import la
from fvk_dolfinx.solvers.newton import (
    DEFAULT_SNES_OPTIONS,
    NewtonError,
    newton_solve,
    release_workspace,
    workspace,
)
from fvk_dolfinx.state import FvKState
from fvk_dolfinx.supports import EDGE_KINDS
from fvk_dolfinx.utils import global_max, global_sum

__all__ = [
    "COUPLING_FACET_SIGN",
    "EDGE_KINDS",
    "FIELDS",
    "FvKPlate",
    "Measures",
    "SolveWarning",
    "cell_size",
]

FIELDS = {"deflection": 0, "airy": 1}
COUPLING_FACET_SIGN = -1.0  # see energy.coupling_energy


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


def _parameter_derivative(form: ufl.Form, variable) -> ufl.Form | None:
    """d(form)/d(variable) for a form whose integrands contain the ufl.variable ``variable``."""
    integrals = [ig.reconstruct(integrand=ufl.diff(ig.integrand(), variable))
                 for ig in form.integrals()]
    return ufl.Form(integrals) if integrals else None


def _as_pins(pins) -> tuple:
    """The pins as a tuple of points; None means no pins. A lone name or ``(x, y)`` is refused
    (iterating it would read each letter or number as a pin of its own)."""
    if pins is None:
        return ()
    lone = isinstance(pins, str) or not isinstance(pins, Iterable)
    if lone or any(isinstance(p, numbers.Real) for p in pins):
        raise TypeError(f"pins = {pins!r} is not allowed; pins must be a list of points "
                        f"(names or (x, y)), e.g. pins=[{pins!r}] for one pin, or None for none")
    return tuple(pins)


def _defect_list(defects) -> tuple:
    """The plate's sources as a tuple: None is none, a single defect a list of one."""
    if defects is None:
        return ()
    if isinstance(defects, Defect):
        return (defects,)
    if isinstance(defects, (str, bytes, dict)) or not hasattr(defects, "__iter__"):
        raise TypeError(f"defects = {defects!r} is not allowed: give a list of objects of "
                        "fvk_dolfinx.defects (or None for none)")
    return tuple(defects)


def _check_arguments(geometry, material, defects, degree, beta) -> float:
    """Refuse arguments FvKPlate cannot use; the penalty beta (its default ``2 degree^2``)."""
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
    order = compat.coordinate_degree(geometry.mesh)
    if order not in (1, 2):
        raise ValueError(f"a mesh of geometric order {order} is not supported: the point "
                         "sources pull back through triangles of order 1 or 2; build with "
                         "order=1 or order=2")
    return beta


def cell_size(mesh: dolfinx.mesh.Mesh) -> fem.Function:
    """DG0 cell size: the largest distance between a cell's vertices, on owned and ghost cells.

    On straight triangles it is exactly ufl.CellDiameter (so affine results do not change); it
    also serves curved (order-2) cells, where CellDiameter is not defined. The vertices are the
    first three geometry nodes of each cell.
    """
    DG0 = fem.functionspace(mesh, ("DG", 0))
    x = mesh.geometry.x[compat.geometry_dofmap(mesh)[:, :3], :2]  # (cells, 3, 2), with ghosts
    sides = np.linalg.norm(x - np.roll(x, 1, axis=1), axis=2)
    h = fem.Function(DG0, name="cell_size")
    cells = np.arange(len(x), dtype=np.int32)
    h.x.array[DG0.dofmap.list[cells, 0]] = sides.max(axis=1)
    return h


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
            ``d_n w = 0`` (Nitsche). Simply supported: also ``w = 0``. Every kind holds w
            only: the membrane is traction-free (``Phi = d_n Phi = 0``) on all edges, so on
            a flat state a defect near a clamped edge feels the free-edge force
            (docs/theory.md, "Boundary conditions").
        pins: points (names or ``(x, y)``, mesh nodes) where ``w = 0``, to remove the rigid
            modes ``{1, x, y}`` of a free plate (the paper pins three or four corners); None or
            ``()``: no pins.
        degree: Lagrange degree of w and Phi (>= 2).
        beta: interior-penalty parameter; default ``2 degree^2`` (8 for P2, 18 for P3; the
            membrane block loses definiteness below about 10 for P3). Results must not
            depend on it beyond discretisation error.
        strength: the load parameter lam that multiplies every source.
        petsc_options: options of the linear solves (Newton, stability), under
            ``options_prefix``; default: MUMPS LDL^T (it also gives the inertia).
        factor: how MUMPS stores that factor (:class:`~fvk_dolfinx.solvers.la.MumpsFactor`:
            Block Low-Rank, out of core, workspace); default ``MumpsFactor()``: full rank
            (BLR from ``la.BLR_MIN_UNKNOWNS`` unknowns if set). ``petsc_options`` override it.
        options_prefix: PETSc options prefix, the same on all ranks.
        foundation: an elastic (Winkler) foundation ``k/2 int (w - f)^2`` under the sheet
            (:class:`~fvk_dolfinx.foundation.Foundation`), or None. Not scaled by the
            strength; it holds w's rigid modes, so no pins are needed with it.
        membrane_load: a uniform far-field membrane stress on the outer boundary
            (:class:`~fvk_dolfinx.loads.MembraneLoad`), scaled by the strength like the
            sources: ``Phi = lam Phi_ff``, ``d_n Phi = lam d_n Phi_ff`` there; None: free of
            traction.
        void_eps: a geometry with meshed holes (:mod:`fvk_dolfinx.holes`): None (default)
            makes Phi exactly affine in each hole; a number eps in (0, 1) makes the holes a
            soft material of modulus ``eps E`` instead (a cross-check; its rows carry 1/eps).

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
        pins: Sequence[Any] | None = (),
        degree: int = 2,
        beta: float | None = None,
        strength: float = 1.0,
        petsc_options: dict | None = None,
        options_prefix: str = "fvk_",
        factor: la.MumpsFactor | None = None,
        foundation: Foundation | None = None,
        membrane_load: MembraneLoad | None = None,
        void_eps: float | None = None,
    ):
        if isinstance(geometry, dolfinx.mesh.Mesh):
            geometry = supports.MeshGeometry(geometry)
        defects = _defect_list(defects)
        beta = _check_arguments(geometry, material, defects, degree, beta)
        self.geometry = geometry
        self.mesh = geometry.mesh
        self.comm = self.mesh.comm
        self.material = material
        self.defects = defects
        self.degree = int(degree)
        self.beta = float(beta)
        self.options_prefix = options_prefix
        self.edge_kinds = supports.check_edges(geometry, edges or {})
        self.pins = _as_pins(pins)  # kept: a plate of another degree is built alike (adaptivity)
        self.foundation = check_foundation(foundation)
        self.membrane_load = check_load(membrane_load)

        msh = self.mesh
        element = basix.ufl.element("Lagrange", msh.basix_cell(), self.degree)
        self.W = fem.functionspace(msh, basix.ufl.mixed_element([element, element]))
        self.V = [compat.collapse(self.W.sub(i)) for i in range(2)]  # (space, dofs in W) per field
        unknowns = self.W.dofmap.index_map.size_global * self.W.dofmap.index_map_bs
        self.petsc_options = (la.MUMPS_LDLT | (factor or la.MumpsFactor()).options(unknowns)
                              | dict(petsc_options or {}))
        # Two Functions: ``u`` is the plate's current state (what the next solve starts from,
        # changed only by a solve or by the user); the forms are compiled on
        # ``evaluation_point``, which every operation loads its (x, lam) into, so that evaluating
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

        self._inertia_ksp = None  # only for linear solvers that give no inertia
        self._weights = None  # residual weights of Newton's stopping test (residual_weights)
        self._chords = None  # boundary_chords, computed at the first call
        self._checkpoint = Checkpoint(self)
        self.holes = holes.hole_model(self, void_eps)  # --- holes hook (None without holes)
        supports.check_point_terms(self)
        self.airy_boundary = fem.Function(self.V[1][0], name="airy_boundary")  # Phi's values
        self.bcs, self.n_free_airy = supports.boundary_conditions(self, self.pins)
        # --- applied membrane load hook (fvk_dolfinx.loads): Phi's outer values follow lam
        self._load = (BoundaryLoad(self, self.membrane_load)
                      if self.membrane_load is not None else None)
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
                                 f"{supports.known_names('points', self.geometry.points)}")
            return np.asarray(self.geometry.points[site], dtype=float)
        xy = np.asarray(site, dtype=float).ravel()
        if xy.shape not in ((2,), (3,)) or not np.all(np.isfinite(xy)):
            raise ValueError(f"a defect site must be a point name or (x, y), not {site!r}")
        return np.array([xy[0], xy[1], 0.0])

    def dx(self, region: str | None = None, *, holes: bool = False):
        """Cell measure for sources, over a named region or the whole sheet (and its holes
        too with ``holes=True``: the measure of stretching growth, fvk_dolfinx.holes)."""
        if region is None:
            if self.holes is not None and not holes:  # --- holes hook: the sheet only
                return self.holes.sheet_dx(self._dx_src)
            return self._dx_src
        if region not in self.geometry.regions:
            raise ValueError(f"unknown region {region!r}; the geometry's regions are: "
                             f"{supports.known_names('regions', self.geometry.regions)}")
        return self._dx_src(self.geometry.regions[region])

    def curve_measure(self, curve: str):
        """The interior-facet measure of a named interior curve (fold and dislocation lines)."""
        if curve in self.geometry.edges:
            raise ValueError(f"curve {curve!r} is a boundary edge; fold lines must be interior "
                             "curves of the geometry")
        if curve not in self.geometry.curves:
            raise ValueError(f"unknown curve {curve!r}; the geometry's tagged curves are: "
                             f"{supports.known_names('curves', self.geometry.curves)}")
        return self.measures.dS(self.geometry.curves[curve])

    def bending_moments(self, w):
        """``M(w)`` with this plate's D and nu (UFL)."""
        return energy.bending_moments(w, self.D, self.nu)

    def membrane_compliance(self, phi):
        """``N(Phi)`` with this plate's E and nu (UFL)."""
        return energy.membrane_compliance(phi, self.E, self.nu)

    def fold_energy(self, curve: str, kink):
        """Pi term of a prescribed ``[[d_n w]] = kink`` on the named curve."""
        return energy.fold_energy(self.deflection, self.bending_moments, self.D,
                                  self._beta, kink, self.curve_measure(curve), self.cell_size)

    # --- the boundary (fvk_dolfinx.supports) ----------------------------------------------
    def edge_tags(self, kinds: Sequence[str]) -> tuple[int, ...]:
        """The facet tags of the edges of the given kinds (e.g. ``("clamped",)``)."""
        return supports.edge_tags(self.geometry, self.edge_kinds, kinds)

    def boundary_chords(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole boundary as segments (n, 2, 2), and for each the distance within which a
        point outside it still counts as on the true boundary (the chord's sagitta on a curved
        boundary); see :func:`fvk_dolfinx.supports.boundary_chords`. Collective; cached."""
        if self._chords is None:
            self._chords = supports.boundary_chords(self.mesh)
        return self._chords

    def curve_vertices(self, name: str) -> np.ndarray:
        """The mesh vertices on a named curve or edge, in order along it (n, 2); collective.

        A closed curve starts and ends at the same vertex. Raises ValueError for an unknown
        name or a curve that branches.
        """
        return supports.curve_vertices(self.mesh, self.geometry, name)

    # --- set-up -----------------------------------------------------------------------------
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
        foundation = None
        if self.foundation is not None:  # --- foundation hook (fvk_dolfinx.foundation)
            foundation = self.foundation.energy(self)

        def plain_coupling(f):
            return energy.coupling_energy(f, phi, dx, dS, ds, sign=COUPLING_FACET_SIGN)

        if self.holes is not None:  # --- holes hook: w terms on the sheet, Phi affine in holes
            bending, stretching, plain_coupling = self.holes.energies(
                self, w - w0 if w0 is not None else w, phi, ds_clamped, beta,
                COUPLING_FACET_SIGN)
            bending += sum(folds)
        if self._load is not None:  # --- applied membrane load hook: d_n Phi = lam d_n Phi_ff
            stretching += self._load.stretching_terms(self, phi)

        def coupling(f):
            c = plain_coupling(f)
            if self._load is not None:  # --- applied membrane load hook: exterior slope
                c += self._load.coupling_terms(self, f, COUPLING_FACET_SIGN)
            return c

        # Pi = bending - stretching + rest (+ foundation): each term compiled once
        rest = coupling(w)
        for f in ([w0] if w0 is not None else []) + ([lam * self.psi] if self.psi else []):
            rest -= coupling(f)
        rest += sum(e for e in others if e is not None)
        Pi = bending - stretching + rest + (foundation if foundation is not None else 0)
        self.Pi = Pi

        # Compiled at first use and shared with other plates where the UFL is the same
        # (fvk_dolfinx.forms): the residual in two parts, the fields' (the same for all
        # sources) and the sources' (the terms with lam, None without any).
        u, v, du = self.evaluation_point, ufl.TestFunction(self.W), ufl.TrialFunction(self.W)
        fields, sources = forms.split_by(Pi, self._lam)
        dPi = _parameter_derivative(sources, lam) if sources is not None else None
        self.forms = forms.FormSet(compat.coordinate_degree(self.mesh))
        for name, form in (("residual", ufl.derivative(fields, u, v)),
                           ("residual_sources", sources and ufl.derivative(sources, u, v)),
                           ("jacobian", ufl.derivative(ufl.derivative(Pi, u, v), u, du)),
                           ("residual_lam", dPi and ufl.derivative(dPi, u, v)),
                           ("bending", bending), ("stretching", stretching),
                           *zip(("rest", "rest_sources"), forms.split_by(rest, self._lam)),
                           ("foundation", foundation)):
            self.forms.add(name, form)

    # the compiled residual (fields' part), Jacobian and dF/dlam (None without sources)
    _F = property(lambda self: self.forms["residual"])
    _J = property(lambda self: self.forms["jacobian"])
    _F_lam = property(lambda self: self.forms["residual_lam"])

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
        """A KSP on A (set up: factored) under ``options_prefix + suffix`` with this plate's
        solver options, or ``options``."""
        options = self.petsc_options if options is None else options
        return la.create_ksp(self.comm, self.options_prefix + suffix, options, A)

    # --- the operations a Newton or continuation solver needs ---------------------------------
    def create_state(self) -> PETSc.Vec:
        """A state vector (ghosted, laid out as the mixed space's dofs)."""
        return self.u.x.petsc_vec.duplicate()

    def create_jacobian(self) -> PETSc.Mat:
        A = None if self.holes is None else self.holes.create_jacobian(self._J, self.bcs)
        A = create_matrix(self._J) if A is None else A  # (holes hook: T^T J T's pattern)
        A.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        return A

    def create_residual(self) -> PETSc.Vec:
        return compat.create_vector(self._F.function_spaces[0])

    def set_state(self, x: PETSc.Vec | None, lam: float | None) -> None:
        """Load (x, lam) into the forms' evaluation point; None: the plate's current state.

        Never changes ``plate.u`` or ``plate.lam`` (on a plate with holes it sets the inert
        follower entries of x from their masters, fvk_dolfinx.holes.AffineConstraint).
        """
        x = self.u.x.petsc_vec if x is None else x
        if self.holes is not None:  # --- holes hook: Phi affine in the holes (inert entries)
            self.holes.project(x)
        if x.handle != self.evaluation_point.x.petsc_vec.handle:
            x.copy(self.evaluation_point.x.petsc_vec)
        self.evaluation_point.x.scatter_forward()
        self._lam.value = self._lam_value if lam is None else lam
        if self._load is not None:  # --- applied membrane load hook: Phi = lam Phi_ff outside
            self._load.set_strength(float(self._lam.value))

    def residual(self, x: PETSc.Vec, lam: float, F: PETSc.Vec) -> None:
        """F(x, lam) = dPi/du, with Dirichlet rows ``x - 0`` so that the system stays square."""
        self.set_state(x, lam)
        with F.localForm() as f:
            f.set(0.0)
        assemble_vector(F, self._F)
        if (sources := self.forms["residual_sources"]) is not None:
            assemble_vector(F, sources)
        with F.localForm() as f:
            for source in self.point_sources:
                source.add_to_local(f.array_w, scale=float(self._lam.value))
        apply_lifting(F, [self._J], bcs=[self.bcs], x0=[self.evaluation_point.x.petsc_vec],
                      alpha=-1.0)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(F, self.bcs, self.evaluation_point.x.petsc_vec, -1.0)
        if self.holes is not None:  # --- holes hook: T^T F
            self.holes.reduce(F)

    def jacobian(self, x: PETSc.Vec, lam: float, J: PETSc.Mat) -> None:
        """The symmetric, indefinite Hessian of Pi, identity rows/columns on Dirichlet dofs."""
        self.set_state(x, lam)
        J.zeroEntries()
        if self.holes is not None and self.holes.assemble_jacobian(self._J, self.bcs, J):
            return  # --- holes hook: T^T J T + I on the followers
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
        lam = float(self._lam.value)
        if self._load is not None:  # --- applied membrane load hook: d(lam Phi_ff)/dlam
            self._load.add_strength_derivative(out, self._J, self.bcs, lam)
        out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(out, self.bcs, alpha=0.0)
        if self._load is not None:
            self._load.set_strength_rows(out, self.bcs, lam)
        if self.holes is not None:  # --- holes hook: T^T
            self.holes.reduce(out)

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
            area = global_sum(self.comm, fem.assemble_scalar(fem.form(
                fem.Constant(self.mesh, PETSc.ScalarType(1.0)) * ufl.dx(domain=self.mesh))))
            h2 = area / cells
            for bc in self.bcs:
                dofs, n_owned = bc.dof_indices()
                rows = dofs[:n_owned]
                ra[rows] = 1.0 / (ra[rows] * h2)
            if self.holes is not None:  # --- holes hook: the soft holes' Phi rows
                self.holes.scale_weights(self, ra, h2)
            r.array_w[:] = ra
            self._weights = r
        return self._weights

    def energies(self, x: PETSc.Vec | None = None, lam: float | None = None) -> dict:
        """Bending and stretching energies and Pi (global values) at (x, lam), by default at
        the plate's current state."""
        self.set_state(x, lam)
        names = ("bending", "stretching", "rest", "rest_sources", "foundation")
        values = {k: global_sum(self.comm, fem.assemble_scalar(self.forms[k]))
                  for k in names if self.forms.ufl_form(k) is not None}
        points = sum(s.evaluate(self.evaluation_point) for s in self.point_sources)
        out = {"bending": values["bending"], "stretching": values["stretching"],
               "pi": (values["bending"] - values["stretching"] + values.get("rest", 0.0)
                      + values.get("rest_sources", 0.0) + values.get("foundation", 0.0)
                      + float(self._lam.value) * points)}
        if "foundation" in values:
            out["foundation"] = values["foundation"]
        return out

    def functionals(self, x: PETSc.Vec, lam: float) -> dict:
        """What a continuation path records: energies and max |w|, |Phi|."""
        out = self.energies(x, lam)
        for name, index in FIELDS.items():
            dofs = self.V[index][1]
            n_owned = self.V[index][0].dofmap.index_map.size_local
            local = self.evaluation_point.x.array[dofs[:n_owned]]
            out[f"max_abs_{name}"] = global_max(
                self.comm, float(np.max(np.abs(local))) if len(local) else 0.0)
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

        MUMPS LDL^T inertia (docs/theory.md, "Solving and stability"); 0 means stable. The
        matrix is Newton's, and so is the factorisation (with the default linear solver): only
        the numeric factorisation is redone, MUMPS's analysis is kept.
        """
        ws = workspace(self)
        self.jacobian(x, lam, ws.J)
        if ws.snes is None:
            ws.snes_for(self.options_prefix, DEFAULT_SNES_OPTIONS | dict(self.petsc_options))
        if la.gives_inertia(ws.settings):
            ksp = ws.snes.getKSP()
        else:
            if self._inertia_ksp is None:
                self._inertia_ksp = self.create_ksp(ws.J, "inertia_", la.MUMPS_LDLT)
            ksp = self._inertia_ksp
        negative = self.inertia_of(ksp, ws.J)[0]
        return int(negative) - self.n_free_airy

    @staticmethod
    def inertia_of(ksp: PETSc.KSP, J: PETSc.Mat) -> tuple[int, int, int]:
        """(negative, zero, positive) of J from a MUMPS LDL^T KSP (refactored numerically)."""
        return la.inertia(ksp, J)

    def stability_from_inertia(self, negative: int, zero: int, positive: int) -> int:
        """The stability count from the inertia of this plate's J (for a solver that has it)."""
        return int(negative) - self.n_free_airy

    def destroy(self) -> None:
        """Free the PETSc objects kept between solves (SNES, matrix, factors)."""
        release_workspace(self)
        if getattr(self, "_inertia_ksp", None) is not None:
            self._inertia_ksp.destroy()
            self._inertia_ksp = None
        if getattr(self, "_weights", None) is not None:
            self._weights.destroy()
            self._weights = None

    # --- checkpoints (fvk_dolfinx.checkpoint) ---------------------------------------------
    def checkpoint_layout(self) -> dict:
        """What identifies this discretisation in a checkpoint (collective, cached): global
        vertex, cell and dof counts, the degree, and a hash of the sorted vertex coordinates
        (rounded to 1e-9 of the plate size). State files are written by dof coordinates, so
        they can be read with any number of ranks ("partition_independent")."""
        return self._checkpoint.layout()

    def write_state(self, x: PETSc.Vec, lam: float, path: str) -> None:
        """Write (x, lam) atomically, keyed by dof coordinates (collective): the file can be
        read with any number of ranks (:meth:`read_state`). numpy ``.npz`` content. Rank 0
        writes (:func:`fvk_dolfinx.io.atomic_write`: a failure is raised on every rank)."""
        self._checkpoint.write(x, lam, path)

    def read_state(self, path: str) -> tuple[PETSc.Vec, float]:
        """Read a :meth:`write_state` file into a new state vector (any number of ranks).

        Every owned dof takes the value written at its coordinates (the nearest written dof
        of its field, which must lie within 1e-9 of the plate size); raises ValueError if the
        file was written for another mesh or degree."""
        return self._checkpoint.read(path)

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
            peak = global_max(self.comm, float(np.max(np.abs(bump.x.array), initial=0.0)))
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
        if self.holes is not None:  # --- holes hook: the followers exactly from their masters
            self.holes.project(self.u.x.petsc_vec)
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
        gap = global_max(self.comm, float(np.max(np.abs(w[:n] - start_w[:n]), initial=0.0)))
        size = global_max(self.comm, float(np.max(np.abs(start_w[:n]), initial=0.0)))
        return gap <= 1e-6 * max(abs(amplitude), size)

    def _warn(self, message: str) -> None:
        if self.comm.rank == 0:
            warnings.warn(message, SolveWarning, stacklevel=3)
