#!/bin/bash
# Host-side checks of ./fvk-env (run by .ci/run after the tree exists; needs root).
# Prints one line per check and a closing "N passed, N failed" line.
set -u
cd "$(dirname "$0")/.."
pass=0 fail=0
check() {  # check NAME COMMAND...: the command must succeed
    local name=$1; shift
    if "$@"; then echo "ok   $name"; pass=$((pass + 1)); else echo "FAIL $name"; fail=$((fail + 1)); fi
}
refuses() {  # refuses PATTERN COMMAND...: must exit non-zero at once, saying PATTERN
    local pattern=$1; shift
    local out
    out=$(timeout 20 "$@" 2>&1) && return 1
    grep -q -- "$pattern" <<<"$out"
}
fresh_mounts() { [ "$(grep -c fvk_dolfinx /proc/mounts)" = 0 ]; }

check "a second run reuses the tree and starts in seconds" \
    bash -c 'start=$(date +%s); ./fvk-env python3 -c "import dolfinx" && [ $(( $(date +%s) - start )) -lt 20 ]'
check "no mount left behind after a run" fresh_mounts
check "no mount left behind after a failing run" bash -c '! ./fvk-env false; [ "$(grep -c fvk_dolfinx /proc/mounts)" = 0 ]'
check "the working directory is kept" bash -c 'cd tests && [ "$(../fvk-env pwd)" = "$PWD" ]'
if command -v setpriv >/dev/null; then
    check "non-root is refused with a reason" \
        refuses "needs root" setpriv --reuid=65534 --regid=65534 --clear-groups env -i PATH=/usr/bin:/bin ./fvk-env true
fi
check "an unwritable cache folder is refused with a reason" \
    refuses "cannot be created or written" env FVK_ENV_CACHE=/proc/fvk_cache FVK_ENV_TREE=1 ./fvk-env true
tmp=$(mktemp -d)
cp -r fvk-env env "$tmp/"
before=$("$tmp/fvk-env" --where)
echo "python3-numpy" >>"$tmp/env/packages.txt"
after=$("$tmp/fvk-env" --where)
check "a changed package list names a new tree" test "$before" != "$after"
check "the unchanged list names this tree" test "$before" = "$(./fvk-env --where)"
rm -rf "$tmp"
echo "selftest: $pass passed, $fail failed"
[ "$fail" = 0 ]
