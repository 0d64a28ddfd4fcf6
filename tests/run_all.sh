#!/bin/sh
# The whole test suite, serially and on 2 MPI ranks. Run it through ./fvk-env (README).
# Extra arguments go to pytest in both passes (e.g. tests/test_geometry.py, -x, -k NAME).
set -eu
cd "$(dirname "$0")/.."
echo "== serial pass"
timeout 1500 python3 -m pytest -q -rs --color=no "$@"
echo "== 2-rank pass (rank 1's report in ${TMPDIR:-/tmp}/fvk_pytest_rank1.log)"
timeout 1500 mpirun -n 2 sh -c '
    if [ "${OMPI_COMM_WORLD_RANK:-0}" = 0 ]; then exec python3 -m pytest -q -rs --color=no "$@"
    else exec python3 -m pytest -q --color=no "$@" >"${TMPDIR:-/tmp}/fvk_pytest_rank1.log" 2>&1; fi
' sh "$@"
