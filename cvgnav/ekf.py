"""Augmented-state extended Kalman filter: continuous periodic-bias correction.

The filter corrects the gyro-indicated case angle of a whole-angle gyro from
turntable reference segments, for any rate profile, because its bias model
lives in the pattern angle theta (DESIGN 2.4, 4), not in time. This module is
its front: the filter is spread over modules in dependency order,

- :mod:`cvgnav.ekf_model`: the knobs (:class:`EkfSettings`), the one table of
  states (:data:`~cvgnav.ekf_model.STATES`) and the model built from them
  (:class:`EkfModel`);
- :mod:`cvgnav.ekf_kernel`: process, noise and measurement, the pure numpy
  :func:`predict` / :func:`update` and the compiled whole-log kernel
  (:mod:`cvgnav.ekf_efforts`: the loops' efforts and stationary rows);
- :mod:`cvgnav.smoother`: the RTS smoother (:func:`rts_smooth`);
- :mod:`cvgnav.filterpy_ekf`: the model as a filterpy ``ExtendedKalmanFilter``
  (:class:`~cvgnav.filterpy_ekf.GyroErrorEkf`), the reference implementation;
- :mod:`cvgnav.ekf_run`: the carried state (:class:`FilterState`), a pass
  over samples (:func:`run_filter`, three implementations that agree to
  1e-12) and the online :func:`step`;
- this module: the one assembly of a filter (:func:`assemble_filter`:
  readout noise, model, prior, initial state) that every entry point uses,
  and the log-level correction (:func:`correct_log`, :class:`EkfCorrection`,
  a :class:`cvgnav.results.CorrectionResult`).

The names of the single-module filter (``EkfSettings``, ``run_filter`` ...)
stay importable from here (:data:`__all__`); the inputs from a log are
:mod:`cvgnav.ekf_inputs`'s.

References: DESIGN.md 2.4 and 4; Lynch, IEEE Std 1431 Annex B; Bar-Shalom,
Li and Kirubarajan, *Estimation with Applications to Tracking and
Navigation* (2001), sec. 5.4 (NEES/NIS) and 8.6 (RTS smoother).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from cvgnav import model_selection, results, validate
from cvgnav.adaptive import WalkAdaptation, adapt_without_reference
from cvgnav.ekf_inputs import (
    NO_REFERENCE_ANGLE_SIGMA,
    filter_inputs,
    glitch_warnings,
    has_measurements,
    monitored_run,
    resolve_measurements,
    screen_efforts,
    walks_from_efforts,
)
from cvgnav.ekf_inputs import effort_noise as estimate_effort_noise
from cvgnav.ekf_kernel import (
    measurement_function,
    measurement_jacobian,
    predict,
    process,
    process_jacobian,
    process_noise,
    update,
)
from cvgnav.ekf_model import (
    STATES,
    EkfModel,
    EkfSettings,
    StateSpec,
    active_states,
    damping_mismatch_estimate,
    optional_state_summary,
    wrap_phasor,
)
from cvgnav.ekf_run import (
    FilterRun,
    FilterState,
    LockInMonitor,
    StepOutput,
    check_inputs,
    corrected_angle_sigma,
    corrected_output,
    initial_state,
    run_filter,
    step,
)
from cvgnav.ekf_setup import FilterSetup, assemble_filter
from cvgnav.innovations import ConsistencyTest, InnovationMonitor
from cvgnav.model_selection import ModelSelection, error_model_evidence, filter_warnings, review_run
from cvgnav.noise import estimate_readout_noise
from cvgnav.smoother import SmoothedRun, rts_smooth
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H, PER_S_PER_RT_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.calibration import Calibration
    from cvgnav.logio import TurntableLog

__all__ = [
    "FilterSetup",
    "EkfCorrection",
    "NO_REFERENCE_ANGLE_SIGMA",
    "estimate_readout_noise",
    "assemble_filter",
    "filter_inputs",
    "estimate_effort_noise",
    "resolve_measurements",
    "has_measurements",
    "filter_warnings",
    "correct",
    "correct_log",
    "no_reference_setup",
    # re-exported for the callers of the single-module filter
    "FilterState",
    "FilterRun",
    "StepOutput",
    "LockInMonitor",
    "initial_state",
    "run_filter",
    "step",
    "corrected_angle_sigma",
    "EkfSettings",
    "EkfModel",
    "StateSpec",
    "STATES",
    "active_states",
    "damping_mismatch_estimate",
    "wrap_phasor",
    "process",
    "process_jacobian",
    "process_noise",
    "measurement_function",
    "measurement_jacobian",
    "predict",
    "update",
    "SmoothedRun",
    "rts_smooth",
    "true_states",  # noqa: F822 - deferred, see __getattr__
    "ReferenceEkf",  # noqa: F822 - deferred, see __getattr__
    "GyroErrorEkf",  # noqa: F822 - deferred, see __getattr__
    "DEG",
    "DEG_PER_H",
    "DEG_PER_RT_H",
    "DEG_PER_H_PER_RT_H",
    "PER_S_PER_RT_H",
]

# imported on first use: the truth mapping builds on this module; filterpy is slow to import
_DEFERRED = {
    "true_states": ("cvgnav.consistency", "true_states"),
    "ReferenceEkf": ("cvgnav.filterpy_ekf", "GyroErrorEkf"),
    "GyroErrorEkf": ("cvgnav.filterpy_ekf", "GyroErrorEkf"),
}


def __getattr__(name: str):
    """Import the deferred names (``true_states``, ``ReferenceEkf``, ``GyroErrorEkf``) on first use."""
    if name in _DEFERRED:
        module, attribute = _DEFERRED[name]
        return getattr(importlib.import_module(module), attribute)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --- the log-level API -------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class EkfCorrection:
    """The EKF correction of a turntable log (what ``cvgnav correct --method ekf`` writes).

    Implements :class:`cvgnav.results.CorrectionResult`.

    Attributes
    ----------
    run : FilterRun
        The filter pass.
    smoothed : SmoothedRun or None
        The RTS pass, when asked for; the outputs then use it.
    settings : EkfSettings
        The knobs used (readout noise filled in when estimated).
    readout_noise_estimated : bool
        Whether the readout noise came from the log.
    pattern_angle_logged : bool
        theta from ``pattern_angle_deg`` (else -k alpha_g, theta_0 = 0).
    warnings : tuple of str
        Conditions the user should know about.
    consistency : ConsistencyTest or None
        The run's consistency test (:mod:`cvgnav.innovations`).
    selection : ModelSelection or None
        The model selection run on the log: the one that chose the model
        (``model_selected``), or the check of an explicit model that failed its test.
    model_selected : bool
        Whether the model was chosen from the data (``model=auto``).
    walk_adaptation : WalkAdaptation or None
        The walks estimated on a log without reference (the efforts'
        innovations, :func:`cvgnav.adaptive.adapt_without_reference`); with a
        reference they are the selection's.
    """

    run: FilterRun
    smoothed: SmoothedRun | None
    settings: EkfSettings
    readout_noise_estimated: bool
    pattern_angle_logged: bool
    warnings: tuple = field(default_factory=tuple)
    consistency: ConsistencyTest | None = None
    selection: ModelSelection | None = None
    model_selected: bool = False
    walk_adaptation: WalkAdaptation | None = None
    method = "ekf"

    @property
    def model(self) -> EkfModel:
        """The filter's model."""
        return self.run.model

    @property
    def time(self) -> np.ndarray:
        """Sample times, s, shape (N,)."""
        return self.run.time

    @property
    def states(self) -> np.ndarray:
        """State estimates used for the output, shape (N, n)."""
        return self.smoothed.x if self.smoothed is not None else self.run.x

    @property
    def state_variance(self) -> np.ndarray:
        """Diagonal of their covariance, shape (N, n)."""
        return self.smoothed.variance if self.smoothed is not None else self.run.variance

    @property
    def final_covariance(self) -> np.ndarray:
        """Full covariance at the last sample (smoothed or filtered: the same there), shape (n, n)."""
        if self.smoothed is not None:
            return self.smoothed.P[-1]
        return self.run.final_state.P

    @property
    def corrected_angle(self) -> np.ndarray:
        """The corrected output, rad, shape (N,): alpha_g - e_hat for the four states (:func:`corrected_output`)."""
        return corrected_output(self.run, self.smoothed)[0]

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """1 sigma of corrected minus true angle, rad, shape (N,) (:func:`corrected_output`)."""
        return corrected_output(self.run, self.smoothed)[1]

    def to_frame(self) -> pd.DataFrame:
        """Output table: time_s, corrected angle and sigma (deg), states and 1 sigma, innovations, bias rate, lock-in.

        Returns
        -------
        pandas.DataFrame
            One row per sample; a state's columns are named and scaled by its
            row of :data:`cvgnav.ekf_model.STATES`.
        """
        data = {
            "time_s": self.run.time,
            "corrected_angle_deg": self.corrected_angle / DEG,
            "corrected_angle_sigma_deg": self.corrected_angle_sigma / DEG,
        }
        x = self.states
        sd = np.sqrt(np.maximum(self.state_variance, 0.0))
        for j, spec in enumerate(self.model.states):
            data[spec.column] = x[:, j] / spec.scale
            data[spec.sigma_column] = sd[:, j] / spec.scale
        data["normalized_innovation"] = self.run.normalized_innovation
        # DESIGN 5.2: the filter pass's bias rate (causal, also with the smoother; cvgnav.navigation for more)
        data["bias_rate_deg_s"] = self.run.bias_rate / DEG
        data["bias_rate_sigma_deg_s"] = np.sqrt(self.run.bias_rate_variance) / DEG
        data["lock_in"] = self.run.lock_in
        data["gated"] = self.run.gated
        return pd.DataFrame(data)

    def parameter_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) at the end of the filter pass: the calibration.

        For the filter this is the last posterior, which uses the whole log;
        for the smoother the last sample's smoothed estimate equals it.

        Returns
        -------
        x : ndarray, shape (n,)
        P : ndarray, shape (n, n)
        """
        return self.run.final_state.x.copy(), self.run.final_state.P.copy()

    def calibration(self, log: TurntableLog) -> Calibration:
        """The calibration this run supports: :meth:`cvgnav.calibration.Calibration.from_ekf`.

        Parameters
        ----------
        log : TurntableLog
            The log this run corrected (its provenance goes into the calibration).

        Returns
        -------
        Calibration
        """
        # deferred: the calibration module builds on this one
        from cvgnav.calibration import Calibration

        return Calibration.from_ekf(self, log)

    def summary(self) -> dict:
        """Flat summary, DESIGN 5.2 keys and units, plus the settings used.

        Returns
        -------
        dict
            Every key of :data:`cvgnav.results.COMMON_SUMMARY_KEYS`, the
            filter's own (``lock_in_rate_deg_s``, counts, the optional
            states), ``error_model`` (the state names) and
            ``error_model_evidence`` (:func:`cvgnav.model_selection.error_model_evidence`), the
            consistency test's (``consistent``, ``mean_nis`` ...,
            :meth:`cvgnav.innovations.ConsistencyTest.summary`) and
            ``setting_*`` for each knob.
        """
        x, P = self.parameter_estimate()
        model = self.model
        est = damping_mismatch_estimate(x, P, model.state_names)
        k = model.bryan_factor
        i_drift = model.index("drift")
        out = {
            "method": self.method,
            "damping_mismatch_per_s": est["damping_mismatch"],
            "damping_mismatch_sigma_per_s": est["damping_mismatch_sigma"],
            "theta_tau_deg": est["theta_tau"] / DEG,
            "theta_tau_sigma_deg": est["theta_tau_sigma"] / DEG,
            "theta_tau_reference": results.theta_tau_reference(self.pattern_angle_logged),
            "drift_deg_per_h": float(x[i_drift]) / DEG_PER_H,
            "drift_sigma_deg_per_h": math.sqrt(P[i_drift, i_drift]) / DEG_PER_H,
            "lock_in_rate_deg_s": est["damping_mismatch"] / (2 * k) / DEG,
            "bryan_factor": k,
            "smoothed": self.smoothed is not None,
            "samples": int(self.run.time.size),
            "reference_samples": int(np.count_nonzero(self.run.updated)),
            "gated_samples": int(np.count_nonzero(self.run.gated)),
            "lock_in_samples": int(np.count_nonzero(self.run.lock_in)),
            "readout_noise_deg": model.readout_noise / DEG,
            "readout_noise_estimated": self.readout_noise_estimated,
        }
        out.update(optional_state_summary(model, x, P))
        out["error_model"] = list(model.state_names)
        out["error_model_evidence"] = error_model_evidence(
            model, self.selection, self.model_selected, walks=self.walk_adaptation
        )
        if self.consistency is not None:
            out.update(self.consistency.summary())
        for key, value in asdict(self.settings).items():
            if value is not None:  # an estimated effort noise is in the keys above
                out[f"setting_{key}"] = value
        return out


def no_reference_setup(setup: FilterSetup, inputs: dict[str, np.ndarray]) -> tuple[FilterSetup, WalkAdaptation | None]:
    """The filter of a log without any reference: walks adapted to its efforts, the angle known at the first sample.

    Parameters
    ----------
    setup : FilterSetup
        The assembled filter (no prior).
    inputs : dict of ndarray, shape (N,)
        The filter's inputs, or a stream's buffered prefix of them
        (:func:`cvgnav.adaptive.adapt_without_reference` uses the first 10^6 rows).

    Returns
    -------
    setup : FilterSetup
        With the adapted walks, and its prior's angle sigma :data:`NO_REFERENCE_ANGLE_SIGMA`
        (the angle is relative to the first sample).
    walks : WalkAdaptation or None
        The adaptation (None with ``adaptive_walks`` off).
    """
    walks = adapt_without_reference(inputs, setup)  # what the efforts see (cvgnav.adaptive)
    if walks is not None and walks.raised:
        setup = setup.with_settings(walks.settings)
    x0, P0 = setup.model.prior()
    ia = setup.model.index("angle_error")
    P0[ia, ia] = NO_REFERENCE_ANGLE_SIGMA**2
    return replace(setup, state=initial_state(setup.model, x0, P0)), walks


def correct(
    *,
    time: np.ndarray,
    gyro_angle: np.ndarray,
    pattern_angle: np.ndarray,
    table_angle: np.ndarray,
    bryan_factor: float,
    settings: EkfSettings | None = None,
    smooth: bool = False,
    pattern_angle_logged: bool = True,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    name: str = "<memory>",
    table_sigma: np.ndarray | None = None,
    amplitude_effort: np.ndarray | None = None,
    quadrature_effort: np.ndarray | None = None,
    stationary: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
) -> EkfCorrection:
    """Correct arrays (SI) with the EKF; :func:`correct_log` for a :class:`TurntableLog`.

    Parameters
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    gyro_angle, pattern_angle : ndarray, shape (N,)
        alpha_g and theta, rad.
    table_angle : ndarray, shape (N,)
        alpha_T, rad, NaN outside reference.
    bryan_factor : float
        k.
    settings : EkfSettings, optional
        Knobs; default :class:`EkfSettings` (readout noise estimated from ``gyro_angle``).
    smooth : bool
        Add the RTS pass.
    pattern_angle_logged : bool
        Recorded in the summary (what theta_tau is relative to).
    prior : (x0, P0), optional
        A prior state (n,) and full covariance (n, n), SI (a saved
        calibration); default the settings' diffuse prior.
    name : str
        The log's name, for messages.
    table_sigma, amplitude_effort, quadrature_effort, stationary : ndarray, shape (N,), optional
        The optional inputs of :func:`run_filter` (a fix's own sigma, rad; the
        loops' efforts, 1/s and rad/s; the stationary flag). An effort or
        stationary rows switch their states on unless the settings say otherwise
        (:func:`resolve_measurements`).
    temperature : ndarray, shape (N,), optional
        The resonator's temperature, degC (NaN where not logged): it switches the
        temperature coefficients on (:mod:`cvgnav.ekf_temperature`) unless the
        settings say otherwise.

    Returns
    -------
    EkfCorrection

    Notes
    -----
    With ``settings.model = "auto"`` (the default), no option knob on and no
    prior, the model is chosen from the reference data first
    (:func:`cvgnav.model_selection.select_model`). Every run ends with its
    consistency test (:class:`cvgnav.innovations.InnovationMonitor`) and, when
    it fails, the warnings of :func:`cvgnav.model_selection.review_run`. A log without any
    reference is accepted when it carries an effort or stationary rows: its
    angle is then relative to the first sample (:data:`NO_REFERENCE_ANGLE_SIGMA`),
    and the drift D is known only as well as its prior. With ``adaptive_walks``
    (the default) the walks are estimated from the innovations
    (:mod:`cvgnav.adaptive`): inside the selection, or on such a log from its
    efforts (:func:`no_reference_setup`); an explicit model keeps them as given.
    """
    t, gyro, theta, table = check_inputs(time, gyro_angle, pattern_angle, table_angle)
    inputs = {"time": t, "gyro_angle": gyro, "pattern_angle": theta, "table_angle": table}
    optional = {
        "table_sigma": table_sigma,
        "amplitude_effort": amplitude_effort,
        "quadrature_effort": quadrature_effort,
        "stationary": stationary,
        "temperature": temperature,
    }
    inputs.update({key: np.asarray(value, float) for key, value in optional.items() if value is not None})
    inputs, glitches = screen_efforts(inputs)
    has_reference = bool(np.any(np.isfinite(table)))
    settings = resolve_measurements(settings or EkfSettings(), inputs, prior_given=prior is not None)
    settings = walks_from_efforts(settings, inputs)
    if prior is None and not has_reference and not has_measurements(inputs):
        raise validate.no_reference(name, "the EKF")
    setup = assemble_filter(
        bryan_factor=bryan_factor,
        theta_origin=float(theta[0]),
        settings=settings,
        gyro_angle=gyro,
        prior=prior,
        time=t,
        efforts=(inputs.get("amplitude_effort"), inputs.get("quadrature_effort")),
    )
    walks = None
    if prior is None and not has_reference:
        setup, walks = no_reference_setup(setup, inputs)
    selection = None
    if prior is None and has_reference and model_selection.is_auto(setup.settings):
        selection = model_selection.select_model(inputs, setup.settings, setup.with_settings)
        setup = setup.with_settings(selection.settings)
    if smooth:  # the whole-log smoother with one block kept in full at a time (cvgnav.smoother_blocks)
        from cvgnav.smoother_blocks import smooth_in_blocks

        run, smoothed = smooth_in_blocks(setup.model, inputs, setup.state)
    else:
        run, smoothed = run_filter(setup.model, **inputs, state=setup.state), None
    watched = monitored_run(run, no_reference=prior is None and not has_reference)
    if watched is run:
        estimated = gyro.size if setup.readout_noise_estimated else None
    else:  # without reference the amplitude effort's innovations are tested (cvgnav.ekf_inputs.monitored_run)
        logged = int(np.count_nonzero(np.isfinite(inputs["amplitude_effort"])))
        estimated = logged if setup.settings.effort_noise_per_s is None else None
    monitor = InnovationMonitor(noise_samples=estimated, gate_probability=setup.settings.gate_probability)
    monitor.add_run(watched, table)
    test = monitor.result()
    warnings, checked = review_run(setup, test, run.final_state, run.lock_in, selection=selection, inputs=inputs)
    return EkfCorrection(
        run=run,
        smoothed=smoothed,
        settings=setup.settings,
        readout_noise_estimated=setup.readout_noise_estimated,
        pattern_angle_logged=pattern_angle_logged,
        warnings=tuple(glitch_warnings(glitches, optional)) + tuple(warnings),
        consistency=test,
        selection=checked,
        model_selected=selection is not None,
        walk_adaptation=walks,
    )


def correct_log(
    log: TurntableLog,
    *,
    bryan_factor: float | None = None,
    smooth: bool = False,
    settings: EkfSettings | None = None,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
) -> EkfCorrection:
    """Correct a :class:`cvgnav.logio.TurntableLog` with the EKF.

    Parameters
    ----------
    log : TurntableLog
        Its simulator truth (``log.params``, ``log.truth``) is not used;
        only the Bryan factor may come from the sidecar (DESIGN 5.2).
    bryan_factor : float, optional
        k; default ``log.bryan_factor()``.
    smooth : bool
        Add the RTS pass (offline).
    settings : EkfSettings, optional
        Knobs; default :class:`EkfSettings` (readout noise estimated from the log).
    prior : (x0, P0), optional
        Prior state (n,) and covariance (n, n), SI (a saved calibration,
        :func:`cvgnav.calibration.filter_prior`).

    Returns
    -------
    EkfCorrection
    """
    k = log.bryan_factor(bryan_factor)
    return correct(
        **filter_inputs(log, k),
        bryan_factor=k,
        settings=settings,
        smooth=smooth,
        pattern_angle_logged=log.has_pattern_angle,
        prior=prior,
        name=log.name,
    )
