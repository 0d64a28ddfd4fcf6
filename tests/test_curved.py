"""Curved (order-2) boundaries (issue 15): FvKPlate on isoparametric disc meshes.

* The dipole of disclinations (benchmarks/time_to_accuracy.py: unit disc, w clamped, Phi free,
  nu = 0.15, angles -/+ s at (-0.3, 0), (0.3, 0)) against its closed form (Boggio's Green's
  function), curved against straight at the same mesh (the same unknowns).
* Rates on a smooth case: stretching growth ``Lap Q = g`` on the clamped-free disc, whose Airy
  function ``Phi = -E g (1 - r^2)^2 / 64`` is a polynomial: curved P2 and P3 reach their full
  order in L2 (p + 1), H1 (p) and energy (2p - 2); straight ones stall at h^2 (the polygon).
  (On the dipole itself uniform meshes are limited by the r^2 ln r singularities at the defects;
  full order there needs graded meshes: tests/test_adaptivity.py.)
* Point sources through the non-affine pull-back, and 2 ranks = serial on a curved mesh.
"""

import math

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest
import ufl
from dolfinx import fem

from benchmarks.time_to_accuracy import (
    dipole_energy,
    dipole_errors,
    dipole_geometry,
    dipole_plate,
    dipole_solve,
)
from fvk_dolfinx import compat
from fvk_dolfinx.defects import StretchingGrowth
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate, cell_size
from fvk_dolfinx.point_sources import PointSource

E, G0, NU = 1.0, 1.0, 0.15


def say(comm, *args):
    if comm.rank == 0:
        print(*args)


def rates(hs, errors):
    return [math.log(errors[i] / errors[i + 1]) / math.log(hs[i] / hs[i + 1])
            for i in range(len(hs) - 1)]


def smooth_errors(comm, h, degree, order):
    """Relative L2, H1 errors of Phi and the energy error for the growth case."""
    plate = FvKPlate(disc(comm, h=h, order=order), Material(E, 1.0, NU), [StretchingGrowth(G0)],
                     edges={"boundary": "clamped"}, degree=degree)
    plate.solve(snes_options={"snes_rtol": 1e-10})
    x = ufl.SpatialCoordinate(plate.mesh)
    exact = -E * G0 * (1 - ufl.dot(x, x)) ** 2 / 64
    phi = plate.u.sub(1)
    dx = ufl.dx(domain=plate.mesh, metadata={"quadrature_degree": 2 * degree + 4})

    def integral(e):
        return comm.allreduce(fem.assemble_scalar(fem.form(e * dx)), op=MPI.SUM)

    def g2(f):
        return ufl.inner(ufl.grad(f), ufl.grad(f))

    U = E * G0**2 * math.pi / 384  # (1/2E) int (Lap Phi)^2 over the unit disc
    out = (math.sqrt(integral((phi - exact) ** 2) / integral(exact**2)),
           math.sqrt(integral(g2(phi - exact)) / integral(g2(exact))),
           abs(plate.energies()["stretching"] - U) / U)
    plate.destroy()
    return out


def test_cell_size_is_cell_diameter_on_straight_cells(comm):
    """The DG0 penalty size equals ufl.CellDiameter on affine cells (results unchanged)."""
    geo = disc(comm, h=0.3)
    h = cell_size(geo.mesh)
    DG0 = h.function_space
    ref = fem.Function(DG0)
    ref.interpolate(fem.Expression(ufl.CellDiameter(geo.mesh),
                                   compat.interpolation_points(DG0)))
    assert np.allclose(h.x.array, ref.x.array, rtol=1e-14, atol=0)


def test_curved_dipole_closed_form(comm):
    """P3 at h = 0.1 (7022 unknowns): curved within 1.3 x its measured errors (energy 1.67e-3,
    L2 2.0e-4, H1 2.5e-3) and the L2 error at least 5 x below the straight mesh's (measured
    12.5 x: 2.5e-3, the polygon's smooth error mode) at the same unknowns."""
    errors = {}
    for order in (1, 2):
        plate = dipole_plate(dipole_geometry(comm, 0.1, order), 3)
        state = dipole_solve(plate)
        assert state.iterations == 1 and state.max_abs_deflection() == 0.0
        errors[order] = (dipole_errors(plate), plate.W.dofmap.index_map.size_global)
        plate.destroy()
    say(comm, f"\n[curved dipole] straight {errors[1]}, curved {errors[2]}, "
        f"exact energy {dipole_energy():.6e}")
    (straight, n1), (curved, n2) = errors[1], errors[2]
    assert n1 == n2
    assert curved["energy"] < 1.3 * 1.67e-3 and curved["l2"] < 1.3 * 2.0e-4
    assert curved["h1"] < 1.3 * 2.5e-3
    assert curved["l2"] < 0.2 * straight["l2"] and curved["energy"] < straight["energy"]


@pytest.mark.convergence
@pytest.mark.parametrize("degree", [2, 3])
def test_curved_full_order_smooth(comm, degree):
    """Curved P2/P3 converge at full order on the smooth growth case, straight P3 at h^2 only.

    Full orders of C0 interior penalty: L2 min(p + 1, 2p - 2) (P2 is suboptimal in L2, h^2),
    H1 p, energy 2p - 2 (quadratic in the H2-norm error h^(p-1)); asserted within 0.35 on the
    last halving of h (P3: 0.4, 0.2, 0.1; P2: 0.2, 0.1, 0.05, pre-asymptotic above). Measured
    P3: 4.01, 2.97, 4.07; P2: see the printout. The straight P3 L2 rate stays below 2.3 (the
    polygon's O(h^2) domain error; measured 1.98), and curved is more accurate than straight
    at every mesh (for P2 both orders are h^2; the geometric error only adds to the constant).
    """
    hs = [0.4, 0.2, 0.1] if degree == 3 else [0.2, 0.1, 0.05]
    curved = np.array([smooth_errors(comm, h, degree, 2) for h in hs])
    straight = np.array([smooth_errors(comm, h, degree, 1) for h in hs])
    r_curved = [rates(hs, curved[:, k])[-1] for k in range(3)]
    r_straight = rates(hs, straight[:, 0])[-1]
    say(comm, f"\n[curved P{degree}] errors {curved.tolist()}\n rates (L2, H1, energy) "
        f"{r_curved}; straight L2 errors {straight[:, 0].tolist()}, rate {r_straight:.2f}")
    expected = (min(degree + 1, 2 * degree - 2), degree, 2 * degree - 2)
    for r, e in zip(r_curved, expected):
        assert r > e - 0.35
    assert np.all(curved[:, 0] < straight[:, 0])
    if degree == 3:
        assert r_straight < 2.3


def _value_and_fd_gradient(u, x, cell, step=1e-6):
    """u(x) and its central-difference gradient by dolfinx's own evaluation (its pull-back)."""
    pts = np.array([[x[0], x[1], 0.0], [x[0] + step, x[1], 0.0], [x[0] - step, x[1], 0.0],
                    [x[0], x[1] + step, 0.0], [x[0], x[1] - step, 0.0]])
    v = u.eval(pts, np.full(5, cell, dtype=np.int32)).ravel()
    return v[0], np.array([v[1] - v[2], v[3] - v[4]]) / (2 * step)


@pytest.mark.serial
def test_point_source_through_curved_pullback():
    """On a curved boundary cell, PointSource's value and gradient functionals equal dolfinx's
    own point evaluation of a P3 function (and its central differences, O(step^2) ~ 1e-9)."""
    geo = disc(MPI.COMM_SELF, h=0.4, order=2)
    msh = geo.mesh
    V = fem.functionspace(msh, ("Lagrange", 3))
    u = fem.Function(V)
    u.interpolate(lambda x: np.sin(2 * x[0]) * np.cos(3 * x[1]) + x[0] ** 3)
    msh.topology.create_connectivity(1, 2)
    boundary = dolfinx.mesh.exterior_facet_indices(msh.topology)
    cell = int(msh.topology.connectivity(1, 2).links(boundary[0])[0])
    msh.topology.create_connectivity(2, 1)
    local = list(msh.topology.connectivity(2, 1).links(cell)).index(boundary[0])
    nodes = msh.geometry.x[compat.geometry_dofmap(msh)[cell], :2]
    # Near the curved edge's midpoint node (3 + local edge), inside the bulge that the straight
    # triangle misses; the opposite vertex is node `local`.
    x = 0.97 * nodes[3 + local] + 0.03 * nodes[local]
    straight = nodes[[i for i in range(3) if i != local]].mean(axis=0)
    assert np.linalg.norm(x) > np.linalg.norm(straight)  # outside the chord
    value, grad = _value_and_fd_gradient(u, x, cell)
    src_v = PointSource(V, [x], values=[1.0])
    src_g = PointSource(V, [x], gradients=[[0.3, -0.7]])
    assert src_v.evaluate(u) == pytest.approx(value, abs=1e-12)
    assert src_g.evaluate(u) == pytest.approx(0.3 * grad[0] - 0.7 * grad[1], abs=1e-7)


def test_curved_two_ranks_equal_serial(comm):
    """The dipole on a curved P3 mesh: COMM_WORLD and COMM_SELF agree (same gmsh mesh, other
    distribution) to the solver's tolerance: energy to 1e-9 relative, errors to 1e-6."""
    out = []
    for c in (comm, MPI.COMM_SELF):
        plate = dipole_plate(dipole_geometry(c, 0.2, 2), 3)
        dipole_solve(plate)
        out.append((plate.energies()["stretching"], dipole_errors(plate)))
        plate.destroy()
    (e0, d0), (e1, d1) = out
    say(comm, f"\n[curved ranks] {comm.size} ranks: {e0:.12e}, 1 rank: {e1:.12e}")
    assert abs(e0 - e1) < 1e-9 * abs(e1)
    for k in d0:
        assert d0[k] == pytest.approx(d1[k], rel=1e-6)
