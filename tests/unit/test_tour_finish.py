"""Complete tours: round trip, ordering, the thrust they need."""

import pytest

from kust.errors import InputError
from kust.tour.bush import Branch
from kust.tour.finish import CompleteTour, best_tours


def _tour(names, dv, rdv):
    k = len(names)
    epochs = tuple(59000.0 + 100.0 * i for i in range(k + 1))
    return CompleteTour(Branch(tuple(names), epochs, (3.0, 0.0, 0.0), tuple(dv), tuple((0.0, 0.0, 0.0) for _ in names)), rdv)


def test_complete_tours_round_trip_and_order():
    a = _tour(["A", "B", "C"], [0.2, 0.3], 0.5)
    b = _tour(["A", "B", "D"], [0.2, 0.3], 0.4)
    c = _tour(["A", "E"], [0.1], 0.1)
    assert CompleteTour.from_dict(a.as_dict()) == a
    assert best_tours([c, a, b, a], 10) == [b, a, c]  # most asteroids, then mass; one per body sequence
    assert a.final_mass_kg == pytest.approx(1500.0 * 2.718281828459045 ** (-(1.0) / 29.41995), rel=1e-6)
    with pytest.raises(InputError, match="missing field 'branch'"):
        CompleteTour.from_dict({})


def test_required_thrust_counts_the_rendezvous_on_the_last_leg():
    easy = _tour(["A", "B"], [0.2], 0.1)
    hard = _tour(["A", "B"], [0.2], 2.0)  # 2 km/s to brake on one 100-day leg
    assert easy.required_thrust_n(0.8) < 0.135 < hard.required_thrust_n(0.8)
