"""Smoke test of the stack: a C0 interior-penalty Kirchhoff plate against Navier's series.

Simply supported unit square (w = 0, M_nn = 0 natural), uniform load q, D = 1. The centre
deflection is w_c = alpha q a^4 / D with alpha = 16/pi^6 sum_{m,n odd} (-1)^((m+n)/2-1)
/ (m n (m^2 + n^2)^2) = 0.00406235.
"""

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem, geometry, mesh

from fvk_dolfinx.compat import linear_problem
from fvk_dolfinx.energy import bending_moments, cip_energy


def navier_centre_coefficient(terms: int = 401) -> float:
    m = np.arange(1, terms + 1, 2, dtype=float)
    M, N = np.meshgrid(m, m, indexing="ij")
    sign = (-1.0) ** ((M + N) / 2 - 1)
    return 16 / np.pi**6 * np.sum(sign / (M * N * (M**2 + N**2) ** 2))


def value_at(u, x):
    """u(x) on every rank (the owning rank evaluates, then a max-reduction of |.|-safe sums)."""
    msh = u.function_space.mesh
    tree = geometry.bb_tree(msh, msh.topology.dim)
    pts = np.array([x], dtype=np.float64)
    candidates = geometry.compute_collisions_points(tree, pts)
    cells = geometry.compute_colliding_cells(msh, candidates, pts)
    local = cells.links(0)
    owned = local[local < msh.topology.index_map(msh.topology.dim).size_local]
    val = u.eval(pts, owned[:1])[0] if len(owned) else 0.0
    count = 1 if len(owned) else 0
    total, n = msh.comm.allreduce(np.array([val * count, count]), op=MPI.SUM)
    return total / n


def centre_deflection(n: int, degree: int, beta: float = 8.0) -> float:
    msh = mesh.create_unit_square(
        MPI.COMM_WORLD, n, n, diagonal=mesh.DiagonalType.crossed,
        ghost_mode=mesh.GhostMode.shared_facet,
    )
    V = fem.functionspace(msh, ("Lagrange", degree))
    w = fem.Function(V)
    D, nu, q = 1.0, 0.3, 1.0
    energy = cip_energy(
        w, lambda f: bending_moments(f, D, nu), D, beta, ufl.dx, ufl.dS
    ) - q * w * ufl.dx
    F = ufl.derivative(energy, w, ufl.TestFunction(V))
    a = ufl.derivative(F, w, ufl.TrialFunction(V))
    L = -ufl.replace(F, {w: ufl.zero()})  # F is affine in w: F = a(w, v) - L(v)
    msh.topology.create_connectivity(1, 2)
    bdofs = fem.locate_dofs_topological(V, 1, mesh.exterior_facet_indices(msh.topology))
    bc = fem.dirichletbc(0.0, bdofs, V)
    problem = linear_problem(
        a, L, [bc], {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
        prefix="kirchhoff_smoke_",
    )
    wh = problem.solve()
    return value_at(wh, (0.5, 0.5, 0.0))


@pytest.mark.no_mpi
def test_navier_series_value():
    assert navier_centre_coefficient() == pytest.approx(0.00406, abs=5e-6)


@pytest.mark.parametrize("n", [8, 12])
def test_simply_supported_square_centre_deflection_p3(n):
    alpha = navier_centre_coefficient()
    wc = centre_deflection(n, degree=3)
    # 4 significant digits of 0.004062: relative error below 1.2e-4 (half a unit in the 4th digit).
    assert abs(wc - alpha) / alpha < 1.2e-4, (wc, alpha)


def test_simply_supported_square_p2_rate():
    """P2 CIP: the centre-value error falls as h^2 (measured 2.0 between n = 16 and 32)."""
    alpha = navier_centre_coefficient()
    e16, e32 = (abs(centre_deflection(n, degree=2) - alpha) for n in (16, 32))
    rate = np.log2(e16 / e32)
    assert 1.8 < rate < 2.3, rate
    assert e32 / alpha < 1e-3
