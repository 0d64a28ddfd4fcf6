"""The tables and target verdicts of docs/PERFORMANCE.md from newton_scaling.py's CSV files.

    python3 benchmarks/performance_tables.py scratch/final [scratch/final_1e6 ...]

Reads every ``newton_scaling_np*.csv`` and ``continuation_np*.csv`` in the given folders and
prints markdown (no MPI, no dolfinx needed).
"""

from __future__ import annotations

import csv
import math
import pathlib
import sys


def _rows(folders, stem):
    rows = []
    for folder in folders:
        for path in sorted(pathlib.Path(folder).glob(f"{stem}_np*.csv")):
            with open(path) as f:
                rows += list(csv.DictReader(f))
    return rows


def _f(r, k):
    return float(r[k])


def newton_table(rows):
    out = ["| case | ranks | unknowns | its | s/it | residual | points | Jacobian | factor "
           "| solve | other | ref analysis+factor | ref numeric | ref solve | it / ref(full) "
           "| it / ref(numeric) | MUMPS GFlop | peak MB/rank | load |",
           "|" + "---|" * 19]
    for r in sorted(rows, key=lambda r: (r["case"], int(r["ranks"]), int(r["unknowns"]))):
        ref_full = _f(r, "ref_factor_full_s") + _f(r, "ref_solve_s")
        ref_num = _f(r, "ref_factor_numeric_s") + _f(r, "ref_solve_s")
        out.append(
            f"| {r['case']} | {r['ranks']} | {int(r['unknowns']):,} | {r['newton_its']} "
            f"| {_f(r, 'per_it_s'):.3f} | {_f(r, 'residual_per_it_s'):.3f} "
            f"| {_f(r, 'points_per_it_s'):.1e} | {_f(r, 'jacobian_per_it_s'):.3f} "
            f"| {_f(r, 'factor_per_it_s'):.3f} | {_f(r, 'solve_per_it_s'):.3f} "
            f"| {_f(r, 'other_per_it_s'):.3f} | {_f(r, 'ref_factor_full_s'):.3f} "
            f"| {_f(r, 'ref_factor_numeric_s'):.3f} | {_f(r, 'ref_solve_s'):.3f} "
            f"| {_f(r, 'per_it_s') / ref_full:.2f} | {_f(r, 'per_it_s') / ref_num:.2f} "
            f"| {_f(r, 'factor_gflop'):.1f} | {_f(r, 'peak_rss_mb_max_rank'):.0f} "
            f"| {_f(r, 'load'):.1f} |")
    return "\n".join(out)


def continuation_table(rows, newton):
    per_it = {(r["case"], r["ranks"], r["unknowns"]): _f(r, "per_it_s") for r in newton}
    out = ["| case | ranks | unknowns | step | corrector its | step s | corrector s/it "
           "| Newton s/it | corrector / Newton | tangent s | LDL^T factorisations "
           "| analyses | solves |", "|" + "---|" * 13]
    for r in rows:
        ref = per_it.get((r["case"], r["ranks"], r["unknowns"]), math.nan)
        out.append(
            f"| {r['case']} | {r['ranks']} | {int(r['unknowns']):,} | {r['step']} "
            f"| {r['newton_its']} | {_f(r, 'step_s'):.2f} | {_f(r, 'corrector_per_it_s'):.3f} "
            f"| {ref:.3f} | {_f(r, 'corrector_per_it_s') / ref:.2f} | {_f(r, 'tangent_s'):.2f} "
            f"| {int(r['cholesky_factorisations']) + int(r['lu_factorisations'])} "
            f"| {r['analyses']} | {r['solves']} |")
    return "\n".join(out)


def growth(rows):
    out = []
    for case in sorted({r["case"] for r in rows}):
        for ranks in sorted({r["ranks"] for r in rows}):
            sel = sorted((r for r in rows if r["case"] == case and r["ranks"] == ranks),
                         key=lambda r: int(r["unknowns"]))
            if len(sel) < 2:
                continue
            a, b = sel[0], sel[-1]
            p = (math.log(_f(b, "per_it_s") / _f(a, "per_it_s"))
                 / math.log(int(b["unknowns"]) / int(a["unknowns"])))
            out.append(f"- {case}, {ranks} rank(s): {int(a['unknowns']):,} -> "
                       f"{int(b['unknowns']):,} unknowns, s/it {_f(a, 'per_it_s'):.3f} -> "
                       f"{_f(b, 'per_it_s'):.3f}: exponent {p:.2f}")
    return "\n".join(out)


def speedup(rows):
    out = []
    key = {(r["case"], r["ranks"], r["unknowns"]): r for r in rows}
    for (case, ranks, n), r in sorted(key.items(), key=lambda kv: (kv[0][0], int(kv[0][2]))):
        if ranks != "1" or (case, "2", n) not in key:
            continue
        r2 = key[(case, "2", n)]

        def ratio(k, r=r, r2=r2):
            return f"{_f(r, k):.3f} / {_f(r2, k):.3f} = {_f(r, k) / _f(r2, k):.2f}"

        out.append(f"- {case}, {int(n):,} unknowns, 1 rank / 2 ranks: s/it "
                   f"{ratio('per_it_s')}; factor/it {ratio('factor_per_it_s')}; ref numeric "
                   f"{ratio('ref_factor_numeric_s')}; Jacobian/it {ratio('jacobian_per_it_s')}")
    return "\n".join(out)


def main(folders):
    newton = _rows(folders, "newton_scaling")
    cont = _rows(folders, "continuation")
    print(newton_table(newton))
    print()
    if cont:
        print(continuation_table(cont, newton))
        print()
    print(growth(newton))
    print()
    print(speedup(newton))


if __name__ == "__main__":
    main(sys.argv[1:] or ["scratch/final"])
