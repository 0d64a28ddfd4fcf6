"""Case files: a plate problem in TOML, checked in full before any meshing, then run.

``python3 -m fvk_dolfinx run CASE.toml`` reads a case, builds the geometry, the plate and its
defects, looks for a stable equilibrium (see :func:`find_stable_state`), and writes into the
output folder (default ``output/NAME/``)::

    NAME.json        summary: max |w|, energies, stability count and "stable", "shallow",
                     slope jumps, Newton iterations, wall times, the files written, and the
                     numbers the paper's claims are checked on
    NAME_w.bp        w, Phi (VTX, for ParaView); NAME_stress.bp: sigma_11, sigma_22, sigma_12, K
    NAME.png         the paper-style figure (warped w + the three stress maps)
    NAME_w.png       the warped surface alone
    NAME_path.csv    with [continuation]: the path (and NAME_branch.csv), checkpoints, diagrams
    NAME_dynamics_trajectory.csv   with [dynamics]: the defects' paths in time (and
                     NAME_dynamics.json, NAME_dynamics_paths.png, the checkpoint)

The modules: :mod:`~fvk_dolfinx.cases.schema` (the tables and keys, :class:`CaseError`),
:mod:`~fvk_dolfinx.cases.geometry_table` and :mod:`~fvk_dolfinx.cases.validate` (the checks,
:func:`load_case`, :func:`parse_case`), :mod:`~fvk_dolfinx.cases.build` (geometry, defects,
plate) and :mod:`~fvk_dolfinx.cases.run` (:func:`run_case`, :func:`refine_case`).
"""

from fvk_dolfinx.analysis.equilibria import buckling_mode, buckling_modes, is_w_symmetric
from fvk_dolfinx.analysis.search import find_stable_state
from fvk_dolfinx.analysis.summary import state_summary
from fvk_dolfinx.cases.build import build_defects, build_geometry, build_plate
from fvk_dolfinx.cases.dynamics_table import DYNAMICS_KEYS
from fvk_dolfinx.cases.ensembles_table import ENSEMBLE_KEYS, ENSEMBLE_TYPES
from fvk_dolfinx.cases.geometry_table import estimate_cells
from fvk_dolfinx.cases.run import SolveError, refine_case, run_case
from fvk_dolfinx.cases.schema import (
    BUILDERS,
    CASE_KEYS,
    CONTINUATION_KEYS,
    DEFECT_KEYS,
    DEFECT_TYPES,
    EDGE_KINDS,
    GEOMETRY_KEYS,
    INITIAL,
    MATERIAL_KEYS,
    MAX_CELLS,
    OUTPUT_KEYS,
    PAPER_CASES,
    PAPER_CURVES,
    PAPER_POINTS,
    REFINEMENT_KEYS,
    SOLVER_KEYS,
    SUPPORT_KEYS,
    TABLES,
    CaseError,
)
from fvk_dolfinx.cases.substrate import FOUNDATION_KEYS, LOAD_KINDS, MEMBRANE_LOAD_KEYS
from fvk_dolfinx.cases.validate import Case, load_case, parse_case

__all__ = [
    # the schema's tables, keys and names (fvk_dolfinx.cases.schema; the docs list them)
    "TABLES", "BUILDERS", "GEOMETRY_KEYS", "CASE_KEYS", "MATERIAL_KEYS", "DEFECT_KEYS",
    "DEFECT_TYPES", "SUPPORT_KEYS", "EDGE_KINDS", "SOLVER_KEYS", "INITIAL", "OUTPUT_KEYS",
    "CONTINUATION_KEYS", "REFINEMENT_KEYS", "MAX_CELLS", "PAPER_CASES", "PAPER_POINTS",
    "PAPER_CURVES", "FOUNDATION_KEYS", "MEMBRANE_LOAD_KEYS", "LOAD_KINDS",
    "ENSEMBLE_KEYS", "ENSEMBLE_TYPES", "DYNAMICS_KEYS",
    # reading, building and running cases
    "Case", "CaseError", "SolveError", "load_case", "parse_case", "estimate_cells",
    "build_geometry", "build_defects", "build_plate", "run_case", "refine_case",
    "state_summary",
    # the stable-state search and the modes (fvk_dolfinx.analysis)
    "find_stable_state", "buckling_mode", "buckling_modes", "is_w_symmetric",
]
