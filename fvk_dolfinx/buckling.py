"""Moved to :mod:`fvk_dolfinx.analysis.buckling` (issue 20).

Temporary, for the modules of other helpers that still import it here (equilibria.py, also for
its ``_bounding_box``); removed at the merge, when they import the new path.
"""

from fvk_dolfinx.analysis.buckling import *  # noqa: F403
from fvk_dolfinx.analysis.buckling import __all__  # noqa: F401
from fvk_dolfinx.utils import bounding_box


def _bounding_box(plate):
    return bounding_box(plate.mesh)
