"""Low-thrust GTOC4 solution files and their independent validator.

A solution is a directory with ``trajectory.csv`` (columns :data:`COLUMNS`: MJD, position km, velocity
km/s, mass kg, thrust N; J2000 heliocentric ecliptic; thrust linear in time between rows) and
``summary.json`` (format ``kust.solution/1``). :func:`write_solution` and :func:`read_solution` move
them between files and arrays; :func:`validate_solution` re-integrates the trajectory with its own
propagator and its own ephemerides and checks every GTOC4 rule (docs/solution_format.md).
"""

from .io import COLUMNS, FORMAT, Solution, read_solution, write_solution
from .validate import RuleResult, ValidationReport, validate_solution

__all__ = ["COLUMNS", "FORMAT", "Solution", "write_solution", "read_solution", "validate_solution", "RuleResult",
           "ValidationReport"]
