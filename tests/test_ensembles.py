"""Defect ensembles (issue 21, item 2): the API's walls, dipoles, lattices and random ensembles
as named defect lists, the same in case files ([[ensembles]]), refusals naming the bad value,
and the names carried into the forces of a solved plate."""

import math

import numpy as np
import pytest
from test_cases import write_case

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.forces import defect_forces
from fvk_dolfinx.defects import EdgeDislocation, WedgeDisclination
from fvk_dolfinx.ensembles import (
    HEXAGONAL_DIRECTIONS,
    check_ensemble,
    defect_lattice,
    dislocation_dipole,
    dislocation_wall,
    random_dislocations,
)
from fvk_dolfinx.geometry import disc
from fvk_dolfinx.geometry.domain import DiscDomain, rectangle_domain
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate


@pytest.mark.no_mpi
def test_wall_dipole_lattice():
    """A wall: count sites spacing apart on the line, one Burgers vector, names wall0...; a
    glide dipole: opposite Burgers vectors separation apart along b; a climb dipole across
    it; a checkerboard lattice of disclinations: alternating signs, total charge zero."""
    wall = dislocation_wall((0.0, -0.3), (0.0, 2.0), 0.15, 5, (0.01, 0.0))
    assert [d.name for d in wall] == [f"wall{k}" for k in range(5)]
    assert np.allclose([d.site for d in wall], [(0.0, -0.3 + 0.15 * k) for k in range(5)])
    assert all(d.burgers == (0.01, 0.0) and d.core_radius is None for d in wall)
    glide = dislocation_dipole((0.1, 0.2), 0.3, (0.0, 0.02), core_radius=0.01, name="p")
    assert [d.name for d in glide] == ["p+", "p-"]
    assert np.allclose(glide[0].site, (0.1, 0.05)) and np.allclose(glide[1].site, (0.1, 0.35))
    assert np.allclose(np.add(glide[0].burgers, glide[1].burgers), 0.0)
    climb = dislocation_dipole((0.0, 0.0), 0.2, (0.01, 0.0), axis=(0.0, 1.0))
    assert np.allclose(climb[1].site, (0.0, 0.1))
    lat = defect_lattice((-0.2, -0.2), ((0.2, 0.0), (0.1, 0.2)), (3, 2), angle=0.1,
                         alternate=True)
    assert len(lat) == 6 and all(isinstance(d, WedgeDisclination) for d in lat)
    assert lat[3].name == "lattice1_1" and np.allclose(lat[3].site, (0.1, 0.0))
    assert math.isclose(sum(d.angle for d in lat), 0.0, abs_tol=1e-15)


@pytest.mark.no_mpi
def test_random_ensemble():
    """round(density x area) dislocations inside the region (at least margin in), min_distance
    apart, Burgers vectors of the given length along the hexagonal directions, neutral (total
    zero); the same seed gives the same ensemble, another seed another."""
    region = DiscDomain((0.0, 0.0), 0.8)
    kw = {"seed": 7, "min_distance": 0.08, "margin": 0.1}
    ens = random_dislocations(region, 40.0, 0.01, **kw)
    n = round(40.0 * math.pi * 0.64)
    assert len(ens) == n + n % 2
    sites = np.array([d.site for d in ens])
    assert np.all(np.hypot(*sites.T) < 0.7)
    gaps = np.linalg.norm(sites[:, None] - sites[None], axis=2) + np.eye(len(ens))
    assert gaps.min() >= 0.08
    b = np.array([d.burgers for d in ens])
    assert np.allclose(np.linalg.norm(b, axis=1), 0.01) and np.allclose(b.sum(axis=0), 0.0)
    angles = np.mod(np.arctan2(b[:, 1], b[:, 0]), np.pi)
    assert all(min(abs(a - d) for d in HEXAGONAL_DIRECTIONS + (math.pi,)) < 1e-12
               for a in angles)
    again = random_dislocations(region, 40.0, 0.01, **kw)
    assert [d.site for d in again] == [d.site for d in ens]
    other = random_dislocations(region, 40.0, 0.01, **{**kw, "seed": 8})
    assert [d.site for d in other] != [d.site for d in ens]
    box = random_dislocations(rectangle_domain((0, 0), (2, 1)), 5.0, 0.01, seed=1,
                              neutral=False)
    assert len(box) == 10 and all(0 < d.site[0] < 2 and 0 < d.site[1] < 1 for d in box)


@pytest.mark.no_mpi
def test_refusals():
    """Bad values named with what is allowed; a member outside the domain refused with its
    name and site; repeated names refused; an ensemble that cannot fit its min_distance."""
    for call, what in (
            (lambda: dislocation_wall((0, 0), (1, 0), -0.1, 3, (0.01, 0)), "spacing = -0.1"),
            (lambda: dislocation_wall((0, 0), (0, 0), 0.1, 3, (0.01, 0)), "direction"),
            (lambda: dislocation_wall((0, 0), (1, 0), 0.1, 2.5, (0.01, 0)), "count = 2.5"),
            (lambda: dislocation_dipole((0, 0), 0.1, (0, 0)), "burgers = \\[0, 0\\]"),
            (lambda: defect_lattice((0, 0), ((1, 0), (2, 0)), (2, 2), angle=0.1), "parallel"),
            (lambda: defect_lattice((0, 0), ((1, 0), (0, 1)), (2, 2)), "exactly one"),
            (lambda: random_dislocations(DiscDomain((0, 0), 1), 1.0, 0.01, seed=-1), "seed"),
            (lambda: random_dislocations(DiscDomain((0, 0), 1), 0.01, 0.01, seed=1),
             "gives no dislocation"),
            (lambda: random_dislocations(DiscDomain((0, 0), 0.3), 500.0, 0.01, seed=1,
                                         min_distance=0.1), "fit"),
            (lambda: EdgeDislocation((0, 0), (0.01, 0), name=3), "name = 3")):
        with pytest.raises(ValueError, match=what):
            call()
    wall = dislocation_wall((0.0, 0.5), (0.0, 1.0), 0.2, 4, (0.01, 0.0))
    with pytest.raises(ValueError, match=r"defect 3 'wall3' at \[0.0, 1.1\d*\] lies outside "
                                         "the disc of radius 1"):
        check_ensemble(wall, DiscDomain((0.0, 0.0), 1.0))
    with pytest.raises(ValueError, match="share the name 'wall0'"):
        check_ensemble(wall + wall[:1])
    assert len(check_ensemble(wall[:2], DiscDomain((0.0, 0.0), 1.0))) == 2


def test_names_in_forces(comm):
    """A solved plate with a glide dipole: the forces carry the members' names, and the glide
    components attract, equal and opposite by symmetry to 1% (the unstructured mesh is not
    symmetric: measured 3e-3)."""
    geo = disc(comm, radius=1.0, h=0.1)
    plate = FvKPlate(geo, Material(1.0, 1.0), dislocation_dipole((0, 0), 0.5, (0.01, 0.0)),
                     edges={"boundary": "clamped"})
    found = defect_forces(plate.solve(snes_options={"snes_rtol": 1e-10}))
    assert [f["name"] for f in found] == ["dipole+", "dipole-"]
    assert found[0]["force"][0] > 0 > found[1]["force"][0]
    assert math.isclose(found[0]["force"][0], -found[1]["force"][0], rel_tol=0.01)
    plate.destroy()


ENSEMBLE_CASE = """
[geometry]
builder = "disc"
radius = 1.0
h = 0.2

[material]
E = 1.0
D = 1.0

[[defects]]
type = "edge_dislocation"
site = [0.0, -0.5]
burgers = [0.01, 0.0]
name = "lonely"

[[ensembles]]
type = "wall"
start = [0.0, -0.2]
direction = [0.0, 1.0]
spacing = 0.2
count = 3
burgers = [0.01, 0.0]

[[ensembles]]
type = "random"
density = 3.0
magnitude = 0.01
seed = 3
margin = 0.2
name = "r"

[supports]
edges = { boundary = "clamped" }
"""


def test_case_ensembles(mpi_tmp_path):
    """[[ensembles]] in a case file: the members built after the [[defects]] (names wall0...,
    r0...), the random one reproducible; bad values, a member outside the disc and a name
    taken twice each reported with its key, what is wrong and what is allowed."""
    case = cases.load_case(write_case(mpi_tmp_path, ENSEMBLE_CASE))
    built = cases.build_defects(case)
    n_random = round(3.0 * math.pi) + round(3.0 * math.pi) % 2
    assert [d.name for d in built[:4]] == ["lonely", "wall0", "wall1", "wall2"]
    assert [d.name for d in built[4:]] == [f"r{k}" for k in range(n_random)]
    assert [d.site for d in cases.build_defects(case)] == [d.site for d in built]
    bad = (ENSEMBLE_CASE.replace("spacing = 0.2", "spacing = -0.2")
           .replace('type = "random"', 'type = "cloud"'))
    with pytest.raises(cases.CaseError) as err:
        cases.load_case(write_case(mpi_tmp_path, bad, "bad.toml"))
    text = str(err.value)
    assert "ensembles[0].spacing: -0.2 is not allowed; it must be > 0" in text
    assert "ensembles[1].type: 'cloud' is not allowed; allowed: wall, dipole, lattice, random" \
        in text
    outside = ENSEMBLE_CASE.replace("count = 3", "count = 8")
    with pytest.raises(cases.CaseError, match=r"ensembles\[0\]: the member 'wall6' at \[0.0, "
                                              r"1.0\] lies outside the disc of radius 1"):
        cases.load_case(write_case(mpi_tmp_path, outside, "outside.toml"))
    twice = ENSEMBLE_CASE.replace('name = "lonely"', 'name = "wall1"')
    with pytest.raises(cases.CaseError, match="the member 'wall1' has the name of defects"):
        cases.load_case(write_case(mpi_tmp_path, twice, "twice.toml"))
