"""The filter's input checks in one compiled pass over the rows (issue 13: a 24-hour log's chunks).

:func:`inputs_clean` answers, in one loop over the rows, whether the checks
of :func:`cvgnav.ekf_kernel_io.check_inputs`, :func:`cvgnav.ekf_kernel_io.kernel_inputs`
(a reference sigma in [0, 90 deg]) and :func:`cvgnav.ekf_inputs.check_optional_inputs`
all pass; numpy's versions make some twenty passes. It says only yes or no:
on no, the caller runs those checks, which name the first bad row as they
always have (:func:`cvgnav.ekf_kernel_io.checked_kernel_inputs`). Compiled
without the GIL, so a stream's reader thread runs it while the kernel filters.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["SIGMA_LIMIT", "EFFORT_LIMIT", "TEMPERATURE_RANGE", "inputs_clean", "ABSENT"]

SIGMA_LIMIT = 90 * math.pi / 180
"""Largest reference 1 sigma per row, rad (the bound of :func:`cvgnav.ekf_kernel_io.kernel_inputs`)."""
EFFORT_LIMIT = 1e6
"""The efforts' bound, |effort| < this (:func:`cvgnav.ekf_inputs.check_optional_inputs`)."""
TEMPERATURE_RANGE = (-273.15, 1000.0)
"""The temperature's bounds, degC, both included (:func:`cvgnav.ekf_inputs.check_optional_inputs`)."""
ABSENT = np.empty(0)
"""What :func:`inputs_clean` takes for an optional column not given."""


@njit(cache=True, nogil=True)
def _bounded(values, limit):  # pragma: no cover
    for i in range(values.shape[0]):
        a = values[i]
        if not math.isnan(a) and not abs(a) < limit:
            return False
    return True


@njit(cache=True, nogil=True)
def _clean(t, gyro, theta, sigma, amplitude, quadrature, stationary, temperature, limits):  # pragma: no cover
    n = t.shape[0]
    for i in range(n):
        if not (math.isfinite(t[i]) and math.isfinite(gyro[i]) and math.isfinite(theta[i])):
            return False
        if i > 0 and not t[i] > t[i - 1]:
            return False
    for i in range(sigma.shape[0]):
        a = sigma[i]
        if not math.isnan(a) and not (a >= 0.0 and a <= limits[0]):
            return False
    # one loop each: a tuple of a read-only and a writable array (a screened effort) does not type in numba
    if not (_bounded(amplitude, limits[1]) and _bounded(quadrature, limits[1])):
        return False
    for i in range(stationary.shape[0]):
        a = stationary[i]
        if not math.isnan(a) and not (a == 0.0 or a == 1.0):
            return False
    for i in range(temperature.shape[0]):
        a = temperature[i]
        if not math.isnan(a) and not (a >= limits[2] and a <= limits[3]):
            return False
    return True


_LIMITS = np.array([SIGMA_LIMIT, EFFORT_LIMIT, *TEMPERATURE_RANGE])


def inputs_clean(
    t: np.ndarray,
    gyro: np.ndarray,
    theta: np.ndarray,
    table_sigma: np.ndarray = ABSENT,
    amplitude_effort: np.ndarray = ABSENT,
    quadrature_effort: np.ndarray = ABSENT,
    stationary: np.ndarray = ABSENT,
    temperature: np.ndarray = ABSENT,
) -> bool:
    """Whether the filter's inputs pass every row check (one compiled pass; see the module notes).

    Parameters
    ----------
    t, gyro, theta : ndarray, shape (N,)
        Time (s), gyro and pattern angle (rad): contiguous float64; finite, the time strictly increasing.
    table_sigma : ndarray, shape (N,), optional
        The reference's 1 sigma per row, rad: NaN or in [0, :data:`SIGMA_LIMIT`].
    amplitude_effort, quadrature_effort : ndarray, shape (N,), optional
        NaN or below :data:`EFFORT_LIMIT` in magnitude.
    stationary : ndarray, shape (N,), optional
        NaN, 0 or 1.
    temperature : ndarray, shape (N,), optional
        NaN or within :data:`TEMPERATURE_RANGE`, degC.

    Returns
    -------
    bool
        True when every check passes; False when one fails (the numpy checks then name it).
        The optional arrays not given (:data:`ABSENT`) are not checked.
    """
    return bool(
        _clean(t, gyro, theta, table_sigma, amplitude_effort, quadrature_effort, stationary, temperature, _LIMITS)
    )
