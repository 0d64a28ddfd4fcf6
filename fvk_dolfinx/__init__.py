"""fvk_dolfinx: Föppl–von Kármán plates and shallow shells with defects, in DOLFINx."""

from importlib.metadata import PackageNotFoundError, version

from fvk_dolfinx import compat  # noqa: F401  (first: refuses an unsupported DOLFINx at once)
from fvk_dolfinx.analysis.adaptivity import adapt
from fvk_dolfinx.analysis.deflated_continuation import deflated_continuation
from fvk_dolfinx.analysis.dynamics import Mobility, evolve_defects
from fvk_dolfinx.analysis.forces import defect_forces
from fvk_dolfinx.analysis.geometric_potential import (
    GaussianBump,
    disclination_potential,
    dislocation_potential,
)
from fvk_dolfinx.analysis.relaxation import relax_defects
from fvk_dolfinx.analysis.search import find_stable_state
from fvk_dolfinx.analysis.symmetry import soft_spectrum
from fvk_dolfinx.analysis.trajectory import Trajectory
from fvk_dolfinx.analysis.unbinding import (
    CriticalBump,
    critical_aspect_ratio,
    dipole_burgers,
    dipole_energy,
    dipole_force,
)
from fvk_dolfinx.defects import (
    BendingGrowth,
    DisclinationDensity,
    DislocationLine,
    DislocationLoop,
    EdgeDislocation,
    FoldLine,
    PlasticDensities,
    ReferenceShape,
    ScrewDislocation,
    StretchingGrowth,
    TwistDisclination,
    WedgeDisclination,
    core_refinement,
)
from fvk_dolfinx.ensembles import (
    check_ensemble,
    defect_lattice,
    dislocation_dipole,
    dislocation_wall,
    random_dislocations,
    symmetric_tilt_wall,
)
from fvk_dolfinx.foundation import Foundation
from fvk_dolfinx.geometry import (
    Circle,
    Geometry,
    HoledGeometry,
    Polyline,
    Segment,
    SizeField,
    UnmeshedHoleError,
    annulus,
    disc,
    from_gmsh,
    paper_plate,
    polygon,
    rectangle,
    refine_geometry,
    size_field,
)
from fvk_dolfinx.loads import MembraneLoad
from fvk_dolfinx.material import Material
from fvk_dolfinx.plate import FvKPlate, SolveWarning
from fvk_dolfinx.solvers.la import MumpsFactor
from fvk_dolfinx.solvers.newton import NewtonError
from fvk_dolfinx.state import FvKState, Profile, SoftSpectrum

try:
    __version__ = version("fvk_dolfinx")
except PackageNotFoundError:  # running from a checkout (PYTHONPATH)
    __version__ = "0.1.0"

__all__ = [
    "BendingGrowth",
    "Circle",
    "CriticalBump",
    "DisclinationDensity",
    "DislocationLine",
    "DislocationLoop",
    "EdgeDislocation",
    "FoldLine",
    "Foundation",
    "FvKPlate",
    "FvKState",
    "GaussianBump",
    "Geometry",
    "HoledGeometry",
    "Material",
    "Mobility",
    "MembraneLoad",
    "MumpsFactor",
    "NewtonError",
    "PlasticDensities",
    "Polyline",
    "Profile",
    "ReferenceShape",
    "ScrewDislocation",
    "Segment",
    "SizeField",
    "SoftSpectrum",
    "SolveWarning",
    "StretchingGrowth",
    "Trajectory",
    "TwistDisclination",
    "UnmeshedHoleError",
    "WedgeDisclination",
    "adapt",
    "check_ensemble",
    "annulus",
    "core_refinement",
    "critical_aspect_ratio",
    "defect_forces",
    "defect_lattice",
    "deflated_continuation",
    "dipole_burgers",
    "dipole_energy",
    "dipole_force",
    "disc",
    "disclination_potential",
    "dislocation_dipole",
    "dislocation_potential",
    "dislocation_wall",
    "evolve_defects",
    "find_stable_state",
    "from_gmsh",
    "paper_plate",
    "polygon",
    "random_dislocations",
    "rectangle",
    "refine_geometry",
    "relax_defects",
    "size_field",
    "soft_spectrum",
    "symmetric_tilt_wall",
    "__version__",
]
