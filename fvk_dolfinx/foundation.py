"""Sheets on substrates: an elastic (Winkler) foundation under the plate (docs/theory.md,
"Elastic foundation").

The foundation adds

    Pi_f(w) = k/2 int_A (w - f)^2 dx

to the plate's functional: a restoring pressure ``-k (w - f)`` pulling the sheet towards the
substrate's shape ``f``, of stiffness ``k > 0`` (force per unit area per unit deflection), over
the whole plate or over an adhesion region ``A`` (a tagged cell region of the geometry). It is
written once in UFL; the residual, the Hessian (stability counts, the buckling eigenproblem)
and the strength derivative of continuation follow by ``ufl.derivative`` like every other
term. It does not scale with the strength ``lam`` (the substrate is there at every load).

Large ``k`` pins the sheet to the substrate (``w -> f``): a sheet held to a fixed curved
surface. A foundation over an area also holds the rigid modes ``{1, x, y}`` of w, so a plate
on one needs no pins.

The substrate shape ``f`` is a number, a dolfinx Function on the plate's mesh, a Python
callable of the UFL coordinates ``x`` (``lambda x: 0.1 * ufl.sin(x[0])``), or an expression
string of ``x``, ``y``, ``pi`` and the functions in :data:`FUNCTIONS` (the case files'
``[foundation] shape``), checked by :func:`parse_expression`.
"""

from __future__ import annotations

import ast
import math
import numbers
import operator

import numpy as np
import ufl
from dolfinx import fem
from ufl.core.expr import Expr

__all__ = ["FUNCTIONS", "Foundation", "SubstrateExpression", "check_foundation",
           "parse_expression"]

FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "sinh", "cosh", "tanh", "atan", "abs")
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_UNARY = {ast.USub: operator.neg, ast.UAdd: operator.pos}
_UFL = {"sin": ufl.sin, "cos": ufl.cos, "tan": ufl.tan, "exp": ufl.exp, "log": ufl.ln,
        "sqrt": ufl.sqrt, "sinh": ufl.sinh, "cosh": ufl.cosh, "tanh": ufl.tanh,
        "atan": ufl.atan, "abs": abs}
_NUMPY = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
          "sqrt": np.sqrt, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
          "atan": np.arctan, "abs": np.abs}


class SubstrateExpression:
    """A substrate shape written as text, e.g. ``"0.05 * sin(2*pi*x) * cos(pi*y)"``.

    Only numbers, ``x``, ``y``, ``pi``, ``+ - * / **`` and the functions of
    :data:`FUNCTIONS` are allowed (no other names, attributes or calls). Evaluate it with
    :meth:`ufl` (on a mesh's coordinates) or :meth:`numpy` (on arrays).
    """

    def __init__(self, text: str):
        if not isinstance(text, str):
            raise TypeError(f"a substrate expression must be a string, not {type(text)}")
        self.text = text
        try:
            self._tree = ast.parse(text.strip(), mode="eval")
        except SyntaxError as e:
            raise ValueError(f"substrate shape {text!r} is not a valid expression "
                             f"({e.msg}); {_ALLOWED}") from None
        self._check(self._tree.body)

    def _check(self, node) -> None:
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise ValueError(f"substrate shape {self.text!r}: {node.value!r} is not "
                                 f"allowed; {_ALLOWED}")
        elif isinstance(node, ast.Name):
            if node.id not in ("x", "y", "pi"):
                raise ValueError(f"substrate shape {self.text!r}: unknown name {node.id!r}; "
                                 f"{_ALLOWED}")
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            self._check(node.left)
            self._check(node.right)
        elif isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
            self._check(node.operand)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id in FUNCTIONS and len(node.args) == 1 and not node.keywords):
            self._check(node.args[0])
        else:
            raise ValueError(f"substrate shape {self.text!r}: {ast.unparse(node)!r} is not "
                             f"allowed; {_ALLOWED}")

    def _evaluate(self, node, x, y, functions):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return {"x": x, "y": y, "pi": math.pi}[node.id]
        if isinstance(node, ast.BinOp):
            return _BINARY[type(node.op)](self._evaluate(node.left, x, y, functions),
                                          self._evaluate(node.right, x, y, functions))
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](self._evaluate(node.operand, x, y, functions))
        return functions[node.func.id](self._evaluate(node.args[0], x, y, functions))

    def ufl(self, x):
        """The shape as UFL of the spatial coordinates ``x`` (``x[0]``, ``x[1]``)."""
        return self._evaluate(self._tree.body, x[0], x[1], _UFL)

    def numpy(self, x: np.ndarray) -> np.ndarray:
        """The shape at points ``x`` of shape (2 or 3, N) (as dolfinx interpolation passes)."""
        with np.errstate(all="ignore"):
            value = self._evaluate(self._tree.body, x[0], x[1], _NUMPY)
        return np.broadcast_to(np.asarray(value, dtype=float), np.shape(x[0])).copy()

    def __repr__(self) -> str:
        return f"SubstrateExpression({self.text!r})"


_ALLOWED = ("allowed: numbers, x, y, pi, + - * / ** and the functions "
            + ", ".join(FUNCTIONS))


def parse_expression(text: str) -> SubstrateExpression:
    """A checked :class:`SubstrateExpression`; ValueError naming what is not allowed."""
    return SubstrateExpression(text)


def _check_stiffness(stiffness) -> float:
    if isinstance(stiffness, bool) or not isinstance(stiffness, numbers.Real):
        raise TypeError(f"foundation stiffness k = {stiffness!r} is not allowed; it must be "
                        "a number > 0 (force per unit area per unit deflection)")
    k = float(stiffness)
    if not (math.isfinite(k) and k > 0):
        raise ValueError(f"foundation stiffness k = {stiffness!r} is not allowed; it must be "
                         "a finite number > 0 (a Winkler foundation pulls the sheet towards the "
                         "substrate; k <= 0 would push it away, and no foundation is "
                         "foundation=None)")
    return k


def _check_shape(shape):
    if isinstance(shape, str):
        return parse_expression(shape)
    if isinstance(shape, bool):
        raise TypeError(f"substrate shape {shape!r} is not allowed; {_SHAPES}")
    if isinstance(shape, numbers.Real):
        if not math.isfinite(float(shape)):
            raise ValueError(f"substrate shape f = {shape!r} is not allowed; a constant "
                             "shape must be finite")
        return float(shape)
    if isinstance(shape, fem.Function | SubstrateExpression) or callable(shape):
        return shape
    raise TypeError(f"substrate shape {shape!r} is not allowed; {_SHAPES}")


_SHAPES = ("give a number, an expression string of x and y, a dolfinx Function on the "
           "plate's mesh, or a callable x -> UFL expression of the coordinates")


class Foundation:
    """An elastic (Winkler) foundation ``k/2 int (w - f)^2`` under the plate.

    Args:
        stiffness: ``k > 0``, force per unit area per unit deflection.
        shape: the substrate's height ``f``: a number (default 0, a flat substrate), an
            expression string of ``x``, ``y`` (e.g. ``"0.1*exp(-(x**2 + y**2)/0.1)"``), a
            dolfinx Function on the plate's mesh, or a callable ``x -> UFL`` of the spatial
            coordinates.
        region: a named cell region of the geometry where the sheet adheres (the foundation
            acts there only); None: everywhere.

    Example::

        plate = FvKPlate(geometry, Material(E=1e3, D=1.0),
                         foundation=Foundation(1.0, "0.01*sin(x)"),
                         membrane_load=MembraneLoad.uniaxial(-1.0))
    """

    def __init__(self, stiffness: float, shape=0.0, region: str | None = None):
        self.stiffness = _check_stiffness(stiffness)
        self.shape = _check_shape(shape)
        if region is not None and not isinstance(region, str):
            raise TypeError(f"foundation region {region!r} is not allowed; give a region name "
                            "of the geometry or None (everywhere)")
        self.region = region

    @property
    def flat(self) -> bool:
        """Whether the substrate is the plane ``f = 0`` (then ``w = 0`` still solves a plate
        with no bending source, and the buckling eigenproblem applies)."""
        return isinstance(self.shape, float) and self.shape == 0.0

    def substrate(self, plate):
        """The substrate shape f as UFL on the plate's mesh."""
        f = self.shape
        if isinstance(f, float):
            return plate.constant(f)
        if isinstance(f, SubstrateExpression):
            return f.ufl(plate.x)
        if isinstance(f, fem.Function):
            if f.function_space.mesh is not plate.mesh:
                raise ValueError("the substrate shape Function lives on another mesh; "
                                 "interpolate it onto the plate's mesh first")
            return f
        value = f(plate.x)
        if isinstance(value, numbers.Real):
            return plate.constant(float(value))
        if not isinstance(value, Expr) or value.ufl_shape != ():
            raise TypeError(f"the substrate shape callable returned {value!r}; it must return "
                            "a scalar UFL expression of the coordinates x it is given (use "
                            "ufl.sin etc., not numpy)")
        return value

    def energy(self, plate, deflection=None):
        """``k/2 int_A (w - f)^2 dx`` as a UFL form on the plate's current deflection."""
        w = plate.deflection if deflection is None else deflection
        k = plate.constant(self.stiffness)
        return 0.5 * k * (w - self.substrate(plate)) ** 2 * plate.dx(self.region)

    def __repr__(self) -> str:
        return (f"Foundation(stiffness={self.stiffness!r}, shape={self.shape!r}, "
                f"region={self.region!r})")


def check_foundation(foundation) -> Foundation | None:
    """The plate's foundation argument: None or a :class:`Foundation` (TypeError otherwise)."""
    if foundation is not None and not isinstance(foundation, Foundation):
        raise TypeError(f"foundation = {foundation!r} is not allowed; give a "
                        "fvk_dolfinx.Foundation(stiffness, shape, region) or None")
    return foundation
