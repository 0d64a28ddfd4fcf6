"""The README's test command timed as on a fresh machine: every cache cold (issue 22).

Runs ``tests/run_all.sh`` (the fast tier's two passes, or what the arguments select) with
fresh, empty caches: the DOLFINx JIT cache (every form compiled again, at the suite's -O1),
matplotlib's font cache and Python's byte code, all in a new temporary folder that is removed
at the end (``--keep`` keeps it; ``--warm DIR`` reuses one kept before: a second run on it
gives the warm figures). The tree itself must exist (its build is timed apart, docs/
PERFORMANCE.md "Test suite"). Prints the run's output as it goes, then a table: per pass its
tests, wall seconds and the 1-minute load average at its start and at its end (other jobs on
the machine inflate wall times: compare figures measured at the same load)::

    ./fvk-env python3 benchmarks/test_suite_time.py              # the README command, cold
    ./fvk-env python3 benchmarks/test_suite_time.py --slow       # the slow tier, cold
    ./fvk-env python3 benchmarks/test_suite_time.py --keep tests/test_plate.py

Further arguments go to ``tests/run_all.sh`` (``--slow``, ``--serial-only``, files, ``-k``).
Exit status: ``tests/run_all.sh``'s.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
PASS_START = re.compile(r"^== (serial pass|2-rank pass)")
TOTALS = re.compile(r"^== totals \((?P<tier>[^)]*)\): (?P<rest>.*); status (?P<status>\d+)$")
PASS_TOTALS = re.compile(r"(serial|2 ranks) (?P<what>.*?) \((?P<s>\d+) s\)(?:;|$)")


def load() -> float:
    return os.getloadavg()[0]


def run(args: list[str], cache: pathlib.Path) -> tuple[int, list[dict], str]:
    """Run tests/run_all.sh ARGS with every cache in CACHE; its status, passes, totals line."""
    env = dict(os.environ, XDG_CACHE_HOME=str(cache / "xdg"),
               PYTHONPYCACHEPREFIX=str(cache / "pycache"), MPLCONFIGDIR=str(cache / "mpl"))
    command = ["sh", str(ROOT / "tests" / "run_all.sh"), *args]  # JIT: $XDG_CACHE_HOME/fenics
    print("== benchmarks/test_suite_time.py:", " ".join(command), f"(caches in {cache})",
          flush=True)
    passes: list[dict] = []
    totals = ""
    start = time.monotonic()
    with subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, bufsize=1) as proc:
        for line in proc.stdout:
            sys.stdout.write(line)
            if PASS_START.match(line):
                if passes:
                    passes[-1]["load_end"] = load()
                passes.append({"name": PASS_START.match(line).group(1), "load_start": load(),
                               "start": time.monotonic()})
            elif TOTALS.match(line.strip()):
                totals = line.strip()
        status = proc.wait()
    if passes:
        passes[-1]["load_end"] = load()
    print(f"== run_all.sh ended after {time.monotonic() - start:.0f} s", flush=True)
    return status, passes, totals


def table(passes: list[dict], totals: str, warm: bool) -> str:
    """The table of the run: the figures of run_all.sh's totals line beside the loads."""
    figures = {"serial pass": ("", ""), "2-rank pass": ("", "")}
    match = TOTALS.match(totals)
    if match:
        for m in PASS_TOTALS.finditer(match.group("rest")):
            name = "serial pass" if m.group(1) == "serial" else "2-rank pass"
            figures[name] = (m.group("what"), m.group("s"))
    caches = "warm (a kept folder)" if warm else "cold (fresh)"
    rows = ["| pass | tests | seconds | load at start | load at end | caches |",
            "|---|---|---|---|---|---|"]
    total = 0
    for p in passes:
        what, seconds = figures.get(p["name"], ("", ""))
        total += int(seconds or 0)
        rows.append(f"| {p['name']} | {what or '?'} | {seconds or '?'} | "
                    f"{p['load_start']:.1f} | {p.get('load_end', float('nan')):.1f} | "
                    f"{caches} |")
    rows.append(f"| both | | {total} | | | |")
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     epilog="Other arguments go to tests/run_all.sh.")
    parser.add_argument("--keep", action="store_true",
                        help="keep the cache folder (its path is printed) for a --warm run")
    parser.add_argument("--warm", type=pathlib.Path, metavar="DIR",
                        help="use the caches kept in DIR by an earlier --keep run")
    ours, rest = parser.parse_known_args(argv)
    if ours.warm:
        cache = ours.warm.resolve()
        if not (cache / "xdg" / "fenics").is_dir():
            parser.error(f"--warm {cache}: no kept caches there (a folder of a --keep run)")
    else:
        cache = pathlib.Path(tempfile.mkdtemp(prefix="fvk_suite_time_"))
    print(f"== load before: {load():.1f}; {time.strftime('%Y-%m-%d %H:%M:%S %Z')}", flush=True)
    try:
        status, passes, totals = run(rest, cache)
    finally:
        if ours.keep or ours.warm:
            print(f"== caches kept in {cache}")
        else:
            shutil.rmtree(cache, ignore_errors=True)
    print(f"== load after: {load():.1f}\n")
    print(table(passes, totals, warm=ours.warm is not None))
    print(f"\n{totals or '== no totals line (run_all.sh ended early)'}")
    return status


if __name__ == "__main__":
    sys.exit(main())
