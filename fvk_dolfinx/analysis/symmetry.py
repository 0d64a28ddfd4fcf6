"""Continuous symmetries of equilibria (issue 25 item 4): near-zero eigenvalues of the reduced
Hessian (Goldstone modes) and the grouping of the copies of one state along such a symmetry
(e.g. the rotations of a buckled saddle about a disclination at the centre of a disc) into one
family.

- :func:`soft_spectrum`: the eigenvalues nearest zero of a state's reduced Hessian and how many
  are near zero relative to the rest (:class:`~fvk_dolfinx.state.SoftSpectrum`, kept on the
  state);
- :func:`shape_invariants`: energies and radial moments about the symmetry centre of
  quantities that neither a rotation about it nor an added affine function (the rigid motion
  that pins impose) changes;
- :class:`OrbitKey` and :func:`same_orbit`: the rule that puts two equilibria on one orbit.

Criteria and measurements: docs/EQUILIBRIA.md, "Continuous symmetries".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import ufl
from dolfinx import fem

from fvk_dolfinx.analysis.buckling import buckling_modes
from fvk_dolfinx.state import SoftSpectrum
from fvk_dolfinx.utils import bounding_box, global_sum, owned_subspace_dofs

__all__ = [
    "GOLDSTONE_RATIO",
    "INVARIANT_RTOL",
    "OrbitKey",
    "same_orbit",
    "shape_invariants",
    "soft_spectrum",
    "symmetry_centre",
]

# A soft eigenvalue is at least 1000 times smaller in magnitude than the next one. Measured
# (docs/EQUILIBRIA.md, "Continuous symmetries"): the saddle disclination at the centre of a
# pinned disc, 1.6e-4 (h = 0.2), 4.8e-6 (h = 0.1), 1.5e-7 (h = 0.3); off the centre by 0.3,
# 2.3e-4 (still a near-rotation about the defect: its soft mode is the rotation to 0.998);
# by 0.6, 6e-3; edge1's equilibria (b = 0.025, h = 0.3), 3e-2 and more.
GOLDSTONE_RATIO = 1e-3
# Two copies of one orbit on a mesh that breaks the symmetry: their invariants agree to
# 6e-4 (h = 0.2); the next-closest distinct states of that disc differ by 3e-2 ... 5e-2.
INVARIANT_RTOL = 1e-2


def soft_spectrum(plate, state, nev: int = 4, ratio: float = GOLDSTONE_RATIO) -> SoftSpectrum:
    """The ``nev`` eigenvalues of smallest magnitude of the reduced Hessian of ``state``
    (:func:`~fvk_dolfinx.analysis.buckling.buckling_modes` with ``nearest_zero``) and the
    number ``soft`` of near-zero ones: the smallest j with ``|mu_j| <= ratio |mu_(j+1)|``
    (sorted by magnitude; 0 if there is no such gap among the ``nev``). Also stored as
    ``state.spectrum``. Collective.

    A soft eigenvalue is a direction along which the energy is flat to that ratio: the
    tangent of a continuous family of equilibria (a Goldstone mode of a symmetry the mesh
    breaks only slightly), or a state at a bifurcation.
    """
    if not 0 < ratio < 1:
        raise ValueError(f"ratio = {ratio!r}: the Goldstone criterion needs 0 < ratio < 1")
    if int(nev) != nev or nev < 2:
        raise ValueError(f"nev = {nev!r}: the criterion compares eigenvalues, so nev >= 2")
    mu = sorted((m[0] for m in buckling_modes(plate, state, nev=int(nev), nearest_zero=True)),
                key=abs)
    soft = next((j + 1 for j in range(len(mu) - 1) if abs(mu[j]) <= ratio * abs(mu[j + 1])),
                0)
    state.spectrum = SoftSpectrum(tuple(float(v) for v in mu), soft, float(ratio))
    return state.spectrum


def symmetry_centre(plate) -> np.ndarray:
    """The centre about which rotations are looked for: the common site of the plate's point
    defects if they share one, else the centre of the bounding box."""
    sites = [np.asarray(plate.site(d.site), dtype=float)[:2] for d in plate.defects
             if getattr(d, "site", None) is not None]
    lo, hi = bounding_box(plate.mesh)
    size = float(np.hypot(*(hi - lo)))
    if sites and all(np.linalg.norm(s - sites[0]) <= 1e-9 * size for s in sites):
        return sites[0]
    return 0.5 * (lo + hi)


def shape_invariants(state, centre) -> np.ndarray:
    """Bending and stretching energy, then ``int r^(2k) q dx`` (k = 0, 1, 2, r the distance to
    ``centre``) for ``q = |Hess w|^2``, ``det Hess w`` and ``|Hess Phi|^2`` (11 numbers; the
    cells' Hessians). None changes under a rotation about ``centre`` or an added affine
    function of w or Phi, so the rotated copies of a state (with the rigid motion its pins
    impose) share them up to the mesh's breaking of the symmetry. Collective."""
    plate = state.plate
    x = ufl.SpatialCoordinate(plate.mesh)
    o = [plate.constant(float(c)) for c in centre[:2]]  # Constants: one form for any centre
    r2 = (x[0] - o[0]) ** 2 + (x[1] - o[1]) ** 2
    w, phi = ufl.split(state.u)
    hw, hp = ufl.grad(ufl.grad(w)), ufl.grad(ufl.grad(phi))
    en = state.energies()
    out = [en["bending"], en["stretching"]]
    for q in (ufl.inner(hw, hw), ufl.det(hw), ufl.inner(hp, hp)):
        for k in range(3):
            out.append(global_sum(plate.comm, fem.assemble_scalar(
                fem.form(q * r2**k * ufl.dx))))
    return np.array(out, dtype=float)


@dataclasses.dataclass
class OrbitKey:
    """What :func:`same_orbit` compares: stability count, Pi, the soft spectrum, the shape
    invariants and the owned nodal values of w (for the distance between two states)."""

    stability: int
    pi: float
    spectrum: SoftSpectrum
    invariants: np.ndarray
    w: np.ndarray

    @classmethod
    def of(cls, state, centre) -> OrbitKey:
        """The key of a state (its soft spectrum computed if not known). Collective."""
        plate = state.plate
        spectrum = state.spectrum or soft_spectrum(plate, state)
        owned, _ = owned_subspace_dofs(plate.W, *plate.V[0])
        return cls(state.stability, state.energies()["pi"], spectrum,
                   shape_invariants(state, centre), state.u.x.array[owned].copy())

    def mirrored(self) -> OrbitKey:
        """The key of the w -> -w image (the same spectrum and invariants: all even in w)."""
        return dataclasses.replace(self, w=-self.w)


def same_orbit(comm, a: OrbitKey, b: OrbitKey, signs=(1.0,),
               rtol: float = INVARIANT_RTOL) -> bool:
    """Whether two equilibria are copies of one state along a continuous symmetry (collective):

    1. both have a soft eigenvalue (:func:`soft_spectrum`), and their stability counts
       differ by at most the number of soft ones (the mesh leaves a minimum and a saddle on
       the discrete orbit, one soft direction apart);
    2. their shape invariants agree to ``rtol`` (relative, each);
    3. their energy difference is what the soft direction allows: on an orbit whose energy
       varies as ``A cos(n theta)``, the soft eigenvalue is ``A n^2 / |t|^2`` (t the tangent
       ``dx/dtheta``) and the chord between the minimum and the saddle ``2 |t| sin(pi/2n)``,
       so ``|dPi| = 2 A <= |mu| d^2 / 2`` for every n; required: ``|dPi| <= |mu| d^2``,
       ``d`` the Euclidean distance of the nodal w (the metric of mu) to the nearest of the
       other's images under ``signs`` (w -> -w when the problem is symmetric under it).
    """
    sa, sb = a.spectrum, b.spectrum
    if not (sa.soft and sb.soft) or abs(a.stability - b.stability) > max(sa.soft, sb.soft):
        return False
    ia, ib = a.invariants, b.invariants
    floor = 1e-12 * max(float(np.max(np.abs(ia))), float(np.max(np.abs(ib))), 1e-300)
    if np.any(np.abs(ia - ib) > rtol * np.maximum(np.abs(ia), np.abs(ib)) + floor):
        return False
    d2 = min(global_sum(comm, float(np.sum((a.w - s * b.w) ** 2))) for s in signs)
    mu = max(abs(sa.eigenvalues[sa.soft - 1]), abs(sb.eigenvalues[sb.soft - 1]))
    return abs(a.pi - b.pi) <= mu * d2 or math.isclose(a.pi, b.pi, rel_tol=1e-12)
