# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # The energy of a defect against the sheet size: how buckling screens it
#
# This demo shows how to
#
# * give a point defect a finite core (``core_radius``), so that its energies converge under
#   mesh refinement and mean something,
# * check a flat energy against its closed form (docs/derivations/cores.md),
# * compute the energy of an edge dislocation in square sheets of growing side L, flat and
#   buckled, and see the buckled one grow more slowly with ln L,
# * find where a wedge disclination's flat state buckles, as a sheet size ``E L^2 / D``.
#
# ## The problem
#
# A Dirac dislocation's stretching energy grows like ``ln(1/h)`` on a mesh of size h. With a
# Gaussian core of radius ``r_c`` (``J = b m g_rc``) the flat energy in a disc of radius R is
#
# $$ U = \frac{E c^2}{8\pi}\Big[\ln\frac{R}{r_c} + \frac{\gamma - \ln 2}{2} - 1
#        + 2\frac{r_c^2}{R^2} - \frac{r_c^4}{R^4}\Big], \qquad c = 2b, $$
#
# so it grows like ``(E c^2/8pi) ln R`` with the sheet. A buckled sheet relieves part of the
# stress by bending (Seung and Nelson, Phys. Rev. A 38, 1005 (1988)): the buckled energy still
# grows with the size, more slowly. A wedge disclination's flat energy grows like
# ``E Om^2 R^2 / 32 pi``; buckled into a cone or a saddle, it grows like ``D ln R``.

# %%
import math
import time
import warnings

from mpi4py import MPI

from fvk_dolfinx.analysis.buckling import buckled_state, critical_strength
from fvk_dolfinx.defects import (
    EdgeDislocation,
    WedgeDisclination,
    core_refinement,
    cored_dislocation_energy,
)
from fvk_dolfinx.geometry import disc, rectangle
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters
# Units as in the paper: lengths in l, forces in f. The paper's plate is L = 2.

# %%
E = 40.0  # 2D Young's modulus [f/l]
D = 0.01  # bending modulus [f l]
nu = 0.3  # Poisson ratio [-]
b = 0.025  # Burgers vector length [l], along X
r_c = 0.05  # core radius [l] (about the lattice spacing; the mesh is refined to r_c/4)
sizes = (1.0, 2.0, 4.0)  # sheet sides L [l]
h_over_L = 1 / 12  # mesh size far from the core, relative to L

parser = demo_parser(__file__, 0.1, __doc__)
parser.add_argument("--sizes", type=float, nargs="+", default=list(sizes))
args = parser.parse_args()
sizes, output = tuple(args.sizes), args.output
comm = MPI.COMM_WORLD
say = rank0_print(comm)
t_start = time.perf_counter()
warnings.simplefilter("ignore")  # coarse far-field meshes; the cores are resolved
pins3 = ["bottom_left", "bottom_right", "top_left"]
corners = {"bottom_left": (0, 0), "bottom_right": (1, 0), "top_right": (1, 1), "top_left": (0, 1)}


def square(L, defect):
    """The L x L sheet, the defect at the centre, refined around its core."""
    points = {"centre": (L / 2, L / 2)} | {k: (L * x, L * y) for k, (x, y) in corners.items()}
    return rectangle(comm, size=(L, L), h=h_over_L * L, points=points,
                     refine=core_refinement([defect]))


# %% [markdown]
# ## A flat cored dislocation against its closed form
# On a disc (w clamped here: it stays 0 and decouples; Phi is free), P3.

# %%
d = EdgeDislocation("o", (b, 0.0), core_radius=r_c)
geo = disc(comm, radius=1.0, h=0.1, points={"o": (0.0, 0.0)}, refine=core_refinement([d]))
plate = FvKPlate(geo, Material(E, D, nu), [d], edges={"boundary": "clamped"}, degree=3)
U_disc = plate.solve().energies()["stretching"]
U_exact = cored_dislocation_energy(E, b, 1.0, r_c)
say(f"flat disc R = 1: U = {U_disc:.6g}, closed form {U_exact:.6g} "
    f"(relative error {U_disc / U_exact - 1:.1e})")

# %% [markdown]
# ## The edge dislocation against the sheet size, flat and buckled
# The strength parameter is b (unit Burgers vector): `critical_strength` gives the critical
# b of the flat state, and `buckled_state` starts Newton along its buckling mode.

# %%
reference = E * (2 * b) ** 2 / (8 * math.pi)
rows = []
for L in sizes:
    defect = EdgeDislocation("centre", (1.0, 0.0), core_radius=r_c)
    plate = FvKPlate(square(L, defect), Material(E, D, nu), [defect], pins=pins3, strength=b)
    flat_state = plate.solve()
    flat = flat_state.energies()
    buckling = critical_strength(plate)
    b_c = buckling.lam
    # below b_c the flat state is the stable one; above it, Newton along the buckling mode
    state = (buckled_state(plate, b, buckling, signs=(1,), log=lambda m: None)[0]
             if b_c < b else flat_state)
    e = state.energies()
    rows.append({"L": L, "E_L2_over_D": E * L**2 / D, "b_c": b_c,
                 "flat": flat["stretching"], "buckled": e["bending"] + e["stretching"],
                 "bending": e["bending"], "stretching": e["stretching"],
                 "max_abs_w": state.max_abs_deflection(), "stability": state.stability})
    say(f"L = {L:g}: b_c = {b_c:.4g}; flat U = {flat['stretching']:.5g}, buckled U = "
        f"{rows[-1]['buckled']:.5g} (bending {e['bending']:.4g}), max|w| = "
        f"{rows[-1]['max_abs_w']:.3g}, unstable directions {state.stability}")
for r0, r1 in zip(rows, rows[1:]):
    dlnL = math.log(r1["L"] / r0["L"])
    r1["slope_flat"] = (r1["flat"] - r0["flat"]) / dlnL / reference
    r1["slope_buckled"] = (r1["buckled"] - r0["buckled"]) / dlnL / reference
    say(f"L {r0['L']:g} -> {r1['L']:g}: dU/dlnL / (E c^2/8pi) = {r1['slope_flat']:.3f} flat, "
        f"{r1['slope_buckled']:.3f} buckled")

# %% [markdown]
# ## Where a disclination buckles
# The flat state of a unit-angle disclination buckles at a strength lam_c with
# ``lam_c E L^2 / D`` independent of L: the angle pi/3 buckles once ``E L^2/D`` exceeds it.

# %%
thresholds = {}
for s, shape in ((1, "saddle"), (-1, "cone")):
    defect = WedgeDisclination("centre", math.pi / 3, core_radius=r_c)
    L = sizes[0]
    plate = FvKPlate(square(L, defect), Material(E, D, nu), [defect], pins=list(corners))
    lam_c = critical_strength(plate, sign=s).lam
    thresholds[shape] = abs(lam_c) * E * L**2 / D
    say(f"s = {s:+d} ({shape}): buckles for E L^2/D > {thresholds[shape]:.4g}, i.e. L > "
        f"{math.sqrt(thresholds[shape] * D / E):.3g} l")

# %%
write_json(comm, {"flat_disc": {"U": U_disc, "closed_form": U_exact},
                  "reference_slope": reference, "dislocation": rows,
                  "disclination_thresholds_EL2_over_D": thresholds,
                  "wall_time": time.perf_counter() - t_start}, output / "summary.json")
say(f"done in {time.perf_counter() - t_start:.1f} s; summary in {output / 'summary.json'}")
