"""The gyro-error model as a filterpy ``ExtendedKalmanFilter``, for your own filterpy code.

:class:`GyroErrorEkf` is filterpy's ``ExtendedKalmanFilter`` with the cvgnav
periodic-bias model (:mod:`cvgnav.ekf_model`, :mod:`cvgnav.ekf_kernel`)
plugged into filterpy's own hooks, in filterpy's vocabulary:

- ``x`` (n,) and ``P`` (n, n): a 1-D state, so ``Hx`` returns shape (1,)
  and nothing broadcasts into a column by accident;
- ``predict(u)`` with the control input ``u = (dt, theta0, theta1)`` (the
  step in s and the measured pattern angle at both ends, rad): it sets ``F``
  (the Jacobian at the current estimate) and ``Q`` (which depends on the
  state through the pattern-angle input noise), then runs filterpy's
  ``predict()``, whose ``predict_x`` is the nonlinear process f(x, u);
- ``update(z)`` with z = alpha_g - alpha_T (rad), where the table angle is
  known; ``HJacobian`` and ``Hx`` default to this model's (``H = [1, 0,
  ...]`` and ``h(x) = [e]`` for the four states; with the scale-factor error
  give ``update(z, table_angle=...)``; with the pickoff error the pickoff term is
  evaluated at :attr:`GyroErrorEkf.pickoff_angle`, the pattern angle extrapolated
  from the samples before, whose noise is not this one's: :mod:`cvgnav.ekf_pickoff_angle`), and
  filterpy's Joseph-form covariance update is used;
  a measurement that fails the innovation gate (y^2/S above the model's
  ``gate_threshold``) is not used: filterpy keeps the prior, as for
  ``z=None``, and :attr:`GyroErrorEkf.gated` is set;
- with the temperature coefficients (:mod:`cvgnav.ekf_temperature`), give each
  sample's temperature (degC, NaN: not logged) as ``predict(u, temperature=T)``
  (``set_temperature(T)`` at the first sample): the step uses the mean of the
  two samples' temperatures, the efforts the sample's.

Call ``predict()`` then ``update()``; never ``predict_update``, which
evaluates the Jacobian before predicting and mislabels ``x_prior``. It is the
reference implementation of ``cvgnav.ekf.run_filter(backend="filterpy")``; the
compiled kernel reproduces it to 1e-12 (``tests/test_ekf.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from cvgnav.ekf_kernel import linearize, process
from cvgnav.ekf_measure import (
    MEASUREMENT_SIDE_STATES,
    innovation_gate,
    measurement_function,
    measurement_jacobian,
    output,
    output_moments,
)
from cvgnav.ekf_model import EkfModel
from cvgnav.ekf_pickoff_angle import drift_angle, extrapolated_angle
from cvgnav.ekf_temperature import temperature_step
from cvgnav.errors import InputError

__all__ = ["GyroErrorEkf"]


class GyroErrorEkf(ExtendedKalmanFilter):
    """filterpy's ``ExtendedKalmanFilter`` running the cvgnav gyro-error model.

    Parameters
    ----------
    model : EkfModel
        The filter's model (:meth:`cvgnav.ekf_model.EkfModel.from_settings`).
    x0, P0 : ndarray, optional
        Initial state (n,) and covariance (n, n), SI (:meth:`EkfModel.prior`:
        zeros and the settings' diffuse prior by default); a saved calibration
        enters here (:func:`cvgnav.calibration.filter_prior`).
    gate_run : float
        Consecutive reference samples gated before the first (to continue a run).
    pattern_angle : float, optional
        Measured pattern angle of the first sample, rad; default the model's theta_origin.
    extra_runs : sequence of 3 floats, optional
        Gated runs of the extra measurements before the first (:meth:`update_extra`).
    temperature : float
        The temperature held before the first sample, degC (NaN: none).

    Attributes
    ----------
    model : EkfModel
        The model.
    x, P, F, Q, R, y, S, K, x_prior, P_prior, x_post, P_post
        filterpy's: ``x`` is 1-D; ``F`` and ``Q`` are set by :meth:`predict`,
        ``R`` = [[sigma_r^2 + sigma_T^2]] (rad^2).
    updated : bool
        Whether the last :meth:`update` since the last :meth:`predict` used its measurement.
    gated : bool
        Whether the last :meth:`update` rejected its measurement at the innovation gate.
    gate_run : float
        Consecutive measurements gated so far (:func:`cvgnav.ekf_measure.innovation_gate`).
    pattern_angle, table_angle : float
        The current sample's measured pattern angle (set by :meth:`predict`)
        and table angle (set by :meth:`update`; NaN before one), rad.
    pickoff_angle : float
        The pattern angle the pickoff term is evaluated at, rad: extrapolated
        from the samples before by :meth:`predict` (:mod:`cvgnav.ekf_pickoff_angle`).
    extra_runs : list of float
        Consecutive gated samples of each of :data:`cvgnav.ekf_efforts.EXTRA_MEASUREMENTS`.
    temperature, temperature_offset : float
        The current sample's temperature (degC, the last logged) and its Delta T
        from the model's ``temperature_reference`` (K; 0 without the coefficients).

    Examples
    --------
    A simulated turntable run stands in for your own samples (time ``t`` in s,
    indicated angle ``gyro``, pattern angle ``theta``, table angle ``table``,
    rad; the table angle NaN where it is not known):

    >>> import numpy as np
    >>> from cvgnav.ekf_model import EkfModel, EkfSettings
    >>> from cvgnav.filterpy_ekf import GyroErrorEkf
    >>> from cvgnav.params import SEED_GYRO
    >>> from cvgnav.profiles import ConstantRate
    >>> from cvgnav.simulate import simulate
    >>> run = simulate(SEED_GYRO, ConstantRate(np.radians(180.0)), duration=4.0, sample_rate=500.0,
    ...                rng=np.random.default_rng(1))
    >>> t, gyro, theta, table = run.time, run.gyro_angle, run.measured_pattern_angle, run.table_angle
    >>> model = EkfModel.from_settings(EkfSettings(), bryan_factor=SEED_GYRO.bryan_factor,
    ...                                readout_noise=SEED_GYRO.readout_noise)
    >>> kf = GyroErrorEkf(model)
    >>> corrected = np.empty(t.size)
    >>> for i in range(t.size):
    ...     if i > 0:
    ...         kf.predict(u=(t[i] - t[i - 1], theta[i - 1], theta[i]))
    ...     if np.isfinite(table[i]):
    ...         kf.update(gyro[i] - table[i])
    ...     corrected[i] = kf.corrected_angle(gyro[i])
    >>> late = t > 2.0
    >>> rms = np.sqrt(np.mean((corrected[late] - run.case_angle[late]) ** 2))
    >>> bool(rms < 1.2 * SEED_GYRO.readout_noise)
    True
    """

    def __init__(
        self,
        model: EkfModel,
        x0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
        *,
        gate_run: float = 0.0,
        pattern_angle: float | None = None,
        extra_runs: Sequence[float] | None = None,
        temperature: float = math.nan,
    ):
        n = model.dim
        super().__init__(dim_x=n, dim_z=1)
        x, P = model.prior(x0, P0)
        self.model = model
        self.x, self.P = x, P
        self.x_prior, self.P_prior = x.copy(), P.copy()
        self.x_post, self.P_post = x.copy(), P.copy()
        self.K = np.zeros((n, 1))
        self.R = np.array([[model.measurement_variance]])
        self.updated = self.gated = False
        self.gate_run = float(gate_run)
        self.pattern_angle = model.theta_origin if pattern_angle is None else float(pattern_angle)
        self.pickoff_angle = self.pattern_angle
        self._before = None  # theta0 and dt of the last predict
        self.table_angle = float("nan")
        self.extra_runs = [0.0, 0.0, 0.0] if extra_runs is None else [float(r) for r in extra_runs]
        self._extras = None
        self.temperature, self.temperature_offset, self._step_offset = float(temperature), 0.0, 0.0
        self._has_t = model.index("damping_mismatch_temperature_cos") >= 0

    # --- the model in filterpy's terms -------------------------------------------------------
    def fx(self, x: np.ndarray, u: Sequence[float]) -> np.ndarray:
        """The process f(x, u), shape (n,).

        Parameters
        ----------
        x : ndarray, shape (n,)
            State at the start of the step, SI.
        u : sequence of 3 or 7 floats
            (dt, theta0, theta1): step (s), measured pattern angle at both ends
            (rad); across a dropout (dt > the model's ``bridge_gap``) also
            (rate0, lag0, rate1, lag1), the pattern-angle rates beside it and
            how far from it they were measured (rad/s and s, NaN when not
            known; :func:`cvgnav.ekf_bridge.rate_before_gap` and
            :func:`~cvgnav.ekf_bridge.rate_after_gap` give them): the step is
            then bridged (:mod:`cvgnav.ekf_bridge`).

        Returns
        -------
        ndarray, shape (n,)
        """
        dt, theta0, theta1 = u[:3]
        edges = tuple(u[3:7]) or None
        offset = self._step_offset
        return process(x, dt=dt, theta0=theta0, theta1=theta1, model=self.model, edges=edges, temperature=offset)

    def HJacobian(self, x: np.ndarray, pattern_angle: float, table_angle: float) -> np.ndarray:
        """The measurement Jacobian H = dh/dx, filterpy's ``HJacobian``, shape (1, n) (:mod:`cvgnav.ekf_measure`).

        Parameters
        ----------
        x : ndarray, shape (n,)
            State, SI.
        pattern_angle, table_angle : float
            The sample's measured pattern angle and table angle, rad.
        """
        return measurement_jacobian(x, self.model, pattern_angle, table_angle)

    def hx(self, x: np.ndarray, pattern_angle: float, table_angle: float) -> np.ndarray:
        """The measurement function h(x), filterpy's ``Hx``, shape (1,), rad (``[e]`` for the four states).

        Parameters
        ----------
        x, pattern_angle, table_angle
            As in :meth:`HJacobian`.
        """
        return measurement_function(x, self.model, pattern_angle, table_angle)

    # --- filterpy's steps ----------------------------------------------------------------------
    def predict_x(self, u: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Filterpy's hook: x = f(x, u), the nonlinear process.

        Parameters
        ----------
        u : sequence of 3 or 7 floats
            As in :meth:`fx`.
        """
        self.x = self.fx(self.x, u)

    def set_temperature(self, temperature: float) -> None:
        """The current sample's temperature, degC (NaN: the last one holds), without a step (the first sample).

        Parameters
        ----------
        temperature : float
            degC.
        """
        self._step_temperature(temperature)

    def _step_temperature(self, temperature):
        if self._has_t:
            self.temperature, self._step_offset, self.temperature_offset = temperature_step(
                self.temperature, float(temperature), self.model.temperature_reference
            )

    def predict(self, u: Sequence[float] = (0.0, 0.0, 0.0), temperature: float = math.nan) -> None:
        """Set ``F`` and ``Q`` at the current estimate, then filterpy's ``predict()``.

        Parameters
        ----------
        u : sequence of 3 or 7 floats
            As in :meth:`fx`. Call it between consecutive samples.
        temperature : float
            The new sample's temperature, degC (NaN: not logged, the last one holds).
        """
        dt, theta0, theta1 = u[:3]
        edges = tuple(u[3:7]) or None
        self._step_temperature(temperature)
        ix = self.model.state_index()  # the drift at theta with the pickoff's error removed (ekf_pickoff_angle)
        th0, th1 = drift_angle(float(theta0), self.x, ix), drift_angle(float(theta1), self.x, ix)
        _, self.F, _, self.Q = linearize(
            self.x, dt=dt, theta0=th0, theta1=th1, model=self.model, edges=edges, temperature=self._step_offset
        )
        super().predict((dt, th0, th1, *u[3:7]))
        self.updated = self.gated = False
        # the pickoff term at theta extrapolated from the samples before (cvgnav.ekf_pickoff_angle)
        before = self._before
        self.pickoff_angle = float(
            theta1 if edges else theta0 if before is None else extrapolated_angle(theta0, before[0], dt, before[1])
        )
        self._before = (float(theta0), float(dt))
        self.pattern_angle, self.table_angle = float(theta1), float("nan")

    def update(
        self,
        z: float | np.ndarray | None,
        HJacobian: Callable | None = None,
        Hx: Callable | None = None,
        R: float | np.ndarray | None = None,
        args: tuple = (),
        hx_args: tuple = (),
        residual: Callable = np.subtract,
        *,
        table_angle: float | None = None,
    ) -> None:
        """The ``update()`` of filterpy with this model's ``HJacobian`` and ``Hx`` as defaults, gated.

        A measurement with y^2 / S above the model's ``gate_threshold``
        (:func:`cvgnav.ekf_measure.innovation_gate`) is not used (filterpy
        keeps the prior) and sets :attr:`gated`.

        Parameters
        ----------
        z : float, ndarray of shape (1,), or None
            alpha_g - alpha_T, rad; None: no measurement (filterpy keeps the prior).
        HJacobian, Hx : callable, optional
            filterpy's measurement Jacobian and function; default :attr:`HJacobian`, :attr:`hx`.
        R : float or ndarray of shape (1, 1), optional
            Measurement variance for this call (rad^2), e.g. a fix's own sigma^2; default ``self.R``.
        args, hx_args : tuple
            Extra arguments of ``HJacobian`` and ``Hx``.
        residual : callable
            filterpy's residual z - h(x).
        table_angle : float, optional
            alpha_T of this sample, rad: needed with the scale-factor error (the
            default hooks read it with :attr:`pattern_angle`).
        """
        if table_angle is None and self.model.index("scale_factor_error") >= 0 and z is not None:
            raise InputError("this model measures a scale-factor error: give update(z, table_angle=...)")
        self.table_angle = float("nan") if table_angle is None else float(table_angle)
        if HJacobian is None and Hx is None and not args and not hx_args:
            args = hx_args = (self.pickoff_angle, 0.0 if table_angle is None else float(table_angle))
        HJacobian, Hx = HJacobian or self.HJacobian, Hx or self.hx
        self.gated = False
        if z is not None:
            args = args if isinstance(args, tuple) else (args,)
            hx_args = hx_args if isinstance(hx_args, tuple) else (hx_args,)
            H = HJacobian(self.x, *args)
            variance = self.R if R is None else np.atleast_2d(R)
            S = float((H @ self.P @ H.T + variance)[0, 0])
            y = float(np.ravel(residual(np.ravel(z), Hx(self.x, *hx_args)))[0])
            gated, self.gate_run = innovation_gate(
                y, S, self.model.gate_threshold, self.gate_run, self.model.gate_max_consecutive
            )
            self.gated = bool(gated)
        super().update(
            None if self.gated else z,
            HJacobian,
            Hx,
            R=R,
            args=args,
            hx_args=hx_args,
            residual=residual,
        )
        self.updated = z is not None and not self.gated

    def update_extra(self, kind: str, z: float) -> tuple[float, float, bool]:
        """Filterpy's ``update()`` with an effort or a stationary row's measurement, gated (:mod:`cvgnav.ekf_efforts`).

        Call it after :meth:`predict` and before the table's :meth:`update`
        (the order of the compiled kernel); a stationary row's (``kind`` =
        ``"stationary"``, z = the indicated angle) only on a row without a
        table angle. The held angle's reset at a segment's first row is the
        caller's (:meth:`cvgnav.ekf_efforts.ExtraMeasurements.forget_held_angle`).

        Parameters
        ----------
        kind : {"amplitude_effort", "quadrature_effort", "stationary"}
            The measurement.
        z : float
            The logged effort (1/s or rad/s), or the indicated angle (rad).

        Returns
        -------
        y, S : float
            Innovation and its variance (NaN when gated).
        gated : bool
            Whether the innovation gate rejected it (filterpy then keeps the prior).
        """
        from cvgnav.ekf_efforts import EXTRA_MEASUREMENTS
        from cvgnav.ekf_extras import ExtraMeasurements

        which = EXTRA_MEASUREMENTS.index(kind)
        if self._extras is None:
            self._extras = ExtraMeasurements(self.model, self._fresh_state())
        h, H, R = self._extras.measure(
            which, self.x, self.pickoff_angle if which == 2 else self.pattern_angle, self.temperature_offset, P=self.P
        )
        y, S = float(z - h), float(H @ self.P @ H + R)
        gated, self.extra_runs[which] = innovation_gate(
            y, S, self.model.gate_threshold, self.extra_runs[which], self.model.gate_max_consecutive
        )
        if gated:
            return float("nan"), float("nan"), True
        ExtendedKalmanFilter.update(
            self, np.array([z]), lambda x: H[None, :], lambda x: np.array([h]), R=np.array([[R]])
        )
        return y, S, False

    def _fresh_state(self):
        from cvgnav.ekf_run import FilterState

        return FilterState(x=self.x, P=self.P)

    # --- what the engineer wants out -----------------------------------------------------------
    def corrected_angle(self, gyro_angle: float) -> float:
        """The indicated angle with the estimated error removed, rad (alpha_g - e_hat for the four states).

        Parameters
        ----------
        gyro_angle : float
            The indicated case angle of the current sample, rad (its pattern
            angle is :attr:`pattern_angle`).

        Returns
        -------
        float
        """
        return float(output(self.model, self.x, gyro_angle=gyro_angle, pattern_angle=self.pickoff_angle)[0])

    def corrected_angle_sigma(self, *, updated: bool | None = None, gyro_angle: float | None = None) -> float:
        """1 sigma of the corrected minus the true angle, rad (:mod:`cvgnav.ekf_measure` notes).

        Parameters
        ----------
        updated : bool, optional
            Whether the current sample had a measurement update; default
            :attr:`updated` (False after a gated measurement).
        gyro_angle : float, optional
            The sample's indicated angle, rad: needed with the measurement-side states.

        Returns
        -------
        float
            sqrt(P_ee + sigma_r^2 (1 - 2 P_ee / R)) after an update, sqrt(P_ee
            + sigma_r^2) after a prediction only, for the four states: the
            output carries the readout noise, not the table's.
        """
        used = self.updated if updated is None else updated
        if gyro_angle is None:
            if any(self.model.index(name) >= 0 for name in MEASUREMENT_SIDE_STATES):
                raise InputError("this model's corrected-angle sigma needs the sample's gyro angle")
            gyro_angle = 0.0
        _, variance = output_moments(
            self.model,
            self.x[None, :],
            self.P[None, :, :],
            gyro_angle=np.array([gyro_angle]),
            pattern_angle=np.array([self.pickoff_angle]),
            table_angle=np.array([self.table_angle]),
            updated=np.array([used]),
        )
        return float(np.sqrt(variance[0]))
