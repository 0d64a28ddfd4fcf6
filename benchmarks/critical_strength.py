"""Critical strengths of the paper's flat plates under mesh refinement (a benchmark, not a test).

edge1 (the paper's case, cases/edge1.toml): the 2 x 2 plate, E = 40, D = 0.01, nu = 0.3, an
edge dislocation at the centre with Burgers vector (b, 0), three corners pinned. The flat state
loses stability at a critical b (the paper: "around 0.02"). Computed by the linear buckling
eigenproblem (:func:`fvk_dolfinx.analysis.buckling.critical_strength`) for uniform meshes
h = 0.1, 0.05, ... with P2 and P3, with a locally refined centre (size h/4 within 0.2 of the
defect), and at some resolutions also by the continuation engine's bifurcation event on the
flat branch. Then the same for a wedge disclination at the centre (four corners pinned): its
critical angle for both signs (s = +1: Theta > 0, saddle; s = -1: cone).

Run (serial or with mpirun; prints on rank 0):

    ./fvk-env python3 benchmarks/critical_strength.py
    ./fvk-env python3 benchmarks/critical_strength.py --h 0.1 0.05 0.025 0.0125 --degrees 2 3

Outputs of the continuation runs go to ``--output`` (default scratch/critical_strength).
"""

from __future__ import annotations

import argparse
import math
import time

from mpi4py import MPI

from fvk_dolfinx.analysis.buckling import critical_strength
from fvk_dolfinx.continuation import Continuation, Settings
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

# --- parameters (the paper's) -------------------------------------------------------------------
MATERIAL = Material(E=40.0, D=0.01, nu=0.3)  # 2D Young's modulus, bending modulus, Poisson ratio
EDGE1_PINS = ("bottom_left", "bottom_right", "top_left")
CORNERS = ("bottom_left", "bottom_right", "top_right", "top_left")
PAPER_B = 0.02  # "a critical magnitude of b, calculated around 0.02"
REFINE_FACTOR, REFINE_RADIUS = 4.0, 0.2  # local refinement: size h/4 within 0.2 of the centre

comm = MPI.COMM_WORLD


def say(*args):
    if comm.rank == 0:
        print(*args, flush=True)


def geometry(h: float, local: bool):
    refine = {"centre": (h / REFINE_FACTOR, REFINE_RADIUS)} if local else None
    return paper_plate(comm, "centre_point", h, refine=refine)


def edge1(geo, degree: int) -> FvKPlate:
    # Unit Burgers vector: the strength lam is b.
    return FvKPlate(geo, MATERIAL, [EdgeDislocation("centre", (1.0, 0.0))], pins=EDGE1_PINS,
                    degree=degree, strength=0.0)


def disclination(geo, degree: int) -> FvKPlate:
    # Unit angle: the strength lam is the disclination's angle Theta (s = sign of lam).
    return FvKPlate(geo, MATERIAL, [WedgeDisclination("centre", 1.0)], pins=CORNERS,
                    degree=degree, strength=0.0)


def by_continuation(plate: FvKPlate, lam_c: float, output: str, name: str) -> float:
    """The first bifurcation on the flat branch from lam = 0, located by the engine."""
    u0 = plate.create_state()
    u0.set(0.0)
    ds = lam_c / 3.3  # steps that do not land on the critical value
    cont = Continuation(plate, output, name, Settings(ds=ds, ds_max=ds), verbosity=0)
    result = cont.run(u0, 0.0, lam_target=1.5 * lam_c, max_special=1)
    found = result.bifurcations[0].lam if result.bifurcations else math.nan
    result.destroy()
    cont.destroy()
    u0.destroy()
    return found


def dofs(plate: FvKPlate) -> int:
    return plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs


def rate(values: list[float], hs: list[float]) -> list[str]:
    """Observed order from successive differences (needs three levels)."""
    out = ["", ""]
    for i in range(2, len(values)):
        d1, d2 = values[i - 1] - values[i - 2], values[i] - values[i - 1]
        out.append(f"{math.log(abs(d1 / d2)) / math.log(hs[i - 1] / hs[i]):.2f}"
                   if d2 != 0 and d1 / d2 > 0 else "-")
    return out


def table(title, rows, header):
    say(f"\n{title}")
    say("| " + " | ".join(header) + " |")
    say("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        say("| " + " | ".join(str(c) for c in r) + " |")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--h", type=float, nargs="+", default=[0.1, 0.05, 0.025, 0.0125])
    parser.add_argument("--degrees", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--continuation-h", type=float, nargs="*", default=[0.1, 0.05],
                        help="resolutions (P2, uniform) also done by continuation")
    parser.add_argument("--max-dofs", type=int, default=300_000,
                        help="skip meshes/degrees above this many unknowns")
    parser.add_argument("--cases", nargs="+", default=["edge1", "disclination"],
                        choices=["edge1", "disclination"])
    parser.add_argument("--output", default="scratch/critical_strength")
    args = parser.parse_args()
    hs = sorted(args.h, reverse=True)
    say(f"fvk_dolfinx critical strengths, {comm.size} rank(s); E = {MATERIAL.E}, "
        f"D = {MATERIAL.D}, nu = {MATERIAL.nu}")

    for case, make, signs in (("edge1 (critical b)", edge1, (1,)),
                              ("wedge disclination (critical angle, rad)", disclination, (1, -1))):
        if make.__name__ not in args.cases:
            continue
        rows = []
        series: dict[tuple, list] = {}
        for local in (False, True):
            for degree in args.degrees:
                for h in hs:
                    geo = geometry(h, local)
                    plate = edge1(geo, degree) if make is edge1 else disclination(geo, degree)
                    n = dofs(plate)
                    if n > args.max_dofs:
                        say(f"  skip h = {h}, P{degree}, local = {local}: {n} dofs")
                        continue
                    t0 = time.perf_counter()
                    values = [critical_strength(plate, nev=2, sign=s) for s in signs]
                    t_eig = time.perf_counter() - t0
                    row = [f"{h:g}", "h/4 within 0.2" if local else "uniform", f"P{degree}", n]
                    for s, v in zip(signs, values):
                        row += [f"{abs(v.strengths[0]):.6f}", f"{abs(v.strengths[1]):.6f}"]
                        series.setdefault((local, degree, s), []).append((h, abs(v.lam)))
                    row.append(f"{t_eig:.1f}")
                    if make is edge1 and degree == 2 and not local and h in args.continuation_h:
                        t0 = time.perf_counter()
                        lam_cont = by_continuation(plate, values[0].lam, args.output,
                                                   f"edge1_h{h:g}")
                        row.append(f"{lam_cont:.6f} ({time.perf_counter() - t0:.0f} s)")
                    elif make is edge1:
                        row.append("")
                    rows.append(row)
                    say("  " + "  ".join(str(c) for c in row))
                    del plate, geo
        if make is edge1:
            header = ["h", "mesh", "degree", "dofs", "b_c (eig)", "2nd", "eig s",
                      "b_c (continuation)"]
        else:
            header = ["h", "mesh", "degree", "dofs", "angle_c s=+1", "2nd s=+1", "angle_c s=-1",
                      "2nd s=-1", "eig s"]
        table(case, rows, header)
        say("\nobserved orders of the first critical value (successive differences):")
        for (local, degree, s), pts in series.items():
            h_list, v_list = [p[0] for p in pts], [p[1] for p in pts]
            orders = rate(v_list, h_list)
            extrap = ""
            if len(v_list) >= 3 and orders[-1] not in ("", "-"):
                p = float(orders[-1])
                limit = v_list[-1] + (v_list[-1] - v_list[-2]) / (
                    (h_list[-2] / h_list[-1]) ** p - 1)
                extrap = f", Richardson limit {limit:.6f}"
            say(f"  {'local' if local else 'uniform'} P{degree} s={s:+d}: "
                + ", ".join(f"{v:.6f}" + (f" (p={o})" if o else "")
                            for v, o in zip(v_list, orders)) + extrap)
        if make is edge1:
            say(f"  the paper: b_c around {PAPER_B}")
    say("")


if __name__ == "__main__":
    main()
