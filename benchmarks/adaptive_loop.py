"""The adaptive loop's cost against one solve on its final mesh (issue 23 item 3), in one run.

Dipole (benchmarks/time_to_accuracy.py: P3 on the curved unit disc, `residual_h1`, Dörfler
0.8, from h 0.2) until the relative H1 error of Phi is below 6e-5: the loop's cumulative time
(every plate, solve, indicator, marking and refinement) over the time of one solve on its final
mesh (a new plate on that mesh and its solve, as a user who had the mesh would pay), against
the target 1.7. Variants: Dörfler's set alone (the loop of docs/PERFORMANCE.md, about 2x
unknowns per step), Dörfler 0.95, with at least a fraction `least` of the cells marked
(fewer, larger steps), and with the cells of the Dörfler set of 0.5 bisected twice
(`deep`), and the predicted meshes of ``strategy="remesh"``: the disc meshed anew by gmsh
to the sizes that equidistribute the estimate to its target (6e-5, the H1 target itself;
at most `growth` times the cells per step). The dipole's flat state is linear: its Newton from
the transferred state (warm) is measured beside the one from zero.

edge1 (the buckled, nonlinear state; P2 from h 0.2): Newton iterations on each refined mesh
from the transferred state (warm) against a cold start (buckled_state: the buckling mode and
Newton from it, as on the first mesh); and the goal-oriented loop, Plaza (least 0.3) against
remeshing, until the goal estimate (the sum of the cells' |eta_K|) is below EDGE1_TOL: its
cost over one cold solve on the final mesh and the error of max|w| against the reference of
docs/PERFORMANCE.md (goal-adaptive P3 at 164318 unknowns).

Usage: ``./fvk-env python3 benchmarks/adaptive_loop.py [--quick] [--all]`` (also under
mpirun; ``--all``: also the Plaza variants least and deep, measured in the session before).
"""

from __future__ import annotations

import argparse
import os
import time

from mpi4py import MPI

from benchmarks.time_to_accuracy import (
    DIPOLE_S,
    DIPOLE_SITES,
    dipole_errors,
    dipole_geometry,
    dipole_plate,
    dipole_solve,
    edge1_geometry,
    edge1_plate,
    edge1_solve,
)
from fvk_dolfinx.analysis.adaptivity import adapt
from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.geometry import circle_projection, disc, rectangle

TARGET_H1, TARGET_RATIO = 6e-5, 1.7
EDGE1_TOL, EDGE1_MAX_W = 5e-4, 0.133358867  # goal estimate; reference max|w| (P3, 164318)
EDGE1_POINTS = {"centre": (1.0, 1.0), "bottom_left": (0.0, 0.0), "bottom_right": (2.0, 0.0),
                "top_left": (0.0, 2.0)}
DIPOLE_OPTIONS = {"snes_rtol": 1e-8, "snes_lag_jacobian": 1000}


def warm_dipole_solve(plate, start=None):
    """The dipole's flat state by Newton from the transferred state (from zero on mesh 0)."""
    return plate.solve(initial=start, snes_options=DIPOLE_OPTIONS)


def dipole_loop(comm, fraction, least, warm, steps, target=TARGET_H1, deep=0.0, growth=None):
    """The loop's rows (one per mesh, stopping at the first below the H1 target) and the
    seconds of one solve on its final mesh; ``growth``: remeshing (the estimate's target the
    H1 target) instead of Plaza refinement."""
    errors = {}

    def reached(step):  # outside the step's seconds
        errors[step.dofs] = dipole_errors(step.plate)["h1"]
        return errors[step.dofs] <= target

    remesh = {} if growth is None else {
        "strategy": "remesh", "tol": target, "growth": growth,
        "mesher": lambda m: disc(comm, h=0.2, points=DIPOLE_SITES, order=2, mesh_size=m)}
    out = adapt(dipole_geometry(comm, 0.2, 2), lambda g: dipole_plate(g, 3), steps=steps,
                solve=warm_dipole_solve if warm else dipole_solve, kind="residual_h1",
                fraction=fraction, boundary=circle_projection(), transfer=warm, least=least,
                deep=deep, until=reached, **remesh)
    rows = [{"dofs": s.dofs, "its": s.state.iterations, "seconds": s.seconds,
             "h1": errors[s.dofs], "eta": s.eta, **s.extra} for s in out]
    t0 = time.perf_counter()
    plate = dipole_plate(out[-1].geometry, 3)
    dipole_solve(plate)
    final = time.perf_counter() - t0
    for s in out:
        s.plate.destroy()
    plate.destroy()
    return rows, final


def edge1_loop(comm, steps, least):
    """edge1's loop from the transferred state, and a cold Newton (buckled_state) on each of its
    refined meshes: (dofs, warm iterations, warm seconds, cold iterations, cold seconds)."""
    out = adapt(edge1_geometry(comm, 0.2), edge1_plate, steps=steps, solve=edge1_solve,
                kind="max_deflection", least=least)
    rows = []
    for s in out[1:]:
        t0 = time.perf_counter()
        cold = buckled_state(s.plate, 1.0, signs=(1,), log=lambda m: None)[0]
        seconds = time.perf_counter() - t0
        rows.append((s.dofs, s.state.iterations, s.extra["solve"], cold.iterations, seconds,
                     abs(cold.max_abs_deflection() - s.state.max_abs_deflection())))
    for s in out:
        s.plate.destroy()
    return rows


def edge1_strategies(comm, tol, degree=2):
    """edge1's goal-oriented loop until its estimate is below tol, Plaza (least 0.3) and
    remeshing (growth 8): per strategy (name, unknowns per mesh, loop s, one cold solve on the
    final mesh s, relative error of max|w| per mesh)."""
    out = []
    for name, options in (("Plaza, least 0.3", {"least": 0.3, "until": lambda s: s.eta <= tol}),
                          ("remesh, growth 8", {"strategy": "remesh", "tol": tol, "growth": 8.0,
                                                "mesher": lambda m: rectangle(
                                                    comm, h=0.2, points=EDGE1_POINTS,
                                                    mesh_size=m)})):
        steps = adapt(edge1_geometry(comm, 0.2), lambda g: edge1_plate(g, degree), steps=12,
                      solve=edge1_solve, kind="max_deflection", **options)
        errors = [abs(s.state.peak_deflection()[0] - EDGE1_MAX_W) / EDGE1_MAX_W for s in steps]
        t0 = time.perf_counter()
        plate = edge1_plate(steps[-1].geometry, degree)
        buckled_state(plate, 1.0, signs=(1,), log=lambda m: None)
        final = time.perf_counter() - t0
        out.append((name, [s.dofs for s in steps], [s.eta for s in steps],
                    sum(s.seconds for s in steps), final, errors))
        for s in steps:
            s.plate.destroy()
        plate.destroy()
    return out


def _print_dipole(say, name, rows, final, target):
    total = sum(r["seconds"] for r in rows)
    say(f"\ndipole, {name}:")
    say("| step | unknowns | Newton its | plate + transfer + solve / indicator / refine or "
        "remesh (s) | s this step | cumulative (s) | estimate | H1 error |")
    say("|---|---|---|---|---|---|---|---|")
    cumulative = 0.0
    for k, r in enumerate(rows):
        cumulative += r["seconds"]
        say(f"| {k} | {r['dofs']} | {r['its']} | {r['plate'] + r['transfer'] + r['solve']:.2f} "
            f"/ {r['indicator']:.2f} / {r.get('refine', 0.0):.2f} | {r['seconds']:.2f} | "
            f"{cumulative:.2f} | {r['eta']:.2e} | {r['h1']:.2e} |")
    ratio = total / final
    verdict = "met" if ratio <= TARGET_RATIO and rows[-1]["h1"] <= target else "not met"
    say(f"one solve on the final mesh ({rows[-1]['dofs']} unknowns): {final:.2f} s; loop "
        f"{total:.2f} s in {len(rows)} solves; ratio {ratio:.2f} (target <= {TARGET_RATIO}): "
        f"{verdict}")
    return name, rows, total, final, ratio, verdict


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a coarse target (a smoke run)")
    parser.add_argument("--all", action="store_true",
                        help="also the Plaza variants least 0.3 / 0.5, warm and deep 0.5")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD

    def say(*a):
        if comm.rank == 0:
            print(*a, flush=True)

    load = os.getloadavg()
    say(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        f"({os.cpu_count()} cores), {comm.size} rank(s); dipole strength {DIPOLE_S}")
    target = 1e-3 if args.quick else TARGET_H1
    dipole_loop(comm, 0.8, 0.0, False, 2, 1.0)  # warm-up: the forms' JIT compilation
    summary = []
    variants = [(0.8, 0.0, False, 0.0, None), (0.95, 0.0, False, 0.0, None),
                (0.8, 0.0, False, 0.0, 8.0), (0.8, 0.0, False, 0.0, 16.0)]
    if args.all:
        variants[2:2] = [(0.8, 0.3, False, 0.0, None), (0.8, 0.5, False, 0.0, None),
                         (0.8, 0.5, True, 0.0, None), (0.8, 0.0, False, 0.5, None)]
    for fraction, least, warm, deep, growth in variants:
        name = (f"Dörfler {fraction}" + (f", least {least} of the cells" if least else "")
                + (f", deep {deep} (refined twice)" if deep else "")
                + (", warm Newton" if warm else "") + ("" if least or deep else " alone"))
        if growth is not None:
            name = f"remesh to the predicted sizes, growth {growth:g}"
        rows, final = dipole_loop(comm, fraction, least, warm, 12, target, deep, growth)
        summary.append(_print_dipole(say, name, rows, final, target))
    say("\nsummary (dipole, H1 error of Phi to "
        f"{target:g}): variant | solves | final unknowns | loop s | one final solve s | ratio "
        "| verdict")
    for name, rows, total, final, ratio, verdict in summary:
        say(f"| {name} | {len(rows)} | {rows[-1]['dofs']} | {total:.2f} | {final:.2f} | "
            f"{ratio:.2f} | {verdict} |")
    say("\nedge1 (P2, buckled, goal-oriented, least 0.3): per refined mesh")
    say("| unknowns | warm Newton its | warm solve s | cold its (mode + Newton) | cold s | "
        "max abs w warm - cold |")
    say("|---|---|---|---|---|---|")
    for row in edge1_loop(comm, 2 if args.quick else 4, 0.3):
        say("| {} | {} | {:.2f} | {} | {:.2f} | {:.1e} |".format(*row))
    tol = 4 * EDGE1_TOL if args.quick else EDGE1_TOL
    say(f"\nedge1 (P2, buckled, goal-oriented) until the goal estimate <= {tol:g}: strategy | "
        "solves | unknowns per mesh | estimate of the last | loop s | one cold solve on the "
        "final mesh s | ratio | max abs w rel. error per mesh")
    say("|---|---|---|---|---|---|---|---|")
    for name, dofs, etas, loop, final, errors in edge1_strategies(comm, tol):
        say(f"| {name} | {len(dofs)} | {' / '.join(map(str, dofs))} | {etas[-1]:.2e} | "
            f"{loop:.2f} | {final:.2f} | {loop / final:.2f} | "
            f"{' / '.join(f'{e:.1e}' for e in errors)} |")
    load = os.getloadavg()
    say(f"load average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
