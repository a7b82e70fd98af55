"""Deprecated: the two batch methods now live in :mod:`cvgnav.thesis` and :mod:`cvgnav.lsq`.

This module re-exports them so that ``from cvgnav.batch import ...`` keeps
working while callers migrate; it will be removed. The two log-level entry
points keep their former optional Bryan factor here (resolved as
:meth:`cvgnav.logio.TurntableLog.bryan_factor` does); the new ones take k
already resolved.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

from cvgnav import lsq, thesis
from cvgnav.lsq import COEFFICIENT_NAMES, PARAMETER_NAMES, LsqResult, drift_integrals, lsq_fit
from cvgnav.thesis import (
    CONSTANT_RATE_TOLERANCE,
    CONSTANT_RATE_TOLERANCE_GYRO,
    LineFit,
    SinusoidFit,
    ThesisResult,
    fit_line,
    fit_sinusoid,
    noise_for_figure_of_merit,
    rate_variation,
    sinusoid,
    spectral_estimate,
    thesis_fit,
    thesis_physical_parameters,
)

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.logio import TurntableLog

__all__ = [
    "COEFFICIENT_NAMES",
    "CONSTANT_RATE_TOLERANCE",
    "CONSTANT_RATE_TOLERANCE_GYRO",
    "PARAMETER_NAMES",
    "LineFit",
    "LsqResult",
    "SinusoidFit",
    "ThesisResult",
    "correct_lsq",
    "correct_thesis",
    "drift_integrals",
    "fit_line",
    "fit_sinusoid",
    "lsq_fit",
    "noise_for_figure_of_merit",
    "rate_variation",
    "sinusoid",
    "spectral_estimate",
    "thesis_fit",
    "thesis_physical_parameters",
]

warnings.warn("cvgnav.batch is deprecated: import from cvgnav.thesis and cvgnav.lsq", DeprecationWarning, stacklevel=2)


def correct_thesis(log: TurntableLog, *, bryan_factor: float | None = None) -> ThesisResult:
    """Deprecated: :func:`cvgnav.thesis.correct_thesis`, with k resolved from the log when not given.

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log.
    bryan_factor : float, optional
        k; default the log's (its simulator's, else the seed gyro's).

    Returns
    -------
    ThesisResult
    """
    return thesis.correct_thesis(log, bryan_factor=log.bryan_factor(bryan_factor))


def correct_lsq(log: TurntableLog, *, bryan_factor: float | None = None, fit_scale: bool | None = None) -> LsqResult:
    """Deprecated: :func:`cvgnav.lsq.correct_lsq`, with k resolved from the log when not given.

    Parameters
    ----------
    log : cvgnav.logio.TurntableLog
        The log.
    bryan_factor : float, optional
        k; default the log's (its simulator's, else the seed gyro's).
    fit_scale : bool, optional
        See :func:`cvgnav.lsq.lsq_fit`.

    Returns
    -------
    LsqResult
    """
    return lsq.correct_lsq(log, bryan_factor=log.bryan_factor(bryan_factor), fit_scale=fit_scale)
