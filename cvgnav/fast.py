r"""Fast-variable model: the two-dimensional pendulum at the carrier, with its electronics.

The resonator (DESIGN 2.2, thesis eqs. 2.11 and 3.6), mass normalised,

.. math::

    \ddot x - 2k\Omega\dot y - \epsilon k\dot\Omega y + d_{xx}\dot x + d_{xy}\dot y
        + (k_{xx} - k'\Omega^2) x + k_{xy} y = f_x \\
    \ddot y + 2k\Omega\dot x + \epsilon k\dot\Omega x + d_{xy}\dot x + d_{yy}\dot y
        + k_{xy} x + (k_{yy} - k'\Omega^2) y = f_y

with d and k of DESIGN 2.2 (``GyroParameters.pendulum_coefficients``: the
4-theta harmonics enter the anisotropy phasors at the true pattern angle,
and a temperature profile moves 1/tau, Delta(1/tau) and theta_tau), the
angular-acceleration term switched by epsilon (``angular_acceleration``) and
the centripetal term by k' (``centripetal_factor``; both off by default). The
gyro's constant drift D (``GyroParameters.drift``) is the averaged model's
pattern precession -k D, carried as the Coriolis coupling 2k (Omega + D) (the
Coriolis force turns any orbit at -k Omega exactly; the centripetal term keeps
Omega): the indicated angle gains D t, a rate mode reads Omega + D
(docs/fast_model.md, "The constant drift").

Electronics, closed in fast variables as a digital controller clocked at
the carrier (one update per reference period T = N h):

* the pickoffs read M (x, y) (``cvgnav.readout.pickoff_matrix``); the readout
  demodulates them against the PLL reference and integrates over one period,
  giving C_x, S_x, C_y, S_y and from them E, Q, theta and the phase error
  delta (the true orbit is demodulated too, for the truth columns);
* the phase-locked loop is a numerically controlled oscillator whose
  frequency is w_0 + K_p delta + integral(K_i delta);
* the amplitude loop applies a force g (v . e) e along the measured pattern
  axis e, in phase with the velocity along it (negative damping of gain g),
  g = K_p e_E + integral(K_i e_E), e_E = (E_ref - E)/E_ref;
* the quadrature loop applies a force u (x . e) n across the pattern, in
  phase with the displacement along it, u / w = -(K_p Q/E + integral(K_i Q/E));
* in rate (force-rebalance) mode a force w_r (v . e) n across the pattern,
  in phase with the velocity, holds the pattern at theta_ref:
  w_r = -2 (K_p (theta - theta_ref) + integral(K_i (theta - theta_ref))).
  Its averaged effect is dtheta/dt = w_r / 2 (the Coriolis force is the same
  force with w_r = -2 k Omega), so the rate reading is w_r / (2k);
* a virtual precession (``virtual``, whole-angle mode) is the same force with
  w_r = 2 Omega_v: the pattern turns at the commanded Omega_v on a stationary case;
* the forcers apply (I + gamma a a^T) f, a = (cos theta_f, sin theta_f), and
  every control force is 1/(1 + g) of the commanded one (actuator gain error g).

The velocity and displacement along e are synthesised from the measured
demodulated components, (x . e) = C_e cos phi_r + S_e sin phi_r, as the
electronics do. These are the forces whose averaged effect ``cvgnav.averaged``
assumes; the tests hold the two models to each other.

Ideal control (``"ideal"``) is exact and applies no force: after each period
the orbit is scaled so that the next period's demodulated energy is E_ref
(the per-period decay ratio is extrapolated from the last two periods, so
E is held to about 1e-12), and a quadrature component is added so that the
next period's demodulated Q is 0. The reported efforts are the rates they
cancel (DESIGN 5.1): -ln(E ratio)/T = 2/tau + Delta(1/tau) cos 2(theta - theta_tau)
and the growth of Q/E per period over T, each at the period's stamp; both
extrapolators start from the closed-form rates at t = 0, also the efforts
logged at t = 0 (docs/monte_carlo.md 5). In open-loop rate mode the
amplitude must act along the drive axis, so ``ideal`` is the PI loop there.

The compiled core is :mod:`cvgnav.fast_kernel`; this module sets a run up and
drives it over blocks of carrier periods with the whole state carried over
(:func:`run`, or :func:`run_blocks` a block at a time), so memory is bounded
by the block, not by the number of cycles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd

from cvgnav import validate
from cvgnav.averaged import ControlLoops, SampleGrid, SampleTimes
from cvgnav.errors import InputError
from cvgnav.fast_kernel import MODES as _MODES
from cvgnav.fast_kernel import N_CARRY as _N_CARRY
from cvgnav.fast_kernel import (  # noqa: F401  (re-exported: this module's interface)
    N_OUT,
    OUTPUT_COLUMNS,
    RATE_CLOSED,
    RATE_OPEN,
    WHOLE_ANGLE,
    force_coefficients,
    integrate,
    resonator_vector,
    step_matrices,
)
from cvgnav.params import GyroParameters
from cvgnav.profiles import Profile
from cvgnav.readout import pendulum_variables, pickoff_matrix, unwrap_pattern_angle


@dataclass(frozen=True)
class FastOptions:
    """Settings of the fast-variable model that the averaged model does not have.

    Parameters
    ----------
    steps_per_cycle : int
        Integration steps (and readout samples) per carrier period, N (8 to 4096).
    pll_bandwidth : float
        Natural frequency of the phase-locked loop, Hz.
    pll_damping : float
        Damping ratio of the PLL, in (0, 10].
    angular_acceleration : bool
        Keep the k dOmega/dt terms of thesis eq. 2.11.
    centripetal_factor : float
        k' of the centripetal term k' Omega^2 of thesis eq. 2.11 (0: dropped), |k'| <= 10.
    mode : {"whole_angle", "rate", "rate_open_loop"}
        Whole-angle (rate-integrating) operation, force rebalance, or the
        open-loop rate mode (drive along the fixed axis theta_ref, node free).
    rate_bandwidth : float
        Natural frequency of the force-rebalance loop, Hz.
    reference_angle : float
        theta_ref: the pattern angle held in rate mode, rad.
    energy : float
        E_ref = a^2 the amplitude loop holds (and the initial energy).
    amplitude_force : {"pattern", "isotropic"}
        Amplitude force g (v . e) e along the pattern (what ``cvgnav.averaged``
        assumes), or g v, a negative damping of both axes, which sustains
        the energy without damping the quadrature-to-energy ratio.
    block_cycles : int
        Carrier periods integrated per compiled call (bounds the memory).

    Notes
    -----
    Every loop is updated once per carrier period, so its bandwidth must be
    small against f_r: :func:`run` refuses a loop whose rate 2 pi B (1 + 2 zeta)
    exceeds a tenth of the update rate.
    """

    steps_per_cycle: int = 64
    pll_bandwidth: float = 50.0
    pll_damping: float = 0.7
    angular_acceleration: bool = False
    centripetal_factor: float = 0.0
    mode: str = "whole_angle"
    rate_bandwidth: float = 20.0
    reference_angle: float = 0.0
    energy: float = 1.0
    amplitude_force: str = "pattern"
    block_cycles: int = 1 << 20

    def __post_init__(self):
        if self.amplitude_force not in ("pattern", "isotropic"):
            raise InputError(f"amplitude_force must be 'pattern' or 'isotropic', got {self.amplitude_force!r}")
        for name, low, high in (("steps_per_cycle", 8, 4096), ("block_cycles", 1, 1 << 24)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise InputError(f"{name} must be an integer from {low} to {high}, got {value!r}")
        if self.mode not in _MODES:
            raise InputError(f"mode must be one of {sorted(_MODES)}, got {self.mode!r}")
        for name, low, high in (
            ("pll_bandwidth", 0.0, 1e6),
            ("pll_damping", 0.0, 10.0),
            ("rate_bandwidth", 0.0, 1e6),
            ("energy", 1e-12, 1e12),
        ):
            if not validate.finite(name, getattr(self, name), high=high) > low:
                raise InputError(f"{name} must be positive, got {getattr(self, name)!r}")
        validate.finite("centripetal_factor", self.centripetal_factor, low=-10.0, high=10.0)
        validate.finite("reference_angle", self.reference_angle, low=-4 * math.pi, high=4 * math.pi)


@dataclass(frozen=True, eq=False)
class FastResult:
    """Output of :func:`run`: readout at the sample times, optional diagnostics.

    Attributes
    ----------
    time : ndarray, shape (M,)
        Sample times, s.
    samples : ndarray, shape (M, 11)
        Readout at the sample times, columns :data:`OUTPUT_COLUMNS`.
    cycle_time : ndarray, shape (C,)
        Centre time of each readout period, s (empty unless recorded).
    cycles : ndarray, shape (C, 11)
        Readout of each period (empty unless recorded).
    trajectory : ndarray, shape (S, 5)
        (t, x, y, vx, vy) of the first S steps (empty unless recorded).
    steps : int
        Integration steps taken.
    """

    time: np.ndarray
    samples: np.ndarray
    cycle_time: np.ndarray
    cycles: np.ndarray
    trajectory: np.ndarray
    steps: int

    def column(self, name: str) -> np.ndarray:
        """One readout column at the sample times.

        Parameters
        ----------
        name : str
            One of :data:`OUTPUT_COLUMNS`.

        Returns
        -------
        ndarray, shape (M,)
        """
        return self.samples[:, OUTPUT_COLUMNS.index(name)]

    def to_frame(self) -> pd.DataFrame:
        """Readout at the sample times as a frame (SI units).

        Returns
        -------
        pandas.DataFrame
            ``time_s`` and :data:`OUTPUT_COLUMNS`.
        """
        frame = pd.DataFrame(self.samples, columns=list(OUTPUT_COLUMNS))
        frame.insert(0, "time_s", self.time)
        return frame


# --- drivers ---------------------------------------------------------------------


def initial_orbit(theta0: float, energy: float, quadrature_ratio: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """State and slow variables of the orbit a cos(wt) e + q sin(wt) n at t = 0.

    Parameters
    ----------
    theta0 : float
        Pattern angle, rad.
    energy : float
        E = a^2 + q^2.
    quadrature_ratio : float
        q / a.
    omega : float
        Carrier angular frequency, rad/s.

    Returns
    -------
    state : ndarray, shape (4,)
        (x, y, vx, vy).
    slow : ndarray, shape (4,)
        (C_x, S_x, C_y, S_y).
    """
    a = math.sqrt(energy / (1.0 + quadrature_ratio**2))
    q = quadrature_ratio * a
    ce, se = math.cos(theta0), math.sin(theta0)
    state = np.array([a * ce, a * se, -q * omega * se, q * omega * ce])
    slow = np.array([a * ce, -q * se, a * se, q * ce])
    return state, slow


def _ideal_rates(params, controls, slow0, e_ref, temperature, virtual_rate) -> tuple[float, float]:
    """The rates the ideal loops cancel at t = 0 (-dE/E, -dQ/E of all else): their seeds and the efforts logged then."""
    from cvgnav.averaged import loop_efforts

    energy, quadrature, _, _, theta, _ = pendulum_variables(slow0[0], slow0[1], slow0[2], slow0[3])
    state = np.array([[theta, energy, quadrature, 0.0, 0.0]])
    vr = None if virtual_rate == 0.0 else np.array([virtual_rate])
    rates = loop_efforts(params, controls, state, np.array([temperature]), vr, energy_ref=e_ref)[0]
    return float(rates[0]), float(rates[1])


def _initial_carry(
    params, ctrl, state0, slow0, theta0, isotropic, mode, decay_rate, virtual_rate, rates0
) -> np.ndarray:
    """The carried state at t = 0 (layout read and written by :func:`integrate`; ``rates0``: :func:`_ideal_rates`)."""
    m = ctrl[17:21].reshape(2, 2)
    meas = np.concatenate([m @ slow0[[0, 2]], m @ slow0[[1, 3]]])  # (C_x, C_y, S_x, S_y) measured
    cx, cy, sx, sy = meas
    e0, q0, _, _, th_m, _ = pendulum_variables(cx, sx, cy, sy)
    th_m = unwrap_pattern_angle(th_m, theta0)
    te0, tq0, _, _, _, _ = pendulum_variables(slow0[0], slow0[1], slow0[2], slow0[3])
    w0 = params.omega
    g = ctrl[13] if ctrl[9] > 0.5 else 0.0
    uw = -ctrl[14] if ctrl[10] > 0.5 else 0.0
    axis = ctrl[12] if mode == RATE_OPEN else th_m
    forces = np.array(force_coefficients(cx, sx, cy, sy, axis, g, uw * w0, 2.0 * virtual_rate, w0, isotropic))
    if ctrl[25] != 1.0:
        forces *= ctrl[25]
    carry = np.zeros(_N_CARRY)
    carry[0:4] = [state0[0], state0[1], state0[2] / w0, state0[3] / w0]
    carry[5] = w0
    carry[7], carry[10], carry[11] = ctrl[13], g, uw
    carry[13:17] = [th_m, th_m, theta0, theta0]
    carry[17:21] = forces
    carry[26] = carry[27] = -2.0 * decay_rate / params.resonant_frequency  # ln of one period's E ratio
    report_g, report_uw = g, uw
    if ctrl[23] > 0.5:  # ideal amplitude: the decay of the first period from the closed form, reported at t = 0
        carry[26] = carry[27] = -rates0[0] / params.resonant_frequency
        report_g = rates0[0]
    if ctrl[24] > 0.5:  # ideal quadrature: the growth of Q/E over the first period likewise
        carry[31] = carry[32] = -rates0[1] / params.resonant_frequency
        report_uw = rates0[1]
    carry[34:36] = np.nan
    carry[36:] = [th_m, e0, q0, 0.0, w0, report_g, report_uw, 0.0, theta0, te0, tq0]
    return carry


@dataclass(frozen=True, eq=False)
class _Setup:
    """A checked run, ready to integrate: the compiled loop's vectors and its initial carried state."""

    params: GyroParameters
    profile: Profile
    options: FastOptions
    pvec: np.ndarray
    ctrl: np.ndarray
    carry: np.ndarray
    n_cycles: int
    rng: np.random.Generator | None
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None
    virtual: Profile | None


def _setup(params, profile, t_last, controls, options, theta0, quadrature_ratio, rng, temperature_of_t, virtual):
    """Check a run and build the compiled loop's vectors (one path for :func:`run` and :func:`run_blocks`)."""
    controls = controls or ControlLoops()
    options = options or FastOptions()
    theta0 = validate.finite("theta0", theta0, low=-4 * math.pi, high=4 * math.pi)
    quadrature_ratio = validate.finite("quadrature ratio q/a", quadrature_ratio, low=-0.999, high=0.999)
    n = int(options.steps_per_cycle)
    mode = _MODES[options.mode]
    _check_loop_rates(params, controls, options)
    n_cycles = cycle_count(params, t_last, options)
    if n_cycles * n > 2**62:
        raise InputError("run too long for the fast model")
    if params.angle_random_walk > 0 and rng is None:
        raise InputError("a gyro with angle random walk needs an explicit rng")
    if virtual is not None and mode != WHOLE_ANGLE:
        raise InputError("a virtual precession needs the whole-angle mode (the rate modes hold the pattern)")
    amp_ideal = controls.amplitude == "ideal" and mode != RATE_OPEN
    amp_loop = controls.amplitude == "loop" or (controls.amplitude == "ideal" and mode == RATE_OPEN)
    quad_ideal = controls.quadrature == "ideal"
    kpa, kia, kpq, kiq = controls.gains()
    wp = 2 * math.pi * options.pll_bandwidth
    wr = 2 * math.pi * options.rate_bandwidth
    e_ref = float(options.energy)
    state0, slow0 = initial_orbit(theta0, e_ref, 0.0 if quad_ideal else quadrature_ratio, params.omega)
    temp0 = params.reference_temperature if temperature_of_t is None else float(temperature_of_t(np.zeros(1))[0])
    decay0 = float(params.temperature_terms(temp0)[0])
    pick = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    gain = 1.0 + params.actuator_gain_error  # commanded / applied: a PI loop settles at (1 + g) times the loss
    ctrl = np.array(
        [
            e_ref,
            kpa,
            kia,
            kpq,
            kiq,
            2 * options.pll_damping * wp,
            wp * wp,
            2 * controls.damping_ratio * wr,
            wr * wr,
            1.0 if amp_loop else 0.0,
            1.0 if controls.quadrature == "loop" else 0.0,
            float(mode),
            float(options.reference_angle),
            2 * decay0 * gain if amp_loop else 0.0,
            0.0,
            float(theta0),
            1.0 if options.amplitude_force == "isotropic" else 0.0,
            *pick.ravel(),
            params.forcer_gain_asymmetry,
            params.theta_forcer,
            1.0 if amp_ideal else 0.0,
            1.0 if quad_ideal else 0.0,
            1.0 / gain,
        ]
    )
    period = 1.0 / params.resonant_frequency
    v0 = 0.0 if virtual is None else float(np.diff(virtual.angle(np.array([0.0, period])))[0] / period)
    isotropic = options.amplitude_force == "isotropic"
    rates0 = _ideal_rates(params, controls, slow0, e_ref, temp0, v0) if amp_ideal or quad_ideal else (0.0, 0.0)
    carry = _initial_carry(params, ctrl, state0, slow0, float(theta0), isotropic, mode, decay0, v0, rates0)
    pvec = resonator_vector(params, options)
    return _Setup(params, profile, options, pvec, ctrl, carry, n_cycles, rng, temperature_of_t, virtual)


def _blocks(setup: _Setup, grid, out: tuple, progress: bool):
    """Integrate block by block; yields (first sample index, samples (M, 11)) in order, covering the grid."""
    params, profile, options = setup.params, setup.profile, setup.options
    n = int(options.steps_per_cycle)
    period = 1.0 / params.resonant_frequency
    h = period / n
    T = n * h
    carry = setup.carry.copy()
    first = 1 if float(grid.times(0, 1)[0]) <= 0.0 else 0  # a sample at t = 0 reads the initial state
    if first:
        yield 0, carry[36:][None, :].copy()
    carry[22] = first
    n_cycles, block = setup.n_cycles, int(options.block_cycles)
    bar = None
    if progress and n_cycles > block:
        from tqdm import tqdm

        bar = tqdm(total=n_cycles * n, unit="step", unit_scale=True, desc="fast model", leave=False, disable=None)
    none = np.empty(0)
    try:
        for b0 in range(0, n_cycles, block):
            b1 = min(b0 + block, n_cycles)
            edges = np.arange(b0, b1 + 1) * period
            cycle_rate = np.diff(np.asarray(profile.angle(edges), dtype=float)) / period
            centres = edges[:-1] + 0.5 * period
            if options.angular_acceleration:
                cycle_accel = np.asarray(profile.acceleration(centres), dtype=float)
            else:
                cycle_accel = np.zeros(b1 - b0)
            if setup.temperature_of_t is None:
                cycle_temp = np.full(b1 - b0, params.reference_temperature)
            else:
                cycle_temp = np.asarray(setup.temperature_of_t(centres), dtype=float)
            if params.angle_random_walk > 0:
                scale = -params.bryan_factor * params.angle_random_walk * math.sqrt(period)
                arw = scale * setup.rng.standard_normal(b1 - b0)
            else:
                arw = np.zeros(b1 - b0)
            cycle_virtual = none
            if setup.virtual is not None:
                v_edges = np.arange(b0, b1 + 2) * period
                cycle_virtual = np.diff(np.asarray(setup.virtual.angle(v_edges), dtype=float)) / period
            k0 = int(carry[22])
            k1 = max(k0, grid.index_bound((b1 - 1) * T + 0.5 * (n + 2) * h))  # the last period's centre
            window = np.empty((k1 - k0, N_OUT))
            integrate(
                setup.pvec, setup.ctrl, n, h, b0, cycle_rate, cycle_accel, cycle_temp, arw, cycle_virtual,
                carry, grid.times(k0, k1), k0, (window, *out),
            )  # fmt: skip
            k = int(carry[22])
            if k > k0:
                yield k0, window[: k - k0]
            if bar is not None:
                bar.update((b1 - b0) * n)
    finally:
        if bar is not None:
            bar.close()
    for k0 in range(int(carry[22]), grid.n, 1 << 20):  # samples after the last period's centre: its readout
        yield k0, np.tile(carry[36:], (min(1 << 20, grid.n - k0), 1))


def run(
    params: GyroParameters,
    profile: Profile,
    sample_times: np.ndarray,
    *,
    controls: ControlLoops | None = None,
    options: FastOptions | None = None,
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    rng: np.random.Generator | None = None,
    record_cycles: bool = False,
    record_steps: int = 0,
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
    progress: bool = False,
    virtual: Profile | None = None,
) -> FastResult:
    """Simulate the pendulum with its control loops and readout.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth). Its ``angle_random_walk`` turns the pattern by a
        random increment after each period (needs ``rng``); its ``drift`` D
        turns it at -k D, as a case rate D would (module notes).
    profile : Profile
        Table rate profile.
    sample_times : ndarray, shape (M,)
        Increasing times >= 0 (s) at which the readout is reported; the
        per-period readout is linearly interpolated to them (decimation).
    controls : ControlLoops, optional
        Amplitude and quadrature control: ``ideal`` holds E (Q = 0) exactly
        without a force (module notes), ``loop`` closes the PI loop, ``off``
        leaves the resonator free. Default both ideal.
    options : FastOptions, optional
        Steps per cycle, PLL, optional terms, operating mode.
    theta0 : float
        Initial pattern angle, rad.
    quadrature_ratio : float
        Initial q / a (ignored with ideal quadrature control).
    rng : numpy.random.Generator, optional
        Needed only when the gyro has an angle random walk.
    record_cycles : bool
        Keep the readout of every period (memory: 11 doubles per period).
    record_steps : int
        Keep the state of the first ``record_steps`` integration steps.
    temperature_of_t : callable, optional
        Resonator temperature (degC) at times t, vectorised; default the
        gyro's reference temperature.
    progress : bool
        Show a progress bar over the blocks (on a terminal).
    virtual : Profile, optional
        Commanded virtual precession of the pattern (its ``angle``, rad of
        pattern): the force 2 Omega_v (v . e) n across the pattern, in phase
        with the velocity along it, in whole-angle mode (module notes).

    Returns
    -------
    FastResult
    """
    t = np.asarray(sample_times, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) <= 0):
        raise InputError("sample times must be a non-empty, strictly increasing array of finite times >= 0")
    setup = _setup(params, profile, t[-1], controls, options, theta0, quadrature_ratio, rng, temperature_of_t, virtual)
    n_cycles, n = setup.n_cycles, int(setup.options.steps_per_cycle)
    if int(record_steps) < 0:
        raise InputError("record_steps must not be negative")
    if record_cycles and n_cycles > 50_000_000:
        raise InputError(f"record_cycles over {n_cycles} periods would hold {n_cycles * 96 / 1e9:.1f} GB")
    n_rec = n_cycles if record_cycles else 0
    out = (np.empty(n_rec), np.empty((n_rec, N_OUT)), np.empty((int(record_steps), 5)))
    samples = np.empty((t.size, N_OUT))
    for k0, chunk in _blocks(setup, SampleTimes(t), out, progress):
        samples[k0 : k0 + chunk.shape[0]] = chunk
    return FastResult(time=t, samples=samples, cycle_time=out[0], cycles=out[1], trajectory=out[2], steps=n_cycles * n)


def run_blocks(
    params: GyroParameters,
    profile: Profile,
    grid: SampleGrid | SampleTimes,
    *,
    controls: ControlLoops | None = None,
    options: FastOptions | None = None,
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    rng: np.random.Generator | None = None,
    temperature_of_t: Callable[[np.ndarray], np.ndarray] | None = None,
    progress: bool = False,
    virtual: Profile | None = None,
) -> Iterator[tuple[int, np.ndarray]]:
    """Simulate block by block, in memory bounded by the block, not the run (:func:`run`'s numbers).

    Parameters
    ----------
    params, profile, controls, options, theta0, quadrature_ratio, rng, temperature_of_t, progress, virtual
        As for :func:`run`.
    grid : SampleGrid or SampleTimes
        The increasing sample times >= 0 (``cvgnav.averaged``), produced a piece at a time.

    Yields
    ------
    start : int
        Index of the block's first sample.
    samples : ndarray, shape (M, 11)
        Readout at samples start ... start + M - 1, columns :data:`OUTPUT_COLUMNS`;
        the blocks cover the grid in order.
    """
    t_last = float(grid.times(grid.n - 1, grid.n)[0])
    setup = _setup(params, profile, t_last, controls, options, theta0, quadrature_ratio, rng, temperature_of_t, virtual)
    yield from _blocks(setup, grid, (np.empty(0), np.empty((0, N_OUT)), np.empty((0, 5))), progress)


def cycle_count(params: GyroParameters, t_last: float, options: FastOptions | None = None) -> int:
    """Carrier periods a run integrates (and random-walk increments it draws): to a readout at ``t_last`` or after.

    Parameters
    ----------
    params : GyroParameters
        For f_r.
    t_last : float
        Last sample time, s.
    options : FastOptions, optional
        For the steps per cycle (default :class:`FastOptions`).

    Returns
    -------
    int
    """
    n = int((options or FastOptions()).steps_per_cycle)
    period = 1.0 / params.resonant_frequency
    return max(1, int(math.ceil((t_last - 0.5 * (n + 2) * (period / n)) / period)) + 1)


def _check_loop_rates(params: GyroParameters, controls: ControlLoops, options: FastOptions) -> None:
    """Refuse a loop too fast for a controller updated once per carrier period (FastOptions notes)."""
    limit = 0.1 * params.resonant_frequency * 2 * math.pi
    loops = [("PLL bandwidth", options.pll_bandwidth, options.pll_damping)]
    if controls.amplitude == "loop":
        loops.append(("amplitude loop bandwidth", controls.amplitude_bandwidth, controls.damping_ratio))
    if controls.quadrature == "loop":
        loops.append(("quadrature loop bandwidth", controls.quadrature_bandwidth, controls.damping_ratio))
    if options.mode == "rate":
        loops.append(("rate loop bandwidth", options.rate_bandwidth, controls.damping_ratio))
    for name, bandwidth, zeta in loops:
        if 2 * math.pi * bandwidth * (1 + 2 * zeta) > limit:
            raise InputError(
                f"{name} {bandwidth:g} Hz is too fast for the fast model's digital loops, updated once per "
                f"carrier period: keep 2 pi B (1 + 2 zeta) below f_r / 10 ({limit:g} rad/s)"
            )
