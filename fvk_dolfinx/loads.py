"""Applied membrane loads: a uniform far-field in-plane stress on the plate's outer boundary
(docs/theory.md, "Applied membrane loads").

A uniform stress ``sigma_ff`` (tension positive) is the Airy function, quadratic,

    Phi_ff = 1/2 sigma22 X^2 + 1/2 sigma11 Y^2 - sigma12 X Y,     X = x - c

(``sigma = cof(Hess Phi)``: ``Phi_22 = sigma11``, ``Phi_11 = sigma22``, ``-Phi_12 = sigma12``;
c is the centre of the plate's bounding box, any point would do: an affine change of Phi
carries no stress). The boundary traction ``sigma n`` is a tangential derivative of
``grad Phi``, so prescribing the traction of ``sigma_ff`` on the outer boundary is prescribing
``Phi = lam Phi_ff`` and ``d_n Phi = lam d_n Phi_ff`` there (the free edge is the case
``sigma_ff = 0``), at the strength ``lam`` that scales every source. The first is strong (the
Dirichlet values of the plate's Phi condition follow lam); the second is Nitsche's, as for the
free edge, with the datum ``g = lam d_n Phi_ff``:

    -1/2 a_s(Phi, Phi) gets  -int_ds ( -N(Phi)_nn (d_n Phi - g) + beta/(2 E h) (d_n Phi - g)^2 )

and the boundary term of the coupling (the slope jump of Phi against its exterior, now the
far field's) becomes ``-1/2 int_ds (d_n Phi - g) (d_t w)^2``. Both are consistent: an exact
solution makes them vanish, whatever the test functions. Without other sources the flat state
is ``Phi = lam Phi_ff`` exactly (P2 and up hold quadratics), the stress exactly
``lam sigma_ff``.

There is no work term: in the mixed functional the traction enters only through the
admissible stresses (the complementary energy of prescribed tractions), so Pi stays
``1/2 a_b - 1/2 a_s + C`` with Phi's boundary values set by the load. Holes (inner loops of
the boundary where Phi is affine with free constants) are meshed and handled elsewhere; this
module sets the outer (exterior-facet) values only.
"""

from __future__ import annotations

import math
import numbers

from petsc4py import PETSc

import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem.petsc import apply_lifting, set_bc

from fvk_dolfinx import energy
from fvk_dolfinx.utils import bounding_box

__all__ = ["BoundaryLoad", "MembraneLoad", "check_load"]


def _stress_component(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not math.isfinite(float(value)):
        raise ValueError(f"membrane load {name} = {value!r} is not allowed; it must be a "
                         "finite number (a stress: force per unit length, tension positive)")
    return float(value)


class MembraneLoad:
    """A uniform far-field membrane stress applied on the outer boundary, at unit strength
    (the plate's strength ``lam`` multiplies it, like every source).

    Args:
        sxx, syy, sxy: the stress components (force per unit length), tension positive:
            a compression along x is ``sxx < 0``.

    Constructors: :meth:`uniaxial`, :meth:`biaxial`, :meth:`shear`.

    Example (the classic buckling of a simply supported plate: lam is the compression)::

        plate = FvKPlate(geometry, material, edges={e: "simply_supported" for e in edges},
                         membrane_load=MembraneLoad.uniaxial(-1.0))
        critical_strength(plate).lam   # 4 pi^2 D / b^2 for a square of side b
    """

    def __init__(self, sxx: float = 0.0, syy: float = 0.0, sxy: float = 0.0):
        self.sxx = _stress_component("sxx", sxx)
        self.syy = _stress_component("syy", syy)
        self.sxy = _stress_component("sxy", sxy)

    @classmethod
    def uniaxial(cls, stress: float, angle: float = 0.0) -> MembraneLoad:
        """``stress t (x) t`` along ``t = (cos angle, sin angle)`` (negative: compression)."""
        s, a = _stress_component("stress", stress), _stress_component("angle", angle)
        c, n = math.cos(a), math.sin(a)
        return cls(s * c * c, s * n * n, s * c * n)

    @classmethod
    def biaxial(cls, sxx: float, syy: float | None = None) -> MembraneLoad:
        """``sxx e1 (x) e1 + syy e2 (x) e2``; ``syy`` defaults to ``sxx`` (equibiaxial)."""
        return cls(sxx, sxx if syy is None else syy, 0.0)

    @classmethod
    def shear(cls, tau: float) -> MembraneLoad:
        """Pure shear ``sigma12 = tau``."""
        return cls(0.0, 0.0, tau)

    @property
    def stress(self) -> np.ndarray:
        """The stress tensor at unit strength (2 x 2)."""
        return np.array([[self.sxx, self.sxy], [self.sxy, self.syy]])

    def airy(self, X, Y):
        """``Phi_ff`` at coordinates relative to the centre (numbers, arrays or UFL)."""
        return 0.5 * self.syy * X * X + 0.5 * self.sxx * Y * Y - self.sxy * X * Y

    def __repr__(self) -> str:
        return f"MembraneLoad(sxx={self.sxx!r}, syy={self.syy!r}, sxy={self.sxy!r})"


def check_load(load) -> MembraneLoad | None:
    """The plate's membrane_load argument: None or a :class:`MembraneLoad`."""
    if load is not None and not isinstance(load, MembraneLoad):
        raise TypeError(f"membrane_load = {load!r} is not allowed; give a "
                        "fvk_dolfinx.MembraneLoad (uniaxial, biaxial, shear) or None")
    return load


class BoundaryLoad:
    """A :class:`MembraneLoad` on a plate: Phi's Dirichlet values ``lam Phi_ff`` on the outer
    boundary and the Nitsche terms of ``d_n Phi = lam d_n Phi_ff`` (collective to build).

    Args:
        plate: the :class:`~fvk_dolfinx.plate.FvKPlate` being built (its spaces, measures,
            strength and ``airy_boundary``, the Function its Phi condition takes values from).
        load: the far-field stress at unit strength.
    """

    def __init__(self, plate, load: MembraneLoad):
        self.load = load
        lo, hi = bounding_box(plate.mesh)
        self.centre = 0.5 * (np.asarray(lo)[:2] + np.asarray(hi)[:2])
        self.value = plate.airy_boundary
        self.unit = fem.Function(self.value.function_space, name="airy_far_field")
        cx, cy = self.centre
        self.unit.interpolate(lambda x: load.airy(x[0] - cx, x[1] - cy))
        # the stresses and the centre as Constants: one compiled form for every load and mesh
        sxx, syy, sxy, ox, oy = (plate.constant(float(v))
                                 for v in (load.sxx, load.syy, load.sxy, cx, cy))
        x = plate.x
        X, Y = x[0] - ox, x[1] - oy
        self.airy_ufl = 0.5 * syy * X * X + 0.5 * sxx * Y * Y - sxy * X * Y  # load.airy

    def set_strength(self, lam: float) -> None:
        """Phi's Dirichlet values at strength lam: ``lam Phi_ff`` (owned and ghost entries)."""
        self.value.x.array[:] = lam * self.unit.x.array

    def slope_datum(self, plate):
        """``g = lam d_n Phi_ff`` on the boundary (UFL; lam the plate's strength variable)."""
        n = ufl.FacetNormal(plate.mesh)
        return plate.strength * ufl.dot(ufl.grad(self.airy_ufl), n)

    def stretching_terms(self, plate, airy):
        """What ``1/2 a_s`` gains when Nitsche imposes ``d_n Phi = g`` instead of 0."""
        n = ufl.FacetNormal(plate.mesh)
        g = self.slope_datum(plate)
        dn = ufl.dot(ufl.grad(airy), n)
        penalty = plate.constant(plate.beta) / plate.E / plate.cell_size
        M_nn = energy.normal_normal(plate.membrane_compliance(airy), n)
        return (M_nn * g - penalty * dn * g + 0.5 * penalty * g * g) * plate.measures.ds

    def coupling_terms(self, plate, deflection, sign: float):
        """What the coupling's boundary term ``sign/2 int d_n Phi (d_t f)^2`` gains when the
        exterior's slope is ``g`` (``sign/2 int (d_n Phi - g) (d_t f)^2``)."""
        n = ufl.FacetNormal(plate.mesh)
        t = ufl.as_vector([-n[1], n[0]])
        dt = ufl.dot(ufl.grad(deflection), t)
        return -sign * 0.5 * self.slope_datum(plate) * dt**2 * plate.measures.ds

    def add_strength_derivative(self, out: PETSc.Vec, jacobian: fem.Form, bcs: list,
                                lam: float) -> None:
        """The Dirichlet part of ``dF/dlam`` (call before the ghost update of ``out``).

        On free rows the residual holds ``J_fb (lam Phi_ff - x_b)`` (the lifting of the
        Dirichlet values), whose derivative is ``J_fb Phi_ff``: added here with the values
        set to the unit ones, then put back at ``lam``.
        """
        self.value.x.array[:] = self.unit.x.array
        apply_lifting(out, [jacobian], bcs=[bcs], alpha=-1.0)
        self.set_strength(lam)

    def set_strength_rows(self, out: PETSc.Vec, bcs: list, lam: float) -> None:
        """``dF/dlam = -Phi_ff`` on Phi's Dirichlet rows (the rows hold ``x - lam Phi_ff``);
        call after the ghost update, once the other Dirichlet rows are set."""
        self.value.x.array[:] = self.unit.x.array
        set_bc(out, bcs, alpha=-1.0)
        self.set_strength(lam)
