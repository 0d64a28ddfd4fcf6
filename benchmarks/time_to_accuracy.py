"""Time to accuracy (issue 15): unknowns and seconds that uniform straight, uniform curved and
adaptive meshes need to reach target errors, measured in one run with the machine's load.

Cases:

* dipole: unit disc, w clamped, traction-free membrane (Phi = d_n Phi = 0), nu = 0.15, a wedge
  disclination dipole of angles -s at (-0.3, 0) and +s at (0.3, 0), flat state. Closed form
  ``Phi = E s (G(x, x_a) - G(x, x_b))`` with Boggio's clamped-plate Green's function, membrane
  energy ``E s^2 d^2 / (8 pi) ln((4 + d^2) / (4 d))`` (d = 0.6). Errors: relative energy error,
  relative L2 and H1 (seminorm) errors of Phi (quadrature of degree 2p + 4 on each cell).
* edge1: the paper's edge dislocation at the centre of the free 2 x 2 plate, b = 0.025, buckled.
  Errors: max|w| (the peak of the finite-element w, ``FvKState.peak_deflection``: it lies
  between nodes, 0.29 below the dislocation) and the energy released by buckling
  (Pi_flat - Pi_buckled), relative to a reference computed in the same run: goal-oriented
  adaptive P3 ("max_deflection") from h 0.1 up to 2e5 unknowns (164318 in the recorded run),
  whose last two meshes give its uncertainty. The adaptive runs use the goal-oriented
  indicator (the energy-norm one marks only the dislocation core, whose log-divergent stress
  never stops dominating).

Usage (from the checkout): ``./fvk-env python3 benchmarks/time_to_accuracy.py [--quick]
[--png FILE]``. Each method is run as a sequence of meshes; a target is "reached" at the first
mesh whose error is below it, and its cost is the cumulative time of that sequence up to there
(adaptive: the whole loop, every solve, estimate and refinement; uniform: that mesh alone, since
a user would build it directly).
"""

from __future__ import annotations

import argparse
import os
import time

from mpi4py import MPI

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx.analysis.adaptivity import adapt
from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import circle_projection, disc, rectangle
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

# --- the dipole -------------------------------------------------------------------------------

DIPOLE_E, DIPOLE_S, DIPOLE_NU = 1.0, 0.1, 0.15
DIPOLE_SITES = {"a": (-0.3, 0.0), "b": (0.3, 0.0)}
DIPOLE_D = 0.6


def dipole_energy(E=DIPOLE_E, s=DIPOLE_S, d=DIPOLE_D) -> float:
    """Membrane energy of the dipole on the unit disc (closed form)."""
    return E * s**2 * d**2 / (8 * np.pi) * np.log((4 + d**2) / (4 * d))


def boggio_green(x, xi):
    """Boggio's clamped Green's function of the unit disc as UFL (x: SpatialCoordinate)."""
    X2, Y2 = ufl.dot(x, x), xi[0] ** 2 + xi[1] ** 2
    A = (x[0] - xi[0]) ** 2 + (x[1] - xi[1]) ** 2
    B = 1 - 2 * (x[0] * xi[0] + x[1] * xi[1]) + X2 * Y2
    return (0.5 * A * ufl.ln(A / B) + 0.5 * (1 - X2) * (1 - Y2)) / (8 * np.pi)


def dipole_airy(x, E=DIPOLE_E, s=DIPOLE_S):
    """The closed-form Airy function (UFL) of the dipole."""
    return E * s * (boggio_green(x, DIPOLE_SITES["a"]) - boggio_green(x, DIPOLE_SITES["b"]))


def dipole_geometry(comm, h: float, order: int = 2):
    return disc(comm, h=h, points=DIPOLE_SITES, order=order)


def dipole_plate(geometry, degree: int = 3) -> FvKPlate:
    defects = [WedgeDisclination("a", -DIPOLE_S), WedgeDisclination("b", DIPOLE_S)]
    return FvKPlate(geometry, Material(DIPOLE_E, 1.0, DIPOLE_NU), defects,
                    edges={"boundary": "clamped"}, degree=degree)


def dipole_solve(plate, start=None):
    """The flat state: linear in Phi, one Newton step (rtol above the LU round-off floor; on
    meshes graded hard at the defects the floor rises above it and Newton takes a second step,
    which then reuses the first factorisation)."""
    return plate.solve(snes_options={"snes_rtol": 1e-8, "snes_lag_jacobian": 1000})


def dipole_errors(plate) -> dict:
    """Relative energy, L2 and H1 errors of the plate's current state (collective)."""
    comm = plate.comm
    x = ufl.SpatialCoordinate(plate.mesh)
    exact, phi = dipole_airy(x), plate.u.sub(1)
    dx = ufl.dx(domain=plate.mesh, metadata={"quadrature_degree": 2 * plate.degree + 4})

    def integral(e):
        return comm.allreduce(fem.assemble_scalar(fem.form(e * dx)), op=MPI.SUM)

    def grad2(f):
        return ufl.inner(ufl.grad(f), ufl.grad(f))

    U = dipole_energy()
    return {"energy": abs(plate.energies()["stretching"] - U) / U,
            "l2": float(np.sqrt(integral((phi - exact) ** 2) / integral(exact**2))),
            "h1": float(np.sqrt(integral(grad2(phi - exact)) / integral(grad2(exact))))}


# --- edge1 ------------------------------------------------------------------------------------

EDGE1_PINS = ("bottom_left", "bottom_right", "top_left")


def edge1_geometry(comm, h: float, refine=None):
    return rectangle(comm, h=h, points={"centre": (1.0, 1.0), "bottom_left": (0.0, 0.0),
                                        "bottom_right": (2.0, 0.0), "top_left": (0.0, 2.0)},
                     refine=refine)


def edge1_reference(comm, h0=0.1, max_dofs=2.0e5) -> dict:
    """The reference for edge1, independent of the compared runs: goal-oriented adaptive P3
    from h0 until the next mesh would exceed max_dofs; ``spread`` is the change of each number
    over the last refinement (an upper bound of the reference's own error when the sequence
    converges faster than halving per step, as its N^-2 does)."""
    steps = adapt(edge1_geometry(comm, h0), lambda g: edge1_plate(g, 3), steps=30,
                  max_dofs=max_dofs, solve=edge1_solve, kind="max_deflection")
    last, before = (edge1_numbers(s.plate, s.state) for s in steps[-1:-3:-1])
    return {"dofs": steps[-1].dofs, **last,
            "spread": {k: abs(last[k] - before[k]) / abs(last[k]) for k in last}}


def edge1_plate(geometry, degree: int = 2) -> FvKPlate:
    return FvKPlate(geometry, Material(40.0, 0.01, 0.3), [EdgeDislocation("centre", (0.025, 0.0))],
                    pins=EDGE1_PINS, degree=degree)


def edge1_solve(plate, start=None):
    """The buckled state (b = 0.025: strength 1 of the defect): Newton from the first buckling
    mode on the first mesh (the stable pair, max|w| 0.132 at h = 0.1), then Newton from the
    transferred state (the branch is kept)."""
    if start is None:
        return buckled_state(plate, 1.0, signs=(1,), log=lambda m: None)[0]
    return plate.solve(initial=start)


def edge1_numbers(plate, state) -> dict:
    """max|w| and the energy released by buckling, Pi_flat - Pi_buckled (collective)."""
    buckled = plate.energies(state.u.x.petsc_vec)["pi"]
    with plate.preserved():
        plate.u.x.array[:] = 0.0
        plate.solve()  # the flat state on the same mesh (w stays 0)
        flat = plate.energies()["pi"]
    return {"max_w": state.peak_deflection()[0], "released": flat - buckled}


# --- the runs ---------------------------------------------------------------------------------


def dofs(plate) -> int:
    return plate.W.dofmap.index_map.size_global * plate.W.dofmap.index_map_bs


def uniform_dipole(comm, hs, degree, order):
    rows = []
    for h in hs:
        t0 = time.perf_counter()
        plate = dipole_plate(dipole_geometry(comm, h, order), degree)
        dipole_solve(plate)
        seconds = time.perf_counter() - t0
        rows.append({"h": h, "dofs": dofs(plate), "seconds": seconds, **dipole_errors(plate)})
        plate.destroy()
    return rows


def adaptive_dipole(comm, h0, degree, steps, fraction=0.5, max_dofs=None, kind="residual"):
    t0 = time.perf_counter()
    geo = dipole_geometry(comm, h0, 2)
    mesh_time = time.perf_counter() - t0
    rows, elapsed = [], mesh_time
    for step in adapt(geo, lambda g: dipole_plate(g, degree), steps=steps, fraction=fraction,
                      max_dofs=max_dofs, solve=dipole_solve, boundary=circle_projection(),
                      transfer=False, kind=kind):
        elapsed += step.seconds
        rows.append({"dofs": step.dofs, "eta": step.eta, "seconds": elapsed,
                     **dipole_errors(step.plate)})
    return rows


def uniform_edge1(comm, hs, degree=2):
    rows = []
    for h in hs:
        t0 = time.perf_counter()
        plate = edge1_plate(edge1_geometry(comm, h), degree)
        state = edge1_solve(plate)
        numbers = edge1_numbers(plate, state)
        rows.append({"h": h, "dofs": dofs(plate), "seconds": time.perf_counter() - t0,
                     **numbers})
        plate.destroy()
    return rows


def adaptive_edge1(comm, h0, steps, degree=2, fraction=0.5, max_dofs=None,
                   kind="max_deflection"):
    t0 = time.perf_counter()
    geo = edge1_geometry(comm, h0)
    rows, elapsed = [], time.perf_counter() - t0
    for step in adapt(geo, lambda g: edge1_plate(g, degree), steps=steps, fraction=fraction,
                      max_dofs=max_dofs, solve=edge1_solve, kind=kind):
        t1 = time.perf_counter()
        numbers = edge1_numbers(step.plate, step.state)
        elapsed += step.seconds + time.perf_counter() - t1
        rows.append({"dofs": step.dofs, "eta": step.eta, "seconds": elapsed, **numbers})
    return rows


def reached(rows, key, target):
    """(dofs, seconds) of the first row whose error `key` is <= target, or None."""
    for r in rows:
        if r[key] <= target:
            return r["dofs"], r["seconds"]
    return None


def rate(rows, key):
    """Least-squares slope of log(error) against log(dofs) over the last three rows."""
    last = rows[-3:]
    if len(last) < 2:
        return float("nan")
    n = np.log([r["dofs"] for r in last])
    e = np.log([max(r[key], 1e-300) for r in last])
    return float(np.polyfit(n, e, 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="coarse sequences (a smoke run)")
    parser.add_argument("--png", default="scratch/time_to_accuracy.png",
                        help="the error-vs-unknowns picture")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD

    def say(*a):
        if comm.rank == 0:
            print(*a, flush=True)

    load = os.getloadavg()
    say(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        f"({os.cpu_count()} cores), {comm.size} rank(s)")
    quick = args.quick
    results = {}

    def record(name, rows):
        results[name] = rows
        for r in rows:
            say(f"  {name}: " + ", ".join(f"{k} {v:.4g}" for k, v in r.items()))

    hs3 = [0.2, 0.1] if quick else [0.1, 0.05, 0.035, 0.025, 0.02, 0.0125]
    record("dipole P3 straight", uniform_dipole(comm, hs3, 3, 1))
    record("dipole P3 curved", uniform_dipole(comm, hs3[:4], 3, 2))
    record("dipole P3 adaptive", adaptive_dipole(comm, 0.2, 3, 3 if quick else 14,
                                                 max_dofs=1.5e5))
    record("dipole P3 adaptive h1", adaptive_dipole(comm, 0.2, 3, 3 if quick else 14,
                                                    fraction=0.8, max_dofs=1.5e5,
                                                    kind="residual_h1"))
    ref = (edge1_reference(comm, 0.2, 4e3) if quick else edge1_reference(comm))
    say(f"edge1 reference (goal-adaptive P3, {ref['dofs']} unknowns): max|w| = "
        f"{ref['max_w']:.9f}, released energy = {ref['released']:.9e}; last-step changes "
        f"{ref['spread']['max_w']:.1e}, {ref['spread']['released']:.1e} (relative)")
    hs2 = [0.2, 0.1] if quick else [0.1, 0.05, 0.035, 0.025, 0.018, 0.015, 0.0125]
    record("edge1 P2 uniform", uniform_edge1(comm, hs2))
    record("edge1 P3 uniform", uniform_edge1(comm, [0.3, 0.2] if quick else
                                             [0.2, 0.1, 0.07, 0.05, 0.035], degree=3))
    record("edge1 P2 adaptive", adaptive_edge1(comm, 0.2 if quick else 0.1, 3 if quick else 30,
                                               max_dofs=1.5e5))
    record("edge1 P3 adaptive", adaptive_edge1(comm, 0.2, 3 if quick else 30, degree=3,
                                               max_dofs=8e4))
    edge1_runs = ("edge1 P2 uniform", "edge1 P3 uniform", "edge1 P2 adaptive",
                  "edge1 P3 adaptive")
    for name in edge1_runs:
        for r in results[name]:
            r["w_err"] = abs(r["max_w"] - ref["max_w"]) / ref["max_w"]
            r["released_err"] = abs(r["released"] - ref["released"]) / abs(ref["released"])
    load_end = os.getloadavg()
    for name, rows in results.items():
        keys = [k for k in ("energy", "l2", "h1", "w_err", "released_err") if k in rows[0]]
        say(f"\n{name}:")
        for r in rows:
            say(f"  N = {r['dofs']:8d}  t = {r['seconds']:7.2f} s  "
                + "  ".join(f"{k} = {r[k]:.3e}" for k in keys))
        say("  rate in N (last 3): " + ", ".join(f"{k} {rate(rows, k):.2f}" for k in keys))
    targets = {"energy": 2e-4, "h1": 6e-5, "l2": 1.5e-4}
    say("\ntargets (dipole): unknowns, seconds to reach")
    for key, target in targets.items():
        for name in ("dipole P3 straight", "dipole P3 curved", "dipole P3 adaptive",
                     "dipole P3 adaptive h1"):
            say(f"  {key} <= {target:g}: {name}: {reached(results[name], key, target)}")
    say("targets (edge1): max|w| to 1e-4 relative")
    for key in ("w_err", "released_err"):
        for name in edge1_runs:
            say(f"  {key} <= 1e-4: {name}: {reached(results[name], key, 1e-4)}")
    say(f"load average at end: {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}")
    if comm.rank == 0 and args.png:
        _plot(results, args.png)
        say(f"picture: {args.png}")


def _plot(results, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for name, rows in results.items():
        if name.startswith("dipole"):
            ax, keys = axes[0], ("energy", "h1")
        else:
            ax, keys = axes[1], ("w_err", "released_err")
        for key, style in zip(keys, ("-o", "--s")):
            ax.loglog([r["dofs"] for r in rows], [max(r[key], 1e-12) for r in rows], style,
                      label=f"{name}: {key}")
    for ax, title in zip(axes, ("dipole (closed form)", "edge1 (vs a P3 reference)")):
        ax.set_xlabel("unknowns N")
        ax.set_ylabel("relative error")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
