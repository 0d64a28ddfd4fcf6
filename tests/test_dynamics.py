"""Defect dynamics in physical time (issue 21, items 3-5; docs/derivations/dynamics.md).

Flat free discs (R = 1, E = 1; w clamped with D = 1 or pinned: flat), Dirac dislocations
rebuilt each step on one mesh refined along their track: a glide dipole annihilating against
the closed-form time law with the disc's images, a dislocation gliding to the free edge against
the image-force law and leaving the sheet, the stops at a clamped edge and at a pin, the kinetic
law's glide/climb split, resume from the checkpoint, 2 ranks = 1 along the whole trajectory, an
unstable flat state switched to the buckled branch, the [dynamics] table of a case file.
"""

import math
import pathlib

from mpi4py import MPI

import numpy as np
import pytest
from test_cases import write_case
from test_forces import image_force, pair_force_disc, say

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.dynamics import Mobility, evolve_defects, opposite
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.ensembles import dislocation_dipole
from fvk_dolfinx.geometry import Segment, disc
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate

B, R0, M = 0.01, 0.3, 1.0
CAPTURE = 0.12
SNES = {"snes_rtol": 1e-10}
DIPOLE = {"mobility": Mobility(glide=M), "tol": 4e-3, "capture_radius": CAPTURE}


def solve(plate, start):
    return plate.solve(start, snes_options=SNES)


def dipole_factory(comm):
    geo = disc(comm, radius=1.0, h=0.15, curves={"track": Segment((-0.2, 0.0), (0.2, 0.0))},
               refine={"track": (0.02, 0.2)})
    return lambda d: FvKPlate(geo, Material(1.0, 1.0), d, edges={"boundary": "clamped"})


def dipole_run(comm, t_end, **kw):
    return evolve_defects(dipole_factory(comm), dislocation_dipole((0, 0), R0, (B, 0.0)), t_end,
                          solve=solve, **{**DIPOLE, **kw})


def t_infinite(r):
    """The glide dipole's time from R0 to separation r in an infinite sheet: each member moves
    with M F, F = E b^2 / (pi r) (the package's 2b source), dr/dt = -2 M F."""
    return math.pi * (R0**2 - r**2) / (4 * M * B**2)


def t_disc(r, n=801):
    """The same in the unit disc with its images: int_r^R0 ds / (2 M F_disc(s)), F_disc the
    exact pair force (test_forces.pair_force_disc; Simpson's rule on n points: the integrand is
    smooth, ~1e-8 relative)."""
    s = np.linspace(r, R0, n)
    f = np.array([pair_force_disc((-v / 2, 0.0), (B, 0.0), (v / 2, 0.0), (-B, 0.0))[0]
                  for v in s])
    g = 1.0 / (2 * M * f)
    h = s[1] - s[0]
    return float(h / 3 * (g[0] + g[-1] + 4 * g[1:-1:2].sum() + 2 * g[2:-1:2].sum()))


@pytest.fixture(scope="module")
def dipole():
    return dipole_run(MPI.COMM_WORLD, 2 * t_infinite(0.0))


def test_dipole_annihilation_time(dipole):
    """A glide dipole (b = 0.01, r0 = 0.3) annihilates: both removed at the capture radius
    0.12, the event recorded with its time, the run ends "empty". Along the whole trajectory
    the time to each separation is within 2% of the closed form with the disc's images
    (measured <= 0.6%, tol 2e-3 and 4e-3 alike: the Dirac forces on this mesh are within 1-3%
    of the exact ones, test_forces); the infinite-sheet law t_inf(r) = pi (r0^2 - r^2) /
    (4 M E b^2) is 11-16% short here (printed): the images slow the dipole."""
    comm = MPI.COMM_WORLD
    gaps = [r["x_dipole-"] - r["x_dipole+"] for r in dipole.rows[:-1]]
    times = [r["t"] for r in dipole.rows[:-1]]
    errors = [abs(t - t_disc(g)) / t_disc(g) for t, g in zip(times[1:], gaps[1:], strict=True)]
    event = dipole.event("annihilation")
    t_event = t_disc(event["distance"])
    say(comm, f"\n[dipole] gaps {np.round(gaps, 4).tolist()} at t {np.round(times, 2).tolist()}"
        f"; closed form (images) {[round(t_disc(g), 2) for g in gaps]}, infinite sheet "
        f"{[round(t_infinite(g), 2) for g in gaps]}; errors {np.round(errors, 4).tolist()}; "
        f"annihilation at t = {event['t']:.2f}, distance {event['distance']:.4f} (closed form "
        f"{t_event:.2f}); t* infinite {t_infinite(0):.2f}")
    assert dipole.reason == "empty" and [e["kind"] for e in dipole.events] == ["annihilation"]
    assert event["defects"] == ["dipole+", "dipole-"] and event["distance"] < CAPTURE
    assert dipole.rows[-1]["alive"] == 0 and math.isnan(dipole.rows[-1]["x_dipole+"])
    assert max(errors) < 0.02 and abs(event["t"] - t_event) < 0.02 * t_event
    assert np.all(np.diff(gaps) < 0) and len(gaps) >= 4


@pytest.mark.slow
def test_two_ranks_equal_serial(dipole):
    """The whole dipole trajectory on COMM_WORLD and on COMM_SELF: the same steps, times and
    positions to 1e-7 (solver round-off), the same event."""
    serial = dipole_run(MPI.COMM_SELF, 2 * t_infinite(0.0))
    assert len(serial.rows) == len(dipole.rows) and serial.reason == dipole.reason
    for a, b in zip(serial.rows, dipole.rows, strict=True):
        assert abs(a["t"] - b["t"]) <= 1e-7 * max(1.0, b["t"])
        for key in ("x_dipole+", "x_dipole-", "y_dipole+"):
            assert (math.isnan(a[key]) and math.isnan(b[key])) or abs(a[key] - b[key]) < 1e-7
    assert serial.events[0]["t"] == pytest.approx(dipole.events[0]["t"], rel=1e-7)


def test_resume_from_checkpoint(dipole, mpi_tmp_path):
    """Three steps written to a folder, then resumed from its checkpoint: the rows and the
    event are those of the uninterrupted run (to 1e-7), the CSV has every row, the picture of
    the paths is written."""
    comm = MPI.COMM_WORLD
    first = dipole_run(comm, 2 * t_infinite(0.0), max_steps=3, output=mpi_tmp_path)
    assert first.reason == "steps" and len(first.rows) == 4
    rest = dipole_run(comm, 2 * t_infinite(0.0), output=mpi_tmp_path, resume=True)
    assert rest.reason == "empty" and len(rest.rows) == len(dipole.rows)
    for a, b in zip(rest.rows, dipole.rows, strict=True):
        assert a["step"] == b["step"] and abs(a["t"] - b["t"]) <= 1e-7 * max(1.0, b["t"])
    assert rest.events[0]["t"] == pytest.approx(dipole.events[0]["t"], rel=1e-7)
    if comm.rank == 0:
        lines = (mpi_tmp_path / "dynamics_trajectory.csv").read_text().splitlines()
        assert len(lines) == len(rest.rows) + 1 and lines[0].startswith("step,t,dt,pi")
        assert (mpi_tmp_path / "dynamics_paths.png").stat().st_size > 1000


def edge_factory(comm, edges, pins=None, points=None):
    points = {"p0": (-0.6, 0.0), "p1": (-0.3, 0.5), "p2": (-0.3, -0.5), **(points or {})}
    geo = disc(comm, radius=1.0, h=0.15, points=points,
               curves={"track": Segment((0.4, 0.0), (0.99, 0.0))},
               refine={"track": (0.02, 0.2)})
    pins = ["p0", "p1", "p2"] if pins is None else pins
    return lambda d: FvKPlate(geo, Material(1.0, 1.0), d, edges={"boundary": edges}, pins=pins)


def t_edge(x, x0):
    """A dislocation gliding along x (b = (B, 0)) in the unit disc, dx/dt = M E b^2 x /
    (pi (1 - x^2)) (the image force, forces.md §5): t = pi/(M E b^2) [ln(x/x0) - (x^2 -
    x0^2)/2]."""
    return math.pi / (M * B**2) * (math.log(x / x0) - 0.5 * (x**2 - x0**2))


def test_glide_to_the_free_edge(comm):
    """A dislocation at x0 = 0.6 in a free (pinned) disc glides to the edge under its image:
    the times along the path within 4% of the image-force law (measured <= 2.0% from x0 =
    0.5, the Dirac forces 2% below it), the forces within 4% of it, and it leaves the sheet
    (event "exit" where its force can no longer be measured, 0.104 from the edge, before the
    exit distance 0.1: cause "force"; the run goes on and ends "empty")."""
    x0 = 0.6
    traj = evolve_defects(edge_factory(comm, "free"), [EdgeDislocation((x0, 0.0), (B, 0.0),
                                                                       name="e")],
                          1e5, mobility=Mobility(glide=M), tol=4e-3, capture_radius=0.1,
                          solve=solve)
    rows = traj.rows[:-1]
    x = np.array([r["x_e"] for r in rows])
    errors = [abs(r["t"] - t_edge(v, x0)) / t_edge(v, x0) for r, v in zip(rows[1:], x[1:],
                                                                          strict=True)]
    f_err = [abs(r["Fx_e"] / image_force((v, 0.0), (B, 0.0))[0] - 1) for r, v in
             zip(rows, x, strict=True)]
    ev = traj.event("exit")
    say(comm, f"\n[edge] x {np.round(x, 4).tolist()} t {[round(r['t'], 2) for r in rows]} "
        f"closed form {[round(t_edge(v, x0), 2) for v in x]}; time errors "
        f"{np.round(errors, 4).tolist()}, force errors {np.round(f_err, 4).tolist()}; "
        f"exit at t = {ev['t']:.2f}, distance {ev['distance']:.4f} ({ev['cause']})")
    assert traj.reason == "empty" and [e["kind"] for e in traj.events] == ["exit"]
    assert ev["defects"] == ["e"] and ev["distance"] < 0.11 and len(rows) >= 4
    assert max(errors) < 0.04 and max(f_err) < 0.04 and np.all(np.diff(x) > 0)


# 5.7 s CPU on 2 ranks (two trajectories): each stop is decided from the defect's site (the
# same on every rank) and from where its force can still be measured, which
# test_glide_to_the_free_edge's exit checks on 2 ranks; the stops are compared serially.
@pytest.mark.serial(reason="stops decided as test_glide_to_the_free_edge's exit, which runs on "
                           "2 ranks")
def test_clamped_edge_and_pin_stop_the_run(comm):
    """The same glide towards a clamped edge stops the run with "clamped_edge" within the
    stop distance; towards a pin at (0.85, 0) (the edge free) with "pin" (where the force can
    no longer be measured, 0.104 from it); every step before the stop is kept."""
    start = [EdgeDislocation((0.7, 0.0), (B, 0.0), name="e")]
    clamped = evolve_defects(edge_factory(comm, "clamped", pins=[]), start, 1e5,
                             capture_radius=0.1, stop_distance=0.15, tol=2e-3, solve=solve)
    assert clamped.reason == "clamped_edge" and clamped.events[-1]["defects"] == ["e"]
    assert clamped.events[-1]["distance"] < 0.15 and len(clamped.rows) >= 2
    pinned = evolve_defects(edge_factory(comm, "free", pins=["p0", "p1", "p2", "stop"],
                                         points={"stop": (0.85, 0.0)}),
                            start, 1e5, capture_radius=0.05, stop_distance=0.1, tol=2e-3,
                            solve=solve)
    say(comm, f"\n[stops] {clamped.events[-1]['message']}; {pinned.events[-1]['message']}")
    # the pin's force limit (0.104 on this mesh) comes before the stop distance 0.1
    assert pinned.reason == "pin" and pinned.events[-1]["distance"] < 0.11
    assert pinned.rows[-1]["x_e"] > 0.7


def test_unstable_flat_state_switches_branch(comm):
    """With stability=True every row has the stability count; a Dirac dislocation (b = 0.01)
    in a clamped disc with D = 5e-5 (above its buckling threshold: the flat state has 2
    unstable directions) starts on the buckled branch: the "branch_switch" event at t = 0,
    then stable buckled states (max|w| ~ 0.04) at every step, the steps warm-started on that
    branch, the force below the flat one (buckling screens the dislocation: measured 5.7e-6
    against 1.04e-5)."""
    geo = disc(comm, radius=1.0, h=0.1)
    traj = evolve_defects(lambda d: FvKPlate(geo, Material(1.0, 5e-5), d,
                                             edges={"boundary": "clamped"}),
                          [EdgeDislocation((0.3, 0.0), (B, 0.0), name="e")], 1e9, max_steps=2,
                          stability=True, capture_radius=0.1)
    say(comm, f"\n[branch] {traj.events[0]['message']}; rows "
        f"{[(r['stability'], round(r['max_abs_w'], 4), r['Fx_e']) for r in traj.rows]}")
    assert [e["kind"] for e in traj.events] == ["branch_switch"] and traj.events[0]["t"] == 0
    assert "2 direction(s)" in traj.events[0]["message"]
    assert [r["stability"] for r in traj.rows] == [0, 0, 0] and traj.reason == "steps"
    assert all(r["max_abs_w"] > 0.02 for r in traj.rows)
    assert 0 < traj.rows[0]["Fx_e"] < 0.8e-5


@pytest.mark.no_mpi
def test_kinetic_law_and_refusals():
    """Glide only by default: a force across the Burgers vector moves a dislocation not at
    all; climb with its own mobility; disclinations isotropic; opposite pairs; bad settings
    named with what is allowed."""
    d = EdgeDislocation((0, 0), (0.0, 0.02))
    assert np.allclose(Mobility().velocity(d, (3.0, 4.0)), (0.0, 4.0))
    assert np.allclose(Mobility(glide=2.0, climb=0.5).velocity(d, (3.0, 4.0)), (1.5, 8.0))
    assert np.allclose(Mobility(disclination=0.1).velocity(WedgeDisclination((0, 0), 0.1),
                                                           (3.0, 4.0)), (0.3, 0.4))
    assert opposite(d, EdgeDislocation((1, 0), (0.0, -0.02)))
    assert not opposite(d, EdgeDislocation((1, 0), (0.02, 0.0)))
    assert opposite(WedgeDisclination((0, 0), 0.1), WedgeDisclination((1, 0), -0.1))
    with pytest.raises(ValueError, match="climb = -1"):
        Mobility(climb=-1)
    for kw, what in (({"tol": 0.0}, "tol = 0.0"), ({"capture_radius": -1}, "capture_radius"),
                     ({"max_steps": 0}, "max_steps = 0"), ({"dt": math.nan}, "dt = nan")):
        with pytest.raises(ValueError, match=what):
            evolve_defects(lambda x: None, [d], 1.0, **kw)
    with pytest.raises(ValueError, match="named 'a'"):
        evolve_defects(lambda x: None, [EdgeDislocation((0, 0), (B, 0), name="a")] * 2, 1.0)


DYNAMICS_CASE = """
[geometry]
builder = "disc"
radius = 1.0
h = 0.15
curves = { track = { segment = [[-0.2, 0.0], [0.2, 0.0]] } }
refine = { track = [0.025, 0.2] }

[material]
E = 1.0
D = 1.0

[[ensembles]]
type = "dipole"
centre = [0.0, 0.0]
separation = 0.3
burgers = [0.01, 0.0]
name = "pair"

[supports]
edges = { boundary = "clamped" }

[dynamics]
t_end = 2000.0
tol = 4e-3
capture_radius = 0.14
field_times = [200.0]

[output]
fields = false
pictures = false
"""


def test_case_dynamics(mpi_tmp_path):
    """[dynamics] in a case file: the dipole of an [[ensembles]] table annihilates (the event
    in the summary's "dynamics" entry, no survivor), the trajectory CSV, the picture of the
    paths and the fields at t = 200 are written; a bad [dynamics] value is named."""
    case = cases.load_case(write_case(mpi_tmp_path, DYNAMICS_CASE))
    summary = cases.run_case(case, output=mpi_tmp_path / "out", quiet=True)
    dyn = summary["dynamics"]
    assert dyn["reason"] == "empty" and dyn["survivors"] == 0
    assert [e["kind"] for e in dyn["events"]] == ["annihilation"]
    assert dyn["events"][0]["defects"] == ["pair+", "pair-"]
    out = pathlib.Path(mpi_tmp_path / "out")
    if MPI.COMM_WORLD.rank == 0:
        for f in dyn["files"]:
            assert (out / f).exists(), f
        assert list(out.glob("case_dynamics_t0*"))
    bad = DYNAMICS_CASE.replace("tol = 4e-3", "tol = -1")
    with pytest.raises(cases.CaseError, match=r"dynamics.tol: -1.0 is not allowed; it must be "
                                              "> 0"):
        cases.load_case(write_case(mpi_tmp_path, bad, "bad.toml"))




@pytest.mark.slow
def test_far_above_threshold_switches_branch(comm):
    """Item 4 far above threshold: the same dislocation with D = 5e-6 (D / E b^2 = 0.05, ten
    times below the case above): the flat state has 18 unstable directions (measured, h = 0.1)
    and Newton from it plus its softest mode lands on other unstable stationary points (before
    the ramp fallback the run stayed on the unstable flat state with no event: measured at
    D = 2e-6, 49 directions, for 2 steps); the run reaches the stable buckled branch by the ramp
    search (the event says so): stable states at both rows, max|w| > 0.01 (measured 0.042), a
    lower energy than the flat state's (measured 1.72e-5 against 3.49e-5), the force screened
    to below half the flat one (measured 2.57e-6 against 1.04e-5)."""
    geo = disc(comm, radius=1.0, h=0.1)
    start = [EdgeDislocation((0.3, 0.0), (B, 0.0), name="e")]

    def factory(d):
        return FvKPlate(geo, Material(1.0, 5e-6), d, edges={"boundary": "clamped"})

    flat = factory(start).solve(None)
    traj = evolve_defects(factory, start, 1e9, max_steps=1, stability=True, capture_radius=0.1)
    say(comm, f"\n[far] flat: {flat.stability} unstable, Pi = {flat.energies()['pi']:.5g}; "
        f"{traj.events[0]['message']}; rows "
        f"{[(r['stability'], round(r['max_abs_w'], 4), r['pi'], r['Fx_e']) for r in traj.rows]}")
    assert flat.stability >= 10 and flat.max_abs_deflection() < 1e-12
    assert [e["kind"] for e in traj.events] == ["branch_switch"] and traj.events[0]["t"] == 0
    assert f"({flat.stability} direction(s))" in traj.events[0]["message"]
    assert "ramp" in traj.events[0]["message"]
    assert [r["stability"] for r in traj.rows] == [0, 0] and traj.reason == "steps"
    assert all(r["max_abs_w"] > 0.01 for r in traj.rows)
    assert traj.rows[0]["pi"] < flat.energies()["pi"]
    assert 0 < traj.rows[0]["Fx_e"] < 0.5 * 1.04e-5  # the flat force (test above: 1.04e-5)
