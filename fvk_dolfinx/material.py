"""Material constants of a Föppl–von Kármán sheet."""

import math
from dataclasses import dataclass

__all__ = ["Material"]


@dataclass(frozen=True)
class Material:
    """Elastic constants of the sheet.

    Args:
        E: 2D Young's modulus (stretching modulus), force/length. Must be > 0.
        D: bending modulus, force*length. Must be > 0.
        nu: Poisson ratio, in (-1, 1), the range of a 2D isotropic solid (the paper does not
            state its value; 0.3 by default).
    """

    E: float
    D: float
    nu: float = 0.3

    def __post_init__(self):
        for name in ("E", "D"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"Material: {name} = {value!r} is not allowed; it must be a "
                                 "finite number > 0")
        if not (isinstance(self.nu, int | float) and -1.0 < self.nu < 1.0):
            raise ValueError(f"Material: nu = {self.nu!r} is not allowed; the Poisson ratio of a "
                             "2D isotropic sheet lies in (-1, 1)")

    @property
    def foppl_von_karman_number(self) -> float:
        """``E / D`` (per unit area); multiply by a length squared for the FvK number."""
        return self.E / self.D
