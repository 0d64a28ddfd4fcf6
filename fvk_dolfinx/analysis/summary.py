"""The numbers of a solved state that a run reports and the paper's claims are checked on.

:func:`state_summary` extends :meth:`fvk_dolfinx.state.FvKState.summary` (energies, max|w|,
stability) by the values at the named points, the slope jumps across the named curves, local
means of the Gaussian curvature, the spread and curvature of w per region, and the stresses'
largest and RMS values.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx import energy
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
    for n, p in pts.items():
        inside = ufl.conditional(ufl.lt((x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2,
                                        probe_radius**2), 1.0, 0.0)
        area = _integrate(plate, inside, dx)
        if area > 0:
            out["gaussian_curvature_near"][n] = _integrate(plate, inside * K, dx) / area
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
            mean = _integrate(plate, w, dxr(tag)) / area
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


def state_summary(state, probe_radius: float = 0.25) -> dict:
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
    count), ``max_abs_sigma`` and ``rms_sigma`` (per stress component).
    """
    plate = state.plate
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
    out.update(_point_numbers(state, probe_radius))
    out.update(_region_numbers(state))
    out.update(_stress_numbers(state))
    return out
