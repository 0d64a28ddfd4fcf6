# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # All the equilibria of edge1 by deflation
#
# This demo shows how to
#
# * find every equilibrium of the paper's edge1 plate (an edge dislocation at the centre of the
#   free 2 x 2 plate, b = 0.025) reachable from the flat state, its buckling modes and the
#   typical shapes, with `equilibria.equilibria` (deflated Newton: each solution found is
#   deflated, so no start can fall back to it);
# * read the table: stability count, energy Pi, max|w| and the symmetry family (``w -> -w``
#   and mirror images are one family), and the contact sheet of the shapes;
# * check that the default stable-state search (``initial = "deflation"``) finds the stable
#   state at the mesh sizes where the earlier heuristic search returned the flat state.
#
# Deflation (Farrell, Birkisson & Funke 2015): with known solutions ``u_i``, Newton on
# ``G(u) = M(u) F(u)``, ``M = prod_i (||u - u_i||^-2 + 1)``, cannot converge to a ``u_i`` but
# keeps every other root of F. The norm weighs w by the plate's thickness scale
# ``sqrt(12 D/E)`` and Phi by ``E`` times its square (docs/EQUILIBRIA.md).

# %%
import time

from mpi4py import MPI

from fvk_dolfinx import cases
from fvk_dolfinx.analysis import equilibria as eq
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.utils import rank0_print

h = 0.1  # mesh size [l] (the case file's)
parser = demo_parser(__file__, h, __doc__)
parser.add_argument("--no-compare", action="store_true",
                    help="skip the comparison of the two searches at h = 0.2, 0.25, 0.3")
parser.add_argument("--max-solves", type=int, default=40, help="budget of Newton solves")
args = parser.parse_args()
comm = MPI.COMM_WORLD
say = rank0_print(comm)
t0 = time.perf_counter()
CASE = "cases/edge1.toml"


def plate_at(h: float, nu: float = 0.3):
    case = cases.load_case(CASE).with_h(h)
    case.material["nu"] = nu
    return cases.build_plate(case, cases.build_geometry(case, comm))


# %% [markdown]
# ## Every equilibrium reachable from the starts
# Starts: the flat state; the flat state plus each unstable buckling mode at its pitchfork
# amplitude estimate (and twice, half that, and a ladder scaled from the thickness and the
# plate size); the typical shapes; then the unstable modes of each unstable state found.

# %%
plate = plate_at(args.h)
say(f"edge1, b = 0.025, h = {args.h:g}: {plate.W.dofmap.index_map.size_global} dofs, "
    f"{comm.size} rank(s)")
res = eq.equilibria(plate, max_solves=args.max_solves, log=say)
rows = res.table()
say(f"{len(rows)} equilibria in {len(res.families())} families; {len(res.stable)} stable "
    f"({res.newton_solves} Newton solves, {res.failed_solves} found nothing new)")
say(" #  found  family  unstable  Pi           max|w|   reached from (#k: found k-th)")
for r in rows:
    say(f"{r['index']:2d}  {r['order']:5d}  {r['family']:6d}  {r['stability']:8d}  "
        f"{r['pi']:.8f}  {r['max_abs_w']:.4f}   {r['start']}")
res.write_csv(args.output / "edge1_equilibria.csv")
try:
    from fvk_dolfinx import plotting

    res.contact_sheet(args.output / "edge1_equilibria.png",
                      title=f"edge1, b = 0.025, h = {args.h:g}: the equilibria found")
except plotting.NoDisplayError as e:
    say(f"no picture: {e}")

# %% [markdown]
# ## The stable state at every mesh size
# The heuristic search (``initial = "search"``, amplitude 0.05) returned the unstable flat
# state at h = 0.2, 0.25 and 0.3: its perturbed Newton solves fell back to the flat state.
# The deflation search cannot fall back, and starts at the pitchfork amplitude.

# %%
compare = []
if not args.no_compare:
    for hh in (0.2, 0.25, 0.3):
        for strategy in ("search", "deflation"):
            p = plate_at(hh)
            t = time.perf_counter()
            s, info = cases.find_stable_state(p, initial=strategy,
                                              amplitude=0.05 if strategy == "search" else None)
            compare.append({"h": hh, "strategy": strategy, "stability": s.stability,
                            "max_abs_w": s.max_abs_deflection(), "pi": s.energies()["pi"],
                            "newton_solves": info["newton_solves"],
                            "seconds": time.perf_counter() - t})
            say(f"h = {hh:g}, {strategy:9s}: {s.stability} unstable, max|w| = "
                f"{s.max_abs_deflection():.4g}, Pi = {s.energies()['pi']:.7g}, "
                f"{info['newton_solves']} Newton solves")
            p.destroy()

write_json(comm, {"name": "demo_equilibria", "h": args.h, "ranks": comm.size,
                  "equilibria": rows, "families": len(res.families()),
                  "stable": len(res.stable), "newton_solves": res.newton_solves,
                  "compare": compare, "wall_time": time.perf_counter() - t0},
           args.output / "summary.json")
say(f"wrote {args.output} in {time.perf_counter() - t0:.1f} s")
