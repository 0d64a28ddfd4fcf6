# ---
# jupytext:
#   formats: py:percent
# ---

# %% [markdown]
# # Tutorial, step 1: a hexagonal plate in gmsh, with named points and a named curve
#
# A regular hexagon of circumradius 1 (lengths in l), centred at the origin, with
#
# * a point "centre" at the origin (a wedge disclination will sit there),
# * a straight curve "crease" on y = -0.5 from edge to edge (a dislocation line: a fold),
# * its six corners as points "c0" ... "c5" (three of them will be pinned),
# * the six sides as one boundary curve "rim", the surface as "plate".
#
# Physical-group names become the names fvk_dolfinx knows (`from_gmsh`, or a case file with
# `builder = "msh"`). Run: `python3 docs/tutorial/hexagon_mesh.py --h 0.1 --output DIR`
# (writes `DIR/hexagon.msh`).

# %%
import argparse
import math
import pathlib

import gmsh

parser = argparse.ArgumentParser(description="mesh the tutorial's hexagonal plate")
parser.add_argument("--h", type=float, default=0.1, help="mesh size [l]")
parser.add_argument("--output", type=pathlib.Path, default=pathlib.Path("."))
args = parser.parse_args()
h = args.h
crease_y = -0.5

# %% [markdown]
# ## The geometry
# The corners, and the two ends of the crease on the lower-left and lower-right sides (where
# the line y = -0.5 meets them). The crease is fragmented into the surface, so the mesh has
# facets exactly on it and vertices at the centre and the corners.

# %%
gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.add("hexagon")
occ = gmsh.model.occ
corners = [(math.cos(k * math.pi / 3), math.sin(k * math.pi / 3)) for k in range(6)]
corner_tags = [occ.addPoint(x, y, 0) for x, y in corners]
sides = [occ.addLine(corner_tags[k], corner_tags[(k + 1) % 6]) for k in range(6)]
surface = occ.addPlaneSurface([occ.addCurveLoop(sides)])
# where y = crease_y meets the sides from corner 3 to 4 and from corner 5 to 0
t = (0.0 - crease_y) / (0.0 - corners[4][1])
left = (corners[3][0] + t * (corners[4][0] - corners[3][0]), crease_y)
right = (-left[0], crease_y)
crease = occ.addLine(occ.addPoint(*left, 0), occ.addPoint(*right, 0))
centre = occ.addPoint(0, 0, 0)
occ.fragment([(2, surface)], [(1, crease), (0, centre)])
occ.synchronize()

# %% [markdown]
# ## Names: physical groups
# After the fragment the entities have new tags: find them by position.

# %%
def entity_at(dim, x, y):
    """The gmsh entity of dimension ``dim`` whose bounding box contains (x, y)."""
    found = gmsh.model.getEntitiesInBoundingBox(x - 1e-8, y - 1e-8, -1e-8, x + 1e-8, y + 1e-8,
                                                1e-8, dim)
    return [tag for _, tag in found]


def point_at(x, y):
    (tag,) = entity_at(0, x, y)
    return tag


model = gmsh.model
for k, (x, y) in enumerate(corners):
    model.addPhysicalGroup(0, [point_at(x, y)], name=f"c{k}")
model.addPhysicalGroup(0, [point_at(0.0, 0.0)], name="centre")
curves = [tag for _, tag in model.getEntities(1)]
on_crease = [c for c in curves if abs(model.occ.getCenterOfMass(1, c)[1] - crease_y) < 1e-9
             and abs(model.occ.getCenterOfMass(1, c)[0]) < right[0] - 1e-9]
rim = [c for c in curves if c not in on_crease]
model.addPhysicalGroup(1, on_crease, name="crease")
model.addPhysicalGroup(1, rim, name="rim")
model.addPhysicalGroup(2, [tag for _, tag in model.getEntities(2)], name="plate")

# %% [markdown]
# ## The mesh
# Size h everywhere, finer (h/3) within 0.2 of the centre, where the disclination's
# stress is singular.

# %%
field = model.mesh.field
distance = field.add("Distance")
field.setNumbers(distance, "PointsList", [point_at(0.0, 0.0)])
threshold = field.add("Threshold")
field.setNumber(threshold, "InField", distance)
field.setNumber(threshold, "SizeMin", h / 3)
field.setNumber(threshold, "SizeMax", h)
field.setNumber(threshold, "DistMin", 0.2)
field.setNumber(threshold, "DistMax", 0.5)
field.setAsBackgroundMesh(threshold)
gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
model.mesh.generate(2)
args.output.mkdir(parents=True, exist_ok=True)
gmsh.write(str(args.output / "hexagon.msh"))
gmsh.finalize()
print(f"wrote {args.output / 'hexagon.msh'}")
