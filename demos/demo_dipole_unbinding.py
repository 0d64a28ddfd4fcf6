# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A dislocation dipole unbinds on a bump
#
# This demo shows how to
#
# * compute, from the linear theory of the geometric potential, the critical aspect ratio
#   ``alpha_c = h / s`` of a Gaussian bump above which a dislocation dipole on its top is
#   pushed apart (`critical_aspect_ratio`; docs/derivations/geometric_potential.md, section 6;
#   Vitelli, Lucks & Nelson, PNAS 2006),
# * hold a sheet to the bump (a stiff Winkler foundation whose height is a `fem.Constant`, so
#   that two bumps share one compiled form) and let the pair move along its configurational
#   forces (`relax_defects`),
# * compare the forces and the energy along the paths with the theory (`dipole_force`,
#   `dipole_energy`).
#
# ## The problem
#
# A free disc of radius 1 lies on a foundation ``k/2 (w - f)^2``, ``f = h exp(-r^2 / 2 s^2)``,
# stiff enough that ``w -> f``. Two cored edge dislocations sit at ``(+-d/2, 0)`` with Burgers
# vectors ``(0, -+b)`` (each one's cone-forming end faces the top). Their attraction
# ``~ (E b^2 / pi) ln d`` (weakened by the free edge's images) competes with the bump, which
# pushes each along ``p = e3 x beta``, away from the top, with the force
# ``-2 E b u_xx(d/2, 0)`` (``Lap^2 u = K_f``, the bump's Gaussian curvature). That force grows
# as ``alpha^2``: above ``alpha_c`` the pair's force turns positive at some separation, a
# barrier appears at a small d and a bound state at a larger one; a pair started between them
# separates instead of annihilating.

# %%
import time

from mpi4py import MPI

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.geometric_potential import GaussianBump
from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.analysis.unbinding import (
    critical_aspect_ratio,
    dipole_burgers,
    dipole_energy,
    dipole_force,
)
from fvk_dolfinx.defects import EdgeDislocation
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import Segment, disc
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E, D, nu = 1.0, 1e-3, 0.3  # 2D Young's modulus [f/l], bending modulus [f l], Poisson ratio
k = 1e4  # foundation stiffness [f/l^3]: large, so that w -> f (the pinned limit)
s = 0.25  # the bump's width [l]
b = 0.005  # |beta| of the two dislocations [l]
core = 0.015  # their Gaussian core radius r_c [l] (moved in place: the site is a Constant)
alphas = (0.14, 0.22)  # the bump's aspect ratios h / s: below and above the critical one
d0 = 0.30  # the starting separation [l] (between the barrier and the bound state for 0.22)
mobility, max_step = 5000.0, 0.03  # the flow: step = mobility * F, at most max_step [l]
STEPS = 12
SNES = {"snes_rtol": 1e-10}  # tight: the energies along the paths differ by ~1e-7
h = 0.06  # mesh size away from the top [l]
h_line = core / 3  # along the line the cores travel (cores are accurate from cells of r_c / 4)

parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--steps", type=int, default=STEPS, help="relaxation step limit")
args = parser.parse_args()
h, output, steps = args.h, args.output, args.steps
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)

# %% [markdown]
# ## The theory's critical bump
# ``F(d) = F_0(d) + alpha^2 F_1(d)``; ``alpha_c^2 = min -F_0 / F_1`` where ``F_1 > 0``.

# %%
crit = critical_aspect_ratio(b, s, E, core_radius=core)
say(f"critical aspect ratio alpha_c = {crit.alpha:.4f} (height {crit.alpha * s:.4f}) at the "
    f"separation d* = {crit.separation:.4f}; flat attraction there F_0 = {crit.attraction:.3e}")
grid = np.linspace(0.1, 0.7, 300)
theory = {a: dipole_force(grid, b, E, GaussianBump(a * s, s), core_radius=core) for a in alphas}
zeros = {a: grid[1:][np.diff(np.sign(f)) != 0].tolist() for a, f in theory.items()}
for a in alphas:
    say(f"alpha = {a}: the theory's force vanishes at d = {np.round(zeros[a], 3).tolist()}")

# %% [markdown]
# ## The sheet on each bump, and the two relaxations
# One mesh, refined along the line the cores travel and around the top (the annuli of the
# forces, 0.4 d wide). Each dislocation moves along its force; the bump's height is a
# Constant of the foundation's form.

# %%
geometry = disc(comm, radius=1.0, h=h, points={"top": (0.0, 0.0)},
                curves={"line": Segment((-0.35, 0.0), (0.35, 0.0))},
                refine={"line": (h_line, 2.5 * core), "top": (0.015, 0.35)})
material = Material(E, D, nu)
beta_a, beta_b = dipole_burgers(b)
paths, rows = {}, {}
for alpha in alphas:
    height = fem.Constant(geometry.mesh, alpha * s)
    foundation = Foundation(
        k, lambda x, c=height: c * ufl.exp(-(x[0]**2 + x[1]**2) / (2 * s**2)))
    pair = [EdgeDislocation((d0 / 2, 0.0), beta_a, core_radius=core),
            EdgeDislocation((-d0 / 2, 0.0), beta_b, core_radius=core)]
    plate = FvKPlate(geometry, material, pair, foundation=foundation,
                     options_prefix=f"unbinding_{len(paths)}_")
    path = relax_defects(plate, [0, 1], mobility=mobility, max_step=max_step, steps=steps,
                         tol=1e-8, solve=lambda p, st: p.solve(st, snes_options=SNES))
    xa, xb = path.positions(0), path.positions(1)
    d = xa[:, 0] - xb[:, 0]
    force = np.array([row["Fx0"] for row in path.rows])
    pi = np.array([row["pi"] for row in path.rows])
    bump = GaussianBump(alpha * s, s)
    ref_force = dipole_force(d, b, E, bump, core_radius=core)
    ref_energy = dipole_energy(d, b, E, bump, core_radius=core)
    flat = np.abs(dipole_force(d, b, E, GaussianBump(0.0, s), core_radius=core))
    paths[alpha] = (d, force, pi - pi[0], ref_energy - ref_energy[0])
    rows[str(alpha)] = {
        "alpha": alpha, "reason": path.reason, "steps": len(path.rows) - 1,
        "separations": d.tolist(), "forces": force.tolist(), "theory_forces": ref_force.tolist(),
        "max_force_diff": float(np.max(np.abs(force - ref_force) / flat)),
        "pi_change": float(pi[-1] - pi[0]), "theory_change": float(ref_energy[-1] - ref_energy[0]),
        "max_energy_diff": float(np.max(np.abs((pi - pi[0]) - (ref_energy - ref_energy[0])))),
        "theory_zeros": zeros[alpha], "max_abs_y": float(np.abs(np.r_[xa[:, 1], xb[:, 1]]).max())}
    say(f"alpha = {alpha}: d {d[0]:.3f} -> {d[-1]:.3f} in {len(path.rows) - 1} steps "
        f"({path.reason}); force within {rows[str(alpha)]['max_force_diff']:.2%} of |F_0| of "
        f"the theory; Pi changed by {pi[-1] - pi[0]:.4e} (theory "
        f"{ref_energy[-1] - ref_energy[0]:.4e})")
    last = path.state

# %% [markdown]
# What it shows (h = 0.06, serial, about 1 min): with cores of r_c = 0.015 the theory's critical
# aspect ratio is alpha_c = 0.1792 (b = 0.005, s = 0.25; 0.1785 for Dirac dislocations), the
# double zero of the force at d* = 0.323. Below it (alpha = 0.14) the pair attracts at every
# separation: from d = 0.30 it closes to 0.178 in 3 steps, where the annuli of the two
# forces meet (the "collision" event); Pi fell by 1.6462e-6, the theory's E(d) by 1.6479e-6.
# Above it (alpha = 0.22) the theory's force vanishes at d = 0.158 (the barrier) and 0.456
# (the bound state): from 0.30 the pair separates and converges in 7 steps to d = 0.4563;
# Pi -8.507e-7 against -8.361e-7 (1.7 %). The forces at the steps are within 2.5 % of the
# flat pair's |F_0| of the theory (the annuli, 0.06 to 0.18, are 3-4 cells wide; the Dirac
# check in tests/test_unbinding.py is within 1 %).
#
# ## Output
# The force and the energy against the separation (the package's points on the theory's
# lines) and the separations along the paths, with a summary.

# %%
summary = {"name": "demo_dipole_unbinding", "h": h, "ranks": comm.size, "k": k, "width": s,
           "burgers": b, "core_radius": core, "alpha_c": crit.alpha,
           "critical_separation": crit.separation, "paths": rows,
           "final": cases.state_summary(last), "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1, ax2) = plt.subplots(1, 3, figsize=(15, 4.6))
    unit = E * b**2 / np.pi  # the flat pair's force is -unit / d in an infinite sheet
    at_crit = dipole_force(grid, b, E, GaussianBump(crit.alpha * s, s), core_radius=core)
    ax0.plot(grid, at_crit / unit, "--", color="grey", lw=1, label="alpha_c: theory")
    for alpha, colour in zip(alphas, ("k", "C3"), strict=True):
        d, force, pi, ref = paths[alpha]
        label = f"alpha = {alpha} ({'above' if alpha > crit.alpha else 'below'} alpha_c)"
        ax0.plot(grid, theory[alpha] / unit, "-", color=colour, lw=1, label=f"{label}: theory")
        ax0.plot(d, force / unit, "o", color=colour, ms=4, label="package (relaxation steps)")
        fine = np.linspace(d.min(), d.max(), 100) if np.ptp(d) > 0 else d
        e_line = dipole_energy(fine, b, E, GaussianBump(alpha * s, s), core_radius=core)
        e0 = dipole_energy([d[0]], b, E, GaussianBump(alpha * s, s), core_radius=core)[0]
        ax1.plot(fine, e_line - e0, "-", color=colour, lw=1, label=f"{label}: theory")
        ax1.plot(d, pi, "o", color=colour, ms=4, label="package Pi - Pi(start)")
        ax2.plot(np.arange(len(d)), d, "o-", color=colour, ms=4, label=label)
        for z in zeros[alpha]:
            ax2.axhline(z, color=colour, ls=":", lw=1)
    ax0.axhline(0.0, color="grey", lw=0.5)
    ax0.axvline(crit.separation, color="grey", ls="--", lw=0.8)
    ax0.set_xlabel("separation d")
    ax0.set_ylabel("force on the dislocation at +d/2 / (E b^2 / pi)  (> 0: apart)")
    ax0.set_ylim(-8, 4)
    ax0.set_title(f"alpha_c = {crit.alpha:.3f} (tangency at d* = {crit.separation:.3f})")
    ax1.set_xlabel("separation d")
    ax1.set_ylabel("energy change")
    ax1.set_title("energy along the paths")
    ax2.set_xlabel("relaxation step")
    ax2.set_ylabel("separation d (dotted: the theory's zeros of F)")
    ax2.set_title("the paths")
    for ax in (ax0, ax1, ax2):
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(output / "dipole_unbinding.png", dpi=120)
    plt.close(fig)
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
