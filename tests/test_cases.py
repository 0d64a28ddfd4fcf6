"""Case files: validation before meshing (each kind of fault, with its message), the CLI, and
the paper's claims on the dislocation-line cases and the disclination-growth cases (coarse)."""

import json
import math
import pathlib

from mpi4py import MPI

import numpy as np
import pytest

from fvk_dolfinx import cases
from fvk_dolfinx.__main__ import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"

GOOD = """\
[case]
name = "probe"

[geometry]
builder = "paper_plate"
case = "line_y1"
h = 0.2

[material]
E = 40.0
D = 0.01

[[defects]]
type = "dislocation_line"
curve = "line_y1"
tangent = [1.0, 0.0]
burgers = [0.0, 0.0005]

[supports]
pins = ["bottom_left", "bottom_right", "top_left"]
"""


def write_case(tmp: pathlib.Path, text: str, name: str = "case.toml") -> pathlib.Path:
    comm = MPI.COMM_WORLD
    path = tmp / name
    if comm.rank == 0:
        path.write_text(text)
    comm.barrier()
    return path


def line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.no_mpi
def test_good_case_parses(mpi_tmp_path):
    case = cases.load_case(write_case(mpi_tmp_path, GOOD))
    assert case.name == "probe" and case.material["nu"] == 0.3
    assert case.defects == [{"type": "dislocation_line", "curve": "line_y1",
                             "tangent": (1.0, 0.0), "burgers": (0.0, 0.0005)}]
    assert case.solver["initial"] == "deflation" and case.continuation is None


@pytest.mark.no_mpi
def test_shipped_cases_validate():
    files = sorted(CASES.glob("*.toml"))
    assert len(files) == 28  # edge1-4, edge1_adaptive, disclgrowth1 a-f, disclgrowth2 a-p,
    # wrinkling_strip
    for f in files:
        case = cases.load_case(f)
        assert case.name == f.stem
    s1 = cases.load_case(CASES / "disclgrowth1_a.toml")
    assert s1.defects[0] == {"type": "wedge_disclination", "site": "centre",
                             "angle": math.pi / 3}


# Each malformed file: (replace this, by that) in GOOD, the key the message must name, the
# words it must contain, and the line it must point at (a needle in the bad text) or None.
MALFORMED = {
    "unknown_table": ("[supports]", "[support]", "support", ["unknown key 'support'",
                      "allowed: case, geometry"], "[support]"),
    "unknown_key": ("D = 0.01", "D = 0.01\nYoung = 3.0", "material.Young",
                    ["unknown key 'Young'", "allowed: E, D, nu"], "Young"),
    "wrong_type": ("E = 40.0", 'E = "forty"', "material.E", ["is not a number"], "E = "),
    "wrong_type_list": ("burgers = [0.0, 0.0005]", "burgers = 0.0005", "defects[0].burgers",
                        ["must be a list of 2 finite numbers"], "burgers"),
    "missing_curve": ('curve = "line_y1"', 'curve = "line_x1"', "defects[0].curve",
                      ["unknown curve 'line_x1'", "curves are: line_y1"], 'curve = "line_x1"'),
    "missing_site": ('pins = ["bottom_left", "bottom_right", "top_left"]',
                     'pins = ["bottom_left", "bottom_right", "corner"]', "supports.pins[2]",
                     ["unknown point 'corner'", "bottom_left", "centre"], "pins ="),
    "impossible_nu": ("D = 0.01", "D = 0.01\nnu = 1.5", "material.nu",
                      ["1.5 is not allowed", "> -1 and < 1"], "nu = 1.5"),
    "impossible_h": ("h = 0.2", "h = -0.2", "geometry.h", ["must be > 0"], "h = -0.2"),
    "impossible_E": ("E = 40.0", "E = 0", "material.E", ["must be > 0"], "E = 0"),
    "unknown_defect": ('type = "dislocation_line"', 'type = "dislocation_lines"',
                       "defects[0].type", ["'dislocation_lines' is not allowed",
                                           "wedge_disclination"], "type ="),
    "unknown_builder": ('builder = "paper_plate"', 'builder = "square"', "geometry.builder",
                        ["'square' is not allowed", "paper_plate, rectangle"], "builder"),
    "builder_key": ("h = 0.2", "h = 0.2\nradius = 1.0", "geometry.radius",
                    ["unknown key 'radius' for builder 'paper_plate'"], "radius"),
    "paper_case": ('case = "line_y1"', 'case = "line_z1"', "geometry.case",
                   ["'line_z1' is not allowed", "centre_point"], 'case = "line_z1"'),
    "not_perpendicular": ("burgers = [0.0, 0.0005]", "burgers = [0.0005, 0.0]",
                          "defects[0].burgers", ["not perpendicular"], "burgers"),
    "rigid_modes": ('pins = ["bottom_left", "bottom_right", "top_left"]',
                    'pins = ["bottom_left", "bottom_right"]', "supports.pins",
                    ["rigid modes", "three non-collinear"], "pins ="),
    "edge_kind": ('pins = ["bottom_left", "bottom_right", "top_left"]',
                  'pins = ["bottom_left", "bottom_right", "top_left"]\nedges = { top = "glued" }',
                  "supports.edges.top", ["'glued' is not allowed", "clamped"], "edges"),
    "unknown_edge": ('pins = ["bottom_left", "bottom_right", "top_left"]',
                     'pins = ["bottom_left", "bottom_right", "top_left"]\n'
                     'edges = { north = "clamped" }', "supports.edges.north",
                     ["unknown edge 'north'", "bottom, right, top, left"], "edges"),
    "solver_value": ("[supports]", '[solver]\ninitial = "guess"\n\n[supports]',
                     "solver.initial",
                     ["'guess' is not allowed", "search, flat, bump, shapes, ramp"],
                     'initial = "guess"'),
    "degree": ("[supports]", "[solver]\ndegree = 1\n\n[supports]", "solver.degree",
               ["must be >= 2"], "degree = 1"),
    "missing_table": ("[material]\nE = 40.0\nD = 0.01\n", "", "material",
                      ["missing table [material]"], None),
}


@pytest.mark.no_mpi
@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_case_fails_before_meshing(kind, mpi_tmp_path, monkeypatch):
    old, new, key, words, needle = MALFORMED[kind]
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    path = write_case(mpi_tmp_path, text)

    def no_meshing(*_a, **_k):
        raise AssertionError("meshing started for an invalid case file")

    monkeypatch.setattr("fvk_dolfinx.geometry.paper_plate", no_meshing)
    with pytest.raises(cases.CaseError) as info:
        cases.load_case(path)
    err = info.value
    message = str(err)
    assert any(k == key for k, _, _ in err.problems), message
    for w in words:
        assert w in message, message
    if needle is not None:
        line = line_of(text, needle)
        assert f"{path}:{line}: {key}:" in message, message
    # the command line refuses it too, with status 2, before any meshing
    assert main(["run", str(path), "--quiet", "--output", str(mpi_tmp_path / "out")]) == 2


@pytest.mark.no_mpi
def test_several_faults_reported_at_once(mpi_tmp_path):
    text = GOOD.replace("E = 40.0", "E = -1").replace('curve = "line_y1"', 'curve = "nope"')
    with pytest.raises(cases.CaseError) as info:
        cases.load_case(write_case(mpi_tmp_path, text))
    keys = [k for k, _, _ in info.value.problems]
    assert "material.E" in keys and "defects[0].curve" in keys
    assert str(info.value).startswith("2 problems in case file")


@pytest.mark.no_mpi
def test_toml_syntax_error_has_its_line(mpi_tmp_path):
    text = GOOD.replace("E = 40.0", "E = 40.0 oops")
    with pytest.raises(cases.CaseError) as info:
        cases.load_case(write_case(mpi_tmp_path, text))
    assert info.value.line == line_of(text, "oops")
    assert "not valid TOML" in str(info.value)


@pytest.mark.no_mpi
def test_disclination_angle_and_loop_checks():
    base = {"geometry": {"builder": "paper_plate", "case": "lines_x1_y1"},
            "material": {"E": 40, "D": 0.01},
            "supports": {"pins": ["bottom_left", "bottom_right", "top_left"]}}
    both = dict(base, defects=[{"type": "wedge_disclination", "site": "centre", "s": 1,
                                "angle": 1.0}])
    with pytest.raises(cases.CaseError, match="exactly one of angle"):
        cases.parse_case(both)
    loop = dict(base, defects=[{"type": "dislocation_loop", "curve": "line_y1", "b": 1e-3}])
    with pytest.raises(cases.CaseError, match="not a closed curve"):
        cases.parse_case(loop)
    expr = dict(base, defects=[{"type": "wedge_disclination", "site": "centre",
                                "angle": "-2*pi/3"}])
    assert cases.parse_case(expr).defects[0]["angle"] == pytest.approx(-2 * math.pi / 3)
    bad = dict(base, defects=[{"type": "wedge_disclination", "site": "centre",
                               "angle": "__import__('os')"}])
    with pytest.raises(cases.CaseError, match="not a number"):
        cases.parse_case(bad)
    outside = dict(base, defects=[{"type": "edge_dislocation", "site": [3.0, 1.0],
                                   "burgers": [1e-3, 0]}])
    with pytest.raises(cases.CaseError, match="outside the domain"):
        cases.parse_case(outside)


# --- checks before meshing (issue 10) ---------------------------------------------------------

BASE = {"geometry": {"builder": "paper_plate", "case": "centre_point", "h": 0.3},
        "material": {"E": 40.0, "D": 0.01},
        "supports": {"pins": ["bottom_left", "bottom_right", "top_left"]}}


@pytest.fixture
def no_meshing(monkeypatch):
    """Any gmsh call fails the test: the checks must come before meshing."""
    def refuse(*_a, **_k):
        raise AssertionError("meshing started for an invalid case")

    for name in ("paper_plate", "rectangle", "disc", "polygon", "from_gmsh"):
        monkeypatch.setattr(f"fvk_dolfinx.geometry.{name}", refuse)


# a point source on the boundary or within round-off of it: (geometry, defect)
ON_BOUNDARY = {
    "named_corner": (None, {"type": "wedge_disclination", "site": "top_right", "s": 1}),
    "edge_midpoint": (None, {"type": "edge_dislocation", "site": [1.0, 0.0],
                             "burgers": [0.025, 0.0]}),
    "round_off": (None, {"type": "screw_dislocation", "site": [2.0 - 1e-12, 1.0], "b": 0.01}),
    "disc_rim": ({"builder": "disc", "radius": 1.0, "h": 0.3},
                 {"type": "wedge_disclination", "site": [math.cos(1.0), math.sin(1.0)],
                  "angle": 0.1}),
    "polygon_side": ({"builder": "polygon", "vertices": [[0, 0], [2, 0], [1, 1.5]], "h": 0.3,
                      "points": {"o": [1.5, 0.75]}},
                     {"type": "edge_dislocation", "site": "o", "burgers": [0.01, 0.0]}),
}


@pytest.mark.no_mpi
@pytest.mark.parametrize("kind", sorted(ON_BOUNDARY))
def test_point_source_on_the_boundary_is_refused(kind, no_meshing):
    geometry, defect = ON_BOUNDARY[kind]
    data = dict(BASE, defects=[defect])
    if geometry is not None:
        edge = "boundary" if geometry["builder"] == "disc" else "edge0"
        data.update(geometry=geometry, supports={"edges": {edge: "clamped"}})
    with pytest.raises(cases.CaseError) as info:
        cases.parse_case(data)
    message = str(info.value)
    assert [k for k, _, _ in info.value.problems] == ["defects[0].site"], message
    for words in (f"the {defect['type']} defects[0]", repr(defect["site"]) if
                  isinstance(defect["site"], str) else "", "on the boundary",
                  "Airy function is pinned", "move the site inside"):
        assert words in message, message
    # just inside is fine, and so are pins on the boundary (the corners of BASE)
    inside = dict(data, defects=[dict(defect, site=[1.0, 0.01])]) if geometry is None else None
    if inside is not None:
        assert cases.parse_case(inside).pins == ["bottom_left", "bottom_right", "top_left"]


@pytest.mark.no_mpi
def test_points_outside_a_polygon_are_refused(no_meshing):
    tri = {"builder": "polygon", "vertices": [[0, 0], [2, 0], [1, 1.5]], "h": 0.3,
           "points": {"p": [1.9, 1.0], "q": [1.0, 0.5]}}
    data = {"geometry": tri, "material": {"E": 1.0, "D": 1.0},
            "defects": [{"type": "wedge_disclination", "site": [0.2, 1.0], "angle": 0.1}],
            "supports": {"pins": [[0, 0], [2, 0], [3.0, 3.0]]}}
    with pytest.raises(cases.CaseError) as info:
        cases.parse_case(data)
    problems = {k: m for k, _, m in info.value.problems}
    assert set(problems) == {"geometry.points.p", "defects[0].site", "supports.pins[2]"}, problems
    assert "point [1.9, 1.0] lies outside the domain (the polygon" in problems["geometry.points.p"]
    assert "site [0.2, 1.0] lies outside" in problems["defects[0].site"]
    assert "pin [3.0, 3.0] lies outside" in problems["supports.pins[2]"]
    # inside (and on a side, for a pin) is fine
    data["defects"][0]["site"], data["supports"]["pins"][2] = "q", [1.5, 0.75]
    data["geometry"] = dict(tri, points={"q": [1.0, 0.5]})
    assert cases.parse_case(data).defects[0]["site"] == "q"


@pytest.mark.no_mpi
def test_absurd_mesh_size_is_refused_before_meshing(no_meshing):
    data = dict(BASE, geometry=dict(BASE["geometry"], h=1e-6))
    with pytest.raises(cases.CaseError) as info:
        cases.parse_case(data)
    message = str(info.value)
    assert info.value.key == "geometry.h"
    # 2 x 2 plate: 4 / (sqrt(3)/4 1e-12) = 9.2e12 triangles
    assert "would mesh about 9.24e+12 cells, more than max_cells = 2e+06" in message, message
    assert "[geometry] max_cells" in message and "--max-cells" in message
    # the limit is an option; --h and the limit are checked the same way
    case = cases.parse_case(dict(BASE, geometry=dict(data["geometry"], max_cells=10**13)))
    assert case.geometry["max_cells"] == 10**13
    with pytest.raises(cases.CaseError, match="would mesh about"):
        cases.parse_case(BASE).with_h(1e-5)
    with pytest.raises(cases.CaseError, match="more than max_cells = 100"):
        cases.parse_case(BASE).with_max_cells(100)


def test_cell_estimate_against_gmsh(comm):
    """The estimate against gmsh's count, with a refined core (edge1's): measured 0.89-1.00
    of the count on 8 geometries (estimate_cells); asserted within 15 %."""
    case = cases.load_case(CASES / "edge1.toml").with_h(0.3)
    geo = cases.build_geometry(case, comm)
    n = geo.mesh.topology.index_map(2).size_global
    assert case.cells_estimate == pytest.approx(n, rel=0.15), (case.cells_estimate, n)


@pytest.mark.no_mpi
def test_h_on_a_mesh_file_is_refused(mpi_tmp_path):
    geo = ROOT / "meshes" / "square_centre_point.geo"
    text = GOOD.replace('builder = "paper_plate"\ncase = "line_y1"\nh = 0.2',
                        f'builder = "msh"\npath = "{geo}"')
    text = text.replace('curve = "line_y1"\ntangent = [1.0, 0.0]\nburgers = [0.0, 0.0005]',
                        'site = "centre"\nburgers = [0.0005, 0.0]').replace(
        '"dislocation_line"', '"edge_dislocation"')
    case = cases.load_case(write_case(mpi_tmp_path, text))
    with pytest.raises(cases.CaseError, match="does not apply to a mesh file"):
        case.with_h(0.1)
    path = str(write_case(mpi_tmp_path, text))
    assert main(["check", path, "--h", "0.1"]) == 2
    assert main(["run", path, "--h", "0.1", "-o", str(mpi_tmp_path / "out")]) == 2


def test_mesh_file_checks_pins_and_boundary_sites(comm, mpi_tmp_path):
    """A mesh file's names are known once it is read: a pin off its vertices is refused with
    the nearest vertex, a defect site on its boundary like in a built geometry."""
    geo_file = str(ROOT / "meshes" / "square_centre_point.geo")
    data = {"geometry": {"builder": "msh", "path": geo_file}, "material": {"E": 40, "D": 0.01},
            "defects": [{"type": "edge_dislocation", "site": [2.0, 0.5], "burgers": [0.01, 0]}],
            "supports": {"pins": ["bottom_left", [2.0, 0.0], [0.0, 2.0 - 1e-3]]}}
    case = cases.parse_case(data)
    with pytest.raises(cases.CaseError) as info:
        cases.build_geometry(case, comm)
    problems = {k: m for k, _, m in info.value.problems}
    assert set(problems) == {"defects[0].site", "supports.pins[2]"}, problems
    assert "on the boundary" in problems["defects[0].site"]
    assert "pin [0.0, 1.999] is not a vertex" in problems["supports.pins[2]"]
    assert "the nearest vertex is [0.0, 2.0" in problems["supports.pins[2]"]


@pytest.mark.no_mpi
def test_continuation_table():
    data = dict(BASE, defects=[{"type": "edge_dislocation", "site": "centre",
                                "burgers": [0.025, 0.0]}],
                solver={"strength": 0.8}, continuation={"ds": 0.05})
    c = cases.parse_case(data).continuation
    assert c == {"start": 0.0, "target": 0.8, "ds": 0.05, "ds_max": 0.5, "max_steps": 200,
                 "switch_branch": True}
    bad = dict(data, continuation={"start": 0.5, "target": 0.5, "ds": -1.0, "max_steps": 0,
                                   "switch_branch": "yes", "dss": 1})
    with pytest.raises(cases.CaseError) as info:
        cases.parse_case(bad)
    problems = {k: m for k, _, m in info.value.problems}
    assert set(problems) == {"continuation.dss", "continuation.ds", "continuation.max_steps",
                             "continuation.switch_branch", "continuation.target"}, problems
    assert "allowed: start, target, ds, ds_max, max_steps, switch_branch" in \
        problems["continuation.dss"]
    assert "equals start" in problems["continuation.target"]
    assert "must be > 0" in problems["continuation.ds"]


# --- the paper's claims, on coarse runs ---------------------------------------------------------


def test_cli_runs_edge2_fold_2b_stress_free(mpi_tmp_path):
    """edge2: a fold with slope jump 2b, independent of E and D; stresses negligible."""
    out = mpi_tmp_path / "edge2"
    status = main(["run", str(CASES / "edge2.toml"), "--quiet", "--h", "0.2", "--no-pictures",
                   "--output", str(out)])
    assert status == 0
    summary = json.loads((out / "edge2.json").read_text())
    b2 = 0.001
    assert summary["slope_jumps"]["line_y1"] == pytest.approx(b2, rel=1e-6)
    assert summary["stability"] == 0
    assert max(summary["max_abs_sigma"].values()) < 1e-8
    assert summary["stretching"] < 1e-12 and summary["bending"] < 1e-12
    assert (out / "edge2_w.bp").is_dir() and (out / "edge2_stress.bp").is_dir()
    # the same fold for other E, D
    case = cases.load_case(CASES / "edge2.toml").with_h(0.2)
    case.material.update(E=4.0, D=1.0)
    other = cases.run_case(case, output=mpi_tmp_path / "edge2_ED", quiet=True,
                           pictures=False, fields=False)
    assert other["slope_jumps"]["line_y1"] == pytest.approx(b2, rel=1e-6)
    assert other["max_abs_w"] == pytest.approx(summary["max_abs_w"], rel=1e-6)


def test_edge3_two_folds_meet_at_centre(mpi_tmp_path):
    s = cases.run_case(cases.load_case(CASES / "edge3.toml").with_h(0.2),
                       output=mpi_tmp_path, quiet=True, pictures=False, fields=False)
    assert s["slope_jumps"]["line_y1"] == pytest.approx(0.001, rel=1e-3)
    assert s["slope_jumps"]["line_x1"] == pytest.approx(0.001, rel=1e-3)
    # the folds meet at the centre: it is where w is furthest from the (pinned) corners' plane
    centre = s["points"]["centre"]
    assert abs(centre) == pytest.approx(s["max_abs_w"], rel=0.05)
    # stresses small, largest around the crossing
    assert max(s["max_abs_sigma"].values()) < 1e-3


def test_edge4_flat_inside_the_loop(mpi_tmp_path):
    s = cases.run_case(cases.load_case(CASES / "edge4.toml").with_h(0.15),
                       output=mpi_tmp_path, quiet=True, pictures=False, fields=False)
    assert s["slope_jumps"]["loop"] == pytest.approx(0.001, rel=0.05)
    # flat inside: w varies there far less than outside (RMS deviation from the mean)
    assert s["w_spread"]["inside"] < 0.3 * s["w_spread"]["bulk"], s["w_spread"]
    assert max(s["max_abs_sigma"].values()) < 1e-3


# --- disclinations and growth ---------------------------------------------------------------------

H_DISCL = 0.2


def _disclination_state(name: str, comm=MPI.COMM_WORLD):
    case = cases.load_case(CASES / f"{name}.toml").with_h(H_DISCL)
    geo = cases.build_geometry(case, comm)
    plate = cases.build_plate(case, geo)
    state, info = cases.find_stable_state(plate, initial="shapes", amplitude=0.5, rounds=1)
    return plate, state, cases.state_summary(state)


DISCL_CASES = ("disclgrowth1_a", "disclgrowth1_b", "disclgrowth1_c", "disclgrowth1_d",
               "disclgrowth1_e", "disclgrowth2_a", "disclgrowth2_b")
# The 2-rank pass solves two of the seven cases (the fixture is 23 s of wall on 2 ranks, the
# costliest of that pass): the seven differ only in the numbers of their sources (s, Lap Q,
# Lap P), not in the code they run (the "shapes" search, the inertia count, the summary), so
# 1a (a disclination alone, symmetric under w -> -w) and 1e (with bending growth, which
# breaks that symmetry) cover what 2 ranks add; the claims on the others are compared once,
# in the serial pass.
DISCL_TWO_RANKS = ("disclgrowth1_a", "disclgrowth1_e")
ONE_RANK = ("claims on disclination cases whose code path test_found_states_are_stable and "
            "test_bending_growth_fixes_the_sign_of_w run on 2 ranks (disclgrowth1_a, 1e)")


class _Solved(dict):
    """The disclination cases, each solved on first use."""

    def __missing__(self, name):
        self[name] = _disclination_state(name)
        return self[name]


@pytest.fixture(scope="module")
def discl():
    """The few disclination-growth cases the claims need, each solved once per module."""
    return _Solved()


def test_found_states_are_stable(discl):
    names = DISCL_CASES if MPI.COMM_WORLD.size == 1 else DISCL_TWO_RANKS
    for name in names:
        assert discl[name][1].stability == 0, name


@pytest.mark.serial(reason=ONE_RANK)
def test_stretching_growth_gives_gaussian_curvature_minus_lap_q(discl):
    """Paper: Lap Q = +-pi/3 alone gives surfaces of Gaussian curvature about -Lap Q (up to
    stretching and the boundary). Measured near the centre at h = 0.2: -1.024 and +1.056 for
    -+1.047; asserted within 10 %."""
    for name, lap_q in (("disclgrowth1_c", math.pi / 3), ("disclgrowth1_d", -math.pi / 3)):
        k = discl[name][2]["gaussian_curvature_near"]["centre"]
        assert k == pytest.approx(-lap_q, rel=0.1), (name, k)


@pytest.mark.serial(reason=ONE_RANK)
def test_theta_positive_saddle_negative_cone(discl):
    saddle = discl["disclgrowth1_a"][2]
    cone = discl["disclgrowth1_b"][2]
    assert saddle["max_abs_w"] > 0.05 and cone["max_abs_w"] > 0.05
    assert saddle["gaussian_curvature_near"]["centre"] < 0
    assert cone["gaussian_curvature_near"]["centre"] > 0


def _residual_norm(plate, u) -> float:
    F = plate.create_residual()
    plate.residual(u.x.petsc_vec, plate.lam, F)
    norm = F.norm()
    F.destroy()
    return norm


def _mirrored(plate, state):
    u = state.u.copy()
    dofs = np.asarray(plate.V[0][1])
    u.x.array[dofs] *= -1.0
    return u


def test_bending_growth_fixes_the_sign_of_w(discl):
    # Lap P = 0: (-w, Phi) solves as well as (w, Phi)
    plate, state, _ = discl["disclgrowth1_a"]
    r_plus = _residual_norm(plate, state.u)
    r_minus = _residual_norm(plate, _mirrored(plate, state))
    assert r_minus < 1e-8 and r_minus < 10 * r_plus + 1e-12
    # Lap P != 0: -w does not solve, and the flat state w = 0 is no solution either
    plate, state, summary = discl["disclgrowth1_e"]
    assert _residual_norm(plate, state.u) < 1e-8
    assert _residual_norm(plate, _mirrored(plate, state)) > 1e-4
    assert summary["max_abs_w"] > 1e-3
    zero = state.u.copy()
    zero.x.array[:] = 0.0
    assert _residual_norm(plate, zero) > 1e-4
    # Lap P = +pi/3 is a load -D(1+nu) Lap P < 0: the plate sags between the pinned corners
    assert summary["points"]["centre"] < 0


@pytest.mark.serial(reason=ONE_RANK)
def test_same_sign_growth_enhances_opposite_screens(discl):
    """Measured (h = 0.2): max|w| 0.667 (same sign) > 0.457 (Theta alone); curvature near the
    centre -5.99 (same), -4.82 (alone), -3.13 (opposite)."""
    alone = discl["disclgrowth1_a"][2]
    same = discl["disclgrowth2_a"][2]  # s = 1, Lap Q = +pi/3
    opposite = discl["disclgrowth2_b"][2]  # s = 1, Lap Q = -pi/3
    k = {n: d["gaussian_curvature_near"]["centre"] for n, d in
         (("alone", alone), ("same", same), ("opposite", opposite))}
    # the disclination dominates the curvature near the centre in every case
    assert all(v < 0 for v in k.values()), k
    assert same["max_abs_w"] > alone["max_abs_w"], (same["max_abs_w"], alone["max_abs_w"])
    assert abs(k["opposite"]) < abs(k["alone"]) < abs(k["same"]), k
