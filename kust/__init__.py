"""kust — low-thrust multi-target trajectory optimisation (the numerics core).

Units everywhere in the public API and in files: km, km/s, kg, N, s; epochs in MJD (plain MJD, as GTOC4).
GTOC4 work is in the J2000 heliocentric ecliptic frame; Tmin lunar work in EME2000/ICRF equatorial axes
(geocentric, and Moon-centred with parallel axes). Vectors are arrays of shape (n, 3); vectorised kernels
report per-element failure as status arrays. Classical elements are ordered (a, e, i, lan, argp, M|nu).

This package is pure numerics and data: it imports no transport, codec or recording library.
"""

import os as _os

# OpenMP threads that spin while waiting make the numba prange kernels many times slower than the serial
# ones as soon as another process wants the cores (a batch of 2000 Lambert problems: 17x slower with one
# busy process on a 2-core machine); sleeping waits cost nothing measurable when the cores are free. Read by
# libgomp when numba first starts its OpenMP pool, so it is set here, before any kernel; a user setting wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
