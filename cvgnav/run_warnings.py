"""What a user must be told after any filter pass: lock-in samples, an undetermined theta_tau.

Re-exported by :mod:`cvgnav.model_selection` (and :mod:`cvgnav.ekf`), whose
:func:`~cvgnav.model_selection.review_run` adds the consistency test's warnings.
"""

from __future__ import annotations

from cvgnav.ekf_model import damping_mismatch_estimate
from cvgnav.ekf_run import FilterState

__all__ = ["filter_warnings"]


def filter_warnings(lock_in_samples: int, samples: int, final_state: FilterState) -> list[str]:
    """What a user must be told after a filter pass: lock-in samples, an undetermined theta_tau.

    Parameters
    ----------
    lock_in_samples : int
        Samples flagged inside the lock-in zone.
    samples : int
        All samples.
    final_state : FilterState
        The state after the last sample.

    Returns
    -------
    list of str
        One line each.
    """
    warnings = []
    if lock_in_samples:
        warnings.append(
            f"{lock_in_samples} of {samples} samples ({100 * lock_in_samples / samples:.2g} %) are inside the "
            "lock-in zone (flagged "
            "in column lock_in); the correction there is not reliable"
        )
    if not damping_mismatch_estimate(final_state.x, final_state.P)["theta_tau_determined"]:
        warnings.append("the damping mismatch is not distinguishable from zero: theta_tau is undetermined")
    return warnings
