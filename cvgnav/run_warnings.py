"""What a user must be told after any filter pass: lock-in samples, an undetermined theta_tau, an angle sigma grown.

Re-exported by :mod:`cvgnav.model_selection` (and :mod:`cvgnav.ekf`), whose
:func:`~cvgnav.model_selection.review_run` adds the consistency test's warnings.

An angle sigma grown beyond the readout noise is told because nothing else
in the summary says it: the consistency test (:mod:`cvgnav.innovations`)
passes, rightly, on a filter whose sigma is honest but large. The loops'
efforts see the damping and frequency phasors but not the drift D, so after
a short reference D is known only as well as that reference gives it, and
the corrected angle walks off by D's error times the time since (a 0-3 s
reference at 200 Hz on the seed gyro: D to +-14.6 deg/h, the angle's 1 sigma
0.25 deg, 2.9 times the readout noise, 57 s later; over 40 seeds the errors
are as large as that sigma says: their final z has standard deviation 0.99).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from cvgnav.ekf_model import damping_mismatch_estimate
from cvgnav.ekf_run import FilterState
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.ekf_model import EkfModel

__all__ = ["ANGLE_SIGMA_GROWTH", "filter_warnings", "angle_sigma_warning"]

ANGLE_SIGMA_GROWTH = 1.0
"""The angle state's final 1 sigma, in readout-noise units, beyond which :func:`angle_sigma_warning` speaks."""


def angle_sigma_warning(model: EkfModel, final_state: FilterState) -> str | None:
    """A line when the angle error's 1 sigma at the last sample exceeds the readout noise (module notes).

    Parameters
    ----------
    model : EkfModel
        The filter's model (its readout noise sigma_r and state names).
    final_state : FilterState
        The state after the last sample.

    Returns
    -------
    str or None
        The line, naming the angle's sigma and the drift's; None when
        sqrt(P_ee) <= :data:`ANGLE_SIGMA_GROWTH` sigma_r or the model has no angle error state.

    Notes
    -----
    The corrected angle's sigma is sqrt(P_ee + sigma_r^2) off the reference
    (:func:`cvgnav.ekf_run.corrected_angle_sigma`), so the threshold is where
    the filter's own knowledge of the angle has become worse than one sample's
    readout: the correction then no longer reaches the readout floor.
    """
    e, d = model.index("angle_error"), model.index("drift")
    if e < 0:
        return None
    sigma_e, sigma_r = math.sqrt(max(float(final_state.P[e, e]), 0.0)), float(model.readout_noise)
    if not sigma_e > ANGLE_SIGMA_GROWTH * sigma_r:
        return None
    total = math.hypot(sigma_e, sigma_r)
    line = (
        f"the corrected angle's 1 sigma has grown to {total / DEG:.3g} deg ({total / sigma_r:.2g} times the "
        f"readout noise) by the end of the log (column corrected_angle_sigma_deg)"
    )
    if d >= 0:
        sigma_d = math.sqrt(max(float(final_state.P[d, d]), 0.0))
        line += (
            f": the drift is known to +-{sigma_d / DEG_PER_H:.3g} deg/h only (the loops' efforts do not see it, "
            "only reference or stationary rows do: a longer reference or stationary rows would pin it)"
        )
    return line


def filter_warnings(
    lock_in_samples: int, samples: int, final_state: FilterState, *, model: EkfModel | None = None
) -> list[str]:
    """What a user must be told after a filter pass: lock-in samples, an undetermined theta_tau, a grown angle sigma.

    Parameters
    ----------
    lock_in_samples : int
        Samples flagged inside the lock-in zone.
    samples : int
        All samples.
    final_state : FilterState
        The state after the last sample.
    model : EkfModel, optional
        The filter's model: with it, :func:`angle_sigma_warning` too.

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
    grown = None if model is None else angle_sigma_warning(model, final_state)
    if grown is not None:
        warnings.append(grown)
    return warnings
