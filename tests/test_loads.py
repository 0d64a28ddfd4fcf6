"""Applied membrane loads (fvk_dolfinx.loads; docs/theory.md, "Applied membrane loads").

A uniform far-field stress enters through Phi's outer boundary values, ``Phi = lam Phi_ff``
(strong) and ``d_n Phi = lam d_n Phi_ff`` (Nitsche). Checks: the flat state carries exactly the
applied stress (biaxial, shear, uniaxial at an angle, on a rectangle and on a disc); the
classic buckling of a simply supported plate under uniaxial compression, ``N_cr = k pi^2 D/b^2``
with ``k = (m b/a + a/(m b))^2`` (Timoshenko & Gere, Theory of elastic stability, sec. 9.2):
4 for a square, 4.340 with m = 2 half-waves for a = 1.5 b; the strength derivative of the
residual (continuation's dF/dlam, whose Dirichlet part grows with lam) against central
differences; the case-file table and its refusals.
"""

import math

from mpi4py import MPI

import numpy as np
import pytest
from dolfinx.fem.petsc import set_bc

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.buckling import critical_strength, flat_state
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import disc, rectangle
from fvk_dolfinx.loads import MembraneLoad
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.state import evaluate

D = 1.0
E = 100.0  # E does not enter the flat buckling problem (Phi_ff is exact); any value will do
SS = {e: "simply_supported" for e in ("bottom", "right", "top", "left")}


@pytest.fixture(scope="module")
def comm():
    return MPI.COMM_WORLD


def _stress_range(state) -> tuple[np.ndarray, np.ndarray]:
    """Global min and max of each DG stress component (sigma_11, sigma_12, sigma_21, sigma_22)."""
    s = state.stresses().x.array.reshape(-1, 4)
    comm = state.plate.comm
    lo = np.min(comm.allgather(s.min(axis=0) if len(s) else np.full(4, np.inf)), axis=0)
    hi = np.max(comm.allgather(s.max(axis=0) if len(s) else np.full(4, -np.inf)), axis=0)
    return lo, hi


@pytest.mark.parametrize("load", [MembraneLoad.biaxial(0.3, -0.2), MembraneLoad.shear(0.25),
                                  MembraneLoad.uniaxial(-0.4, angle=math.pi / 5),
                                  MembraneLoad(0.3, -0.2, 0.1)],
                         ids=["biaxial", "shear", "uniaxial_oblique", "general"])
def test_flat_plate_carries_the_applied_stress(comm, load):
    """A flat plate with no source: sigma = lam sigma_ff everywhere, to rounding (Phi_ff is
    quadratic, held exactly by P2), and w = 0."""
    geo = rectangle(comm, size=(1.0, 0.7), h=0.2)
    lam = 0.7
    plate = FvKPlate(geo, Material(E=E, D=D), edges=SS, membrane_load=load, strength=lam)
    state = plate.solve()
    lo, hi = _stress_range(state)
    expected = lam * load.stress.reshape(-1)
    # rounding of a linear solve with condition ~ h^-4: 1e-10 of the stress
    assert np.max(np.abs(lo - expected)) < 1e-10 * np.max(np.abs(expected))
    assert np.max(np.abs(hi - expected)) < 1e-10 * np.max(np.abs(expected))
    assert state.max_abs_deflection() == 0.0


def test_applied_stress_on_a_curved_boundary(comm):
    """The same on a disc (free edge, three pins): the polygonal boundary's Phi values and
    normal slopes are those of the exact quadratic, so the flat stress is still exact."""
    geo = disc(comm, radius=1.0, h=0.25, points={"a": (0.0, 0.0), "b": (0.5, 0.0),
                                                 "c": (0.0, 0.5)})
    load = MembraneLoad(-0.5, 0.2, 0.3)
    state = flat_state(FvKPlate(geo, Material(E=E, D=0.01), pins=["a", "b", "c"],
                                membrane_load=load), lam=1.0)
    lo, hi = _stress_range(state)
    assert np.max(np.abs(lo - load.stress.reshape(-1))) < 1e-10
    assert np.max(np.abs(hi - load.stress.reshape(-1))) < 1e-10


def _half_waves(mode, start, end, n=401) -> int:
    """Half-waves of a buckling mode along a segment: sign changes of its values + 1."""
    t = np.linspace(0.02, 0.98, n)[:, None]
    values = evaluate(mode, (1 - t) * np.asarray(start) + t * np.asarray(end))
    values = values[np.abs(values) > 1e-6 * np.max(np.abs(values))]
    return int(np.count_nonzero(np.diff(np.sign(values)))) + 1


def test_simply_supported_square_uniaxial_buckling(comm):
    """N_cr = 4 pi^2 D / b^2 with one half-wave each way, from a case file (the
    [membrane_load] table) and from the API alike."""
    case = cases.parse_case({
        "geometry": {"builder": "rectangle", "corner": [0.0, 0.0], "size": [1.0, 1.0],
                     "h": 0.125},
        "material": {"E": E, "D": D, "nu": 0.3},
        "supports": {"edges": SS},
        "solver": {"degree": 3},
        "membrane_load": {"uniaxial": -1.0},
    })
    plate = cases.build_plate(case, cases.build_geometry(case, comm))
    assert plate.membrane_load.sxx == -1.0 and plate.membrane_load.syy == 0.0
    result = critical_strength(plate, nev=2)
    exact = 4 * math.pi**2 * D
    # P3, h = 1/8: measured rel. error 5.7e-5 (1.2e-5 at h = 1/12: rate 4)
    assert result.lam == pytest.approx(exact, rel=3e-4)
    # the next mode: m = 2, k = (2 + 1/2)^2 = 6.25
    assert result.strengths[1] == pytest.approx(6.25 * math.pi**2 * D, rel=1e-3)  # 3.8e-4
    assert _half_waves(result.mode, (0.0, 0.5), (1.0, 0.5)) == 1
    assert _half_waves(result.modes[1], (0.0, 0.5), (1.0, 0.5)) == 2


def test_biaxial_and_shear_buckling_of_a_square(comm):
    """Simply supported square, P3, h = 1/8. Equibiaxial compression: N_cr = 2 pi^2 D/b^2
    (mode (1, 1); next (1, 2) at 5 pi^2 D/b^2), measured rel. errors 1.2e-4 and 3.4e-4. Pure
    shear: k_s = 9.34 (Timoshenko & Gere, sec. 9.7, an energy-method value; measured 9.334 at
    h = 1/8, 9.327 at h = 1/12), the same for +tau and -tau (the mirror x -> -x)."""
    geo = rectangle(comm, size=(1.0, 1.0), h=0.125)
    biaxial = FvKPlate(geo, Material(E=E, D=D), edges=SS, degree=3,
                       membrane_load=MembraneLoad.biaxial(-1.0))
    result = critical_strength(biaxial, nev=2)
    assert result.strengths[0] == pytest.approx(2 * math.pi**2 * D, rel=5e-4)
    assert result.strengths[1] == pytest.approx(5 * math.pi**2 * D, rel=1e-3)
    shear = FvKPlate(geo, Material(E=E, D=D), edges=SS, degree=3,
                     membrane_load=MembraneLoad.shear(1.0))
    positive = critical_strength(shear).lam
    negative = critical_strength(shear, sign=-1).lam
    assert positive / math.pi**2 == pytest.approx(9.34, rel=5e-3)
    # the same to discretisation error (the unstructured mesh is not mirror symmetric):
    # measured 1.9e-5
    assert negative == pytest.approx(-positive, rel=1e-4)


def test_rectangle_buckles_in_two_half_waves(comm):
    """a = 1.5 b: m = 2 wins (k = (2/1.5 + 1.5/2)^2 = 4.340 against 4.694 for m = 1); the flat
    state is stable below N_cr and has one unstable direction above it (inertia)."""
    a, b = 1.5, 1.0
    geo = rectangle(comm, size=(a, b), h=1.0 / 6)
    plate = FvKPlate(geo, Material(E=E, D=D), edges=SS, degree=3,
                     membrane_load=MembraneLoad.uniaxial(-1.0))
    result = critical_strength(plate, nev=2)
    k = {m: (m * b / a + a / (m * b)) ** 2 for m in (1, 2)}
    assert result.lam == pytest.approx(k[2] * math.pi**2 * D / b**2, rel=5e-4)
    assert result.strengths[1] == pytest.approx(k[1] * math.pi**2 * D / b**2, rel=5e-4)
    assert _half_waves(result.mode, (0.0, 0.5), (a, 0.5)) == 2
    assert _half_waves(result.mode, (0.75 * a, 0.0), (0.75 * a, b)) == 1
    assert flat_state(plate, 0.98 * result.lam).stability == 0
    assert flat_state(plate, 1.02 * result.lam).stability == 1


def test_strength_derivative_matches_differences(comm):
    """dF/dlam of continuation (with the load's growing Dirichlet values and a foundation)
    against central differences of the residual at an arbitrary state whose Phi boundary
    values are those of lam: F is quadratic in lam at fixed x (the Nitsche penalty of
    g = lam d_n Phi_ff, the lifting of lam Phi_ff), so the difference is exact up to rounding
    (1e-8 relative)."""
    geo = rectangle(comm, size=(1.0, 1.0), h=0.25)
    plate = FvKPlate(geo, Material(E=E, D=D), edges={"left": "clamped"},
                     foundation=Foundation(3.0), membrane_load=MembraneLoad(-1.0, 0.5, 0.2))
    x = plate.create_state()
    rng = np.random.default_rng(3 + comm.rank)
    x.array[:] = rng.uniform(-0.1, 0.1, x.getLocalSize())
    x.ghostUpdate()
    lam, step = 0.8, 1e-3
    plate.set_state(x, lam)  # a state consistent with its Dirichlet values at lam
    set_bc(x, plate.bcs)  # (continuation's iterates are: Newton's first step makes them so)
    x.ghostUpdate()
    out, Fp, Fm = (plate.create_residual() for _ in range(3))
    plate.dF_dlam(x, lam, out)
    plate.residual(x, lam + step, Fp)
    plate.residual(x, lam - step, Fm)
    Fp.axpy(-1.0, Fm)
    Fp.scale(1.0 / (2 * step))
    Fp.axpy(-1.0, out)
    assert Fp.norm() < 1e-8 * out.norm()
    assert out.norm() > 0


def test_bad_loads_are_refused():
    with pytest.raises(ValueError, match="sxx = nan"):
        MembraneLoad(float("nan"))
    with pytest.raises(ValueError, match="stress = 'big'"):
        MembraneLoad.uniaxial("big")
    with pytest.raises(TypeError, match="membrane_load = 1.0 is not allowed"):
        FvKPlate(rectangle(MPI.COMM_WORLD, h=1.0), Material(E=1.0, D=1.0), edges=SS,
                 membrane_load=1.0)


@pytest.mark.parametrize("table, message", [
    ({"uniaxial": -1.0, "shear": 1.0}, "exactly one of"),
    ({}, "exactly one of"),
    ({"biaxial": 1.0, "angle": 0.3}, "angle is the direction of a uniaxial load"),
    ({"stress": [1.0, 2.0]}, "must be a list of 3 finite numbers"),
    ({"shear": "lots"}, "is not a number"),
    ({"uniaxial": -1.0, "direction": 1.0}, "unknown key 'direction'"),
])
@pytest.mark.no_mpi
def test_case_membrane_load_refusals(table, message):
    base = {"geometry": {"builder": "rectangle", "size": [1.0, 1.0], "h": 0.5},
            "material": {"E": 1.0, "D": 1.0}, "supports": {"edges": SS}}
    with pytest.raises(cases.CaseError, match=message):
        cases.parse_case(dict(base, membrane_load=table))


@pytest.mark.no_mpi
def test_case_membrane_load_forms():
    base = {"geometry": {"builder": "rectangle", "size": [1.0, 1.0], "h": 0.5},
            "material": {"E": 1.0, "D": 1.0}, "supports": {"edges": SS}}
    forms = {"biaxial": (2.0, {"sxx": 2.0, "syy": 2.0, "sxy": 0.0}),
             "shear": (0.5, {"sxx": 0.0, "syy": 0.0, "sxy": 0.5}),
             "stress": ([1.0, 2.0, 3.0], {"sxx": 1.0, "syy": 2.0, "sxy": 3.0})}
    for kind, (value, expected) in forms.items():
        assert cases.parse_case(dict(base, membrane_load={kind: value})).membrane_load \
            == expected
    oblique = cases.parse_case(dict(base, membrane_load={"uniaxial": -2.0, "angle": "pi/2"}))
    assert oblique.membrane_load["syy"] == pytest.approx(-2.0)
    assert abs(oblique.membrane_load["sxx"]) < 1e-15
