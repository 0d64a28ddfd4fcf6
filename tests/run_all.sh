#!/bin/sh
# The test suite in two passes, serial (on 2 pytest workers) and on 2 MPI ranks, then one line
# with the totals of both. Run it through ./fvk-env (README.md, "Tests").
#
#   tests/run_all.sh                the fast tier: every test not marked slow
#   tests/run_all.sh --slow         the slow tier (-m slow): convergence studies, whole demos,
#                                   the documentation site
#   tests/run_all.sh --all          both tiers at once
#   tests/run_all.sh --serial-only  the serial pass alone (with any of the above before it)
#
# The 2-rank pass leaves out (deselects) the tests marked `no_mpi`: those that build no mesh and
# take no communicator (case-file validation, closed forms in numpy, refusals), which 2 ranks
# would only repeat; the serial pass fails such a test if it builds a mesh (tests/conftest.py).
#
# Further arguments go to pytest in both passes (e.g. tests/test_geometry.py, -x, -k NAME;
# -m EXPR replaces the tier's selection; -n N replaces the serial pass's 2 workers, -n 0 runs it
# in one process). Every test has a time limit (pyproject.toml `timeout`, 3 times that for the
# slow tier; the argument --timeout SECONDS replaces it, 0 switches it off; an environment
# variable would not reach the fvk-env tree): a test that runs past it is named
# ("== TIMEOUT: tests/...::test_... ran longer than ..."), its stacks are printed, and its
# pass fails.
#
# Exit status: 0 when both passes passed, else the failing pass's pytest status (the serial
# pass's if both failed). A pass that selects no test (pytest's status 5) fails a whole tier;
# a run narrowed by arguments (a file, -k, -m) may select tests for one pass only, and fails
# with 5 only when neither pass ran a test.
set -eu
cd "$(dirname "$0")/.."
passes=both tier="not slow" name="fast tier"
while [ $# -gt 0 ]; do
    case "$1" in
        --serial-only) passes=serial ;;
        --slow) tier="slow" name="slow tier" ;;
        --all) tier="" name="both tiers" ;;
        *) break ;;
    esac
    shift
done
narrowed=$#  # pytest arguments of the user's: a part of the tier
select=""
[ -z "$tier" ] || select="-m"

workers=2
parallel=""
if python3 -c 'import xdist, pytest_timeout' 2>/dev/null; then
    parallel="-n $workers --dist loadgroup"
else
    echo "== pytest-xdist or pytest-timeout is missing (env/packages.txt lists them):" \
         "the serial pass runs in one process, without time limits"
fi

# /tmp is shared (fvk-env shows the host's): files of this run's own.
scratch=$(mktemp -d "${TMPDIR:-/tmp}/fvk_run_all.XXXXXX")
log=$scratch/rank1.log
trap 'rm -f "$scratch"/out.* "$scratch"/status.* "$scratch"/time.*; rmdir "$scratch" 2>/dev/null || :' \
    EXIT

# run_pass NAME COMMAND...: run a pass, its output shown and kept; its status in status.NAME
run_pass() {
    pass=$1; shift
    start=$(date +%s)
    { "$@" 2>&1 && echo 0 >"$scratch/status.$pass" || echo $? >"$scratch/status.$pass"; } |
        tee "$scratch/out.$pass"
    echo $(( $(date +%s) - start )) >"$scratch/time.$pass"
}

# The totals of a pass: pytest's last summary line ("3 passed, 1 skipped in 5.02s") without
# its time, and the pass's wall time.
totals() {
    status=$(cat "$scratch/status.$1")
    line=$(grep -E '(passed|failed|error|skipped|deselected|no tests ran).* in [0-9.]+s' \
        "$scratch/out.$1" | tail -n 1 | sed -e 's/=//g' -e 's/ in [0-9.]*s.*//' \
        -e 's/^ *//' -e 's/ *$//')
    [ -n "$line" ] || line="no summary (pytest ended with status $status)"
    # a test stuck past its time limit ends the pass (tests/conftest.py): name it
    rank1=""
    [ "$1" = serial ] || rank1=$log
    hung=$(cat "$scratch/out.$1" $rank1 2>/dev/null |
        sed -n 's/^== TIMEOUT: \([^ ]*\) ran longer than.*/\1/p' | head -n 1)
    [ -z "$hung" ] || line="$line, stopped by $hung past its time limit"
    echo "$line ($(cat "$scratch/time.$1") s)"
}

python3 -c 'import dolfinx, sys; print("== DOLFINx", dolfinx.__version__, "Python", sys.version.split()[0])'
echo "== serial pass, $name${parallel:+ on $workers pytest workers}:" \
     "pytest${tier:+ -m \"$tier\"}${parallel:+ $parallel} --durations=25${*:+ $*}"
# shellcheck disable=SC2086
run_pass serial python3 -m pytest -q -rfEs --color=no --durations=25 $parallel \
    ${select:+"$select"} ${tier:+"$tier"} "$@"
if [ "$passes" = both ]; then
    echo "== 2-rank pass, $name: mpirun -n 2 pytest${tier:+ -m \"$tier\"} --durations=25${*:+ $*}" \
         "(rank 1's report in $log, kept if the pass fails)"
    run_pass ranks mpirun -n 2 sh -c '
        log=$1; shift
        if [ "${OMPI_COMM_WORLD_RANK:-0}" = 0 ]; then exec python3 -m pytest -q -rfEs "$@"
        else exec python3 -m pytest -q "$@" >"$log" 2>&1; fi
    ' sh "$log" --color=no --durations=25 ${select:+"$select"} ${tier:+"$tier"} "$@"
fi

# A pass's status; 5 (no test selected) counts as passed when the user narrowed the run and
# the other pass ran tests.
serial=$(cat "$scratch/status.serial") ranks=0
[ "$passes" = serial ] || ranks=$(cat "$scratch/status.ranks")
if [ "$narrowed" -gt 0 ]; then
    if [ "$serial" = 5 ] && [ "$passes" = both ] && [ "$ranks" != 5 ]; then serial=0; fi
    if [ "$ranks" = 5 ] && [ "$serial" != 5 ]; then ranks=0; fi
fi
status=$serial
[ "$status" != 0 ] || status=$ranks
if [ "$ranks" != 0 ] && [ -s "$log" ]; then
    echo "== the end of rank 1's report ($log):"
    tail -n 15 "$log"
else
    rm -f "$log"
fi
summary="serial $(totals serial)"
[ "$passes" = serial ] || summary="$summary; 2 ranks $(totals ranks)"
echo "== totals ($name): $summary; status $status"
exit "$status"
