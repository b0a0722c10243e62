"""The Dormand-Prince 8(5,3) tableau (Hairer, Norsett & Wanner 1993), as contiguous arrays for the compiled
integrators of kust.tmin and kust.indirect (coefficients from scipy's implementation of the same pair)."""

import numpy as np
from scipy.integrate._ivp import dop853_coefficients as _dc

N_STAGES = _dc.N_STAGES
A = np.ascontiguousarray(_dc.A[:N_STAGES, :N_STAGES])
B = np.ascontiguousarray(_dc.B)
C = np.ascontiguousarray(_dc.C[:N_STAGES])
E3 = np.ascontiguousarray(_dc.E3)
E5 = np.ascontiguousarray(_dc.E5)
