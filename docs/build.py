"""Build the documentation site: the demo cache, the Sphinx HTML, the local-link check.

    ./fvk-env python3 docs/build.py             # all three (what CI runs)
    ./fvk-env python3 docs/build.py --demos     # only bring the demo cache up to date
    ./fvk-env python3 docs/build.py --links     # only check the links of a built site

The demo pages show pictures and numbers made by running the demos. Running them at every
build is too slow, so they run into ``docs/_demo_output/<demo>/`` at the resolutions of
:data:`DEMOS` and each folder gets a stamp: a hash of the demo's source, the package's source,
this file and the resolution. ``docs/conf.py`` calls :func:`ensure_demo_cache`, which reruns the
demos whose stamp is missing or stale (so the one-line Sphinx command also works on a fresh
checkout; set ``FVK_DOCS_RERUN=0`` to refuse a stale cache with an error instead, or
``FVK_DOCS_STALE_OK=1`` to use a stale cache while writing the pages: never in CI).

The link check reads every HTML file of the built site and README.md and reports each local
``href``/``src`` whose file (or ``#anchor``) does not exist; external links are not followed.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import hashlib
import html.parser
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time
import urllib.parse

DOCS = pathlib.Path(__file__).resolve().parent
ROOT = DOCS.parent
CACHE = DOCS / "_demo_output"
HTML = DOCS / "_build" / "html"

# Every demos/demo_*.py is on the site, run at its default mesh size (its parameter line
# ``h = ...`` or the default given to ``demo_parser``) unless DEMO_H says otherwise. The
# 22-case disclination-growth study runs at h = 0.2 (default 0.1: 2.4 min on 2 cores with light
# load, 7.8 min under heavy load; all 22 cases are stable at h = 0.2 as well). The pages state
# the h they were made with.
DEMO_H = {"demo_disclination_growth": 0.2}


def default_h(demo: str) -> float | None:
    """A demo's default mesh size, read from its source (None if it cannot be found)."""
    text = (ROOT / "demos" / f"{demo}.py").read_text()
    match = (re.search(r"^h = ([0-9.eE+-]+)", text, re.M)
             or re.search(r"demo_parser\(__file__, ([0-9.eE+-]+)", text))
    return float(match.group(1)) if match else None


DEMOS = {p.stem: DEMO_H.get(p.stem, default_h(p.stem))
         for p in sorted((ROOT / "demos").glob("demo_*.py"))}
# The tutorial's scripts run like a demo (docs/tutorial/), at this mesh size.
TUTORIAL_H = 0.1
STAMP = "stamp.json"


def _hash_files(paths) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(str(path.relative_to(ROOT)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def package_hash() -> str:
    """Hash of the package's Python sources (any change makes every demo stale)."""
    return _hash_files((ROOT / "fvk_dolfinx").rglob("*.py"))


def demo_sources(demo: str) -> list[pathlib.Path]:
    """The files whose content a demo's cached output depends on (besides the package and the
    mesh size, which the stamp records as well)."""
    if demo == "tutorial":
        return sorted((DOCS / "tutorial").glob("*.py")) + sorted(
            (DOCS / "tutorial").glob("*.toml"))
    return [ROOT / "demos" / f"{demo}.py"]


def expected_stamp(demo: str) -> dict:
    """The stamp a current cache of ``demo`` carries."""
    h = TUTORIAL_H if demo == "tutorial" else DEMOS[demo]
    return {"demo": demo, "h": h, "sources": _hash_files(demo_sources(demo)),
            "package": package_hash()}


def _rel(path: pathlib.Path) -> str:
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        return str(path)


def cache_status(demo: str) -> str | None:
    """None if the cache of ``demo`` is current, else why not."""
    path = CACHE / demo / STAMP
    if not path.is_file():
        return f"no cached run ({_rel(path)} is missing)"
    try:
        stamp = json.loads(path.read_text())
    except ValueError:
        return f"{_rel(path)} is not valid JSON"
    want = expected_stamp(demo)
    changed = [k for k in want if stamp.get(k) != want[k]]
    if changed:
        what = {"sources": "another version of its source",
                "package": "another version of fvk_dolfinx's source",
                "h": "another mesh size", "demo": "another demo"}
        return "made from " + ", ".join(what[k] for k in changed)
    return None


def _run(command: list[str], env: dict, log: pathlib.Path) -> tuple[int, float]:
    """Run a command, its output appended to ``log``: (exit code, CPU seconds of that child
    alone; the demos may run two at a time, so the process-wide child usage would mix them)."""
    with open(log, "a") as out:
        process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=out,
                                   stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    return process.returncode, usage.ru_utime + usage.ru_stime


def run_demo(demo: str) -> float:
    """Run one demo (or the tutorial) into the cache and stamp it; returns the wall time.

    The run goes into a fresh folder that replaces the demo's cache only when it succeeded
    (no leftovers of an earlier run, and the demos' refusal of non-empty output folders does
    not apply).
    """
    final = CACHE / demo
    out = CACHE / f".{demo}.new"
    stamp = expected_stamp(demo)
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    env = dict(os.environ)
    env.pop("FVK_DEMO_H", None)
    if demo == "tutorial":
        # the mesh, then the case file (copied next to it: its mesh path is relative) through
        # the command line, then the same problem in Python
        tutorial = DOCS / "tutorial"
        commands = [[sys.executable, str(tutorial / "hexagon_mesh.py"), "--h", str(stamp["h"]),
                     "--output", str(out)],
                    [sys.executable, "-m", "fvk_dolfinx", "run", str(out / "hexagon.toml"),
                     "--output", str(out / "case"), "--no-fields"],
                    [sys.executable, str(tutorial / "hexagon_solve.py"),
                     "--mesh", str(out / "hexagon.msh"), "--output", str(out)]]
    else:
        h_option = ["--h", str(stamp["h"])] if stamp["h"] is not None else []
        commands = [[sys.executable, str(ROOT / "demos" / f"{demo}.py"), *h_option,
                     "--output", str(out)]]
    cpu = 0.0
    log = CACHE / f".{demo}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    log.unlink(missing_ok=True)
    for i, command in enumerate(commands):
        print(f"docs: running {' '.join(pathlib.Path(c).name for c in command[1:3])} "
              f"(h = {stamp['h']}) for {_rel(final)}", flush=True)
        code, seconds = _run(command, env, log)
        cpu += seconds
        if code != 0:
            raise RuntimeError(f"{demo} failed (exit {code}):\n{log.read_text()[-5000:]}")
        if demo == "tutorial" and i == 0:
            shutil.copy2(DOCS / "tutorial" / "hexagon.toml", out / "hexagon.toml")
    wall = time.perf_counter() - start
    shutil.move(log, out / "log.txt")
    stamp["wall_time_s"] = round(wall, 1)
    stamp["cpu_time_s"] = round(cpu, 1)  # less dependent on the machine's load than the wall
    (out / STAMP).write_text(json.dumps(stamp, indent=2) + "\n")
    shutil.rmtree(final, ignore_errors=True)
    out.rename(final)
    print(f"docs: {demo} took {wall:.0f} s ({cpu:.0f} s CPU)", flush=True)
    return wall


def ensure_demo_cache(rerun: bool | None = None) -> dict[str, float]:
    """Rerun every demo whose cache is missing or stale (or raise, if ``rerun`` is False).

    Returns the wall time of each demo that ran.
    """
    if rerun is None:
        rerun = os.environ.get("FVK_DOCS_RERUN", "1") != "0"
    stale = {d: why for d in [*DEMOS, "tutorial"] if (why := cache_status(d)) is not None}
    if os.environ.get("FVK_DOCS_STALE_OK") == "1":  # writing the docs: keep what is there
        kept = [d for d, why in stale.items() if not why.startswith("no cached run")]
        for demo in kept:
            print(f"docs: FVK_DOCS_STALE_OK=1: using the stale cache of {demo} "
                  f"({stale.pop(demo)})", flush=True)
    if stale and not rerun:
        lines = "\n".join(f"  {d}: {why}" for d, why in stale.items())
        raise RuntimeError("the demo cache docs/_demo_output is stale:\n" + lines +
                           "\nrun `./fvk-env python3 docs/build.py --demos` to rebuild it")
    # the demos are serial programs: run as many at once as there are cores (at most 2, the
    # CI machine's), the longest first
    jobs = max(1, min(2, os.cpu_count() or 1))
    order = sorted(stale, key=lambda d: d != "demo_disclination_growth")
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        return dict(zip(order, pool.map(run_demo, order)))


# --- the link check ---------------------------------------------------------------------------


class _Links(html.parser.HTMLParser):
    """Collects the href/src of a page and its element ids."""

    def __init__(self):
        super().__init__()
        self.links: list[tuple[str, str]] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name == "id" or (tag == "a" and name == "name"):
                self.ids.add(value)
            if value and ((name == "href" and tag in ("a", "link")) or
                          (name == "src" and tag in ("img", "script", "iframe", "source"))):
                self.links.append((tag, value))


def _is_external(url: str) -> bool:
    return bool(urllib.parse.urlsplit(url).scheme) or url.startswith("//")


def _parse(path: pathlib.Path, cache: dict) -> _Links:
    if path not in cache:
        parser = _Links()
        parser.feed(path.read_text(errors="replace"))
        cache[path] = parser
    return cache[path]


def check_html_links(site: pathlib.Path = HTML) -> tuple[list[str], int]:
    """Every local link and image of the built site: ``(problems, number of links checked)``."""
    problems, checked, pages = [], 0, {}
    files = sorted(site.rglob("*.html"))
    if not files:
        return [f"no HTML files under {site}"], 0
    for page in files:
        for tag, url in _parse(page, pages).links:
            if _is_external(url) or url.startswith(("mailto:", "javascript:", "data:")):
                continue
            checked += 1
            parts = urllib.parse.urlsplit(url)
            target = page if not parts.path else (page.parent / urllib.parse.unquote(parts.path))
            target = target.resolve()
            if target.is_dir():
                target = target / "index.html"
            where = f"{page.relative_to(site)}: <{tag}> {url}"
            if not target.is_file():
                problems.append(f"{where}: {target} does not exist")
            elif parts.fragment and target.suffix == ".html" and \
                    parts.fragment not in _parse(target, pages).ids:
                problems.append(f"{where}: no id '{parts.fragment}' in {target.name}")
    return problems, checked


_MD_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def check_markdown_links(path: pathlib.Path) -> tuple[list[str], int]:
    """Local links and images of a Markdown file (README.md): the files must exist."""
    problems, checked = [], 0
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # not in code blocks
    for url in _MD_LINK.findall(text):
        if _is_external(url) or url.startswith("#"):
            continue
        checked += 1
        target = path.parent / urllib.parse.unquote(urllib.parse.urlsplit(url).path)
        if not target.exists():
            problems.append(f"{path.name}: ({url}): {target} does not exist")
    return problems, checked


def check_links(site: pathlib.Path = HTML) -> tuple[list[str], int]:
    """The site's links and README.md's."""
    p1, n1 = check_html_links(site)
    p2, n2 = check_markdown_links(ROOT / "README.md")
    return p1 + p2, n1 + n2


# --- the whole build --------------------------------------------------------------------------


def sphinx_build(out: pathlib.Path = HTML) -> float:
    """``python3 -m sphinx -W -b html docs docs/_build/html``; returns the wall time."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                    str(DOCS), str(out)], cwd=ROOT, check=True)
    return time.perf_counter() - start


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", action="store_true", help="only update the demo cache")
    parser.add_argument("--links", action="store_true", help="only check the built site's links")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if not args.links:
        walls = ensure_demo_cache(rerun=True)
        print(f"docs: demo cache current ({len(walls)} rerun, "
              f"{sum(walls.values()):.0f} s)", flush=True)
        if args.demos:
            return 0
        print(f"docs: Sphinx build took {sphinx_build():.0f} s", flush=True)
    problems, checked = check_links()
    for p in problems:
        print(f"docs: broken link: {p}", file=sys.stderr)
    print(f"docs: {checked} local links checked, {len(problems)} broken; "
          f"total {time.perf_counter() - start:.0f} s", flush=True)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
