#!/bin/sh
# The whole test suite, serially and on 2 MPI ranks. Run it through ./fvk-env (README).
# Extra arguments go to pytest in both passes (e.g. tests/test_geometry.py, -x, -k NAME);
# a first argument --serial-only runs the serial pass alone (CI's pass on DOLFINx 0.11).
set -eu
cd "$(dirname "$0")/.."
passes=both
if [ "${1:-}" = --serial-only ]; then passes=serial; shift; fi
python3 -c 'import dolfinx, sys; print("== DOLFINx", dolfinx.__version__, "Python", sys.version.split()[0])'
echo "== serial pass"
timeout 1500 python3 -m pytest -q -rs --color=no "$@"
[ "$passes" = both ] || exit 0
# /tmp is shared (fvk-env shows the host's): a log of this run's own.
log=$(mktemp "${TMPDIR:-/tmp}/fvk_pytest_rank1.XXXXXX")
echo "== 2-rank pass (rank 1's report in $log)"
timeout 1500 mpirun -n 2 sh -c '
    log=$1; shift
    if [ "${OMPI_COMM_WORLD_RANK:-0}" = 0 ]; then exec python3 -m pytest -q -rs --color=no "$@"
    else exec python3 -m pytest -q --color=no "$@" >"$log" 2>&1; fi
' sh "$log" "$@"
