r"""The readout noise of a log, estimated from the log itself, on its actual sample times.

The filter needs sigma_r, the white noise of the indicated angle, and a log
rarely states it. The smooth true angle and the slow periodic error cancel
in a second difference of the indicated angle, which leaves the noise. On
uniform sampling that is alpha_{i+1} - 2 alpha_i + alpha_{i-1}. On the
sample times a real logger gives (jitter, dropouts) that combination no
longer cancels the rate, and a log turning at Omega leaves Omega (h_2 - h_1)
in it: with 30 % jitter at 100 Hz the uniform estimate comes out 1.4x too
large at 180 deg/s and 5.8x at 1000 deg/s.

Here the second difference is divided on the actual steps h_1 = t_i -
t_{i-1}, h_2 = t_{i+1} - t_i:

.. math::

    u_i = \frac{h_2\,\alpha_{i-1} - (h_1 + h_2)\,\alpha_i + h_1\,\alpha_{i+1}}
               {\sqrt{h_1^2 + (h_1 + h_2)^2 + h_2^2}}

which is zero for any angle linear in time (it is h_1 h_2 times the
divided difference of the three samples) and, for white noise of sigma
sigma_r, has variance exactly sigma_r^2 (the weights are normalised). For
uniform spacing it is today's (alpha_{i-1} - 2 alpha_i + alpha_{i+1}) /
sqrt(6), so uniform logs give the same number (to rounding). A curved angle
leaves alpha'' h_1 h_2 (h_1 + h_2) / (2 sqrt(...)), about alpha'' h^2 / sqrt(6):
3 % of sigma_r for the seed gyro on a 120 +- 90 deg/s sine at 100 Hz, 10^-3 of
its variance. Across a dropout the angle is not that smooth: a triplet with a
step of seconds holds the rate change over the gap, h_1 (Omega_after -
Omega_before) / sqrt(2), several sigma_r at 100 Hz and too small for the clip
below to remove (it made the estimate 1 % too large on such logs), so
triplets with a step beyond :data:`GAP_FACTOR` times the median step are left
out.

The estimate: a first robust sigma_0 = 1.4826 MAD(u) sets a 5 sigma clip,
then sigma_r = RMS of the kept u, about twice as efficient as the MAD alone
(relative standard error about 1.6 / sqrt(N), the u being MA(2) correlated).
Quantisation adds its LSB^2/12 to sigma_r^2, which is what the filter
should use anyway.
"""

from __future__ import annotations

import math

import numpy as np

from cvgnav.errors import InputError

__all__ = ["estimate_white_noise", "estimate_readout_noise", "normalized_second_differences"]

MAD_TO_SIGMA = 1.4826
"""sigma of a normal distribution per unit median absolute deviation."""

CLIP_SIGMAS = 5.0
"""Second differences beyond this many robust sigmas are glitches or rate steps, not noise."""

GAP_FACTOR = 3.0
"""A step longer than this many median steps is a dropout: its second differences are not used."""


def normalized_second_differences(gyro_angle: np.ndarray, time: np.ndarray | None = None) -> np.ndarray:
    """Second differences of the angle on its sample times, each with the variance of one sample's noise.

    Parameters
    ----------
    gyro_angle : ndarray, shape (N,)
        Indicated case angle, rad, N >= 3.
    time : ndarray, shape (N,), optional
        Sample times, s, strictly increasing; None: uniform spacing.

    Returns
    -------
    ndarray, shape (N - 2,)
        u_i (module notes), rad: zero for an angle linear in time, variance
        sigma^2 for white noise of sigma.
    """
    a = np.asarray(gyro_angle, float)
    if time is None:
        return np.diff(a, 2) / math.sqrt(6.0)
    t = np.asarray(time, float)
    if t.shape != a.shape:
        raise InputError(f"time and gyro angle must have one length, got {t.size} and {a.size}")
    h = np.diff(t)
    if not (np.all(np.isfinite(t)) and np.all(h > 0)):
        raise InputError("time must be finite and strictly increasing to estimate the readout noise")
    h1, h2 = h[:-1], h[1:]
    d = np.diff(a)  # differences first: the angle itself may be thousands of radians
    return (h1 * d[1:] - h2 * d[:-1]) / np.sqrt(h1 * h1 + (h1 + h2) ** 2 + h2 * h2)


def estimate_readout_noise(gyro_angle: np.ndarray, time: np.ndarray | None = None) -> float:
    """Readout white-noise sigma from the log itself, rad (module notes).

    Parameters
    ----------
    gyro_angle : ndarray, shape (N,)
        Indicated case angle, rad, N >= 10.
    time : ndarray, shape (N,), optional
        The sample times, s, strictly increasing (jitter and gaps allowed;
        the second differences across a dropout are left out). None: uniform
        spacing assumed, which overestimates the noise of a turning gyro
        sampled irregularly.

    Returns
    -------
    float
        sigma_r, rad.
    """
    a = np.asarray(gyro_angle, float)
    if a.size < 10:
        raise InputError("need at least 10 samples to estimate the readout noise")
    sigma = estimate_white_noise(a, time)
    if not sigma > 0:
        raise InputError(
            "the gyro angle has no measurable noise: give the readout noise "
            "(EkfSettings.readout_noise_deg; on the command line --ekf readout_noise_deg=SIGMA)"
        )
    return sigma


def estimate_white_noise(values: np.ndarray, time: np.ndarray | None = None) -> float:
    """1 sigma of the white noise on a slowly varying signal: :func:`estimate_readout_noise`'s estimator, any unit.

    Parameters
    ----------
    values : ndarray, shape (N,), N >= 3
        The signal (the indicated angle, or a loop's logged effort).
    time : ndarray, shape (N,), optional
        Its sample times, s (None: uniform spacing).

    Returns
    -------
    float
        The clipped RMS of the normalised second differences (module notes),
        in the unit of ``values``; 0 for a noise-free signal linear in time.
    """
    a = np.asarray(values, float)
    if a.size < 3:
        raise InputError("need at least 3 samples to estimate a white noise")
    u = normalized_second_differences(a, time)
    if time is not None:
        h = np.diff(np.asarray(time, float))
        local = np.maximum(h[:-1], h[1:]) <= GAP_FACTOR * np.median(h)
        u = u[local] if np.count_nonzero(local) >= 8 else u
    sigma0 = MAD_TO_SIGMA * np.median(np.abs(u - np.median(u)))
    keep = np.abs(u) <= CLIP_SIGMAS * sigma0 if sigma0 > 0 else np.ones(u.shape, bool)
    return float(np.sqrt(np.mean(u[keep] ** 2)))
