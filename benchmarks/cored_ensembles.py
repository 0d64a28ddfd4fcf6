"""Cored vs Dirac edge dislocations on the same mesh and sites (issue 21, item 1).

N random edge dislocations (Burgers vectors ``b`` along random hexagonal directions, neutral)
in the unit disc (w clamped, Phi free: the flat state), P2, h = 0.08 away from the sites and
``r_c / 4`` within ``2.5 r_c`` of each site (defects.core_refinement). On that one mesh, for
the same sites: the plate with Dirac dislocations and the plate with cored ones (radius r_c):

* set-up: ``FvKPlate(...)`` (forms, their compilation, the core field's fill, the checks),
* solve: ``plate.solve()`` (Newton to the flat equilibrium),
* forces: ``defect_forces(state, radii=(4 r_c, 0.45 d))`` on all N (d the smallest distance
  between sites, or twice the margin to the edge),
* move: assigning every site once more (the core field refilled; cored only),

and the verdicts against the targets "cored set-up + solve <= 2 x Dirac" and "forces on all N
<= one (cored) solve". The form cache is warmed first on a small mesh with the same N-free
forms, so that set-up times are those of a cached compilation (the cold compilation is the
same for Dirac and cored, and for every N). ``uptime`` is printed with the table: the machine's
load inflates every time, the ratios are what the targets ask for.

Run: ``./fvk-env python3 benchmarks/cored_ensembles.py`` (``--counts 10 50 100``,
``--core-radius``, ``--h``, ``--seed``).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import time
import warnings

from mpi4py import MPI

import numpy as np

from fvk_dolfinx.analysis.forces import defect_forces
from fvk_dolfinx.defects import EdgeDislocation, core_refinement
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

MATERIAL = Material(40.0, 0.01, 0.3)
B = 1e-4


def sites(n: int, seed: int, min_distance: float, margin: float) -> np.ndarray:
    """n points of the unit disc, ``margin`` inside and ``min_distance`` apart (reproducible)."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    for _ in range(200000):
        if len(out) == n:
            break
        p = 2.0 * rng.random(2) - 1.0
        if np.hypot(*p) < 1.0 - margin and all(np.hypot(*(p - q)) >= min_distance for q in out):
            out.append(p)
    if len(out) < n:
        raise SystemExit(f"only {len(out)} of {n} sites fit {min_distance} apart")
    return np.array(out)


def ensemble(xy, rc, seed):
    rng = np.random.default_rng(seed + 1)
    half = len(xy) // 2
    angles = rng.integers(6, size=half) * math.pi / 3
    b = B * np.column_stack([np.cos(angles), np.sin(angles)])
    b = np.concatenate([b, -b, b[:len(xy) - 2 * half]])
    return [EdgeDislocation(f"s{k}", burgers=tuple(b[k]), core_radius=rc)
            for k in range(len(xy))]


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_pair(comm, xy, rc, h, seed, radii) -> dict:
    cored = ensemble(xy, rc, seed)
    dirac = [EdgeDislocation(d.site, burgers=d.burgers) for d in cored]
    points = {f"s{k}": tuple(p) for k, p in enumerate(xy)}
    geo = disc(comm, radius=1.0, h=h, points=points, refine=core_refinement(cored))
    row = {"N": len(xy), "cells": geo.mesh.topology.index_map(2).size_global}
    for kind, defects in (("dirac", dirac), ("cored", cored)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plate, row[f"{kind}_setup"] = timed(lambda d=defects: FvKPlate(
                geo, MATERIAL, d, edges={"boundary": "clamped"}))
            state, row[f"{kind}_solve"] = timed(lambda p=plate: p.solve(
                snes_options={"snes_rtol": 1e-8}))
            forces, row[f"{kind}_forces"] = timed(lambda s=state: defect_forces(s, radii=radii))
        row[f"{kind}_stretching"] = state.energies()["stretching"]
        row[f"{kind}_max_force"] = max(float(np.hypot(*f["force"])) for f in forces)
        if kind == "cored":
            shift = np.array([1e-3, 0.0])

            def move(ds=defects, shift=shift):
                for d, p in zip(ds, xy, strict=True):
                    d.site = tuple(p + shift)
            _, row["move"] = timed(move)
    return row


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--counts", type=int, nargs="+", default=[10, 50, 100])
    p.add_argument("--core-radius", type=float, default=0.01)
    p.add_argument("--h", type=float, default=0.08)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--min-distance", type=float, default=0.12)
    args = p.parse_args(argv)
    comm = MPI.COMM_WORLD
    say = rank0_print(comm)
    rc = args.core_radius
    margin = 6 * rc
    # warm the form cache (the forms do not depend on N, nor on the mesh)
    # one annulus for all (4 r_c, 0.45 of the closest distance): a choice per defect
    # (annulus.choose_annulus) may find none between close cores on the graded mesh
    radii = (4 * rc, 0.45 * min(args.min_distance, 2 * margin))
    run_pair(comm, sites(2, 0, 0.5, 0.3), rc, args.h, 0, radii)
    say("warm-up done")
    rows = []
    say(f"r_c = {rc}, h = {args.h}, P2, {comm.size} rank(s)\n")
    say("| N | cells | Dirac set-up s | Dirac solve s | Dirac forces s | cored set-up s "
                "| cored solve s | cored forces s | move all s | cored/Dirac (set-up+solve) "
                "| forces/solve | verdict | uptime |")
    say("|---" * 13 + "|")
    for n in args.counts:
        r = run_pair(comm, sites(n, args.seed, args.min_distance, margin), rc, args.h, args.seed,
                     radii)
        rows.append(r)
        load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
        ratio = (r["cored_setup"] + r["cored_solve"]) / (r["dirac_setup"] + r["dirac_solve"])
        fr = r["cored_forces"] / r["cored_solve"]
        verdict = ("pass" if ratio <= 2.0 else "FAIL 2x") + (", pass" if fr <= 1.0
                                                              else ", FAIL forces")
        say(f"| {r['N']} | {r['cells']} | {r['dirac_setup']:.2f} | "
                    f"{r['dirac_solve']:.2f} | {r['dirac_forces']:.2f} | "
                    f"{r['cored_setup']:.2f} | {r['cored_solve']:.2f} | "
                    f"{r['cored_forces']:.2f} | {r['move']:.2f} | {ratio:.2f} | {fr:.2f} | "
                    f"{verdict} | {load.split('load average:')[-1].strip()} |")
    say("\nstretching energies (Dirac, cored) and the largest force: " + "; ".join(
        f"N={r['N']}: {r['dirac_stretching']:.4e}, {r['cored_stretching']:.4e}, "
        f"{r['cored_max_force']:.3e}" for r in rows))


if __name__ == "__main__":
    main()
