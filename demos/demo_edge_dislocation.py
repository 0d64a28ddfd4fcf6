# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # An edge dislocation buckles a free plate (the paper's Figure "edge1")
#
# This demo shows how to
#
# * build the paper's 2 x 2 plate with a named point at its centre (refined around it),
# * put an edge dislocation there and pin three corners,
# * see that the flat state is unstable (the Hessian's inertia) and find its buckling modes,
# * follow an unstable mode down to a stable buckled equilibrium,
# * write a JSON summary, the fields for ParaView and a picture like the paper's figure.
#
# ## The problem
#
# An edge dislocation whose line pierces the plate at the centre ``o``, Burgers vector
# ``b e_1``, is the point source ``J^a = b delta^a_1 delta_o`` of the first Föppl–von
# Kármán equation (the paper's eq. 4.5; docs/theory.md):
#
# $$ \frac{1}{E}\Delta^2\Phi + \frac12[w,w] = 2 e_{ab} J^a_{,b}, \qquad
#    D\Delta^2 w - [w,\Phi] = 0, $$
#
# with free edges (``Phi = d_n Phi = 0``, no moment, no shear force). ``w = 0`` solves it for
# every ``b``; above a critical ``b`` (the paper: "around 0.02"; measured here: 0.01464,
# mesh-converged, see docs/CONTINUATION.md) that flat state is unstable and the plate buckles.
# In the mixed functional ``Pi(w, Phi)`` the dislocation is the term
# ``-2b d_2 Phi(o)``; the Hessian is a saddle (negative in ``Phi``), and the number of
# unstable directions of ``w`` is its count of negative eigenvalues minus the number of free
# ``Phi`` dofs (MUMPS LDL^T inertia).

# %%
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.defects import EdgeDislocation
from fvk_dolfinx.geometry import paper_plate
from fvk_dolfinx.io import demo_parser, write_fields, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters
# Units as in the paper: lengths in l, forces in f.

# %%
E = 40.0  # 2D Young's modulus [f/l]
D = 0.01  # bending modulus [f l]
nu = 0.3  # Poisson ratio [-] (the paper does not state it)
b = 0.025  # Burgers vector length [l], along X
h = 0.1  # mesh size [l]
h_core = 0.03  # mesh size within 0.3 l of the dislocation [l]
amplitude = 0.05  # size of the perturbations along the buckling modes [l]
pins = ("bottom_left", "bottom_right", "top_left")  # three corners, as in the paper

parser = demo_parser(__file__, h, __doc__)
args = parser.parse_args()
h, output = args.h, args.output
h_core = min(h_core, h)
comm = MPI.COMM_WORLD
t_start = time.perf_counter()

say = rank0_print(comm)


# %% [markdown]
# ## Geometry, material, defect
# `paper_plate` names the centre and the four corners; the dislocation sits on the named
# point "centre" (a mesh vertex).

# %%
geometry = paper_plate(comm, "centre_point", h=h, refine={"centre": (h_core, 0.3)})
plate = FvKPlate(geometry, Material(E, D, nu), [EdgeDislocation("centre", (b, 0.0))],
                 pins=pins)
say(f"{plate.W.dofmap.index_map.size_global} dofs on {comm.size} rank(s), h = {h:g}")

# %% [markdown]
# ## The flat state and its buckling modes
# Newton from ``w = Phi = 0`` converges to the flat state (``Phi`` is the dislocation's
# stress). Its unstable directions are the negative eigenvalues of the ``w``-block of the
# Hessian: `cases.buckling_modes` computes them with SLEPc (shift-and-invert at 0).

# %%
flat = plate.solve()
modes = cases.buckling_modes(plate, flat, nev=4)
say(f"flat state: {flat.stability} unstable direction(s); lowest eigenvalues of J_ww: "
    + ", ".join(f"{v:.3e}" for v, _ in modes))

# %% [markdown]
# ## Down to a stable buckled state
# `cases.find_stable_state` perturbs an unstable state along each of its unstable modes
# (both signs unless the problem is symmetric under ``w -> -w`` and the state is flat),
# runs Newton, and keeps the stable result of lowest ``Pi`` (or goes on from the least
# unstable one). A bare Gaussian bump is not enough here: at ``b = 0.025`` it can land on an
# unstable stationary point.

# %%
state, info = cases.find_stable_state(plate, amplitude=amplitude, log=say)
summary = cases.state_summary(state)
say(f"buckled state: max|w| = {summary['max_abs_w']:.4g}, unstable directions "
    f"{summary['stability']}, Pi = {summary['pi']:.6g} (flat: {flat.energies()['pi']:.6g})")

# %% [markdown]
# ## Output
# A JSON summary, ``w, Phi`` and the stresses for ParaView (VTX), and the paper-style
# figure: the warped surface and the maps of ``sigma_11, sigma_22, sigma_12``.

# %%
summary.update(name="demo_edge_dislocation", b=b, h=h, ranks=comm.size,
               flat_stability=info["flat_stability"], search=info,
               wall_time=time.perf_counter() - t_start)
write_json(comm, summary, output / "summary.json")
write_fields(state, output / "edge1")
try:
    from fvk_dolfinx import plotting

    plotting.plot_figure(state, output / "edge1.png", title=f"edge dislocation, b = {b:g}")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")
say(f"wrote {output} in {time.perf_counter() - t_start:.1f} s")
