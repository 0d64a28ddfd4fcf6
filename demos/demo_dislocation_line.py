# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A dislocation line folds a plate (the paper's Figure "edge2")
#
# This demo shows how to
#
# * put an in-plane edge dislocation line on a curve of the mesh (the line Y = 1),
# * solve for the fold it makes, and
# * measure the slope jump across the line and the (negligible) stresses.
#
# ## The problem
#
# An in-plane edge dislocation line ``L`` with tangent ``t = e_1`` and Burgers vector
# ``b e_2`` has density ``alpha^{12} = b delta_L`` (the paper's Section "isoldesl"). It acts
# as a plastic curvature ``Lambda^p = 2b delta_L e_2 (x) e_2``: the second Föppl–von Kármán
# equation becomes
#
# $$ \frac1E \Delta^2\Phi + \frac12[w,w] = 0, \qquad
#    D\Delta^2 w - [w,\Phi] = 2 D b\, \Delta\delta_L , $$
#
# whose solution is the fold ``w = b |y - 1|`` (plus a rigid motion), stress free: the slope
# ``d_y w`` jumps by ``2b`` across ``L``, whatever ``E`` and ``D``. In the C0 interior
# penalty method the fold is the prescribed jump ``[[d_n w]] = 2b`` in the facet terms on
# ``L`` (docs/theory.md, 'How each defect enters').

# %%
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.defects import DislocationLine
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
# The paper plate "line_y1" embeds the curve "line_y1" (Y = 1) in the mesh.

# %%
geometry = paper_plate(comm, "line_y1", h=h)
line = DislocationLine("line_y1", burgers=(0.0, b), tangent=(1.0, 0.0))
plate = FvKPlate(geometry, Material(E, D, nu), [line], pins=pins)

# %% [markdown]
# ## Solve and measure
# The fold breaks the symmetry ``w -> -w``: Newton from ``w = 0`` goes straight to it.

# %%
state, info = cases.find_stable_state(plate, log=say)
summary = cases.state_summary(state)
jump = summary["slope_jumps"]["line_y1"]
say(f"slope jump across Y = 1: {jump:.6g} (2b = {2 * b:g}); max|sigma| = "
    f"{max(summary['max_abs_sigma'].values()):.3g}; stretching energy "
    f"{summary['stretching']:.3g}, bending energy {summary['bending']:.3g}")

# %% [markdown]
# ## Output

# %%
summary.update(name="demo_dislocation_line", b=b, h=h, ranks=comm.size, search=info,
               wall_time=time.perf_counter() - t_start)
write_json(comm, summary, output / "summary.json")
write_fields(state, output / "edge2")
try:
    from fvk_dolfinx import plotting

    plotting.plot_figure(state, output / "edge2.png",
                         title=f"dislocation line Y = 1, 2b = {2 * b:g}")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
