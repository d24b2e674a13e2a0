# SPDX-License-Identifier: Apache-2.0
"""Isotropic linear elastic material of a flexible object."""

from dataclasses import dataclass
import math

from pegflex_model.constants import DEFAULT_POISSON_RATIO


@dataclass(frozen=True)
class Material:
    """
    Isotropic, linear elastic material.

    density : float, [kg/m^3], > 0
    youngs_modulus : float, [Pa], > 0
    poisson_ratio : float, [-], in (0, 0.5)
    """

    density: float
    youngs_modulus: float
    poisson_ratio: float = DEFAULT_POISSON_RATIO

    def __post_init__(self) -> None:
        for name in ('density', 'youngs_modulus', 'poisson_ratio'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'material {name} must be a finite number, got {value!r}')
            object.__setattr__(self, name, float(value))
        if self.density <= 0.0:
            raise ValueError(f'material density must be > 0 kg/m^3, got {self.density}')
        if self.youngs_modulus <= 0.0:
            raise ValueError(f"material Young's modulus must be > 0 Pa, got {self.youngs_modulus}")
        if not 0.0 < self.poisson_ratio < 0.5:
            raise ValueError('material Poisson ratio must be in (0, 0.5), '
                             f'got {self.poisson_ratio}')

    @property
    def shear_modulus(self) -> float:
        """Return G = E / (2 (1 + nu)) [Pa]."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


#: The paper's silicone strips: 1.15 g/cm^3, Shore A 60 (E about 3.6 MPa).
SILICONE_SHORE_A60 = Material(density=1150.0, youngs_modulus=3.6e6)
#: The same silicone at the paper's upper hardness bound, Shore A 65 (E about 4.4 MPa).
SILICONE_SHORE_A65 = Material(density=1150.0, youngs_modulus=4.4e6)
