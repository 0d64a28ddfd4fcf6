"""The numbers of a solved state that a run reports and the paper's claims are checked on.

:func:`state_summary` extends :meth:`fvk_dolfinx.state.FvKState.summary` (energies, max|w|,
stability) by the values at the named points, the slope jumps across the named curves, local
means of the Gaussian curvature, the spread and curvature of w per region, and the stresses'
largest and RMS values, and the soft spectrum (near-zero eigenvalues of the reduced Hessian: a
Goldstone mode, :func:`~fvk_dolfinx.analysis.symmetry.soft_spectrum`).
"""

from __future__ import annotations

import math
from typing import Any

from petsc4py import PETSc

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import energy
from fvk_dolfinx.analysis.symmetry import soft_spectrum
from fvk_dolfinx.io import derived_fields
from fvk_dolfinx.utils import global_max, global_sum, owned_subspace_dofs

__all__ = ["state_summary"]

STRESSES = ("sigma_11", "sigma_22", "sigma_12")


def _integrate(plate, expr, measure) -> float:
    return float(global_sum(plate.comm, fem.assemble_scalar(fem.form(expr * measure))))


def _owned_w(state) -> np.ndarray:
    """The owned nodal values of w."""
    local, _ = owned_subspace_dofs(state.plate.W, *state.plate.V[0])
    return state.u.x.array[local]


def _point_numbers(state, probe_radius: float) -> dict[str, dict]:
    """w at the named points, and the mean Gaussian curvature over a disc about each."""
    plate = state.plate
    pts = dict(plate.geometry.points)
    out: dict[str, dict] = {"points": {}, "gaussian_curvature_near": {}}
    if pts:
        values = state.evaluate("deflection", np.array([p[:2] for p in pts.values()]))
        out["points"] = {n: float(v) for n, v in zip(pts, values)}
    K = energy.gaussian_curvature(ufl.split(state.u)[0])
    x = ufl.SpatialCoordinate(plate.mesh)
    dx = plate.dx().reconstruct(metadata={"quadrature_degree": 4})  # the sheet (holes hook)
    # the point and the radius as Constants: two forms compiled for every point and plate
    p = fem.Constant(plate.mesh, np.zeros(2, dtype=PETSc.ScalarType))
    radius = fem.Constant(plate.mesh, PETSc.ScalarType(probe_radius))
    inside = ufl.conditional(ufl.lt((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2, radius**2),
                             1.0, 0.0)
    area_form, k_form = fem.form(inside * dx), fem.form(inside * K * dx)
    for n, xy in pts.items():
        p.value[:] = xy[:2]
        area = float(global_sum(plate.comm, fem.assemble_scalar(area_form)))
        if area > 0:
            out["gaussian_curvature_near"][n] = float(
                global_sum(plate.comm, fem.assemble_scalar(k_form))) / area
    return out


def _region_numbers(state) -> dict[str, dict]:
    """Per region: the RMS deviation of w from its mean, and the RMS of |Hess w|."""
    plate = state.plate
    geo = plate.geometry
    out: dict[str, dict] = {"w_spread": {}, "curvature_rms": {}}
    if geo.cell_tags is None:
        return out
    w = ufl.split(state.u)[0]
    hess = ufl.grad(ufl.grad(w))
    dxr = ufl.Measure("dx", plate.mesh, subdomain_data=geo.cell_tags)
    for n, tag in geo.regions.items():
        area = _integrate(plate, fem.Constant(plate.mesh, 1.0), dxr(tag))
        if area > 0:
            # the mean as a Constant: a float would compile a form for every state
            mean = fem.Constant(plate.mesh, PETSc.ScalarType(_integrate(plate, w, dxr(tag)) / area))
            var = _integrate(plate, (w - mean) ** 2, dxr(tag)) / area
            out["w_spread"][n] = math.sqrt(max(var, 0.0))
            curv = _integrate(plate, ufl.inner(hess, hess), dxr(tag)) / area
            out["curvature_rms"][n] = math.sqrt(max(curv, 0.0))
    return out


def _stress_numbers(state) -> dict[str, dict]:
    """Per stress component: the largest nodal magnitude and the RMS over the plate."""
    plate = state.plate
    fields = derived_fields(state)
    dx = plate.dx().reconstruct(metadata={"quadrature_degree": 4})  # the sheet (holes hook)
    area = _integrate(plate, fem.Constant(plate.mesh, 1.0), dx)
    out: dict[str, dict] = {"max_abs_sigma": {}, "rms_sigma": {}}
    for name in STRESSES:
        f = fields[name]
        n_owned = f.function_space.dofmap.index_map.size_local
        out["max_abs_sigma"][name] = global_max(
            plate.comm, float(np.max(np.abs(f.x.array[:n_owned]), initial=0.0)))
        out["rms_sigma"][name] = math.sqrt(max(_integrate(plate, f * f, dx) / area, 0.0))
    return out


def state_summary(state, probe_radius: float = 0.25, soft_modes: bool = True) -> dict:
    """Numbers of a state: everything of ``state.summary()`` plus what the paper's claims are
    checked on (collective).

    Keys: ``max_abs_w`` (at the nodes), ``peak_abs_w`` (the peak of the finite-element w,
    between the nodes: ``FvKState.peak_deflection``), ``w_extreme`` (the signed nodal value of
    largest magnitude), energies
    (``bending``, ``stretching``, ``pi``), ``stability``, ``newton_iterations``,
    ``slope_jumps`` (curve -> mean ``-[[d_n w]]``), ``points`` (name -> w there),
    ``gaussian_curvature_near`` (point name -> mean of det(Hess w) over the disc of radius
    ``probe_radius`` about it), ``w_spread`` (region -> RMS deviation of w from its mean
    there), ``curvature_rms`` (region -> RMS of |Hess w| over its cells; folds on facets do not
    count), ``max_abs_sigma`` and ``rms_sigma`` (per stress component), and with
    ``soft_modes`` (computed unless the state has it) ``soft_modes``: ``count`` of near-zero
    eigenvalues of the reduced Hessian, ``goldstone`` (count > 0: the state is one of a
    continuous family, e.g. any rotation of it; its orientation is the mesh's), the
    ``eigenvalues`` nearest 0, their ``gap`` and the criterion's ``ratio``
    (:class:`~fvk_dolfinx.state.SoftSpectrum`).
    """
    plate = state.plate
    failed = None
    if soft_modes and state.spectrum is None:
        try:
            soft_spectrum(plate, state)
        except (RuntimeError, PETSc.Error) as e:  # raised on every rank alike
            failed = f"not computed: {e}"
    base = state.summary()
    out: dict[str, Any] = {
        "max_abs_w": base["max_abs_w"],
        "peak_abs_w": state.peak_deflection()[0],
        "w_extreme": plate.signed_extreme(_owned_w(state)),
        "bending": base["bending"], "stretching": base["stretching"], "pi": base["pi"],
        "energy_depends_on_mesh": base["energy_depends_on_mesh"],
        "stability": base["stability"], "newton_iterations": base["newton_iterations"],
        "lam": base["lam"],
        "slope_jumps": {c: state.slope_jump(c) for c in plate.geometry.curves},
    }
    if "soft_modes" in base or failed:
        out["soft_modes"] = base.get("soft_modes", failed)
    out.update(_point_numbers(state, probe_radius))
    out.update(_region_numbers(state))
    out.update(_stress_numbers(state))
    return out
