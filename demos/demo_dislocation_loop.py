# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A dislocation loop: flat inside, bent about the loop (the paper's Figure "edge4")
#
# This demo shows how to
#
# * put an edge dislocation loop on a closed curve of the mesh (a circle of unit diameter
#   about the centre), and
# * check that the plate bends about the loop while staying flat inside it.
#
# ## The problem
#
# With polar coordinates ``(r, theta)`` about the centre and the paper's
# ``e_theta = sin(theta) e_1 - cos(theta) e_2``, the loop ``C`` carries
# ``alpha = b delta_C e_theta (x) e_r``, i.e. ``alpha^{12} = b delta_C sin^2 theta`` and
# ``alpha^{21} = -b delta_C cos^2 theta``, and the equations become (the paper's
# eq. 4.11)
#
# $$ \frac1E \Delta^2\Phi + \frac12[w,w] = 0, \qquad
#    D\Delta^2 w - [w,\Phi] = 2 D b\, \Delta\delta_C : $$
#
# a slope jump ``2b`` outward across ``C``. Inside the loop nothing drives a deformation:
# the disc stays flat (a rigid tilt at most) and the plate bends about the loop outside it,
# with small stresses spread over the plate (the paper: about two orders smaller than for
# the crossed lines).

# %%
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.defects import DislocationLoop
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.io import demo_parser, write_fields, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters (units l, f as in the paper)

# %%
E = 40.0  # 2D Young's modulus [f/l]
D = 0.01  # bending modulus [f l]
nu = 0.3  # Poisson ratio [-]
b = 0.0005  # Burgers vector length [l]: the paper's 2b = 0.001
h = 0.1  # mesh size [l]
pins = ("bottom_left", "bottom_right", "top_left")

parser = demo_parser(__file__, h, __doc__)
args = parser.parse_args()
h, output = args.h, args.output
comm = MPI.COMM_WORLD
t_start = time.perf_counter()

say = rank0_print(comm)


# %% [markdown]
# ## Geometry and defect
# The paper plate "loop" embeds the circle "loop" and names the disc it bounds "inside".

# %%
geometry = paper_plate(comm, "loop", h=h)
plate = FvKPlate(geometry, Material(E, D, nu), [DislocationLoop("loop", b)], pins=pins)

# %% [markdown]
# ## Solve and measure
# ``w_spread["inside"]`` is the RMS deviation of w from its mean inside the loop: flat
# means small compared with the fold's height ``b * (plate size)``.

# %%
state, info = cases.find_stable_state(plate, log=say)
summary = cases.state_summary(state)
say(f"slope jump across the loop: {summary['slope_jumps']['loop']:.6g} (2b = {2 * b:g}); "
    f"RMS of w - mean inside the loop: {summary['w_spread']['inside']:.3g}, outside: "
    f"{summary['w_spread']['bulk']:.3g}; max|sigma| = {max(summary['max_abs_sigma'].values()):.3g}")

# %% [markdown]
# ## Output

# %%
summary.update(name="demo_dislocation_loop", b=b, h=h, ranks=comm.size, search=info,
               wall_time=time.perf_counter() - t_start)
write_json(comm, summary, output / "summary.json")
write_fields(state, output / "edge4")
try:
    from fvk_dolfinx import plotting

    plotting.plot_figure(state, output / "edge4.png",
                         title=f"dislocation loop, unit diameter, 2b = {2 * b:g}")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
