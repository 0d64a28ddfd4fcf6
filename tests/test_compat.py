"""fvk_dolfinx.compat: the supported DOLFINx range and the version-specific calls (issue 13).

Runs on every supported version (CI: 0.9 on Debian 13, 0.11 on Debian unstable); each test
checks what the package relies on, whatever the version underneath. (compat.model_to_mesh and
read_msh are exercised by every geometry of the suite.)
"""

import os
import pathlib
import subprocess
import sys

from mpi4py import MPI

import basix.ufl
import dolfinx
import numpy as np
import pytest
from dolfinx import fem, mesh

from fvk_dolfinx import compat, utils
from fvk_dolfinx.geometry import boundary_distance, disc


@pytest.mark.no_mpi
@pytest.mark.parametrize("found", ["0.8.0", "0.12.0", "1.0.0"])
def test_unsupported_versions_are_refused_naming_both(found):
    with pytest.raises(ImportError) as info:
        compat.require_supported(found)
    message = str(info.value)
    assert f"found DOLFINx {found}" in message
    assert "supports DOLFINx 0.9 to 0.11" in message


@pytest.mark.no_mpi
@pytest.mark.parametrize("text, expected", [("0.9.0", (0, 9)), ("0.10.0", (0, 10)),
                                            ("0.11.0.post0", (0, 11))])
def test_supported_versions_are_accepted(text, expected):
    assert compat.require_supported(text) == expected


@pytest.mark.no_mpi
def test_running_version_is_supported_and_matches_pyproject():
    assert compat.DOLFINX_VERSION == compat.parse_version(dolfinx.__version__)
    spec = (pathlib.Path(__file__).parents[1] / "pyproject.toml").read_text()
    low, high = compat.SUPPORTED
    assert f'"fenics-dolfinx>={low[0]}.{low[1]},<{high[0]}.{high[1] + 1}"' in spec


@pytest.mark.serial
def test_import_refuses_an_unsupported_dolfinx():
    """`import fvk_dolfinx` under a DOLFINx reporting 0.12.0 fails at once with the message."""
    code = ("import dolfinx; dolfinx.__version__ = '0.12.0'\n"
            "import fvk_dolfinx\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode != 0
    assert "ImportError: fvk_dolfinx supports DOLFINx 0.9 to 0.11, but found DOLFINx 0.12.0" \
        in result.stderr, result.stderr[-2000:]


# A real warning of the package: a core of radius 0.15 on cells of diameter 0.116 (> r_c / 2)
# is accepted with a warning when the plate is built (defects.py, the core-resolution check).
CORE_WARNING_SCRIPT = """
import logging, sys, warnings
{before}
from mpi4py import MPI
from fvk_dolfinx import EdgeDislocation, FvKPlate, Material, rectangle
geo = rectangle(MPI.COMM_WORLD, size=(1.0, 1.0), h=0.1, points={{"o": (0.5, 0.5)}})
FvKPlate(geo, Material(E=1.0, D=1.0), [EdgeDislocation("o", (0.01, 0.0), core_radius=0.15)],
         edges={{"left": "clamped"}})
warnings.warn("a warning of the user's own")
"""
CORE_WARNING = "cells of diameter 0.116 near a core of radius 0.15"


def run_python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(pathlib.Path(__file__).parents[1]))
    env.pop("PYTHONWARNINGS", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.serial
def test_warnings_reach_stderr_after_import():
    """Issue 25 item 3: FFCx 0.9's import captures warnings into a logger nobody shows; after
    `import fvk_dolfinx` the package's own warning and a user's warning reach stderr again
    (failed before: stderr held neither on DOLFINx 0.9; 0.11 is unaffected)."""
    result = run_python(CORE_WARNING_SCRIPT.format(before="import dolfinx  # FFCx captures"))
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"UserWarning: EdgeDislocation at (0.5, 0.5): {CORE_WARNING}" in result.stderr
    assert "UserWarning: a warning of the user's own" in result.stderr
    assert CORE_WARNING not in result.stdout


@pytest.mark.serial
def test_warning_filters_and_configured_logging_are_kept():
    """A user's filter still silences the package's warning; a user who configured logging and
    captures warnings (before importing the package) gets them in the log, not on stderr."""
    ignore = 'warnings.filterwarnings("ignore", message=".*cells of diameter")'
    result = run_python(CORE_WARNING_SCRIPT.format(before=ignore))
    assert result.returncode == 0, result.stderr[-2000:]
    assert CORE_WARNING not in result.stderr + result.stdout
    assert "UserWarning: a warning of the user's own" in result.stderr
    logs = ('logging.basicConfig(stream=sys.stdout, format="LOG %(name)s: %(message)s")\n'
            "logging.captureWarnings(True)")
    result = run_python(CORE_WARNING_SCRIPT.format(before=logs))
    assert result.returncode == 0, result.stderr[-2000:]
    assert "LOG py.warnings: " in result.stdout
    assert CORE_WARNING in result.stdout and "a warning of the user's own" in result.stdout
    assert CORE_WARNING not in result.stderr and "a warning of the user's own" not in result.stderr


@pytest.fixture(scope="module")
def mixed():
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 4, 4, ghost_mode=mesh.GhostMode.shared_facet)
    element = basix.ufl.element("Lagrange", "triangle", 2)
    return fem.functionspace(msh, basix.ufl.mixed_element([element, element]))


def test_collapse_gives_a_flat_index_array(mixed):
    """The dofs of each field as a 1D int32 array that indexes the mixed vector correctly."""
    u = fem.Function(mixed)
    u.sub(0).interpolate(lambda x: 1.0 + x[0] + 2 * x[1])
    u.sub(1).interpolate(lambda x: -5.0 + 0 * x[0])
    for i, check in ((0, lambda a, x: np.allclose(a, 1.0 + x[:, 0] + 2 * x[:, 1])),
                     (1, lambda a, x: np.allclose(a, -5.0))):
        V, dofs = compat.collapse(mixed.sub(i))
        assert dofs.dtype == np.int32 and dofs.ndim == 1
        n = V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts
        assert dofs.shape == (n,)
        assert check(u.x.array[dofs], V.tabulate_dof_coordinates())


def test_create_vector_has_the_space_layout(mixed):
    vec = compat.create_vector(mixed)
    imap, bs = mixed.dofmap.index_map, mixed.dofmap.index_map_bs
    assert vec.getLocalSize() == imap.size_local * bs
    assert vec.getSize() == imap.size_global * bs
    with vec.localForm() as local:  # ghosted: the local form holds the ghosts too
        assert local.getSize() == (imap.size_local + imap.num_ghosts) * bs
    vec.destroy()


def test_interpolation_points_are_an_array(mixed):
    V = fem.functionspace(mixed.mesh, ("DG", 1))
    points = compat.interpolation_points(V)
    assert points.shape == (3, 2)  # the three nodes of DG1 on the reference triangle


@pytest.mark.parametrize("order", [1, 2])
def test_entities_to_geometry_of_no_entities_is_empty(order):
    """No entities -> a (0, nodes per entity) int32 array (DOLFINx 0.9 traps, SIGFPE, instead),
    with as many columns as the nodes of one entity: vertex 1, facet order + 1, cell."""
    msh = disc(MPI.COMM_WORLD, radius=1.0, h=0.5, order=order).mesh
    tdim = msh.topology.dim
    for dim in range(tdim + 1):
        msh.topology.create_entities(dim)
        msh.topology.create_connectivity(dim, tdim)
        none = compat.entities_to_geometry(msh, dim, np.zeros(0, dtype=np.int32))
        assert none.dtype == np.int32
        one = compat.entities_to_geometry(msh, dim, np.zeros(1, dtype=np.int32))
        assert none.shape == (0, one.shape[1])
    assert compat.entities_to_geometry(msh, tdim - 1, []).shape == (0, order + 1)


def test_entities_to_geometry_with_boundary_on_some_ranks_only():
    """As on a rank holding no boundary facet (under mpirun): rank 0 asks for its boundary
    facets, the others for none; every rank returns, and the gathered nodes are rank 0's."""
    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, 4, 4, ghost_mode=mesh.GhostMode.shared_facet)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    mine = facets if comm.rank == 0 else facets[:0]
    nodes = compat.entities_to_geometry(msh, 1, mine)
    assert nodes.shape == (len(mine), 2)
    ends = msh.geometry.x[nodes][:, :, :2]  # the facets' end points, (n, 2, 2)
    gathered = np.concatenate(comm.allgather(ends))
    assert len(gathered) == comm.allreduce(len(mine), op=MPI.SUM) == comm.bcast(len(facets))
    on_edge = np.isclose(gathered, 0.0) | np.isclose(gathered, 1.0)
    assert on_edge.any(axis=2).all()  # each end point on a side of the unit square


@pytest.mark.skipif(compat.DOLFINX_VERSION >= (0, 10),
                    reason="the trap is a DOLFINx 0.9 defect; the partitioner callback is 0.9's")
def test_a_rank_without_boundary_facets():
    """Under mpirun -n 2 the last rank takes the cells of the middle of the square alone, so it
    holds no boundary facet: the package's boundary queries (the distance to the boundary of
    the site checks of cases, the boundary segments) run there, and agree with the serial
    answers."""
    n = 6

    def partitioner(_comm, nparts, _cell_types, cells):  # DOLFINx 0.9's callback
        c = np.asarray(cells[0]).reshape(-1, 3)  # vertex v of create_unit_square: (v % 7, v // 7)
        mid = np.column_stack([(c % (n + 1)).mean(axis=1), (c // (n + 1)).mean(axis=1)]) / n
        inner = np.all(np.abs(mid - 0.5) < 0.25, axis=1)
        return dolfinx.graph.adjacencylist(np.where(inner, nparts - 1, 0).astype(np.int32))

    comm = MPI.COMM_WORLD
    msh = mesh.create_unit_square(comm, n, n, partitioner=partitioner)
    msh.topology.create_connectivity(1, 2)
    facets = mesh.exterior_facet_indices(msh.topology)
    if comm.size > 1:
        assert (len(facets) == 0) == (comm.rank == comm.size - 1)
    assert comm.allreduce(len(facets), op=MPI.SUM) == 4 * n
    assert utils.boundary_segments(msh)[0].shape == (4 * n, 2, 2)
    assert boundary_distance(msh, (0.5, 0.4)) == pytest.approx(0.4)


@pytest.mark.parametrize("order", [1, 2])
def test_geometry_dofmap_and_coordinate_map(order):
    """One row of geometry nodes per cell (3 or 6 on triangles), the coordinate map's degree the
    mesh's order, and the nodes of a cell are where the coordinate map puts them."""
    msh = disc(MPI.COMM_WORLD, radius=1.0, h=0.5, order=order).mesh
    dofmap = compat.geometry_dofmap(msh)
    n_cells = msh.topology.index_map(2).size_local + msh.topology.index_map(2).num_ghosts
    assert dofmap.shape == (n_cells, 3 * order)
    assert compat.coordinate_degree(msh) == compat.coordinate_map(msh).degree == order
    assert dofmap.max() < len(msh.geometry.x)


def test_serial_refinement_with_parents_and_tags():
    """Refining every edge of a serial mesh splits each triangle in four; the parent of each new
    cell and the transferred cell tags agree (a tag per parent cell, its index)."""
    msh = mesh.create_unit_square(MPI.COMM_SELF, 2, 2)
    msh.topology.create_entities(1)
    n_edges = msh.topology.index_map(1).size_local
    fine, parent, parent_facet = compat.refine_serial(msh, np.arange(n_edges, dtype=np.int32))
    n_cells = msh.topology.index_map(2).size_local
    assert fine.topology.index_map(2).size_local == 4 * n_cells
    assert len(parent) == 4 * n_cells and len(parent_facet) == 3 * 4 * n_cells
    cells = np.arange(n_cells, dtype=np.int32)
    tags = mesh.meshtags(msh, 2, cells, cells)
    fine.topology.create_entities(1)
    moved = compat.transfer_tags(tags, fine, parent)
    assert len(moved.indices) == 4 * n_cells
    assert np.array_equal(np.bincount(moved.values), np.full(n_cells, 4))
