"""The chi-square and binomial quantiles the filter's tests use, from ``scipy.special`` alone.

``scipy.stats`` costs about 1.3 s of start-up on every ``cvgnav correct``;
``scipy.special`` 0.2 s. These are the formulas ``scipy.stats`` itself
evaluates for these distributions (``chi2._ppf``, ``chi2._sf``,
``binom._ppf``), so the numbers are the same to the bit
(``tests/test_distributions.py`` checks them against ``scipy.stats``).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from cvgnav.errors import InputError

__all__ = ["chi2_ppf", "chi2_sf", "binom_ppf", "chi2_bounds", "window_count"]


def chi2_ppf(probability: float, dof: float) -> float:
    """The chi2(dof) quantile of ``probability``: ``scipy.stats.chi2.ppf``.

    Parameters
    ----------
    probability : float
        In [0, 1].
    dof : float
        Degrees of freedom, > 0.

    Returns
    -------
    float
        2 gammaincinv(dof/2, probability).
    """
    return float(2.0 * special.gammaincinv(0.5 * dof, probability))


def chi2_sf(value: float, dof: float) -> float:
    """The chi2(dof) survival function at ``value``: ``scipy.stats.chi2.sf``.

    Parameters
    ----------
    value : float
        The statistic, >= 0.
    dof : float
        Degrees of freedom, > 0.

    Returns
    -------
    float
        P(chi2(dof) > value).
    """
    return float(special.chdtrc(dof, value))


def binom_ppf(probability: float, trials: int, p: float) -> float:
    """The binomial(trials, p) quantile of ``probability``: ``scipy.stats.binom.ppf``.

    Parameters
    ----------
    probability : float
        In (0, 1).
    trials : int
        n >= 0.
    p : float
        Success probability in [0, 1].

    Returns
    -------
    float
        The smallest k with P(X <= k) >= probability.
    """
    if trials == 0:
        return 0.0
    k = math.ceil(special.bdtrik(probability, trials, p))
    below = max(k - 1, 0)
    return float(below if special.bdtr(below, trials, p) >= probability else k)


def chi2_bounds(dof: int, runs: int = 1, *, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the average of ``runs`` chi2(dof) variables.

    Parameters
    ----------
    dof : int
        Degrees of freedom of each variable, >= 1.
    runs : int
        Number of variables averaged, >= 1.
    probability : float
        Probability inside the bounds.

    Returns
    -------
    (low, high) : float
        chi2.ppf((1 -+ probability)/2, runs dof) / runs.
    """
    if dof < 1 or runs < 1:
        raise InputError("dof and runs must be >= 1")
    tail = 0.5 * (1.0 - probability)
    total = runs * dof
    return chi2_ppf(tail, total) / runs, chi2_ppf(1.0 - tail, total) / runs


def window_count(means: np.ndarray, window: int, *, level: float) -> tuple[int, int]:
    """Windows whose mean NIS lies outside its 95 % band, and the most a consistent filter leaves there.

    Parameters
    ----------
    means : ndarray, shape (M,)
        Mean NIS of M windows of ``window`` updates each.
    window : int
        Updates per window W.
    level : float
        False-alarm probability of the count.

    Returns
    -------
    outside : int
        Windows outside [chi2.ppf(0.025, W), chi2.ppf(0.975, W)] / W.
    allowed : int
        binom.ppf(1 - level, M, 0.05): independent windows of a consistent
        filter exceed it with probability at most ``level``.
    """
    low, high = chi2_bounds(1, window)
    outside = int(np.count_nonzero((means < low) | (means > high)))
    return outside, int(binom_ppf(1.0 - level, means.size, 0.05)) if means.size else 0
