# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # A low-angle grain boundary buckles above a critical spacing
#
# This demo shows how to
#
# * build a symmetric tilt grain boundary across a free sheet (`symmetric_tilt_wall`: edge
#   dislocations with their Burgers vectors normal to the wall, from free edge to free edge),
# * find, for several spacings d, the critical Burgers vector at which the flat wall loses
#   stability (`critical_strength`, the linear buckling eigenproblem),
# * check that the threshold collapses on `E c_c d / D = const` (c = 2b, the physical Burgers
#   vector; docs/derivations/grain_boundary.md, §5): the wall screens each dislocation's stress
#   beyond ~ d, so the spacing takes the place of the sheet size R in the isolated
#   dislocation's threshold `E c R / D ~ 10^2` (Seung & Nelson 1988); this is the membrane
#   grain-boundary buckling of Carraro & Nelson (Phys. Rev. E 48, 3082 (1993)),
# * follow the unstable mode to the buckled wall (`buckled_state`).
#
# ## The problem
#
# A free 2 x 2 sheet (three corners pinned against rigid motions) with a wall along x = 0
# of N cored dislocations `(b, 0)` at `y = (n + 1/2) d`, `d = 2 / N`. The flat state `w = 0`,
# `Phi = lam Phi_1` solves it for every b; it is stable up to `b_c(d)`. For a fixed b the wall
# is flat at small spacings (high tilt angle `theta = 2b/d`, strongly screened stresses) and
# buckled at large ones. N = 1 is the isolated dislocation at the centre (the paper's edge1
# geometry), whose threshold is set by the sheet, not by a spacing.

# %%
import time

from mpi4py import MPI

import numpy as np

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.buckling import buckled_state, critical_strength
from fvk_dolfinx.ensembles import symmetric_tilt_wall
from fvk_dolfinx.geometry import rectangle
from fvk_dolfinx.io import demo_parser, write_json
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.plotting import gather_field
from fvk_dolfinx.utils import rank0_print

# %% [markdown]
# ## Parameters

# %%
E, D, nu = 1.0, 1e-5, 0.3  # 2D Young's modulus [f/l], bending modulus [f l], Poisson ratio
WIDTH, HEIGHT = 2.0, 2.0  # the sheet [l]; the wall runs along x = 0 from y = 0 to HEIGHT
WIDE = 4.0  # a second, wider sheet for one spacing: the threshold must not depend on it
COUNTS = (1, 2, 4, 8)  # dislocations in the wall: spacings d = HEIGHT / N = 2, 1, 0.5, 0.25
SHOWN = 4  # the wall drawn buckled (d = 0.5) ...
b = 0.002  # ... at this Burgers vector (the paper's b; c = 2b) [l], and the classification
core = 0.02  # Gaussian core radius r_c [l], refined to r_c/4 within 2.5 r_c
h = 0.05  # mesh size [l]

parser = demo_parser(__file__, h, __doc__)
args = parser.parse_args()
h, output = args.h, args.output
comm = MPI.COMM_WORLD
t_start = time.perf_counter()
say = rank0_print(comm)
material = Material(E, D, nu)


def mode_peak(f):
    """Where the mode's |w| peaks (x, y), on every rank."""
    x = f.function_space.tabulate_dof_coordinates()
    n = f.function_space.dofmap.index_map.size_local
    values = np.abs(f.x.array[:n])
    k = int(np.argmax(values)) if n else 0
    best = comm.allgather((float(values[k]) if n else -1.0, x[k, :2].tolist() if n else None))
    return max(best, key=lambda t: t[0])[1]


def wall_plate(count, width=WIDTH, ends="free"):
    """The sheet with a wall of ``count`` dislocations (b, 0), strength 1 = the Burgers b;
    ``ends="clamped"``: w held on the bottom and top edges (where the wall ends), which holds
    the rigid modes too (the membrane stays free everywhere)."""
    d = HEIGHT / count
    wall = symmetric_tilt_wall(0.0, 0.0, HEIGHT, d, b, core_radius=core)
    points = {f"site{k}": tuple(w.site) for k, w in enumerate(wall)}
    geometry = rectangle(comm, (-width / 2, 0.0), (width, HEIGHT), h=h, points=points,
                         refine={k: (core / 4, 2.5 * core) for k in points})
    if ends == "clamped":
        edges, pins = {"bottom": "clamped", "top": "clamped"}, None
    else:
        edges, pins = None, [(-width / 2, 0.0), (width / 2, 0.0), (-width / 2, HEIGHT)]
    return FvKPlate(geometry, material, wall, edges=edges, pins=pins,
                    options_prefix=f"gb{count}{ends}_"), d


# %% [markdown]
# ## The threshold at each spacing
# One eigenproblem per wall: the first critical strength `lam_c` gives `b_c = lam_c b`; the
# flat wall at b is stable when `lam_c > 1`.

# %%
rows, shown = [], None
for count in COUNTS:
    plate, d = wall_plate(count)
    result = critical_strength(plate, nev=2)
    b_c = result.lam * b
    rows.append({"count": count, "spacing": d, "b_c": b_c, "next_b": result.strengths[1] * b,
                 "Ec_cd_over_D": E * 2 * b_c * d / D, "tilt_c": 2 * b_c / d,
                 "flat_stable_at_b": bool(result.lam > 1.0), "mode_peak": mode_peak(result.mode)})
    say(f"N = {count}: d = {d:.3f}, b_c = {b_c:.4e} (tilt {2 * b_c / d:.4f}), "
        f"E c_c d / D = {rows[-1]['Ec_cd_over_D']:.1f}; at b = {b}: "
        f"{'flat' if result.lam > 1 else 'buckled'}; the mode peaks at "
        f"{np.round(rows[-1]['mode_peak'], 3).tolist()}")
    if count == SHOWN:
        shown = (plate, result)
    elif count == COUNTS[-1]:
        mode = gather_field(result.mode)  # the first mode of the densest wall, for the picture
        plate.destroy()
    else:
        plate.destroy()
wide_plate, d_wide = wall_plate(SHOWN, WIDE)
wide = critical_strength(wide_plate, nev=1).lam * b
wide_plate.destroy()
walls = [r for r in rows if r["count"] > 1]
collapse = np.array([r["Ec_cd_over_D"] for r in walls])
say(f"walls: E c_c d / D = {np.round(collapse, 1).tolist()} (mean {collapse.mean():.1f}, "
    f"spread {np.ptp(collapse) / collapse.mean():.1%}); the single dislocation E c_c L / D = "
    f"{rows[0]['Ec_cd_over_D']:.1f} (L = {HEIGHT:g}); sheet {WIDE:g} wide at d = {d_wide:g}: "
    f"b_c = {wide:.4e} ({wide / rows[COUNTS.index(SHOWN)]['b_c'] - 1:+.2%})")

# %% [markdown]
# ## The wall with its ends held
# In the free sheet the first modes carry a sheet-scale part (the buckled wall below is a ridge
# across the whole sheet), and for the densest wall the first mode sits at its lower end, next
# to the free edge (see below). Holding w on the two edges the wall ends at (the membrane stays
# free) removes both: the modes are then bumps at the dislocations, and their threshold must
# collapse on E c d / D as well, at a higher constant.

# %%
interior = []
for count in COUNTS[1:]:
    plate, d = wall_plate(count, ends="clamped")
    result = critical_strength(plate, nev=1)
    interior.append({"count": count, "spacing": d, "b_c": result.lam * b,
                     "Ec_cd_over_D": E * 2 * result.lam * b * d / D,
                     "mode_peak": mode_peak(result.mode)})
    plate.destroy()
inner = np.array([r["Ec_cd_over_D"] for r in interior])
say(f"ends held: E c_c d / D = {np.round(inner, 1).tolist()} (mean {inner.mean():.1f}, spread "
    f"{np.ptp(inner) / inner.mean():.1%}); the modes peak at y = "
    f"{[round(r['mode_peak'][1], 3) for r in interior]}")
b_star = np.mean([r["b_c"] * r["spacing"] for r in walls])
d_c = b_star / b  # the critical spacing at b from the collapse: flat below, buckled above
say(f"at b = {b}: critical spacing d_c = {d_c:.3f} (E c d_c / D = {2 * E * b * d_c / D:.1f})")

# %% [markdown]
# What it shows (h = 0.05, P2, serial, 85 s at load 8): the critical Burgers vector of the
# walls falls like 1/d: `E c_c d / D` = 154.3, 147.2, 153.2 for d = 1, 0.5, 0.25 (mean 151.6,
# spread 4.7 %, the discretisation's: h = 0.1 gives 158.2, 151.8, 154.5, P3 at h = 0.1 152.7,
# 143.7, 148.4), and a sheet twice as wide changes b_c at d = 0.5 by 0.04 %. The isolated
# dislocation of the same sheet needs `E c_c L / D = 237` (L = 2; `E c_c R / D = 118` for the
# half side R = 1, near Seung & Nelson's 127): its threshold is set by the sheet, the wall's by
# its spacing. The first modes sit where a dislocation's compressive side (below it, for
# `(b, 0)`) is least screened: below the top dislocation for d = 1 and 0.5, and at the wall's
# lower end, between the first dislocation and the free edge, for d = 0.25; that end region
# scales with d too. With w held on the edges the wall ends at, the modes are bumps below a
# dislocation inside the wall and `E c_c d / D` = 192.8, 193.4, 203.7 (spread 5.6 %; the
# densest wall, 5 cells per spacing, is the least resolved: h = 0.1 gives 199.2, 201.2, 204.4):
# the same collapse, a higher constant. At b = 0.002 the walls of spacing 2, 1 and 0.5 are
# buckled, 0.25 is flat: the critical spacing is d_c = 0.38 (`E c d_c / D = 152`).
#
# ## The buckled wall above the threshold
# Newton from the flat state plus the first mode, at b (1.36 b_c for d = 0.5).

# %%
plate, result = shown
state = buckled_state(plate, 1.0, result, signs=(1,))[0]
stability = state.stability
buckled = cases.state_summary(state)
say(f"d = {HEIGHT / SHOWN:g}, b = {b}: buckled, max|w| = {buckled['max_abs_w']:.4g}, "
    f"unstable directions {stability}; Pi = {buckled['pi']:.6g}")
w_data = gather_field(state.deflection)
sites = np.array([p.site for p in plate.defects])

# %% [markdown]
# ## Output
# The buckled wall and the densest wall's first mode, and the threshold against the spacing.

# %%
summary = {"name": "demo_grain_boundary", "h": h, "ranks": comm.size, "E": E, "D": D,
           "burgers": b, "core_radius": core, "walls": rows, "wide_sheet_b_c": wide,
           "collapse_mean": float(collapse.mean()), "interior": interior,
           "interior_mean": float(inner.mean()),
           "interior_spread": float(np.ptp(inner) / inner.mean()),
           "collapse_spread": float(np.ptp(collapse) / collapse.mean()),
           "critical_spacing": float(d_c), "buckled": buckled, "buckled_stability": stability,
           "wall_time": time.perf_counter() - t_start}
write_json(comm, summary, output / "summary.json")
if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    def triangulation(data):
        """The P2 triangles split into four (VTK order: corners 0-2, then mid-edges 01, 12,
        20)."""
        c = data["cells"]
        sub = np.concatenate([c[:, [0, 3, 5]], c[:, [3, 1, 4]], c[:, [5, 4, 2]],
                              c[:, [3, 4, 5]]]) if c.shape[1] == 6 else c
        return Triangulation(data["points"][:, 0], data["points"][:, 1], sub)

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, data, title in ((axes[0], w_data, f"buckled wall, d = {HEIGHT / SHOWN:g}, b = {b} "
                             f"(max|w| = {buckled['max_abs_w']:.3g})"),
                            (axes[1], mode, f"first mode, d = {HEIGHT / COUNTS[-1]:g} "
                             f"(b_c = {rows[-1]['b_c']:.3g})")):
        peak = np.abs(data["values"]).max()
        im = ax.tripcolor(triangulation(data), data["values"], cmap="RdBu_r", vmin=-peak,
                          vmax=peak, shading="gouraud")
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8, label="w")
    axes[0].plot(sites[:, 0], sites[:, 1], "k+", ms=8)
    fig.tight_layout()
    fig.savefig(output / "grain_boundary_w.png", dpi=120)
    plt.close(fig)

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    ds = np.array([r["spacing"] for r in walls])
    ax0.plot(ds, collapse, "o-", label="walls: E c_c d / D")
    ax0.plot(ds, inner, "^-", color="C2", label="walls, w held on the edges they end at")
    ax0.plot([rows[0]["spacing"]], [rows[0]["Ec_cd_over_D"]], "s", color="C3",
             label="single dislocation: E c_c L / D (L = 2)")
    ax0.axhline(collapse.mean(), color="grey", ls="--", lw=0.8)
    ax0.set_xscale("log")
    ax0.set_ylim(0, 1.2 * rows[0]["Ec_cd_over_D"])
    ax0.set_xlabel("spacing d")
    ax0.set_ylabel("E c_c d / D")
    ax0.legend(fontsize=8)
    ax0.set_title("the threshold collapses on E c d / D = const")
    all_d = np.array([r["spacing"] for r in rows])
    ax1.loglog(all_d, [r["b_c"] for r in rows], "o", label="b_c (package)")
    fine = np.linspace(ds.min(), ds.max(), 50)
    ax1.loglog(fine, b_star / fine, "-", lw=1, label="mean(b_c d) / d")
    ax1.axhline(b, color="C3", ls=":", label=f"b = {b}: flat where b_c lies above it")
    ax1.axvline(d_c, color="C3", ls="--", lw=0.8, label=f"d_c = {d_c:.2f}")
    ax1.set_xlabel("spacing d")
    ax1.set_ylabel("critical b")
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(output / "grain_boundary_threshold.png", dpi=120)
    plt.close(fig)
say(f"demo_grain_boundary: {time.perf_counter() - t_start:.0f} s; output in {output}")
