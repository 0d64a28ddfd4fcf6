"""Energetics of cored defects against the sheet size: flat vs buckled (issue 16).

A square sheet of side L (the paper's plate for L = 2: E = 40, D = 0.01, nu = 0.3, free edges,
the defect at the centre with a Gaussian core r_c), for several L:

* an edge dislocation (b = 0.025, three corners pinned): the flat state's stretching energy,
  the buckled state's bending, stretching and total elastic energy, the critical b;
* a wedge disclination s = +1 (saddle) and s = -1 (cone) (four corners pinned): the same, and
  the buckling threshold as a sheet size, ``(E L^2 / D)_c`` (the flat state of a unit-angle
  source buckles at a strength lam_c(L) with lam_c E L^2 / D independent of L; the angle
  pi/3 buckles when E L^2 / D exceeds it).

The slopes ``dU / d ln L`` between successive sizes are printed against the flat
dislocation's ``E c^2 / 8 pi`` (c = 2b). Run: ``./fvk-env python3 benchmarks/defect_energy.py``
(``--sizes 1 2 4``, ``--degree``, ``--h-over-L``, ``--core-radius``); a markdown table on
stdout and ``benchmarks/output/defect_energy.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time
import warnings

from mpi4py import MPI

from fvk_dolfinx.analysis.buckling import buckled_state, critical_strength
from fvk_dolfinx.analysis.equilibria import buckling_mode
from fvk_dolfinx.analysis.search import find_stable_state
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination, core_refinement
from fvk_dolfinx.geometry import rectangle
from fvk_dolfinx.material import Material
from fvk_dolfinx.solvers.newton import NewtonError

E, D, NU = 40.0, 0.01, 0.3
B = 0.025
CORNERS = {"bottom_left": (0, 0), "bottom_right": (1, 0), "top_right": (1, 1), "top_left": (0, 1)}


def sheet(comm, L, h, defect):
    points = {"centre": (0.5 * L, 0.5 * L)}
    points.update({k: (L * x, L * y) for k, (x, y) in CORNERS.items()})
    return rectangle(comm, size=(L, L), h=h, points=points, refine=core_refinement([defect]))


def plate_for(comm, L, h, defect, pins, degree, strength):
    from fvk_dolfinx.plate import FvKPlate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return FvKPlate(sheet(comm, L, h, defect), Material(E, D, NU), [defect], pins=pins,
                        degree=degree, strength=strength)


def elastic(state) -> dict:
    e = state.energies()
    return {"bending": e["bending"], "stretching": e["stretching"],
            "total": e["bending"] + e["stretching"], "max_abs_w": state.max_abs_deflection(),
            "stability": state.stability}


def dislocation(comm, L, h, rc, degree) -> dict:
    """Flat and buckled edge dislocation b = 0.025 (unit Burgers vector, strength b)."""
    d = EdgeDislocation("centre", (1.0, 0.0), core_radius=rc)
    plate = plate_for(comm, L, h, d, ["bottom_left", "bottom_right", "top_left"], degree, B)
    flat = elastic(plate.solve())
    buck = critical_strength(plate, nev=1)
    out = {"flat": flat, "b_c": buck.lam}
    if buck.lam < B:
        state = buckled_state(plate, B, buck, signs=(1,), log=lambda m: None)[0]
        out["buckled"] = elastic(descend(plate, state, 0.05 * L))
    return out


def descend(plate, state, amplitude, rounds=4):
    """From an unstable state, Newton from it plus (both signs of) its softest unstable mode,
    keeping the stable result or the least unstable one of lowest energy."""
    for _ in range(rounds):
        if state.stability == 0:
            return state
        _, mode = buckling_mode(plate, state)
        V, dofs = plate.V[0]
        peak = plate.comm.allreduce(float(abs(mode.x.array).max(initial=0.0)), op=MPI.MAX)
        tries = []
        for sign in (1, -1):
            u0 = state.u.copy()
            u0.x.array[dofs] += sign * amplitude / peak * mode.x.array
            try:
                tries.append(plate.solve(u0))
            except NewtonError:  # a failed try
                continue
        if not tries:
            break
        state = min(tries, key=lambda t: (t.stability, t.energies()["pi"]))
    return state


def disclination(comm, L, h, rc, degree, s) -> dict:
    """Flat and buckled wedge disclination of angle s pi/3 (unit angle pi/3, strength s)."""
    d = WedgeDisclination("centre", math.pi / 3, core_radius=rc)
    plate = plate_for(comm, L, h, d, list(CORNERS), degree, float(s))
    plate.lam = float(s)
    flat = elastic(plate.solve())
    buck = critical_strength(plate, nev=1, sign=s)
    out = {"flat": flat, "lam_c": buck.lam, "threshold_EL2_D": abs(buck.lam) * E * L**2 / D}
    if abs(buck.lam) < 1.0:
        state, _ = find_stable_state(plate, initial="shapes", amplitude=0.25 * L, rounds=1)
        out["buckled"] = elastic(state)
    return out


def slopes(sizes, values):
    return [(values[i + 1] - values[i]) / math.log(sizes[i + 1] / sizes[i])
            for i in range(len(sizes) - 1)]


def table(sizes, results, rc) -> str:
    ref = E * (2 * B) ** 2 / (8 * math.pi)
    lines = [f"Edge dislocation b = {B}, r_c = {rc}; E c^2/8pi = {ref:.4g}", "",
             "| L | E L^2/D | b_c | U flat | U buckled (bend + stretch) | max abs w | "
             "slope flat / (E c^2/8pi) | slope buckled / (E c^2/8pi) |",
             "|---|---|---|---|---|---|---|---|"]
    dis = results["dislocation"]
    fl = [r["flat"]["stretching"] for r in dis]
    bu = [r["buckled"]["total"] if "buckled" in r else r["flat"]["total"] for r in dis]
    sf, sb = [float("nan")] + slopes(sizes, fl), [float("nan")] + slopes(sizes, bu)
    for i, (L, r) in enumerate(zip(sizes, dis)):
        b_ = r.get("buckled", r["flat"])
        lines.append(f"| {L:g} | {E * L**2 / D:.3g} | {r['b_c']:.4g} | {fl[i]:.5g} | "
                     f"{bu[i]:.5g} ({b_['bending']:.4g} + {b_['stretching']:.4g}) | "
                     f"{b_['max_abs_w']:.3g} | {sf[i] / ref:.3f} | {sb[i] / ref:.3f} |")
    for s in (1, -1):
        res = results[f"disclination_{s:+d}"]
        if not res:
            continue
        shape = "saddle" if s > 0 else "cone"
        lines += ["", f"Wedge disclination s = {s:+d} ({shape}), r_c = {rc}; threshold "
                  "(E L^2/D)_c from the unit-angle lam_c", "",
                  "| L | E L^2/D | (E L^2/D)_c | U flat | U buckled (bend + stretch) | "
                  "max abs w | slope flat | slope buckled |", "|---|---|---|---|---|---|---|---|"]
        fl = [r["flat"]["stretching"] for r in res]
        bu = [r["buckled"]["total"] if "buckled" in r else r["flat"]["total"] for r in res]
        sf, sb = [float("nan")] + slopes(sizes, fl), [float("nan")] + slopes(sizes, bu)
        for i, (L, r) in enumerate(zip(sizes, res)):
            b_ = r.get("buckled", r["flat"])
            lines.append(f"| {L:g} | {E * L**2 / D:.3g} | {r['threshold_EL2_D']:.4g} | "
                         f"{fl[i]:.5g} | {bu[i]:.5g} ({b_['bending']:.4g} + "
                         f"{b_['stretching']:.4g}) | {b_['max_abs_w']:.3g} | {sf[i]:.4g} | "
                         f"{sb[i]:.4g} |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0])
    parser.add_argument("--degree", type=int, default=2)
    parser.add_argument("--h-over-L", type=float, default=1 / 16)
    parser.add_argument("--h-max", type=float, default=0.25)
    parser.add_argument("--core-radius", type=float, default=0.05)
    parser.add_argument("--no-disclinations", action="store_true", help="the dislocation only")
    parser.add_argument("--output", type=pathlib.Path,
                        default=pathlib.Path(__file__).parent / "output" / "defect_energy.json")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    rc, sizes = args.core_radius, args.sizes
    results = {"dislocation": [], "disclination_+1": [], "disclination_-1": []}
    t0 = time.perf_counter()
    for L in sizes:
        h = min(args.h_over_L * L, args.h_max)
        results["dislocation"].append(dislocation(comm, L, h, rc, args.degree))
        for s in () if args.no_disclinations else (1, -1):
            results[f"disclination_{s:+d}"].append(disclination(comm, L, h, rc, args.degree, s))
        if comm.rank == 0:
            print(f"L = {L:g} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    text = table(sizes, results, rc)
    if comm.rank == 0:
        print(text)
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps({"sizes": sizes, "core_radius": rc,
                                           "degree": args.degree, "h_over_L": args.h_over_L,
                                           "h_max": args.h_max, "ranks": comm.size,
                                           "wall_time": time.perf_counter() - t0,
                                           "results": results}, indent=1))


if __name__ == "__main__":
    main()
