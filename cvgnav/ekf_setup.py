"""The one assembly of a filter: readout noise, then model, then prior and initial state.

Every entry point (whole log, stream, calibration, online use, Monte Carlo)
builds its filter with :func:`assemble_filter`; re-exported by :mod:`cvgnav.ekf`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cvgnav import model_selection
from cvgnav.ekf_inputs import effort_noise as estimate_effort_noise
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_run import FilterState, initial_state
from cvgnav.errors import InputError
from cvgnav.noise import estimate_readout_noise
from cvgnav.units import DEG

__all__ = ["FilterSetup", "assemble_filter"]


# --- assembling a filter ---------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FilterSetup:
    """A filter ready to run: what :func:`assemble_filter` returns.

    Attributes
    ----------
    settings : EkfSettings
        The knobs, with the readout noise filled in (deg).
    model : EkfModel
        The model.
    state : FilterState
        The prior: the start of the first sample.
    readout_noise_estimated : bool
        Whether the readout noise was estimated from the gyro angle.
    """

    settings: EkfSettings
    model: EkfModel
    state: FilterState
    readout_noise_estimated: bool

    def with_settings(self, settings: EkfSettings) -> FilterSetup:
        """The same filter (k, theta origin, readout noise) with other knobs and their default prior.

        Parameters
        ----------
        settings : EkfSettings
            The knobs (a candidate model of :func:`cvgnav.model_selection.select_model`).

        Returns
        -------
        FilterSetup
        """
        model = self.model
        other = assemble_filter(
            bryan_factor=model.bryan_factor,
            theta_origin=model.theta_origin,
            settings=settings,
            readout_noise=model.readout_noise,
            effort_noise=model.white_effort_noise,
        )
        return replace(other, readout_noise_estimated=self.readout_noise_estimated)


def assemble_filter(
    *,
    bryan_factor: float,
    theta_origin: float,
    settings: EkfSettings | None = None,
    gyro_angle: np.ndarray | None = None,
    readout_noise: float | None = None,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    time: np.ndarray | None = None,
    efforts: tuple[np.ndarray | None, np.ndarray | None] | None = None,
    effort_noise: tuple[float, float] | None = None,
) -> FilterSetup:
    """The one assembly of a filter: readout noise, then model, then prior and initial state.

    Every entry point (whole log, stream, calibration, online use, Monte
    Carlo) builds its filter here.

    Parameters
    ----------
    bryan_factor : float
        k, dimensionless.
    theta_origin : float
        Pattern angle of the first sample, rad (the Bryan-factor-error state's origin).
    settings : EkfSettings, optional
        Knobs; default :class:`EkfSettings`. An explicit ``model`` switches
        its option knobs (:func:`cvgnav.model_selection.resolve_settings`);
        ``"auto"`` leaves them as they are (the choice from data is
        :func:`correct`'s).
    gyro_angle : ndarray, shape (N,), optional
        Indicated angle (rad) to estimate the readout noise from
        (:func:`estimate_readout_noise`) when neither ``readout_noise`` nor
        ``settings.readout_noise_deg`` gives it.
    readout_noise : float, optional
        sigma_r, rad; takes precedence over ``settings.readout_noise_deg``.
    prior : (x0, P0), optional
        Prior state (n,) and full covariance (n, n), SI, e.g. a calibration's
        (:func:`cvgnav.calibration.filter_prior`); default the settings' diffuse prior.
    time : ndarray, shape (N,), optional
        The sample times of ``gyro_angle``, s: the readout-noise estimate then
        uses the actual spacing (jitter, gaps); without them it assumes uniform sampling.
    efforts : (ndarray or None, ndarray or None), optional
        The logged amplitude (1/s) and quadrature (rad/s) efforts, shape (N,):
        their white noise is estimated from them (:func:`effort_noise`) unless
        ``settings.effort_noise_per_s`` gives it.
    effort_noise : (float, float), optional
        Their 1 sigma noise (1/s, rad/s; NaN: unknown), instead of ``efforts``.

    Returns
    -------
    FilterSetup
    """
    settings = model_selection.resolve_settings(settings or EkfSettings())
    estimated = readout_noise is None and settings.readout_noise_deg is None
    if readout_noise is not None:
        sigma = float(readout_noise)
    elif settings.readout_noise_deg is not None:
        sigma = settings.readout_noise_deg * DEG
    elif gyro_angle is not None:
        sigma = estimate_readout_noise(gyro_angle, time)
    else:
        raise InputError(
            "the readout noise is unknown: give EkfSettings.readout_noise_deg or a gyro angle to estimate it"
        )
    settings = settings.replace(readout_noise_deg=sigma / DEG)
    noise = effort_noise or tuple(estimate_effort_noise(e, time) for e in (efforts or (None, None)))

    model = EkfModel.from_settings(
        settings, bryan_factor=bryan_factor, readout_noise=sigma, theta_origin=theta_origin, effort_noise=noise
    )
    state = initial_state(model, *(prior if prior is not None else (None, None)))
    return FilterSetup(settings=settings, model=model, state=state, readout_noise_estimated=estimated)
