"""Physical constants of the Earth-Moon Tmin problems (km, s, kg).

Ivanyukhin, Petukhov & Sung (2022) print no constants; these reproduce their tables (mu_E, mu_M, the
CR3BP mass ratio), plus standard values where the paper is silent (docs/tmin_models.md).
"""

from .. import constants as _C

MU_EARTH = 398600.4415
"""Earth GM, km^3/s^2 (docs/tmin_models.md)."""
MU_MOON = 4902.8
"""Moon GM, km^3/s^2 (docs/tmin_models.md)."""
MU_SUN = _C.MU_SUN
"""Sun GM, km^3/s^2 (kust.constants)."""
MASS_RATIO = MU_MOON / (MU_EARTH + MU_MOON)
"""CR3BP mass ratio mu = 0.0121505839."""
R_EARTH = 6378.137
"""Earth equatorial radius, km (assumed; not stated in the paper)."""
R_MOON = 1737.4
"""Moon mean radius, km (assumed; not stated in the paper)."""
J2_EARTH = 1.08262668e-3
"""Earth J2 (EGM96/WGS84 value; the paper does not state its value)."""
G0 = _C.G0
DAY = _C.DAY
