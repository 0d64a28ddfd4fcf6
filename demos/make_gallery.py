# ---
# jupyter:
#   jupytext:
#     formats: py:percent
# ---

# %% [markdown]
# # The gallery: the demos' pictures next to the paper's claims
#
# This script writes `docs/GALLERY.md`: one entry per picture the demos make (paths under
# `demos/output/`, never committed), the paper's claim next to it and the numbers measured
# in the demo's `summary.json` when it has been run. `--run` runs the demos first
# (serially, default resolution; the disclination study takes a while).

# %%
import argparse
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "demos" / "output"
GALLERY = ROOT / "docs" / "GALLERY.md"

# demo, picture, paper figure, the paper's claim, how to read the summary
ENTRIES = [
    ("demo_edge_dislocation", "edge1.png", "edge1",
     "An edge dislocation at the centre (b = 0.025, above the critical b of about 0.02; measured "
     "here 0.01464, docs/CONTINUATION.md) buckles "
     "the free plate into a stable equilibrium; the stresses concentrate around the defect.",
     lambda s: f"flat state: {s['flat_stability']} unstable directions; buckled: max|w| = "
               f"{s['max_abs_w']:.4g}, unstable directions {s['stability']}; "
               f"max|sigma| / RMS = "
               f"{max(s['max_abs_sigma'].values()) / max(s['rms_sigma'].values()):.0f}"),
    ("demo_dislocation_line", "edge2.png", "edge2",
     "A dislocation line on Y = 1 folds the plate with slope jump 2b, independent of E and D; "
     "the stresses are negligible.",
     lambda s: f"slope jump {s['slope_jumps']['line_y1']:.6g} (2b = {2 * s['b']:g}); "
               f"max|sigma| = {max(s['max_abs_sigma'].values()):.2g}"),
    ("demo_crossed_lines", "edge3.png", "edge3",
     "Lines on Y = 1 and X = 1: two folds meeting at the centre (a petal); small stresses "
     "concentrated at the crossing.",
     lambda s: f"slope jumps {s['slope_jumps']['line_y1']:.6g}, {s['slope_jumps']['line_x1']:.6g}; "
               f"w(centre) = {s['points']['centre']:.4g}, max|w| = {s['max_abs_w']:.4g}"),
    ("demo_dislocation_loop", "edge4.png", "edge4",
     "A loop of unit diameter: the plate bends about the loop and stays flat inside it; "
     "stresses small and spread out.",
     lambda s: f"RMS of w - mean: inside {s['w_spread']['inside']:.3g}, outside "
               f"{s['w_spread']['bulk']:.3g}; slope jump {s['slope_jumps']['loop']:.5g}"),
    ("demo_disclination_growth", "disclgrowth1.png", "disclgrowth1 (a-f)",
     "Each source alone: Theta > 0 a saddle, Theta < 0 a cone, Lap Q = +-pi/3 roughly constant "
     "Gaussian curvature -Lap Q, Lap P = +-pi/3 a transverse load (sign of w fixed). With "
     "Lap P = 0, w and -w are equally good.",
     lambda s: "; ".join(f"{k[-1]}: K(centre) {v['gaussian_curvature_near']['centre']:+.3g}, "
                         f"max|w| {v['max_abs_w']:.3g}, unstable {v['stability']}"
                         for k, v in s["cases"].items() if k.startswith("disclgrowth1"))),
    ("demo_disclination_growth", "disclgrowth2.png", "disclgrowth2 (a-p)",
     "Theta and Lap Q of the same sign (a, j) enhance the deformation, of opposite signs (b, i) "
     "screen it; Lap P fixes the direction of w and enhances it; near the centre the Gaussian "
     "curvature is dominated by the disclination.",
     lambda s: "; ".join(f"{k[-1]}: K(centre) {v['gaussian_curvature_near']['centre']:+.3g}, "
                         f"max|w| {v['max_abs_w']:.3g}, unstable {v['stability']}"
                         for k, v in s["cases"].items() if k.startswith("disclgrowth2"))),
]

# %%
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--run", action="store_true", help="run the demos first")
args, _ = parser.parse_known_args()

if args.run:
    for demo in dict.fromkeys(e[0] for e in ENTRIES):
        print(f"running {demo}", flush=True)
        subprocess.run([sys.executable, str(ROOT / "demos" / f"{demo}.py")], check=True)

lines = ["# Gallery", "",
         "Made by `python3 demos/make_gallery.py` (add `--run` to run the demos first). The "
         "pictures are outputs of the demos, under `demos/output/` (not committed); the numbers "
         "are read from each demo's `summary.json`.", ""]
for demo, png, figure, claim, measured in ENTRIES:
    path = OUTPUT / demo / png
    summary = OUTPUT / demo / "summary.json"
    lines += [f"## {figure}: `{demo}.py`", "", f"**The paper:** {claim}", ""]
    if summary.exists():
        try:
            lines += [f"**Measured** (h = {json.loads(summary.read_text()).get('h')}): "
                      f"{measured(json.loads(summary.read_text()))}", ""]
        except (KeyError, TypeError, ValueError) as e:
            lines += [f"(summary.json could not be read: {e})", ""]
    else:
        lines += [f"(not run yet: `python3 demos/{demo}.py`)", ""]
    rel = path.relative_to(ROOT)
    lines += [f"![{figure}](../{rel})", ""]
GALLERY.parent.mkdir(parents=True, exist_ok=True)
GALLERY.write_text("\n".join(lines))
print(f"wrote {GALLERY}")
