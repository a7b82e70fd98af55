"""Checks shared by every entry point: each written once, each one clear line.

A value a user gives (a Bryan factor, a setting, a parameter) is checked where
it enters, against the range the model and the memory can take, and refused
with an :class:`~cvgnav.errors.InputError` that names it; the command line
turns that into one line and exit status 2.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

import numpy as np

from cvgnav.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from cvgnav.innovations import ConsistencyTest

BRYAN_FACTOR_RANGE = (1e-3, 1.0)
"""Accepted Bryan factors: real resonators have 0.2-0.5 (ring, hemisphere,
cylinder); below 1e-3 the indicated angle -theta/k overflows any log."""


def finite(name: str, value: float, *, low: float | None = None, high: float | None = None) -> float:
    """Check that ``value`` is a finite number inside [low, high].

    Parameters
    ----------
    name : str
        How the user knows the value (an option or key name), for the message.
    value : float
        The value.
    low, high : float, optional
        Inclusive bounds.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    InputError
        When ``value`` is not a number, not finite or out of range.
    """
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise InputError(f"{name} must be finite, got {value!r}")
    if low is not None and number < low:
        raise InputError(f"{name} must be at least {low:g}, got {number:g}")
    if high is not None and number > high:
        raise InputError(f"{name} must be at most {high:g}, got {number:g}")
    return number


def bryan_factor(value: float, *, source: str = "--bryan-factor") -> float:
    """Check a Bryan factor k (DESIGN 2.1): finite and within :data:`BRYAN_FACTOR_RANGE`.

    Parameters
    ----------
    value : float
        k, dimensionless.
    source : str
        Where it came from (an option, a file), for the message.

    Returns
    -------
    float
        k.
    """
    low, high = BRYAN_FACTOR_RANGE
    try:
        k = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{source}: the Bryan factor must be a number, got {value!r}") from None
    if not (math.isfinite(k) and low <= k <= high):
        raise InputError(f"{source}: the Bryan factor must lie in [{low:g}, {high:g}], got {value!r}")
    return k


def no_reference(name: str, method: str) -> InputError:
    """The one message for a method that needs reference samples and got none.

    Parameters
    ----------
    name : str
        The log's name.
    method : str
        The method or command that needs them.

    Returns
    -------
    InputError
        To be raised by the caller.
    """
    return InputError(
        f"{name}: no reference samples (table_angle_deg is empty or absent): {method} "
        "needs turntable reference segments to estimate the bias, or --calibration CAL.json to apply a saved one"
    )


def live_gyro(name: str, gyro_deg: np.ndarray, table_deg: np.ndarray, *, constant: bool = True) -> None:
    """Refuse a gyro angle that does not follow a turning table: a dead or disconnected sensor.

    The indicated angle tracks the case angle to within its errors (scale
    errors are parts per thousand at worst), so a gyro column that moves less
    than 1e-3 of what the table turns is not a gyro reading (a sensor logging
    zeros, a stuck value, a unit error of many orders): there is nothing to
    correct, and a fit would put the whole table motion into its drift.

    Parameters
    ----------
    name : str
        The log's name, for the message.
    gyro_deg, table_deg : ndarray, shape (N,)
        Indicated and table angles, deg (the table NaN without reference).
    constant : bool
        Also refuse a gyro angle that is the same on every row (a whole log;
        not a short stretch of one, where a quantised still gyro may be constant).

    Raises
    ------
    InputError
        When the gyro angle is the same on every row (to 1e-12), or the table
        turns by more than 1 deg and the gyro by less than 1e-3 of that.
    """
    gyro = np.asarray(gyro_deg, dtype=float)
    gyro = gyro[np.isfinite(gyro)]
    if gyro.size < 2:
        return
    moved = float(np.ptp(gyro))
    if constant and moved <= 1e-12 * max(1.0, float(np.max(np.abs(gyro)))):
        # a live readout is never exactly constant: its noise alone moves it
        raise InputError(
            f"{name}: gyro_angle_deg holds {gyro[0]:.9g} deg on every one of its {gyro.size} rows: "
            "a dead or disconnected sensor; nothing to correct"
        )
    table = np.asarray(table_deg, dtype=float)
    table = table[np.isfinite(table)]
    if table.size < 2:
        return
    turned = float(np.ptp(table))
    if turned > 1.0 and moved < 1e-3 * turned:
        raise InputError(
            f"{name}: gyro_angle_deg moves {moved:.3g} deg while table_angle_deg turns {turned:.6g} deg: "
            "a dead or disconnected sensor (or a unit error); nothing to correct"
        )


ABSENT_COLUMNS = ("normalized_innovation", "residual_deg")
"""Output columns empty (NaN) by design where there was no reference; every other value written is finite."""
GATED_LISTED = 10
"""How many reference samples kept out by the innovation gate a warning names (the rest are counted)."""


def gate_chance(test: ConsistencyTest | None, gate_probability: float) -> dict:
    """The ``expected`` and ``allowed`` keywords of :func:`gated_warning` from a run's consistency test.

    Parameters
    ----------
    test : ConsistencyTest or None
        The run's test (:class:`cvgnav.innovations.ConsistencyTest`: its updates, gated count and allowance).
    gate_probability : float
        The gate's probability (``EkfSettings.gate_probability``).

    Returns
    -------
    dict
        Empty without a test.
    """
    if test is None:
        return {}
    reference = test.updates + test.gated
    return {"expected": reference * (1.0 - gate_probability), "allowed": test.gated_allowed}


def gated_warning(
    name: str,
    times: np.ndarray,
    tables_deg: np.ndarray,
    count: int,
    *,
    expected: float | None = None,
    allowed: int | None = None,
) -> str | None:
    """The warning that names the reference samples the innovation gate kept out, or None.

    Parameters
    ----------
    name : str
        The log's name.
    times, tables_deg : ndarray, shape (M,)
        Time (s) and table angle (deg) of the first gated samples, at most
        :data:`GATED_LISTED` of them.
    count : int
        How many were gated in all.
    expected, allowed : float and int, optional
        How many the gate's false alarms give on the log's reference samples,
        on average and at most by chance (the consistency test's
        ``gated_samples_allowed``). Where chance gives one or more and ``count``
        is within it, the warning says so rather than that a glitch was found:
        a clean day at 500 Hz gates about 43 samples at the default gate probability.

    Returns
    -------
    str or None
    """
    if count == 0:
        return None
    named = ", ".join(f"time_s {t:.6g} (table {a:.6g} deg)" for t, a in zip(times, tables_deg, strict=True))
    more = f" and {count - len(times)} more" if count > len(times) else ""
    chance = f"chance gives {expected:.3g} on average, up to {allowed}" if None not in (expected, allowed) else ""
    if chance and expected >= 1.0 and count <= allowed:
        why = f"as many as the gate's false alarms: {chance}"
    else:
        why = "a table glitch or a wild gyro sample" + (f"; {chance}" if chance else "")
    return f"{name}: {count} reference sample(s) failed the innovation gate and were not used ({why}): {named}{more}"


def finite_columns(frame: pd.DataFrame | Mapping[str, np.ndarray], what: str, *, absent: Iterable[str] = ()) -> None:
    """Refuse a result table that holds NaN or inf, before it is written (issue 10: nothing non-finite is written).

    Parameters
    ----------
    frame : pandas.DataFrame or mapping of str to ndarray
        The table (or its columns as arrays); float columns are checked, others (booleans, text) are not.
    what : str
        What the table is (an output path), for the message.
    absent : iterable of str
        Columns that are empty (NaN) by design on some rows, such as a filter's
        normalised innovation where there was no reference: NaN allowed, inf not.

    Raises
    ------
    InputError
        Naming the first column, row and value that is not finite.
    """
    absent = set(absent)
    for name in list(frame.keys()):
        x = np.asarray(frame[name])
        if x.dtype.kind not in "fc" or x.size == 0:
            continue
        if name not in absent and x.dtype.kind == "f" and np.isfinite(x.min()) and np.isfinite(x.max()):
            continue  # two reductions: a NaN or an inf would be an extreme
        bad = np.isinf(x) if name in absent else ~np.isfinite(x)
        if bad.any():
            row = int(np.argmax(bad))
            at = f" at time_s = {np.asarray(frame['time_s'])[row]:.9g}" if "time_s" in frame else ""
            raise InputError(
                f"{what}: the result would hold {x[row]} in column {name} (row {row + 1}{at}; {int(bad.sum())} "
                "such rows); nothing was written: check the inputs' ranges (calibration, settings, parameters)"
            )


def one_dimensional(name: str, values: object, size: int | None = None) -> np.ndarray:
    """``values`` as a 1-D float array of ``size`` samples, or an InputError naming it.

    Parameters
    ----------
    name : str
        The array's name, for the message.
    values : array_like
        The samples.
    size : int, optional
        The number of samples required.

    Returns
    -------
    ndarray, shape (size,)
    """
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {array.shape}")
    if size is not None and array.size != size:
        raise InputError(f"{name} has {array.size} samples, expected {size}")
    return array
