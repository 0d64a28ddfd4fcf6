"""Memory and time of the direct solver per size, rank count and factor storage (issue 23).

For the wedge disclination (pi/3, four pins, E = 40, D = 0.01, P2, the paper's 2 x 2 plate) at
each mesh size ``--h`` and rank count ``--ranks``, one process (group) per factor storage
``--modes`` (``full``: full-rank LDL^T in memory; ``blr``: Block Low-Rank, ICNTL(35) = 2 with
CNTL(7) = ``--blr-tol``; ``ooc``: out of core, ICNTL(22) = 1; ``default``: the plate's
default, :class:`fvk_dolfinx.solvers.la.MumpsFactor`): the flat solve (unstable: its
stability count is a known negative count), the buckled solve from the saddle perturbation,
Pi, max|w| and both stability counts; per numeric factorisation its seconds (PETSc log
event), MUMPS's effective memory (INFOG(21) max per rank, INFOG(22) total, MB), factor
entries (INFOG(29) full rank, INFOG(35) effective) and flops (RINFOG(3), BLR RINFOG(14));
peak RSS per rank; the 1-minute load before and after. The serial full-rank run (and, from
``--flat-from`` unknowns on, the one run per rank count, which then skips the buckled solve)
also factors the flat state's J with every storage in turn (full rank, BLR at each
``--sweep`` CNTL(7), out of core): seconds, memory, flops and the negative-pivot count against
the full-rank one.

Then the largest size: its mesh size is chosen from the run's own measurements (MUMPS
memory ~ a N^p per storage, the rest of the process ~ a + b N, the time of a flat solve from
the largest flat-solve run) as the largest whose predicted peak is under ``--max-gb`` (and what
is available less ``--reserve-gb``) and whose predicted time fits what is left of
``--budget-min``; it runs with ``--largest`` (storage:ranks, default out of core on 2 ranks),
the flat solve only.

It prints (rank 0 of the driver) the tables with verdicts: BLR and out-of-core against the
full-rank factor (Pi, max|w| unchanged to 1e-7 relative, stability counts equal), whether
BLR wins (less memory and no slower, per factorisation and per Newton solve) per size, the
unknowns / memory per rank / seconds per Newton iteration table for 1 and 2 ranks, the
1e7-unknown model from the fitted flops and memory, the largest size (its memory and time
limits, measured against predicted, and the model's largest size on an idle machine) and one
verdict line per target; the 1-minute load at the start and end of every configuration and of
the whole run. Every configuration runs in its own process (peak memory per configuration);
before each, the available memory is checked against an estimate from the smaller sizes,
and a configuration that would not fit is skipped and named.

    ./fvk-env python3 benchmarks/scaling.py --out scratch/scaling     # all of it, ~1 h
    ./fvk-env python3 benchmarks/scaling.py --quick                   # smoke run, ~2 min
    ./fvk-env python3 benchmarks/scaling.py --report scratch/a/scaling.json,scratch/b/...
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve()
#: Pi and max|w| of BLR / out-of-core runs against the full-rank run: Newton stops at a step
#: of 1e-8 relative (snes_stol) or a residual of 1e-10 of the sources, so two converged
#: solves of the same problem agree to about 1e-8; 1e-7 leaves a factor 10.
RESULT_RTOL = 1e-7
#: BLR "wins" at a size if it needs less memory and at most this factor of the full-rank time
#: per factorisation (times under load scatter by about this much between runs).
TIME_SLACK = 1.05


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--h", default="0.012,0.006", help="mesh sizes, largest first")
    p.add_argument("--ranks", default="1,2")
    p.add_argument("--modes", default="full,blr,ooc")
    p.add_argument("--blr-tol", type=float, default=None, help="CNTL(7) (default: the plate's)")
    p.add_argument("--reserve-gb", type=float, default=2.0,
                   help="memory to leave free (GB) when starting a configuration")
    p.add_argument("--max-gb", type=float, default=14.0,
                   help="largest peak memory of one configuration (GB), the largest size's too")
    p.add_argument("--sweep", default="1e-8,1e-6,1e-4",
                   help="CNTL(7) values whose BLR inertia of the flat state's J is compared "
                        "with the full-rank one (serial full-rank runs; empty: none)")
    p.add_argument("--sweep-large", default="1e-8",
                   help="the same from --flat-from unknowns on (one run per rank count)")
    p.add_argument("--flat-from", type=int, default=700_000,
                   help="from this many unknowns: the flat state and the factor sweep only "
                        "(no buckled solve)")
    p.add_argument("--flat-solves", default="blr",
                   help="modes that also solve the flat state on their own from --flat-from "
                        "unknowns on (Newton with that factor: its iterations and time)")
    p.add_argument("--flat-solve-ranks", default="2",
                   help="rank counts of those --flat-solves runs")
    p.add_argument("--no-sweep-ooc", action="store_true",
                   help="leave the out-of-core factor out of the sweeps")
    p.add_argument("--largest", default="ooc:2",
                   help="storage:ranks of the largest-size run (flat solve; its size from the "
                        "memory and time model of the smaller sizes); empty: none")
    p.add_argument("--budget-min", type=float, default=60.0,
                   help="wall time of the whole run (minutes) the largest size must fit in")
    p.add_argument("--wait-min", type=float, default=15.0,
                   help="longest wait (minutes, over the whole run) for memory other "
                        "processes hold before a configuration is skipped")
    p.add_argument("--quick", action="store_true",
                   help="a smoke run: small meshes, one sweep tolerance, a 6-minute budget")
    p.add_argument("--report", help="print the tables of (comma-separated) scaling.json "
                                    "files of earlier runs again")
    p.add_argument("--out", default="scratch/scaling")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.h, args.sweep, args.sweep_large, args.flat_from = "0.08,0.05", "1e-8", "1e-8", 10_000
        args.budget_min, args.max_gb = 6.0, 3.0
        args.out = args.out if args.out != "scratch/scaling" else "scratch/scaling_quick"
    return args


def _unknowns(h):
    """Unknowns of the P2 plate at mesh size h (measured: 259,138 at 0.012, 1,030,386 at
    0.006)."""
    return 9.33 * (2 / h) ** 2


def _h_for(unknowns):
    """The mesh size of about ``unknowns`` unknowns, rounded up (so at most that many)."""
    h = 2 * math.sqrt(9.33 / unknowns)
    return math.ceil(h * 1e5) / 1e5


def _total_gb():
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemTotal:"):
                return float(line.split()[1]) / 2**20
    return float("nan")


def _load():
    return round(os.getloadavg()[0], 2)


def _available_gb():
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) / 2**20
    return float("nan")


def _peak_rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


# ------------------------------------------------------------------------------------------------
# One configuration (a worker process, 1 or more ranks)
# ------------------------------------------------------------------------------------------------
def _factor_for(mode, blr_tol):
    from fvk_dolfinx.solvers import la

    tol = {} if blr_tol is None else {"low_rank_tolerance": blr_tol}
    return {"full": la.MumpsFactor(low_rank=False),
            "blr": la.MumpsFactor(low_rank=True, **tol),
            "ooc": la.MumpsFactor(low_rank=False, out_of_core=True),
            "default": la.MumpsFactor(**tol)}[mode]


def _factor_info(plate):
    from fvk_dolfinx.solvers.newton import workspace

    F = workspace(plate).snes.getKSP().getPC().getFactorMatrix()
    blr = F.getMumpsIcntl(35) > 0
    return {"blr": bool(blr), "ooc": F.getMumpsIcntl(22) == 1,
            "icntl14": F.getMumpsIcntl(14), "infog1": F.getMumpsInfog(1),
            "mem_mb_max_rank": F.getMumpsInfog(21), "mem_mb_total": F.getMumpsInfog(22),
            "est_mb_max_rank": F.getMumpsInfog(16), "est_mb_total": F.getMumpsInfog(17),
            "entries_full": _entries(F.getMumpsInfog(29)),
            "entries": _entries(F.getMumpsInfog(35)) if blr else _entries(F.getMumpsInfog(29)),
            "gflop_full": F.getMumpsRinfog(3) / 1e9,
            "gflop": (F.getMumpsRinfog(14) if blr else F.getMumpsRinfog(3)) / 1e9}


def _entries(v):
    return v if v >= 0 else -v * 1e6  # MUMPS: negative means millions


def factor_sweep(plate, flat, tolerances, ooc=True):
    """Each factor storage on the flat state's J, one at a time in a fresh KSP (analysis +
    numeric factorisation, then a numeric refactorisation): seconds, MUMPS memory, entries,
    flops and the negative-pivot count, against the full-rank count (the first entry)."""
    from fvk_dolfinx.solvers import la

    J = plate.create_jacobian()
    plate.jacobian(flat.u.x.petsc_vec, flat.lam, J)
    J.setOption(J.Option.SYMMETRIC, True)
    configs = [("full", 0.0, {})] + [
        ("blr", tol, {"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": tol}) for tol in tolerances
    ] + ([("ooc", 0.0, {"mat_mumps_icntl_22": 1})] if ooc else [])
    out = []
    for label, tol, extra in configs:
        plate.comm.barrier()
        t0 = time.perf_counter()
        ksp = la.create_ksp(plate.comm, "sweep_", la.MUMPS_LDLT | extra, J)
        seconds = time.perf_counter() - t0
        plate.jacobian(flat.u.x.petsc_vec, flat.lam, J)  # new values: numeric only
        ksp.setOperators(J)
        plate.comm.barrier()
        t0 = time.perf_counter()
        ksp.setUp()
        numeric = time.perf_counter() - t0
        F = ksp.getPC().getFactorMatrix()
        blr = F.getMumpsIcntl(35) > 0
        out.append({"label": label, "tol": tol, "negative": int(F.getInertia()[0]),
                    "seconds": plate.comm.allreduce(seconds, op=_max()),
                    "numeric_s": plate.comm.allreduce(numeric, op=_max()),
                    "mem_mb_max_rank": F.getMumpsInfog(21), "mem_mb_total": F.getMumpsInfog(22),
                    "entries": _entries(F.getMumpsInfog(35 if blr else 29)),
                    "gflop": (F.getMumpsRinfog(14) if blr else F.getMumpsRinfog(3)) / 1e9})
        del F  # our reference to the factor, so that the KSP's destroy frees it now
        ksp.destroy()
    J.destroy()
    return out


def _max():
    from mpi4py import MPI

    return MPI.MAX


def worker(spec):
    from mpi4py import MPI
    from petsc4py import PETSc

    import numpy as np

    from fvk_dolfinx import FvKPlate, Material, WedgeDisclination, paper_plate

    PETSc.Log.begin()
    comm = MPI.COMM_WORLD
    row = {k: v for k, v in spec.items() if k != "sweep"} | {"load_start": _load(),
                                                             "ranks": comm.size,
                                                             "t0": time.perf_counter()}
    t0 = time.perf_counter()
    geo = paper_plate(comm, "centre_point", h=spec["h"])
    plate = FvKPlate(geo, Material(40.0, 0.01), [WedgeDisclination("centre", np.pi / 3)],
                     pins=["bottom_left", "bottom_right", "top_right", "top_left"],
                     factor=_factor_for(spec["mode"], spec["blr_tol"]),
                     options_prefix="scaling_")
    row["unknowns"] = plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs
    row["setup_s"] = time.perf_counter() - t0
    event = PETSc.Log.Event("MatCholFctrNum")
    before = event.getPerfInfo()
    t0 = time.perf_counter()
    flat = plate.solve()
    row["flat_s"], row["flat_its"] = time.perf_counter() - t0, flat.iterations
    after = event.getPerfInfo()
    row["stability_flat"] = plate.stability(flat.u.x.petsc_vec, flat.lam)
    if not spec.get("buckled", True):  # the largest sizes: the flat state, then the sweep
        count = after["count"] - before["count"]
        row |= {"its": flat.iterations, "per_it_s": row["flat_s"] / max(flat.iterations, 1),
                "factor_s": (after["time"] - before["time"]) / max(count, 1),
                "pi": flat.energies()["pi"], "max_w": flat.max_abs_deflection(),
                "stability": row["stability_flat"]}
        row |= _factor_info(plate)
        plate.destroy()  # Newton's factor: the sweep's factors come one at a time
        if spec.get("sweep") is not None:
            row["sweep"] = factor_sweep(plate, flat, spec["sweep"], spec.get("sweep_ooc", True))
        return _finish(comm, row)
    if spec["mode"] == "full" and spec.get("sweep"):
        row["sweep"] = factor_sweep(plate, flat, spec["sweep"])
    before = event.getPerfInfo()
    t0 = time.perf_counter()
    state = plate.solve(flat, perturbation=lambda x: (x[0] - 1) ** 2 - (x[1] - 1) ** 2,
                        amplitude=0.5)
    row["newton_s"] = time.perf_counter() - t0
    after = event.getPerfInfo()
    row["its"] = state.iterations
    row["per_it_s"] = row["newton_s"] / max(state.iterations, 1)
    count = after["count"] - before["count"]
    row["factor_s"] = (after["time"] - before["time"]) / max(count, 1)
    row["pi"] = state.energies()["pi"]
    row["max_w"] = state.max_abs_deflection()
    row["stability"] = plate.stability(state.u.x.petsc_vec, state.lam)
    row |= _factor_info(plate)
    plate.destroy()
    _finish(comm, row)


def _finish(comm, row):
    """Times as the slowest rank's, peak RSS per rank, the load; printed by rank 0."""
    from mpi4py import MPI

    for key in ("newton_s", "per_it_s", "factor_s", "setup_s", "flat_s"):
        if key in row:
            row[key] = comm.allreduce(row[key], op=MPI.MAX)
    row["wall_s"] = comm.allreduce(time.perf_counter() - row["t0"], op=MPI.MAX)
    del row["t0"]
    rss = comm.gather(_peak_rss_mb(), root=0)
    row["load_end"] = _load()
    if comm.rank == 0:
        row["peak_rss_mb_max_rank"], row["peak_rss_mb_total"] = max(rss), sum(rss)
        print("RESULT " + json.dumps(row), flush=True)


# ------------------------------------------------------------------------------------------------
# The driver: one process per configuration, then the tables
# ------------------------------------------------------------------------------------------------
def _estimate_gb(rows, mode, ranks, h, sweep):
    """Peak RSS (GB) of a configuration from the largest smaller size on as many ranks: the
    storage's MUMPS memory ~ N^1.15 (measured between 2.6e5 and 1e6 unknowns; the largest
    storage's if this one was not run there) plus the rest of the process ~ N (from the runs
    without a sweep), x 1.4 with a sweep (its factors stay in the peak), else x 1.1."""
    known = [r for r in rows if r["ranks"] == ranks and r["unknowns"] < _unknowns(h)]
    if not known:
        return 0.0
    n = max(r["unknowns"] for r in known)
    known = [r for r in known if r["unknowns"] == n]
    mine = [r["mem_mb_total"] for r in known if r["mode"] == mode]
    mem = max(mine or [r["mem_mb_total"] for r in known])
    clean = [r for r in known if not r.get("sweep")] or known
    rest = min(r["peak_rss_mb_total"] - r["mem_mb_total"] for r in clean)
    scale = _unknowns(h) / n
    return (mem * scale**1.15 + rest * scale) * (1.4 if sweep else 1.1) / 1024


def _wait_for_memory(need, args, waited):
    """Wait (up to ``--wait-min`` over the whole run, ``waited`` = [seconds so far]) until
    ``need`` GB plus the reserve are available; whether they are."""
    while need > _available_gb() - args.reserve_gb and waited[0] < args.wait_min * 60:
        time.sleep(20)
        waited[0] += 20
    return need <= _available_gb() - args.reserve_gb


def _run(spec, ranks, rows, skipped, label):
    """One configuration in its own process (group); its RESULT row appended to ``rows``."""
    cmd = [sys.executable, str(HERE), "--worker", json.dumps(spec)]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks)] + cmd
    print(f"# {time.strftime('%H:%M:%S')} running {label}, load {_load()}, "
          f"{_available_gb():.1f} GB available", flush=True)
    out = subprocess.run(cmd, capture_output=True, text=True)
    found = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    if not found:
        skipped.append(f"{label}: failed ({out.stderr.strip().splitlines()[-3:]})")
        print(f"# {label} failed: {out.stderr[-2000:]}", flush=True)
        return None
    row = json.loads(found[0][len("RESULT "):])
    rows.append(row)
    print(f"# {time.strftime('%H:%M:%S')} done {label}: {row['unknowns']:,} unknowns, "
          f"{row['setup_s']:.0f} s set-up, {row['flat_s']:.0f} s flat solve, "
          f"{row.get('newton_s', 0):.0f} s buckled, peak RSS "
          f"{row['peak_rss_mb_total']:.0f} MB, load {row['load_start']} / {row['load_end']}",
          flush=True)
    return row


def run_all(args, t_start):
    """Every (size, ranks, storage), then the largest size that fits memory and time."""
    rows, skipped, waited = [], [], [0.0]
    flat_solves = args.flat_solves.split(",") if args.flat_solves else []
    flat_ranks = [int(v) for v in args.flat_solve_ranks.split(",") if v]
    for h in (float(v) for v in args.h.split(",")):
        for ranks in (int(v) for v in args.ranks.split(",")):
            for i, mode in enumerate(args.modes.split(",")):
                flat_only = _unknowns(h) >= args.flat_from
                if flat_only and i > 0 and not (mode in flat_solves and ranks in flat_ranks):
                    continue  # the first mode's sweep factors J with every storage
                tols = args.sweep_large if flat_only else args.sweep
                sweep = [float(v) for v in tols.split(",") if v] \
                    if (ranks == 1 or flat_only) and i == 0 else None
                need = _estimate_gb(rows, mode, ranks, h, sweep)
                if need > args.max_gb or not _wait_for_memory(need, args, waited):
                    skipped.append(f"h {h} {mode} {ranks} rank(s): ~{need:.1f} GB needed, "
                                   f"{_available_gb():.1f} GB available")
                    continue
                spec = {"h": h, "mode": mode, "blr_tol": args.blr_tol, "sweep": sweep,
                        "buckled": not flat_only, "sweep_ooc": not args.no_sweep_ooc}
                _run(spec, ranks, rows, skipped, f"h {h} {mode} on {ranks} rank(s)")
                _save(args.out, rows, skipped)
    if args.largest:
        mode, ranks = args.largest.split(":")
        remaining = args.budget_min * 60 - (time.perf_counter() - t_start)
        pick = pick_largest(rows, mode, int(ranks), args.max_gb, args.reserve_gb, remaining)
        if pick.get("h"):
            spec = {"h": pick["h"], "mode": mode, "blr_tol": args.blr_tol, "sweep": None,
                    "buckled": False, "largest": pick}
            _run(spec, int(ranks), rows, skipped, f"the largest size, h {pick['h']} {mode} "
                 f"on {ranks} rank(s) (predicted {pick['unknowns']:,.0f} unknowns, "
                 f"{pick['gb']:.1f} GB, {pick['s'] / 60:.1f} min)")
        else:
            skipped.append("the largest size: " + pick["why"])
        _save(args.out, rows, skipped)
    return rows, skipped


def _save(out, rows, skipped):
    path = pathlib.Path(out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "scaling.json").write_text(json.dumps({"rows": rows, "skipped": skipped}, indent=1))


def _fmt(v, spec=".3g"):
    return format(v, spec) if isinstance(v, float) else str(v)


def tables(rows, skipped) -> str:
    lines = ["## Per configuration", "",
             "| unknowns | ranks | mode | Newton its (flat, buckled) | s/it | s/factorisation | "
             "MUMPS MB/rank | "
             "MUMPS MB total | peak RSS MB/rank | factor Mentries | GFlop | Pi | max abs w | "
             "stability flat / buckled | load start / end |", "|" + "---|" * 15]
    key = sorted(rows, key=lambda r: (r["unknowns"], r["ranks"], r["mode"]))
    for r in key:
        lines.append(
            f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']}{' (BLR)' if r['blr'] else ''} "
            f"| {r['flat_its']}, {r['its'] if r.get('buckled', True) else '-'} | "
            f"{r['per_it_s']:.2f} | {r['factor_s']:.2f} | "
            f"{r['mem_mb_max_rank']} | {r['mem_mb_total']} | {r['peak_rss_mb_max_rank']:.0f} | "
            f"{r['entries'] / 1e6:.1f} | {r['gflop']:.1f} | {r['pi']:.10e} | "
            f"{r['max_w']:.8f} | {r['stability_flat']} / {r['stability']} | "
            f"{r['load_start']} / {r['load_end']} |")
    lines += ["", "## Verdicts against the full-rank factor (same size and ranks)", "",
              "| unknowns | ranks | mode | solve | rel. change Pi | rel. change max abs w | "
              "stability counts | memory / full | time per factorisation / full | "
              "Newton solve time / full | verdict |", "|" + "---|" * 11]
    wins = {}
    for r in key:
        c = _compare(r, rows)
        if c is None:
            continue
        if c["blr"]:
            wins.setdefault(r["ranks"], []).append(
                (r["unknowns"], c["mem"] < 1 and c["tim"] <= TIME_SLACK
                 and not c["newton"] > TIME_SLACK))
        lines.append(f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']} | {_solve(r)} | "
                     f"{c['dpi']:.1e} | {c['dw']:.1e} | "
                     f"{'equal' if c['same'] else 'DIFFERENT'} | {c['mem']:.2f} | "
                     f"{c['tim']:.2f} | {c['newton']:.2f} | "
                     f"{'unchanged (met)' if c['ok'] else 'CHANGED (missed)'} |")
    lines += ["", f"Tolerance: {RESULT_RTOL:g} relative (Newton's step test 1e-8, x10); the "
              "counts must be equal. BLR wins = less memory and at most "
              f"{TIME_SLACK} x the full-rank time per factorisation and per Newton solve "
              "(BLR's inexact steps can add iterations)."]
    for ranks, w in sorted(wins.items()):
        lines.append(f"- {ranks} rank(s): BLR wins at " + ", ".join(
            f"{n:,}: {'yes' if y else 'no'}" for n, y in sorted(w)))
    lines += _size_table(rows) + _sweep_table(rows) + _model(rows)
    lines += _largest_lines(rows, skipped) + _verdicts(rows)
    if skipped:
        lines += ["", "Skipped: " + "; ".join(skipped)]
    return "\n".join(lines)


def _solve(r):
    return "flat + buckled" if r.get("buckled", True) else "flat"


def _rel(a, b):
    """|a - b| / |b|, or |a - b| where b is 0 (max|w| of the flat state)."""
    return abs(a - b) / abs(b) if b else abs(a - b)


def _compare(r, rows):
    """A non-full-rank row against the full-rank row of the same size and ranks (None if
    there is none): relative changes, counts, memory and time ratios, the verdict."""
    full = next((f for f in rows if f["mode"] == "full" and f["unknowns"] == r["unknowns"]
                 and f["ranks"] == r["ranks"]), None)
    if full is None or r["mode"] == "full":
        return None
    dpi, dw = _rel(r["pi"], full["pi"]), _rel(r["max_w"], full["max_w"])
    same = (r["stability"], r["stability_flat"]) == (full["stability"], full["stability_flat"])
    key = "newton_s" if "newton_s" in r and "newton_s" in full else "flat_s"
    return {"n": r["unknowns"], "dpi": dpi, "dw": dw, "same": same,
            "blr": r["mode"] == "blr" or (r["mode"] == "default" and r["blr"]),
            "mem": r["mem_mb_total"] / full["mem_mb_total"],
            "tim": r["factor_s"] / full["factor_s"], "newton": r[key] / full[key],
            "ok": dpi <= RESULT_RTOL and dw <= RESULT_RTOL and same}


def _size_table(rows):
    lines = ["", "## Unknowns, memory per rank, seconds per Newton iteration", "",
             "| unknowns | ranks | factor | solve (its) | MUMPS MB/rank | peak RSS MB/rank | "
             "s/it | load start / end |", "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["ranks"], r["unknowns"], r["mode"])):
        lines.append(f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']} | {_solve(r)} "
                     f"({r['its']}) | {r['mem_mb_max_rank']} | "
                     f"{r['peak_rss_mb_max_rank']:.0f}"
                     f"{' (with the sweep)' if r.get('sweep') else ''} | {r['per_it_s']:.2f} | "
                     f"{r['load_start']} / {r['load_end']} |")
    return lines


def _sweep_table(rows):
    lines = ["", "## One factorisation of the flat state's J per factor storage", "",
             "| unknowns | ranks | factor | CNTL(7) | s (analysis + numeric) | s numeric | "
             "MUMPS MB/rank | MUMPS MB total | factor Mentries | GFlop | negative pivots | "
             "exact | load |", "|" + "---|" * 13]
    swept = [r for r in rows if r.get("sweep") and isinstance(r["sweep"][0], dict)]
    for r in sorted(swept, key=lambda r: (r["unknowns"], r["ranks"])):
        exact = r["sweep"][0]["negative"]
        for s in r["sweep"]:
            label = s.get("label", "blr" if s["tol"] else "full")
            lines.append(f"| {r['unknowns']:,} | {r['ranks']} | {label} | "
                         f"{s['tol']:g} | {s['seconds']:.2f} | {s.get('numeric_s', 0):.2f} | "
                         f"{s.get('mem_mb_max_rank', '')} | {s['mem_mb_total']} | "
                         f"{s['entries'] / 1e6:.1f} | {s.get('gflop', 0):.1f} | "
                         f"{s['negative']} | {'yes' if s['negative'] == exact else 'NO'} | "
                         f"{r['load_start']} |")
    return lines


def _fit(points):
    """(a, p) of y = a N^p through the smallest and largest N."""
    (n0, y0), (n1, y1) = min(points), max(points)
    p = math.log(y1 / y0) / math.log(n1 / n0)
    return y1 / n1**p, p


def _sweep_points(rows, ranks, label, tol):
    """{unknowns: sweep entry} of one factor storage on ``ranks`` ranks; where a size has no
    sweep, the Newton run of that storage (its factor's figures, its numeric factorisation
    time)."""
    from fvk_dolfinx.solvers.la import BLR_TOLERANCE

    out = {r["unknowns"]: {"gflop": r["gflop"], "mem_mb_total": r["mem_mb_total"],
                           "numeric_s": r["factor_s"]}
           for r in rows if r["ranks"] == ranks and r["mode"] == label
           and (label != "blr" or (r["blr_tol"] or BLR_TOLERANCE) == tol)
           and math.isfinite(r["factor_s"])}
    out |= {r["unknowns"]: s for r in rows if r["ranks"] == ranks
            for s in r.get("sweep", []) if isinstance(s, dict) and s.get("label") == label
            and s["tol"] == tol}
    return out


def _model(rows, target=1e7, node_gb=(24, 192)):
    """Fit flops and MUMPS memory of the serial factor sweeps (full rank, BLR at the plate's
    tolerance) as a N^p through the smallest and largest size; the flop rate of the largest
    serial factorisation and the memory overhead of 2 ranks over 1 (same size) give the
    layout of a ``target``-unknown factorisation over nodes."""
    from fvk_dolfinx.solvers.la import BLR_TOLERANCE

    lines = ["", f"## Model of a {target:.0e}-unknown factorisation", ""]
    for label, tol in (("full", 0.0), ("blr", BLR_TOLERANCE), ("ooc", 0.0)):
        one, two = (_sweep_points(rows, ranks, label, tol) for ranks in (1, 2))
        if len(one) < 2:
            lines.append(f"- {label}: fewer than two sizes measured, no fit")
            continue
        a_f, p_f = _fit([(n, s["gflop"]) for n, s in one.items()])
        a_m, p_m = _fit([(n, s["mem_mb_total"]) for n, s in one.items()])
        big = max(one)
        rate = one[big]["gflop"] / one[big]["numeric_s"]  # GFlop/s of one (loaded) core
        pair = max((n for n in two if n in one), default=None)
        overhead = two[pair]["mem_mb_total"] / one[pair]["mem_mb_total"] if pair else 1.0
        gflop, mem_gb = a_f * target**p_f, a_m * target**p_m / 1024
        lines.append(
            f"- {label}{f' (CNTL(7) {tol:g})' if tol else ''}: flops ~ N^{p_f:.2f} -> "
            f"{gflop:,.0f} GFlop; MUMPS memory ~ N^{p_m:.2f} -> {mem_gb:,.0f} GB on one rank, "
            f"x{overhead:.2f} in total on 2 ranks (measured at {pair or 0:,}); "
            f"{rate:.1f} GFlop/s per core measured at {big:,} -> "
            f"{gflop / rate / 3600:.2f} core-hours per numeric factorisation")
        for gb in node_gb:
            usable = 0.75 * gb  # the rest: mesh, forms, vectors, MPI buffers, the OS
            nodes = math.ceil(mem_gb * overhead / usable)
            lines.append(f"  - nodes of {gb} GB ({usable:.0f} GB for MUMPS): >= {nodes} "
                         f"node(s), {mem_gb * overhead / nodes:.1f} GB per node")
    return lines


# ------------------------------------------------------------------------------------------------
# The largest size: memory and time from the smaller sizes of the same run
# ------------------------------------------------------------------------------------------------
#: Predicted peak memory and time are multiplied by these (the fits are two-point power laws;
#: the out-of-core solves also read the factor back, which the factorisation times leave out).
MEMORY_MARGIN, TIME_MARGIN = 1.1, 1.25
#: Kept free on an idle machine (the OS, page cache for the out-of-core files, MPI buffers).
IDLE_RESERVE_GB = 2.0


def _mumps_fit(rows, ranks, mode):
    """(a, p) of MUMPS's total memory (MB) ~ a N^p for one storage on ``ranks`` ranks."""
    from fvk_dolfinx.solvers.la import BLR_TOLERANCE

    pts = _sweep_points(rows, ranks, mode, BLR_TOLERANCE if mode == "blr" else 0.0)
    return _fit([(n, s["mem_mb_total"]) for n, s in pts.items()]) if len(pts) >= 2 else None


def _rest_fit(rows, ranks):
    """(a, b) of the process's memory beside MUMPS (peak RSS minus MUMPS memory, summed over
    the ranks, MB) ~ a + b N, through the runs without a factor sweep (whose extra factors
    stay in the peak); from one size only: b N."""
    pts = {}
    for r in rows:
        if r["ranks"] == ranks and not r.get("sweep"):
            rest = r["peak_rss_mb_total"] - r["mem_mb_total"]
            pts[r["unknowns"]] = min(rest, pts.get(r["unknowns"], math.inf))
    if not pts:
        return None
    (n0, y0), (n1, y1) = min(pts.items()), max(pts.items())
    b = (y1 - y0) / (n1 - n0) if n1 > n0 else 0.0
    return (y1 - b * n1, b) if b > 0 else (0.0, y1 / n1)


def _predict_gb(mem, rest, n):
    return MEMORY_MARGIN * (mem[0] * n ** mem[1] + rest[0] + rest[1] * n) / 1024


def _time_model(rows, mode, ranks):
    """Seconds of a flat-solve run with ``mode`` at N unknowns, from the largest flat-solve
    run with a sweep on ``ranks`` ranks: set-up ~ N, (its + 1, the stability count's
    refactorisation) iterations, each its numeric factorisation ~ N^1.5 (nested dissection)
    times the sweep's numeric-factorisation ratio of ``mode`` to full rank, plus the rest of
    the iteration (assembly, analysis, solves) ~ N (the storage's own iteration count is not
    modelled: meant for full rank and out of core)."""
    base = [r for r in rows if r["ranks"] == ranks and not r.get("buckled", True)
            and r.get("sweep")]
    if not base:
        return None
    b = max(base, key=lambda r: r["unknowns"])
    full = next(s for s in b["sweep"] if s["label"] == "full")
    this = next((s for s in b["sweep"] if s["label"] == mode), full)
    ratio = max(this["numeric_s"] / full["numeric_s"], 1.0)
    n1, per_it = b["unknowns"], b["flat_s"] / max(b["flat_its"], 1)
    fact = min(b["factor_s"], per_it)
    return lambda n: TIME_MARGIN * (b["setup_s"] * n / n1 + (b["flat_its"] + 1) * (
        fact * ratio * (n / n1) ** 1.5 + (per_it - fact) * n / n1))


def _largest_n(fits, cap, n_from, seconds=None, limit=math.inf):
    """Largest N (steps of 2 %) above ``n_from`` whose predicted memory is under ``cap`` GB
    and (if ``seconds``) predicted time under ``limit``."""
    mem, rest = fits
    best = None
    for k in range(1, 500):
        n = n_from * 1.02**k
        if _predict_gb(mem, rest, n) > cap or (seconds and seconds(n) > limit):
            break
        best = n
    return best


def pick_largest(rows, mode, ranks, max_gb, reserve_gb, remaining_s):
    """The largest size's mesh size from the memory (``max_gb``, and what is available less
    ``reserve_gb``) and time (``remaining_s``) models; the limits of each, or why not."""
    fits = (_mumps_fit(rows, ranks, mode), _rest_fit(rows, ranks))
    seconds = _time_model(rows, mode, ranks)
    if None in fits or seconds is None:
        return {"why": f"no memory or time model for {mode} on {ranks} rank(s) (needs two "
                       "sizes and a flat-solve run with a sweep)"}
    cap = min(max_gb, _available_gb() - reserve_gb)
    n1 = max(r["unknowns"] for r in rows)
    n_mem = _largest_n(fits, cap, n1)
    n_time = _largest_n(fits, math.inf, n1, seconds, remaining_s)
    pick = {"cap_gb": cap, "n_mem": n_mem, "n_time": n_time, "remaining_s": remaining_s,
            "largest_measured": n1}
    if not n_mem or not n_time or min(n_mem, n_time) < 1.2 * n1:
        return pick | {"why": f"nothing 1.2 x above {n1:,} fits: memory limit "
                              f"{n_mem or 0:,.0f} unknowns ({cap:.1f} GB), time limit "
                              f"{n_time or 0:,.0f} ({remaining_s / 60:.0f} min left)"}
    h = _h_for(min(n_mem, n_time))
    n = _unknowns(h)
    return pick | {"h": h, "unknowns": n, "gb": _predict_gb(*fits, n), "s": seconds(n),
                   "limit": "memory" if n_mem <= n_time else "time"}


def _largest_lines(rows, skipped):
    """The largest size: its limits, measured against predicted, the idle-machine model."""
    lines = ["", "## The largest size", ""]
    big = next((r for r in rows if r.get("largest")), None)
    if big is None:
        return lines + ["Not run: " + "; ".join(s for s in skipped if "largest" in s)]
    p, idle = big["largest"], _total_gb() - IDLE_RESERVE_GB
    lim = "memory" if p["limit"] == "memory" else "wall time"
    lines += [
        f"- {big['unknowns']:,} unknowns, {big['mode']} on {big['ranks']} rank(s), the flat "
        f"solve: the largest that fits in {p['cap_gb']:.0f} GB beside other work and in the "
        f"{p['remaining_s'] / 60:.0f} min left of the run's budget (the limit: {lim}; memory "
        f"alone allowed {p['n_mem']:,.0f} unknowns, time alone {p['n_time']:,.0f}).",
        f"- predicted {p['gb']:.1f} GB peak and {p['s'] / 60:.1f} min; measured "
        f"{big['peak_rss_mb_total'] / 1024:.1f} GB peak RSS in total "
        f"({big['mem_mb_total'] / 1024:.1f} GB MUMPS) and "
        f"{big['wall_s'] / 60:.1f} min (set-up, flat solve, stability count); "
        f"{big['flat_its']} Newton iterations, "
        f"{big['per_it_s']:.0f} s each, numeric factorisation {big['factor_s']:.0f} s; "
        f"stability count {big['stability_flat']}."]
    for ranks in sorted({1, big["ranks"]}):
        rest = _rest_fit(rows, ranks)
        found = []
        for mode in ("full", "blr", "ooc"):
            mem = _mumps_fit(rows, ranks, mode)
            if mem and rest:
                n = _largest_n((mem, rest), idle, 1e4)
                found.append(f"{mode} {n:,.0f}" if n else f"{mode} -")
        lines.append(f"- on an idle {_total_gb():.0f} GB machine ({idle:.0f} GB usable) the "
                     f"model predicts, {ranks} rank(s), largest N by memory: "
                     + ", ".join(found))
    return lines


def _verdicts(rows):
    """One line per target of items 2 and 4."""
    from fvk_dolfinx.solvers.la import BLR_MIN_UNKNOWNS, BLR_TOLERANCE

    lines = ["", "## Verdicts (issue 23, items 2 and 4)", ""]
    comp = [c for c in (_compare(r, rows) for r in rows) if c]
    ok = all(c["ok"] for c in comp)
    lines.append(f"- Pi, max|w| unchanged with BLR / out of core (to {RESULT_RTOL:g}): "
                 f"{'met' if ok else 'MISSED'} ({len(comp)} comparisons, largest change "
                 f"{max((max(c['dpi'], c['dw']) for c in comp), default=0):.1e}); stability "
                 f"counts equal: {'met' if all(c['same'] for c in comp) else 'MISSED'}")
    exact = [(r["unknowns"], r["ranks"], s["label"], s["negative"] == r["sweep"][0]["negative"])
             for r in rows if r.get("sweep") for s in r["sweep"]
             if s["label"] == "ooc" or (s["label"] == "blr" and s["tol"] == BLR_TOLERANCE)]
    flat = {}
    for r in rows:
        flat.setdefault(r["unknowns"], set()).add(r["stability_flat"])
    lines.append(f"- inertia exact (BLR at CNTL(7) {BLR_TOLERANCE:g} and out of core against "
                 f"full rank, {len(exact)} factors): "
                 f"{'met' if exact and all(e[3] for e in exact) else 'MISSED'}; the flat "
                 f"state's stability count per size (all storages and ranks): "
                 + ", ".join(f"{n:,}: {'/'.join(str(v) for v in sorted(c))}"
                             for n, c in sorted(flat.items()))
                 + (" (one value per size: met)" if all(len(c) == 1 for c in flat.values())
                    else " (DIFFERENT within a size: missed)"))
    blr = [c for c in comp if c["blr"]]
    per_f = [c["n"] for c in blr if c["mem"] < 1 and c["tim"] <= TIME_SLACK]
    per_s = [c["n"] for c in blr if c["mem"] < 1 and c["newton"] <= TIME_SLACK]
    lines.append(
        f"- BLR wins per factorisation at {_ns(per_f)}; per Newton solve at {_ns(per_s)}; "
        + ("BLR stays off by default (la.BLR_MIN_UNKNOWNS = None): met, measured again"
           if not per_s and BLR_MIN_UNKNOWNS is None else
           f"the default should switch from {min(per_s):,} unknowns (la.BLR_MIN_UNKNOWNS = "
           f"{BLR_MIN_UNKNOWNS})" if per_s else "BLR_MIN_UNKNOWNS should be None"))
    for ranks in sorted({r["ranks"] for r in rows}):
        mine = [r for r in rows if r["ranks"] == ranks]
        lines.append(f"- item 4 table, {ranks} rank(s): {len(mine)} rows up to "
                     f"{max(r['unknowns'] for r in mine):,} unknowns")
    return lines


def _ns(ns):
    return ", ".join(f"{n:,}" for n in sorted(set(ns))) or "no measured size"


def main(argv=None):
    args = _args(argv)
    if args.worker:
        worker(json.loads(args.worker))
        return
    if args.report:
        rows, skipped = [], []
        for name in args.report.split(","):
            data = json.loads(pathlib.Path(name).read_text())
            rows, skipped = rows + data["rows"], skipped + data["skipped"]
        print(tables(rows, skipped))
        return
    load0, clock0 = _load(), time.strftime("%Y-%m-%d %H:%M:%S")
    t0 = time.perf_counter()
    rows, skipped = run_all(args, t0)
    text = tables(rows, skipped)
    text += (f"\n\nWhole run: started {clock0}, load (1 min) at the start {load0}, at the end "
             f"{_load()}; {time.perf_counter() - t0:.0f} s in all; nproc {os.cpu_count()}, "
             f"{_total_gb():.1f} GB.")
    print(text)
    pathlib.Path(args.out, "scaling.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
