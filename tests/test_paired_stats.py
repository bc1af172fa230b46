"""Paired comparisons of success (forcelfd.stats): exact McNemar against the binomial sums
written out, the paired ratio's bootstrap interval by its coverage of a known ratio."""

from math import comb

import numpy as np
import pytest

from forcelfd.errors import ConfigError
from forcelfd.stats import mcnemar_exact, paired_ratio


def test_mcnemar_is_the_binomial_sum_over_discordant_pairs():
    a = np.array([1] * 30 + [1] * 9 + [0] * 3 + [0] * 8, dtype=bool)  # 30 both, 9 only a, 3 only b, 8 neither
    b = np.array([1] * 30 + [0] * 9 + [1] * 3 + [0] * 8, dtype=bool)
    res = mcnemar_exact(a, b)
    n = 12
    tail = sum(comb(n, i) for i in range(0, 4)) / 2**n  # P(X <= 3), X ~ Bin(12, 1/2)
    assert (res["only_a"], res["only_b"]) == (9, 3)
    assert res["p_two_sided"] == pytest.approx(min(1.0, 2 * tail), rel=1e-12)
    assert res["p_a_greater"] == pytest.approx(sum(comb(n, i) for i in range(9, 13)) / 2**n, rel=1e-12)
    assert mcnemar_exact(a, a) == {"only_a": 0, "only_b": 0, "p_two_sided": 1.0, "p_a_greater": 1.0}


def test_paired_ratio_interval_covers_the_true_ratio():
    """b succeeds with 0.8, a keeps each of b's successes with 0.9 and adds none: the true
    ratio is 0.9.  Over 100 sets of 200 paired trials the 95 % interval covers it about 95 times."""
    rng = np.random.default_rng(3)
    covered, widths = 0, []
    for i in range(100):
        b = rng.random(200) < 0.8
        a = b & (rng.random(200) < 0.9)
        res = paired_ratio(a, b, seed=i, n_resamples=999)
        assert res["ratio"] == pytest.approx(a.mean() / b.mean())
        assert res["ci"][0] <= res["ratio"] <= res["ci"][1]
        covered += res["ci"][0] <= 0.9 <= res["ci"][1]
        widths.append(res["ci"][1] - res["ci"][0])
    assert 88 <= covered <= 100
    # paired, the interval is narrower than the two rates' own intervals suggest: about
    # 2 * 1.96 * sqrt(0.1 * 0.9 / 160) = 0.093 (a's successes given b's are binomial)
    assert 0.06 < np.median(widths) < 0.13


def test_paired_outcomes_are_checked():
    with pytest.raises(ConfigError):
        mcnemar_exact([True, False], [True])
    with pytest.raises(ConfigError):
        paired_ratio([True, False], [False, False])
