"""The shipped bush tours (48 and 52 asteroids) flown at low thrust end to end (slow: a few minutes)."""

import pytest

from kust.indirect.convert import convert_tour, solution_rows, solution_summary
from kust.solution import validate_solution, write_solution
from kust.tour.cli import example_tours
from kust.tour.model import read_tour


@pytest.mark.slow
def test_bush48_flies_at_least_47_asteroids_and_validates(tmp_path):
    tour = read_tour(example_tours()["bush48"])
    conv = convert_tour(tour)
    assert conv.success, conv.message
    assert conv.K >= 47 and len(conv.dropped) == conv.K_before - conv.K
    assert conv.final_mass_kg > 585.0
    assert conv.max_thrust_n < 0.135
    write_solution(tmp_path, solution_rows(conv), solution_summary(conv))
    report = validate_solution(tmp_path)
    assert report.ok, report.format()


@pytest.mark.slow
def test_bush52_flies_at_least_48_asteroids_and_validates(tmp_path):
    conv = convert_tour(read_tour(example_tours()["bush52"]))
    assert conv.success, conv.message
    assert conv.K >= 48 and conv.final_mass_kg >= 500.0
    write_solution(tmp_path, solution_rows(conv), solution_summary(conv))
    report = validate_solution(tmp_path)
    assert report.ok, report.format()
