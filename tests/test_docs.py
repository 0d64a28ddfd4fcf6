"""The documentation site: it builds with warnings as errors, every local link and image of it
and of README.md resolves, the generated pages follow the code, it renders in a real browser
(headless chromium) with its pictures and without console errors, and the tutorial's code runs
and gives the same state from the case file as from Python.

Serial only. The site is built once for the module (``docs/_build/html``); the demo cache
``docs/_demo_output`` is reused when current (CI runs ``docs/build.py`` first), else the
build reruns the stale demos (a few minutes). Measured on 2 busy cores with a current cache:
about 1 min for the file (Sphinx build ~25 s, tutorial at h = 0.25 ~30 s, browser ~10 s).
"""

import functools
import http.server
import importlib.util
import json
import os
import pathlib
import shutil
import subprocess
import sys
import threading

import pytest

pytestmark = pytest.mark.serial

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SITE = DOCS / "_build" / "html"
SCREENSHOTS = DOCS / "_build" / "screenshots"
README_PICTURE = DOCS / "images" / "edge1_buckled.png"
CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


def _build_module():
    spec = importlib.util.spec_from_file_location("fvk_docs_build", DOCS / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site():
    """The site, built by the documented command (warnings are errors)."""
    result = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html",
                             "docs", str(SITE)], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, f"sphinx failed:\n{result.stdout[-4000:]}\n{result.stderr}"
    return SITE


@pytest.mark.slow
def test_every_local_link_and_image_resolves(site):
    """The built HTML and README.md: each local href/src names an existing file (and id)."""
    problems, checked = _build_module().check_links(site)
    assert not problems, "\n".join(problems)
    assert checked > 1000  # the check did look at the site (measured: about 3000 links)
    # reStructuredText errors that still made it into a page (e.g. in a docstring)
    marked = [p.name for p in site.rglob("*.html")
              if 'class="problematic"' in p.read_text() or 'class="system-message"' in
              p.read_text()]
    assert not marked, f"pages with docutils error markers: {marked}"


def test_link_check_finds_a_broken_link(tmp_path):
    """The checker itself: a missing page, a missing anchor and a missing image are found."""
    (tmp_path / "a.html").write_text('<a href="b.html#x">b</a><a href="c.html">c</a>'
                                     '<img src="i.png"><a href="https://example.org/">ext</a>')
    (tmp_path / "b.html").write_text('<p id="y">b</p>')
    problems, checked = _build_module().check_html_links(tmp_path)
    assert checked == 3
    assert len(problems) == 3, problems
    assert any("no id 'x'" in p for p in problems)


def test_stale_demo_cache_is_refused(tmp_path, monkeypatch):
    """A missing or stale stamp is found, and with reruns off the build refuses it by name."""
    build = _build_module()
    monkeypatch.setattr(build, "CACHE", tmp_path)
    monkeypatch.delenv("FVK_DOCS_STALE_OK", raising=False)
    demo = "demo_edge_dislocation"
    stamp = build.expected_stamp(demo)
    (tmp_path / demo).mkdir()
    (tmp_path / demo / build.STAMP).write_text(json.dumps(stamp))
    assert build.cache_status(demo) is None
    (tmp_path / demo / build.STAMP).write_text(json.dumps(dict(stamp, package="0" * 16)))
    assert build.cache_status(demo) == "made from another version of fvk_dolfinx's source"
    (tmp_path / demo / build.STAMP).write_text(json.dumps(dict(stamp, h=0.5)))
    assert build.cache_status(demo) == "made from another mesh size"
    with pytest.raises(RuntimeError, match=r"(?s)demo_edge_dislocation: made from another mesh "
                       r"size.*tutorial: no cached run.*docs/build\.py --demos"):
        build.ensure_demo_cache(rerun=False)


def test_readme_shows_the_flagship_picture():
    readme = (ROOT / "README.md").read_text()
    assert "docs/images/edge1_buckled.png" in readme
    assert 10_000 < README_PICTURE.stat().st_size < 300_000
    # the two Quick start commands are still there, as they were
    assert "./fvk-env python3 demos/demo_edge_dislocation.py\n./fvk-env tests/run_all.sh" in readme


@pytest.mark.slow
def test_schema_and_api_pages_follow_the_code(site):
    """Every key of the case-file schema and every exported name is on its page."""
    import fvk_dolfinx
    from fvk_dolfinx import cases

    schema = (site / "_generated" / "schema.html").read_text()
    for kind, keys in cases.DEFECT_KEYS.items():
        assert f"<code class=\"docutils literal notranslate\"><span class=\"pre\">{kind}" \
               f"</span></code>" in schema, kind
        for key in keys:
            assert f"<span class=\"pre\">{key}</span>" in schema, (kind, key)
    for keys in (cases.SOLVER_KEYS, cases.OUTPUT_KEYS, cases.CONTINUATION_KEYS,
                 cases.SUPPORT_KEYS, *cases.GEOMETRY_KEYS.values()):
        for key in keys:
            assert f"<span class=\"pre\">{key}</span>" in schema, key
    api = (site / "_generated" / "api.html").read_text()
    for name in fvk_dolfinx.__all__:
        if name == "__version__":
            continue
        obj = getattr(fvk_dolfinx, name)
        assert f'id="{obj.__module__}.{name}"' in api, f"{name} is not documented"


def _serve(directory: pathlib.Path):
    handler = functools.partial(_QuietHandler, directory=str(directory))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _chromium(user_data: pathlib.Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = CHROMIUM
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1400,1100",
                 f"--user-data-dir={user_data}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


PAGES = {
    "index": "index.html",
    "demo_edge_dislocation": "_generated/demos/demo_edge_dislocation.html",
    "theory": "theory.html",
}


@pytest.mark.slow
def test_pages_render_in_chromium(site, tmp_path):
    """The index, a demo page and the theory page load in headless chromium from a local HTTP
    server: every img decoded (naturalWidth > 0), the formulas typeset by the bundled
    MathJax, no SEVERE console message; screenshots in docs/_build/screenshots/."""
    from selenium.webdriver.support.ui import WebDriverWait

    server = _serve(site)
    driver = _chromium(tmp_path / "chromium-profile")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    try:
        driver.set_page_load_timeout(60)
        for name, page in PAGES.items():
            driver.get(f"http://127.0.0.1:{server.server_port}/{page}")
            wait = WebDriverWait(driver, 60)
            wait.until(lambda d: d.execute_script("return document.readyState") == "complete")
            wait.until(lambda d: d.execute_script(
                "return Array.from(document.images).every(i => i.complete)"))
            images = driver.execute_script(
                "return Array.from(document.images).map(i => [i.src, i.naturalWidth])")
            if name != "theory":
                assert any(w > 0 for src, w in images if "_images/" in src), (name, images)
            broken = [src for src, width in images if not width > 0]
            assert not broken, f"{name}: images not decoded: {broken}"
            if name == "theory":  # MathJax 2 (CommonHTML) typesets into .mjx-chtml elements
                wait.until(lambda d: d.execute_script(
                    "return document.querySelectorAll('.mjx-chtml').length") > 20)
            driver.save_screenshot(str(SCREENSHOTS / f"{name}.png"))
            if name.startswith("demo_"):  # and its first picture
                driver.execute_script(  # furo scrolls smoothly: jump instead
                    "document.querySelector('img[src*=\"_images/\"]')"
                    ".scrollIntoView({behavior: 'instant', block: 'center'})")
                WebDriverWait(driver, 10).until(lambda d: d.execute_script(
                    "return window.scrollY") > 0)
                driver.save_screenshot(str(SCREENSHOTS / f"{name}_picture.png"))
            severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
            assert not severe, f"{name}: console errors: {severe}"
    finally:
        driver.quit()
        server.shutdown()
    assert (SCREENSHOTS / "demo_edge_dislocation.png").stat().st_size > 10_000


def test_tutorial_runs_and_case_file_matches_python(tmp_path):
    """The tutorial's three steps at a coarse mesh (h = 0.25): the mesh has the names, the case
    file (command line) and the Python script reach the same stable state, and the crease
    carries its slope jump 2b = 0.02."""
    tutorial = DOCS / "tutorial"
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def run(*args):
        result = subprocess.run([sys.executable, *map(str, args)], cwd=ROOT, env=env,
                                capture_output=True, text=True)
        assert result.returncode == 0, f"{args}:\n{result.stdout[-3000:]}\n{result.stderr}"
        return result.stdout

    run(tutorial / "hexagon_mesh.py", "--h", "0.25", "--output", tmp_path)
    shutil.copy2(tutorial / "hexagon.toml", tmp_path / "hexagon.toml")
    run("-m", "fvk_dolfinx", "run", tmp_path / "hexagon.toml", "--output", tmp_path / "case",
        "--no-fields", "--no-pictures")
    log = run(tutorial / "hexagon_solve.py", "--mesh", tmp_path / "hexagon.msh",
              "--output", tmp_path)
    assert "points ['c0', 'c1', 'c2', 'c3', 'c4', 'c5', 'centre'], curves ['crease'], " \
           "edges ['rim']" in log
    by_case = json.loads((tmp_path / "case" / "hexagon.json").read_text())
    by_python = json.loads((tmp_path / "hexagon_python.json").read_text())
    assert by_case["stability"] == by_python["stability"] == 0
    # the same problem solved by the same code path: agreement to Newton's tolerance
    assert by_case["max_abs_w"] == pytest.approx(by_python["max_abs_w"], rel=1e-8)
    assert by_case["pi"] == pytest.approx(by_python["pi"], rel=1e-8)
    assert by_python["max_abs_w"] > 0.3  # a cone, not the nearly flat state (max|w| ~ 0.006)
    # the slope jump is 2b (not b): exact for a fold alone, approximate on the curved cone
    # (measured 0.0188 at h = 0.25, 0.01995 at h = 0.1)
    assert by_python["slope_jumps"]["crease"] == pytest.approx(0.02, rel=0.1)
