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

It prints (rank 0 of the driver) the tables with verdicts: BLR and out-of-core against the
full-rank factor (Pi, max|w| unchanged to 1e-7 relative, stability counts equal), whether
BLR wins (less memory and no slower) per size, the unknowns / memory per rank / seconds per
Newton iteration table for 1 and 2 ranks, and the 1e7-unknown model from the fitted flops
and memory. Every configuration runs in its own process (peak memory per configuration);
before each, the available memory is checked against an estimate from the smaller sizes
(``--reserve-gb`` kept free), and a configuration that would not fit is skipped and named.

    ./fvk-env python3 benchmarks/scaling.py --h 0.012,0.006 --out scratch/scaling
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
    p.add_argument("--reserve-gb", type=float, default=4.0,
                   help="memory to leave free (GB) when starting a configuration")
    p.add_argument("--max-gb", type=float, default=12.0, help="largest run allowed (GB)")
    p.add_argument("--sweep", default="1e-10,1e-8,1e-6,1e-4,1e-3",
                   help="CNTL(7) values whose BLR inertia of the flat state's J is compared "
                        "with the full-rank one (serial full-rank runs; empty: none)")
    p.add_argument("--flat-from", type=int, default=700_000,
                   help="from this many unknowns: the flat state and the factor sweep only "
                        "(no buckled solve)")
    p.add_argument("--no-sweep-ooc", action="store_true",
                   help="leave the out-of-core factor out of the sweeps")
    p.add_argument("--machine-gb", type=float, default=20.0,
                   help="memory of this machine for MUMPS (GB), for the largest-size estimate")
    p.add_argument("--report", help="print the tables of (comma-separated) scaling.json "
                                    "files of earlier runs again")
    p.add_argument("--out", default="scratch/scaling")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    return p.parse_args(argv)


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
                                                             "ranks": comm.size}
    t0 = time.perf_counter()
    geo = paper_plate(comm, "centre_point", h=spec["h"])
    plate = FvKPlate(geo, Material(40.0, 0.01), [WedgeDisclination("centre", np.pi / 3)],
                     pins=["bottom_left", "bottom_right", "top_right", "top_left"],
                     factor=_factor_for(spec["mode"], spec["blr_tol"]),
                     options_prefix="scaling_")
    row["unknowns"] = plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs
    row["setup_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    flat = plate.solve()
    row["flat_s"], row["flat_its"] = time.perf_counter() - t0, flat.iterations
    row["stability_flat"] = plate.stability(flat.u.x.petsc_vec, flat.lam)
    if not spec.get("buckled", True):  # the largest sizes: the flat state, then the sweep
        row |= {"its": flat.iterations, "per_it_s": row["flat_s"] / max(flat.iterations, 1),
                "factor_s": float("nan"), "pi": flat.energies()["pi"],
                "max_w": flat.max_abs_deflection(), "stability": row["stability_flat"]}
        row |= _factor_info(plate)
        plate.destroy()  # Newton's factor: the sweep's factors come one at a time
        row["sweep"] = factor_sweep(plate, flat, spec.get("sweep") or [],
                                    spec.get("sweep_ooc", True))
        return _finish(comm, row)
    if spec["mode"] == "full" and spec.get("sweep"):
        row["sweep"] = factor_sweep(plate, flat, spec["sweep"])
    event = PETSc.Log.Event("MatCholFctrNum")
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
    rss = comm.gather(_peak_rss_mb(), root=0)
    row["load_end"] = _load()
    if comm.rank == 0:
        row["peak_rss_mb_max_rank"], row["peak_rss_mb_total"] = max(rss), sum(rss)
        print("RESULT " + json.dumps(row), flush=True)


# ------------------------------------------------------------------------------------------------
# The driver: one process per configuration, then the tables
# ------------------------------------------------------------------------------------------------
def _estimate_gb(rows, mode, ranks, h):
    """Peak RSS of a configuration from the same mode's smaller sizes (N ~ h^-2, memory
    ~ N^1.2, the exponent measured between 2.6e5 and 1e6 unknowns)."""
    known = [r for r in rows if r["mode"] == mode and r["ranks"] == ranks]
    if not known:
        return 0.0
    last = max(known, key=lambda r: r["unknowns"])
    return last["peak_rss_mb_total"] / 1024 * (last["h"] / h) ** (2 * 1.2)


def run_all(args):
    rows, skipped = [], []
    hs = [float(v) for v in args.h.split(",")]
    for h in hs:
        for ranks in (int(v) for v in args.ranks.split(",")):
            for i, mode in enumerate(args.modes.split(",")):
                flat_only = 9.33 * (2 / h) ** 2 >= args.flat_from  # P2 here: N ~ 9.33 (2/h)^2
                if flat_only and i > 0:
                    continue  # the first mode's sweep factors J with every storage
                need, free = _estimate_gb(rows, mode, ranks, h), _available_gb()
                if need > min(args.max_gb, free - args.reserve_gb):
                    skipped.append(f"h {h} {mode} {ranks} rank(s): ~{need:.1f} GB needed, "
                                   f"{free:.1f} GB available")
                    continue
                sweep = [float(v) for v in args.sweep.split(",") if v] \
                    if ranks == 1 or flat_only else []
                spec = {"h": h, "mode": mode, "blr_tol": args.blr_tol, "sweep": sweep,
                        "buckled": not flat_only, "sweep_ooc": not args.no_sweep_ooc}
                cmd = [sys.executable, str(HERE), "--worker", json.dumps(spec)]
                if ranks > 1:
                    cmd = ["mpirun", "-n", str(ranks)] + cmd
                print(f"# running h {h} {mode} on {ranks} rank(s), load {_load()}, "
                      f"{free:.1f} GB available", flush=True)
                out = subprocess.run(cmd, capture_output=True, text=True)
                found = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
                if not found:
                    skipped.append(f"h {h} {mode} {ranks} rank(s): failed "
                                   f"({out.stderr.strip().splitlines()[-1:]})")
                    continue
                rows.append(json.loads(found[0][len("RESULT "):]))
                _save(args.out, rows, skipped)
    return rows, skipped


def _save(out, rows, skipped):
    path = pathlib.Path(out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "scaling.json").write_text(json.dumps({"rows": rows, "skipped": skipped}, indent=1))


def _fmt(v, spec=".3g"):
    return format(v, spec) if isinstance(v, float) else str(v)


def tables(rows, skipped, machine_gb=20.0) -> str:
    lines = ["## Per configuration", "",
             "| unknowns | ranks | mode | its | s/it | s/factorisation | MUMPS MB/rank | "
             "MUMPS MB total | peak RSS MB/rank | factor Mentries | GFlop | Pi | max abs w | "
             "stability flat / buckled | load start / end |", "|" + "---|" * 15]
    key = sorted(rows, key=lambda r: (r["unknowns"], r["ranks"], r["mode"]))
    for r in key:
        lines.append(
            f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']}{' (BLR)' if r['blr'] else ''} "
            f"| {r['its']} | {r['per_it_s']:.2f} | {r['factor_s']:.2f} | "
            f"{r['mem_mb_max_rank']} | {r['mem_mb_total']} | {r['peak_rss_mb_max_rank']:.0f} | "
            f"{r['entries'] / 1e6:.1f} | {r['gflop']:.1f} | {r['pi']:.10e} | "
            f"{r['max_w']:.8f} | {r['stability_flat']} / {r['stability']} | "
            f"{r['load_start']} / {r['load_end']} |")
    lines += ["", "## Verdicts against the full-rank factor (same size and ranks)", "",
              "| unknowns | ranks | mode | rel. change Pi | rel. change max abs w | "
              "stability counts | memory / full | time per factorisation / full | "
              "Newton solve time / full | verdict |", "|" + "---|" * 10]
    wins = {}
    for r in key:
        full = next((f for f in rows if f["mode"] == "full" and f["unknowns"] == r["unknowns"]
                     and f["ranks"] == r["ranks"]), None)
        if full is None or r is full or r["mode"] == "full":
            continue
        dpi = abs(r["pi"] - full["pi"]) / abs(full["pi"])
        dw = abs(r["max_w"] - full["max_w"]) / abs(full["max_w"])
        same = (r["stability"], r["stability_flat"]) == (full["stability"],
                                                         full["stability_flat"])
        mem = r["mem_mb_total"] / full["mem_mb_total"]
        tim = r["factor_s"] / full["factor_s"]
        newton = r["newton_s"] / full["newton_s"] if "newton_s" in r else float("nan")
        ok = dpi <= RESULT_RTOL and dw <= RESULT_RTOL and same
        if r["mode"] == "blr" or (r["mode"] == "default" and r["blr"]):
            wins.setdefault(r["ranks"], []).append(
                (r["unknowns"], mem < 1 and tim <= TIME_SLACK and not newton > TIME_SLACK))
        lines.append(f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']} | {dpi:.1e} | "
                     f"{dw:.1e} | {'equal' if same else 'DIFFERENT'} | {mem:.2f} | {tim:.2f} | "
                     f"{newton:.2f} | "
                     f"{'unchanged (met)' if ok else 'CHANGED (missed)'} |")
    lines += ["", f"Tolerance: {RESULT_RTOL:g} relative (Newton's step test 1e-8, x10); the "
              "counts must be equal. BLR wins = less memory and at most "
              f"{TIME_SLACK} x the full-rank time per factorisation and per Newton solve "
              "(BLR's inexact steps can add iterations)."]
    for ranks, w in sorted(wins.items()):
        lines.append(f"- {ranks} rank(s): BLR wins at " + ", ".join(
            f"{n:,}: {'yes' if y else 'no'}" for n, y in sorted(w)))
    lines += _size_table(rows) + _sweep_table(rows) + _model(rows, machine_gb=machine_gb)
    if skipped:
        lines += ["", "Skipped: " + "; ".join(skipped)]
    return "\n".join(lines)


def _size_table(rows):
    lines = ["", "## Unknowns, memory per rank, seconds per Newton iteration", "",
             "| unknowns | ranks | factor | MUMPS MB/rank | peak RSS MB/rank | s/it | load |",
             "|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["ranks"], r["unknowns"], r["mode"])):
        lines.append(f"| {r['unknowns']:,} | {r['ranks']} | {r['mode']} | "
                     f"{r['mem_mb_max_rank']} | {r['peak_rss_mb_max_rank']:.0f} | "
                     f"{r['per_it_s']:.2f} | {r['load_start']} |")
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


def _model(rows, target=1e7, node_gb=(24, 192), machine_gb=20.0):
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
        fits = (machine_gb * 1024 / a_m) ** (1 / p_m)
        lines.append(f"  - largest N whose MUMPS memory fits {machine_gb:g} GB here (1 rank): "
                     f"{fits:.2g}")
        for gb in node_gb:
            usable = 0.75 * gb  # the rest: mesh, forms, vectors, MPI buffers, the OS
            nodes = math.ceil(mem_gb * overhead / usable)
            lines.append(f"  - nodes of {gb} GB ({usable:.0f} GB for MUMPS): >= {nodes} "
                         f"node(s), {mem_gb * overhead / nodes:.1f} GB per node")
    return lines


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
        print(tables(rows, skipped, args.machine_gb))
        return
    load0 = _load()
    t0 = time.perf_counter()
    rows, skipped = run_all(args)
    text = tables(rows, skipped, args.machine_gb)
    text += (f"\n\nLoad (1 min) at the start {load0}, at the end {_load()}; "
             f"{time.perf_counter() - t0:.0f} s in all; nproc {os.cpu_count()}.")
    print(text)
    pathlib.Path(args.out, "scaling.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
