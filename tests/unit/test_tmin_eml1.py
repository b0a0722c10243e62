"""EML1 osculating elements against the seed's Table 1 and the time-scale helper."""

import json
import math
import subprocess
import sys

import pytest

from kust.errors import InputError
from kust.tmin.eml1 import PAPER_TABLE1, elements_table, eml1_state, l1_gamma
from kust.tmin.timescale import epoch_jd

UTC = "2021-09-18T12:00:00"


def test_tdb_epoch_matches_reference():
    # the paper's epoch: JD_TDB = 2459476.00080074 (TT - UTC = 69.184 s)
    assert epoch_jd(UTC) == pytest.approx(2459476.00080074, abs=2e-8)
    assert (epoch_jd(UTC, "tt") - epoch_jd(UTC, "paper")) * 86400 == pytest.approx(37.0, abs=1e-6)


def test_bad_utc_raises_input_error():
    with pytest.raises(InputError):
        epoch_jd("18.09.2021")
    with pytest.raises(InputError):
        epoch_jd("1969-01-01T00:00:00")


def test_l1_gamma():
    assert l1_gamma() == pytest.approx(0.150934282, abs=1e-9)


@pytest.mark.parametrize("scale", ["tdb", "paper"])
def test_table1_within_1e4_relative(scale):
    tab = elements_table(eml1_state(UTC, scale=scale))
    for centre, ref in PAPER_TABLE1.items():
        for key, val in ref.items():
            assert tab[centre][key] == pytest.approx(val, rel=1e-4), (centre, key)
    # the blank geocentric i and RAAN of Table 1 equal the selenocentric ones (both states in the Moon's plane)
    assert tab["geocentric"]["i_deg"] == pytest.approx(tab["selenocentric"]["i_deg"], abs=1e-9)


def test_paper_time_scale_reaches_printed_angle_precision():
    tab = elements_table(eml1_state(UTC, scale="paper"))
    for centre, ref in PAPER_TABLE1.items():
        for key in ("argp_deg", "nu_deg", "i_deg"):
            if key in ref:
                assert tab[centre][key] == pytest.approx(ref[key], abs=6e-4), (centre, key)


def test_argument_of_latitude_differs_by_180():
    st = eml1_state(UTC)
    u_gc = st.geocentric["argp"] + st.geocentric["nu"]
    u_sc = st.selenocentric["argp"] + st.selenocentric["nu"]
    assert math.remainder(u_gc - u_sc - math.pi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_cli_json_keys():
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "eml1", "--utc", UTC, "--json"], capture_output=True, text=True, check=True)
    data = json.loads(out.stdout)
    for centre in ("geocentric", "selenocentric"):
        assert set(data[centre]) == {"a_km", "e", "i_deg", "raan_deg", "argp_deg", "nu_deg"}
    assert data["selenocentric"]["e"] == pytest.approx(0.714726, rel=1e-4)
