"""Chi-square quantiles for the gates, without scipy (which would double ``pureacl smooth``'s start-up).

For integer degrees of freedom the distribution has closed forms (regularized incomplete gamma of an
integer or half-integer); the quantile is found by bisection, on the upper tail where ``p`` is near 1,
so the gates' thresholds match scipy's ``chi2.ppf`` to ~1e-15 relative.
"""

from __future__ import annotations

import math

__all__ = ["chi2_cdf", "chi2_sf", "chi2_ppf"]


def _tail_sum(h: float, dof: int) -> float:
    """``e^-h`` times the finite series of the closed form (even: sum_{i < dof/2} h^i / i!; odd:
    sum_{i=1}^{(dof-1)/2} h^(i-1/2) / Gamma(i+1/2))."""
    if dof % 2 == 0:
        return sum(math.exp(i * math.log(h) - h - math.lgamma(i + 1)) for i in range(dof // 2))
    return sum(math.exp((i - 0.5) * math.log(h) - h - math.lgamma(i + 0.5)) for i in range(1, (dof - 1) // 2 + 1))


def chi2_sf(x: float, dof: int) -> float:
    """P(X > x) for X ~ chi-square with integer ``dof`` >= 1."""
    if x <= 0.0:
        return 1.0
    h = 0.5 * x
    return _tail_sum(h, dof) + (0.0 if dof % 2 == 0 else math.erfc(math.sqrt(h)))


def chi2_cdf(x: float, dof: int) -> float:
    """P(X <= x) for X ~ chi-square with integer ``dof`` >= 1."""
    if x <= 0.0:
        return 0.0
    h = 0.5 * x
    if dof % 2 == 0:
        return max(0.0, 1.0 - _tail_sum(h, dof))
    return max(0.0, math.erf(math.sqrt(h)) - _tail_sum(h, dof))


def chi2_ppf(p: float, dof: int) -> float:
    """The ``p`` quantile (0 < p < 1) of the chi-square distribution with integer ``dof`` >= 1."""
    if not 0.0 < p < 1.0 or int(dof) != dof or dof < 1:
        raise ValueError(f"chi2_ppf needs 0 < p < 1 and an integer dof >= 1, got p={p}, dof={dof}")
    dof = int(dof)
    upper = p > 0.5            # bisect on the tail that is small, where it is precise

    def below(x: float) -> bool:  # x lies below the quantile
        return chi2_sf(x, dof) > 1.0 - p if upper else chi2_cdf(x, dof) < p

    lo, hi = 0.0, max(1.0, float(dof))
    while below(hi):
        hi *= 2.0
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return hi
        lo, hi = (mid, hi) if below(mid) else (lo, mid)
