"""Low-thrust conversion of impulsive GTOC4 tours by an indirect method (Grigoriev & Zapletin 2009).

An impulsive tour (Lambert arcs with velocity jumps at the asteroids) becomes a bounded-thrust trajectory in
stages: the energy-optimal multipoint boundary-value problem (quadratic functional) with free flyby epochs,
reached from the tour itself by a homotopy that spreads each impulse into thrust; then a continuation of the
control law to T = Tmax gamma arctan(chi^s / gamma) with gamma -> 2/pi (T < Tmax) and s -> 2.5.

Modules:
- ``dynamics``  scaled units, the state-costate equations, the control laws, a compiled complex-step DOP853
- ``bvp``       the multipoint boundary-value problem: unknowns, residuals, block-sparse Jacobian
- ``convert``   from a tour to a solution: the guess, the continuation stages, strained flybys, the rows

Units: the public API speaks km, km/s, kg, N, MJD; the scaled units of ``dynamics`` stay inside.
"""
