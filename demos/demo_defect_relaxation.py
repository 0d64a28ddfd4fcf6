# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Where defects go: relaxation along configurational forces
#
# This demo shows how to
#
# * compute the configurational (Peach-Koehler, Eshelby) force ``F = -dPi/dx_o`` on point
#   defects with `fvk_dolfinx.defect_forces(state)` (docs/derivations/forces.md),
# * let defects move along their forces with `fvk_dolfinx.relax_defects` (a damped gradient
#   flow: solve, measure the forces, move, repeat),
# * compare an edge dislocation released off-centre in a free square, flat (sub-critical b)
#   and buckled (super-critical b): the free edges attract it (image force); buckling relaxes
#   the in-plane stress and changes how strongly,
# * follow a pair of wedge disclinations of opposite signs, which attract each other,
# * write each path as a CSV table and one picture.
#
# The force is an energy-momentum domain integral over an annulus around each defect, which
# leaves the defect's own core out. The dislocations are Dirac sources, rebuilt at their new
# sites every step on the same mesh (a factory builds the plate); the mesh is refined along
# the paths so that the annuli are resolved.

# %%
import time

from mpi4py import MPI

from fvk_dolfinx.analysis.buckling import buckled_state
from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.geometry import Segment, rectangle
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters (units of the paper: lengths l, forces f)

# %%
E, D, nu = 40.0, 0.01, 0.3  # 2D Young's modulus [f/l], bending modulus [f l], Poisson ratio
B_FLAT = 0.01  # sub-critical Burgers vector length [l] (b_c = 0.0146, docs/CONTINUATION.md)
B_BUCKLED = 0.025  # super-critical (the paper's edge1) [l]
START = (1.3, 1.0)  # where the dislocation is released; Burgers vector along x [l]
ANGLE = 0.02  # disclination pair: +ANGLE and -ANGLE [rad], sub-critical (flat, stable) ...
PAIR = ((0.7, 1.0), (1.3, 1.0))  # ... released here [l]
MAX_STEP = 0.05  # largest move per step [l]
STEPS = 12
PINS = [(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)]

parser = demo_parser(__file__, h=0.1, description=__doc__)
parser.add_argument("--steps", type=int, default=STEPS, help="relaxation step limit")
args = parser.parse_args()
comm = MPI.COMM_WORLD
say = rank0_print(comm)
out = args.output
h = args.h
t0 = time.perf_counter()

# %% [markdown]
# ## The mesh: refined along the line y = 1 where the defects move
# A curve "track" embedded in the mesh carries no source; it only steers the refinement.

# %%
geometry = rectangle(comm, h=h, curves={"track": Segment((0.15, 1.0), (1.85, 1.0))},
                     refine={"track": (h / 4, 0.25)})
material = Material(E=E, D=D, nu=nu)


def factory(defects):
    return FvKPlate(geometry, material, defects, pins=PINS, options_prefix="relax_")


# %% [markdown]
# ## An edge dislocation, flat and buckled
# The mobility is scaled by 1/b^2 so that the two runs take comparable steps (flat forces
# grow like b^2). The buckled run starts from the buckled state at the initial site and
# follows that branch.

# %%
paths = {}
for label, b in (("flat", B_FLAT), ("buckled", B_BUCKLED)):
    defects = [EdgeDislocation(START, (b, 0.0))]
    initial = None
    if label == "buckled":
        plate0 = factory(defects)
        (initial,) = buckled_state(plate0, 1.0, signs=(1,), log=say)
    path = relax_defects(factory, [0], defects=defects, mobility=50.0 / b**2,
                         max_step=MAX_STEP, margin=0.2, steps=args.steps, initial=initial,
                         log=lambda m, label=label: say(f"[{label}] {m}"))
    path.write_csv(comm, out / f"dislocation_{label}.csv")
    paths[label] = path
    say(f"[{label}] stopped: {path.reason} after {len(path.rows) - 1} steps; "
        f"stability of the last state {path.state.stability}")

# %% [markdown]
# ## A pair of opposite wedge disclinations
# They attract: the flow brings them together until they come within the margin.

# %%
defects = [WedgeDisclination(PAIR[0], ANGLE), WedgeDisclination(PAIR[1], -ANGLE)]
pair = relax_defects(factory, [0, 1], defects=defects, mobility=2.0 / ANGLE**2,
                     max_step=MAX_STEP, margin=0.25, steps=args.steps,
                     log=lambda m: say(f"[pair] {m}"))
pair.write_csv(comm, out / "disclination_pair.csv")
say(f"[pair] stopped: {pair.reason} after {len(pair.rows) - 1} steps; stability of the last "
    f"state {pair.state.stability}")

# %% [markdown]
# What to look for (measured at the default h = 0.1): at the start the buckled dislocation
# feels about half the flat glide force per b^2 (1.26 vs 2.75): buckling relaxes the in-plane
# stress that the free edge's image acts on. As it nears the edge the buckling fades
# (max |w| 0.12 -> 0 at x = 1.7) and the force per b^2 joins the flat curve. The ``pi`` column
# of the tables jitters with the mesh (a Dirac dislocation's core energy depends on where it
# sits in a cell, issue 16; a step where it rose is flagged, ``energy_rose`` in summary.json);
# the forces, which leave the core out, do not.
#
# ## Picture and summary

# %%
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.6))
    ax0.plot([0, 2, 2, 0, 0], [0, 0, 2, 2, 0], "k-", lw=1)
    for label, style in (("flat", "o-"), ("buckled", "s-")):
        xy = paths[label].positions(0)
        ax0.plot(xy[:, 0], xy[:, 1] + (0.02 if label == "buckled" else 0), style, ms=3,
                 label=f"dislocation, {label}")
    for i, style in ((0, "^-"), (1, "v-")):
        xy = pair.positions(i)
        ax0.plot(xy[:, 0], xy[:, 1] - 0.3, style, ms=3,
                 label=f"disclination {'+' if i == 0 else '-'}{ANGLE:g} (shifted by -0.3)")
    ax0.set_aspect("equal")
    ax0.set_xlim(-0.05, 2.05)
    ax0.set_title("paths (started at the open ends)")
    ax0.legend(fontsize=7, loc="lower left")
    for label, b in (("flat", B_FLAT), ("buckled", B_BUCKLED)):
        rows = paths[label].rows
        ax1.plot([r["x0"] for r in rows], [r["Fx0"] / b**2 for r in rows], "o-", ms=3,
                 label=f"{label}, b = {b:g}")
    ax1.set_xlabel("x of the dislocation")
    ax1.set_ylabel("glide force F_x / b^2")
    ax1.set_title("image force towards the edge x = 2")
    ax1.legend()
    fig.tight_layout()
    fig.savefig(out / "defect_relaxation.png", dpi=130)
    plt.close(fig)


def last(path, i=0):
    r = path.rows[-1]
    return {"x": r[f"x{i}"], "y": r[f"y{i}"], "F": [r[f"Fx{i}"], r[f"Fy{i}"]]}


summary = {
    "h": h, "E": E, "D": D, "nu": nu,
    "dislocation": {label: {"b": b, "reason": paths[label].reason,
                            "event": paths[label].event,
                            "energy_rose": paths[label].energy_rose,
                            "steps": len(paths[label].rows) - 1,
                            "start_force": [paths[label].rows[0]["Fx0"],
                                            paths[label].rows[0]["Fy0"]],
                            "max_abs_w_start": paths[label].rows[0]["max_abs_w"],
                            "end": last(paths[label]),
                            "stability_end": paths[label].state.stability}
                    for label, b in (("flat", B_FLAT), ("buckled", B_BUCKLED))},
    "disclination_pair": {"angle": ANGLE, "reason": pair.reason, "event": pair.event,
                          "energy_rose": pair.energy_rose, "steps": len(pair.rows) - 1,
                          "start_force": [pair.rows[0]["Fx0"], pair.rows[0]["Fx1"]],
                          "stability_end": pair.state.stability,
                          "end": [last(pair, 0), last(pair, 1)]},
    "wall_time": time.perf_counter() - t0,
}
write_json(comm, summary, out / "summary.json")
say(f"done in {summary['wall_time']:.1f} s; files in {out}")
