# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A glide dipole annihilates in a disc
#
# This demo shows how to
#
# * move point defects in physical time with a kinetic law (`evolve_defects`, `Mobility`:
#   dislocations glide along their Burgers vector with ``v = M F``),
# * let the run find the annihilation event itself (two opposite dislocations closer than the
#   capture radius are removed) and write the trajectory, the checkpoint and the picture of
#   the paths,
# * compare the separation against time with the closed-form law of
#   docs/derivations/dynamics.md, section 5.
#
# ## The problem
#
# Two opposite edge dislocations on one glide line (``beta = +-b e1`` at ``-+r0/2 e1``) in a
# disc of radius 1, flat (``b`` below the buckling threshold; w clamped at the edge, the
# membrane traction free). In an infinite sheet each attracts the other with
# ``E b^2 / (pi r)`` (the "2b" convention of docs/theory.md), each moves with ``M F``, so
# ``dr/dt = -2 M E b^2 / (pi r)``:
#
#     r(t)^2 = r0^2 - 4 M E b^2 t / pi,        t* = pi r0^2 / (4 M E b^2).
#
# In the disc the images weaken the attraction (by relative ``O((r/R)^2)``); with the exact
# disc force ``F_disc(r)`` (the pair plus the images, from Boggio's Green's function)
# ``t_disc(r) = int_r^r0 ds / (2 M F_disc(s))``.

# %%
import math
import time

from mpi4py import MPI

import numpy as np

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.dynamics import Mobility, evolve_defects
from fvk_dolfinx.analysis.geometric_potential import boggio_green
from fvk_dolfinx.ensembles import dislocation_dipole
from fvk_dolfinx.geometry import Segment, disc
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E, D = 1.0, 1.0  # 2D Young's modulus [f/l], bending modulus [f l] (large: the sheet stays flat)
R = 1.0  # the disc's radius [l]
b = 0.01  # |beta| of the two dislocations [l]
r0 = 0.3  # the starting separation [l]
M = 1.0  # the glide mobility [l / (f t)]
capture = 0.12  # the capture radius [l]: closer than this the pair annihilates
tol = 2e-3  # the integrator's local error per step [l]
dt_max = 50.0  # the largest step [t] (more points on the curve than tol alone would take)
SNES = {"snes_rtol": 1e-10}  # tight: the forces are differences of nearby equilibria
h = 0.15  # mesh size away from the track [l]
h_track = 0.02  # along the segment the two dislocations travel

parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--tol", type=float, default=tol, help="local error per step")
args = parser.parse_args()
h, output, tol = args.h, args.output, args.tol
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)

# %% [markdown]
# ## The closed forms
# The disc force on the member at ``-r/2 e1``: its own image force (docs/derivations/forces.md,
# section 5) plus ``2 Hess Phi_b p_a``, ``Phi_b`` the Airy function of the other member in the
# traction-free disc, ``Phi_b = 2 E (beta_b x grad_y) G(x, y)`` with Boggio's clamped Green's
# function G (derivatives by central differences: ~1e-6 relative).

# %%


def perp(beta):
    return np.array([-beta[1], beta[0]])


def image_force(y, beta):
    p = perp(beta)
    return E / (math.pi * R**2) * ((beta @ beta) * y / (1 - y @ y / R**2) - p * (p @ y))


def airy(x, beta, site, step=1e-3):
    """Phi of the dislocation beta at site, at the point x: 2E (b2 d_y1 G - b1 d_y2 G)."""
    def g(y):
        return float(boggio_green(np.asarray(x, float).reshape(2, 1),
                                  np.asarray(y, float).reshape(2, 1), R)[0])
    e1, e2 = np.array([step, 0.0]), np.array([0.0, step])
    grad = np.array([g(site + e1) - g(site - e1), g(site + e2) - g(site - e2)]) / (2 * step)
    return 2 * E * (beta[1] * grad[0] - beta[0] * grad[1])


def disc_force(r, step=2e-3):
    """The glide component of the force on the member at -r/2 e1 (towards the other: > 0)."""
    xa, xb = np.array([-r / 2, 0.0]), np.array([r / 2, 0.0])
    ba, bb = np.array([b, 0.0]), np.array([-b, 0.0])
    hess = np.zeros((2, 2))
    e = np.eye(2) * step
    for i in range(2):
        for j in range(2):
            hess[i, j] = (airy(xa + e[i] + e[j], bb, xb) - airy(xa + e[i] - e[j], bb, xb)
                          - airy(xa - e[i] + e[j], bb, xb) + airy(xa - e[i] - e[j], bb, xb)
                          ) / (4 * step**2)
    return float((image_force(xa, ba) + 2 * hess @ perp(ba))[0])


def t_infinite(r):
    return math.pi * (r0**2 - r**2) / (4 * M * E * b**2)


def t_disc(r, n=101):
    """int_r^r0 ds / (2 M F_disc(s)) by Simpson's rule (n odd; the integrand is smooth)."""
    s = np.linspace(r, r0, n)
    g = np.array([1.0 / (2 * M * disc_force(v)) for v in s])
    return float((s[1] - s[0]) / 3 * (g[0] + g[-1] + 4 * g[1:-1:2].sum() + 2 * g[2:-1:2].sum()))


f0 = disc_force(r0)
say(f"closed forms: F_disc(r0) = {f0:.5e} vs the infinite sheet's {E * b**2 / (math.pi * r0):.5e}"
    f"; t* = pi r0^2 / (4 M E b^2) = {t_infinite(0.0):.2f} (infinite sheet)")

# %% [markdown]
# ## The run
# One mesh, refined along the segment the pair travels (the forces' annuli need cells of
# ~1/4 of the distance). The plate is rebuilt at every position (Dirac dislocations: nothing
# to resolve but the annuli); the run ends when no defect is left ("empty").

# %%
geometry = disc(comm, radius=R, h=h, curves={"track": Segment((-0.2, 0.0), (0.2, 0.0))},
                refine={"track": (h_track, 0.2)})
material = Material(E, D)


def factory(defects):
    return FvKPlate(geometry, material, defects, edges={"boundary": "clamped"})


traj = evolve_defects(factory, dislocation_dipole((0.0, 0.0), r0, (b, 0.0)), 3 * t_infinite(0),
                      mobility=Mobility(glide=M), tol=tol, capture_radius=capture, dt_max=dt_max,
                      solve=lambda p, start: p.solve(start, snes_options=SNES),
                      output=output, name="dipole")
rows = [r for r in traj.rows if r["alive"] == 2]
t = np.array([r["t"] for r in rows])
gap = np.array([r["x_dipole-"] - r["x_dipole+"] for r in rows])
event = traj.event("annihilation")

# %% [markdown]
# ## Against the closed form
# The time at which each separation is reached, measured and from the law with the images;
# the annihilation time (the event, at the capture radius) against ``t_disc`` there. The
# remaining stretch to contact adds ``pi d^2 / (4 M E b^2)`` (the infinite-sheet law; at
# the capture distance the images change the force by ~2 %), the measured ``t*``.

# %%
closed = np.array([t_disc(g) for g in gap])
errors = np.abs(t[1:] - closed[1:]) / closed[1:]
d_event = event["distance"]
t_event_closed = t_disc(d_event)
rest = math.pi * d_event**2 / (4 * M * E * b**2)
t_star = event["t"] + rest
t_star_closed = t_event_closed + rest
say(f"{len(rows) - 1} steps to the capture radius; times within {errors.max():.2%} of the "
    f"closed form with the images (infinite sheet: "
    f"{np.abs(t[1:] - [t_infinite(g) for g in gap[1:]]).max() / t[-1]:.1%} short)")
say(f"annihilation at t = {event['t']:.2f} (distance {d_event:.4f}); closed form "
    f"{t_event_closed:.2f} ({(event['t'] - t_event_closed) / t_event_closed:+.2%})")
near = disc_force(d_event) / (E * b**2 / (math.pi * d_event))
say(f"at the capture distance the images change the force by {near - 1:+.2%}")
say(f"measured t* = {t_star:.2f}, closed form (images) {t_star_closed:.2f}, infinite sheet "
    f"{t_infinite(0.0):.2f}")

# %% [markdown]
# What it shows (h = 0.15, h_track = 0.02, tol = 2e-3, dt_max = 50, serial, ~70 s at load 6):
# in the disc the images weaken the pair's attraction (F_disc(r0) = 8.78e-5 against the
# infinite sheet's 1.06e-4), so the pair closes more slowly than the infinite-sheet law
# predicts. The pair closes from 0.3 to the capture radius in 13 steps; the time at each
# separation is within 0.6 % of the disc's law t_disc(r) (the infinite-sheet law is 11 %
# short). The annihilation (both removed, the run "empty") comes at t = 694.35, distance
# 0.1032, against the closed form's 692.38 (+0.28 %); with the last stretch to contact (where
# the images change the force by -2 %) the measured t* = 778.0 against 776.0 (the infinite
# sheet's pi r0^2 / (4 M E b^2) = 706.9).
#
# ## Output
# The paths (`dipole_paths.png`, written by the run), the separation against time with the
# two laws (`dipole_separation.png`), the trajectory (`dipole_trajectory.csv`,
# `dipole.json`) and a summary.

# %%
summary = {"name": "demo_dipole_annihilation", "h": h, "h_track": h_track, "ranks": comm.size,
           "burgers": b, "r0": r0, "mobility": M, "capture_radius": capture, "tol": tol,
           "reason": traj.reason, "steps": len(traj.rows) - 1, "events": traj.events,
           "times": t.tolist(), "separations": gap.tolist(), "closed_form_times": closed.tolist(),
           "max_time_error": float(errors.max()), "t_event": event["t"],
           "t_event_closed": t_event_closed, "event_distance": d_event, "t_star": t_star,
           "t_star_closed": t_star_closed, "image_factor_at_capture": near,
           "t_star_infinite": t_infinite(0.0),
           "final": cases.state_summary(traj.state), "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    grid = np.linspace(0.0, r0, 200)
    fine = np.linspace(d_event * 0.999, r0, 25)
    ax.plot([t_infinite(g) for g in grid], grid, "--", color="grey", lw=1,
            label="infinite sheet: r^2 = r0^2 - 4 M E b^2 t / pi")
    ax.plot([t_disc(g) for g in fine], fine, "-", color="k", lw=1,
            label="disc with images: t = int ds / (2 M F_disc)")
    ax.plot(t, gap, "o", color="C3", ms=5, label="package (accepted steps)")
    ax.axhline(capture, color="C0", ls=":", lw=1, label=f"capture radius {capture:g}")
    ax.plot([event["t"]], [d_event], "x", color="k", ms=9, label="annihilation event")
    ax.set_xlabel("time t")
    ax.set_ylabel("separation r")
    ax.set_title(f"glide dipole: measured t* = {t_star:.0f}, closed form {t_star_closed:.0f} "
                 f"(infinite sheet {t_infinite(0):.0f})", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(output / "dipole_separation.png", dpi=120)
    plt.close(fig)
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
