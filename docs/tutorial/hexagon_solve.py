# ---
# jupytext:
#   formats: py:percent
# ---

# %% [markdown]
# # Tutorial, step 2: the same problem in Python
#
# Reads the mesh of `hexagon_mesh.py` with `from_gmsh` (the physical-group names become the
# geometry's names), puts the two defects of `hexagon.toml` on it and looks for a stable
# equilibrium. Run: `python3 docs/tutorial/hexagon_solve.py --mesh DIR/hexagon.msh --output DIR`.

# %%
import argparse
import math
import pathlib

from mpi4py import MPI

from fvk_dolfinx import DislocationLine, FvKPlate, Material, WedgeDisclination, from_gmsh
from fvk_dolfinx.cases import find_stable_state, state_summary
from fvk_dolfinx.io import write_json
from fvk_dolfinx.utils import rank0_print

parser = argparse.ArgumentParser(description="solve the tutorial's hexagonal plate")
parser.add_argument("--mesh", type=pathlib.Path, default=pathlib.Path("hexagon.msh"))
parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("."))
args = parser.parse_args()
comm = MPI.COMM_WORLD
say = rank0_print(comm)

# %% [markdown]
# ## Geometry and defects
# `require` makes a missing name an error before any solving.

# %%
geometry = from_gmsh(comm, str(args.mesh), require=["centre", "crease", "c0", "c2", "c4"])
say(f"points {sorted(geometry.points)}, curves {sorted(geometry.curves)}, "
    f"edges {sorted(geometry.edges)}")
defects = [
    WedgeDisclination("centre", angle=-math.pi / 3),  # s = -1: a cone
    DislocationLine("crease", burgers=(0.0, 0.01), tangent=(1.0, 0.0)),  # slope jump 0.02
]
plate = FvKPlate(geometry, Material(E=40.0, D=0.01, nu=0.3), defects, pins=["c0", "c2", "c4"])

# %% [markdown]
# ## A stable equilibrium
# The disclination is far above its buckling threshold: the nearly flat state (the crease, a
# bending source, tilts it a little) has many unstable directions, and small perturbations of
# it lead Newton back to unstable stationary points. So Newton starts from typical buckled
# shapes about the centre (saddle, cone, cap, both signs) of height 0.5, and the stable
# result of lowest energy is kept (the Hessian's inertia says which are stable).

# %%
state, info = find_stable_state(plate, initial="shapes", amplitude=0.5, rounds=1,
                                bump_site="centre", log=say)
summary = state_summary(state)
say(f"max|w| = {summary['max_abs_w']:.4g}, unstable directions {summary['stability']}, "
    f"slope jump across the crease {state.slope_jump('crease'):.4g}")
write_json(comm, dict(summary, name="hexagon_python"), args.output / "hexagon_python.json")

# %% [markdown]
# ## Picture
# The warped surface and the three stress maps, as for the paper's figures.

# %%
from fvk_dolfinx import plotting  # noqa: E402

try:
    plotting.plot_figure(state, args.output / "hexagon.png", title="hexagon: cone + crease")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")
