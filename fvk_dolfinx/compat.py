"""Every DOLFINx-version-specific call in one place: DOLFINx 0.9 (Debian 13) to 0.11.

The package supports the DOLFINx releases in :data:`SUPPORTED` (tested on 0.9 and 0.11, see
docs/VERSIONS.md) and refuses any other at import. Each function below hides one call whose
name, signature or return value changed between them, with the version test inside; the rest
of the package calls these and never tests versions itself. Where both versions allow it the
code uses the 0.11 idiom (a vector made from a function space, not a form).

Changes from 0.9 to 0.10/0.11 handled here:

* ``dolfinx.io.gmshio`` became ``dolfinx.io.gmsh``, and ``model_to_mesh``/``read_from_msh``
  return a ``MeshData`` named tuple instead of (mesh, cell_tags, facet_tags).
* ``fem.petsc.create_vector`` takes function spaces, not forms (0.9: forms only).
* ``fem.petsc.LinearProblem`` needs a ``petsc_options_prefix`` (0.9: no such argument).
* ``mesh.create_cell_partitioner`` needs the most cells per facet (0.9: no such argument).
* ``FiniteElement.interpolation_points`` is a property (0.9: a method).
* ``FunctionSpace.collapse`` maps dofs by a list of arrays, one per cell type (0.9: a flat
  list of ints); silently wrong as an index, so it is unified here.
* ``Geometry.cmap`` and ``Geometry.dofmap`` are deprecated in 0.11 for ``cmaps[0]`` and
  ``dofmaps[0]`` (one per cell type); :func:`coordinate_map` and :func:`geometry_dofmap`.

And one 0.9 defect: ``mesh.entities_to_geometry`` with an empty entity list (a rank holding no
boundary facet, say) divides by zero and kills the process with SIGFPE; guarded here for every
version.

And one side effect of FFCx 0.9 on the whole program: its import turns every warning into a log
record that nobody shows; undone at import, see :func:`restore_warning_display`.
"""

from __future__ import annotations

import logging
import re
import warnings

from mpi4py import MPI

import dolfinx
import dolfinx.fem.petsc
import ffcx  # noqa: F401  (imported by dolfinx; here so that its side effect precedes the undo)
import numpy as np

SUPPORTED = ((0, 9), (0, 11))  # first and last supported (major, minor), both inclusive


def parse_version(text: str) -> tuple[int, int]:
    """'0.11.0.post0' -> (0, 11): the major and minor numbers of a DOLFINx version string."""
    match = re.match(r"(\d+)\.(\d+)", text)
    if match is None:
        raise ImportError(f"fvk_dolfinx cannot read the DOLFINx version {text!r}")
    return int(match.group(1)), int(match.group(2))


def supported_range() -> str:
    """The supported DOLFINx releases in words, e.g. '0.9 to 0.11'."""
    (a, b), (c, d) = SUPPORTED
    return f"{a}.{b} to {c}.{d}"


def require_supported(text: str) -> tuple[int, int]:
    """Refuse a DOLFINx version outside :data:`SUPPORTED`, naming found and supported versions.

    Args:
        text: The version string (``dolfinx.__version__``).

    Returns:
        (major, minor) of a supported version.

    Raises:
        ImportError: The version is not supported.
    """
    version = parse_version(text)
    if not SUPPORTED[0] <= version <= SUPPORTED[1]:
        raise ImportError(
            f"fvk_dolfinx supports DOLFINx {supported_range()}, but found DOLFINx {text} "
            f"({dolfinx.__file__}). Install a supported DOLFINx (Debian 13: 0.9, Debian "
            "unstable: 0.11; see README.md, or run through ./fvk-env)")
    return version


DOLFINX_VERSION = require_supported(dolfinx.__version__)


def restore_warning_display() -> bool:
    """Show warnings on stderr again where FFCx's import made them vanish; whether it did.

    FFCx 0.9 calls ``logging.captureWarnings(True)`` in ``ffcx/__init__.py``, and every
    ``import dolfinx`` imports ffcx (FEniCS/ffcx#712; FFCx 0.10 moved the call into its own
    command line, so DOLFINx 0.11 is not affected). From then on ``warnings.showwarning`` turns
    each warning into a record of the logger "py.warnings", and where logging is not configured
    the standard library gives that logger a NullHandler (``logging._showwarning``): no warning
    of any library, this package's own included ("cells of diameter ... near a core", "the
    annulus ... is only 1.8 cells wide", SolveWarning), ever reaches stderr.

    The capture is undone (``logging.captureWarnings(False)``, which puts back the standard
    display) only when nothing would show the captured warnings: no handler other than a
    NullHandler on "py.warnings" or on the loggers it propagates to. A program that configured
    logging before importing the package (a handler on the root logger, say) keeps its
    warnings in its log, where FFCx routed them, and its own ``logging.captureWarnings(True)``
    with handlers stays. This is the least surprising choice: plain Python's behaviour (and
    DOLFINx 0.11's) wherever the warnings would otherwise be lost, and no change to any logging
    a user set up. Filters (``warnings.filterwarnings``, ``-W``, ``PYTHONWARNINGS``) are not
    touched: they act before the display, so an ignored warning stays silent either way.
    """
    if getattr(warnings.showwarning, "__module__", None) != "logging":
        return False  # warnings are displayed normally (or by someone's own function)
    logger = logging.getLogger("py.warnings")
    while logger is not None:
        if any(not isinstance(handler, logging.NullHandler) for handler in logger.handlers):
            return False  # logging is configured: the warnings are in the log
        logger = logger.parent if logger.propagate else None
    logging.captureWarnings(False)
    return True


restore_warning_display()  # at import: compat is the first module the package imports


def _gmsh_module():
    """The DOLFINx module that turns gmsh models into meshes (renamed in 0.10)."""
    if DOLFINX_VERSION >= (0, 10):
        from dolfinx.io import gmsh as module
    else:
        from dolfinx.io import gmshio as module
    return module


def _mesh_and_tags(result):
    """(mesh, cell_tags, facet_tags) from gmsh's result (a MeshData tuple from 0.10)."""
    if DOLFINX_VERSION >= (0, 10):
        return result.mesh, result.cell_tags, result.facet_tags
    return tuple(result)


def shared_facet_partitioner():
    """A mesh partitioner whose ghost layer holds every cell sharing a facet with an owned one.

    Interior-facet integrals (the C0 interior penalty terms) need it in parallel. From 0.10 the
    partitioner also takes the most cells a facet joins: 2 on the manifold meshes used here.
    """
    mode = dolfinx.mesh.GhostMode.shared_facet
    if DOLFINX_VERSION >= (0, 10):
        return dolfinx.mesh.create_cell_partitioner(mode, 2)
    return dolfinx.mesh.create_cell_partitioner(mode)


def model_to_mesh(model, comm: MPI.Comm, rank: int = 0, gdim: int = 2):
    """gmsh model on `rank` -> (mesh, cell_tags, facet_tags), ghosted by shared facets."""
    return _mesh_and_tags(_gmsh_module().model_to_mesh(
        model, comm, rank, gdim=gdim, partitioner=shared_facet_partitioner()))


def read_msh(path: str, comm: MPI.Comm, rank: int = 0, gdim: int = 2):
    """.msh file read on `rank` -> (mesh, cell_tags, facet_tags), ghosted by shared facets."""
    return _mesh_and_tags(_gmsh_module().read_from_msh(
        str(path), comm, rank, gdim=gdim, partitioner=shared_facet_partitioner()))


def create_vector(V):
    """A ghosted PETSc vector with the layout of the function space `V` (not zeroed).

    Args:
        V: A (possibly mixed) function space, e.g. ``form.function_spaces[0]`` of a linear form.
    """
    if DOLFINX_VERSION >= (0, 10):
        return dolfinx.fem.petsc.create_vector(V)
    return dolfinx.la.create_petsc_vector(V.dofmap.index_map, V.dofmap.index_map_bs)


def linear_problem(a, L, bcs, petsc_options: dict, prefix: str):
    """A ``dolfinx.fem.petsc.LinearProblem`` with PETSc options under the option `prefix`.

    Args:
        a: Bilinear UFL form.
        L: Linear UFL form.
        bcs: Dirichlet conditions.
        petsc_options: PETSc options of the KSP (e.g. ``{"ksp_type": "preonly"}``).
        prefix: Options prefix (0.10 and later require one; 0.9 has none and ignores it).
    """
    if DOLFINX_VERSION >= (0, 10):
        return dolfinx.fem.petsc.LinearProblem(
            a, L, bcs=bcs, petsc_options=petsc_options, petsc_options_prefix=prefix)
    return dolfinx.fem.petsc.LinearProblem(a, L, bcs=bcs, petsc_options=petsc_options)


def entities_to_geometry(msh, dim: int, entities, permute: bool = False) -> np.ndarray:
    """The geometry nodes of the (local) `dim`-entities, (n, nodes per entity) int32.

    ``dolfinx.mesh.entities_to_geometry``, except that an empty `entities` gives an empty
    (0, nodes per entity) array instead of a floating-point trap (DOLFINx 0.9). The vertices
    come first in each row. Not collective: ranks may call it with different (or no) entities.
    The connectivity ``dim -> tdim`` must exist (``msh.topology.create_connectivity``).
    """
    entities = np.asarray(entities, dtype=np.int32)
    if len(entities) == 0:
        nodes = len(coordinate_map(msh).create_dof_layout().entity_closure_dofs(dim, 0))
        return np.zeros((0, nodes), dtype=np.int32)
    return dolfinx.mesh.entities_to_geometry(msh, dim, entities, permute)


def interpolation_points(V):
    """The reference points at which `V`'s element interpolates (for ``fem.Expression``)."""
    points = V.element.interpolation_points
    return points() if callable(points) else points


def collapse(space):
    """(collapsed space, its dofs in the parent space) of a subspace, the dofs a 1D int32 array.

    0.11 returns one dof map per cell type (a list of one array on these single-cell-type
    meshes), 0.9 a flat list; indexing an array with the former picks a 2D block.
    """
    V, dofs = space.collapse()
    dofs = np.asarray(dofs, dtype=np.int32)
    if dofs.ndim == 2:  # 0.11: one row per cell type
        (dofs,) = dofs
    return V, dofs


# --- mesh geometry and refinement ------------------------------------------------------------
def coordinate_map(msh):
    """The mesh's coordinate element (its one cell type's): ``geometry.cmaps[0]`` from 0.11,
    ``geometry.cmap`` before (deprecated in 0.11)."""
    if DOLFINX_VERSION >= (0, 11):
        return msh.geometry.cmaps[0]
    return msh.geometry.cmap


def coordinate_degree(msh) -> int:
    """The polynomial degree of the mesh's coordinate map (1: straight cells, 2: curved)."""
    return int(coordinate_map(msh).degree)


def geometry_dofmap(msh) -> np.ndarray:
    """The geometry nodes of every local cell, (cells, nodes per cell): ``geometry.dofmaps[0]``
    from 0.11, ``geometry.dofmap`` before (deprecated in 0.11). Ghost cells included."""
    if DOLFINX_VERSION >= (0, 11):
        return msh.geometry.dofmaps[0]
    return msh.geometry.dofmap


def pull_back(msh, points, cell_nodes) -> np.ndarray:
    """Reference coordinates (n, tdim) of physical points (n, gdim) in the cell whose node
    coordinates are ``cell_nodes`` (nodes, gdim); Newton on the map for curved cells."""
    return coordinate_map(msh).pull_back(np.ascontiguousarray(points, dtype=np.float64),
                                         np.ascontiguousarray(cell_nodes, dtype=np.float64))


def geometry_index_map(msh):
    """The index map of the mesh's geometry nodes (owned first, then ghosts)."""
    imap = msh.geometry.index_map
    return imap() if callable(imap) else imap


def keep_partition(comm: MPI.Comm):
    """A ``create_mesh`` partitioner that keeps every cell on the rank that passes it, without
    ghosts (refinement's triangle skeleton: the parent data stay where they are). Its
    arguments are (comm, parts, cell types, cells per type) in 0.9 and 0.11 alike."""
    rank = comm.rank

    def partition(_comm, _parts, _cell_types, cells):
        n = sum(len(c) for c in cells) // 3  # triangles: the cells' vertices, 3 per cell
        dest = dolfinx.graph.adjacencylist(np.full(n, rank, dtype=np.int32))
        return getattr(dest, "_cpp_object", dest)  # 0.11: the C++ list inside the wrapper

    return partition


def refine_serial(msh, edges: np.ndarray):
    """Plaza refinement of the marked ``edges`` without redistributing the cells: (refined mesh,
    parent cell of each refined cell, parent facet index of each refined cell's facets). On a
    distributed mesh without ghosts each rank refines its own cells (DOLFINx makes the marked
    edges agree across ranks); the refined mesh has no ghosts in 0.9.

    The signature is that of 0.9 and 0.11 alike; it lives here because refinement's options and
    defaults changed between them (0.11: an identity partitioner by default, 0.9 a new
    partition), so only this spelling, ``partitioner=None``, means the same in both."""
    return dolfinx.mesh.refine(msh, edges, partitioner=None,
                               option=dolfinx.mesh.RefinementOption.parent_cell_and_facet)


def transfer_tags(tags, fine, parent_cell: np.ndarray, parent_facet: np.ndarray | None = None):
    """Cell tags (or, given ``parent_facet``, facet tags) of a coarse mesh on its refinement
    (:func:`refine_serial`); 0.9 does it on a serial mesh only."""
    return dolfinx.mesh.transfer_meshtag(tags, fine, parent_cell, parent_facet)
