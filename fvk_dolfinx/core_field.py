"""All Gaussian cores of a plate as one source field (issue 21, item 1).

A cored wedge disclination (angle Om) or edge dislocation (Burgers vector b) at ``o_i`` adds
``-lam Om_i int g_i Phi`` or ``-2 lam int g_i (b1_i Phi_,2 - b2_i Phi_,1)`` to Pi, with the
Gaussian ``g_i = exp(-|x - o_i|^2 / r_c^2) / (pi r_c^2)`` (defects.core_kernel). Written as N
UFL terms, each kernel is evaluated on every cell of the mesh at every assembly, and every N
is a new form to compile. Here the cores of a plate are one field

    S = (sum_i Om_i g_i, sum_i b1_i g_i, sum_i b2_i g_i)

and the forms carry the one term ``-lam int [S_0 Phi + 2 (S_1 Phi_,2 - S_2 Phi_,1)]``.

S lives in a *quadrature* space of the degree the cored terms were integrated with
(``2 k + CORE_QUADRATURE_EXTRA``): its values are the kernels at the very quadrature points of
that rule, so the integrals are those of the UFL kernels to round-off (an interpolant would add
its own error to the closed-form energies; docs/derivations/cores.md, "One field"). Each
kernel is evaluated only on the cells within ``CORE_TRUNCATION r_c`` of its site, where
``exp(-CORE_TRUNCATION^2) = 2e-16`` of it is left: beyond, the Gaussian is below double
precision. Moving a site refills the cells it leaves and enters (the sums of every core that
touches them, in the defects' order: the same bits as a fresh fill); the forms and their
compiled kernels stay.
"""

from __future__ import annotations

import math

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import ufl
from dolfinx import fem

__all__ = ["CORE_TRUNCATION", "CoreField"]

# The kernel is evaluated within this many r_c of its site: exp(-36) = 2.3e-16 of its peak
# (and of its charge) lies beyond, below the round-off of the sums.
CORE_TRUNCATION = 6.0


class CoreField:
    """The cored point defects of one plate as one quadrature field ``S`` (module docstring).

    Args:
        plate: the plate (its mesh, its source measure ``plate.dx()``, ``plate.site``).
        defects: the cored point defects, each with ``site``, ``core_radius`` and either
            ``angle`` (a wedge disclination) or ``burgers`` (an edge dislocation).
        degree: the quadrature degree of the cored terms.

    Attributes:
        field: the Function of S (value shape (3,)).
        sites: (N, 2) the sites the field holds.
    """

    def __init__(self, plate, defects, degree: int):
        msh = plate.mesh
        self.comm = msh.comm
        self.defects = list(defects)
        self.degree = int(degree)
        element = basix.ufl.quadrature_element(msh.basix_cell(), value_shape=(3,),
                                               degree=self.degree)
        self.space = fem.functionspace(msh, element)
        self.field = fem.Function(self.space, name="core_sources")
        tdim = msh.topology.dim
        imap = msh.topology.index_map(tdim)
        n_local = imap.size_local + imap.num_ghosts
        cells = np.arange(n_local, dtype=np.int32)
        points, weights = basix.make_quadrature(msh.basix_cell(), self.degree)
        nq = len(weights)
        # the physical quadrature points and weights |det J| w_q of every local cell (curved
        # cells too), once: each fill is numpy on the cells near its sites
        xq = fem.Expression(ufl.SpatialCoordinate(msh), points).eval(msh, cells)
        self._xq = np.asarray(xq).reshape(n_local, nq, -1)[:, :, :2]
        det = fem.Expression(abs(ufl.JacobianDeterminant(msh)), points).eval(msh, cells)
        self._wq = np.asarray(det).reshape(n_local, nq) * weights
        self._dofs = self.space.dofmap.list.reshape(n_local, nq)  # blocked: x 3 components
        self._mid = dolfinx.mesh.compute_midpoints(msh, tdim, cells)[:, :2]
        self._diam = msh.h(tdim, cells)
        counted = np.zeros(n_local, dtype=bool)  # the cells the measure integrates (owned)
        counted[:imap.size_local] = True
        if getattr(plate, "holes", None) is not None:  # --- holes hook: the sheet's cells
            sheet = np.zeros(n_local, dtype=bool)
            sheet[plate.holes.local_cells(plate, sheet=True)] = True
            counted &= sheet
        self._counted = counted
        self._weights = np.array([_weights(d) for d in self.defects]).reshape(-1, 3)
        self._radius = np.array([float(d.core_radius) for d in self.defects])
        self.sites = np.array([plate.site(d.site)[:2] for d in self.defects]).reshape(-1, 2)
        self._cells = [self._near(k) for k in range(len(self.defects))]
        self.field.x.array[:] = 0.0
        for k in range(len(self.defects)):
            self._add(k, self._cells[k])

    # --- the form ---------------------------------------------------------------------------
    def energy(self, plate):
        """The cores' one term of Pi: ``-lam int S_0 Phi + 2 (S_1 Phi_,2 - S_2 Phi_,1)``."""
        s = self.field
        dphi = ufl.grad(plate.airy)
        dxc = plate.dx().reconstruct(metadata={"quadrature_degree": self.degree})
        return -plate.strength * (s[0] * plate.airy
                                  + 2.0 * (s[1] * dphi[1] - s[2] * dphi[0])) * dxc

    # --- filling ----------------------------------------------------------------------------
    def _near(self, k: int) -> np.ndarray:
        """Local cells within CORE_TRUNCATION r_c of site k (a cell's midpoint closer than
        that plus its diameter: every point of it that is closer is caught)."""
        d = np.hypot(*(self._mid - self.sites[k]).T)
        return np.flatnonzero(d < CORE_TRUNCATION * self._radius[k] + self._diam).astype(np.int32)

    def kernel(self, k: int, cells: np.ndarray) -> np.ndarray:
        """g_k at the quadrature points of ``cells``, shape (len(cells), nq)."""
        rc = self._radius[k]
        r2 = np.sum((self._xq[cells] - self.sites[k]) ** 2, axis=-1)
        return np.exp(-r2 / rc**2) / (math.pi * rc**2)

    def _add(self, k: int, cells: np.ndarray) -> None:
        g = self.kernel(k, cells)
        values = self.field.x.array.reshape(-1, 3)
        values[self._dofs[cells]] += g[:, :, None] * self._weights[k]

    def resolution(self, indices) -> np.ndarray:
        """Largest diameter of the cells near each core k of ``indices`` (collective): those
        whose midpoint lies within 2 r_c of the site plus their diameter (defects'
        core_resolution, on the cells of the core's support)."""
        local = []
        for k in indices:
            cells = self._cells[k]
            d = np.hypot(*(self._mid[cells] - self.sites[k]).T)
            near = d < 2.0 * self._radius[k] + self._diam[cells]
            local.append(float(self._diam[cells][near].max()) if near.any() else 0.0)
        return _allreduce(self.comm, local, MPI.MAX)

    def masses(self, indices=None) -> np.ndarray:
        """``int g_k`` over the plate's source measure (collective): 1 for a core inside the
        plate and resolved, less where the boundary cuts it."""
        indices = range(len(self.defects)) if indices is None else indices
        local = []
        for k in indices:
            cells = self._cells[k][self._counted[self._cells[k]]]
            local.append(float(np.sum(self.kernel(k, cells) * self._wq[cells])))
        return _allreduce(self.comm, local, MPI.SUM)

    def move(self, k: int, site) -> None:
        """Move core k to ``site`` and refill the cells it leaves and enters (local; the
        values of every core that touches them are summed again in order)."""
        old = self._cells[k]
        self.sites[k] = np.asarray(site, dtype=float).ravel()[:2]
        self._cells[k] = self._near(k)
        self._refill(np.union1d(old, self._cells[k]))

    def refill(self) -> None:
        """Every cell again from the current sites (the same values as a fresh field)."""
        self._cells = [self._near(k) for k in range(len(self.defects))]
        self.field.x.array[:] = 0.0
        for k in range(len(self.defects)):
            self._add(k, self._cells[k])

    def _refill(self, cells: np.ndarray) -> None:
        values = self.field.x.array.reshape(-1, 3)
        values[self._dofs[cells]] = 0.0
        mark = np.zeros(len(self._mid), dtype=bool)
        mark[cells] = True
        for j, own in enumerate(self._cells):
            hit = own[mark[own]]
            if len(hit):
                self._add(j, hit)


def _weights(defect) -> tuple[float, float, float]:
    """(Om, b1, b2) of a cored point defect: its weights in S."""
    if hasattr(defect, "angle"):
        return float(defect.angle), 0.0, 0.0
    b1, b2 = defect.burgers
    return 0.0, float(b1), float(b2)


def _allreduce(comm, values, op) -> np.ndarray:
    local = np.array(values, dtype=float)
    out = np.empty_like(local)
    comm.Allreduce(local, out, op=op)
    return out
