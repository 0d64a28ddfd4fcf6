import gc
import pathlib
import shutil
import tempfile

from mpi4py import MPI

import pytest


def pytest_collection_modifyitems(config, items):
    """Tests marked `serial` run on one rank only; under mpirun they are skipped, visibly.

    Mesh-convergence studies (`convergence`) also run in the serial pass only: the 2-rank pass
    checks parallel results against serial ones, not rates again.
    """
    if MPI.COMM_WORLD.size > 1:
        skip = pytest.mark.skip(reason="serial test (runs in the serial pass)")
        skip_rate = pytest.mark.skip(reason="convergence study (runs in the serial pass)")
        for item in items:
            if "serial" in item.keywords:
                item.add_marker(skip)
            elif "convergence" in item.keywords:
                item.add_marker(skip_rate)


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
