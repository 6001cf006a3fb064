"""Welch's t-test of the reports (oceandiv/experiments/stats.py) against textbook values."""

import math

import pytest

from oceandiv.experiments.stats import betainc, paired_separated, student_t_cdf, student_t_quantile, welch_separated


@pytest.mark.parametrize("df, q", [(1, 12.7062047), (2, 4.3026527), (3, 3.1824463), (10, 2.2281389),
                                   (30, 2.0422725), (1e5, 1.9599877), (1e7, 1.9599642),
                                   (1e12, 1.9599640)])
def test_t_quantile_matches_the_tables(df, q):
    assert student_t_quantile(0.975, df) == pytest.approx(q, rel=1e-7)
    assert student_t_quantile(0.025, df) == pytest.approx(-q, rel=1e-7)


def test_t_cdf_closed_forms():
    # df = 1 is Cauchy: F(t) = 1/2 + atan(t) / pi; df = 2: F(t) = 1/2 + t / (2 sqrt(2 + t^2))
    for t in (-3.0, -0.4, 0.0, 0.7, 5.0, 40.0):
        assert student_t_cdf(t, 1) == pytest.approx(0.5 + math.atan(t) / math.pi, abs=1e-13)
        assert student_t_cdf(t, 2) == pytest.approx(0.5 + t / (2 * math.sqrt(2 + t * t)), abs=1e-13)


def test_betainc_integer_case_is_a_binomial_tail():
    # I_x(a, b) = P(Binomial(a + b - 1, x) >= a)
    for a, b, x in ((2, 3, 0.4), (1, 1, 0.3), (5, 2, 0.9), (3, 7, 0.05)):
        n = a + b - 1
        tail = sum(math.comb(n, k) * x ** k * (1 - x) ** (n - k) for k in range(a, n + 1))
        assert betainc(a, b, x) == pytest.approx(tail, rel=1e-12)
    with pytest.raises(ValueError, match="0 <= x <= 1"):
        betainc(1, 1, 1.5)


def test_welch_separation_follows_the_t_quantile():
    # equal cells of n = 9, std 1: SE of the difference 0.5 on 16 df, t = 2.1199: threshold 1.05996
    assert welch_separated(0.0, 1.0, 9, 1.061, 1.0, 9) and not welch_separated(0.0, 1.0, 9, 1.059, 1.0, 9)
    assert not welch_separated(0.0, 1.0, 1, 100.0, 1.0, 9)  # one value: no spread to judge by
    # two cells without spread: nothing to scale the gap by, however large (SSN 27, 27 vs 26, 26)
    assert not welch_separated(27.0, 0.0, 2, 26.0, 0.0, 2) and not welch_separated(1.0, 0.0, 3, 1.0, 0.0, 3)
    assert welch_separated(27.0, 0.0, 2, 20.0, 0.5, 2)  # one cell with spread: the test scales by it
    # unequal spreads: the Welch-Satterthwaite df (not n1 + n2 - 2) sets the quantile
    v1, v2 = 4.0 / 4, 0.01 / 4
    df = (v1 + v2) ** 2 / (v1 ** 2 / 4 + v2 ** 2 / 4)
    edge = student_t_quantile(0.975, df) * math.sqrt(v1 + v2)
    assert welch_separated(0.0, 2.0, 5, edge * 1.0001, 0.1, 5) and not welch_separated(0.0, 2.0, 5, edge * 0.9999, 0.1, 5)


def test_paired_separation_tests_the_mean_difference_against_its_own_spread():
    # differences 1, 2, 3: mean 2, sd 1, se 1/sqrt(3) on 2 df: t = 3.46 < 4.303
    assert not paired_separated([1.0, 2.0, 3.0])
    edge = student_t_quantile(0.975, 2) / math.sqrt(3)  # the mean of d at which t reaches the quantile, sd 1
    assert paired_separated([edge * 1.0001 - 1, edge * 1.0001, edge * 1.0001 + 1])
    assert not paired_separated([edge * 0.9999 - 1, edge * 0.9999, edge * 0.9999 + 1])
    assert paired_separated([-1.0, -1.1, -0.9])  # the sign does not matter: two-sided
    assert not paired_separated([5.0])  # one unit: no spread
    assert not paired_separated([1.0, 1.0, 1.0])  # equal differences: nothing to scale by (as Welch's zero spread)
    # a gap the units' shared variation hides from Welch's test: cells 1, 2, 3 and 1.1, 2.12, 3.1
    a, b = [1.0, 2.0, 3.0], [1.1, 2.12, 3.1]
    pop_std = lambda x: math.sqrt(sum((v - sum(x) / 3) ** 2 for v in x) / 3)  # noqa: E731
    assert not welch_separated(sum(a) / 3, pop_std(a), 3, sum(b) / 3, pop_std(b), 3)
    assert paired_separated([y - x for x, y in zip(a, b)])
