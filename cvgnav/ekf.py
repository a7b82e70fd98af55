"""Augmented-state extended Kalman filter: continuous periodic-bias correction.

The filter corrects the gyro-indicated case angle of a whole-angle gyro from
turntable reference segments, for any rate profile, because its bias model
lives in the pattern angle theta (DESIGN 2.4, 4), not in time.

State (1-D array, SI units; :attr:`EkfModel.state_names`)
--------------------------------------------------------
=====  =======================  =====  ======================================
index  name                     unit   meaning
=====  =======================  =====  ======================================
0      ``angle_error``          rad    e = alpha_g,clean - alpha: indicated
                                       minus true case angle, readout noise
                                       excluded (includes the table offset)
1      ``damping_mismatch_cos`` 1/s    c = Delta(1/tau) cos 2 theta_tau
2      ``damping_mismatch_sin`` 1/s    s = Delta(1/tau) sin 2 theta_tau
3      ``drift``                rad/s  D, constant drift of the indicated angle
4, 5   ``harmonic4_cos/sin``    1/s    c4, s4 of an optional 4-theta term
last   ``bryan_factor_error``   1      optional epsilon: the pattern angle is
                                       theta_0 + (1 + epsilon)(theta_in - theta_0)
=====  =======================  =====  ======================================

(c, s) are the Cartesian components of the damping-mismatch phasor: unlike an
amplitude and a phase they are linear in the model and well defined at zero
amplitude, so a resonator without mismatch gives no singular Jacobian and no
NaN. Delta(1/tau) = |(c, s)| and theta_tau = atan2(s, c) / 2 are reported.

Process model
-------------
From the pattern equation (DESIGN 2.4, ideal amplitude and quadrature
control), theta_dot = -k Omega + 1/2 Delta(1/tau) sin 2(theta - theta_tau) - k D,
and alpha_g = -(theta - theta_0)/k, the error of the indicated angle obeys

.. math::

    \\dot e = -\\frac{1}{2k}\\left(c \\sin 2\\theta - s \\cos 2\\theta
              + c_4 \\sin 4\\theta - s_4 \\cos 4\\theta\\right) + D + w_e

with theta the *measured* pattern angle, an input of the filter (the logged
``pattern_angle_deg``, else -k alpha_g). This is exact for the averaged
model: the second-order scale-factor error -1/2 (Delta(1/tau)/(2k Omega))^2
and the non-sinusoidal shape of the error under a varying rate come out of
it without extra terms, because theta(t) is used as it is. Between samples
t_0 and t_1 theta is taken linear in time, so (phi = 2 theta, m = (phi_0 +
phi_1)/2, h = (phi_1 - phi_0)/2)

.. math::

    \\int_{t_0}^{t_1} \\sin\\phi\\,dt = \\Delta t \\sin m \\,\\mathrm{sinc}\\,h,\\qquad
    \\int_{t_0}^{t_1} \\cos\\phi\\,dt = \\Delta t \\cos m \\,\\mathrm{sinc}\\,h

(sinc h = sin h / h), which is exact for a constant rate and keeps irregular
sample times and gaps well posed. The parameters are random walks:
c, s, c4, s4, D and epsilon are constant plus optional white-noise rates.

Process noise (per step of length dt)
    Q = diag(N^2 dt, q_cs dt, q_cs dt, q_D dt, [q_cs dt, q_cs dt], [0]) plus
    the input-noise term sigma_theta^2 (G_0 + G_1)^2 on e, with
    G = d e_1 / d(theta_0, theta_1) and sigma_theta = k * readout noise: each
    pattern-angle sample error enters two consecutive steps, so over many
    steps it accumulates as a random walk of that rate (the one-step MA(1)
    correlation is neglected). This term scales with Delta(1/tau): for
    Delta(1/tau) = 0.3 1/s at 100 Hz it is several times P_00. N is the angle
    random walk (rad/sqrt(s)).

Measurement (only where the table angle alpha_T is logged)
    z = alpha_g - alpha_T = e + v, v ~ N(0, R), R = sigma_r^2 + sigma_T^2,
    H = [1, 0, ..., 0]. Prediction only elsewhere.

Jacobians
    F = d f / d x is the identity plus row 0: dt for D, -I_s/(2k) and +I_c/(2k)
    for c and s (and the 4-theta analogues), and the chain rule through m and
    h for epsilon (the only nonlinear state; without it the model is linear
    in the state and the EKF is exact). :func:`process_jacobian` gives them;
    ``tests/test_ekf.py`` checks them against finite differences.

Corrected output
    alpha_hat = alpha_g - e_hat. Its error is (e - e_hat) + v; since the
    estimation error is orthogonal to the measurement, cov(e - e_hat, v) =
    -P_00 at an updated sample, so var = R - P_00 there and R + P_00 at a
    predicted-only sample. ``corrected_angle_sigma`` is that.

Lock-in
    A pattern locked to a damping axis (|Omega| < Delta(1/tau)/(2k)) makes the
    gyro stand still. The filter keeps a block-averaged gyro rate over
    ``lock_in_window_s`` and flags samples where it is below
    ``lock_in_margin * Delta_hat/(2k)``: in that zone the correction rests on
    sin 2(theta - theta_tau) = 2 k Omega / Delta alone and is flagged, not
    trusted.

Implementations
    :class:`ReferenceEkf` (filterpy's ``ExtendedKalmanFilter``, the reference:
    ``predict()`` then ``update()``), :func:`predict` / :func:`update` (pure
    numpy, one step) and a compiled whole-log kernel (numba), which must agree
    to 1e-12. The online :func:`step` runs the compiled kernel on one sample,
    so a sample-by-sample run gives the same numbers as a whole-log run.

References: DESIGN.md 2.4 and 4; Lynch, IEEE Std 1431 Annex B; Bar-Shalom,
Li and Kirubarajan, *Estimation with Applications to Tracking and
Navigation* (2001), sec. 5.4 (NEES/NIS) and 8.6 (RTS smoother).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
from numba import njit

from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_H_PER_RT_H, DEG_PER_RT_H, PER_S_PER_RT_H


# --- the model ----------------------------------------------------------------
@dataclass(frozen=True)
class EkfSettings:
    """Tuning knobs of the filter, in user units (deg, deg/h, 1/s, s).

    Parameters
    ----------
    readout_noise_deg : float or None
        White noise of the indicated angle, deg (1 sigma per sample). None:
        estimated from the log (robust second differences, :func:`estimate_readout_noise`).
    table_noise_deg : float
        White noise of the table reference angle, deg.
    angle_random_walk_deg_per_rt_h : float
        Angle random walk N of the indicated angle, deg/sqrt(h).
    damping_mismatch_walk_per_s_per_rt_h : float
        Random walk of c and s (and c4, s4), (1/s)/sqrt(h): how fast the
        damping mismatch may wander (temperature).
    drift_walk_deg_per_h_per_rt_h : float
        Random walk of the drift D, deg/h/sqrt(h) (bias instability).
    angle_prior_sigma_deg : float
        Prior 1 sigma of the angle error at the first sample, deg (covers an
        arbitrary table offset).
    damping_mismatch_prior_sigma_per_s : float
        Prior 1 sigma of each of c and s (and c4, s4), 1/s.
    drift_prior_sigma_deg_per_h : float
        Prior 1 sigma of D, deg/h.
    harmonic4 : bool
        Add a 4-theta harmonic (c4, s4) to the bias model.
    estimate_bryan_factor_error : bool
        Add epsilon, the relative error of k in the pattern angle (for logs
        without ``pattern_angle_deg`` and an uncertain k). Nonlinear.
    bryan_factor_error_prior_sigma : float
        Prior 1 sigma of epsilon.
    lock_in_window_s : float
        Block length of the gyro-rate average of the lock-in flag, s.
    lock_in_margin : float
        A sample is flagged when |block gyro rate| < margin * Delta_hat / (2k).
    """

    readout_noise_deg: float | None = None
    table_noise_deg: float = 0.0
    angle_random_walk_deg_per_rt_h: float = 0.01
    damping_mismatch_walk_per_s_per_rt_h: float = 1e-4
    drift_walk_deg_per_h_per_rt_h: float = 0.1
    angle_prior_sigma_deg: float = 360.0
    damping_mismatch_prior_sigma_per_s: float = 0.1
    drift_prior_sigma_deg_per_h: float = 360.0
    harmonic4: bool = False
    estimate_bryan_factor_error: bool = False
    bryan_factor_error_prior_sigma: float = 0.01
    lock_in_window_s: float = 0.5
    lock_in_margin: float = 1.0

    def __post_init__(self):
        for name, value in asdict(self).items():
            if isinstance(value, bool) or value is None:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise InputError(f"EKF setting {name} must be a finite number >= 0, got {value!r}")
        if self.readout_noise_deg is not None and not self.readout_noise_deg > 0:
            raise InputError(f"EKF setting readout_noise_deg must be positive, got {self.readout_noise_deg}")
        for name in (
            "angle_prior_sigma_deg",
            "damping_mismatch_prior_sigma_per_s",
            "drift_prior_sigma_deg_per_h",
            "lock_in_window_s",
        ):
            if not getattr(self, name) > 0:
                raise InputError(f"EKF setting {name} must be positive, got {getattr(self, name)}")

    @classmethod
    def from_pairs(cls, pairs) -> "EkfSettings":
        """Settings from ``KEY=VALUE`` strings (the command line's ``--ekf``), user units.

        Booleans take true/false (or 1/0, yes/no); every other knob a number.
        """
        import dataclasses

        fields = {f.name: f for f in dataclasses.fields(cls)}
        changes = {}
        for pair in pairs:
            key, sep, text = str(pair).partition("=")
            key, text = key.strip(), text.strip()
            if not sep or key not in fields:
                raise InputError(f"--ekf {pair!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
            if isinstance(fields[key].default, bool):
                if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise InputError(f"--ekf {key}: expected true or false, got {text!r}")
                changes[key] = text.lower() in ("true", "1", "yes")
                continue
            try:
                changes[key] = float(text)
            except ValueError:
                raise InputError(f"--ekf {key}: {text!r} is not a number") from None
        return cls(**changes)

    def replace(self, **changes) -> "EkfSettings":
        """A copy with some knobs changed."""
        import dataclasses

        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class EkfModel:
    """What the filter assumes about the gyro (not the simulator's truth), SI.

    Build it with :meth:`from_settings`.

    Attributes
    ----------
    bryan_factor : float
        k assumed by the filter.
    readout_noise : float
        sigma_r, rad.
    table_noise : float
        sigma_T, rad.
    arw_psd, cs_psd, drift_psd : float
        White-noise PSDs of the rates of e (rad^2/s), of c, s (1/s^2/s) and
        of D (rad^2/s^3).
    prior_sigma : ndarray, shape (n,)
        Prior 1 sigma of each state, SI.
    harmonic4, bryan_factor_error : bool
        Optional states present.
    lock_in_window, lock_in_margin : float
        Lock-in flag (s; dimensionless).
    theta_origin : float
        Pattern angle about which epsilon scales, rad (the first sample's).
    """

    bryan_factor: float
    readout_noise: float
    table_noise: float
    arw_psd: float
    cs_psd: float
    drift_psd: float
    prior_sigma: tuple
    harmonic4: bool = False
    bryan_factor_error: bool = False
    lock_in_window: float = 0.5
    lock_in_margin: float = 1.0
    theta_origin: float = 0.0

    @classmethod
    def from_settings(
        cls, settings: EkfSettings, *, bryan_factor: float, readout_noise: float, theta_origin: float = 0.0
    ) -> "EkfModel":
        """The model for ``settings``, a Bryan factor and a readout noise (rad)."""
        if not 0.0 < bryan_factor <= 1.0:
            raise InputError(f"Bryan factor must lie in (0, 1], got {bryan_factor}")
        if not readout_noise > 0:
            raise InputError(f"readout noise must be positive, got {readout_noise}")
        prior = [
            settings.angle_prior_sigma_deg * DEG,
            settings.damping_mismatch_prior_sigma_per_s,
            settings.damping_mismatch_prior_sigma_per_s,
            settings.drift_prior_sigma_deg_per_h * DEG_PER_H,
        ]
        if settings.harmonic4:
            prior += [settings.damping_mismatch_prior_sigma_per_s] * 2
        if settings.estimate_bryan_factor_error:
            prior.append(settings.bryan_factor_error_prior_sigma or 1e-12)
        return cls(
            bryan_factor=float(bryan_factor),
            readout_noise=float(readout_noise),
            table_noise=settings.table_noise_deg * DEG,
            arw_psd=(settings.angle_random_walk_deg_per_rt_h * DEG_PER_RT_H) ** 2,
            cs_psd=(settings.damping_mismatch_walk_per_s_per_rt_h * PER_S_PER_RT_H) ** 2,
            drift_psd=(settings.drift_walk_deg_per_h_per_rt_h * DEG_PER_H_PER_RT_H) ** 2,
            prior_sigma=tuple(float(p) for p in prior),
            harmonic4=settings.harmonic4,
            bryan_factor_error=settings.estimate_bryan_factor_error,
            lock_in_window=settings.lock_in_window_s,
            lock_in_margin=settings.lock_in_margin,
            theta_origin=float(theta_origin),
        )

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        names = ["angle_error", "damping_mismatch_cos", "damping_mismatch_sin", "drift"]
        if self.harmonic4:
            names += ["harmonic4_cos", "harmonic4_sin"]
        if self.bryan_factor_error:
            names.append("bryan_factor_error")
        return tuple(names)

    @property
    def dim(self) -> int:
        """Number of states n."""
        return len(self.state_names)

    @property
    def measurement_variance(self) -> float:
        """R = sigma_r^2 + sigma_T^2, rad^2."""
        return self.readout_noise**2 + self.table_noise**2

    def initial_covariance(self) -> np.ndarray:
        """P_0 = diag(prior_sigma^2), shape (n, n)."""
        return np.diag(np.asarray(self.prior_sigma) ** 2)

    def packed(self) -> np.ndarray:
        """Model constants as the float vector of the compiled kernels."""
        return np.array(
            [
                self.bryan_factor,
                self.measurement_variance,
                self.arw_psd,
                self.cs_psd,
                self.drift_psd,
                self.bryan_factor * self.readout_noise,
                float(self.harmonic4),
                float(self.bryan_factor_error),
                self.theta_origin,
                self.lock_in_window,
                self.lock_in_margin,
            ]
        )


# --- per-step mathematics (compiled; callable from Python too) ---------------
@njit(cache=True)
def _sinc_and_derivative(h):
    """Sinc h = sin h / h and its derivative, series below |h| = 1e-4."""
    if abs(h) < 1e-4:
        h2 = h * h
        return 1.0 - h2 / 6.0, -h / 3.0 + h * h2 / 30.0
    s = math.sin(h)
    return s / h, (h * math.cos(h) - s) / (h * h)


@njit(cache=True)
def _bias_integrals(phi0, phi1, dt):
    """Integrals of sin and cos of a phase linear in time, and their partials.

    Returns (I_s, I_c, dIs_dm, dIs_dh, dIc_dm, dIc_dh), where m and h are the
    mean and half-difference of the two phases.
    """
    m = 0.5 * (phi0 + phi1)
    h = 0.5 * (phi1 - phi0)
    sc, dsc = _sinc_and_derivative(h)
    sm = math.sin(m)
    cm = math.cos(m)
    return (dt * sm * sc, dt * cm * sc, dt * cm * sc, dt * sm * dsc, -dt * sm * sc, dt * cm * dsc)


@njit(cache=True)
def _process(x, dt, theta0, theta1, p, F, G):
    """State transition x -> f(x), its Jacobian F and the input Jacobian G.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State before the step.
    dt : float
        Step length, s.
    theta0, theta1 : float
        Measured pattern angle at both ends, rad.
    p : ndarray
        :meth:`EkfModel.packed`.
    F : ndarray, shape (n, n)
        Written: d f / d x.
    G : ndarray, shape (2,)
        Written: d f_0 / d(theta0, theta1).

    Returns
    -------
    ndarray, shape (n,)
        f(x).
    """
    n = x.shape[0]
    k = p[0]
    h4 = p[6] > 0.5
    has_eps = p[7] > 0.5
    origin = p[8]
    eps = x[n - 1] if has_eps else 0.0
    g = 1.0 + eps
    a0 = origin + g * (theta0 - origin)
    a1 = origin + g * (theta1 - origin)
    dm_deps = theta0 + theta1 - 2.0 * origin  # d(phi mean)/d eps for phi = 2 theta
    dh_deps = theta1 - theta0  # d(phi half-difference)/d eps
    c = x[1]
    s = x[2]
    Is, Ic, dIs_dm, dIs_dh, dIc_dm, dIc_dh = _bias_integrals(2.0 * a0, 2.0 * a1, dt)
    w = -0.5 / k
    bias = c * Is - s * Ic
    d_dm = c * dIs_dm - s * dIc_dm
    d_dh = c * dIs_dh - s * dIc_dh
    for i in range(n):
        for j in range(n):
            F[i, j] = 1.0 if i == j else 0.0
    F[0, 1] = w * Is
    F[0, 2] = -w * Ic
    F[0, 3] = dt
    # chain rule, phase phi = 2 a (harmonic 2) and 4 a (harmonic 4): dm/d theta_j = mult*g/2 ...
    dfd_eps = d_dm * dm_deps + d_dh * dh_deps
    g0 = d_dm * g - d_dh * g  # d/d theta0 of bias: dm/dtheta0 = g, dh/dtheta0 = -g
    g1 = d_dm * g + d_dh * g
    if h4:
        c4 = x[4]
        s4 = x[5]
        Js, Jc, dJs_dm, dJs_dh, dJc_dm, dJc_dh = _bias_integrals(4.0 * a0, 4.0 * a1, dt)
        bias += c4 * Js - s4 * Jc
        e_dm = c4 * dJs_dm - s4 * dJc_dm
        e_dh = c4 * dJs_dh - s4 * dJc_dh
        F[0, 4] = w * Js
        F[0, 5] = -w * Jc
        dfd_eps += 2.0 * (e_dm * dm_deps + e_dh * dh_deps)
        g0 += 2.0 * (e_dm * g - e_dh * g)
        g1 += 2.0 * (e_dm * g + e_dh * g)
    if has_eps:
        F[0, n - 1] = w * dfd_eps
    G[0] = w * g0
    G[1] = w * g1
    out = x.copy()
    out[0] = x[0] + w * bias + x[3] * dt
    return out


@njit(cache=True)
def _process_noise(dt, G, p, n, Q):
    """Q of one step (see module notes), written into ``Q`` (n, n)."""
    for i in range(n):
        for j in range(n):
            Q[i, j] = 0.0
    sig_th2 = p[5] * p[5]
    # a pattern-angle sample error enters two consecutive steps (as theta1, then theta0): its
    # accumulated effect on e is (G0 + G1) d theta, the random-walk rate of this input noise
    gs = G[0] + G[1]
    Q[0, 0] = p[2] * dt + sig_th2 * gs * gs
    Q[1, 1] = p[3] * dt
    Q[2, 2] = p[3] * dt
    Q[3, 3] = p[4] * dt
    if p[6] > 0.5:
        Q[4, 4] = p[3] * dt
        Q[5, 5] = p[3] * dt


def process(x: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel) -> np.ndarray:
    """The process function f(x) of one step (module notes), shape (n,)."""
    n = model.dim
    return _process(
        np.asarray(x, float), float(dt), float(theta0), float(theta1), model.packed(), np.empty((n, n)), np.empty(2)
    )


def process_jacobian(
    x: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel
) -> tuple[np.ndarray, np.ndarray]:
    """F = df/dx, shape (n, n), and G = df_0/d(theta0, theta1), shape (2,)."""
    n = model.dim
    F = np.empty((n, n))
    G = np.empty(2)
    _process(np.asarray(x, float), float(dt), float(theta0), float(theta1), model.packed(), F, G)
    return F, G


def process_noise(x: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel) -> np.ndarray:
    """Q of one step, shape (n, n) (state-dependent through the input-noise term)."""
    n = model.dim
    F, G = process_jacobian(x, dt=dt, theta0=theta0, theta1=theta1, model=model)
    Q = np.empty((n, n))
    _process_noise(float(dt), G, model.packed(), n, Q)
    return Q


def measurement_jacobian(x: np.ndarray) -> np.ndarray:
    """H = dh/dx for z = alpha_g - alpha_T = e + v, shape (1, n)."""
    H = np.zeros((1, np.asarray(x).shape[0]))
    H[0, 0] = 1.0
    return H


def measurement_function(x: np.ndarray) -> np.ndarray:
    """h(x) = [e], shape (1,)."""
    return np.asarray(x, float)[:1].copy()


def predict(
    x: np.ndarray, P: np.ndarray, *, dt: float, theta0: float, theta1: float, model: EkfModel
) -> tuple[np.ndarray, np.ndarray]:
    """One EKF prediction, pure numpy: x = f(x), P = F P F^T + Q.

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    dt : float
        Step, s.
    theta0, theta1 : float
        Measured pattern angle at the start and end of the step, rad.
    model : EkfModel

    Returns
    -------
    x, P : ndarray
        Prior at the end of the step.
    """
    F, _ = process_jacobian(x, dt=dt, theta0=theta0, theta1=theta1, model=model)
    Q = process_noise(x, dt=dt, theta0=theta0, theta1=theta1, model=model)
    x1 = process(x, dt=dt, theta0=theta0, theta1=theta1, model=model)
    return x1, F @ P @ F.T + Q


def update(x: np.ndarray, P: np.ndarray, z: float, model: EkfModel) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One measurement update, Joseph form, pure numpy.

    Parameters
    ----------
    x : ndarray, shape (n,)
    P : ndarray, shape (n, n)
    z : float
        alpha_g - alpha_T, rad.
    model : EkfModel

    Returns
    -------
    x, P : ndarray
        Posterior.
    y, S : float
        Innovation (rad) and its variance (rad^2).

    Notes
    -----
    .. math:: K = P H^T S^{-1},\\; P^+ = (I - K H) P (I - K H)^T + K R K^T

    The Joseph form keeps P symmetric and positive even with the 1e7 ratio
    between the prior angle variance and R at the first update.
    """
    H = measurement_jacobian(x)
    R = model.measurement_variance
    PHT = P @ H.T
    S = float((H @ PHT)[0, 0] + R)
    K = PHT[:, 0] / S
    y = float(z - x[0])
    x1 = x + K * y
    IKH = np.eye(x.shape[0]) - np.outer(K, H[0])
    P1 = IKH @ P @ IKH.T + R * np.outer(K, K)
    return x1, P1, y, S


# --- the compiled whole-log kernel -----------------------------------------------
@njit(cache=True)
def _run_kernel(
    t,
    theta,
    gyro,
    z,
    p,
    x,
    P,
    carry,
    store_full,
    xs,
    Pd,
    Ps_post,
    xs_prior,
    Ps_prior,
    Fs,
    Qs,
    innov,
    innov_var,
    lock,
    updated,
):
    """Filter a chunk of samples; ``x``, ``P`` and ``carry`` are updated in place.

    carry = [t_prev, theta_prev, block_t0, block_angle0, block_rate, started].
    """
    N = t.shape[0]
    n = x.shape[0]
    F = np.empty((n, n))
    Q = np.empty((n, n))
    G = np.empty(2)
    Pn = np.empty((n, n))
    tmp = np.empty((n, n))
    K = np.empty(n)
    R = p[1]
    k = p[0]
    window = p[9]
    margin = p[10]
    for i in range(N):
        if carry[5] > 0.5:
            dt = t[i] - carry[0]
            xn = _process(x, dt, carry[1], theta[i], p, F, G)
            _process_noise(dt, G, p, n, Q)
            # P = F P F^T + Q
            for a in range(n):
                for b in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += F[a, c] * P[c, b]
                    tmp[a, b] = acc
            for a in range(n):
                for b in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += tmp[a, c] * F[b, c]
                    Pn[a, b] = acc + Q[a, b]
            for a in range(n):
                x[a] = xn[a]
                for b in range(n):
                    P[a, b] = Pn[a, b]
        else:
            carry[5] = 1.0
            carry[2] = t[i]
            carry[3] = gyro[i]
            carry[4] = np.nan
            for a in range(n):
                for b in range(n):
                    F[a, b] = 1.0 if a == b else 0.0
                    Q[a, b] = 0.0
        if store_full:
            for a in range(n):
                xs_prior[i, a] = x[a]
                for b in range(n):
                    Ps_prior[i, a, b] = P[a, b]
                    Fs[i, a, b] = F[a, b]
                    Qs[i, a, b] = Q[a, b]
        if not math.isnan(z[i]):
            S = P[0, 0] + R
            for a in range(n):
                K[a] = P[a, 0] / S
            y = z[i] - x[0]
            for a in range(n):
                x[a] += K[a] * y
            # Joseph form: (I - K H) P (I - K H)^T + K R K^T, with H = e_0^T
            for a in range(n):
                for b in range(n):
                    tmp[a, b] = P[a, b] - K[a] * P[0, b]
            for a in range(n):
                for b in range(n):
                    Pn[a, b] = tmp[a, b] - tmp[a, 0] * K[b] + K[a] * R * K[b]
            for a in range(n):
                for b in range(n):
                    P[a, b] = Pn[a, b]
            innov[i] = y
            innov_var[i] = S
            updated[i] = True
        else:
            innov[i] = np.nan
            innov_var[i] = np.nan
            updated[i] = False
        # lock-in flag: block-averaged gyro rate against the estimated lock-in rate
        if t[i] - carry[2] >= window:
            carry[4] = (gyro[i] - carry[3]) / (t[i] - carry[2])
            carry[2] = t[i]
            carry[3] = gyro[i]
        lock_rate = margin * math.sqrt(x[1] * x[1] + x[2] * x[2]) / (2.0 * k)
        lock[i] = (not math.isnan(carry[4])) and abs(carry[4]) < lock_rate
        for a in range(n):
            xs[i, a] = x[a]
            Pd[i, a] = P[a, a]
        if store_full:
            for a in range(n):
                for b in range(n):
                    Ps_post[i, a, b] = P[a, b]
        carry[0] = t[i]
        carry[1] = theta[i]


# --- filter state and results -----------------------------------------------------
@dataclass(frozen=True, eq=False)
class FilterState:
    """Everything the filter carries from one sample to the next.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Posterior state at ``time`` (SI).
    P : ndarray, shape (n, n)
        Its covariance.
    carry : ndarray, shape (6,)
        Previous time (s), previous pattern angle (rad), lock-in block start
        time and gyro angle, block gyro rate (rad/s), started flag.
    """

    x: np.ndarray
    P: np.ndarray
    carry: np.ndarray

    @property
    def time(self) -> float:
        """Time of the last sample, s (NaN before the first)."""
        return float(self.carry[0]) if self.carry[5] > 0.5 else float("nan")


def initial_state(model: EkfModel, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> FilterState:
    """The prior: x0 (default zeros) and P0 (default :meth:`EkfModel.initial_covariance`).

    A saved calibration enters here as a prior (issue 6): pass its state
    estimate and full covariance.
    """
    n = model.dim
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
    P = model.initial_covariance() if P0 is None else np.array(P0, dtype=float)
    if x.shape != (n,) or P.shape != (n, n):
        raise InputError(f"prior must have shapes ({n},) and ({n}, {n}), got {x.shape} and {P.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        raise InputError("prior must be finite")
    return FilterState(x=x, P=P, carry=np.array([np.nan, np.nan, np.nan, np.nan, np.nan, 0.0]))


@dataclass(frozen=True, eq=False)
class FilterRun:
    """Filter output over a run, SI units; arrays indexed by sample.

    Attributes
    ----------
    time, gyro_angle, pattern_angle : ndarray, shape (N,)
        Inputs, s and rad.
    x : ndarray, shape (N, n)
        Posterior states.
    variance : ndarray, shape (N, n)
        Diagonal of the posterior covariance.
    innovation, innovation_variance : ndarray, shape (N,)
        y (rad) and S (rad^2) where updated, NaN elsewhere.
    updated, lock_in : ndarray of bool, shape (N,)
        Measurement update applied; lock-in flag.
    model : EkfModel
    final_state : FilterState
        State after the last sample, to continue (streaming).
    P, x_prior, P_prior, F, Q : ndarray or None
        Full posterior covariances (N, n, n), priors and transition matrices,
        when kept for smoothing or checking.
    """

    time: np.ndarray
    gyro_angle: np.ndarray
    pattern_angle: np.ndarray
    x: np.ndarray
    variance: np.ndarray
    innovation: np.ndarray
    innovation_variance: np.ndarray
    updated: np.ndarray
    lock_in: np.ndarray
    model: EkfModel
    final_state: FilterState
    P: np.ndarray | None = None
    x_prior: np.ndarray | None = None
    P_prior: np.ndarray | None = None
    F: np.ndarray | None = None
    Q: np.ndarray | None = None

    @property
    def normalized_innovation(self) -> np.ndarray:
        """Y / sqrt(S), dimensionless, NaN where not updated."""
        return self.innovation / np.sqrt(self.innovation_variance)

    @property
    def corrected_angle(self) -> np.ndarray:
        """alpha_g - e_hat, rad."""
        return self.gyro_angle - self.x[:, 0]

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """1 sigma of corrected minus true case angle, rad (module notes)."""
        R = self.model.measurement_variance
        var = np.where(self.updated, R - self.variance[:, 0], R + self.variance[:, 0])
        return np.sqrt(np.maximum(var, 0.0))


def _check_inputs(time, gyro, theta, table):
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (time, gyro, theta, table)]
    n = arrays[0].shape[0]
    if any(a.ndim != 1 or a.shape[0] != n for a in arrays):
        raise InputError("time, gyro angle, pattern angle and table angle must be 1-D arrays of one length")
    for name, a in zip(("time", "gyro angle", "pattern angle"), arrays[:3]):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name} must be finite at every sample (row {int(np.argmax(~np.isfinite(a))) + 1})")
    if n > 1 and not np.all(np.diff(arrays[0]) > 0):
        raise InputError("time must be strictly increasing")
    return arrays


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
) -> FilterRun:
    """Run the EKF over samples (a whole log or one chunk of a stream).

    Parameters
    ----------
    model : EkfModel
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
        :func:`rts_smooth`; memory N n^2).
    backend : {"compiled", "filterpy", "numpy"}
        The numba kernel, filterpy's ``ExtendedKalmanFilter`` (reference) or
        the pure :func:`predict` / :func:`update`.

    Returns
    -------
    FilterRun
    """
    t, gyro, theta, table = _check_inputs(time, gyro_angle, pattern_angle, table_angle)
    state = state or initial_state(model)
    if backend == "compiled":
        return _run_compiled(model, t, gyro, theta, table, state, keep_full)
    if backend in ("filterpy", "numpy"):
        return _run_python(model, t, gyro, theta, table, state, backend)
    raise InputError(f"backend must be 'compiled', 'filterpy' or 'numpy', got {backend!r}")


def _run_compiled(model, t, gyro, theta, table, state, keep_full):
    N = t.shape[0]
    n = model.dim
    x = state.x.copy()
    P = state.P.copy()
    carry = state.carry.copy()
    full = (N, n, n) if keep_full else (0, n, n)
    xs = np.empty((N, n))
    Pd = np.empty((N, n))
    Ps = np.empty(full)
    xs_prior = np.empty((N if keep_full else 0, n))
    Ps_prior = np.empty(full)
    Fs = np.empty(full)
    Qs = np.empty(full)
    innov = np.empty(N)
    innov_var = np.empty(N)
    lock = np.empty(N, dtype=np.bool_)
    updated = np.empty(N, dtype=np.bool_)
    z = gyro - table
    _run_kernel(
        t,
        theta,
        gyro,
        z,
        model.packed(),
        x,
        P,
        carry,
        keep_full,
        xs,
        Pd,
        Ps,
        xs_prior,
        Ps_prior,
        Fs,
        Qs,
        innov,
        innov_var,
        lock,
        updated,
    )
    return FilterRun(
        time=t,
        gyro_angle=gyro,
        pattern_angle=theta,
        x=xs,
        variance=Pd,
        innovation=innov,
        innovation_variance=innov_var,
        updated=updated,
        lock_in=lock,
        model=model,
        final_state=FilterState(x=x, P=P, carry=carry),
        P=Ps if keep_full else None,
        x_prior=xs_prior if keep_full else None,
        P_prior=Ps_prior if keep_full else None,
        F=Fs if keep_full else None,
        Q=Qs if keep_full else None,
    )


class ReferenceEkf:
    """The reference implementation on filterpy's ``ExtendedKalmanFilter``.

    Only used to check the fast path: ``predict()`` then ``update()`` per
    sample (never ``predict_update``), with the nonlinear state transition
    supplied by overriding ``predict_x``.
    """

    def __init__(self, model: EkfModel, state: FilterState):
        from filterpy.kalman import ExtendedKalmanFilter

        outer = self

        class _Ekf(ExtendedKalmanFilter):
            def predict_x(self, u=0):  # noqa: D401 - filterpy hook
                self.x = outer._f(self.x)

        self.model = model
        self.packed = model.packed()
        n = model.dim
        self.ekf = _Ekf(dim_x=n, dim_z=1)
        self.ekf.x = state.x.copy()
        self.ekf.P = state.P.copy()
        self.ekf.R = np.array([[model.measurement_variance]])
        self._step = None

    def _f(self, x):
        dt, th0, th1 = self._step
        n = self.model.dim
        return _process(np.asarray(x, float), dt, th0, th1, self.packed, np.empty((n, n)), np.empty(2))

    def predict(self, dt: float, theta0: float, theta1: float) -> None:
        """Set F and Q at the current estimate, then filterpy's ``predict()``."""
        n = self.model.dim
        F = np.empty((n, n))
        G = np.empty(2)
        _process(self.ekf.x, dt, theta0, theta1, self.packed, F, G)
        Q = np.empty((n, n))
        _process_noise(dt, G, self.packed, n, Q)
        self.ekf.F = F
        self.ekf.Q = Q
        self._step = (dt, theta0, theta1)
        self.ekf.predict()

    def update(self, z: float) -> tuple[float, float]:
        """Filterpy's ``update()``; returns (y, S)."""
        self.ekf.update(np.array([z]), measurement_jacobian, measurement_function)
        return float(self.ekf.y[0]), float(self.ekf.S[0, 0])


def _run_python(model, t, gyro, theta, table, state, backend):
    N = t.shape[0]
    n = model.dim
    xs = np.empty((N, n))
    Ps = np.empty((N, n, n))
    innov = np.full(N, np.nan)
    innov_var = np.full(N, np.nan)
    updated = np.zeros(N, dtype=bool)
    carry = state.carry.copy()
    x, P = state.x.copy(), state.P.copy()
    ref = ReferenceEkf(model, state) if backend == "filterpy" else None
    for i in range(N):
        if carry[5] > 0.5:
            dt = t[i] - carry[0]
            if ref is not None:
                ref.predict(dt, carry[1], theta[i])
            else:
                x, P = predict(x, P, dt=dt, theta0=carry[1], theta1=theta[i], model=model)
        else:
            carry[5] = 1.0
        z = gyro[i] - table[i]
        if np.isfinite(z):
            if ref is not None:
                innov[i], innov_var[i] = ref.update(z)
            else:
                x, P, innov[i], innov_var[i] = update(x, P, z, model)
            updated[i] = True
        if ref is not None:
            x, P = ref.ekf.x.copy(), ref.ekf.P.copy()
        xs[i] = x
        Ps[i] = P
        carry[0], carry[1] = t[i], theta[i]
    # the lock-in flag is bookkeeping, not filtering: take it from the compiled kernel
    lock = _run_compiled(model, t, gyro, theta, table, state, False).lock_in
    return FilterRun(
        time=t,
        gyro_angle=gyro,
        pattern_angle=theta,
        x=xs,
        variance=np.einsum("nii->ni", Ps).copy(),
        innovation=innov,
        innovation_variance=innov_var,
        updated=updated,
        lock_in=lock,
        model=model,
        final_state=FilterState(x=x, P=P, carry=carry),
        P=Ps,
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
    """

    corrected_angle: float
    corrected_angle_sigma: float
    x: np.ndarray
    variance: np.ndarray
    innovation: float
    innovation_variance: float
    lock_in: bool


def step(
    state: FilterState,
    model: EkfModel,
    *,
    time: float,
    gyro_angle: float,
    pattern_angle: float,
    table_angle: float = float("nan"),
) -> tuple[FilterState, StepOutput]:
    """One online sample: predict to ``time``, update if ``table_angle`` is finite.

    Runs the same compiled kernel as :func:`run_filter` on one sample, so a
    sample-by-sample run reproduces a whole-log run exactly.

    Parameters
    ----------
    state : FilterState
        From :func:`initial_state` or the previous step.
    model : EkfModel
    time : float
        s, later than the previous sample's.
    gyro_angle, pattern_angle : float
        alpha_g and theta, rad.
    table_angle : float
        alpha_T, rad; NaN for no reference.

    Returns
    -------
    (FilterState, StepOutput)
    """
    if state.carry[5] > 0.5 and not time > state.carry[0]:
        raise InputError(f"time must increase: {time} after {state.carry[0]}")
    run = run_filter(
        model,
        time=np.array([time]),
        gyro_angle=np.array([gyro_angle]),
        pattern_angle=np.array([pattern_angle]),
        table_angle=np.array([table_angle]),
        state=state,
    )
    out = StepOutput(
        corrected_angle=float(run.corrected_angle[0]),
        corrected_angle_sigma=float(run.corrected_angle_sigma[0]),
        x=run.x[0].copy(),
        variance=run.variance[0].copy(),
        innovation=float(run.innovation[0]),
        innovation_variance=float(run.innovation_variance[0]),
        lock_in=bool(run.lock_in[0]),
    )
    return run.final_state, out


# --- smoother --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SmoothedRun:
    """RTS-smoothed states, SI.

    Attributes
    ----------
    x : ndarray, shape (N, n)
    P : ndarray, shape (N, n, n)
    """

    x: np.ndarray
    P: np.ndarray

    @property
    def variance(self) -> np.ndarray:
        return np.einsum("nii->ni", self.P).copy()


def rts_smooth(run: FilterRun) -> SmoothedRun:
    """Rauch-Tung-Striebel smoother over a filter run kept with ``keep_full=True``.

    Notes
    -----
    .. math::

        C_k = P_k^+ F_{k+1}^T (P_{k+1}^-)^{-1},\\quad
        x_k^s = x_k^+ + C_k (x_{k+1}^s - x_{k+1}^-),\\quad
        P_k^s = P_k^+ + C_k (P_{k+1}^s - P_{k+1}^-) C_k^T

    (Bar-Shalom et al. 2001, 8.6). The model is linear in the state unless
    epsilon is estimated, so this is the exact smoother of the linearised
    model. Offline only: it needs all N covariances in memory.
    """
    if run.P is None or run.P_prior is None:
        raise InputError("rts_smooth needs a filter run with keep_full=True")
    return _rts(run.x, run.P, run.x_prior, run.P_prior, run.F)


def _rts(xs, Ps, xp, Pp, Fs):
    N = xs.shape[0]
    x = xs.copy()
    P = Ps.copy()
    for k in range(N - 2, -1, -1):
        C = np.linalg.solve(Pp[k + 1].T, (Ps[k] @ Fs[k + 1].T).T).T
        x[k] = xs[k] + C @ (x[k + 1] - xp[k + 1])
        Pk = Ps[k] + C @ (P[k + 1] - Pp[k + 1]) @ C.T
        P[k] = 0.5 * (Pk + Pk.T)
    return SmoothedRun(x=x, P=P)


# --- readout noise -----------------------------------------------------------------------
def estimate_readout_noise(gyro_angle: np.ndarray) -> float:
    """Readout white-noise sigma from the log itself, rad.

    Notes
    -----
    Second differences of alpha_g cancel the smooth true angle and leave
    v_{i+1} - 2 v_i + v_{i-1}, of variance 6 sigma^2. A first robust estimate
    sigma_0 = 1.4826 MAD(Delta^2 alpha_g) / sqrt(6) sets a 5-sigma clip (rate
    steps and glitches), then the RMS of the kept differences gives
    sigma = RMS / sqrt(6), which is about twice as efficient as the MAD
    (relative standard error about 1.6/sqrt(N)). Exact for uniform sampling
    and white noise; quantisation adds its LSB^2/12 to sigma^2, which is what
    the filter should use anyway.
    """
    a = np.asarray(gyro_angle, float)
    if a.size < 10:
        raise InputError("need at least 10 samples to estimate the readout noise")
    d2 = np.diff(a, 2)
    mad = np.median(np.abs(d2 - np.median(d2)))
    sigma0 = 1.4826 * mad / math.sqrt(6.0)
    keep = np.abs(d2) <= 5.0 * math.sqrt(6.0) * sigma0 if sigma0 > 0 else np.ones(d2.shape, bool)
    sigma = float(np.sqrt(np.mean(d2[keep] ** 2) / 6.0))
    if not sigma > 0:
        raise InputError(
            "the gyro angle has no measurable noise: give the readout noise "
            "(EkfSettings.readout_noise_deg; on the command line --ekf readout_noise_deg=SIGMA)"
        )
    return float(sigma)


# --- the log-level API -------------------------------------------------------------------
def _wrap_theta_tau(c: float, s: float) -> tuple[float, float]:
    amp = math.hypot(c, s)
    theta_tau = 0.5 * math.atan2(s, c)
    if theta_tau >= 0.5 * math.pi:
        theta_tau -= math.pi
    return amp, theta_tau


def damping_mismatch_estimate(x: np.ndarray, P: np.ndarray) -> dict:
    """Delta(1/tau) >= 0 (1/s) and theta_tau in [-pi/2, pi/2) (rad) with 1 sigma from (c, s).

    Notes
    -----
    First-order propagation: J_Delta = (c, s)/Delta, J_theta = (-s, c)/(2 Delta^2).
    Below 2 sigma of amplitude theta_tau is undetermined: its sigma is then
    capped at that of a uniform angle, pi/sqrt(12).
    """
    c, s = float(x[1]), float(x[2])
    Pcs = np.asarray(P)[1:3, 1:3]
    amp, th = _wrap_theta_tau(c, s)
    if amp > 0:
        j_amp = np.array([c, s]) / amp
        j_th = np.array([-s, c]) / (2 * amp * amp)
        sig_amp = math.sqrt(max(float(j_amp @ Pcs @ j_amp), 0.0))
        sig_th = math.sqrt(max(float(j_th @ Pcs @ j_th), 0.0))
    else:
        sig_amp = math.sqrt(max(float(np.max(np.linalg.eigvalsh(Pcs))), 0.0))
        sig_th = math.inf
    cap = math.pi / math.sqrt(12.0)
    return {
        "damping_mismatch": amp,
        "damping_mismatch_sigma": sig_amp,
        "theta_tau": th,
        "theta_tau_sigma": min(sig_th, cap),
        "theta_tau_determined": amp > 2 * sig_amp,
    }


@dataclass(frozen=True, eq=False)
class EkfCorrection:
    """The EKF correction of a turntable log (what ``cvgnav correct --method ekf`` writes).

    Attributes
    ----------
    run : FilterRun
        The filter pass.
    smoothed : SmoothedRun or None
        The RTS pass, when asked for; the outputs then use it.
    settings : EkfSettings
        The knobs used (readout noise filled in when estimated).
    readout_noise_estimated : bool
    pattern_angle_logged : bool
        theta from ``pattern_angle_deg`` (else -k alpha_g, theta_0 = 0).
    warnings : tuple of str
    """

    run: FilterRun
    smoothed: SmoothedRun | None
    settings: EkfSettings
    readout_noise_estimated: bool
    pattern_angle_logged: bool
    warnings: tuple = field(default_factory=tuple)

    @property
    def model(self) -> EkfModel:
        return self.run.model

    @property
    def states(self) -> np.ndarray:
        """State estimates used for the output, shape (N, n)."""
        return self.smoothed.x if self.smoothed is not None else self.run.x

    @property
    def state_variance(self) -> np.ndarray:
        return self.smoothed.variance if self.smoothed is not None else self.run.variance

    @property
    def final_covariance(self) -> np.ndarray:
        """Full covariance of the estimate reported in the summary (last filtered or first smoothed... see summary)."""
        if self.smoothed is not None:
            return self.smoothed.P[-1]
        return self.run.final_state.P

    @property
    def corrected_angle(self) -> np.ndarray:
        """alpha_g - e_hat, rad."""
        return self.run.gyro_angle - self.states[:, 0]

    @property
    def corrected_angle_sigma(self) -> np.ndarray:
        """1 sigma of corrected minus true angle, rad (module notes)."""
        R = self.model.measurement_variance
        v = self.state_variance[:, 0]
        var = np.where(self.run.updated, R - v, R + v)
        return np.sqrt(np.maximum(var, 0.0))

    def to_frame(self) -> pd.DataFrame:
        """Output table: time_s, corrected angle and sigma (deg), states and 1 sigma, innovations, lock-in."""
        names = self.model.state_names
        units = {
            "angle_error": ("angle_error_deg", DEG),
            "drift": ("drift_deg_per_h", DEG_PER_H),
            "damping_mismatch_cos": ("damping_mismatch_cos_per_s", 1.0),
            "damping_mismatch_sin": ("damping_mismatch_sin_per_s", 1.0),
            "harmonic4_cos": ("harmonic4_cos_per_s", 1.0),
            "harmonic4_sin": ("harmonic4_sin_per_s", 1.0),
            "bryan_factor_error": ("bryan_factor_error", 1.0),
        }
        data = {
            "time_s": self.run.time,
            "corrected_angle_deg": self.corrected_angle / DEG,
            "corrected_angle_sigma_deg": self.corrected_angle_sigma / DEG,
        }
        x = self.states
        sd = np.sqrt(np.maximum(self.state_variance, 0.0))
        for j, name in enumerate(names):
            col, scale = units[name]
            data[col] = x[:, j] / scale
            data[col.replace(name, name + "_sigma", 1)] = sd[:, j] / scale
        data["normalized_innovation"] = self.run.normalized_innovation
        data["lock_in"] = self.run.lock_in
        return pd.DataFrame(data)

    def parameter_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) of the parameters at the end of the filter (or smoothed at the start... ) — the calibration.

        For the filter this is the last posterior, which uses the whole log;
        for the smoother the last sample's smoothed estimate equals it.
        """
        return self.run.final_state.x.copy(), self.run.final_state.P.copy()

    def summary(self) -> dict:
        """Flat summary, DESIGN 5.2 keys and units, plus the settings used."""
        x, P = self.parameter_estimate()
        est = damping_mismatch_estimate(x, P)
        k = self.model.bryan_factor
        out = {
            "method": "ekf",
            "damping_mismatch_per_s": est["damping_mismatch"],
            "damping_mismatch_sigma_per_s": est["damping_mismatch_sigma"],
            "theta_tau_deg": est["theta_tau"] / DEG,
            "theta_tau_sigma_deg": est["theta_tau_sigma"] / DEG,
            "theta_tau_reference": "pattern_angle_deg"
            if self.pattern_angle_logged
            else "pattern angle at the first sample",
            "drift_deg_per_h": float(x[3]) / DEG_PER_H,
            "drift_sigma_deg_per_h": math.sqrt(P[3, 3]) / DEG_PER_H,
            "lock_in_rate_deg_s": est["damping_mismatch"] / (2 * k) / DEG,
            "bryan_factor": k,
            "smoothed": self.smoothed is not None,
            "samples": int(self.run.time.size),
            "reference_samples": int(np.count_nonzero(self.run.updated)),
            "lock_in_samples": int(np.count_nonzero(self.run.lock_in)),
            "readout_noise_deg": self.model.readout_noise / DEG,
            "readout_noise_estimated": self.readout_noise_estimated,
        }
        if self.model.harmonic4:
            amp4, th4 = _wrap_theta_tau(float(x[4]), float(x[5]))
            out["harmonic4_per_s"] = amp4
        if self.model.bryan_factor_error:
            out["bryan_factor_error"] = float(x[-1])
            out["bryan_factor_error_sigma"] = math.sqrt(P[-1, -1])
        nis = self.run.normalized_innovation
        nis = nis[np.isfinite(nis)]
        if nis.size:
            out["mean_nis"] = float(np.mean(nis * nis))
        for key, value in asdict(self.settings).items():
            out[f"setting_{key}"] = value
        return out


def filter_warnings(lock_in_samples: int, samples: int, final_state: FilterState) -> list[str]:
    """What a user must be told after a filter pass: lock-in samples, an undetermined theta_tau."""
    warnings = []
    if lock_in_samples:
        warnings.append(
            f"{100 * lock_in_samples / samples:.1f} % of samples are inside the lock-in zone (flagged "
            "in column lock_in); the correction there is not reliable"
        )
    if not damping_mismatch_estimate(final_state.x, final_state.P)["theta_tau_determined"]:
        warnings.append("the damping mismatch is not distinguishable from zero: theta_tau is undetermined")
    return warnings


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
) -> EkfCorrection:
    """Correct arrays (SI) with the EKF; :func:`correct_log` for a :class:`TurntableLog`.

    Parameters
    ----------
    time, gyro_angle, pattern_angle, table_angle : ndarray, shape (N,)
        s, rad, rad, rad (NaN outside reference).
    bryan_factor : float
        k.
    settings : EkfSettings, optional
    smooth : bool
        Add the RTS pass.
    pattern_angle_logged : bool
        Recorded in the summary (what theta_tau is relative to).
    prior : (x0, P0), optional
        A prior state and full covariance (a saved calibration); default the
        settings' diffuse prior.

    Returns
    -------
    EkfCorrection
    """
    settings = settings or EkfSettings()
    t, gyro, theta, table = _check_inputs(time, gyro_angle, pattern_angle, table_angle)
    warnings = []
    estimated = settings.readout_noise_deg is None
    sigma = estimate_readout_noise(gyro) if estimated else settings.readout_noise_deg * DEG
    settings = settings.replace(readout_noise_deg=sigma / DEG)
    model = EkfModel.from_settings(
        settings, bryan_factor=bryan_factor, readout_noise=sigma, theta_origin=float(theta[0])
    )
    n_ref = int(np.count_nonzero(np.isfinite(table)))
    if n_ref == 0 and prior is None:
        raise InputError(
            "the log has no reference samples (table_angle_deg is empty) and no calibration "
            "was given: the EKF has nothing to learn the bias from"
        )
    state = initial_state(model, *(prior if prior is not None else (None, None)))
    run = run_filter(
        model, time=t, gyro_angle=gyro, pattern_angle=theta, table_angle=table, state=state, keep_full=smooth
    )
    smoothed = rts_smooth(run) if smooth else None
    warnings += filter_warnings(int(np.count_nonzero(run.lock_in)), run.lock_in.size, run.final_state)
    return EkfCorrection(
        run=run,
        smoothed=smoothed,
        settings=settings,
        readout_noise_estimated=estimated,
        pattern_angle_logged=pattern_angle_logged,
        warnings=tuple(warnings),
    )


def correct_log(
    log,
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
        Prior state and covariance (a saved calibration, issue 6).

    Returns
    -------
    EkfCorrection
    """
    k = log.bryan_factor(bryan_factor)
    return correct(
        time=log.time,
        gyro_angle=log.gyro_angle,
        pattern_angle=log.pattern_angle(k),
        table_angle=log.table_angle,
        bryan_factor=k,
        settings=settings,
        smooth=smooth,
        pattern_angle_logged=log.has_pattern_angle,
        prior=prior,
    )


def true_states(result, model: EkfModel, *, pattern_angle_logged: bool = True, table_offset: float = 0.0) -> np.ndarray:
    """The filter's states as the simulator knows them, shape (N, n), for NEES.

    Parameters
    ----------
    result : SimulationResult
    model : EkfModel
    pattern_angle_logged : bool
        The filter's theta is the logged (absolute) pattern angle; else it is
        relative to theta_0 and so is theta_tau.
    table_offset : float
        Offset added to the logged table angle, rad (e = ... - offset).

    Notes
    -----
    e = -(theta - theta_0)/k - alpha - offset (readout noise excluded),
    c = Delta(1/tau) cos 2 theta_tau', s = Delta(1/tau) sin 2 theta_tau',
    D = drift, harmonics 0, epsilon = k_true/k_model - 1 when theta is derived
    from the gyro angle, else 0.
    """
    p = result.params
    theta0 = result.pattern_angle[0]
    e = -(result.pattern_angle - theta0) / p.bryan_factor - result.case_angle - table_offset
    th = p.theta_tau if pattern_angle_logged else p.theta_tau - theta0
    cols = [
        e,
        np.full_like(e, p.damping_mismatch * math.cos(2 * th)),
        np.full_like(e, p.damping_mismatch * math.sin(2 * th)),
        np.full_like(e, p.drift),
    ]
    if model.harmonic4:
        cols += [np.zeros_like(e), np.zeros_like(e)]
    if model.bryan_factor_error:
        eps = 0.0 if pattern_angle_logged else p.bryan_factor / model.bryan_factor - 1.0
        cols.append(np.full_like(e, eps))
    return np.column_stack(cols)
