"""The measured figures of docs/VALIDATION.md on the running DOLFINx (docs/VERSIONS.md).

Computes, with the same meshes, degrees and parameters as the tests that measured them:

* the Kirchhoff smoke test (CIP P3, 8 x 8, simply supported square) against Navier's series;
* the closed forms on the clamped disc: wedge disclination P3 stresses at r = R/2, edge
  dislocation P2 Airy function on the annulus (m = e1 and oblique);
* the critical strengths by the buckling eigenproblem: edge1's b_c (P2 h = 0.1 and 0.05, P3
  h = 0.1) and the wedge disclination's critical strengths for both signs (P2, h = 0.2);
* edge1 at b = 0.025 (P2, h = 0.1): the flat state's unstable directions, the buckled pair's
  max |w|, stability and energy.

Run it in each tree and merge the columns (serial; prints on rank 0):

    ./fvk-env python3 benchmarks/versions_table.py --json scratch/v09.json
    FVK_ENV_SUITE=sid ./fvk-env python3 benchmarks/versions_table.py --json scratch/v011.json
    python3 benchmarks/versions_table.py --merge scratch/v09.json scratch/v011.json

(``--merge`` only reads JSON and needs no DOLFINx.)
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

FIGURES = [  # key, what, VALIDATION.md row, format
    ("kirchhoff_p3_n8", "Kirchhoff SS square, P3 8x8: rel. error of the centre deflection",
     "Stack and discretisation", "{:.2e}"),
    ("discl_sigma_rr", "wedge disclination P3: max rel. error of sigma_rr at r = R/2",
     "Closed forms", "{:.2e}"),
    ("discl_sigma_tt", "wedge disclination P3: max rel. error of sigma_thth at r = R/2",
     "Closed forms", "{:.2e}"),
    ("disl_airy_e1", "edge dislocation P2, m = e1: max error / max abs Phi on the annulus",
     "Closed forms", "{:.3e}"),
    ("disl_airy_oblique", "edge dislocation P2, oblique m: the same",
     "Closed forms", "{:.3e}"),
    ("edge1_bc_p2_h0.1", "edge1 b_c, P2 h = 0.1 (eigenproblem)", "Continuation", "{:.10f}"),
    ("edge1_bc2_p2_h0.1", "edge1 second critical b, P2 h = 0.1", "Continuation", "{:.8f}"),
    ("edge1_bc_p2_h0.05", "edge1 b_c, P2 h = 0.05", "Continuation", "{:.8f}"),
    ("edge1_bc_p3_h0.1", "edge1 b_c, P3 h = 0.1 (converged to 4 digits: 0.01464)",
     "Continuation", "{:.8f}"),
    ("discl_saddle_c", "wedge disclination critical strength, saddle (x pi/3), P2 h = 0.2",
     "Continuation", "{:.8f}"),
    ("discl_cone_c", "wedge disclination critical strength, cone (x pi/3), P2 h = 0.2",
     "Continuation", "{:.8f}"),
    ("edge1_flat_unstable", "edge1 b = 0.025, P2 h = 0.1: flat state's unstable directions",
     "Continuation", "{:d}"),
    ("edge1_buckled_w", "edge1 b = 0.025: buckled max abs w (both signs)", "Continuation",
     "{:.5f}"),
    ("edge1_buckled_stability", "edge1 b = 0.025: buckled states' unstable directions",
     "Continuation", "{}"),
    ("edge1_buckled_pi", "edge1 b = 0.025: buckled Pi (flat: next row)", "Continuation",
     "{:.6f}"),
    ("edge1_flat_pi", "edge1 b = 0.025: flat Pi", "Continuation", "{:.6f}"),
]


def compute(say) -> dict:
    """Every figure of FIGURES on the running stack (collective)."""
    import math

    from mpi4py import MPI

    import numpy as np

    # The tests' own helpers, so that each figure is computed exactly as its test measures it.
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    import test_closed_forms as cf
    import test_smoke_kirchhoff as kirchhoff

    from fvk_dolfinx.analysis.buckling import buckled_state, critical_strength, flat_state
    from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
    from fvk_dolfinx.geometry import paper_plate
    from fvk_dolfinx.material import Material
    from fvk_dolfinx.plate import FvKPlate

    comm = MPI.COMM_WORLD
    paper = Material(E=40.0, D=0.01, nu=0.3)  # the paper's plate (section 4)
    pins = ("bottom_left", "bottom_right", "top_left")
    corners = ("bottom_left", "bottom_right", "top_right", "top_left")
    out: dict = {}

    def timed(name, fn):
        t0 = time.perf_counter()
        fn()
        say(f"  {name}: {time.perf_counter() - t0:.1f} s")

    def smoke():
        alpha = kirchhoff.navier_centre_coefficient()
        out["kirchhoff_p3_n8"] = abs(kirchhoff.centre_deflection(8, degree=3) - alpha) / alpha

    def disclination_closed_form():
        _, state = cf.flat_state(cf.core_disc(comm), WedgeDisclination("o", cf.OMEGA), degree=3)
        pts = cf.on_circle(0.5 * cf.R, np.deg2rad([10, 77, 133, 201, 289, 340]))
        s_rr, s_tt = cf.polar_stresses(cf.evaluate(state.stresses(), pts)[0], pts)
        e_rr, e_tt = cf.disclination_stresses(pts)
        out["discl_sigma_rr"] = float(np.abs(s_rr / e_rr - 1).max())
        out["discl_sigma_tt"] = float(np.abs(s_tt / e_tt - 1).max())

    def dislocation_closed_form():
        for key, burgers in (("disl_airy_e1", (cf.B, 0.0)),
                             ("disl_airy_oblique", (cf.B * cf.OBLIQUE[0], cf.B * cf.OBLIQUE[1]))):
            _, state = cf.flat_state(cf.core_disc(comm), EdgeDislocation("o", burgers))
            out[key] = float(cf.airy_error(state, burgers))

    def edge1(h, degree=2):
        return FvKPlate(paper_plate(comm, "centre_point", h), paper,
                        [EdgeDislocation("centre", (1.0, 0.0))], pins=pins, degree=degree,
                        strength=0.0)

    def critical():
        values = critical_strength(edge1(0.1), nev=2).strengths
        out["edge1_bc_p2_h0.1"], out["edge1_bc2_p2_h0.1"] = float(values[0]), float(values[1])
        out["edge1_bc_p2_h0.05"] = float(critical_strength(edge1(0.05)).lam)
        out["edge1_bc_p3_h0.1"] = float(critical_strength(edge1(0.1, degree=3)).lam)
        plate = FvKPlate(paper_plate(comm, "centre_point", 0.2), paper,
                         [WedgeDisclination("centre", math.pi / 3)], pins=corners, strength=0.0)
        out["discl_saddle_c"] = float(critical_strength(plate, sign=1).lam)
        out["discl_cone_c"] = float(critical_strength(plate, sign=-1).lam)

    def buckled():
        plate = edge1(0.1)
        buck = critical_strength(plate, nev=1)
        flat = flat_state(plate, 0.025)
        out["edge1_flat_unstable"] = int(flat.stability)
        out["edge1_flat_pi"] = float(flat.energies()["pi"])
        states = buckled_state(plate, 0.025, buck)
        out["edge1_buckled_w"] = float(max(s.max_abs_deflection() for s in states))
        out["edge1_buckled_stability"] = "/".join(str(s.stability) for s in states)
        out["edge1_buckled_pi"] = float(max(s.energies()["pi"] for s in states))

    for name, fn in (("Kirchhoff smoke test", smoke),
                     ("disclination closed form", disclination_closed_form),
                     ("dislocation closed form", dislocation_closed_form),
                     ("critical strengths", critical), ("edge1 buckled", buckled)):
        timed(name, fn)
    return out


def stack() -> str:
    """'DOLFINx 0.9.0, PETSc 3.22.5, Python 3.13.5, Debian 13 (trixie)': the running stack."""
    import platform

    from petsc4py import PETSc

    import dolfinx

    petsc = ".".join(str(v) for v in PETSc.Sys.getVersion())
    os_name = ""
    try:
        info = dict(line.rstrip().split("=", 1) for line in open("/etc/os-release") if "=" in line)
        os_name = f", {info.get('PRETTY_NAME', '').strip(chr(34))}"
    except OSError:
        pass
    return (f"DOLFINx {dolfinx.__version__}, PETSc {petsc}, Python {platform.python_version()}"
            f"{os_name}")


def cell(key: str, value) -> str:
    fmt = next(f for k, _, _, f in FIGURES if k == key)
    return "-" if value is None else fmt.format(value)


def merge(paths: list[str]) -> str:
    """A markdown table with one column per JSON file written by --json."""
    runs = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    two = len(runs) == 2  # then a column of the relative difference at full precision
    lines = ["| figure | " + " | ".join(r["stack"].split(",")[0] for r in runs)
             + (" | rel. difference |" if two else " |"),
             "|---|" + "---|" * (len(runs) + two)]
    for key, what, _, _ in FIGURES:
        values = [r["figures"].get(key) for r in runs]
        diff = ""
        if two:
            a, b = values
            diff = (f" {abs(a - b) / max(abs(a), 1e-300):.1e} |"
                    if isinstance(a, float) and isinstance(b, float)
                    else (" equal |" if a == b else " differ |"))
        lines.append(f"| {what} | " + " | ".join(cell(key, v) for v in values) + " |" + diff)
    lines.append("| wall time of the script (s, shared machine) | "
                 + " | ".join(f"{r['seconds']:.0f}" for r in runs) + " |" + (" |" if two else ""))
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument("--merge", nargs="+", metavar="JSON",
                        help="print the table of several --json outputs and stop")
    args = parser.parse_args()
    if args.merge:
        print(merge(args.merge))
        return

    from mpi4py import MPI

    rank = MPI.COMM_WORLD.rank

    def say(*text):
        if rank == 0:
            print(*text, flush=True)

    name = stack()
    say(f"fvk_dolfinx figures on {name}")
    t0 = time.perf_counter()
    figures = compute(say)
    seconds = time.perf_counter() - t0
    say(f"\n| figure | {name.split(',')[0]} |\n|---|---|")
    for key, what, _, _ in FIGURES:
        say(f"| {what} | {cell(key, figures.get(key))} |")
    if args.json and rank == 0:
        pathlib.Path(args.json).write_text(json.dumps(
            {"stack": name, "figures": figures, "seconds": seconds}, indent=1) + "\n")


if __name__ == "__main__":
    main()
