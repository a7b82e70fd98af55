"""A filtered chunk's output columns, made and checked in one compiled pass (the stream's writer thread, issue 13).

:func:`output_columns` gives the columns of
:meth:`cvgnav.ekf.EkfCorrection.to_frame` as arrays, without the frame;
:func:`output_table` gives the lean ones as a pyarrow table, checked finite
(:func:`cvgnav.validate.finite_columns`) on the way. For the lean columns of
a model whose output is alpha_g - e (no scale-factor, no pickoff state), one
loop without the GIL (:func:`_lean`, block by block of rows, each column's
loop vectorised) makes every column and sees whether each is finite, so that neither the check nor pyarrow's wrapping
(:func:`cvgnav.tables.arrow_table`, a NaN scan per column) reads them again:
the same numbers (the same IEEE operations: a subtraction, divisions, square
roots; a division by a power of two as the multiplication by its reciprocal,
which rounds the same real number), the same table (its fields required: none can be missing), the same
error (on a value that is not finite, the check that names it runs).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from cvgnav import validate
from cvgnav.ekf_run import corrected_output
from cvgnav.tables import complete_table, lean_columns
from cvgnav.units import DEG

if TYPE_CHECKING:  # pragma: no cover
    import pyarrow as pa

    from cvgnav.ekf import EkfCorrection

__all__ = ["output_columns", "output_table"]


def output_columns(correction: EkfCorrection, *, states: bool = False) -> dict[str, np.ndarray]:
    """A filtered chunk's output columns as arrays: :meth:`cvgnav.ekf.EkfCorrection.to_frame` without the frame.

    Only the columns written are computed, the corrected angle once.

    Parameters
    ----------
    correction : EkfCorrection
        A chunk's filter pass (not smoothed).
    states : bool
        Every column of ``to_frame``, in its order; default the lean ones
        (:func:`cvgnav.tables.lean_columns`), in theirs.

    Returns
    -------
    dict of str to ndarray
        The same names, order and values as ``lean_columns(correction.to_frame(), states=states)``.
    """
    run = correction.run
    angle, sigma = corrected_output(run, correction.smoothed)
    data = {"time_s": run.time, "corrected_angle_deg": angle / DEG, "corrected_angle_sigma_deg": sigma / DEG}
    x = correction.states
    sd = np.sqrt(np.maximum(correction.state_variance, 0.0)) if states else None
    for j, spec in enumerate(correction.model.states):
        data[spec.column] = x[:, j] / spec.scale
        if states:
            data[spec.sigma_column] = sd[:, j] / spec.scale
    if states:
        data["normalized_innovation"] = run.normalized_innovation
    data["bias_rate_deg_s"] = run.bias_rate / DEG
    data["bias_rate_sigma_deg_s"] = np.sqrt(run.bias_rate_variance) / DEG
    data["lock_in"] = run.lock_in
    data["gated"] = run.gated
    return lean_columns(data, states=states)


BLOCK = 256
"""Rows :func:`_lean` makes at a time: each column's loop vectorised over them, the block's inputs in L1."""


@njit(cache=True, nogil=True, error_model="numpy")
def _lean(t, gyro, x, ia, scales, exact, variance, rate, rate_variance, deg, out):  # pragma: no cover (compiled)
    """out[0..2]: angle, sigma (deg); out[3..]: each state / its scale; then the bias rate and its sigma (deg/s).

    A scale with ``exact`` is a power of two given as its reciprocal: x * 2^-k is x / 2^k to the bit (both
    the rounding of one real number). Returns whether every value, and every time, is finite.
    """
    n, dim = x.shape
    finite = True
    column = np.empty(BLOCK)  # a state's values of the block, contiguous (x is row by row): vector divisions
    for b0 in range(0, n, BLOCK):
        m = min(n, b0 + BLOCK) - b0
        for i in range(m):
            column[i] = x[b0 + i, ia]
        o, g = out[0, b0 : b0 + m], gyro[b0 : b0 + m]
        for i in range(m):
            o[i] = (g[i] - column[i]) / deg
        o, v = out[1, b0 : b0 + m], variance[b0 : b0 + m]
        for i in range(m):
            o[i] = np.sqrt(v[i]) / deg
        for j in range(dim):
            for i in range(m):
                column[i] = x[b0 + i, j]
            o, s = out[2 + j, b0 : b0 + m], scales[j]
            if exact[j]:
                for i in range(m):
                    o[i] = column[i] * s
            else:
                for i in range(m):
                    o[i] = column[i] / s
        o, v = out[2 + dim, b0 : b0 + m], rate[b0 : b0 + m]
        for i in range(m):
            o[i] = v[i] / deg
        o, v = out[3 + dim, b0 : b0 + m], rate_variance[b0 : b0 + m]
        for i in range(m):
            o[i] = np.sqrt(v[i]) / deg
        for j in range(4 + dim):  # the block's values while in L1: inf * 0 and NaN * 0 are NaN
            o = out[j, b0 : b0 + m]
            for i in range(m):
                finite &= o[i] * 0.0 == 0.0
        o = t[b0 : b0 + m]
        for i in range(m):
            finite &= o[i] * 0.0 == 0.0
    return finite


def _divisors(scales: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The scales for :func:`_lean`: a power of two as its reciprocal (flagged exact), any other as it is."""
    exact = np.array([math.frexp(s)[0] == 0.5 and math.isfinite(1.0 / s) for s in scales], dtype=bool)
    values = np.array([1.0 / s if e else s for s, e in zip(scales, exact, strict=True)], dtype=float)
    return values, exact


def _plain(correction: EkfCorrection) -> bool:
    """Whether the chunk's output is alpha_g - e from its states as filtered (what :func:`_lean` computes)."""
    model, run = correction.model, correction.run
    contiguous = all(a is not None and a.flags.c_contiguous and a.dtype == np.float64 for a in
                     (run.time, run.gyro_angle, run.x, run.corrected_angle_variance, run.bias_rate,
                      run.bias_rate_variance))  # fmt: skip
    return (
        correction.smoothed is None
        and contiguous
        and model.index("scale_factor_error") < 0
        and model.index("pickoff_error_cos") < 0
        and model.index("angle_error") >= 0
    )


def output_table(correction: EkfCorrection, what: str, *, states: bool = False) -> pa.Table | dict[str, np.ndarray]:
    """The columns written for a filtered chunk, checked finite, as a pyarrow table.

    Parameters
    ----------
    correction : EkfCorrection
        A chunk's filter pass.
    what : str
        The output's name, for the error.
    states : bool
        Every column (:func:`output_columns`).

    Returns
    -------
    pyarrow.Table or dict of str to ndarray
        The lean columns as a table (the columns, types and values :func:`cvgnav.tables.arrow_table` makes of
        :func:`output_columns`, as required fields: :func:`cvgnav.tables.complete_table`); with ``states`` (or a
        model whose output is not alpha_g - e) those columns.

    Raises
    ------
    InputError
        A value that is not finite (:func:`cvgnav.validate.finite_columns`), nothing written.
    """
    if states or not _plain(correction):
        rows = output_columns(correction, states=states)
        validate.finite_columns(rows, what, absent=validate.ABSENT_COLUMNS)
        return rows
    run, specs = correction.run, correction.model.states
    n, dim = run.x.shape
    out = np.empty((4 + dim, n))
    scales, exact = _divisors([spec.scale for spec in specs])
    finite = _lean(run.time, run.gyro_angle, run.x, correction.model.index("angle_error"), scales, exact,
                   run.corrected_angle_variance, run.bias_rate, run.bias_rate_variance, DEG, out)  # fmt: skip
    names = ["corrected_angle_deg", "corrected_angle_sigma_deg", *(s.column for s in specs)]
    data = {"time_s": run.time} | dict(zip(names, out[: 2 + dim], strict=True))
    data |= {"bias_rate_deg_s": out[2 + dim], "bias_rate_sigma_deg_s": out[3 + dim]}
    data |= {"lock_in": run.lock_in, "gated": run.gated}
    rows = lean_columns(data)
    if not finite:
        validate.finite_columns(rows, what, absent=validate.ABSENT_COLUMNS)  # names the value
        return rows
    return complete_table(rows)  # finite: required fields (no definition levels to encode)
