"""Sheets on substrates: the Winkler foundation ``k/2 (w - f)^2`` (fvk_dolfinx.foundation;
docs/theory.md, "Elastic foundation").

Closed forms on a strip ``0 < x < L``, ``0 < y < b``, simply supported at ``x = 0, L``, free
along ``y = 0, b``, with ``nu = 0`` so that a cylindrical ``w(x)`` satisfies the free edges
exactly (no anticlastic bending) and ``[w, w] = 0`` leaves the membrane unstressed (the FvK
solution is the linear one):

* a sinusoidal substrate ``f = A sin(q x)`` (``q L`` a multiple of pi): ``w = A k/(k + D q^4)
  sin(q x)`` everywhere; ``k -> large`` pins the sheet to the substrate, ``w -> f``;
* wrinkling of the strip compressed along x (``[membrane_load] uniaxial = -1``): the flat state
  loses stability at ``N_c = min_q (D q^2 + k / q^2) = 2 sqrt(k D)``, wavelength
  ``lambda = 2 pi (D/k)^(1/4)`` (L holds a whole number of half-waves of it), against the
  package's buckling eigenproblem and the inertia of the Hessian.

The adhesion region: the term only on a tagged region (its energy against the closed-form
integral), which also holds w's rigid modes (no pins). Refusals of non-physical input.
"""

import math
import pathlib

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from dolfinx import fem

from fvk_dolfinx import cases
from fvk_dolfinx.analysis.buckling import FlatStateError, critical_strength, flat_state
from fvk_dolfinx.continuation import Continuation, Settings
from fvk_dolfinx.foundation import Foundation, parse_expression
from fvk_dolfinx.geometry import Polyline, rectangle
from fvk_dolfinx.loads import MembraneLoad
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.state import evaluate

D, K = 0.5, 8.0  # bending modulus, foundation stiffness: q* = (K/D)^(1/4) = 2, N_c = 4
E = 100.0
L, B = 2 * math.pi, 0.5  # the strip: L holds 4 half-waves of lambda = pi
H = 0.125
ENDS = {"left": "simply_supported", "right": "simply_supported"}
MATERIAL = Material(E=E, D=D, nu=0.0)
PAD = ((1.0, 0.1), (3.0, 0.1), (3.0, 0.4), (1.0, 0.4))  # an adhesion region in the strip


@pytest.fixture(scope="module")
def comm():
    return MPI.COMM_WORLD


@pytest.fixture(scope="module")
def strip(comm):
    return rectangle(comm, size=(L, B), h=H, regions={"pad": Polyline(PAD)})


def _centreline(n=301):
    x = np.linspace(0.01, L - 0.01, n)
    return x, np.column_stack([x, np.full_like(x, 0.5 * B)])


def test_sinusoidal_substrate_from_a_case_file(comm):
    """f = A sin(q x), q = 1 (an expression in the case file): w = A k/(k + D q^4) sin(q x).
    P2, h = 1/8: measured max error 5e-4 of the amplitude (rate 2: 2.2e-3 at h = 1/4)."""
    A, k = 0.01, 2.0
    case = cases.parse_case({
        "geometry": {"builder": "rectangle", "size": [L, B], "h": H},
        "material": {"E": E, "D": D, "nu": 0.0},
        "supports": {"edges": ENDS},  # no pins: the foundation holds the rigid modes
        "foundation": {"stiffness": k, "shape": f"{A} * sin(x)"},
    })
    plate = cases.build_plate(case, cases.build_geometry(case, comm))
    state = plate.solve()
    x, points = _centreline()
    amplitude = A * k / (k + D)
    w = evaluate(state.deflection, points)
    assert np.max(np.abs(w - amplitude * np.sin(x))) < 2e-3 * amplitude
    assert state.energies()["stretching"] < 1e-12 * state.energies()["bending"]  # [w, w] = 0
    assert state.stability == 0


def test_shipped_case_compressed_on_a_curved_substrate(comm):
    """cases/wrinkling_strip.toml: f = A sin(q x), q = 1/2, compressed at N = 3.6 (0.9 N_c):
    the flat state is gone, the sheet follows the substrate amplified,
    w = A k/(k + D q^4 - N q^2) sin(q x) (the compression enters through the load's Phi
    boundary values). Measured max error 1.4e-5 of the amplitude (P2, h = 1/8)."""
    case = cases.load_case(pathlib.Path(__file__).parents[1] / "cases" / "wrinkling_strip.toml")
    plate = cases.build_plate(case, cases.build_geometry(case, comm))
    state = plate.solve()
    A, q, N = 0.01, 0.5, case.solver["strength"]
    amplitude = A * K / (K + D * q**4 - N * q**2)
    x, points = _centreline()
    w = evaluate(state.deflection, points)
    assert np.max(np.abs(w - amplitude * np.sin(q * x))) < 1e-4 * amplitude
    assert state.stability == 0


def test_substrate_as_a_function(comm, strip):
    """f a dolfinx Function (P2 interpolation of A sin x): the same closed form
    w = A k/(k + D q^4) sin(q x) (measured max error 1.3e-4 of the amplitude); a Function on
    another mesh is refused."""
    A, q, k = 0.01, 1.0, 4.0
    V = fem.functionspace(strip.mesh, ("Lagrange", 2))
    f = fem.Function(V)
    f.interpolate(lambda x: A * np.sin(q * x[0]))
    state = FvKPlate(strip, MATERIAL, edges=ENDS, foundation=Foundation(k, f)).solve()
    x, points = _centreline()
    amplitude = A * k / (k + D * q**4)
    w = evaluate(state.deflection, points)
    assert np.max(np.abs(w - amplitude * np.sin(q * x))) < 1e-3 * amplitude
    other = rectangle(comm, size=(L, B), h=0.5)
    g = fem.Function(fem.functionspace(other.mesh, ("Lagrange", 1)))
    with pytest.raises(ValueError, match="another mesh"):
        FvKPlate(strip, MATERIAL, edges=ENDS, foundation=Foundation(k, g))


def test_stiff_foundation_pins_the_sheet_to_the_substrate(comm, strip):
    """k = 1e6 D q^4: w = f to 1e-6 (the closed form) plus the P2 approximation error of f
    (q h = 1/4: measured 1.2e-4 of A); the substrate given as a UFL callable."""
    A, q = 0.01, 2.0
    plate = FvKPlate(strip, MATERIAL, edges=ENDS,
                     foundation=Foundation(1e6 * D * q**4, lambda x: A * ufl.sin(q * x[0])))
    state = plate.solve()
    x, points = _centreline()
    w = evaluate(state.deflection, points)
    assert np.max(np.abs(w - A * np.sin(q * x))) < 3e-4 * A


def test_adhesion_region(comm, strip):
    """The term on the pad only: Pi at w = 0 is k/2 int_pad f^2 (closed form); a constant
    substrate on the pad alone lifts the whole free plate rigidly (w = c: the pad holds the
    rigid modes, the rest of the sheet feels no foundation)."""
    A, q, k = 0.02, 2.0, 5.0
    plate = FvKPlate(strip, MATERIAL, foundation=Foundation(k, f"{A}*sin({q}*x)", region="pad"))
    zero = plate.create_state()
    zero.set(0.0)
    (x0, y0), (x1, y1) = PAD[0], PAD[2]
    integral = A**2 * (y1 - y0) * (0.5 * (x1 - x0)
                                   - (math.sin(2 * q * x1) - math.sin(2 * q * x0)) / (4 * q))
    energies = plate.energies(zero, 0.0)
    # quadrature of a smooth integrand (degree 2p + 2 = 6) on cells of size 1/8: 1e-8
    assert energies["foundation"] == pytest.approx(0.5 * k * integral, rel=1e-8)
    assert energies["pi"] == pytest.approx(energies["foundation"], rel=1e-12)
    lifted = FvKPlate(strip, MATERIAL, foundation=Foundation(k, 0.03, region="pad")).solve()
    w = lifted.deflection.x.array
    assert np.max(np.abs(w - 0.03)) < 1e-10
    assert lifted.stability == 0


@pytest.fixture(scope="module")
def wrinkling(strip):
    plate = FvKPlate(strip, MATERIAL, edges=ENDS, foundation=Foundation(K),
                     membrane_load=MembraneLoad.uniaxial(-1.0))
    return plate, critical_strength(plate, nev=2)


def _zeros(values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Sign changes of sampled values, by linear interpolation."""
    i = np.flatnonzero(np.diff(np.sign(values)))
    return x[i] - values[i] * (x[i + 1] - x[i]) / (values[i + 1] - values[i])


def test_wrinkling_threshold_and_wavelength(wrinkling):
    """N_c = 2 sqrt(k D) = 4 and lambda = 2 pi (D/k)^(1/4) = pi (P2, h = 1/8: measured
    rel. errors 2.4e-3 and below 1e-3); the next mode is m = 5, N = D q^2 + k/q^2 at
    q = 5 pi / L."""
    plate, result = wrinkling
    assert result.lam == pytest.approx(2 * math.sqrt(K * D), rel=1e-2)
    x, points = _centreline(801)
    zeros = _zeros(evaluate(result.mode, points), x)
    wavelength = 2 * np.mean(np.diff(zeros))
    assert len(zeros) == 3  # four half-waves in L
    assert wavelength == pytest.approx(2 * math.pi * (D / K) ** 0.25, rel=1e-2)
    q5 = 5 * math.pi / L
    assert result.strengths[1] == pytest.approx(D * q5**2 + K / q5**2, rel=1e-2)


def test_wrinkling_seen_by_the_inertia(wrinkling):
    """The Hessian sees the foundation: the flat compressed strip is stable just below N_c,
    has one unstable direction just above (MUMPS LDL^T inertia)."""
    plate, result = wrinkling
    assert flat_state(plate, 0.98 * result.lam).stability == 0
    assert flat_state(plate, 1.02 * result.lam).stability == 1


def test_wrinkling_located_by_continuation(wrinkling, mpi_tmp_path):
    """Pseudo-arclength continuation of the flat compressed strip (the load's Dirichlet values
    grow along the path, the foundation is in the Hessian) locates the bifurcation at the
    eigenproblem's N_c (measured: rel. difference 1.2e-10)."""
    plate, result = wrinkling
    u0 = plate.create_state()
    u0.set(0.0)
    ds = result.lam / 3.3
    cont = Continuation(plate, mpi_tmp_path, "wrinkling",
                        Settings(ds=ds, ds_max=ds, event_tol=1e-9), verbosity=0)
    # to 1.08 N_c, below the next critical strength (m = 5, 1.10 N_c)
    path = cont.run(u0, 0.0, lam_target=1.08 * result.lam, max_special=1)
    u0.destroy()
    (bif,) = path.bifurcations
    counts = {p.lam < bif.lam: p.stability for p in path.points if p.kind != "bifurcation"}
    assert counts == {True: 0, False: 1}
    assert bif.lam == pytest.approx(result.lam, rel=1e-5)


def test_curved_substrate_has_no_flat_state(strip):
    plate = FvKPlate(strip, MATERIAL, edges=ENDS, foundation=Foundation(K, "0.01*x"),
                     membrane_load=MembraneLoad.uniaxial(-1.0))
    with pytest.raises(FlatStateError, match="curved substrate"):
        critical_strength(plate)


@pytest.mark.parametrize("stiffness, error, message", [
    (0.0, ValueError, "k = 0.0 is not allowed"),
    (-2.0, ValueError, "k = -2.0 is not allowed"),
    (float("inf"), ValueError, "k = inf is not allowed"),
    (True, TypeError, "k = True is not allowed"),
    ("1", TypeError, "k = '1' is not allowed"),
])
@pytest.mark.no_mpi
def test_bad_stiffness_is_refused(stiffness, error, message):
    with pytest.raises(error, match=message):
        Foundation(stiffness)


@pytest.mark.parametrize("text, message", [
    ("__import__('os')", "is not allowed"),
    ("x.real", "is not allowed"),
    ("z + 1", "unknown name 'z'"),
    ("sin(x", "not a valid expression"),
    ("foo(x)", "is not allowed"),
])
@pytest.mark.no_mpi
def test_bad_substrate_expressions_are_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_expression(text)


@pytest.mark.no_mpi
def test_expression_values():
    f = parse_expression("0.5*exp(-(x**2 + y**2)) + cos(pi*y) - abs(x)")
    x = np.array([[0.3, -1.0], [0.2, 0.5]])
    expected = 0.5 * np.exp(-(x[0] ** 2 + x[1] ** 2)) + np.cos(np.pi * x[1]) - np.abs(x[0])
    assert np.allclose(f.numpy(x), expected, rtol=1e-15, atol=0)


def test_bad_foundation_arguments(strip):
    with pytest.raises(TypeError, match="foundation = 2.0 is not allowed"):
        FvKPlate(strip, MATERIAL, foundation=2.0)
    with pytest.raises(ValueError, match="unknown region 'nowhere'"):
        FvKPlate(strip, MATERIAL, foundation=Foundation(1.0, region="nowhere"))
    with pytest.raises(TypeError, match="returned"):
        FvKPlate(strip, MATERIAL, foundation=Foundation(1.0, lambda x: np.zeros(3)))


@pytest.mark.parametrize("table, message", [
    ({"shape": 0.1}, "stiffness: missing"),
    ({"stiffness": 0.0}, "0.0 is not allowed; it must be > 0"),
    ({"stiffness": 1.0, "shape": "y + w"}, "unknown name 'w'"),
    ({"stiffness": 1.0, "shape": [1.0]}, "must be a number or an expression"),
    ({"stiffness": 1.0, "region": "nowhere"}, "unknown region 'nowhere'"),
    ({"stiffness": 1.0, "depth": 1.0}, "unknown key 'depth'"),
])
@pytest.mark.no_mpi
def test_case_foundation_refusals(table, message):
    base = {"geometry": {"builder": "rectangle", "size": [1.0, 1.0], "h": 0.5},
            "material": {"E": 1.0, "D": 1.0}, "supports": {}}
    with pytest.raises(cases.CaseError, match=message):
        cases.parse_case(dict(base, foundation=table))


@pytest.mark.no_mpi
def test_case_without_pins_needs_a_foundation():
    base = {"geometry": {"builder": "rectangle", "size": [1.0, 1.0], "h": 0.5},
            "material": {"E": 1.0, "D": 1.0}, "supports": {}}
    with pytest.raises(cases.CaseError, match="leaves rigid modes"):
        cases.parse_case(base)
    case = cases.parse_case(dict(base, foundation={"stiffness": 2.0, "shape": "pi/10"}))
    assert case.foundation == {"stiffness": 2.0, "shape": "pi/10", "region": None}
