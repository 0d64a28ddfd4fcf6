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
if command -v setpriv >/dev/null && [ -e "$(./fvk-env --where)/.fvk-ready" ]; then
    check "non-root with the tree built is told that running needs root" \
        refuses "running a command in the Debian 13 tree .* needs root" \
        setpriv --reuid=65534 --regid=65534 --clear-groups env -i PATH=/usr/bin:/bin FVK_ENV_TREE=1 ./fvk-env true
fi
check "an unknown suite is refused with a reason" \
    refuses "FVK_ENV_SUITE='bookworm' is not a suite" env FVK_ENV_SUITE=bookworm ./fvk-env true
check "the sid suite has a tree of its own" \
    bash -c '[[ "$(FVK_ENV_SUITE=sid ./fvk-env --where)" == */sid-* ]] &&
             [ "$(FVK_ENV_SUITE=sid ./fvk-env --where)" != "$(./fvk-env --where)" ]'

# Paths outside the checkout: a script in the home, writing to /tmp by absolute path and to the
# working directory by relative path, run from a folder outside the checkout, the home and /tmp.
scriptdir=$(mktemp -d "${HOME:-/root}/fvk-selftest-script.XXXXXX")
outdir=$(mktemp -d /tmp/fvk-selftest-out.XXXXXX)
rundir=$(mktemp -d /srv/fvk-selftest-run.XXXXXX 2>/dev/null || mktemp -d /mnt/fvk-selftest-run.XXXXXX)
cat >"$scriptdir/write.py" <<'PY'
import os
import sys
with open(os.path.join(sys.argv[1], "result.txt"), "w") as f:
    f.write(os.getcwd())
with open("relative.txt", "w") as f:
    f.write("here")
PY
check "a script in the home writes to /tmp and to the working directory outside the checkout" \
    bash -c 'cd "$3" && FVK_ENV_TREE=1 "$0"/fvk-env python3 "$1/write.py" "$2" &&
             [ "$(cat "$2/result.txt")" = "$3" ] && [ "$(cat "$3/relative.txt")" = here ]' \
    "$PWD" "$scriptdir" "$outdir" "$rundir"

check "a folder in FVK_ENV_MOUNTS is seen at its path" \
    bash -c 'echo seen >"$1/extra.txt" && cd "$0" &&
             [ "$(FVK_ENV_TREE=1 FVK_ENV_MOUNTS="$1" ./fvk-env cat "$1/extra.txt")" = seen ]' \
    "$PWD" "$rundir"
check "a working directory of the tree's own system runs in the checkout, saying so" \
    bash -c 'out=$(cd /usr/share && FVK_ENV_TREE=1 "$0"/fvk-env pwd 2>&1) &&
             grep -q "running in the checkout" <<<"$out" && [ "$(tail -n1 <<<"$out")" = "$0" ]' \
    "$PWD"

# Pictures with DISPLAY set on the host (a desktop or ssh -X session): the tree starts its own X.
cat >"$scriptdir/picture.py" <<'PY'
import sys
import pyvista
plotter = pyvista.Plotter(off_screen=True)
plotter.add_mesh(pyvista.Sphere())
plotter.screenshot(sys.argv[1])
PY
check "with DISPLAY=:0 on the host a pyvista picture is written" \
    bash -c 'DISPLAY=:0 FVK_ENV_TREE=1 ./fvk-env python3 "$0/picture.py" "$1/sphere.png" &&
             [ -s "$1/sphere.png" ]' "$scriptdir" "$outdir"

# A killed run leaves nothing in the tree's own /tmp (xvfb-run's files go to the host's /tmp).
tree=$(./fvk-env --where)
stamp="$outdir/stamp"; touch "$stamp"; sleep 1
setsid env FVK_ENV_TREE=1 ./fvk-env python3 -c 'import time; time.sleep(60)' >/dev/null 2>&1 &
killed=$!
sleep 8
kill -KILL -- -"$killed" 2>/dev/null; wait "$killed" 2>/dev/null
check "a killed run leaves nothing in the tree's /tmp" \
    bash -c '[ -z "$(find "$0/tmp" -mindepth 1 -newer "$1" -print -quit)" ]' "$tree" "$stamp"

# The gmsh program of meshes/README.md, with the mesh size set as documented there.
check "gmsh meshes a .geo file, and -setnumber Parameters/h sets the size (meshes/README.md)" \
    bash -c 'FVK_ENV_TREE=1 ./fvk-env gmsh -2 meshes/square_line_y1.geo -o "$0/coarse.msh" >/dev/null &&
             FVK_ENV_TREE=1 ./fvk-env gmsh -setnumber Parameters/h 0.05 meshes/square_line_y1.geo -2 \
                 -o "$0/fine.msh" >/dev/null &&
             n() { sed -n "/^\$Elements/{n;p}" "$1" | cut -d" " -f2; } &&
             [ "$(n "$0/fine.msh")" -gt $(( 3 * $(n "$0/coarse.msh") )) ]' "$outdir"
rm -rf "$scriptdir" "$outdir" "$rundir"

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
