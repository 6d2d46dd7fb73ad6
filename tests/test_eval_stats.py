"""The evaluation's statistics against published values: Wilson score intervals (Newcombe 1998, Table I,
method 3), sample standard deviations, the exact McNemar test."""

from __future__ import annotations

import math

import pytest

from dpaftg_ctrl.evaluation.stats import Z95, mcnemar_exact, rate, spread, wilson_interval

# Newcombe, "Two-sided confidence intervals for the single proportion: comparison of seven methods",
# Statistics in Medicine 17 (1998) 857-872, Table I, method 3 (Wilson score, no continuity correction)
NEWCOMBE = {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605), (0, 20): (0.0, 0.1611),
            (1, 29): (0.0061, 0.1718)}


@pytest.mark.parametrize(("k", "n"), list(NEWCOMBE))
def test_wilson_interval_matches_newcombes_table(k, n):
    lo, hi = wilson_interval(k, n)
    assert (round(lo, 4), round(hi, 4)) == NEWCOMBE[(k, n)]


def test_wilson_interval_at_the_edges_and_the_papers_trial_counts():
    assert wilson_interval(0, 0) is None
    assert wilson_interval(5, 5)[1] == 1.0 and wilson_interval(0, 5)[0] == 0.0
    # 15 of 15 (the paper's DPA-FTG): the interval still reaches down to ~80 %
    assert wilson_interval(15, 15) == pytest.approx((0.7961, 1.0), abs=1e-4)
    assert wilson_interval(29, 29) == pytest.approx((0.8830, 1.0), abs=1e-4)  # Newcombe's 29/29 row
    for k in range(0, 22):
        lo, hi = wilson_interval(k, 21)
        assert 0.0 <= lo <= k / 21 <= hi <= 1.0
    # wider for fewer trials, at the same rate
    assert wilson_interval(4, 5)[0] < wilson_interval(16, 20)[0]
    assert abs(Z95 - 1.959964) < 1e-6
    with pytest.raises(ValueError):
        wilson_interval(6, 5)
    with pytest.raises(ValueError):
        wilson_interval(-1, 5)


def test_rate_and_spread():
    r = rate([True, False, True, True])
    assert (r["k"], r["n"], r["rate"]) == (3, 4, 0.75) and r["ci"] == list(wilson_interval(3, 4))
    assert rate([]) == {"k": 0, "n": 0, "rate": None, "ci": None}
    s = spread([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0, None])
    assert s["n"] == 8 and s["mean"] == 5.0
    assert s["std"] == pytest.approx(math.sqrt(32 / 7))  # sample std, ddof 1
    assert spread([3.0]) == {"mean": 3.0, "std": None, "n": 1}
    assert spread([None]) == {"mean": None, "std": None, "n": 0}


def test_mcnemar_exact_is_the_two_sided_binomial_test_of_the_discordant_pairs():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(6, 0) == pytest.approx(2 / 64)
    assert mcnemar_exact(0, 6) == mcnemar_exact(6, 0)
    assert mcnemar_exact(10, 1) == pytest.approx(2 * (1 + 11) / 2 ** 11)
    assert mcnemar_exact(1, 2) == 1.0  # capped: 2 * P(X <= 1) = 2 * 4/8
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)
