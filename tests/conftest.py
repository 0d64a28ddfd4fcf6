import gc
import os
import pathlib
import resource
import shutil
import signal
import sys
import tempfile
import threading
import time

from mpi4py import MPI

import pytest

try:
    import pytest_timeout
except ImportError:  # then no time limits (tests/run_all.sh says so)
    pytest_timeout = None

# Per-test time limits (pyproject.toml: `timeout`; pytest_timeout_set_timer below): a test of
# the slow tier gets SLOW_TIMEOUT_FACTOR times the limit, one under mpirun MPI_TIMEOUT_FACTOR
# times (a rank that loses its core stalls the other at every collective: on a loaded machine
# 2 ranks slow down much more than one process; measured at load 6-13, the 7 disclination cases
# of test_cases.py's fixture took 232 s serially and more than 600 s on 2 ranks, cold caches).
SLOW_TIMEOUT_FACTOR = 3
MPI_TIMEOUT_FACTOR = 2
# Waiting for another process's compilation of the same form (FFCx's lock: the first process
# creates the module's .c file, the others wait for its .c.cached) gives up after DOLFINx's JIT
# "timeout", 10 s by default: less than one compilation may take on a loaded machine when the
# two pytest workers need the same form at once (measured: 1.5 s CPU per form module, at load 7
# 4-5 s of wall time). A compilation killed less than JIT_STALE_S ago costs each process that
# needs its form this long before FFCx's "JIT compilation timed out" error names the file.
JIT_WAIT_S = 120
# A .c file without its .c.cached this much older than now is a compilation that was killed
# (no compilation takes minutes): it is set aside as FFCx does with a failed one (.c.failed),
# else every process that needs the form waits JIT_WAIT_S for it and then fails.
JIT_STALE_S = 900
# The suite's forms compile at -O1 instead of DOLFINx's -O2: on a fresh machine compiling them
# is most of the suite's time. Measured on the fast tier of test_plate.py and
# test_closed_forms.py (106 form modules; docs/PERFORMANCE.md, "Test suite"): 118 s CPU cold and
# 22 s warm at -O1, 182 s and 25 s at -O2, 128 s and 49 s at -O0 (slow kernels). The same
# arithmetic (no fast-math), other cache entries than the demos' (-O2).
JIT_COMPILE_ARGS = ["-O1", "-g0"]


def _prepare_jit_cache(cache_dir: str | None) -> list[str]:
    """Raise the JIT wait, compile at -O1, use `cache_dir` if given (pytest's --jit-cache);
    set killed compilations aside (their names)."""
    try:
        from dolfinx import jit
    except ImportError:  # the tests that need dolfinx say so themselves
        return []
    defaults = jit.DOLFINX_DEFAULT_JIT_OPTIONS
    defaults["timeout"] = (max(defaults["timeout"][0], JIT_WAIT_S), defaults["timeout"][1])
    defaults["cffi_extra_compile_args"] = (JIT_COMPILE_ARGS,
                                           defaults["cffi_extra_compile_args"][1])
    if cache_dir:
        defaults["cache_dir"] = (pathlib.Path(cache_dir).absolute(), defaults["cache_dir"][1])
    _fast_jit_lookup()
    if os.environ.get("PYTEST_XDIST_WORKER") or MPI.COMM_WORLD.rank != 0:
        return []  # the controller, or rank 0, does it once
    stale = []
    for c_file in pathlib.Path(jit.get_options()["cache_dir"]).glob("*.c"):
        try:
            if not c_file.with_suffix(".c.cached").exists() and \
                    time.time() - c_file.stat().st_mtime > JIT_STALE_S:
                os.replace(c_file, c_file.with_suffix(".c.failed"))
                stale.append(c_file.name)
        except OSError:  # done by another process meanwhile
            pass
    return stale


def _fast_jit_lookup() -> None:
    """Two costs of every ``fem.form`` whose module is already compiled, removed for the suite
    (docs/PERFORMANCE.md, "The 2-rank pass"):

    - DOLFINx's ``ffcx_jit`` (0.9 and 0.11 alike) runs FFCx on rank 0 first, then, after a
      collective, on the other ranks: on 2 ranks the UFL signature and the cache lookup are
      paid twice in wall time, one rank idle meanwhile. Here every rank runs FFCx at once and
      one allreduce makes a failure everyone's (no rank left in a later collective). A module
      not yet compiled is then compiled by the rank that creates its .c file first, the
      others wait for its .c.cached: FFCx's own lock, the one the serial pass's two pytest
      workers already share the cache by. (A compilation that fails leaves the other rank
      waiting for that file until the JIT timeout, JIT_WAIT_S; then both raise.)
    - FFCx finds a cached module by listing the cache folder (thousands of files: about 10 ms
      per form); a module this process has loaded once is given again from a dict.
    """
    try:
        from dolfinx import jit
        from ffcx.codegeneration import jit as ffcx_jit_module
    except ImportError:
        return
    if getattr(jit.ffcx_jit, "fvk_concurrent", False):
        return
    local_jit = jit.ffcx_jit.__wrapped__  # DOLFINx's function without its MPI wrapper
    lookup = ffcx_jit_module.get_cached_module
    loaded: dict = {}

    def get_cached_module(module_name, object_names, cache_dir, timeout):
        key = (str(cache_dir), module_name, tuple(object_names))
        if key in loaded:
            return loaded[key]
        found = lookup(module_name, object_names, cache_dir, timeout)
        if found[0] is not None:
            loaded[key] = found
        return found

    def ffcx_jit(comm, *args, **kwargs):
        output, error = None, None
        try:
            output = local_jit(*args, **kwargs)
        except Exception as e:  # raised below on every rank, after the allreduce
            error = e
        if comm.size > 1 and comm.allreduce(error is not None, op=MPI.LOR) and error is None:
            raise RuntimeError("JIT compilation of a form failed on another rank")
        if error is not None:
            raise error
        return output

    ffcx_jit.fvk_concurrent = True
    ffcx_jit.__wrapped__ = local_jit
    ffcx_jit_module.get_cached_module = get_cached_module
    jit.ffcx_jit = ffcx_jit


def _jit_cache_dir() -> pathlib.Path | None:
    try:
        from dolfinx import jit
    except ImportError:
        return None
    return pathlib.Path(jit.get_options()["cache_dir"])


def _form_modules() -> int:
    """How many form modules the JIT cache holds (compiled by any process)."""
    cache = _jit_cache_dir()
    return sum(1 for _ in cache.glob("*.c.cached")) if cache and cache.is_dir() else 0


_STALE_JIT: list[str] = []


def pytest_configure(config):
    # before any test module is imported: every form compiles into the cache chosen here
    _STALE_JIT.extend(_prepare_jit_cache(config.getoption("jit_cache")))


def pytest_sessionstart(session):
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if _STALE_JIT and reporter:
        reporter.write_line(f"JIT cache: {len(_STALE_JIT)} compilation(s) killed earlier set "
                            f"aside (.c -> .c.failed): {', '.join(_STALE_JIT)}")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Tests marked `serial` run on one rank only; under mpirun they are skipped, visibly (with
    the mark's `reason`, if it has one: why 2 ranks would add nothing, e.g. which test checks
    the same computation on 2 ranks).

    Tests marked `no_mpi` build no mesh (nothing of theirs is distributed over the ranks: pure
    Python, input validation, closed forms, programs run in a child process): the 2-rank pass
    deselects them, since it would only repeat them on each rank. The serial pass checks the
    mark (pytest_runtest_call): such a test that builds a dolfinx mesh fails.

    Mesh-convergence studies (`convergence`) also run in the serial pass only: the 2-rank pass
    checks parallel results against serial ones, not rates again; they belong to the slow tier.

    With pytest-xdist (`-n 2 --dist loadgroup`, tests/run_all.sh) tests go to the workers one by
    one, except that the tests using one module-scoped fixture (a plate built once for the
    file) stay together on one worker (`xdist_group`), so that the fixture is built once.
    """
    xdist = config.pluginmanager.hasplugin("xdist")
    for item in items:
        if "convergence" in item.keywords:
            item.add_marker(pytest.mark.slow)
        if xdist and item.get_closest_marker("xdist_group") is None and \
                _uses_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    if MPI.COMM_WORLD.size > 1:
        skip = pytest.mark.skip(reason="serial test (runs in the serial pass)")
        skip_rate = pytest.mark.skip(reason="convergence study (runs in the serial pass)")
        for item in items:
            if "serial" in item.keywords:
                why = item.get_closest_marker("serial")
                why = why.kwargs.get("reason") if why is not None else None
                item.add_marker(pytest.mark.skip(reason=f"{skip.kwargs['reason']}: {why}")
                                if why else skip)
            elif "convergence" in item.keywords:
                item.add_marker(skip_rate)
        # no_mpi: nothing distributed to repeat on 2 ranks; deselected (pytest's "deselected")
        keep = [item for item in items if "no_mpi" not in item.keywords]
        if len(keep) < len(items):
            config.hook.pytest_deselected(items=[i for i in items if "no_mpi" in i.keywords])
            items[:] = keep


_MESHES = [0]  # dolfinx meshes made in this process (every builder makes a dolfinx.mesh.Mesh)


def _count_meshes():
    """Make dolfinx.mesh.Mesh count its objects in _MESHES (once per process)."""
    try:
        from dolfinx.mesh import Mesh
    except ImportError:
        return
    init = Mesh.__init__
    if getattr(init, "fvk_counting", False):
        return

    def counting_init(self, *args, **kwargs):
        _MESHES[0] += 1
        init(self, *args, **kwargs)

    counting_init.fvk_counting = True
    Mesh.__init__ = counting_init


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    _count_meshes()
    item.meshes_start = _MESHES[0]  # the test's own fixtures' meshes count too
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """Count the dolfinx meshes the test and its fixtures build (in this process); a `no_mpi`
    test that builds one, uses a module-scoped fixture (which may hold one) or the fixture
    `comm` fails: its mark is wrong, and the 2-rank pass would miss its parallel content."""
    try:
        result = yield
    finally:
        built = _MESHES[0] - getattr(item, "meshes_start", _MESHES[0])
        item.user_properties.append(("meshes", built))
    if item.get_closest_marker("no_mpi") is not None:
        what = (f"built {built} dolfinx mesh(es)" if built else
                "uses a module-scoped fixture" if _uses_module_fixture(item) else
                "asks for the communicator (fixture comm)" if "comm" in item.fixturenames else
                None)
        if what:
            pytest.fail(f"marked no_mpi but {what}: remove the mark (the 2-rank pass must run "
                        "it)", pytrace=False)
    return result


def _uses_module_fixture(item) -> bool:
    """Whether the test uses a fixture of the test suite's own (not pytest's or a plugin's,
    whose `baseid` is empty) with a scope wider than one test."""
    info = getattr(item, "_fixtureinfo", None)  # pytest keeps no public record of the scopes
    if info is None:
        return False
    return any(d.scope not in ("function", "class") and d.baseid
               for name in item.fixturenames for d in info.name2fixturedefs.get(name, ()))


@pytest.hookimpl(optionalhook=True, tryfirst=True)
def pytest_timeout_set_timer(item, settings):
    """The per-test time limit (pytest-timeout; 3 times longer in the slow tier).

    One rank (the serial pass, also in a pytest-xdist worker): at the limit SIGALRM fails the
    test with a message (its traceback shows where it was), and the pass goes on. A test that
    does not come back to Python within TIMEOUT_GRACE_S after that (stuck in C) is named on
    stderr, its stacks are dumped and its process exits; in an xdist worker it first interrupts
    the whole pass (SIGINT to the controller), since pytest-xdist 3.6 hangs when it replaces a
    crashed worker under --dist loadgroup (pytest-dev/pytest-xdist#1323). Under mpirun (a rank
    may wait in a collective, in C): that exit at the limit itself, which ends the pass.
    """
    timeout = settings.timeout
    if item.get_closest_marker("timeout") is None:
        if "slow" in item.keywords:
            timeout *= SLOW_TIMEOUT_FACTOR
        if MPI.COMM_WORLD.size > 1:
            timeout *= MPI_TIMEOUT_FACTOR
    if not timeout:
        return True
    main = threading.current_thread() is threading.main_thread()
    use_signal = MPI.COMM_WORLD.size == 1 and main
    if use_signal:
        def expired(signum, frame):
            __tracebackhide__ = True
            pytest.fail(f"Timeout: ran longer than {timeout:.0f} s ({_RAISE_LIMIT})")

        signal.signal(signal.SIGALRM, expired)
        signal.setitimer(signal.ITIMER_REAL, timeout)
    stuck = threading.Timer(timeout + TIMEOUT_GRACE_S if use_signal else timeout,
                            _end_stuck_test, (item, settings, timeout))
    stuck.name = f"timeout {item.nodeid}"
    stuck.daemon = True
    stuck.start()

    def cancel():
        if use_signal:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
        stuck.cancel()
        stuck.join()

    item.cancel_timeout = cancel
    return True


_RAISE_LIMIT = "the pytest argument --timeout SECONDS sets another limit, 0 none"
# How long a test that ran past its limit may stay out of Python before its process is ended.
TIMEOUT_GRACE_S = 120


def _end_stuck_test(item, settings, timeout):
    """Name the test on stderr, dump its stacks (pytest-timeout) and end the process."""
    capture = item.config.pluginmanager.getplugin("capturemanager")
    if capture:
        capture.suspend_global_capture(item)
    rank = f" on rank {MPI.COMM_WORLD.rank}" if MPI.COMM_WORLD.size > 1 else ""
    sys.stderr.write(f"\n== TIMEOUT: {item.nodeid} ran longer than {timeout:.0f} s{rank} and "
                     f"does not return ({_RAISE_LIMIT}); its stacks follow, then this pass "
                     "ends\n")
    sys.stderr.flush()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        os.kill(os.getppid(), signal.SIGINT)  # the xdist controller: end the pass
    pytest_timeout.timeout_timer(item, settings)


def pytest_addoption(parser):
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="list the N tests that used most CPU time (setup, call and "
                          "teardown; the test's process and the children it waited for): "
                          "unlike --durations, hardly changed by other jobs on the machine; "
                          "0 lists all. Beside each, the form modules the JIT cache gained "
                          "meanwhile (exact with -n 0; with workers, by any of them)")
    parser.addoption("--jit-cache", default=None, metavar="DIR",
                     help="compile forms into DIR instead of DOLFINx's cache (an empty DIR: "
                          "a fresh machine's cold cache; benchmarks/test_suite_time.py)")


def _cpu_seconds() -> float:
    own, children = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    item.cpu_start = _cpu_seconds()
    item.forms_start = _form_modules() if item.config.getoption("cpu_durations") is not None \
        else 0
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    try:
        return (yield)
    finally:  # the teardown report (made next) carries the test's CPU time, also from a worker
        item.user_properties.append(("cpu_s", _cpu_seconds() - item.cpu_start))
        if item.config.getoption("cpu_durations") is not None:
            item.user_properties.append(("forms", _form_modules() - item.forms_start))


def pytest_terminal_summary(terminalreporter, config):
    count = config.getoption("cpu_durations")
    if count is None:
        return
    props = {r.nodeid: dict(r.user_properties)
             for reports in terminalreporter.stats.values() for r in reports
             if getattr(r, "when", None) == "teardown" and
             "cpu_s" in dict(getattr(r, "user_properties", ()))}
    ranked = sorted(props.items(), key=lambda kv: -kv[1]["cpu_s"])
    total = sum(p["cpu_s"] for p in props.values())
    forms = sum(p.get("forms", 0) for p in props.values())
    what = f"the {count} costliest tests" if count else "every test"
    terminalreporter.write_sep("=", f"CPU time of {what} (all {len(props)}: {total:.1f} s, "
                                    f"{forms} form modules compiled)")
    for nodeid, p in ranked[:count or None]:
        terminalreporter.write_line(f"{p['cpu_s']:8.2f}s {p.get('forms', 0):4d} forms "
                                    f"{p.get('meshes', 0):3d} meshes  {nodeid}")
    files: dict[str, list[float]] = {}
    for nodeid, p in props.items():
        entry = files.setdefault(nodeid.split("::")[0], [0.0, 0, 0])
        entry[0] += p["cpu_s"]
        entry[1] += p.get("forms", 0)
        entry[2] += 1
    terminalreporter.write_sep("=", "CPU time by file")
    for name, (cpu, nforms, ntests) in sorted(files.items(), key=lambda kv: -kv[1][0]):
        terminalreporter.write_line(f"{cpu:8.2f}s {nforms:4d} forms {ntests:4d} tests  {name}")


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


def pytest_collection_finish(session):
    """Everything made before the first test (the imported modules, the collected tests: some
    10^6 objects) lives for the whole session: it is frozen out of the garbage collector."""
    gc.collect()
    gc.freeze()


_GC_MODULE = [None]  # the test module of the last test (tests/conftest.py, below)


@pytest.fixture(autouse=True)
def _collect_between_tests(request):
    """Destroy PETSc objects on every rank at the same point (avoids collective deadlocks).

    A full collection scans every object of the process: it was most of a small test's time
    (0.07 of 0.08 CPU s; 22 s over the 2-rank pass's 314 tests). So what survives a test's
    collection is frozen (gc.freeze: out of the collector's scans, also of its automatic
    ones), and the collection after the next test scans only what that test made; after the
    first test of each module everything is thawed and collected in full (the previous
    module's fixtures, released at its end, included), then frozen again. An object that
    dies within a module while frozen (a cycle that outlived its test) waits for that.
    """
    yield
    module = getattr(request.node.module, "__name__", None)
    if module != _GC_MODULE[0]:
        _GC_MODULE[0] = module
        gc.unfreeze()
    gc.collect()
    gc.freeze()
    MPI.COMM_WORLD.barrier()
