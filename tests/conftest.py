import gc
import pathlib
import shutil
import tempfile

from mpi4py import MPI

import pytest


def pytest_collection_modifyitems(config, items):
    """Tests marked `serial` run on one rank only; under mpirun they are skipped, visibly."""
    if MPI.COMM_WORLD.size > 1:
        skip = pytest.mark.skip(reason="serial test (runs in the serial pass)")
        for item in items:
            if "serial" in item.keywords:
                item.add_marker(skip)


@pytest.fixture
def comm():
    return MPI.COMM_WORLD


@pytest.fixture
def mpi_tmp_path(request):
    """A temporary folder shared by all ranks: rank 0 makes it, broadcasts it, removes it."""
    comm = MPI.COMM_WORLD
    path = tempfile.mkdtemp(prefix=f"fvk_{request.node.name[:40]}_") if comm.rank == 0 else None
    path = pathlib.Path(comm.bcast(path, root=0))
    yield path
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(autouse=True)
def _collect_between_tests():
    """Destroy PETSc objects on every rank at the same point (avoids collective deadlocks)."""
    yield
    gc.collect()
    MPI.COMM_WORLD.barrier()
