# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Wedge disclinations coupled with isotropic growth (the paper's Figures "disclgrowth1/2")
#
# This demo shows how to
#
# * combine a wedge disclination at the centre with uniform stretching growth ``Lap Q`` and
#   bending growth ``Lap P``,
# * reach the buckled shapes of sources far above their buckling threshold (Newton from
#   typical shapes - saddle, cone, cap - with the Airy function at zero, keeping the stable
#   state of lowest energy; small perturbations of the flat, strongly compressed state lead
#   Newton to unstable stationary points instead),
# * compare 22 cases through their summaries, and
# * lay out the shapes as the paper's two figures, in two contact sheets.
#
# ## The problem
#
# Without dislocations and with a flat reference (the paper's eq. 5.6):
#
# $$ \frac1E \Delta^2\Phi + \frac12[w,w] = -\Theta - \Delta Q, \qquad
#    D\Delta^2 w - [w,\Phi] = -D(1+\nu)\Delta P , $$
#
# with ``Theta = s (pi/3) delta_o`` at the centre and constant ``Lap Q``, ``Lap P`` in
# ``{0, +pi/3, -pi/3}``, free edges and the four corners pinned. ``s = 1`` (a negative
# disclination) gives a saddle, ``s = -1`` a cone; ``Lap Q`` alone gives roughly constant
# Gaussian curvature ``-Lap Q``; ``Lap P`` is a uniform transverse load that fixes the sign of
# ``w``. With ``Lap P = 0`` both ``w`` and ``-w`` solve.
#
# Figure disclgrowth1 (a–f): each source alone. Figure disclgrowth2 (a–p): ``s = 1`` (a–h)
# and ``s = -1`` (i–p) with, in order, ``(Lap Q, Lap P)`` = ``(+,0), (-,0), (0,+), (0,-),
# (+,+), (-,-), (+,-), (-,+)`` (in units of pi/3).

# %%
import math
import os
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.defects import BendingGrowth, StretchingGrowth, WedgeDisclination
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters (units l, f as in the paper)

# %%
E = 40.0  # 2D Young's modulus [f/l]
D = 0.01  # bending modulus [f l]
nu = 0.3  # Poisson ratio [-]
unit = math.pi / 3  # strength unit of Theta [-], Lap Q [1/l^2] and Lap P [1/l^3]
h = 0.1  # mesh size [l]
h_core = 0.05  # mesh size within 0.3 l of the disclination [l]
amplitude = 0.5  # height of the initial shapes [l] (about the expected deflection)
pins = ("bottom_left", "bottom_right", "top_right", "top_left")  # four corners (the paper)

SINGLE = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
COUPLED = [(s, q, p) for s in (1, -1)
           for q, p in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1))]
FIGURES = {"disclgrowth1": SINGLE, "disclgrowth2": COUPLED}

parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--figures", default=os.environ.get("FVK_DEMO_FIGURES",
                                                        "disclgrowth1,disclgrowth2"),
                    help="comma-separated: disclgrowth1, disclgrowth2")
args = parser.parse_args()
h, output = args.h, args.output
h_core = min(h_core, h)
figures = [f.strip() for f in args.figures.split(",") if f.strip()]
comm = MPI.COMM_WORLD
t_start = time.perf_counter()

say = rank0_print(comm)


def caption(s: int, q: int, p: int) -> str:
    def v(k):
        return {1: "pi/3", -1: "-pi/3", 0: "0"}[k]

    return f"s={s}, LapQ={v(q)}, LapP={v(p)}"


# %% [markdown]
# ## One case
# A plate per case (the mesh is shared); `find_stable_state(initial="shapes")` tries the
# shapes, then descends along unstable modes if none of them gave a stable state.

# %%
geometry = paper_plate(comm, "centre_point", h=h, refine={"centre": (h_core, 0.3)})


def solve_case(s: int, q: int, p: int):
    defects = []
    if s:
        defects.append(WedgeDisclination("centre", s * unit))
    if q:
        defects.append(StretchingGrowth(q * unit))
    if p:
        defects.append(BendingGrowth(p * unit))
    plate = FvKPlate(geometry, Material(E, D, nu), defects, pins=pins)
    state, info = cases.find_stable_state(plate, initial="shapes", amplitude=amplitude,
                                          rounds=2)
    return state, info


# %% [markdown]
# ## All cases, summaries and contact sheets

# %%
results: dict[str, dict] = {}
sheets: dict[str, list] = {}
for figure in figures:
    panels = []
    for i, (s, q, p) in enumerate(FIGURES[figure]):
        label = f"{figure}_{'abcdefghijklmnop'[i]}"
        t = time.perf_counter()
        state, info = solve_case(s, q, p)
        numbers = cases.state_summary(state)
        numbers.update(s=s, laplacian_Q=q * unit, laplacian_P=p * unit, search=info,
                       wall_time=time.perf_counter() - t)
        results[label] = numbers
        say(f"{label} ({caption(s, q, p)}): max|w| = {numbers['max_abs_w']:.4g}, w(centre) = "
            f"{numbers['points']['centre']:+.4g}, K near the centre = "
            f"{numbers['gaussian_curvature_near']['centre']:+.3g}, unstable directions "
            f"{numbers['stability']}, {numbers['wall_time']:.1f} s")
        try:
            from fvk_dolfinx import plotting

            panels.append((plotting.surface_data(state), f"({'abcdefghijklmnop'[i]}) "
                           + caption(s, q, p)))
        except ImportError:
            pass
    sheets[figure] = panels

write_json(comm, {"h": h, "ranks": comm.size, "cases": results,
                  "wall_time": time.perf_counter() - t_start}, output / "summary.json")

# %% [markdown]
# The two figures: 2 x 3 panels for the single sources, 4 x 4 for the coupled cases; one warp
# factor and one colour range per sheet, so that sizes compare (enhancement, screening).

# %%
try:
    from fvk_dolfinx import plotting

    for figure, panels in sheets.items():
        ncols = 3 if figure == "disclgrowth1" else 4
        plotting.contact_sheet(panels, output / f"{figure}.png", ncols=ncols,
                               title=f"Figure {figure}: w", comm=comm)
except plotting.NoDisplayError as e:
    say(f"no pictures: {e}")
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
