# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A sheet on a curved substrate wrinkles under compression
#
# This demo shows how to
#
# * put a sheet on an elastic (Winkler) foundation whose substrate has a bump
#   (`Foundation(k, shape)`, the shape an expression of x and y),
# * compress it with a uniform far-field membrane stress on its edges
#   (`MembraneLoad.uniaxial(-1)`: the strength lam is the compression),
# * find the wrinkling threshold of the flat substrate with the buckling eigenproblem,
# * follow the sheet on the curved substrate as the compression approaches it: wrinkles of
#   the foundation's wavelength grow out of the bump.
#
# ## The problem
#
# A strip ``0 < x < L``, ``0 < y < b``, simply supported at its ends, free along its sides,
# lies on a foundation of stiffness k with the substrate ``f`` a Gaussian bump of height A
# (docs/theory.md, "Elastic foundation" and "Applied membrane loads"):
#
# $$ D\Delta^2 w - [w,\Phi] + k(w - f) = 0, \qquad
#    \frac1E\Delta^2\Phi + \frac12[w,w] = 0, \qquad
#    \Phi = \lambda\Phi^{ff},\ \partial_n\Phi = \lambda\partial_n\Phi^{ff}
#    \text{ on the edges}, $$
#
# with ``Phi_ff = -y^2/2`` (``sigma_11 = -lam``). On a flat substrate a compressed strip
# wrinkles at ``N_c = 2 sqrt(k D)`` with the wavelength ``2 pi (D/k)^(1/4)``. On the curved
# one there is no flat state: the bump is an imperfection, and the sheet's response to it,
# a beam-on-foundation wave ``exp(-kappa |x|) cos(q x)`` with ``q^2 - kappa^2 = N/(2D)``,
# ``q^2 + kappa^2 = sqrt(k/D)``, spreads further and further as ``N -> N_c`` (kappa -> 0).

# %%
import math
import time

from mpi4py import MPI

import numpy as np

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.buckling import critical_strength
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import rectangle
from fvk_dolfinx.io import demo_parser, write_fields, write_json
from fvk_dolfinx.loads import MembraneLoad
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.state import evaluate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E = 100.0  # 2D Young's modulus [f/l]
D = 0.5  # bending modulus [f l]
nu = 0.0  # Poisson ratio [-]: 0, so that the free sides do not bend anticlastically and the
#           strip wrinkles like a beam on a foundation (the closed forms above)
k = 8.0  # foundation stiffness [f/l^3]: N_c = 2 sqrt(k D) = 4, wavelength pi
L, b = 4 * math.pi, 1.5  # the strip [l]
A, s = 0.02, 0.4  # the bump: height and width [l]
bump = f"{A} * exp(-((x - {L / 2})**2 + (y - {b / 2})**2) / {s}**2)"
fractions = (0.0, 0.5, 0.8, 0.9, 0.95)  # the compression, as fractions of N_c
h = 0.15  # mesh size [l]

parser = demo_parser(__file__, h, __doc__)
args = parser.parse_args()
h, output = args.h, args.output
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)

# %% [markdown]
# ## The flat substrate's wrinkling threshold
# The foundation over the whole strip holds w's rigid modes: no pins. The buckling
# eigenproblem of the flat state sees the foundation in the Hessian (``K_b`` gains ``k`` times
# the mass matrix) and the load in the flat stress.

# %%
geometry = rectangle(comm, size=(L, b), h=h)
material = Material(E, D, nu)
ends = {"left": "simply_supported", "right": "simply_supported"}
load = MembraneLoad.uniaxial(-1.0)
flat_plate = FvKPlate(geometry, material, edges=ends, foundation=Foundation(k),
                      membrane_load=load, options_prefix="flat_")
buckling = critical_strength(flat_plate)
N_c = buckling.lam
say(f"wrinkling threshold of the flat substrate: N_c = {N_c:.5g} "
    f"(2 sqrt(k D) = {2 * math.sqrt(k * D):.5g})")

# %% [markdown]
# ## On the bump, as the compression grows
# Each Newton solve starts from the previous state. Along the centre line the wrinkles'
# wavelength is measured from the zeros of ``w`` away from the bump.

# %%
plate = FvKPlate(geometry, material, edges=ends, foundation=Foundation(k, bump),
                 membrane_load=load)
x = np.linspace(0.02, L - 0.02, 1201)
centre_line = np.column_stack([x, np.full_like(x, b / 2)])
profiles, rows = {}, []
state = None
for fraction in fractions:
    plate.lam = fraction * N_c
    state = plate.solve(state)
    w = evaluate(state.deflection, centre_line)
    far = np.abs(x - L / 2) > 3 * s
    crossings = np.flatnonzero(np.diff(np.sign(w)) != 0)
    crossings = crossings[far[crossings]]
    zeros = x[crossings] - w[crossings] * (x[crossings + 1] - x[crossings]) \
        / (w[crossings + 1] - w[crossings])
    gaps = np.diff(zeros)
    wavelength = 2 * float(np.median(gaps[gaps < L / 4])) if len(gaps) else float("nan")
    N = plate.lam
    q = math.sqrt(0.5 * (math.sqrt(k / D) + N / (2 * D)))  # the beam's response wavenumber
    rows.append({"fraction": fraction, "lam": N, "stability": state.stability,
                 "max_abs_w_far": float(np.max(np.abs(w[far]))),
                 "wavelength": wavelength, "beam_wavelength": 2 * math.pi / q})
    profiles[fraction] = w
    say(f"N = {N:.4g} ({fraction:.2f} N_c): max|w| away from the bump "
        f"{rows[-1]['max_abs_w_far']:.3e}, wavelength {wavelength:.4g} (beam on a "
        f"foundation: {2 * math.pi / q:.4g}), unstable directions {state.stability}")

# %% [markdown]
# What it shows (h = 0.15, serial): the flat substrate's threshold is N_c = 4.012 (the
# closed form 4). On the bump the sheet stays stable; away from it the wrinkles grow from
# 9e-4 at 0.5 N_c to 1.0e-2 at 0.95 N_c, and their wavelength falls from 3.58 to 3.36 towards
# the threshold's pi (the beam on a foundation, whose wave the 2D bump only approximates:
# 3.63 and 3.18). Above N_c a load-controlled strip has no bounded wrinkled state on a linear
# foundation (the cylindrical mode does not stretch the sheet): the path ends at the threshold.
#
# ## Output
# The centre-line profiles, the warped sheet at the largest compression, the fields and a
# summary.

# %%
summary = {"name": "demo_substrate_wrinkling", "h": h, "ranks": comm.size, "N_c": N_c,
           "N_c_closed_form": 2 * math.sqrt(k * D),
           "wavelength_closed_form": 2 * math.pi * (D / k) ** 0.25, "steps": rows,
           "final": cases.state_summary(state), "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
write_fields(state, output / "substrate")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4))
    f = A * np.exp(-((x - L / 2) ** 2) / s**2)
    ax.plot(x, f, "k--", lw=1, label="substrate f")
    for fraction, w in profiles.items():
        ax.plot(x, w, lw=1.2, label=f"w at N = {fraction:.2f} N_c")
    ax.set_xlabel("x")
    ax.set_ylabel("w on y = b/2")
    ax.set_title("a compressed sheet on a bump: wrinkles grow as N -> N_c")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(output / "profiles.png", dpi=120)
try:
    from fvk_dolfinx import plotting

    plotting.plot_deflection(state, output / "substrate_w.png", warp=50.0,
                             title=f"sheet on a bump at N = {fractions[-1]:.2f} N_c")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
