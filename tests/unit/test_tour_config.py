"""Typed configuration: the shipped profiles, defaults in one place, one-line errors for bad files."""

from pathlib import Path

import pytest

from kust.errors import InputError
from kust.tour import config as K

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["quick", "full"])
def test_shipped_profiles_resolve(name):
    prof = K.load_profile(name)
    assert prof.name == name and prof.workers == 2
    assert prof.bush.capacity.thrust_n == 0.135 and prof.bush.capacity.duty == 0.8
    assert prof.bush.prune.keep == (100 if name == "quick" else 1000)
    assert K.BushConfig.from_dict(prof.bush.as_dict()) == prof.bush  # builtins round trip
    assert K.CoordinatorConfig.from_dict(prof.coordinator.as_dict()) == prof.coordinator


@pytest.mark.parametrize("path", sorted((ROOT / "launch_scripts").glob("*.toml")))
def test_launch_script_profiles_resolve(path):
    K.load_profile(str(path))


def test_defaults_are_in_one_place():
    d = K.defaults()
    assert d["prune"]["duration_slack_days"] == 325.0 and d["prune"]["mass_slope_kg_per_year"] == 92.0
    assert d["expand"]["radius_au"] == 0.1 and d["expand"]["horizon_days"] == 120.0
    assert K.BushConfig().prune == K.PruneConfig()
    assert K.BushConfig().replace(prune={"keep": 7}).prune.keep == 7


@pytest.mark.parametrize("text, expected", [
    ("[coordinator.prune]\nkep = 3\n", "[coordinator.prune] unknown key 'kep' (expected some of"),
    ("[coordinator.prune]\nkeep = 0\n", "[coordinator.prune] keep: expected a number >= 1, got 0"),
    ("[coordinator.expand]\nradius_au = \"far\"\n", "[coordinator.expand] radius_au: expected a finite number, got 'far'"),
    ("[coordinator.capacity]\nenabled = 1\n", "[coordinator.capacity] enabled: expected true or false, got 1"),
    ("[coordinator.expand]\ntof_offsets_days = []\n", "[coordinator.expand] tof_offsets_days: expected a non-empty list of numbers"),
    ("[coordinator.expand]\nmin_leg_days = 30.0\nmax_leg_days = 20.0\n", "max_leg_days: expected >= min_leg_days (30.0), got 20.0"),
    ("[coordinator]\nlease = 3\n", "[coordinator] unknown key 'lease' (expected some of"),
    ("[coordinator.stage1]\ntof_min = 3\n", "[coordinator.stage1] stage1: unknown setting(s) ['tof_min']"),
    ("[runn]\nname = 'x'\n", "unknown table [runn]"),
    ("[run]\nworkers = 0\n", "[run] workers: expected an integer >= 1, got 0"),
    ("[run\n", "not valid TOML"),
])
def test_a_malformed_profile_gets_one_line_naming_file_and_key(tmp_path, text, expected):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        K.load_profile(str(p))
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(p)) and expected in msg, msg


def test_an_unknown_profile_name():
    with pytest.raises(InputError, match="expected quick, full or a TOML file"):
        K.load_profile("quik")
