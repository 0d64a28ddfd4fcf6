"""Newton and continuation timings of the paper's plates at increasing resolution (issue 7).

For the edge dislocation (b = 0.025, three pins) and the wedge disclination (pi/3, four pins)
on the paper's 2 x 2 plate, P2, at mesh sizes ``--h``: unknowns, form compilation (cold, in a
fresh FFCx cache, and cached, each in a new process), time per Newton iteration split into
residual assembly, point sources, Jacobian assembly, MUMPS analysis, factorisation and solve,
the Newton iterations, peak memory per rank, a reference factorisation + solve of the same
matrix outside Newton, and a few pseudo-arclength continuation steps (time and factorisations
per step, time per bordered corrector iteration).

The plate is instrumented from outside (a subclass whose callbacks run under timers, PETSc log
events for the solver), so the package's behaviour is the one measured.

Run (from the checkout, see docs/PERFORMANCE.md)::

    ./fvk-env python3 benchmarks/newton_scaling.py --out scratch/bench
    ./fvk-env mpirun -n 2 python3 benchmarks/newton_scaling.py --out scratch/bench --no-compile

It prints a table on rank 0 and writes ``newton_scaling_np{N}.csv`` / ``.md`` (and
``continuation_np{N}.csv`` / ``.md``) into ``--out``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

CASES = ("edge", "discl")
REPEAT_MAX_UNKNOWNS = 300_000  # larger sizes: one Newton solve (time)


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--h", default="0.06,0.03,0.015,0.0085,0.006",
                   help="comma-separated mesh sizes (largest first)")
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--out", default="scratch/bench")
    p.add_argument("--cont-h", default="0.06,0.015",
                   help="mesh sizes with a continuation run (subset of --h, or empty)")
    p.add_argument("--cont-steps", type=int, default=3)
    p.add_argument("--repeat", type=int, default=3,
                   help="Newton solves per size, the fastest reported (one above "
                        f"{REPEAT_MAX_UNKNOWNS} unknowns)")
    p.add_argument("--no-compile", action="store_true",
                   help="skip the form-compilation probes (they run serially)")
    p.add_argument("--compile-probe", choices=CASES, help=argparse.SUPPRESS)
    p.add_argument("--solver", default="",
                   help="extra plate petsc_options as KEY=VALUE,KEY=VALUE (e.g. "
                        "mat_mumps_icntl_7=5)")
    return p.parse_args(argv)


# ------------------------------------------------------------------------------------------------
# The probe: one plate construction in this process, timed (run in a new process per probe)
# ------------------------------------------------------------------------------------------------
def compile_probe(case: str) -> None:
    t0 = time.perf_counter()
    from mpi4py import MPI

    import fvk_dolfinx  # noqa: F401  (import time is reported separately)

    t_import = time.perf_counter() - t0
    geo = _geometry(MPI.COMM_SELF, 0.3)
    plate, t_forms = _plate(case, geo, {})
    print(json.dumps({"import_s": t_import, "forms_s": t_forms}))


# ------------------------------------------------------------------------------------------------
# Instrumentation
# ------------------------------------------------------------------------------------------------
class Timers:
    """Named wall-clock accumulators (seconds, call counts)."""

    def __init__(self):
        self.time: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    @contextlib.contextmanager
    def __call__(self, name):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.time[name] = self.time.get(name, 0.0) + time.perf_counter() - t0
            self.calls[name] = self.calls.get(name, 0) + 1

    def reset(self):
        self.time.clear()
        self.calls.clear()


TIMERS = Timers()
EVENTS = ("MatLUFactorSym", "MatLUFactorNum", "MatCholFctrSym", "MatCholFctrNum", "MatSolve",
          "KSPSolve", "PCSetUp", "SNESSolve", "MatAssemblyEnd")


def _events():
    """Cumulative (time, count) of the solver's PETSc log events on this rank."""
    from petsc4py import PETSc

    out = {}
    for name in EVENTS:
        info = PETSc.Log.Event(name).getPerfInfo()
        out[name] = (info["time"], info["count"])
    return out


def _event_delta(before, after):
    return {k: (after[k][0] - before[k][0], after[k][1] - before[k][1]) for k in after}


def _plate_class():
    from fvk_dolfinx import FvKPlate

    class TimedPlate(FvKPlate):
        """FvKPlate with its callbacks under timers (behaviour unchanged)."""

        def _build_forms(self):
            t0 = time.perf_counter()
            super()._build_forms()
            self.forms_seconds = time.perf_counter() - t0

        def _build_point_sources(self):
            sources = super()._build_point_sources()
            for s in sources:
                s.add_to_local = _timed(s.add_to_local, "point_sources")
            return sources

        def residual(self, x, lam, F):
            with TIMERS("residual"):
                super().residual(x, lam, F)

        def jacobian(self, x, lam, J):
            with TIMERS("jacobian"):
                super().jacobian(x, lam, J)

        def dF_dlam(self, x, lam, out):
            with TIMERS("dF_dlam"):
                super().dF_dlam(x, lam, out)

        def stability(self, x=None, lam=None):
            with TIMERS("stability"):
                return super().stability(x, lam)

        def functionals(self, x, lam):
            with TIMERS("functionals"):
                return super().functionals(x, lam)

    return TimedPlate


def _timed(fn, name):
    def wrapper(*args, **kwargs):
        with TIMERS(name):
            return fn(*args, **kwargs)
    return wrapper


def _geometry(comm, h):
    from fvk_dolfinx import paper_plate

    return paper_plate(comm, "centre_point", h=h)


def _plate(case, geo, solver_options):
    import numpy as np

    from fvk_dolfinx import EdgeDislocation, Material, WedgeDisclination

    cls = _plate_class()
    mat = Material(40.0, 0.01)
    if case == "edge":
        defects = [EdgeDislocation("centre", (0.025, 0.0))]
        pins = ["bottom_left", "bottom_right", "top_left"]
    else:
        defects = [WedgeDisclination("centre", np.pi / 3)]
        pins = ["bottom_left", "bottom_right", "top_right", "top_left"]
    plate = cls(geo, mat, defects, pins=pins, petsc_options=solver_options or None,
                options_prefix=f"bench_{case}_")
    return plate, plate.forms_seconds


def _perturbation(case):
    # discl: the saddle of the brief; edge: the dislocation's buckled mode is odd in y - 1
    # about the glide plane... any generic bump with a w-component reaches it (measured).
    if case == "discl":
        return lambda x: (x[0] - 1) ** 2 - (x[1] - 1) ** 2, 0.5
    return lambda x: (x[0] - 1) * (x[1] - 1), 0.1


def _reset_peak_rss():
    """Reset this process's peak RSS (Linux: VmHWM), so that each size reports its own peak."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def _peak_rss_mb():
    """Peak RSS since the last reset (VmHWM), else the process's lifetime peak (getrusage)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ------------------------------------------------------------------------------------------------
# One size
# ------------------------------------------------------------------------------------------------
def newton_run(comm, case, h, solver_options, repeat):
    from petsc4py import PETSc

    row = {"case": case, "h": h, "ranks": comm.size}
    import gc

    gc.collect()  # the previous size's plate and PETSc objects
    _reset_peak_rss()
    t0 = time.perf_counter()
    geo = _geometry(comm, h)
    row["mesh_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    plate, t_forms = _plate(case, geo, solver_options)
    row["plate_s"] = time.perf_counter() - t0
    row["forms_s"] = t_forms
    row["unknowns"] = plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs
    row["cells"] = geo.mesh.topology.index_map(2).size_global

    TIMERS.reset()
    t0 = time.perf_counter()
    flat = plate.solve()
    row["flat_s"] = time.perf_counter() - t0
    row["flat_its"] = flat.iterations
    perturbation, amplitude = _perturbation(case)

    best = None
    for _ in range(repeat if row["unknowns"] <= REPEAT_MAX_UNKNOWNS else 1):
        comm.barrier()
        TIMERS.reset()
        ev0 = _events()
        t0, c0 = time.perf_counter(), time.process_time()
        state = plate.solve(flat, perturbation=perturbation, amplitude=amplitude)
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
        ev = _event_delta(ev0, _events())
        sample = (total, dict(TIMERS.time), dict(TIMERS.calls), ev, state, cpu)
        if best is None or total < best[0]:
            best = sample
    total, times, calls, ev, state, cpu = best
    its = max(state.iterations, 1)
    row["cpu_per_it_s"] = cpu / its  # CPU time of this rank: wall / cpu shows the load's share
    row["newton_its"] = state.iterations
    row["residual_evals"] = calls.get("residual", 0)
    row["newton_s"] = total
    row["per_it_s"] = total / its
    point = times.get("point_sources", 0.0)
    row["residual_per_it_s"] = (times.get("residual", 0.0) - point) / its
    row["points_per_it_s"] = point / its
    row["jacobian_per_it_s"] = times.get("jacobian", 0.0) / its
    sym = ev["MatLUFactorSym"][0] + ev["MatCholFctrSym"][0]
    num = ev["MatLUFactorNum"][0] + ev["MatCholFctrNum"][0]
    row["analysis_per_it_s"] = sym / its
    row["analyses"] = ev["MatLUFactorSym"][1] + ev["MatCholFctrSym"][1]
    row["factor_per_it_s"] = num / its
    row["factorisations"] = ev["MatLUFactorNum"][1] + ev["MatCholFctrNum"][1]
    row["solve_per_it_s"] = ev["MatSolve"][0] / its
    accounted = (times.get("residual", 0.0) + times.get("jacobian", 0.0) + sym + num
                 + ev["MatSolve"][0])
    row["other_per_it_s"] = (total - accounted) / its
    state_energy = state.energies()
    row["pi"] = state_energy["pi"]
    row["max_w"] = state.max_abs_deflection()

    TIMERS.reset()
    t0 = time.perf_counter()
    row["stability"] = plate.stability(state.u.x.petsc_vec, state.lam)
    row["stability_s"] = time.perf_counter() - t0

    # Reference: one MUMPS factorisation + solve of the same matrix, outside Newton.
    J = plate.create_jacobian()
    plate.jacobian(state.u.x.petsc_vec, state.lam, J)
    b = plate.create_residual()
    plate.residual(state.u.x.petsc_vec, state.lam, b)
    x = b.duplicate()
    ksp = _reference_ksp(plate, J)
    comm.barrier()
    t0 = time.perf_counter()
    ksp.setUp()
    t_fact = time.perf_counter() - t0
    t0 = time.perf_counter()
    ksp.solve(b, x)
    t_solve = time.perf_counter() - t0
    factor = ksp.getPC().getFactorMatrix()
    row["mumps_ordering"] = factor.getMumpsInfog(7)  # the ordering MUMPS used (ICNTL 7 codes)
    row["factor_gflop"] = factor.getMumpsRinfog(3) / 1e9  # flops of the elimination
    row["factor_mentries"] = _entries(factor.getMumpsInfog(29)) / 1e6
    row["mumps_mb_total"] = factor.getMumpsInfog(31)  # MB, all ranks, factorisation
    plate.jacobian(state.u.x.petsc_vec, state.lam, J)  # same values, new state: numeric only
    ksp.setOperators(J)
    comm.barrier()
    t0 = time.perf_counter()
    ksp.setUp()
    t_refact = time.perf_counter() - t0
    row["ref_factor_full_s"] = t_fact
    row["ref_factor_numeric_s"] = t_refact
    row["ref_solve_s"] = t_solve
    row["ratio_it_vs_ref"] = row["per_it_s"] / (t_fact + t_solve)
    for obj in (ksp, J, b, x):
        obj.destroy()

    mem = comm.gather(_peak_rss_mb(), root=0)
    row["peak_rss_mb_max_rank"] = max(mem) if comm.rank == 0 else 0.0
    row["peak_rss_mb_sum"] = sum(mem) if comm.rank == 0 else 0.0
    # Times are per rank; report the slowest rank's.
    for key, value in list(row.items()):
        if key.endswith("_s") and isinstance(value, float):
            row[key] = comm.allreduce(value, op=_mpi_max())
    _ = PETSc
    return row, plate, state


def _reference_ksp(plate, J):
    """A KSP with the plate's linear-solver options, not yet set up."""
    from petsc4py import PETSc

    prefix = plate.options_prefix + "bench_ref_"
    opts = PETSc.Options(prefix)
    for key, value in plate.petsc_options.items():
        opts[key] = value
    ksp = PETSc.KSP().create(plate.comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setOperators(J)
    ksp.setFromOptions()
    return ksp


def _entries(infog):
    """MUMPS INFOG counts: negative values are in millions."""
    return -infog * 1e6 if infog < 0 else float(infog)


def _mpi_max():
    from mpi4py import MPI

    return MPI.MAX


def continuation_run(comm, case, h, plate, state, steps, out):
    """A few pseudo-arclength steps from the converged state; per-step times and counts."""
    from fvk_dolfinx.continuation import Continuation, Settings

    # atol: the engine's default 1e-10 is below the round-off floor of |F| for the
    # disclination at 2.6e5 unknowns (measured 1.75e-10 after Newton), 1e-9 is not.
    settings = Settings(ds=0.05, ds_max=0.05, ds_min=1e-4, atol=1e-9)
    outdir = pathlib.Path(out) / f"cont_{case}_{h}_np{comm.size}"
    cont = Continuation(plate, outdir, name="bench", settings=settings, verbosity=0)

    orig_factor, orig_bordered, orig_correct, orig_tangent = (
        cont._factor, cont._bordered_solve, cont._correct, cont._tangent)
    cont._factor = _timed(orig_factor, "cont_factor")
    cont._bordered_solve = _timed(orig_bordered, "cont_bordered_solve")
    cont._correct = _timed(orig_correct, "cont_correct")
    cont._tangent = _timed(orig_tangent, "cont_tangent")
    marks = []

    def callback(point, _result):
        comm.barrier()
        marks.append((time.perf_counter(), _events(), dict(TIMERS.time), dict(TIMERS.calls),
                      point.newton_its, point.lam))

    cont.callback = callback
    TIMERS.reset()
    comm.barrier()
    start = (time.perf_counter(), _events(), {}, {}, 0, state.lam)
    result = cont.run(u0=state.u.x.petsc_vec.copy(), lam0=state.lam, direction=1,
                      max_steps=steps)
    rows = []
    prev = None
    for mark in marks:
        if prev is None:
            prev = start
        ev = _event_delta(prev[1], mark[1])
        dt = {k: mark[2].get(k, 0.0) - prev[2].get(k, 0.0) for k in mark[2]}
        dc = {k: mark[3].get(k, 0) - prev[3].get(k, 0) for k in mark[3]}
        lu = ev["MatLUFactorNum"][1]
        chol = ev["MatCholFctrNum"][1]
        corrector_its = dc.get("cont_factor", 0) - dc.get("cont_tangent", 0)
        corr_time = dt.get("cont_correct", 0.0)
        rows.append({
            "case": case, "h": h, "ranks": comm.size,
            "unknowns": plate.W.dofmap.index_map.size_global,
            "step": len(rows) + 1, "lam": mark[5], "newton_its": mark[4],
            "step_s": comm.allreduce(mark[0] - prev[0], op=_mpi_max()),
            "corrector_s": comm.allreduce(corr_time, op=_mpi_max()),
            "corrector_per_it_s": comm.allreduce(
                corr_time / max(corrector_its, 1), op=_mpi_max()),
            "tangent_s": comm.allreduce(dt.get("cont_tangent", 0.0), op=_mpi_max()),
            "stability_s": comm.allreduce(dt.get("stability", 0.0), op=_mpi_max()),
            "functionals_s": comm.allreduce(dt.get("functionals", 0.0), op=_mpi_max()),
            "lu_factorisations": lu, "cholesky_factorisations": chol,
            "analyses": ev["MatLUFactorSym"][1] + ev["MatCholFctrSym"][1],
            "solves": ev["MatSolve"][1],
            "stability": result.points[len(rows) + 1].stability
            if len(result.points) > len(rows) + 1 else "",
        })
        prev = mark
    result.destroy()
    cont.destroy()
    return rows


# ------------------------------------------------------------------------------------------------
# Output
# ------------------------------------------------------------------------------------------------
NEWTON_COLUMNS = [
    ("case", "case", "{}"), ("ranks", "np", "{}"), ("h", "h", "{:g}"),
    ("unknowns", "unknowns", "{:d}"), ("newton_its", "its", "{}"),
    ("per_it_s", "s/it", "{:.3f}"), ("cpu_per_it_s", "cpu s/it", "{:.3f}"),
    ("residual_per_it_s", "resid", "{:.3f}"),
    ("points_per_it_s", "points", "{:.1e}"), ("jacobian_per_it_s", "jac", "{:.3f}"),
    ("analysis_per_it_s", "analysis", "{:.3f}"), ("factor_per_it_s", "factor", "{:.3f}"),
    ("solve_per_it_s", "solve", "{:.3f}"), ("other_per_it_s", "other", "{:.3f}"),
    ("ref_factor_full_s", "ref fact", "{:.3f}"), ("ref_solve_s", "ref solve", "{:.3f}"),
    ("ratio_it_vs_ref", "it/ref", "{:.2f}"), ("factor_gflop", "GFlop", "{:.2f}"),
    ("stability_s", "stab s", "{:.3f}"),
    ("forms_s", "forms s", "{:.2f}"), ("peak_rss_mb_max_rank", "MB/rank", "{:.0f}"),
]
CONT_COLUMNS = [
    ("case", "case", "{}"), ("ranks", "np", "{}"), ("unknowns", "unknowns", "{:d}"),
    ("step", "step", "{}"), ("newton_its", "its", "{}"), ("step_s", "step s", "{:.3f}"),
    ("corrector_per_it_s", "corr s/it", "{:.3f}"), ("tangent_s", "tangent s", "{:.3f}"),
    ("stability_s", "stab s", "{:.3f}"), ("lu_factorisations", "LU", "{}"),
    ("cholesky_factorisations", "LDLt", "{}"), ("analyses", "analyses", "{}"),
    ("solves", "solves", "{}"),
]


def _markdown(rows, columns):
    head = "| " + " | ".join(c[1] for c in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(fmt.format(r[key]) for key, _, fmt in columns) + " |"
            for r in rows]
    return "\n".join([head, rule, *body])


def _write(rows, columns, out, stem):
    if not rows:
        return
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    for r in rows[1:]:
        keys += [k for k in r if k not in keys]
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / f"{stem}.md").write_text(_markdown(rows, columns) + "\n")


def _load():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def _compile_probes(cases):
    """Cold (fresh cache) and cached (second run) plate construction, each a new process."""
    rows = []
    here = pathlib.Path(__file__).resolve()
    for case in cases:
        with tempfile.TemporaryDirectory(dir=here.parent.parent / "scratch") as cache:
            env = dict(os.environ, XDG_CACHE_HOME=cache)
            for run in ("cold", "cached"):
                out = subprocess.run([sys.executable, str(here), "--compile-probe", case],
                                     env=env, capture_output=True, text=True, check=True)
                data = json.loads(out.stdout.strip().splitlines()[-1])
                rows.append({"case": case, "run": run, "load": _load(), **data})
    return rows


def main(argv=None):
    args = _args(argv)
    if args.compile_probe:
        compile_probe(args.compile_probe)
        return
    from mpi4py import MPI
    from petsc4py import PETSc

    PETSc.Log.begin()
    comm = MPI.COMM_WORLD
    cases = [c for c in args.cases.split(",") if c]
    hs = [float(h) for h in args.h.split(",") if h]
    cont_hs = {float(h) for h in args.cont_h.split(",") if h}
    solver = dict(kv.split("=", 1) for kv in args.solver.split(",") if kv)
    out = pathlib.Path(args.out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)

    def say(msg):
        if comm.rank == 0:
            print(msg, flush=True)

    say(f"# nproc {os.cpu_count()}, ranks {comm.size}, load {os.getloadavg()}")
    compile_rows = []
    if not args.no_compile and comm.size == 1:
        compile_rows = _compile_probes(cases)
        for r in compile_rows:
            say(f"compile {r['case']:5s} {r['run']:6s}: forms {r['forms_s']:.2f} s, "
                f"import {r['import_s']:.2f} s (load {r['load']:.2f})")
        if comm.rank == 0:
            (out / "compile.json").write_text(json.dumps(compile_rows, indent=1))

    newton_rows, cont_rows = [], []
    np_tag = f"np{comm.size}"
    for case in cases:
        for h in hs:
            load = _load()
            row, plate, state = newton_run(comm, case, h, solver, args.repeat)
            row["load"] = comm.bcast(load, root=0)
            newton_rows.append(row)
            say(f"{case:5s} h={h:<7g} N={row['unknowns']:>8d} its={row['newton_its']} "
                f"{row['per_it_s']:.3f} s/it (resid {row['residual_per_it_s']:.3f}, jac "
                f"{row['jacobian_per_it_s']:.3f}, analysis {row['analysis_per_it_s']:.3f}, "
                f"factor {row['factor_per_it_s']:.3f}, solve {row['solve_per_it_s']:.3f}, "
                f"other {row['other_per_it_s']:.3f}); ref fact+solve "
                f"{row['ref_factor_full_s'] + row['ref_solve_s']:.3f} (numeric "
                f"{row['ref_factor_numeric_s']:.3f}, {row['factor_gflop']:.2f} GFlop, ordering "
                f"{row['mumps_ordering']}); stab {row['stability_s']:.3f} s; "
                f"{row['peak_rss_mb_max_rank']:.0f} MB/rank; load {load:.2f}")
            if h in cont_hs:
                rows = continuation_run(comm, case, h, plate, state, args.cont_steps, out)
                for r in rows:
                    say(f"   cont step {r['step']}: {r['step_s']:.3f} s, its {r['newton_its']}, "
                        f"corrector {r['corrector_per_it_s']:.3f} s/it, tangent "
                        f"{r['tangent_s']:.3f} s, stability {r['stability_s']:.3f} s, LU "
                        f"{r['lu_factorisations']}, LDLt {r['cholesky_factorisations']}, "
                        f"analyses {r['analyses']}")
                cont_rows += rows
            if hasattr(plate, "destroy"):
                plate.destroy()  # the kept SNES, matrix and factors (collective)
            del plate, state
            if comm.rank == 0:
                _write(newton_rows, NEWTON_COLUMNS, out, f"newton_scaling_{np_tag}")
                _write(cont_rows, CONT_COLUMNS, out, f"continuation_{np_tag}")
    say("\n" + _markdown(newton_rows, NEWTON_COLUMNS))
    if cont_rows:
        say("\n" + _markdown(cont_rows, CONT_COLUMNS))


if __name__ == "__main__":
    main()
