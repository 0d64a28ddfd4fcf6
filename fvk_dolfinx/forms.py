"""Compiled forms: each compiled at its first use, in a form shared by as many plates as can
share it, with the quadrature degrees of the facet terms on curved meshes chosen here
(docs/theory.md, "The discretisation").

A plate writes its forms in UFL when it is built, which costs little; compiling one (FFCx
and the C compiler) costs 0.3-2 s of CPU, and the JIT cache keeps a compiled form under the
signature of the UFL it was given. Three things here cut what a test suite, a parameter
study or a case file compiles:

- :class:`FormSet` compiles a form when it is first asked for and keeps it: a plate that
  never needs its energies does not compile them.
- Forms are compiled with their derivatives applied (:func:`prepared`): the Jacobian
  ``d^2 Pi`` of two plates that differ only in sources linear in (w, Phi) (every source but
  a reference shape, which is quadratic) is then the same UFL, one compiled module, where
  the unexpanded ``ufl.derivative`` of each plate's Pi had a signature of its own.
- :func:`split_by` parts a form into the integrals that contain a Constant (the plate's
  strength lam: its sources) and the others, so that a plate's residual is two forms: the
  fields' part, shared by every plate of the same mesh kind, degree, edges, holes,
  foundation and load (a reference shape, which enters the bending energy, excepted), and the
  (small) sources' part.

Quadrature degrees (:func:`with_facet_degrees`): on straight cells UFL's estimate of a
polynomial integrand's degree is exact (P2: 2 on cells, 3 on facets; P3: 5 and 6; the
highest terms are the coupling's ``cof(Hess Phi) grad w . grad w`` and its facet term
``[[d_n Phi]] (d_t w)^2``) and is kept. On a mesh of order-2 (curved) cells the integrands
are rational; UFL adds to a cell integral's degree the degree of the Jacobian determinant (2)
but counts every facet normal of a facet integral as another 2, which gives the facet terms
of the plate degree 13 (P2) and 16 (P3): 7 and 9 points per facet where 3 and 5 suffice.
Facet integrals there get the degree they have on straight cells plus the same 2 as cells;
the interior cells of a gmsh order-2 mesh are straight (their edges' midpoint nodes are the
midpoints), where the rule is exact, and only the cells along the curved boundary and
curves are not (measured: 63 of 757 cells of a disc at h = 0.1).
"""

from __future__ import annotations

import ufl
from dolfinx import fem
from ufl.algorithms.analysis import extract_constants
from ufl.algorithms.apply_algebra_lowering import apply_algebra_lowering
from ufl.algorithms.apply_derivatives import apply_derivatives
from ufl.algorithms.estimate_degrees import SumDegreeEstimator
from ufl.corealg.map_dag import map_expr_dags

__all__ = ["FormSet", "affine_degree", "prepared", "split_by", "with_facet_degrees"]

# the degree the order-2 map adds to an integrand (that of its Jacobian determinant)
CURVED_SURPLUS = 2
_FACETS = ("interior_facet", "exterior_facet")


class _AffineDegree(SumDegreeEstimator):
    """UFL's degree estimate as on straight cells: geometric quantities (normals, Jacobians)
    cellwise constant, the spatial coordinate of degree 1."""

    def geometric_quantity(self, v):
        return 0

    def spatial_coordinate(self, v):
        return 1


def affine_degree(integrand) -> int:
    """The polynomial degree of a UFL integrand (derivatives applied) on straight cells (UFL's
    estimate)."""
    degree = map_expr_dags(_AffineDegree(1, {}), [integrand])[0]
    return int(max(degree) if isinstance(degree, tuple) else degree)


def split_by(form: ufl.Form, constant) -> tuple[ufl.Form | None, ufl.Form | None]:
    """The integrals of ``form`` without ``constant`` and those with it, as two forms (None
    for none); their sum is ``form``."""
    parts: tuple[list, list] = ([], [])
    for itg in form.integrals():
        parts[any(c is constant for c in extract_constants(itg.integrand()))].append(itg)
    return tuple(ufl.Form(p) if p else None for p in parts)


def prepared(form: ufl.Form, order: int) -> ufl.Form:
    """What :class:`FormSet` compiles: ``form`` with its derivatives applied (the signature of
    what is integrated) and :func:`with_facet_degrees` for a mesh of geometric order
    ``order``."""
    return with_facet_degrees(apply_derivatives(apply_algebra_lowering(form)), order)


def with_facet_degrees(form: ufl.Form, order: int) -> ufl.Form:
    """``form`` (derivatives applied) with the quadrature degree of each facet integral that
    has none set: on a mesh of geometric order > 1, its degree on straight cells plus
    :data:`CURVED_SURPLUS` (one degree for all integrals of one type and subdomain: one
    quadrature loop); on straight meshes ``form`` itself (UFL's estimate is exact there)."""
    if order <= 1:
        return form
    chosen: dict = {}
    for itg in form.integrals():
        if itg.integral_type() in _FACETS and "quadrature_degree" not in itg.metadata():
            key = (itg.integral_type(), itg.subdomain_id())
            chosen[key] = max(chosen.get(key, 0), affine_degree(itg.integrand()) + CURVED_SURPLUS)
    if not chosen:
        return form
    integrals = []
    for itg in form.integrals():
        key = (itg.integral_type(), itg.subdomain_id())
        if key in chosen and "quadrature_degree" not in itg.metadata():
            itg = itg.reconstruct(metadata=itg.metadata() | {"quadrature_degree": chosen[key]})
        integrals.append(itg)
    return ufl.Form(integrals)


class FormSet:
    """UFL forms by name, each compiled (``fem.form`` of :func:`prepared`) at its first use
    and kept.

    ``order`` is the mesh's geometric order (:func:`with_facet_degrees`). A name given None
    (a form the plate does not have) is None compiled too.
    """

    def __init__(self, order: int):
        self.order = int(order)
        self._ufl: dict[str, ufl.Form | None] = {}
        self._compiled: dict[str, fem.Form | None] = {}

    def add(self, name: str, form: ufl.Form | None) -> None:
        self._ufl[name] = form
        self._compiled.pop(name, None)

    def __getitem__(self, name: str) -> fem.Form | None:
        """The compiled form (compiled now if it was not yet: collective)."""
        if name not in self._compiled:
            form = self._ufl[name]
            self._compiled[name] = (None if form is None else
                                    fem.form(prepared(form, self.order)))
        return self._compiled[name]

    def ufl_form(self, name: str) -> ufl.Form | None:
        return self._ufl[name]
