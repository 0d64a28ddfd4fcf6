"""The Föppl–von Kármán plate problem: the mixed functional Pi(w, Phi), its derivatives, the
boundary conditions and the point sources, on a tagged geometry (SPEC §1–§5).

:class:`FvKPlate` writes Pi once (CIP bending and membrane parts, the coupling and every
source), takes the residual ``F = dPi/du`` and the Jacobian with ``ufl.derivative``, and offers
the operations a Newton or continuation solver needs: ``residual``, ``jacobian``, ``dF_dlam``,
``functionals`` and ``stability`` on PETSc vectors, at a strength parameter ``lam`` that scales
every source at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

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
    create_vector,
    set_bc,
)

from fvk_dolfinx import energy
from fvk_dolfinx.defects import Defect, FoldLine
from fvk_dolfinx.material import Material
from fvk_dolfinx.point_sources import PointSource

EDGE_KINDS = ("free", "clamped", "simply_supported")
FIELDS = {"deflection": 0, "airy": 1}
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


def _global_sum(comm, value):
    return comm.allreduce(value, op=MPI.SUM)


def _parameter_derivative(form: ufl.Form, variable) -> ufl.Form | None:
    """d(form)/d(variable) for a form whose integrands contain the ufl.variable ``variable``."""
    integrals = [ig.reconstruct(integrand=ufl.diff(ig.integrand(), variable))
                 for ig in form.integrals()]
    return ufl.Form(integrals) if integrals else None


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
        if geometry.mesh.geometry.cmap.degree != 1:
            raise ValueError(f"a mesh of geometric order {geometry.mesh.geometry.cmap.degree} "
                             "is not supported: the interior penalty (CellDiameter) and the "
                             "point sources need affine triangles; build with order=1")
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

        msh = self.mesh
        element = basix.ufl.element("Lagrange", msh.basix_cell(), self.degree)
        self.W = fem.functionspace(msh, basix.ufl.mixed_element([element, element]))
        self.V = [self.W.sub(i).collapse() for i in range(2)]  # (space, dofs in W) per field
        self.u = fem.Function(self.W, name="state")
        self.deflection, self.airy = ufl.split(self.u)
        self.x = ufl.SpatialCoordinate(msh)
        # Numbers enter the forms as Constants: one compiled form serves every value.
        self.E, self.D, self.nu = (self.constant(v) for v in (material.E, material.D, material.nu))
        self._beta = self.constant(self.beta)
        self._lam = fem.Constant(msh, PETSc.ScalarType(strength))
        self.strength = ufl.variable(self._lam)

        qdeg = 2 * self.degree + 2
        self._dx = ufl.Measure("dx", msh, subdomain_data=geometry.cell_tags)
        self._dx_src = ufl.Measure("dx", msh, subdomain_data=geometry.cell_tags,
                                   metadata={"quadrature_degree": qdeg})
        self._dS = ufl.Measure("dS", msh, subdomain_data=geometry.facet_tags)
        self._ds = ufl.Measure("ds", msh, subdomain_data=geometry.facet_tags)

        self._newton = None  # fvk_dolfinx.newton.NewtonWorkspace, made at the first solve
        self._inertia_ksp = None  # only for linear solvers that give no inertia
        self.psi = self._solve_psi()
        self.bcs, self._n_free_airy = self._boundary_conditions(pins)
        self._build_forms()
        self._point_sources = self._build_point_sources()

    # --- what defects ask of the plate -----------------------------------------------------
    @property
    def lam(self) -> float:
        """The current strength parameter."""
        return float(self._lam.value)

    @lam.setter
    def lam(self, value: float):
        self._lam.value = value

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

    def _curve_measure(self, curve: str):
        if curve in self.geometry.edges:
            raise ValueError(f"curve {curve!r} is a boundary edge; fold lines must be interior "
                             "curves of the geometry")
        if curve not in self.geometry.curves:
            raise ValueError(f"unknown curve {curve!r}; the geometry's tagged curves are: "
                             f"{_names('curves', self.geometry.curves)}")
        return self._dS(self.geometry.curves[curve])

    def bending_moments(self, w):
        return energy.bending_moments(w, self.D, self.nu)

    def membrane_compliance(self, phi):
        return energy.membrane_compliance(phi, self.E, self.nu)

    def fold_energy(self, curve: str, kink):
        """Pi term of a prescribed ``[[d_n w]] = kink`` on the named curve."""
        return energy.fold_energy(self.deflection, self.bending_moments, self.D,
                                  self._beta, kink, self._curve_measure(curve))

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

    def _edge_tags(self, kinds: Sequence[str]) -> tuple[int, ...]:
        return tuple(self.geometry.edges[n] for n, k in self.edge_kinds.items() if k in kinds)

    def _boundary_conditions(self, pins):
        msh = self.mesh
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, fdim + 1)
        exterior = dolfinx.mesh.exterior_facet_indices(msh.topology)
        (V0, _), (V1, _) = self.V
        airy_dofs = fem.locate_dofs_topological((self.W.sub(1), V1), fdim, exterior)
        bcs = [fem.dirichletbc(fem.Function(V1), airy_dofs, self.W.sub(1))]

        supported = self._edge_facets(("clamped", "simply_supported"))
        if _global_sum(self.comm, len(supported)) > 0:
            dofs = fem.locate_dofs_topological((self.W.sub(0), V0), fdim, supported)
            bcs.append(fem.dirichletbc(fem.Function(V0), dofs, self.W.sub(0)))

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

        if not self._edge_tags(("clamped", "simply_supported")):
            xy = np.array([p[:2] for p in points]).reshape(-1, 2)
            spans = len(xy) >= 3 and np.linalg.matrix_rank(xy[1:] - xy[0], tol=1e-10) == 2
            if not spans:
                raise ValueError(
                    f"the plate is free on every edge and pins = {list(pins)!r} leave rigid "
                    "modes {1, x, y} of w: pin at least three non-collinear points (e.g. three "
                    "corners), or clamp or simply support an edge")

        # Free Phi dofs: the Phi block of the Hessian is negative definite on them (SPEC §5).
        imap = V1.dofmap.index_map
        n_airy = imap.size_global
        n_fixed = _global_sum(self.comm, int(np.count_nonzero(airy_dofs[1] < imap.size_local)))
        return bcs, n_airy - n_fixed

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
        ksp = self._ksp(A, "psi_")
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
        clamped = self._edge_tags(("clamped",))
        ds_clamped = self._ds(clamped) if clamped else None

        # Fold lines change the bending energy itself (the slope jump is prescribed plastic
        # curvature): count them in it, so that an exact fold reports zero bending energy.
        folds = [d.energy(self) for d in self.defects if isinstance(d, FoldLine)]
        others = [d.energy(self) for d in self.defects if not isinstance(d, FoldLine)]
        bending = energy.cip_energy(w - w0 if w0 is not None else w, self.bending_moments,
                                    D, beta, self._dx, self._dS, ds_clamped) + sum(folds)
        stretching = energy.cip_energy(phi, self.membrane_compliance, 1.0 / E, beta,
                                       self._dx, self._dS, self._ds)

        def coupling(f):
            return energy.coupling_energy(f, phi, self._dx, self._dS, self._ds,
                                          sign=COUPLING_FACET_SIGN)

        Pi = bending - stretching + coupling(w)
        for f in ([w0] if w0 is not None else []) + ([lam * self.psi] if self.psi else []):
            Pi -= coupling(f)
        Pi += sum(e for e in others if e is not None)
        self.Pi = Pi

        v, du = ufl.TestFunction(self.W), ufl.TrialFunction(self.W)
        F = ufl.derivative(Pi, self.u, v)
        J = ufl.derivative(F, self.u, du)
        dPi = _parameter_derivative(Pi, lam)
        self._F = fem.form(F)
        self._J = fem.form(J)
        self._F_lam = fem.form(ufl.derivative(dPi, self.u, v)) if dPi is not None else None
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

    def _ksp(self, A: PETSc.Mat, suffix: str, options: dict | None = None) -> PETSc.KSP:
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
        return create_vector(self._F)

    def _set_state(self, x: PETSc.Vec | None, lam: float | None):
        if x is not None and x.handle != self.u.x.petsc_vec.handle:
            x.copy(self.u.x.petsc_vec)
        self.u.x.scatter_forward()
        if lam is not None:
            self.lam = lam

    def residual(self, x: PETSc.Vec, lam: float, F: PETSc.Vec) -> None:
        """F(x, lam) = dPi/du, with Dirichlet rows ``x - 0`` so that the system stays square."""
        self._set_state(x, lam)
        with F.localForm() as f:
            f.set(0.0)
        assemble_vector(F, self._F)
        with F.localForm() as f:
            for source in self._point_sources:
                source.add_to_local(f.array_w, scale=self.lam)
        apply_lifting(F, [self._J], bcs=[self.bcs], x0=[self.u.x.petsc_vec], alpha=-1.0)
        F.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(F, self.bcs, self.u.x.petsc_vec, -1.0)

    def jacobian(self, x: PETSc.Vec, lam: float, J: PETSc.Mat) -> None:
        """The symmetric, indefinite Hessian of Pi, identity rows/columns on Dirichlet dofs."""
        self._set_state(x, lam)
        J.zeroEntries()
        assemble_matrix(J, self._J, bcs=self.bcs)
        J.assemble()

    def dF_dlam(self, x: PETSc.Vec, lam: float, out: PETSc.Vec) -> None:
        """dF/dlam at (x, lam); zero on Dirichlet rows."""
        self._set_state(x, lam)
        with out.localForm() as o:
            o.set(0.0)
        if self._F_lam is not None:
            assemble_vector(out, self._F_lam)
        with out.localForm() as o:
            for source in self._point_sources:
                source.add_to_local(o.array_w, scale=1.0)
        out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        set_bc(out, self.bcs, alpha=0.0)

    def energies(self, x: PETSc.Vec | None = None, lam: float | None = None) -> dict:
        """Bending and stretching energies and Pi (global values)."""
        self._set_state(x, lam)
        values = {k: _global_sum(self.comm, fem.assemble_scalar(f))
                  for k, f in self._energy_forms.items()}
        points = sum(s.evaluate(self.u) for s in self._point_sources)
        return {"bending": values["bending"], "stretching": values["stretching"],
                "pi": values["pi_fields"] + self.lam * points}

    def functionals(self, x: PETSc.Vec, lam: float) -> dict:
        """What a continuation path records: energies and max |w|, |Phi|."""
        out = self.energies(x, lam)
        for name, index in FIELDS.items():
            dofs = self.V[index][1]
            n_owned = self.V[index][0].dofmap.index_map.size_local
            local = self.u.x.array[dofs[:n_owned]]
            out[f"max_abs_{name}"] = self.comm.allreduce(
                float(np.max(np.abs(local))) if len(local) else 0.0, op=MPI.MAX)
        w_dofs = self.V[0][1][: self.V[0][0].dofmap.index_map.size_local]
        out["signed_w_max"] = self._signed_extreme(self.u.x.array[w_dofs])
        return out

    def _signed_extreme(self, values: np.ndarray) -> float:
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
        self.jacobian(x if x is not None else self.u.x.petsc_vec,
                      lam if lam is not None else self.lam, ws.J)
        if ws.snes is None:
            ws.snes_for(self.options_prefix, DEFAULT_SNES_OPTIONS | dict(self.petsc_options))
        if _gives_inertia(ws.settings):
            ksp = ws.snes.getKSP()
        else:
            if getattr(self, "_inertia_ksp", None) is None:
                self._inertia_ksp = self._ksp(ws.J, "inertia_", INERTIA_OPTIONS)
            ksp = self._inertia_ksp
        negative = self.inertia_of(ksp, ws.J)[0]
        return int(negative) - self._n_free_airy

    @staticmethod
    def inertia_of(ksp: PETSc.KSP, J: PETSc.Mat) -> tuple[int, int, int]:
        """(negative, zero, positive) of J from a MUMPS LDL^T KSP (refactored numerically)."""
        ksp.setOperators(J)
        ksp.setUp()
        return tuple(int(n) for n in ksp.getPC().getFactorMatrix().getInertia())

    def stability_from_inertia(self, negative: int, zero: int, positive: int) -> int:
        """The stability count from the inertia of this plate's J (for a solver that has it)."""
        return int(negative) - self._n_free_airy

    def destroy(self) -> None:
        """Free the PETSc objects kept between solves (SNES, matrix, factors)."""
        ws = getattr(self, "_newton", None)
        if ws is not None:
            ws.destroy()
            self._newton = None
        if getattr(self, "_inertia_ksp", None) is not None:
            self._inertia_ksp.destroy()
            self._inertia_ksp = None

    def write_state(self, x: PETSc.Vec, lam: float, path: str) -> None:
        """Write (x, lam) atomically (PETSc binary; read back with the same number of ranks)."""
        from fvk_dolfinx.continuation import write_vec_state

        write_vec_state(x, lam, path)

    def read_state(self, path: str) -> tuple[PETSc.Vec, float]:
        from fvk_dolfinx.continuation import read_vec_state

        x = self.create_state()
        return x, read_vec_state(x, path)

    # --- solving ------------------------------------------------------------------------------
    def solve(self, initial=None, *, perturbation=None, amplitude: float = 1e-2,
              snes_options: dict | None = None, verbose: bool = False):
        """Newton (PETSc SNES) from an initial state; returns an :class:`FvKState`.

        Args:
            initial: a previous FvKState, a Function of the mixed space, or None (the current
                state of the plate, zero at first).
            perturbation: a callable ``x -> w(x)`` (numpy, shape (3, N) -> (N,)) added to the
                deflection of the initial state, scaled so that its max is ``amplitude``; the
                way to leave the flat state for a buckled branch.
            snes_options: overrides of the SNES defaults (newtonls, basic line search).
        """
        from fvk_dolfinx.newton import newton_solve
        from fvk_dolfinx.state import FvKState

        if initial is not None:
            source = initial.u if isinstance(initial, FvKState) else initial
            self.u.x.array[:] = source.x.array
        if perturbation is not None:
            V0, dofs = self.V[0]
            bump = fem.Function(V0)
            bump.interpolate(perturbation)
            peak = self.comm.allreduce(float(np.max(np.abs(bump.x.array), initial=0.0)),
                                       op=MPI.MAX)
            if peak == 0:
                raise ValueError("the perturbation is zero on the mesh")
            self.u.x.array[dofs] += amplitude / peak * bump.x.array
        iterations, residual = newton_solve(self, snes_options, verbose)
        return FvKState(self, self.u.copy(), self.lam, iterations, residual)

