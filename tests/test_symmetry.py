"""Continuous symmetries (issue 25 item 4): a saddle disclination (angle 0.3) at the centre of a
free disc (E = 1000, D = 1, three pins at r = 0.9) buckles into a saddle of any orientation.
The mesh (h = 0.2) breaks the circle of states into a stable one and one with one unstable
direction, 8.8e-5 apart in Pi (1.5e-4 relative), each with a near-zero eigenvalue (+-2.1e-5,
the next 0.13): the orbit is one family, flagged, explored once; a disc with the defect off
the centre by 0.6 and edge1 (tests/test_equilibria.py) get no flag.
"""

import math

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem

from fvk_dolfinx import cases, compat
from fvk_dolfinx.analysis import deflated_continuation as dc
from fvk_dolfinx.analysis import equilibria as eq
from fvk_dolfinx.analysis import symmetry
from fvk_dolfinx.analysis.buckling import buckling_modes
from fvk_dolfinx.defects import WedgeDisclination
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.state import evaluate
from fvk_dolfinx.utils import global_sum

comm = MPI.COMM_WORLD
H = 0.2
PINS = {f"p{i}": (0.9 * math.cos(math.pi / 2 + 2 * math.pi * i / 3),
                  0.9 * math.sin(math.pi / 2 + 2 * math.pi * i / 3)) for i in range(3)}
# The budget that reaches the orbit at h = 0.2: the flat state, its pencil modes (the second
# one lands on the orbit's saddle), the descent from there (to the orbit's minimum).
BUDGET = {"starts": ("flat", "modes"), "modes": 2, "max_solves": 12}


def disc_plate(offset: float = 0.0, mesh_comm=comm):
    geo = disc(mesh_comm, h=H, points={"o": (offset, 0.0), **PINS})
    return FvKPlate(geo, Material(E=1000.0, D=1.0, nu=0.3), [WedgeDisclination("o", 0.3)],
                    pins=tuple(PINS))


def run(plate):
    lines = []
    res = eq.equilibria(plate, log=lines.append, **BUDGET)
    return res, lines


@pytest.fixture(scope="module")
def centred():
    plate = disc_plate()
    res, lines = run(plate)
    return plate, res, lines


def buckled(res):
    return [e for e in res.found if e.max_abs_w > 0]


def rotation_tangent(plate, state, centre) -> np.ndarray:
    """``d w / d theta`` of the state rotated about ``centre`` (owned nodal values), minus the
    affine function equal to it at the pins (the rigid motion that keeps the pins at w = 0):
    the tangent of the orbit, an independent prediction of the Goldstone mode."""
    V0 = plate.V[0][0]
    w, x = state.u.sub(0), ufl.SpatialCoordinate(plate.mesh)
    t = fem.Function(V0)
    t.interpolate(fem.Expression((x[0] - centre[0]) * w.dx(1) - (x[1] - centre[1]) * w.dx(0),
                                 compat.interpolation_points(V0)))
    pins = np.array(list(PINS.values()))
    a = np.linalg.solve(np.column_stack([np.ones(3), pins]), evaluate(t, pins))
    n = V0.dofmap.index_map.size_local
    X = V0.tabulate_dof_coordinates()[:n]
    return t.x.array[:n] - (a[0] + a[1] * X[:, 0] + a[2] * X[:, 1])


def cosine(a, b) -> float:
    dot = global_sum(comm, float(np.dot(a, b)))
    return abs(dot) / math.sqrt(global_sum(comm, float(a @ a)) * global_sum(comm, float(b @ b)))


def test_goldstone_flag_on_the_centred_disclination(centred):
    """Both buckled states have one near-zero eigenvalue (gap 1.6e-4 < GOLDSTONE_RATIO = 1e-3:
    measured 2.085e-5, next 0.1307), positive for the stable one, negative for the other; its
    mode is the rotation about the defect (|cos| with the rotation tangent: measured 1.0000,
    required 0.999); the flat state has none. The state's summary says so."""
    plate, res, _ = centred
    flat = [e for e in res.found if e.max_abs_w == 0]
    assert len(flat) == 1 and flat[0].soft_modes == 0
    states = buckled(res)
    assert {e.stability for e in states} == {0, 1}
    for e in states:
        spec = e.state.spectrum
        assert e.soft_modes == spec.soft == 1
        assert spec.gap < symmetry.GOLDSTONE_RATIO
        mu = spec.eigenvalues[0]
        assert (mu > 0) == (e.stability == 0)
        assert abs(mu) == pytest.approx(2.09e-5, rel=0.05)  # measured 2.085e-5, 2.098e-5
        if e.start.startswith("w -> -w"):
            continue
        (mu_m, mode), = buckling_modes(plate, e.state, nev=1, nearest_zero=True)
        assert mu_m == pytest.approx(mu, rel=1e-6)
        n = mode.function_space.dofmap.index_map.size_local
        assert cosine(mode.x.array[:n], rotation_tangent(plate, e.state, (0.0, 0.0))) > 0.999
    summary = states[0].state.summary()
    assert summary["soft_modes"]["goldstone"] and summary["soft_modes"]["count"] == 1


def test_the_orbit_is_one_family_explored_once(centred):
    """Today's two families (stable, 1 unstable) are one, flagged as an orbit; the Pi split is
    the one the soft eigenvalue allows (|dPi| <= |mu| d^2, measured |dPi| = 8.8e-5 against
    |mu| d^2 = 3.5e-4, d the distance of the nodal w); the descent from the orbit's saddle
    stops once its copy is found (the starts along the soft mode skipped, no repeat from a
    copy)."""
    plate, res, lines = centred
    states = buckled(res)
    assert len(states) == 4  # two states and their w -> -w images
    assert len({e.family for e in states}) == 1 and all(e.orbit for e in states)
    assert not any(e.orbit for e in res.found if e.max_abs_w == 0)
    rows = res.table()
    assert {r["soft_modes"] for r in rows} == {0, 1}
    assert all(r["orbit"] == (r["soft_modes"] == 1) for r in rows)
    stable = next(e for e in states if e.stability == 0)
    saddle = next(e for e in states if e.stability == 1)
    assert saddle.pi - stable.pi == pytest.approx(8.8e-5, rel=0.02)  # measured 8.80e-5
    centre = symmetry.symmetry_centre(plate)
    ka, kb = (symmetry.OrbitKey.of(e.state, centre) for e in (stable, saddle))
    assert symmetry.same_orbit(comm, ka, kb, signs=(1.0, -1.0))
    d2 = min(global_sum(comm, float(np.sum((ka.w - s * kb.w) ** 2))) for s in (1.0, -1.0))
    # an orbit whose energy varies as A cos(n theta): |dPi| / (|mu| d^2) = 1/(2 n^2 sin^2(pi/2n)),
    # in (2/pi^2, 1/2] (symmetry.same_orbit); measured 0.25 (n = 2)
    assert 0.1 < (saddle.pi - stable.pi) / (abs(ka.spectrum.eigenvalues[0]) * d2) < 0.5
    spread = np.abs(ka.invariants - kb.invariants) / np.abs(ka.invariants)
    assert np.max(spread) < 0.1 * symmetry.INVARIANT_RTOL  # measured 6.2e-4
    skipped = [m for m in lines if "skipped (along the soft mode" in m]
    assert len(skipped) >= 3, lines  # measured 3 in this budget (6 in the default one)
    joined = [m for m in lines if "on the orbit of family" in m]
    assert len(joined) == 1


def test_no_flag_without_the_symmetry(mpi_tmp_path):
    """The defect off the centre by 0.6 breaks the rotation: the softest eigenvalue of its
    buckled states is 4e-3 ... 6e-3 of the next (measured), above GOLDSTONE_RATIO; no flag, no
    orbit, the stable state and the one with an unstable direction stay two families."""
    plate = disc_plate(offset=0.6)
    res, _ = run(plate)
    states = buckled(res)
    assert {e.stability for e in states} == {0, 1}
    for e in res.found:
        assert e.soft_modes == 0 and not e.orbit
        assert e.state.spectrum.gap != e.state.spectrum.gap  # nan: none soft
        mu = sorted(abs(v) for v in e.state.spectrum.eigenvalues)
        assert mu[0] > symmetry.GOLDSTONE_RATIO * mu[1]
    fams = {e.stability: e.family for e in states}
    assert fams[0] != fams[1]


def test_deflated_continuation_carries_one_branch_for_the_orbit(centred, mpi_tmp_path):
    """From both orbit states at lam = 1 to 1.05: one branch (soft, standing for the orbit),
    the other state and the copies deflation finds dropped (today: four branches on top of
    each other, the two states and their w -> -w images)."""
    plate, res, _ = centred
    stable = next(e for e in buckled(res) if e.stability == 0 and e.start[0] == "#")
    saddle = next(e for e in buckled(res) if e.stability == 1 and e.start[0] == "#")
    lines = []
    out = dc.deflated_continuation(plate, [1.0, 1.05], mpi_tmp_path, "orbit",
                                   initial=[stable.state, saddle.state], repeat=1,
                                   log=lines.append)
    assert len(out.branches) == 1, lines
    b = out.branches[0]
    assert b.soft_modes == 1 and b.copies >= 1 and b.active
    assert b.points[0].stability == 0


def test_serial_and_two_ranks_agree(centred):
    """The same table on this communicator and on one rank (COMM_SELF)."""
    _, res, _ = centred
    ser, _ = run(disc_plate(mesh_comm=MPI.COMM_SELF))
    a, b = res.table(), ser.table()
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        for k in ("family", "stability", "soft_modes", "orbit", "order"):
            assert ra[k] == rb[k]
        assert ra["pi"] == pytest.approx(rb["pi"], rel=1e-9)


CASE = """
[case]
name = "orbit"
title = "Saddle disclination at the centre of a pinned disc"
[geometry]
builder = "disc"
h = 0.2
points = {{ o = [0.0, 0.0], {pins} }}
[material]
E = 1000.0
D = 1.0
nu = 0.3
[[defects]]
type = "wedge_disclination"
site = "o"
angle = 0.3
[supports]
pins = ["p0", "p1", "p2"]
"""


def test_case_json_reports_the_goldstone_mode(mpi_tmp_path):
    """The case runner's JSON: ``soft_modes`` with the count, the flag and the eigenvalues
    (the stable state: 2.09e-5 first), and a note in the log."""
    pins = ", ".join(f"{k} = [{x!r}, {y!r}]" for k, (x, y) in PINS.items())
    path = mpi_tmp_path / "orbit.toml"
    if comm.rank == 0:
        path.write_text(CASE.format(pins=pins))
    comm.barrier()
    summary = cases.run_case(path, comm, output=mpi_tmp_path / "out", quiet=True,
                             pictures=False, fields=False)
    soft = summary["soft_modes"]
    assert soft["goldstone"] and soft["count"] == 1 and summary["stability"] == 0
    assert soft["eigenvalues"][0] == pytest.approx(2.09e-5, rel=0.05)
    assert soft["gap"] < soft["ratio"] == symmetry.GOLDSTONE_RATIO
    rows = summary["search"]["equilibria"]
    assert any(r["orbit"] for r in rows)
