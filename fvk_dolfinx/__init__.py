"""fvk_dolfinx: Föppl–von Kármán plates and shallow shells with defects, in DOLFINx."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fvk_dolfinx")
except PackageNotFoundError:  # running from a checkout (PYTHONPATH)
    __version__ = "0.1.0"

__all__ = ["__version__"]
