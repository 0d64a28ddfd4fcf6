"""Every DOLFINx-version-specific call in one place (written against DOLFINx 0.9).

Later versions change a few signatures (gmshio returns a MeshData object from 0.10); adapt here
and nowhere else.
"""

from mpi4py import MPI

import dolfinx
from dolfinx.io import gmshio

DOLFINX_VERSION = tuple(int(x) for x in dolfinx.__version__.split(".")[:2])


def shared_facet_partitioner():
    """A mesh partitioner whose ghost layer holds every cell sharing a facet with an owned one.

    Interior-facet integrals (the C0 interior penalty terms) need it in parallel.
    """
    return dolfinx.mesh.create_cell_partitioner(dolfinx.mesh.GhostMode.shared_facet)


def model_to_mesh(model, comm: MPI.Comm, rank: int = 0, gdim: int = 2):
    """gmsh model on `rank` -> (mesh, cell_tags, facet_tags), ghosted by shared facets."""
    mesh, cell_tags, facet_tags = gmshio.model_to_mesh(
        model, comm, rank, gdim=gdim, partitioner=shared_facet_partitioner()
    )
    return mesh, cell_tags, facet_tags


def read_msh(path: str, comm: MPI.Comm, rank: int = 0, gdim: int = 2):
    """.msh file read on `rank` -> (mesh, cell_tags, facet_tags), ghosted by shared facets."""
    mesh, cell_tags, facet_tags = gmshio.read_from_msh(
        str(path), comm, rank, gdim=gdim, partitioner=shared_facet_partitioner()
    )
    return mesh, cell_tags, facet_tags
