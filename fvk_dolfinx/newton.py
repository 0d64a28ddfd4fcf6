"""Transitional alias: Newton moved to :mod:`fvk_dolfinx.solvers.newton` (issue 20).

Only for the function-local imports of modules other helpers are rewriting (plate.py,
buckling.py, cases.py); to be deleted at the merge, once they import from
``fvk_dolfinx.solvers.newton``.
"""

from fvk_dolfinx.solvers.newton import (
    DEFAULT_SNES_OPTIONS,
    NewtonError,
    newton_solve,
    workspace,
)

__all__ = ["DEFAULT_SNES_OPTIONS", "NewtonError", "newton_solve", "workspace"]
