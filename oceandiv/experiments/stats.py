"""Welch's and the paired t-test, the rules by which the generated reports claim an order between two cells.

A report's cells hold a mean, the population standard deviation ``std`` over their ``n`` values and
``n``. Two cells are *separated* when Welch's two-sided t-test rejects equal means at ``alpha``
(5 % by default): ``|m1 - m2| > t_{1 - alpha/2, nu} * sqrt(se1^2 + se2^2)`` with the standard
error ``se = std / sqrt(n - 1)`` (the sample standard deviation over sqrt(n)) and the
Welch-Satterthwaite degrees of freedom ``nu = (se1^2 + se2^2)^2 / (se1^4 / (n1 - 1) + se2^4 / (n2 - 1))``
(Welch 1947, Biometrika 34, 28-35). With few values the quantile is large (12.7 at nu = 1, 4.30 at
nu = 2), so two seeds a side rarely separate: a fixed two-standard-error rule would claim orders
at about 70-80 % confidence there.

Where two cells were measured on the same units (Fig. 5's controllers and Table II's cells on the
same evaluation env seeds, Fig. 6's strategies from the same start states) the paired test is the
right one: it tests the mean of the per-unit differences ``d`` against its own spread,
``|mean(d)| > t_{1 - alpha/2, n - 1} * sd(d) / sqrt(n)`` with the sample std ``sd`` (Student 1908;
any textbook, e.g. Rice, Mathematical Statistics and Data Analysis, §11.3). Variation the units share
(a hard start state, a rough sea draw) cancels in ``d``, so it separates gaps Welch's test, which
counts that variation twice, cannot.

The Student t distribution function is ``F(t) = 1 - I_x(nu/2, 1/2) / 2`` for ``t >= 0`` with
``x = nu / (nu + t^2)`` and the regularised incomplete beta function ``I`` evaluated by its continued
fraction (modified Lentz; Press et al., Numerical Recipes, 3rd ed., §6.4).
"""

from __future__ import annotations

import math
from statistics import NormalDist

__all__ = ["betainc", "student_t_cdf", "student_t_quantile", "welch_separated", "paired_separated"]


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function ``I_x(a, b)`` for ``a, b > 0`` and ``0 <= x <= 1``."""
    if not (a > 0 and b > 0):
        raise ValueError(f"betainc needs a, b > 0, got a={a!r}, b={b!r}")
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc needs 0 <= x <= 1, got x={x!r}")
    if x in (0.0, 1.0):
        return x
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x > (a + 1.0) / (a + b + 2.0):  # the fraction converges fast only below this point: use symmetry
        return 1.0 - betainc(b, a, 1.0 - x)
    tiny, c, d = 1e-300, 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    frac = d
    for m in range(1, 500):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            frac *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return math.exp(log_front) * frac / a


def student_t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` > 0 degrees of freedom."""
    if not df > 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df!r}")
    tail = 0.5 * betainc(0.5 * df, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def student_t_quantile(p: float, df: float) -> float:
    """The ``p``-quantile (0 < p < 1) of Student's t with ``df`` > 0 degrees of freedom (bisection to
    1e-12 relative on :func:`student_t_cdf`; above 1e5 degrees of freedom the normal quantile with its
    first correction, Abramowitz & Stegun 26.7.5)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"quantile level must be in (0, 1), got {p!r}")
    if p < 0.5:
        return -student_t_quantile(1.0 - p, df)
    if df > 1e5:  # lgamma of huge arguments loses the digits; the first-order expansion is exact to ~1e-10 here
        z = NormalDist().inv_cdf(p)
        return z + (z ** 3 + z) / (4.0 * df)
    lo, hi = 0.0, 1.0
    while student_t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if student_t_cdf(mid, df) < p else (lo, mid)
    return 0.5 * (lo + hi)


def welch_separated(m1: float, std1: float, n1: int, m2: float, std2: float, n2: int, alpha: float = 0.05) -> bool:
    """Whether Welch's two-sided t-test at level ``alpha`` separates two cells given as mean,
    population std and count. A cell of fewer than two values has no spread: never separated.
    Neither are two cells without spread (std 0): the test has nothing to scale their gap by, and
    few integer counts (SSN over two start states) often repeat a value by chance."""
    if min(n1, n2) < 2:
        return False
    v1, v2 = std1 ** 2 / (n1 - 1), std2 ** 2 / (n2 - 1)  # squared standard errors
    gap = abs(m1 - m2)
    if v1 + v2 == 0.0:
        return False
    df = (v1 + v2) ** 2 / (v1 ** 2 / (n1 - 1) + v2 ** 2 / (n2 - 1))
    return gap > student_t_quantile(1.0 - alpha / 2.0, df) * math.sqrt(v1 + v2)


def paired_separated(diffs, alpha: float = 0.05) -> bool:
    """Whether the paired two-sided t-test at level ``alpha`` rejects a zero mean of the per-unit
    differences ``diffs`` (one value per shared unit). Fewer than two differences, or differences
    without spread (all equal: nothing to scale their mean by, as in :func:`welch_separated`), are
    never separated."""
    d = [float(v) for v in diffs]
    n = len(d)
    if n < 2:
        return False
    mu = sum(d) / n
    var = sum((v - mu) ** 2 for v in d) / (n - 1)
    if var <= 1e-24 * max(1.0, mu * mu):  # equal differences up to rounding
        return False
    return abs(mu) > student_t_quantile(1.0 - alpha / 2.0, n - 1) * math.sqrt(var / n)
