"""Minimum-thrust (Tmin) transfers (Ivanyukhin, Petukhov & Sung 2022), and the same machinery for
heliocentric leg feasibility.

Units and frames: km, km/s, s, kg, N in the public API; angles in radians inside, degrees in printed
output. The lunar work is in ICRF/EME2000 axes (geocentric, and Moon-centred with parallel axes);
epochs are UTC on input and TDB for the ephemeris (``timescale``). The compiled kernels work in scaled
units of each leg (mu = 1); the scaling stays inside ``problem``. Newton and continuation are the
shooting core's (``kust.shooting``).

Modules:
- ``timescale``   UTC -> TT -> TDB with the assumptions stated
- ``ephemeris``   DE421 geocentric Moon and Sun (jplephem + de421, offline)
- ``equinoctial``  modified equinoctial elements <-> classical / Cartesian
- ``eml1``        the Earth-Moon L1 point (definition A) and its osculating elements (Table 1)
- ``cdual``       complex dual numbers (CDNAD)
- ``dynamics``    numba: perturbations (third bodies, J2) with dual-number derivatives, OM and Tmin
                  Hamiltonians in the auxiliary longitude K, the canonical system, complex DOP853
- ``problem``     a leg (LegSpec), its scaled units, the OM/Tmin problem and its shooting function
                  (Shooter: residuals, complex-step Jacobians; a ``kust.shooting.System``)
- ``solve``       the leg solves: OM, OM -> Tmin, families of legs, the outer problem (range for a thrust)
- ``arrival``     release of the arrival epoch along the fixed-epoch family (free arrival or the knee)
- ``solver``      the names above under their first module, and Newton/continuation with tuple returns
- ``lunar``       the Earth -> EML1 -> lunar orbit example
- ``leg``         unperturbed heliocentric leg between fixed states and epochs (`kust tmin leg`)
- ``flyby_leg``   a tour leg with given end velocities, reached from its Lambert arc (OM continuation in u)
- ``tour_legs``   every leg of a tour with the velocities it implies, ``leg_task`` (`kust tmin tour`)
- ``flyby_velocities``  the same with the flyby velocities (and launch v_inf) chosen (`kust tmin tour --free-flyby`)
- ``path``        solved legs sampled again: Cartesian states, mass and the thrust direction (primer vector) in time,
                  and what the figures of `kust tmin lunar|halo --plot` draw (``kust.plot.tmin``)
- ``analytic``    the quasi-circular spiral check
- ``cli``         `kust tmin eml1|lunar|leg|tour|halo`
"""
