# ---
# jupyter:
#   jupytext:
#     formats: py:percent
# ---

# %% [markdown]
# # The gallery: the demos' pictures next to the paper's claims
#
# The documentation site's gallery page (`docs/conf.py` calls :func:`gallery_page` on the
# demo cache `docs/_demo_output/` when the site is built): one entry per picture the demos
# make, the paper's claim next to it and the numbers measured in the demo's `summary.json`.
#
# As a script it writes the same page (Markdown) for the outputs of your own demo runs:
# `python3 demos/make_gallery.py [--run] [--output demos/output] [--page GALLERY.md]`;
# `--run` runs the demos first (serially, default resolution; the disclination study takes a
# while).

# %%
import argparse
import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "demos" / "output"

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
def measured_text(entry, summary: dict) -> str:
    """The measured numbers of one gallery entry, read from its demo's summary."""
    try:
        return entry[4](summary)
    except (KeyError, TypeError, ValueError) as e:
        return f"(summary.json could not be read: {type(e).__name__} {e})"


def gallery_page(output: pathlib.Path, image_prefix: str, demo_link: str | None = None) -> str:
    """The gallery as Markdown.

    Args:
        output: The root folder of the demo outputs (``<output>/<demo>/summary.json``, PNGs).
        image_prefix: How the page reaches ``output`` (a relative URL).
        demo_link: A link pattern for the demo's page, with ``{demo}``; None: no link.
    """
    lines = ["# Gallery", "",
             "The pictures the demos make, next to the paper's claims; the numbers are read "
             "from each demo's `summary.json` (h is the mesh size of the run).", ""]
    for entry in ENTRIES:
        demo, png, figure, claim = entry[:4]
        summary = output / demo / "summary.json"
        title = f"[`{demo}.py`]({demo_link.format(demo=demo)})" if demo_link else f"`{demo}.py`"
        lines += [f"## {figure}: {title}", "", f"**The paper:** {claim}", ""]
        if summary.exists():
            data = json.loads(summary.read_text())
            lines += [f"**Measured** (h = {data.get('h')}): {measured_text(entry, data)}", ""]
        else:
            lines += [f"(not run yet: `python3 demos/{demo}.py`)", ""]
        if (output / demo / png).exists():
            lines += [f"![{figure}]({image_prefix}/{demo}/{png})", ""]
    known = {e[0] for e in ENTRIES}
    others = sorted(d.name for d in output.glob("demo_*")
                    if d.is_dir() and d.name not in known and any(d.glob("*.png")))
    if others:
        lines += ["## Other demos", ""]
    for demo in others:
        title = f"[`{demo}.py`]({demo_link.format(demo=demo)})" if demo_link else f"`{demo}.py`"
        lines += [f"### {title}", ""]
        lines += [f"![{png.stem}]({image_prefix}/{demo}/{png.name})" + "\n"
                  for png in sorted((output / demo).glob("*.png"))]
    return "\n".join(lines)


# %%
if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="the demos' gallery page (Markdown)")
    parser.add_argument("--run", action="store_true", help="run the demos first")
    parser.add_argument("--output", type=pathlib.Path, default=OUTPUT,
                        help="root folder of the demo outputs")
    parser.add_argument("--page", type=pathlib.Path, default=None,
                        help="write the page here (default: print it)")
    args = parser.parse_args()
    if args.run:
        for demo in dict.fromkeys(e[0] for e in ENTRIES):
            print(f"running {demo}", flush=True)
            subprocess.run([sys.executable, str(ROOT / "demos" / f"{demo}.py"),
                            "--output", str(args.output / demo)], check=True)
    page = args.page
    prefix = os.path.relpath(args.output, page.parent if page else pathlib.Path.cwd())
    text = gallery_page(args.output, pathlib.Path(prefix).as_posix())
    if page:
        page.write_text(text)
        print(f"wrote {page}")
    else:
        print(text)
