"""The compiled kernel's inputs and outputs: :class:`KernelInputs` (built by :func:`kernel_inputs`), the output arrays.

A stable interface for compiled callers of :func:`cvgnav.ekf_kernel.run_kernel`
(re-exported there): equal-length float arrays, SI, NaN = absent.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from cvgnav.errors import InputError

__all__ = [
    "check_inputs",
    "checked_kernel_inputs",
    "KernelInputs",
    "INPUT_COLUMNS",
    "kernel_inputs",
    "KernelOutputs",
    "FULL_RUN_FIELDS",
    "allocate_outputs",
]

# --- the kernel's per-row inputs -------------------------------------------------------
KernelInputs = namedtuple(
    "KernelInputs",
    (
        "t",
        "theta",
        "gyro",
        "table",
        "table_variance",
        "amplitude_effort",
        "quadrature_effort",
        "stationary",
        "temperature",
    ),
)
KernelInputs.__doc__ = """The per-row inputs of the kernel: equal-length float arrays (N,), SI, NaN = absent.

t (s, increasing); theta, the measured pattern angle (rad); gyro, the indicated angle
(rad); table, the table angle (rad; NaN: no reference); table_variance, the row's own
reference variance sigma_T,i^2 (rad^2; NaN: the model's ``table_noise``^2); amplitude_effort
(1/s) and quadrature_effort (rad/s), the loops' logged efforts (NaN: not logged);
stationary, 1.0 where the case is known not to turn (0 or NaN: not known); temperature, the
resonator's (degC or K: only differences are used; NaN: not logged, the last one holds;
:mod:`cvgnav.ekf_temperature`). Build it with
:func:`kernel_inputs`; a numba-compatible named tuple, stable for compiled callers.
"""

INPUT_COLUMNS = {
    "table_sigma": "table_sigma_deg",
    "amplitude_effort": "amplitude_control_per_s",
    "quadrature_effort": "quadrature_control_per_s",
    "stationary": "stationary",
    "temperature": "temperature_c",
}
"""The optional filter inputs (keyword of :func:`kernel_inputs`) and the log column (DESIGN 5.1) of each."""


def kernel_inputs(
    time: np.ndarray,
    gyro_angle: np.ndarray,
    pattern_angle: np.ndarray,
    table_angle: np.ndarray,
    *,
    table_sigma: np.ndarray | None = None,
    amplitude_effort: np.ndarray | None = None,
    quadrature_effort: np.ndarray | None = None,
    stationary: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
) -> KernelInputs:
    """The kernel's inputs from arrays (SI); an absent column is a NaN array.

    Parameters
    ----------
    time : ndarray, shape (N,)
        s.
    gyro_angle, pattern_angle, table_angle : ndarray, shape (N,)
        alpha_g, theta and alpha_T, rad (alpha_T NaN without reference).
    table_sigma : ndarray, shape (N,), optional
        The reference's own 1 sigma per row, rad, in [0, 90 deg] (NaN: the model's ``table_noise``).
    amplitude_effort, quadrature_effort : ndarray, shape (N,), optional
        The loops' logged efforts, 1/s and rad/s (NaN where not logged).
    stationary : ndarray, shape (N,), optional
        1 where the case is known not to turn.
    temperature : ndarray, shape (N,), optional
        The resonator's temperature, degC (NaN where not logged).

    Returns
    -------
    KernelInputs
        Contiguous float64 arrays (fresh where converted).
    """
    t = np.ascontiguousarray(time, dtype=float)
    n = t.shape[0]

    def column(values, square=False):
        if values is None:
            return np.full(n, np.nan)
        a = np.ascontiguousarray(values, dtype=float)
        if a.shape != (n,):
            raise InputError(f"every filter input must have shape ({n},), got {a.shape}")
        if not square:
            return a
        bad = ~np.isnan(a) & ~((a >= 0) & (a <= 90 * math.pi / 180))  # a sigma in [0, 90 deg]
        if np.any(bad):
            row = int(np.argmax(bad))
            raise InputError(f"filter input table_sigma_deg out of range at row {row + 1}: {np.degrees(a[row])!r}")
        return a * a

    return KernelInputs(
        t=t,
        theta=column(pattern_angle),
        gyro=column(gyro_angle),
        table=column(table_angle),
        table_variance=column(table_sigma, square=True),
        amplitude_effort=column(amplitude_effort),
        quadrature_effort=column(quadrature_effort),
        stationary=column(stationary),
        temperature=column(temperature),
    )


# --- the compiled whole-log kernel -----------------------------------------------
KernelOutputs = namedtuple(
    "KernelOutputs",
    (
        "x",
        "variance",
        "innovation",
        "innovation_variance",
        "lock_in",
        "updated",
        "gated",
        "corrected_angle_variance",
        "P",
        "x_prior",
        "P_prior",
        "F",
        "Q",
        "extra_innovation",
        "extra_innovation_variance",
        "extra_gated",
        "bias_rate",
        "bias_rate_variance",
    ),
)
KernelOutputs.__doc__ = """The arrays the kernel writes, named as the fields of :class:`cvgnav.ekf.FilterRun`.

x, variance (N, n): posterior states and covariance diagonals; innovation,
innovation_variance (N,): y and S, NaN where not updated; lock_in, updated,
gated (N,) bool; corrected_angle_variance (N,): of the corrected output,
rad^2; P, x_prior, P_prior, F, Q: posterior covariances, priors, transition
and process-noise matrices (N, ...) when the full run is kept, else of length
0 (:data:`FULL_RUN_FIELDS`); extra_innovation, extra_innovation_variance (N, 3) and
extra_gated (N, 3) bool: y, S and the gate of the amplitude effort, the quadrature effort
and the stationary update (:data:`cvgnav.ekf_efforts.EXTRA_MEASUREMENTS`), NaN where not
used; bias_rate, bias_rate_variance (N,): the estimated rate error of the indicated angle
and its variance, rad/s and (rad/s)^2 (NaN where not computed).
"""
FULL_RUN_FIELDS = ("P", "x_prior", "P_prior", "F", "Q")
"""The fields of :class:`KernelOutputs` filled only when the full run is kept."""


def allocate_outputs(
    samples: int, dim: int, *, keep_full: bool, extras: tuple | None = None, variance: bool = True
) -> KernelOutputs:
    """Empty output arrays for :func:`cvgnav.ekf_kernel.run_kernel`.

    Parameters
    ----------
    samples : int
        N.
    dim : int
        n, the number of states.
    keep_full : bool
        Size the :data:`FULL_RUN_FIELDS` for N samples (else 0).
    extras : (ndarray, ndarray, ndarray), optional
        ``extra_innovation``, ``extra_innovation_variance`` (N, 3), NaN, and ``extra_gated`` (N, 3), False,
        lent by a caller whose rows have no effort and no stationary flag (the kernel then writes none of
        them, so chunks may share them); default fresh ones.
    variance : bool
        Size ``variance`` (the states' variances) for N samples; else 0 rows, and the kernel stores none
        (a stream's lean output needs none of them: 32 bytes a row the kernel does not write).

    Returns
    -------
    KernelOutputs
    """
    full = samples if keep_full else 0
    if extras is None or any(a.shape != (samples, 3) for a in extras):
        extras = (
            np.full((samples, 3), np.nan),  # the kernel writes only the rows it uses
            np.full((samples, 3), np.nan),
            np.zeros((samples, 3), dtype=np.bool_),
        )
    return KernelOutputs(
        x=np.empty((samples, dim)),
        variance=np.empty((samples if variance else 0, dim)),
        innovation=np.empty(samples),
        innovation_variance=np.empty(samples),
        lock_in=np.empty(samples, dtype=np.bool_),
        updated=np.empty(samples, dtype=np.bool_),
        gated=np.empty(samples, dtype=np.bool_),
        corrected_angle_variance=np.empty(samples),
        P=np.empty((full, dim, dim)),
        x_prior=np.empty((full, dim)),
        P_prior=np.empty((full, dim, dim)),
        F=np.empty((full, dim, dim)),
        Q=np.empty((full, dim, dim)),
        extra_innovation=extras[0],
        extra_innovation_variance=extras[1],
        extra_gated=extras[2],
        bias_rate=np.empty(samples),
        bias_rate_variance=np.empty(samples),
    )


def check_inputs(
    time: np.ndarray, gyro_angle: np.ndarray, pattern_angle: np.ndarray, table_angle: np.ndarray
) -> list[np.ndarray]:
    """The filter's input arrays, checked and made contiguous float arrays.

    Parameters
    ----------
    time : ndarray, shape (N,)
        s, strictly increasing.
    gyro_angle, pattern_angle : ndarray, shape (N,)
        alpha_g and theta, rad, finite.
    table_angle : ndarray, shape (N,)
        alpha_T, rad, NaN without reference.

    Returns
    -------
    list of ndarray
        ``[time, gyro_angle, pattern_angle, table_angle]``.
    """
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (time, gyro_angle, pattern_angle, table_angle)]
    n = arrays[0].shape[0]
    if any(a.ndim != 1 or a.shape[0] != n for a in arrays):
        raise InputError("time, gyro angle, pattern angle and table angle must be 1-D arrays of one length")
    for name, a in zip(("time", "gyro angle", "pattern angle"), arrays[:3], strict=True):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name} must be finite at every sample (row {int(np.argmax(~np.isfinite(a))) + 1})")
    if n > 1 and not np.all(np.diff(arrays[0]) > 0):
        raise InputError("time must be strictly increasing")
    return arrays


def checked_kernel_inputs(
    time: np.ndarray,
    gyro_angle: np.ndarray,
    pattern_angle: np.ndarray,
    table_angle: np.ndarray,
    *,
    table_sigma: np.ndarray | None = None,
    amplitude_effort: np.ndarray | None = None,
    quadrature_effort: np.ndarray | None = None,
    stationary: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
    absent: np.ndarray | None = None,
) -> KernelInputs:
    """:func:`check_inputs`, :func:`kernel_inputs` and the optional inputs' checks, the rows checked in one pass.

    The same arrays and the same errors as those three in turn
    (:func:`cvgnav.ekf_inputs.check_optional_inputs` last): the rows are
    checked by one compiled loop (:func:`cvgnav.input_checks.inputs_clean`),
    and only when it finds a bad one do the three run, to name it.

    Parameters
    ----------
    time, gyro_angle, pattern_angle, table_angle : ndarray, shape (N,)
        As :func:`check_inputs`.
    table_sigma, amplitude_effort, quadrature_effort, stationary, temperature : ndarray, shape (N,), optional
        As :func:`kernel_inputs`.
    absent : ndarray, shape (N,), optional
        A NaN array the caller lends for every optional column not given
        (read only by the kernel; shared, not copied); default a fresh one per column.

    Returns
    -------
    KernelInputs
    """
    from cvgnav.input_checks import ABSENT, inputs_clean

    arrays = [np.ascontiguousarray(a, dtype=float) for a in (time, gyro_angle, pattern_angle, table_angle)]
    optional = {
        "table_sigma": table_sigma,
        "amplitude_effort": amplitude_effort,
        "quadrature_effort": quadrature_effort,
        "stationary": stationary,
        "temperature": temperature,
    }
    given = {key: np.ascontiguousarray(v, dtype=float) for key, v in optional.items() if v is not None}
    n = arrays[0].shape[0] if arrays[0].ndim == 1 else -1
    shaped = all(a.ndim == 1 and a.shape[0] == n for a in arrays) and all(a.shape == (n,) for a in given.values())
    if not shaped or not inputs_clean(*arrays[:3], **{key: given.get(key, ABSENT) for key in optional}):
        from cvgnav.ekf_inputs import check_optional_inputs  # imports this module

        inputs = kernel_inputs(*check_inputs(*arrays), **given)  # raise the error that names the row
        check_optional_inputs(inputs)
        return inputs
    fill = absent if absent is not None and absent.shape == (n,) else None

    def column(key: str) -> np.ndarray:
        if key in given:
            return given[key] * given[key] if key == "table_sigma" else given[key]
        return fill if fill is not None else np.full(n, np.nan)

    t, gyro, theta, table = arrays
    return KernelInputs(
        t=t,
        theta=theta,
        gyro=gyro,
        table=table,
        table_variance=column("table_sigma"),
        amplitude_effort=column("amplitude_effort"),
        quadrature_effort=column("quadrature_effort"),
        stationary=column("stationary"),
        temperature=column("temperature"),
    )
