# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A disclination migrates to the top of a bump
#
# This demo shows how to
#
# * hold a sheet to a curved substrate: a stiff Winkler foundation (`Foundation(k, shape)`)
#   whose shape is a Gaussian bump, so that the sheet takes the substrate's shape,
# * let a cored wedge disclination move along its configurational force
#   (`relax_defects`; the force includes the foundation's terms, docs/derivations/forces.md,
#   section 13),
# * compare its energy along the path with the linear theory of the geometric potential
#   (`disclination_potential`; docs/derivations/geometric_potential.md).
#
# ## The problem
#
# A free disc of radius 1 lies on a foundation ``k/2 (w - f)^2`` with
# ``f = h exp(-r^2 / 2 s^2)``. For large k the sheet is pinned, ``w -> f``, and the first FvK
# equation becomes ``(1/E) Lap^2 Phi = -(Theta + K_f)``, ``K_f = det Hess f`` the bump's
# Gaussian curvature (positive on the top, negative on the flank). A disclination of angle
# ``Om`` at ``x0`` then has the energy
#
# $$ V(x_0) = \frac{E\,\Omega^2}{2} H(x_0, x_0) + E\,\Omega\,u(x_0), \qquad
#    \Delta^2 u = K_f,\ u = \partial_n u = 0 \text{ on the edge}, $$
#
# the image energy in the free disc (H the regular part of Boggio's Green's function) plus its
# charge coupled to the curvature. ``u`` is largest on the top, so a cone-forming disclination
# (``angle < 0``) is drawn there, and a saddle-forming one (``angle > 0``) is pushed away.

# %%
import time

from mpi4py import MPI

import numpy as np

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.geometric_potential import GaussianBump, disclination_potential
from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.defects import WedgeDisclination
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E, D, nu = 1.0, 1e-3, 0.3  # 2D Young's modulus [f/l], bending modulus [f l], Poisson ratio
k = 1e4  # foundation stiffness [f/l^3]: large, so that w -> f (the pinned limit)
bump = GaussianBump(height=0.1, width=0.25)  # the substrate's bump [l]
angle = 0.05  # |Om| of the disclinations [rad]
core = 0.08  # their Gaussian core radius r_c [l] (moved in place: the site is a Constant)
starts = {"cone": (-angle, (0.4, 0.15)), "saddle": (angle, (-0.1, -0.08))}
mobility, max_step = 1500.0, 0.06  # the flow: step = mobility * F, at most max_step [l]
STEPS = 12
SNES = {"snes_rtol": 1e-10}  # tight: the energies along the path differ by ~1e-6
h = 0.04  # mesh size [l] (the core needs cells of r_c / 2.5 or smaller)

parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--steps", type=int, default=STEPS, help="relaxation step limit")
args = parser.parse_args()
h, output, steps = args.h, args.output, args.steps
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)

# %% [markdown]
# ## The sheet on the bump, and the two relaxations
# One mesh for both; each disclination is a cored point moved in place along its force.
# Newton starts each step from the previous state.

# %%
geometry = disc(comm, radius=1.0, h=h)
material = Material(E, D, nu)
foundation = Foundation(k, bump.expression())
paths, rows = {}, {}
for name, (om, start) in starts.items():
    defect = WedgeDisclination(start, om, core_radius=core)
    plate = FvKPlate(geometry, material, [defect], foundation=foundation,
                     options_prefix=f"{name}_")
    path = relax_defects(plate, [0], mobility=mobility, max_step=max_step, steps=steps,
                         tol=1e-7, solve=lambda p, s: p.solve(s, snes_options=SNES))
    xy = path.positions(0)
    pi = np.array([row["pi"] for row in path.rows])
    ref = disclination_potential(xy, om, E, bump, core_radius=core)
    paths[name] = (xy, pi - pi[0], ref - ref[0])
    err = float(np.max(np.abs((pi - pi[0]) - (ref - ref[0]))))
    rows[name] = {"angle": om, "start": list(start), "end": xy[-1].tolist(),
                  "reason": path.reason, "steps": len(path.rows) - 1,
                  "distance_to_top": [float(np.hypot(*p)) for p in xy],
                  "pi_change": float(pi[-1] - pi[0]), "potential_change": float(ref[-1] - ref[0]),
                  "max_diff_to_potential": err}
    say(f"{name} (angle {om:+.3g}): from {start} to {np.round(xy[-1], 4).tolist()} in "
        f"{len(path.rows) - 1} steps ({path.reason}); |x0| {np.hypot(*xy[0]):.3f} -> "
        f"{np.hypot(*xy[-1]):.3f}; Pi changed by {pi[-1] - pi[0]:.4e} (linear theory "
        f"{ref[-1] - ref[0]:.4e}, max diff along the path {err:.2e})")
    last = path.state

# %% [markdown]
# What it shows (h = 0.04, serial, 2 min): the cone-forming disclination slides from
# |x0| = 0.427 to the top of the bump in 9 steps and stops there (its force falls below the
# tolerance); its energy falls by 3.5145e-5, the linear theory's V by 3.5354e-5 (0.6 %; the
# largest difference along the path 2.1e-7). The saddle-forming one is pushed from
# |x0| = 0.128 off the top and down the flank to 0.531 in 7 steps, where its annulus (4 r_c
# and a few cells) would leave the plate (the "boundary" event): Pi -5.7607e-5, V -5.7788e-5
# (0.3 %). The potential is monotonic in this disc: the saddle finds no minimum on the flank
# (the image force of the free edge pulls it on).
#
# ## Output
# The paths over the substrate's Gaussian curvature, Pi along them against V, and a summary.

# %%
summary = {"name": "demo_bump_disclination", "h": h, "ranks": comm.size, "k": k,
           "bump": {"height": bump.h, "width": bump.s}, "core_radius": core,
           "paths": rows, "final": cases.state_summary(last),
           "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.8))
    g = np.linspace(-1, 1, 301)
    X, Y = np.meshgrid(g, g)
    Kf = np.where(X**2 + Y**2 < 1, bump.curvature(np.stack([X, Y])), np.nan)
    lim = np.nanmax(np.abs(Kf))
    im = ax0.pcolormesh(X, Y, Kf, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="auto")
    fig.colorbar(im, ax=ax0, label="Gaussian curvature K_f of the substrate")
    ax0.add_patch(plt.Circle((0, 0), 1.0, fill=False, color="k", lw=1))
    for name, colour in (("cone", "k"), ("saddle", "g")):
        xy = paths[name][0]
        ax0.plot(xy[:, 0], xy[:, 1], "o-", color=colour, ms=3, label=f"{name}-forming")
        ax1.plot(np.hypot(xy[:, 0], xy[:, 1]), paths[name][1], "o", color=colour,
                 label=f"{name}: Pi - Pi(start)")
        ax1.plot(np.hypot(xy[:, 0], xy[:, 1]), paths[name][2], "-", color=colour, lw=1,
                 label=f"{name}: linear theory V")
    ax0.set_aspect("equal")
    ax0.set_title("disclinations on a bump (paths of the relaxation)")
    ax0.legend(fontsize=8, loc="lower left")
    ax1.set_xlabel("distance to the top |x0|")
    ax1.set_ylabel("energy change")
    ax1.legend(fontsize=8)
    ax1.set_title("energy along the path")
    fig.tight_layout()
    fig.savefig(output / "bump_disclination.png", dpi=120)
    plt.close(fig)
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
