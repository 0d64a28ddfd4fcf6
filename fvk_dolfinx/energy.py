"""The Föppl–von Kármán energy as small UFL functions (docs/theory.md, "The functional").

Everything here is pure: it takes UFL operands and returns UFL. The mixed functional

    Pi(w, Phi) = 1/2 a_b(w, w) - 1/2 a_s(Phi, Phi) + 1/2 sum_K int_K cof(Hess Phi) grad w.grad w
                 - <lambda_p, Phi> + D <Omega_p, w>

is assembled from these pieces in :mod:`fvk_dolfinx.plate`; residual and Jacobian follow by
``ufl.derivative``.
"""

import ufl

__all__ = [
    "airy_stress",
    "bending_moments",
    "bracket",
    "cip_energy",
    "cofactor",
    "coupling_energy",
    "fold_energy",
    "gaussian_curvature",
    "hessian",
    "membrane_compliance",
    "normal_normal",
    "slope_jump",
]


def hessian(f):
    """Hessian of a scalar field (cellwise for C0 Lagrange functions)."""
    return ufl.grad(ufl.grad(f))


def cofactor(A):
    """Cofactor of a 2x2 tensor: ``cof(A) = [[A22, -A21], [-A12, A11]]``."""
    return ufl.as_matrix([[A[1, 1], -A[1, 0]], [-A[0, 1], A[0, 0]]])


def bracket(f, g):
    """Monge–Ampère bracket ``[f, g] = f_11 g_22 + f_22 g_11 - 2 f_12 g_12``."""
    return ufl.inner(cofactor(hessian(f)), hessian(g))


def airy_stress(airy):
    """Membrane stress from the Airy function: ``sigma = cof(Hess Phi)``."""
    return cofactor(hessian(airy))


def bending_moments(deflection, D, nu):
    """Bending moments ``M = D((1 - nu) Hess w + nu tr(Hess w) I)``."""
    H = hessian(deflection)
    return D * ((1 - nu) * H + nu * ufl.tr(H) * ufl.Identity(2))


def membrane_compliance(airy, E, nu):
    """Membrane strain of the Airy stress, ``N = ((1 + nu) Hess Phi - nu tr(Hess Phi) I) / E``.

    ``1/2 N(Phi) : Hess Phi`` is the complementary (stress) energy density.
    """
    H = hessian(airy)
    return ((1 + nu) * H - nu * ufl.tr(H) * ufl.Identity(2)) / E


def normal_normal(M, n):
    """``M_nn = n . M n``."""
    return ufl.dot(n, ufl.dot(M, n))


def slope_jump(f, n):
    """``[[d_n f]] = grad f('+').n('+') + grad f('-').n('-')``: the sum of the outward slopes.

    It is the same whichever cell is '+'; zero for a C1 field.
    """
    return ufl.dot(ufl.grad(f)("+"), n("+")) + ufl.dot(ufl.grad(f)("-"), n("-"))


def cip_energy(f, operator, stiffness, beta, dx, dS, ds=None, h=None):
    """C0 interior penalty energy ``1/2 a(f, f)`` of a fourth-order operator.

    The energy (docs/theory.md, "The discretisation") is

        1/2 sum_K int M(f):Hess f - sum_F int {M_nn} [[d_n f]] + 1/2 beta s/h_F int [[d_n f]]^2

    Args:
        f: the scalar field (C0 Lagrange).
        operator: ``f -> M(f)``, e.g. :func:`bending_moments` with D, nu bound.
        stiffness: the modulus ``s`` that scales the penalty (D, or 1/E for the membrane).
        beta: dimensionless penalty (about 8 for P2).
        dx, dS: cell and interior-facet measures.
        ds: optional exterior-facet measure where the slope ``d_n f = 0`` is imposed weakly
            (Nitsche); there the jump is ``d_n f`` and the average is one-sided.
        h: cell size in the penalty ``h_F = avg(h)``; default ``CellDiameter`` (affine cells
            only: on curved cells pass e.g. a DG0 size Function).
    """
    mesh = ufl.domain.extract_unique_domain(f)
    n = ufl.FacetNormal(mesh)
    h = ufl.CellDiameter(mesh) if h is None else h
    M = operator(f)
    H = hessian(f)
    jump = slope_jump(f, n)
    energy = (
        0.5 * ufl.inner(M, H) * dx
        - normal_normal(ufl.avg(M), n("+")) * jump * dS
        + 0.5 * beta * stiffness / ufl.avg(h) * jump**2 * dS
    )
    if ds is not None:
        dn = ufl.dot(ufl.grad(f), n)
        energy += -normal_normal(M, n) * dn * ds + 0.5 * beta * stiffness / h * dn**2 * ds
    return energy


def fold_energy(deflection, operator, stiffness, beta, kink, dS_line, h=None):
    """Prescribed slope jump ``[[d_n w]] = kink`` on a curve (a fold line; docs/theory.md,
    "How each defect enters").

    Replacing ``[[d_n w]]`` by ``[[d_n w]] - kink`` in the facet terms of :func:`cip_energy`
    on the curve adds ``kink int_L ({M_nn} - beta D/h [[d_n w]] + beta D/(2h) kink) dS``; the
    last (constant) term keeps the bending energy of an exact fold at zero.
    """
    mesh = ufl.domain.extract_unique_domain(deflection)
    n = ufl.FacetNormal(mesh)
    h = ufl.CellDiameter(mesh) if h is None else h  # as in cip_energy
    M = operator(deflection)
    jump = slope_jump(deflection, n)
    penalty = beta * stiffness / ufl.avg(h)
    M_nn = normal_normal(ufl.avg(M), n("+"))
    return kink * (M_nn - penalty * jump + 0.5 * penalty * kink) * dS_line


def coupling_energy(deflection, airy, dx, dS=None, ds=None, sign=-1.0):
    """``1/2 int cof(Hess Phi) grad w . grad w``, consistent for C0 Phi.

    For smooth Phi with ``Phi = d_n Phi = 0`` on the boundary this equals
    ``-1/2 int Phi [w, w]``. For C0 Phi the cellwise integral differs from it by
    ``1/2 sum_F int [[d_n Phi]] (d_t w)^2`` (and the same with ``d_n Phi`` on the boundary),
    which an exact solution does not make vanish for discrete test functions ``Phi``: the
    facet terms, given ``dS`` and ``ds``, remove that inconsistency (they vanish for C1 Phi).
    """
    mesh = ufl.domain.extract_unique_domain(deflection)
    sigma = airy_stress(airy)
    energy = 0.5 * ufl.dot(ufl.dot(sigma, ufl.grad(deflection)), ufl.grad(deflection)) * dx
    n = ufl.FacetNormal(mesh)
    t = ufl.as_vector([-n[1], n[0]])
    if dS is not None:
        # d_t w is the same on both sides (w is C0); the average makes the terms' derivative
        # fall half on each cell, whichever is '+' (a partition-independent localisation)
        dt_w = ufl.dot(ufl.avg(ufl.grad(deflection)), t("+"))
        energy += sign * 0.5 * slope_jump(airy, n) * dt_w**2 * dS
    if ds is not None:
        dt_w = ufl.dot(ufl.grad(deflection), t)
        energy += sign * 0.5 * ufl.dot(ufl.grad(airy), n) * dt_w**2 * ds
    return energy


def gaussian_curvature(deflection):
    """Gaussian curvature of the shallow surface, ``det(Hess w) = 1/2 [w, w]``."""
    return ufl.det(hessian(deflection))
