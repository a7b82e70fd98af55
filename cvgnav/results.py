"""What every correction method returns: one interface, one summary schema.

The thesis batch fit (:mod:`cvgnav.thesis`), the physics least squares
(:mod:`cvgnav.lsq`), the whole-log filter and the streamed filter
(:mod:`cvgnav.ekf`, :mod:`cvgnav.stream`) all return an object that satisfies
:class:`CorrectionResult`, so the workflow, ``compare``, ``report`` and the
plots never ask which method made it.

Conventions
-----------
- Arrays are SI (s, rad); the frame and the summary speak the file units
  (DESIGN 5.1, 5.2).
- ``corrected_angle`` is the corrected indicated case angle, ``samples`` the
  number of log rows, ``reference_samples`` the rows with a table angle.
- theta_tau is measured from one of two origins, named by the summary key
  ``theta_tau_reference``: ``"pattern_angle_deg"`` (the logged pattern angle)
  or ``"first_sample"`` (the pattern angle at the first sample, when it was
  derived as -k alpha_g); :func:`theta_tau_reference` gives it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration

PATTERN_ANGLE_LOGGED = "pattern_angle_deg"
"""``theta_tau_reference`` when theta_tau is measured from the logged pattern angle."""
FIRST_SAMPLE = "first_sample"
"""``theta_tau_reference`` when theta_tau is relative to the pattern angle at the first sample."""

COMMON_SUMMARY_KEYS = (
    "method",
    "damping_mismatch_per_s",
    "damping_mismatch_sigma_per_s",
    "theta_tau_deg",
    "theta_tau_sigma_deg",
    "theta_tau_reference",
    "drift_deg_per_h",
    "drift_sigma_deg_per_h",
    "bryan_factor",
    "samples",
)
"""Keys every method's summary carries (DESIGN 5.2), None where a method has no estimate."""


def theta_tau_reference(has_pattern_angle: bool) -> str:
    """The one encoding of theta_tau's origin.

    Parameters
    ----------
    has_pattern_angle : bool
        Whether the log carries ``pattern_angle_deg``.

    Returns
    -------
    str
        :data:`PATTERN_ANGLE_LOGGED` or :data:`FIRST_SAMPLE`.
    """
    return PATTERN_ANGLE_LOGGED if has_pattern_angle else FIRST_SAMPLE


def finite_or_none(value: float | None) -> float | None:
    """A float for JSON, or None when the value is missing or not finite.

    Parameters
    ----------
    value : float or None
        Any scalar.

    Returns
    -------
    float or None
    """
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@runtime_checkable
class CorrectionResult(Protocol):
    """The interface of a correction method's result.

    Attributes
    ----------
    method : str
        ``"batch"``, ``"lsq"`` or ``"ekf"``.
    warnings : tuple of str
        Conditions the user should know about (one line each).
    """

    method: str
    warnings: tuple[str, ...]

    @property
    def time(self) -> np.ndarray:
        """Sample times, s, shape (n,)."""

    @property
    def corrected_angle(self) -> np.ndarray:
        """Corrected indicated case angle, rad, shape (n,)."""

    @property
    def corrected_angle_sigma(self) -> np.ndarray | None:
        """1σ of the corrected angle, rad, shape (n,); None for a method without one."""

    def to_frame(self) -> pd.DataFrame:
        """The output table: ``time_s``, ``corrected_angle_deg`` and the method's columns."""

    def summary(self) -> dict:
        """The flat summary, with every key of :data:`COMMON_SUMMARY_KEYS`."""

    def calibration(self, log) -> Calibration | None:
        """The calibration this result supports on ``log``, or None (the thesis method has none).

        Parameters
        ----------
        log : TurntableLog
            The log the result corrected (its provenance goes into the calibration).
        """


class SamplesOnDisk:
    """The per-sample members of a streamed result, whose rows went to a file (``out``), not to memory.

    A streamed correction implements :class:`CorrectionResult` with these:
    :attr:`time`, :attr:`corrected_angle`, :attr:`corrected_angle_sigma`
    and :meth:`to_frame` raise an :class:`~cvgnav.errors.InputError` that
    says where the table is. A subclass has an ``out`` attribute (Path or
    None) and may set :attr:`UNWRITTEN` (where the rows are when ``out`` is
    None) and :attr:`HINT` (what to do instead).
    """

    UNWRITTEN = "on disk"
    HINT = ""

    def _on_disk(self, what: str):
        from cvgnav.errors import InputError

        out = getattr(self, "out", None)
        where = f"in {out}" if out is not None else self.UNWRITTEN
        return InputError(f"a streamed correction keeps no samples in memory: its {what} is {where}{self.HINT}")

    @property
    def time(self) -> np.ndarray:
        """Not kept in memory: raises InputError (column ``time_s`` of ``out``)."""
        raise self._on_disk("time_s column")

    @property
    def corrected_angle(self) -> np.ndarray:
        """Not kept in memory: raises InputError (column ``corrected_angle_deg`` of ``out``)."""
        raise self._on_disk("corrected_angle_deg column")

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """Not kept in memory: raises InputError (column ``corrected_angle_sigma_deg`` of ``out``)."""
        raise self._on_disk("corrected_angle_sigma_deg column")

    def to_frame(self) -> pd.DataFrame:
        """Not kept in memory: raises InputError naming the file the table was written to."""
        raise self._on_disk("corrected table")
