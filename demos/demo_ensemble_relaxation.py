# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A random ensemble of dislocations relaxes in a buckled sheet
#
# This demo shows how to
#
# * draw a reproducible random ensemble of edge dislocations (`random_dislocations`: sites
#   uniform in a region, Burgers vectors from a set of directions with random signs, neutral:
#   the total Burgers vector is zero; numpy's PCG64 from `seed`, the same on every rank),
# * move them in physical time (`evolve_defects`) on the buckled branch of the sheet they
#   buckle themselves (`stability=True`: the flat state is unstable, the run leaves it down its
#   softest mode, the "branch_switch" event, and follows the buckled branch),
# * record the events the run finds on its way (opposite pairs annihilating, defects leaving
#   the sheet at its free edge) and the number of survivors against time.
#
# ## The problem
#
# A free disc of radius 1 (pinned at three points near its edge, so that it cannot move as a
# rigid body), thin enough (``D / (E b^2) = 0.5``) that each dislocation buckles the sheet
# around it. ``N_DISLOCATIONS`` dislocations (8 by default: a run of a few minutes on 2 cores;
# raise it, and ``MAX_STEPS``, for a larger ensemble) with Burgers vectors along +-x and +-y.
# They glide and climb with equal mobility (a sheet hot enough for climb: with glide only,
# opposite dislocations on different glide lines bind into dipoles instead of annihilating).
# All Burgers vectors are along +-x: two such dislocations either attract (opposite) or repel
# (alike) along the line joining them, so with isotropic mobility no two that cannot
# annihilate collide (with the hexagonal lattice's three directions, pairs at 120 degrees
# attract and would stop the run with a "collision").
# Opposite pairs attract (``~E b^2 / (pi r)``), like ones repel, the free edge pulls each
# towards it by its image: the ensemble thins out by annihilations and exits.

# %%
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.dynamics import Mobility, evolve_defects
from fvk_dolfinx.ensembles import random_dislocations
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.geometry.domain import DiscDomain
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E, D = 1.0, 5e-5  # 2D Young's modulus [f/l], bending modulus [f l]: the dislocations buckle it
b = 0.01  # |beta| of every dislocation [l]
N_DISLOCATIONS = 8  # the ensemble's size (even: neutral); the run time grows with it
SEED = 3  # the ensemble's seed
region = 0.75  # the dislocations start inside this radius [l]
min_distance = 0.2  # ... at least this far apart [l]
directions = (0.0,)  # the Burgers directions (random signs): +-x only, see below
mobility = Mobility(glide=1.0, climb=1.0)  # [l / (f t)]
capture = 0.12  # opposite dislocations closer than this annihilate [l]
exit_distance = 0.1  # closer than this to the free edge a dislocation leaves the sheet [l]
T_END, MAX_STEPS = 6000.0, 60  # the end of the run [t] and the limit of accepted steps
tol = 5e-3  # the integrator's local error per step [l]
pins = {"p0": (0.0, 0.9), "p1": (-0.78, -0.45), "p2": (0.78, -0.45)}  # three pinned points
h = 0.06  # mesh size [l]: the forces' annuli need >= 4 cells across (defects go anywhere)

parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--count", type=int, default=N_DISLOCATIONS,
                    help="the number of dislocations (even)")
parser.add_argument("--max-steps", type=int, default=MAX_STEPS, help="accepted step limit")
parser.add_argument("--seed", type=int, default=SEED, help="the ensemble's seed")
args = parser.parse_args()
h, output, count, max_steps, seed = args.h, args.output, args.count, args.max_steps, args.seed
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)

# %% [markdown]
# ## The ensemble
# ``random_dislocations`` takes a density; the region's area gives the count.

# %%
start_region = DiscDomain((0.0, 0.0), region)
ensemble = random_dislocations(start_region, count / start_region.area, b, seed=seed,
                               directions=directions, min_distance=min_distance, margin=0.05,
                               name="d")
for d in ensemble:
    say(f"{d.name}: site ({d.site[0]:+.3f}, {d.site[1]:+.3f}), burgers "
        f"({d.burgers[0]:+.3g}, {d.burgers[1]:+.3g})")

# %% [markdown]
# ## The run
# The plate is rebuilt at every position on one mesh; each step starts Newton from the last
# accepted (buckled) state. ``stability=True`` counts the unstable directions of every
# accepted state (a column of the trajectory) and leaves an unstable one down its softest
# mode.

# %%
geometry = disc(comm, radius=1.0, h=h, points=pins)
material = Material(E, D)


def factory(defects):
    return FvKPlate(geometry, material, defects, edges={"boundary": "free"}, pins=list(pins))


traj = evolve_defects(factory, ensemble, T_END, mobility=mobility, tol=tol,
                      capture_radius=capture, exit_distance=exit_distance,
                      max_steps=max_steps, stability=True, output=output, name="ensemble",
                      log=say)
survivors = traj.survivors()
table = [{"kind": e["kind"], "t": e["t"], "step": e["step"], "defects": e["defects"],
          "distance": e["distance"], "cause": e["cause"]} for e in traj.events]
counts = {k: sum(e["kind"] == k for e in traj.events) for k in ("annihilation", "exit",
                                                                 "branch_switch")}
say(f"the run ended: {traj.reason} at t = {survivors[-1, 0]:.1f} after {len(traj.rows) - 1} "
    f"steps; {int(survivors[-1, 1])} of {len(ensemble)} dislocations left; "
    f"{counts['annihilation']} annihilation(s), {counts['exit']} exit(s)")
for e in table:
    say(f"  t = {e['t']:9.2f}  {e['kind']:<14} {', '.join(e['defects'])}  ({e['cause']})")

# %% [markdown]
# What it shows (h = 0.06, 8 dislocations, seed 3, serial: 90 s CPU, 230 s wall at load 7.5):
# the flat state has 34 unstable directions; Newton from it plus its softest mode does not
# reach a stable state, the ramp in the defects' strength does (the "branch_switch" event at
# t = 0, max|w| = 0.25, D / E b^2 = 0.5). Then
# the ensemble thins out: a pair annihilates at t = 207, one dislocation leaves at the free
# edge at t = 992, pairs annihilate at t = 1571 and t = 5280, and one dislocation is left at
# t_end = 6000 (16 steps). Every accepted state is stable (the ``stability`` column is 0
# throughout); max|w| falls from 0.25 to 0.10 as the sources go. After the last annihilation
# Newton from the old buckled state fails at the new sites: the run solves from the flat state
# and finds the branch again (the second "branch_switch"). The events fire where the forces
# can no longer be measured (cause "force": on this mesh the annuli need ~0.24 around each
# defect and 0.27 from the edge), before the capture radius: a finer mesh lets pairs come
# closer. The energy Pi is not monotone along the run: with Dirac defects it carries a
# self-energy that depends on where each sits in the mesh.
#
# ## Output
# The paths (`ensemble_paths.png`, written by the run), the survivors against time
# (`ensemble_survivors.png`), the trajectory (`ensemble_trajectory.csv`, `ensemble.json`) and a
# summary with the events table.

# %%
summary = {"name": "demo_ensemble_relaxation", "h": h, "ranks": comm.size, "burgers": b,
           "count": len(ensemble), "seed": seed, "D": D, "reason": traj.reason,
           "steps": len(traj.rows) - 1, "t": float(survivors[-1, 0]),
           "survivors": survivors.tolist(), "events": table, "counts": counts,
           "stability": [r["stability"] for r in traj.rows],
           "max_abs_w": [r["max_abs_w"] for r in traj.rows],
           "initial": [{"name": d.name, "site": list(d.site), "burgers": list(d.burgers)}
                       for d in ensemble],
           "final": cases.state_summary(traj.state), "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True,
                                   gridspec_kw={"height_ratios": (2, 1)})
    ax0.step(survivors[:, 0], survivors[:, 1], where="post", color="k", lw=1.5)
    ax0.plot(survivors[:, 0], survivors[:, 1], ".", color="k", ms=3)
    for e in traj.events:
        style = {"annihilation": ("C3", "annihilation"), "exit": ("C0", "exit at the edge")}
        if e["kind"] in style:
            colour, label = style[e["kind"]]
            ax0.axvline(e["t"], color=colour, ls=":", lw=1, label=label)
    handles, labels = ax0.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax0.legend(unique.values(), unique.keys(), fontsize=8)
    ax0.set_ylabel("dislocations left")
    ax0.set_title(f"{len(ensemble)} random dislocations (seed {seed}) in a buckled free disc: "
                  f"{counts['annihilation']} annihilation(s), {counts['exit']} exit(s)",
                  fontsize=9)
    ax1.plot(survivors[:, 0], summary["max_abs_w"], "o-", color="C2", ms=3)
    ax1.set_xlabel("time t")
    ax1.set_ylabel("max |w|")
    fig.tight_layout()
    fig.savefig(output / "ensemble_survivors.png", dpi=120)
    plt.close(fig)
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
