"""A pytest plugin: the CPU time the tests spend compiling forms, by file and by caller.

Wraps ``dolfinx.jit.ffcx_jit`` (every form, Expression and coordinate map DOLFINx compiles
goes through it) and adds up the CPU time of each call: this process's (UFL, FFCx's code
generation, CFFI) and the C compiler's (the children it waited for). A call that ran the C
compiler compiled a module; the others found it in the JIT cache. At the end it prints three
tables: per test file (CPU s, of it the C compiler's, calls, modules compiled), per caller
(the innermost line of the package or the tests that asked for the form, with the form's
number of arguments: 2 a Jacobian, 1 a residual, 0 a functional, e an Expression) and every
compiled module (CPU s, test, caller). With an empty JIT cache (``--jit-cache EMPTY_DIR``,
tests/conftest.py) it measures a fresh machine's compilation (docs/PERFORMANCE.md, "Where a
cold run's time goes", session 7)::

    ./fvk-env python3 -m pytest -q -n 0 -m "not slow" --jit-cache=/tmp/empty \\
        -p benchmarks.jit_profile tests/test_plate.py

(``--jit-cache=DIR`` with ``=``: the plugin option before the files otherwise takes DIR for
a file.) Serial runs only (``-n 0``): with xdist workers each worker counts its own.
"""

from __future__ import annotations

import collections
import resource
import traceback

import pytest

# per file: CPU s, of it the C compiler's, calls, modules compiled
_FILES: dict[str, list] = collections.defaultdict(lambda: [0.0, 0.0, 0, 0])
_CALLERS: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])  # CPU s, modules
_MODULES: list[str] = []
_CURRENT = {"file": "(collection)", "test": "(collection)"}
# a call whose C compiler's CPU time is above this compiled a module (a cache hit runs none)
COMPILED_S = 0.01


def _cpu() -> tuple[float, float]:
    own, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def _caller(obj) -> str:
    where = "?"
    for frame in reversed(traceback.extract_stack()[:-3]):
        name = frame.filename
        if ("fvk_dolfinx" in name or "/tests/" in name) and not name.endswith("forms.py") \
                and frame.name != "<lambda>":
            where = f"{'/'.join(name.split('/')[-2:])}:{frame.lineno} {frame.name}"
            break
    rank = len(obj.arguments()) if hasattr(obj, "arguments") else "e"
    return f"{where} [{rank}]"


def pytest_configure(config):
    try:
        from dolfinx import jit
    except ImportError:
        return
    compile_ = jit.ffcx_jit
    if getattr(compile_, "jit_profile", False):
        return

    def counted(comm, obj, *args, **kwargs):
        own0, cc0 = _cpu()
        try:
            return compile_(comm, obj, *args, **kwargs)
        finally:
            own1, cc1 = _cpu()
            cpu, cc = own1 - own0 + cc1 - cc0, cc1 - cc0
            entry = _FILES[_CURRENT["file"]]
            entry[0] += cpu
            entry[1] += cc
            entry[2] += 1
            if cc > COMPILED_S:
                entry[3] += 1
                caller = _caller(obj)
                _CALLERS[caller][0] += cpu
                _CALLERS[caller][1] += 1
                _MODULES.append(f"{cpu:6.2f}  {_CURRENT['test']}  {caller}")

    counted.jit_profile = True
    jit.ffcx_jit = counted


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    _CURRENT["file"], _CURRENT["test"] = item.nodeid.split("::")[0], item.nodeid


def pytest_terminal_summary(terminalreporter, config):
    write = terminalreporter.write_line
    terminalreporter.write_sep("=", "JIT CPU by file (CPU s, C compiler's s, calls, modules)")
    total = [0.0, 0.0, 0, 0]
    for name, entry in sorted(_FILES.items(), key=lambda kv: -kv[1][0]):
        write(f"{entry[0]:8.2f} {entry[1]:8.2f} {entry[2]:5d} {entry[3]:5d}  {name}")
        total = [t + e for t, e in zip(total, entry)]
    write(f"{total[0]:8.2f} {total[1]:8.2f} {total[2]:5d} {total[3]:5d}  TOTAL")
    terminalreporter.write_sep("=", "JIT CPU by caller (CPU s, modules; [arguments])")
    for caller, (cpu, n) in sorted(_CALLERS.items(), key=lambda kv: -kv[1][0]):
        write(f"{cpu:8.2f} {n:5d}  {caller}")
    terminalreporter.write_sep("=", "every compiled module (CPU s, test, caller)")
    for line in _MODULES:
        write(line)
