"""Pruning: the ranking trades mass against time, quotas keep launch dates, digests are canonical."""

import math

from kust.tour.bush import Branch
from kust.tour.config import BushConfig
from kust.tour.prune import kept_digest, prune


def _fake(name, launch, dur, dv):
    return Branch(("A", name), (launch, launch + 40.0, launch + dur), (1.0, 0.0, 0.0), (dv,), ((0.0,) * 3, (0.0,) * 3))


def test_ranking_trades_mass_against_time_and_quotas_keep_launch_dates():
    cheap_slow = _fake("B", 59000.0, 300.0, 0.10)
    dear_fast = _fake("C", 59000.0, 100.0, 0.30)
    p = BushConfig().replace(prune={"keep": 1, "launch_share": 1.0, "prefix_share": 1.0}).prune
    # least dv prefers the cheap slow branch; the default 300 kg/yr makes 200 days worth ~164 kg, more than ~10 kg of dv
    least_dv = BushConfig().replace(prune={"keep": 1, "rank_kg_per_year": 0.0, "launch_share": 1.0, "prefix_share": 1.0}).prune
    assert prune([dear_fast, cheap_slow], least_dv)[0] == [cheap_slow]
    assert prune([dear_fast, cheap_slow], p)[0] == [dear_fast]
    # one launch date would take every place; a quota of 25 % leaves room for the others
    same = [_fake(f"X{i}", 59000.0, 100.0 + i, 0.1) for i in range(8)]
    other = [_fake(f"Y{i}", 59400.0 + 130 * i, 200.0, 0.2) for i in range(3)]
    q = BushConfig().replace(prune={"keep": 4, "launch_share": 0.25, "prefix_share": 1.0, "launch_window_days": 120.0}).prune
    kept, counts = prune(same + other, q)
    assert counts["n_launch_dates"] == 4 and sum(b.epochs[0] == 59000.0 for b in kept) == 1
    kept_all, _ = prune(list(reversed(same + other)), q)
    assert kept_all == kept
    # places the quotas leave free go to the best held back
    q2 = BushConfig().replace(prune={"keep": 6, "launch_share": 0.2, "prefix_share": 1.0}).prune
    kept2, _ = prune(same + other, q2)
    assert len(kept2) == 6


def test_the_digest_hashes_values_rounded_to_six_decimals():
    a = _fake("B", 59000.0, 300.0, 0.1)
    last_bit = Branch(a.bodies, a.epochs, (math.nextafter(1.0, 2.0), 0.0, 0.0), a.dv_kms, a.v_arr_kms)
    moved = Branch(a.bodies, a.epochs, (1.0 + 1e-5, 0.0, 0.0), a.dv_kms, a.v_arr_kms)
    negative_zero = Branch(a.bodies, a.epochs, a.vinf_kms, a.dv_kms, ((-0.0,) * 3, (0.0,) * 3))
    assert kept_digest([a]) == kept_digest([last_bit]) == kept_digest([negative_zero])
    assert kept_digest([a]) != kept_digest([moved]) and kept_digest([a, moved]) != kept_digest([moved, a])
