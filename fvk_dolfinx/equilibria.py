"""Transitional alias: this module was split into :mod:`fvk_dolfinx.analysis.search`,
:mod:`fvk_dolfinx.analysis.equilibria`, :mod:`fvk_dolfinx.analysis.deflated_continuation` and
:mod:`fvk_dolfinx.solvers.deflation` (issue 20).

Only for cases.py's imports (rewritten by another helper); to be deleted at the merge, once
cases imports from ``fvk_dolfinx.analysis.*`` and takes the owned w dofs from
``utils.owned_subspace_dofs``.
"""

import numpy as np

from fvk_dolfinx.analysis.equilibria import buckling_mode, buckling_modes, is_w_symmetric
from fvk_dolfinx.analysis.search import STRATEGIES, find_stable_state

__all__ = ["STRATEGIES", "buckling_mode", "buckling_modes", "find_stable_state",
           "is_w_symmetric"]


def _deflection_dofs(plate):
    """(w space, its dofs in the mixed space, number of owned ones): cases.py's old helper."""
    V0, dofs = plate.V[0]
    return V0, np.asarray(dofs), V0.dofmap.index_map.size_local
