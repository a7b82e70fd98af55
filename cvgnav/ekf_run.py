"""One pass of the filter over samples: the carried state, the whole-log run, the online step.

:func:`run_filter` runs the EKF of :mod:`cvgnav.ekf_model` over a log or one
chunk of a stream, starting from a :class:`FilterState` (the prior of
:func:`initial_state`, or where the previous chunk ended) and returning a
:class:`FilterRun`. Three implementations must agree to 1e-12: the compiled
kernel (:func:`cvgnav.ekf_kernel.run_kernel`, the default), filterpy's
``ExtendedKalmanFilter`` (:class:`cvgnav.filterpy_ekf.GyroErrorEkf`, the
reference, ``predict()`` then ``update()``) and the pure numpy
:func:`~cvgnav.ekf_kernel.predict` / :func:`~cvgnav.ekf_kernel.update`. The
python paths compute the lock-in flag with their own implementation
(:class:`LockInMonitor`), so the tests compare two of those too.
:func:`step` runs the compiled kernel on one sample, so a sample-by-sample run
gives the whole-log numbers exactly.

Corrected output: alpha_g - e_hat, whose error holds the sample's readout noise
(:mod:`cvgnav.ekf_measure` notes, :func:`corrected_angle_sigma`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cvgnav.ekf_kernel import (
    FULL_RUN_FIELDS,
    KernelCarry,
    KernelInputs,
    allocate_outputs,
    run_kernel,
)
from cvgnav.ekf_kernel_io import KernelOutputs, check_inputs, checked_kernel_inputs
from cvgnav.ekf_lock_in import LockInMonitor
from cvgnav.ekf_measure import output
from cvgnav.ekf_model import EkfModel, measurement_side_summary
from cvgnav.ekf_output import _pickoff_angle, corrected_angle_sigma, corrected_output, row_variances
from cvgnav.ekf_pickoff_angle import run_pickoff_angles
from cvgnav.errors import InputError

__all__ = [
    "FilterState",
    "FilterRun",
    "StepOutput",
    "LockInMonitor",
    "initial_state",
    "run_filter",
    "run_inputs",
    "step",
    "corrected_angle_sigma",
    "corrected_output",
    "measurement_side_summary",
    "row_variances",
    "check_inputs",
]


# --- filter state and results -----------------------------------------------------
ANCHOR_FIELDS = ("rate_anchor_time", "rate_anchor_angle", "rate_block_time", "rate_block_angle")
"""The :class:`FilterState` fields of the dropout bridge's rate anchors, in their order."""


@dataclass(frozen=True, eq=False)
class FilterState:
    """Everything the filter carries from one sample to the next (SI).

    Attributes
    ----------
    x : ndarray, shape (n,)
        Posterior state at ``time``.
    P : ndarray, shape (n, n)
        Its covariance.
    time : float
        Time of the last sample, s; NaN before the first.
    pattern_angle : float
        Measured pattern angle of the last sample, rad (the next step starts there).
    rate_anchor_time, rate_anchor_angle, rate_block_time, rate_block_angle : float
        The anchors of the pattern-angle rate before a dropout, s and rad
        (:func:`cvgnav.ekf_bridge.advance_rate_anchors`); NaN when none.
    last_step : float
        The last step, s; NaN before two samples (:func:`cvgnav.ekf_bridge.is_dropout`).
    lock_in_block_time, lock_in_block_angle : float
        Start time (s) and pattern angle over k (rad) of the lock-in flag's current block.
    lock_in_block_rate : float
        The pattern's precession over k across the last complete block, rad/s; NaN before one.
    gate_run : float
        Consecutive reference samples gated so far (:func:`cvgnav.ekf_measure.innovation_gate`).
    amplitude_gate_run, quadrature_gate_run, stationary_gate_run : float
        The same for the extra measurements (:data:`cvgnav.ekf_efforts.EXTRA_MEASUREMENTS`).
    stationary_previous : float
        1.0 when the last row was stationary (0.0 or NaN: not): a stationary
        row after one that was not resets the held angle.
    pattern_angle_before : float
        Measured pattern angle of the sample before the last, rad; NaN when
        none (the pickoff term's extrapolation, :mod:`cvgnav.ekf_pickoff_angle`).
    temperature : float
        The last logged temperature, degC (NaN: none yet), held over rows
        without one (:mod:`cvgnav.ekf_temperature`).
    """

    x: np.ndarray
    P: np.ndarray
    time: float = math.nan
    pattern_angle: float = math.nan
    rate_anchor_time: float = math.nan
    rate_anchor_angle: float = math.nan
    rate_block_time: float = math.nan
    rate_block_angle: float = math.nan
    last_step: float = math.nan
    lock_in_block_time: float = math.nan
    lock_in_block_angle: float = math.nan
    lock_in_block_rate: float = math.nan
    gate_run: float = 0.0
    amplitude_gate_run: float = 0.0
    quadrature_gate_run: float = 0.0
    stationary_gate_run: float = 0.0
    stationary_previous: float = math.nan
    pattern_angle_before: float = math.nan
    temperature: float = math.nan

    @property
    def started(self) -> bool:
        """Whether a sample has been filtered (the next one is predicted to)."""
        return not math.isnan(self.time)

    def kernel_carry(self) -> KernelCarry:
        """The scalars the compiled kernel carries, by name."""
        return KernelCarry(**{name: float(getattr(self, name)) for name in KernelCarry._fields})

    @classmethod
    def from_kernel(cls, x: np.ndarray, P: np.ndarray, carry: KernelCarry) -> FilterState:
        """The state after a kernel pass.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Posterior state after the last sample.
        P : ndarray, shape (n, n)
            Its covariance.
        carry : KernelCarry
            The kernel's carried scalars.

        Returns
        -------
        FilterState
        """
        return cls(x=x, P=P, **carry._asdict())


def initial_state(model: EkfModel, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> FilterState:
    """The prior, before the first sample.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    x0, P0 : ndarray, optional
        Prior state and covariance (:meth:`EkfModel.prior`); a saved
        calibration enters here (:func:`cvgnav.calibration.filter_prior`).

    Returns
    -------
    FilterState
    """
    x, P = model.prior(x0, P0)
    return FilterState(x=x, P=P)


@dataclass(frozen=True, eq=False)
class FilterRun:
    """Filter output over a run, SI units; arrays indexed by sample.

    Attributes
    ----------
    time, gyro_angle, pattern_angle, table_angle : ndarray, shape (N,)
        Inputs, s and rad (the table angle NaN without reference).
    x : ndarray, shape (N, n)
        Posterior states.
    variance : ndarray, shape (N, n)
        Diagonal of the posterior covariance.
    innovation, innovation_variance : ndarray, shape (N,)
        y (rad) and S (rad^2) where updated, NaN elsewhere.
    updated, lock_in : ndarray of bool, shape (N,)
        Measurement update applied; lock-in flag.
    gated : ndarray of bool, shape (N,)
        A reference sample rejected by the innovation gate (not updated).
    corrected_angle_variance : ndarray, shape (N,)
        Variance of the corrected minus the true case angle, rad^2.
    model : EkfModel
        The model filtered with.
    final_state : FilterState
        State after the last sample, to continue (streaming).
    P, x_prior, P_prior, F, Q : ndarray or None
        Full posterior covariances (N, n, n), priors and transition matrices,
        when kept for smoothing or checking.
    table_variance, amplitude_effort, quadrature_effort, stationary, temperature : ndarray, shape (N,), or None
        The optional inputs (:class:`cvgnav.ekf_kernel.KernelInputs`: the row's
        own reference variance, rad^2, the efforts, the stationary flag, the
        temperature, degC; NaN = absent).
    extra_innovation, extra_innovation_variance : ndarray, shape (N, 3), or None
        y and S of the amplitude effort, the quadrature effort and the
        stationary update (:data:`cvgnav.ekf_efforts.EXTRA_MEASUREMENTS`), NaN where not used.
    extra_gated : ndarray of bool, shape (N, 3), or None
        Those measurements rejected by the innovation gate.
    bias_rate, bias_rate_variance : ndarray, shape (N,), or None
        The estimated rate error of the indicated angle (rad/s) and its
        variance ((rad/s)^2), NaN where not computed.
    pickoff_angle : ndarray, shape (N,), or None
        The pattern angle the pickoff term is evaluated at, rad: extrapolated
        from the two rows before (:mod:`cvgnav.ekf_pickoff_angle`); None or
        ``pattern_angle`` for a model without the pickoff states.
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    pattern_angle: np.ndarray
    table_angle: np.ndarray
    x: np.ndarray
    variance: np.ndarray
    innovation: np.ndarray
    innovation_variance: np.ndarray
    updated: np.ndarray
    lock_in: np.ndarray
    gated: np.ndarray
    corrected_angle_variance: np.ndarray
    model: EkfModel
    final_state: FilterState
    P: np.ndarray | None = None
    x_prior: np.ndarray | None = None
    P_prior: np.ndarray | None = None
    F: np.ndarray | None = None
    Q: np.ndarray | None = None
    table_variance: np.ndarray | None = None
    amplitude_effort: np.ndarray | None = None
    quadrature_effort: np.ndarray | None = None
    stationary: np.ndarray | None = None
    temperature: np.ndarray | None = None
    extra_innovation: np.ndarray | None = None
    extra_innovation_variance: np.ndarray | None = None
    extra_gated: np.ndarray | None = None
    bias_rate: np.ndarray | None = None
    bias_rate_variance: np.ndarray | None = None
    pickoff_angle: np.ndarray | None = None

    @property
    def reference_variance(self) -> np.ndarray:
        """R of each row's table measurement, rad^2, shape (N,): sigma_r^2 + the row's sigma_T^2 (or the model's)."""
        R = np.full(self.time.shape, self.model.measurement_variance)
        if self.table_variance is not None:
            own = np.isfinite(self.table_variance)
            R[own] = self.model.readout_noise**2 + self.table_variance[own]
        return R

    @property
    def stationary_updated(self) -> np.ndarray:
        """Where a stationary row's update was used, bool, shape (N,)."""
        if self.extra_innovation is None:
            return np.zeros(self.time.shape, bool)
        return np.isfinite(self.extra_innovation[:, 2])

    @property
    def normalized_innovation(self) -> np.ndarray:
        """Y / sqrt(S), dimensionless, NaN where not updated, shape (N,)."""
        return self.innovation / np.sqrt(self.innovation_variance)

    @property
    def corrected_angle(self) -> np.ndarray:
        """The corrected output, rad, shape (N,): alpha_g - e_hat for the four states (:func:`output`)."""
        return output(self.model, self.x, gyro_angle=self.gyro_angle, pattern_angle=_pickoff_angle(self))[0]

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """1 sigma of corrected minus true case angle, rad, shape (N,) (module notes)."""
        return np.sqrt(self.corrected_angle_variance)


def run_filter(
    model: EkfModel,
    *,
    time: np.ndarray,
    gyro_angle: np.ndarray,
    pattern_angle: np.ndarray,
    table_angle: np.ndarray,
    state: FilterState | None = None,
    keep_full: bool = False,
    backend: str = "compiled",
    lookahead: tuple[np.ndarray, np.ndarray] | None = None,
    table_sigma: np.ndarray | None = None,
    amplitude_effort: np.ndarray | None = None,
    quadrature_effort: np.ndarray | None = None,
    stationary: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
) -> FilterRun:
    """Run the EKF over samples (a whole log or one chunk of a stream).

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    time : ndarray, shape (N,)
        Sample times, s, strictly increasing (irregular allowed).
    gyro_angle : ndarray, shape (N,)
        Indicated case angle alpha_g, rad.
    pattern_angle : ndarray, shape (N,)
        Measured pattern angle theta, rad.
    table_angle : ndarray, shape (N,)
        Table angle alpha_T, rad, NaN where there is no reference.
    state : FilterState, optional
        Where to start (the end of a previous chunk); default the prior.
    keep_full : bool
        Keep full covariances, priors and transition matrices (needed by
        :func:`rts_smooth`; memory N n^2). The python backends always keep
        the posterior covariances.
    backend : {"compiled", "filterpy", "numpy"}
        The numba kernel, filterpy's ``ExtendedKalmanFilter``
        (:class:`cvgnav.filterpy_ekf.GyroErrorEkf`, the reference) or the
        pure :func:`predict` / :func:`update`.
    lookahead : (ndarray, ndarray), optional
        Times (s) and measured pattern angles (rad) of the samples after
        these (the next chunk's first 0.2 s or more): the rate after a
        dropout that ends near the last sample here
        (:mod:`cvgnav.ekf_bridge`). Without them such a dropout is bridged on
        the rate before it alone (a larger sigma); with them chunks give the
        whole log's numbers there too.
    table_sigma : ndarray, shape (N,), optional
        Each reference sample's own 1 sigma, rad (NaN: the model's ``table_noise``).
    amplitude_effort, quadrature_effort : ndarray, shape (N,), optional
        The loops' logged efforts, 1/s and rad/s (NaN where not logged); used
        when the model has their states (:mod:`cvgnav.ekf_efforts`).
    stationary : ndarray, shape (N,), optional
        1 on rows where the case does not turn (used with the ``held_angle`` state).
    temperature : ndarray, shape (N,), optional
        The resonator's temperature, degC (NaN: not logged; used with the
        temperature coefficients, :mod:`cvgnav.ekf_temperature`).

    Returns
    -------
    FilterRun
    """
    inputs = checked_kernel_inputs(
        time,
        gyro_angle,
        pattern_angle,
        table_angle,
        table_sigma=table_sigma,
        amplitude_effort=amplitude_effort,
        quadrature_effort=quadrature_effort,
        stationary=stationary,
        temperature=temperature,
    )
    return run_inputs(model, inputs, state=state, keep_full=keep_full, backend=backend, lookahead=lookahead)


def run_inputs(
    model: EkfModel,
    inputs: KernelInputs,
    *,
    state: FilterState | None = None,
    keep_full: bool = False,
    backend: str = "compiled",
    lookahead: tuple[np.ndarray, np.ndarray] | None = None,
    extras: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    outputs: KernelOutputs | None = None,
) -> FilterRun:
    """:func:`run_filter` on inputs already checked (:func:`cvgnav.ekf_kernel_io.checked_kernel_inputs`).

    A stream checks a chunk's inputs in its reader thread and filters them here.

    Parameters
    ----------
    model : EkfModel
        The filter's model.
    inputs : KernelInputs
        The rows, checked.
    state : FilterState, optional
        Where to start; default the prior.
    keep_full : bool
        As :func:`run_filter`.
    backend : {"compiled", "filterpy", "numpy"}
        As :func:`run_filter`.
    lookahead : (ndarray, ndarray), optional
        As :func:`run_filter`.
    extras : (ndarray, ndarray, ndarray), optional
        The outputs of the extra measurements, lent for rows that have none (efforts and stationary flag
        all NaN: the kernel writes none of them; :func:`cvgnav.ekf_kernel_io.allocate_outputs`).
    outputs : KernelOutputs, optional
        Arrays to filter into, of :func:`~cvgnav.ekf_kernel_io.allocate_outputs`' shapes for these rows
        and ``extras`` (a stream recycles them: fresh pages cost the kernel a fifth of its time); the
        returned run holds them. Default fresh ones. Compiled backend, without ``keep_full``.

    Returns
    -------
    FilterRun
    """
    state = state or initial_state(model)
    ahead = (np.empty(0), np.empty(0)) if lookahead is None else tuple(np.asarray(a, float) for a in lookahead)
    if backend == "compiled":
        return _run_compiled(model, inputs, state, keep_full, ahead, extras, outputs)
    if backend in ("filterpy", "numpy"):
        from cvgnav.ekf_python import run_python  # the reference loops build on this module

        return run_python(model, inputs, state, backend, ahead)
    raise InputError(f"backend must be 'compiled', 'filterpy' or 'numpy', got {backend!r}")


def input_fields(inputs: KernelInputs) -> dict:
    """The :class:`FilterRun` fields of the inputs.

    Parameters
    ----------
    inputs : KernelInputs
        The rows (:func:`cvgnav.ekf_kernel.kernel_inputs`).

    Returns
    -------
    dict
    """
    return {
        "time": inputs.t,
        "gyro_angle": inputs.gyro,
        "pattern_angle": inputs.theta,
        "table_angle": inputs.table,
        "table_variance": inputs.table_variance,
        "amplitude_effort": inputs.amplitude_effort,
        "quadrature_effort": inputs.quadrature_effort,
        "stationary": inputs.stationary,
        "temperature": inputs.temperature,
    }


def _run_compiled(model, inputs, state, keep_full, ahead, extras=None, outputs=None):
    x = state.x.copy()
    P = state.P.copy()
    out = outputs
    if out is None or keep_full or out.x.shape != (inputs.t.shape[0], model.dim):
        out = allocate_outputs(inputs.t.shape[0], model.dim, keep_full=keep_full, extras=extras)
    constants, index, psd = model.kernel_constants(), model.state_index(), model.process_psd()
    carry = run_kernel(inputs, constants, index, psd, x, P, state.kernel_carry(), keep_full, out, *ahead)
    arrays = out._asdict()
    if not keep_full:
        arrays.update(dict.fromkeys(FULL_RUN_FIELDS))
    return FilterRun(
        **input_fields(inputs),
        model=model,
        final_state=FilterState.from_kernel(x, P, carry),
        pickoff_angle=run_pickoff_angles(model, inputs.t, inputs.theta, state),
        **arrays,
    )


@dataclass(frozen=True)
class StepOutput:
    """What one online step returns (SI).

    Attributes
    ----------
    corrected_angle, corrected_angle_sigma : float
        alpha_g - e_hat and its 1 sigma, rad.
    x, variance : ndarray, shape (n,)
        Posterior state and the diagonal of its covariance.
    innovation, innovation_variance : float
        NaN when the sample had no reference.
    lock_in : bool
        The lock-in flag.
    bias_rate, bias_rate_sigma : float
        The estimated rate error of the indicated angle and its 1 sigma, rad/s
        (the true rate is the indicated rate minus it; :mod:`cvgnav.navigation_kernel`).
    """

    corrected_angle: float
    corrected_angle_sigma: float
    x: np.ndarray
    variance: np.ndarray
    innovation: float
    innovation_variance: float
    lock_in: bool
    bias_rate: float = math.nan
    bias_rate_sigma: float = math.nan


def step(
    state: FilterState,
    model: EkfModel,
    *,
    time: float,
    gyro_angle: float,
    pattern_angle: float,
    table_angle: float = float("nan"),
    lookahead: tuple[np.ndarray, np.ndarray] | None = None,
    table_sigma: float = float("nan"),
    amplitude_effort: float = float("nan"),
    quadrature_effort: float = float("nan"),
    stationary: float = float("nan"),
    temperature: float = float("nan"),
) -> tuple[FilterState, StepOutput]:
    """One online sample: predict to ``time``, update if ``table_angle`` is finite.

    Runs the same compiled kernel as :func:`run_filter` on one sample, so a
    sample-by-sample run reproduces a whole-log run exactly.

    Parameters
    ----------
    state : FilterState
        From :func:`initial_state` or the previous step.
    model : EkfModel
        The filter's model.
    time : float
        s, later than the previous sample's.
    gyro_angle, pattern_angle : float
        alpha_g and theta, rad.
    table_angle : float
        alpha_T, rad; NaN for no reference.
    lookahead : (ndarray, ndarray), optional
        The next samples' times and pattern angles, when known (:func:`run_filter`).
    table_sigma, amplitude_effort, quadrature_effort, stationary, temperature : float
        The sample's optional inputs (:func:`run_filter`; rad, 1/s, rad/s, 1 or 0, degC), NaN when absent.

    Returns
    -------
    (FilterState, StepOutput)
    """
    if state.started and not time > state.time:
        raise InputError(f"time must increase: {time} after {state.time}")
    run = run_filter(
        model,
        time=np.array([time]),
        gyro_angle=np.array([gyro_angle]),
        pattern_angle=np.array([pattern_angle]),
        table_angle=np.array([table_angle]),
        state=state,
        lookahead=lookahead,
        table_sigma=np.array([table_sigma]),
        amplitude_effort=np.array([amplitude_effort]),
        quadrature_effort=np.array([quadrature_effort]),
        stationary=np.array([stationary]),
        temperature=np.array([temperature]),
    )
    out = StepOutput(
        corrected_angle=float(run.corrected_angle[0]),
        corrected_angle_sigma=float(run.corrected_angle_sigma[0]),
        x=run.x[0].copy(),
        variance=run.variance[0].copy(),
        innovation=float(run.innovation[0]),
        innovation_variance=float(run.innovation_variance[0]),
        lock_in=bool(run.lock_in[0]),
        bias_rate=float(run.bias_rate[0]),
        bias_rate_sigma=math.sqrt(float(run.bias_rate_variance[0])),
    )
    return run.final_state, out
