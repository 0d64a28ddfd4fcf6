"""PointSource: exactness on polynomials, subspaces, vertex/edge points, parallel consistency."""

from mpi4py import MPI
from petsc4py import PETSc

import basix.ufl
import dolfinx
import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl

from fvk_dolfinx.point_sources import PointSource

TOL = 1e-12
C, G = 1.7, np.array([0.3, -1.1])  # coefficients of v(x) and grad v(x) in the tests

# Points on the uniform 4 x 4 unit-square mesh (vertices at multiples of 1/4): a cell interior,
# an edge midpoint (a horizontal edge, present for every diagonal type) and an interior vertex.
INTERIOR, EDGE_MIDPOINT, VERTEX = (0.3141, 0.2718), (0.125, 0.25), (0.5, 0.5)


def poly(degree: int):
    """A polynomial of total degree `degree` and its gradient (callables on (2 or 3, n) arrays)."""
    if degree == 2:
        return (
            lambda x: 1 + 2 * x[0] - x[1] + 3 * x[0] ** 2 - x[0] * x[1] + 2 * x[1] ** 2,
            lambda x: np.array([2 + 6 * x[0] - x[1], -1 - x[0] + 4 * x[1]]),
        )
    return (
        lambda x: (
            0.5
            - x[0]
            + x[0] * x[1]
            + 2 * x[0] ** 3
            - 3 * x[0] ** 2 * x[1]
            + x[0] * x[1] ** 2
            - 4 * x[1] ** 3
        ),
        lambda x: np.array(
            [
                -1 + x[1] + 6 * x[0] ** 2 - 6 * x[0] * x[1] + x[1] ** 2,
                x[0] - 3 * x[0] ** 2 + 2 * x[0] * x[1] - 12 * x[1] ** 2,
            ]
        ),
    )


def smooth():
    """A non-polynomial function and its gradient: FE gradients jump across edges."""
    return (
        lambda x: np.sin(x[0] + 0.5) * np.cos(x[1]),
        lambda x: np.array([np.cos(x[0] + 0.5) * np.cos(x[1]), -np.sin(x[0] + 0.5) * np.sin(x[1])]),
    )


def unit_square(comm, n=4, diagonal=dolfinx.mesh.DiagonalType.right):
    return dolfinx.mesh.create_unit_square(
        comm, n, n, diagonal=diagonal, ghost_mode=dolfinx.mesh.GhostMode.shared_facet
    )


def exact(f, grad_f, points, c=C, g=G) -> float:
    """sum_i c_i f(x_i) + g_i . grad f(x_i), with c and g per point or the same for all."""
    x = np.asarray(points, dtype=float).T
    g = np.broadcast_to(g, (x.shape[1], 2)).T
    return float(np.sum(c * f(x)) + np.sum(g * grad_f(x)))


def dot_vector(source: PointSource, u: dolfinx.fem.Function) -> float:
    vec = source.vector()
    value = vec.dot(u.x.petsc_vec)
    vec.destroy()
    return value


DIAGONALS = [dolfinx.mesh.DiagonalType.right, dolfinx.mesh.DiagonalType.crossed]


@pytest.mark.parametrize("degree", [2, 3])
@pytest.mark.parametrize("point", [INTERIOR, EDGE_MIDPOINT, VERTEX], ids=["cell", "edge", "vertex"])
@pytest.mark.parametrize("diagonal", DIAGONALS, ids=["right", "crossed"])
def test_exact_on_polynomials(comm, degree, point, diagonal):
    mesh = unit_square(comm, diagonal=diagonal)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", degree))
    f, grad_f = poly(degree)
    u = dolfinx.fem.Function(V)
    u.interpolate(f)
    source = PointSource(V, [point], values=[C], gradients=[G])
    expected = exact(f, grad_f, [point])
    assert abs(source.evaluate(u) - expected) < TOL
    assert abs(dot_vector(source, u) - expected) < TOL


def test_several_points_and_partition_of_unity(comm):
    """Sum of l(phi_j) over all basis functions is l(1) = sum c_i: each point counted once."""
    mesh = unit_square(comm, diagonal=dolfinx.mesh.DiagonalType.crossed)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 3))
    points = [INTERIOR, EDGE_MIDPOINT, VERTEX, (0.0, 0.0), (1.0, 0.5)]  # also boundary points
    c = np.array([1.0, -2.0, 0.5, 3.0, 0.25])
    g = np.arange(10.0).reshape(5, 2)
    source = PointSource(V, points, values=c, gradients=g)
    vec = source.vector()
    assert abs(vec.sum() - c.sum()) < TOL
    vec.destroy()
    f, grad_f = poly(3)
    u = dolfinx.fem.Function(V)
    u.interpolate(f)
    assert abs(source.evaluate(u) - exact(f, grad_f, points, c, g)) < 1e-11


def test_p3_in_every_cell(comm):
    """P3 edge dofs depend on edge orientation: check a point in each cell, reflected ones too."""
    mesh = unit_square(comm, n=3, diagonal=dolfinx.mesh.DiagonalType.crossed)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 3))
    mesh.topology.create_entity_permutations()
    num_owned = mesh.topology.index_map(2).size_local
    # the test is only meaningful if some cell has a reflected edge (bits 0-2 of the info word)
    reflected = np.count_nonzero(mesh.topology.get_cell_permutation_info()[:num_owned] & 0b111)
    assert comm.allreduce(reflected) > 0
    # all points on all ranks: gather the (owned) cell points, X = (0.2, 0.3) in each cell
    x = mesh.geometry.x[mesh.geometry.dofmap[:num_owned], :2]
    local = x[:, 0] + 0.2 * (x[:, 1] - x[:, 0]) + 0.3 * (x[:, 2] - x[:, 0])
    points = np.vstack(comm.allgather(local))
    f, grad_f = poly(3)
    u = dolfinx.fem.Function(V)
    u.interpolate(f)
    for c, g in [(1.0, (0.0, 0.0)), (0.0, (1.0, 0.0)), (0.0, (0.0, 1.0))]:
        n = len(points)
        source = PointSource(V, points, values=np.full(n, c), gradients=np.tile(g, (n, 1)))
        expected = exact(f, grad_f, points, c, np.array(g))
        assert abs(source.evaluate(u) - expected) < 1e-11 * n


def _parent_space(mesh, kind):
    P2 = basix.ufl.element("Lagrange", "triangle", 2)
    if kind == "mixed":
        return dolfinx.fem.functionspace(mesh, basix.ufl.mixed_element([P2, P2]))
    return dolfinx.fem.functionspace(mesh, ("Lagrange", 2, (2,)))  # blocked parent


@pytest.mark.parametrize("kind", ["mixed", "blocked"])
@pytest.mark.parametrize("point", [INTERIOR, EDGE_MIDPOINT, VERTEX], ids=["cell", "edge", "vertex"])
def test_subspace(comm, kind, point):
    mesh = unit_square(comm, diagonal=dolfinx.mesh.DiagonalType.left)
    W = _parent_space(mesh, kind)
    f, grad_f = poly(2)
    u = dolfinx.fem.Function(W)
    u.sub(0).interpolate(lambda x: 100 + 50 * x[0] ** 2)  # must not be seen
    u.sub(1).interpolate(f)
    source = PointSource(W.sub(1), [point], values=[C], gradients=[G])
    expected = exact(f, grad_f, [point])
    assert abs(source.evaluate(u) - expected) < TOL
    vec = source.vector()
    assert abs(vec.dot(u.x.petsc_vec) - expected) < TOL
    _, dofs0 = W.sub(0).collapse()
    with vec.localForm() as local:
        assert np.all(local.array[dofs0] == 0.0)
    vec.destroy()


def test_add_to_local_before_reverse_update(comm):
    """The documented residual route gives the same vector as vector(), with a scale."""
    mesh = unit_square(comm)
    W = _parent_space(mesh, "mixed")
    source = PointSource(W.sub(1), [VERTEX, EDGE_MIDPOINT], values=[1.0, 2.0], gradients=[G, G])
    x = ufl.SpatialCoordinate(mesh)
    form = dolfinx.fem.form(x[0] * ufl.TestFunction(W)[1] * ufl.dx)
    vec = dolfinx.fem.petsc.assemble_vector(form)  # ghosts not yet sent to owners
    with vec.localForm() as local:
        source.add_to_local(local.array, scale=-2.5)
    vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    reference = dolfinx.fem.petsc.assemble_vector(form)
    reference.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    point_part = source.vector(scale=-2.5)
    reference.axpy(1.0, point_part)
    reference.axpy(-1.0, vec)
    assert reference.norm() < TOL
    for v in (vec, reference, point_part):
        v.destroy()


def _moved_mesh(comm, shift):
    """The 8 x 8 mesh with vertices moved by a bump vanishing on the boundary (still affine)."""
    mesh = unit_square(comm, n=8)
    x = mesh.geometry.x
    bump = np.sin(np.pi * x[:, 0]) * np.sin(np.pi * x[:, 1])
    x[:, 0] += shift[0] * bump
    x[:, 1] += shift[1] * bump
    return mesh


@pytest.mark.parametrize("degree", [2, 3])
def test_vertex_position_independence(comm, degree):
    """A point on a vertex and the same point inside a cell of a moved mesh give the same l(u):
    exactly for a polynomial of the space, to discretisation error for a smooth function."""
    values = {}
    for name, shift in [("vertex", (0.0, 0.0)), ("interior", (0.031, 0.017))]:
        mesh = _moved_mesh(comm, shift)
        V = dolfinx.fem.functionspace(mesh, ("Lagrange", degree))
        source = PointSource(V, [VERTEX], values=[C], gradients=[G])
        for fname, (f, _) in [("poly", poly(degree)), ("smooth", smooth())]:
            u = dolfinx.fem.Function(V)
            u.interpolate(f)
            values[name, fname] = source.evaluate(u)
    f, grad_f = poly(degree)
    for name in ("vertex", "interior"):
        assert abs(values[name, "poly"] - exact(f, grad_f, [VERTEX])) < TOL
    f, grad_f = smooth()
    h = 1 / 8
    tol = 0.5 * h**degree  # |grad (u - I u)| = O(h^degree); measured: 7e-4 (P2), 6e-6 (P3)
    for name in ("vertex", "interior"):
        assert abs(values[name, "smooth"] - exact(f, grad_f, [VERTEX])) < tol
    assert abs(values["vertex", "smooth"] - values["interior", "smooth"]) < tol


def test_parallel_equals_serial(comm):
    """The distributed result equals a COMM_SELF computation on the same mesh, at a vertex and
    an edge where the FE gradient is multivalued (so the averaging weights matter)."""
    points = [VERTEX, EDGE_MIDPOINT, INTERIOR]
    f, _ = smooth()
    results = []
    for c in (comm, MPI.COMM_SELF):
        mesh = unit_square(c, n=4, diagonal=dolfinx.mesh.DiagonalType.crossed)
        V = dolfinx.fem.functionspace(mesh, ("Lagrange", 3))
        u = dolfinx.fem.Function(V)
        u.interpolate(f)
        source = PointSource(V, points, values=[C] * 3, gradients=[G] * 3)
        results.append((source.evaluate(u), dot_vector(source, u)))
    (par_eval, par_vec), (ser_eval, ser_vec) = results
    assert abs(par_eval - ser_eval) < TOL
    assert abs(par_vec - ser_vec) < TOL
    assert abs(par_eval - par_vec) < TOL


def test_point_outside_raises_on_all_ranks(comm):
    mesh = unit_square(comm)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 2))
    with pytest.raises(ValueError, match=r"outside the mesh: \(1\.5, 0\.25\)"):
        PointSource(V, [VERTEX, (1.5, 0.25)], values=[1.0, 1.0])
    comm.barrier()  # every rank got here: none is stuck in a collective


@pytest.mark.parametrize(
    "points, values, gradients",
    [
        ([0.5, 0.5], [1.0], None),  # points not 2D
        ([[0.5, 0.5, 0.0, 1.0]], [1.0], None),  # 4 coordinates
        (np.zeros((0, 2)), [], None),  # no points
        ([VERTEX], [1.0, 2.0], None),  # values too long
        ([VERTEX], None, [[1.0, 2.0, 3.0]]),  # 3D gradient
        ([VERTEX], None, None),  # nothing to add
    ],
)
def test_wrong_shapes_raise(comm, points, values, gradients):
    mesh = unit_square(comm)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 2))
    with pytest.raises(ValueError):
        PointSource(V, points, values=values, gradients=gradients)


def test_unsupported_spaces_raise(comm):
    quads = dolfinx.mesh.create_unit_square(comm, 2, 2, dolfinx.mesh.CellType.quadrilateral)
    with pytest.raises(NotImplementedError, match="triangle"):
        PointSource(dolfinx.fem.functionspace(quads, ("Lagrange", 2)), [VERTEX], values=[1.0])
    mesh = unit_square(comm)
    with pytest.raises(ValueError, match="scalar"):
        PointSource(dolfinx.fem.functionspace(mesh, ("Lagrange", 2, (2,))), [VERTEX], [1.0])


def test_wrong_arrays_raise(comm):
    mesh = unit_square(comm)
    W = _parent_space(mesh, "mixed")
    source = PointSource(W.sub(1), [VERTEX], values=[1.0])
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 2))
    with pytest.raises(ValueError, match="parent space"):
        source.evaluate(dolfinx.fem.Function(V))
    with pytest.raises(ValueError, match="local"):
        source.add_to_local(np.zeros(3))


def test_points_differing_between_ranks_raise(comm):
    if comm.size == 1:
        pytest.skip("needs several ranks")
    mesh = unit_square(comm)
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 2))
    with pytest.raises(ValueError, match="same on all ranks"):
        PointSource(V, [(0.1 + 0.1 * comm.rank, 0.2)], values=[1.0])
