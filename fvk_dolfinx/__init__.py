"""fvk_dolfinx: Föppl–von Kármán plates and shallow shells with defects, in DOLFINx."""

from importlib.metadata import PackageNotFoundError, version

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
)
from fvk_dolfinx.geometry import (
    Circle,
    Geometry,
    Polyline,
    Segment,
    disc,
    from_gmsh,
    paper_plate,
    polygon,
    rectangle,
)
from fvk_dolfinx.material import Material
from fvk_dolfinx.newton import NewtonError
from fvk_dolfinx.plate import FvKPlate
from fvk_dolfinx.state import FvKState

try:
    __version__ = version("fvk_dolfinx")
except PackageNotFoundError:  # running from a checkout (PYTHONPATH)
    __version__ = "0.1.0"

__all__ = [
    "BendingGrowth",
    "Circle",
    "DisclinationDensity",
    "DislocationLine",
    "DislocationLoop",
    "EdgeDislocation",
    "FoldLine",
    "FvKPlate",
    "FvKState",
    "Geometry",
    "Material",
    "NewtonError",
    "PlasticDensities",
    "Polyline",
    "ReferenceShape",
    "ScrewDislocation",
    "Segment",
    "StretchingGrowth",
    "TwistDisclination",
    "WedgeDisclination",
    "__version__",
    "disc",
    "from_gmsh",
    "paper_plate",
    "polygon",
    "rectangle",
]
