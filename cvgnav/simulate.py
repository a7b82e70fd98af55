"""Simulator driver: a gyro on a turntable, to a turntable log and its truth.

:func:`simulate` runs the averaged model (``cvgnav.averaged``) or the
fast-variable model (``model="fast"``, ``cvgnav.fast``), then the readout
chain of :class:`~cvgnav.params.GyroParameters`: the pickoffs' angle error
(measured pattern angle theta_m, ``cvgnav.readout``), the electronic scale
factor, readout noise and quantisation, so that everything downstream runs
on either model. A resonator temperature profile (:func:`parse_temperature`)
drives the gyro's temperature coefficients and is logged as ``temperature_c``
(DESIGN 5.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from cvgnav import averaged, validate
from cvgnav.averaged import ControlLoops, time_grid
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import ConstantRate, Profile, ReferenceSegments
from cvgnav.readout import measured_pendulum, pickoff_matrix
from cvgnav.units import DEG

MAX_SAMPLES = 50_000_000
MAX_DURATION = 1e7
"""Longest run accepted, s (116 days)."""
MAX_SAMPLE_RATE = 1e6
"""Highest log rate accepted, Hz."""


# --- temperature profiles ---------------------------------------------------------


@dataclass(frozen=True)
class TemperatureProfile:
    """Resonator temperature over a run, degC.

    Parameters
    ----------
    kind : {"constant", "ramp", "sine", "table"}
        ``constant``: ``values = (T,)``; ``ramp``: ``(T_start, T_end)`` reached
        at ``seconds`` (the end of the run when None) and held after;
        ``sine``: ``(mean, amplitude, period)``; ``table``: ``times`` and
        ``values`` interpolated linearly, the end values held outside.
    values : tuple of float
        See ``kind``.
    seconds : float, optional
        Ramp length, s.
    times : tuple of float
        Table times, s (``table`` only).
    source : str
        The specification, for the record.
    """

    kind: str
    values: tuple[float, ...]
    seconds: float | None = None
    times: tuple[float, ...] = ()
    source: str = ""

    def over(self, duration: float) -> "TemperatureProfile":
        """The profile with a ramp's length set to the run's, when it was left open.

        Parameters
        ----------
        duration : float
            Length of the run, s.

        Returns
        -------
        TemperatureProfile
        """
        if self.kind == "ramp" and self.seconds is None:
            return TemperatureProfile(self.kind, self.values, float(duration), source=self.source)
        return self

    def temperature(self, t: np.ndarray) -> np.ndarray:
        """Temperature at times t, degC.

        Parameters
        ----------
        t : ndarray
            Times, s.

        Returns
        -------
        ndarray, same shape as ``t``
        """
        t = np.asarray(t, dtype=float)
        v = self.values
        if self.kind == "constant":
            return np.full(t.shape, v[0])
        if self.kind == "ramp":
            length = self.seconds if self.seconds else 1.0
            return v[0] + (v[1] - v[0]) * np.clip(t / length, 0.0, 1.0)
        if self.kind == "sine":
            return v[0] + v[1] * np.sin(2 * math.pi * t / v[2])
        return np.interp(t, self.times, v)

    def describe(self) -> str:
        """The profile as it was given, for the settings record.

        Returns
        -------
        str
        """
        return self.source or f"{self.kind}:{','.join(f'{x:g}' for x in self.values)}"


def parse_temperature(spec: str) -> TemperatureProfile:
    """Parse a temperature profile of the command line (``--temperature``).

    Parameters
    ----------
    spec : str
        ``constant:T``, ``ramp:T_START,T_END`` (over the run) or
        ``ramp:T_START,T_END@SECONDS``, ``sine:MEAN,AMPLITUDE,PERIOD`` (degC
        and s), or the path of a CSV table with ``time_s`` and ``temperature_c``.

    Returns
    -------
    TemperatureProfile
    """
    kind, sep, rest = spec.partition(":")
    body, at, seconds = rest.partition("@")
    expected = {"constant": 1, "ramp": 2, "sine": 3}
    if sep and kind in expected:
        try:
            values = tuple(validate.finite("temperature", v, low=-1e4, high=1e4) for v in body.split(","))
            length = validate.finite("ramp length", seconds, low=1e-9, high=MAX_DURATION) if at else None
        except InputError as exc:
            raise InputError(f"bad temperature profile {spec!r}: {exc}") from None
        if len(values) != expected[kind] or (at and kind != "ramp"):
            forms = {"constant": "constant:T", "ramp": "ramp:T_START,T_END[@SECONDS]", "sine": "sine:MEAN,AMP,PERIOD"}
            raise InputError(f"bad temperature profile {spec!r}: expected {forms[kind]}")
        if kind == "sine" and not values[2] > 0:
            raise InputError(f"bad temperature profile {spec!r}: the period must be positive")
        return TemperatureProfile(kind, values, length, source=spec)
    path = Path(spec)
    if path.suffix.lower() == ".csv" or path.exists():
        return _temperature_table(path)
    raise InputError(
        f"bad temperature profile {spec!r}: expected constant:T, ramp:T_START,T_END[@SECONDS], "
        "sine:MEAN,AMPLITUDE,PERIOD or a CSV table (time_s, temperature_c)"
    )


def _temperature_table(path: Path) -> TemperatureProfile:
    try:
        frame = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError(f"{path}: temperature table not found") from None
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read temperature table: {str(exc).splitlines()[0]}") from None
    for name in ("time_s", "temperature_c"):
        if name not in frame.columns:
            raise InputError(f"{path}: temperature table has no column {name!r}")
        values = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
        bad = ~(np.isfinite(values) & (np.abs(values) <= 1e9))
        if bad.any():
            raise InputError(f"{path}: row {int(np.argmax(bad)) + 1}: column {name!r} is not a finite number")
    t = frame["time_s"].to_numpy(dtype=float)
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise InputError(f"{path}: a temperature table needs at least two rows with strictly increasing time_s")
    return TemperatureProfile(
        "table", tuple(frame["temperature_c"].to_numpy(dtype=float)), times=tuple(t), source=str(path)
    )


# --- the simulated run -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A simulated run: what the gyro logged and the truth behind it (SI).

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample times, s.
    rate, case_angle : ndarray, shape (N,)
        True table rate (rad/s) and case angle (rad, 0 at t = 0).
    pattern_angle, energy, quadrature : ndarray, shape (N,)
        True pattern angle theta (rad), energy E and quadrature Q.
    gyro_angle : ndarray, shape (N,)
        Indicated case angle with readout errors, rad.
    measured_pattern_angle : ndarray, shape (N,)
        The electronics' pattern angle, theta_m0 - k * gyro_angle / (1 + sigma), rad.
    table_angle : ndarray, shape (N,)
        Table reference angle, rad; NaN outside the reference segments.
    params : GyroParameters
        The gyro that was simulated.
    settings : dict
        Profile, duration, sample rate, controls, seed and model, for the record.
    temperature : ndarray, shape (N,), optional
        Resonator temperature, degC, when a temperature profile was given.
    """

    time: np.ndarray
    rate: np.ndarray
    case_angle: np.ndarray
    pattern_angle: np.ndarray
    energy: np.ndarray
    quadrature: np.ndarray
    gyro_angle: np.ndarray
    measured_pattern_angle: np.ndarray
    table_angle: np.ndarray
    params: GyroParameters
    settings: dict = field(default_factory=dict)
    temperature: np.ndarray | None = None

    @property
    def indicated_error(self) -> np.ndarray:
        """Indicated minus true case angle, rad (readout errors included)."""
        return self.gyro_angle - self.case_angle

    def to_frame(self) -> pd.DataFrame:
        """The turntable log (DESIGN 5.1 columns, degrees; ``temperature_c`` with a profile).

        Returns
        -------
        pandas.DataFrame
        """
        columns = {
            "time_s": self.time,
            "gyro_angle_deg": self.gyro_angle / DEG,
            "table_angle_deg": self.table_angle / DEG,
            "pattern_angle_deg": self.measured_pattern_angle / DEG,
        }
        if self.temperature is not None:
            columns["temperature_c"] = self.temperature
        return pd.DataFrame(columns)

    def truth_frame(self) -> pd.DataFrame:
        """The truth kept beside the log (degrees, deg/s; E and Q normalised).

        Returns
        -------
        pandas.DataFrame
        """
        return pd.DataFrame(
            {
                "time_s": self.time,
                "true_rate_deg_s": self.rate / DEG,
                "true_case_angle_deg": self.case_angle / DEG,
                "true_pattern_angle_deg": self.pattern_angle / DEG,
                "energy": self.energy,
                "quadrature": self.quadrature,
            }
        )


def measured_pattern_angle(
    pattern_angle: np.ndarray, energy: np.ndarray, quadrature: np.ndarray, params: GyroParameters
) -> np.ndarray:
    """The pattern angle the electronics read through the pickoffs (docs/error_model.md 2), rad.

    Parameters
    ----------
    pattern_angle, energy, quadrature : ndarray, shape (N,)
        True theta (rad), E and Q.
    params : GyroParameters
        For the pickoff gain asymmetry, its axis and the misalignment.

    Returns
    -------
    ndarray, shape (N,)
        theta_m (the true angle itself for perfect pickoffs).
    """
    if params.pickoff_gain_asymmetry == 0.0 and params.pickoff_misalignment == 0.0:
        return np.asarray(pattern_angle, dtype=float)
    matrix = pickoff_matrix(params.pickoff_gain_asymmetry, params.theta_pickoff, params.pickoff_misalignment)
    return measured_pendulum(pattern_angle, energy, quadrature, matrix)["theta"]


def readout(
    pattern_angle: np.ndarray, theta0: float, params: GyroParameters, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Indicated case angle and logged pattern angle from the measured pattern angle.

    Parameters
    ----------
    pattern_angle : ndarray, shape (N,)
        theta_m, the pattern angle the electronics read, rad.
    theta0 : float
        theta_m at the first sample, rad.
    params : GyroParameters
        Scale-factor error, readout noise and quantisation.
    rng : numpy.random.Generator
        Source of the readout noise.

    Returns
    -------
    gyro_angle, logged_pattern_angle : ndarray, shape (N,)
        rad.

    Notes
    -----
    alpha_g = -(1 + sigma)(theta_m - theta_m0)/k, then white readout noise and
    quantisation; the logged pattern angle is theta_m0 - k alpha_g / (1 + sigma),
    so the two columns agree exactly (a scale-factor error of the angle
    computation, not of the pattern angle).
    """
    k = params.bryan_factor
    gain = 1.0 + params.scale_factor_error
    gyro = -(pattern_angle - theta0) / k
    if params.scale_factor_error != 0.0:
        gyro = gain * gyro
    if params.readout_noise > 0:
        gyro = gyro + params.readout_noise * rng.standard_normal(gyro.shape)
    if params.quantization > 0:
        gyro = np.round(gyro / params.quantization) * params.quantization
    return gyro, theta0 - k * gyro / gain


def rng_from_seed(seed: int) -> np.random.Generator:
    """The simulator's generator for a user's seed, or one clear InputError.

    Parameters
    ----------
    seed : int
        A non-negative integer below 2**63.

    Returns
    -------
    numpy.random.Generator
    """
    _check_seed(seed)
    return np.random.default_rng(seed)


def _check_seed(seed) -> None:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise InputError(f"--seed must be a non-negative integer below 2**63, got {seed!r}")


def simulate(
    params: GyroParameters,
    profile: Profile | None = None,
    *,
    duration: float = 60.0,
    sample_rate: float = 500.0,
    reference: ReferenceSegments | None = None,
    rng: np.random.Generator,
    controls: ControlLoops | None = None,
    model: str = "averaged",
    theta0: float = 0.0,
    quadrature_ratio: float = 0.0,
    table_noise: float = 0.0,
    substeps: int | None = None,
    seed: int | None = None,
    temperature: TemperatureProfile | None = None,
) -> SimulationResult:
    """Simulate the gyro on a turntable.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    profile : Profile, optional
        Table rate profile; default a constant 180 deg/s.
    duration : float
        Length of the run, s (up to :data:`MAX_DURATION`).
    sample_rate : float
        Log rate, Hz (up to :data:`MAX_SAMPLE_RATE`).
    reference : ReferenceSegments, optional
        Where the table angle is logged; default the whole run.
    rng : numpy.random.Generator
        The only source of randomness (readout noise, random walk, table noise).
    controls : ControlLoops, optional
        Amplitude and quadrature control (default both ideal).
    model : {"averaged", "fast"}
        Slow-variable model, or the fast-variable pendulum with its readout.
    theta0 : float
        Pattern angle at t = 0, rad.
    quadrature_ratio : float
        Initial q/a (ignored with ideal quadrature control), in [0, 1).
    table_noise : float
        White noise of the table reference angle, rad.
    substeps : int, optional
        RK4 substeps per sample of the averaged model.
    seed : int, optional
        Recorded in ``settings`` only (checked: a non-negative integer); the
        randomness comes from ``rng``.
    temperature : TemperatureProfile, optional
        Resonator temperature; logged as ``temperature_c``. Default: the
        gyro's reference temperature, not logged.

    Returns
    -------
    SimulationResult
    """
    profile = profile or ConstantRate(180.0 * DEG)
    reference = reference or ReferenceSegments(None)
    controls = controls or ControlLoops()
    if seed is not None:
        _check_seed(seed)
    duration = validate.finite("duration", duration, high=MAX_DURATION)
    sample_rate = validate.finite("sample rate", sample_rate, high=MAX_SAMPLE_RATE)
    if not (duration > 0 and sample_rate > 0):
        raise InputError(f"duration and sample rate must be positive, got {duration:g} s and {sample_rate:g} Hz")
    theta0 = validate.finite("theta0", theta0, low=-4 * math.pi, high=4 * math.pi)
    quadrature_ratio = validate.finite("quadrature ratio", quadrature_ratio, low=0.0, high=0.999)
    table_noise = validate.finite("table noise", table_noise, low=0.0, high=math.pi)
    if model not in ("averaged", "fast"):
        raise InputError(f"model must be 'averaged' or 'fast', got {model!r}")
    if params.forcer_gain_asymmetry != 0.0 and controls.amplitude != "loop":
        raise InputError(
            "forcer_gain_asymmetry acts through the amplitude loop: simulate it with amplitude control 'loop' "
            "(--amplitude-control loop); ideal control applies no force"
        )
    n = int(round(duration * sample_rate)) + 1
    if n < 2:
        raise InputError("duration times sample rate gives fewer than two samples")
    if n > MAX_SAMPLES:
        raise InputError(f"{n} samples is more than this simulator holds in memory ({MAX_SAMPLES})")
    time = time_grid(duration, sample_rate)
    temperature_of_t = None
    temp = None
    if temperature is not None:
        temperature = temperature.over(duration)
        temperature_of_t = temperature.temperature
        temp = temperature_of_t(time)
        for extreme in (float(temp.min()), float(temp.max())):
            params.at_temperature(extreme)  # refuses coefficients that make the damping absurd there
    settings = {
        "model": model,
        "profile": profile.describe(),
        "duration_s": float(duration),
        "sample_rate_hz": float(sample_rate),
        "reference": reference.describe(),
        "amplitude_control": controls.amplitude,
        "quadrature_control": controls.quadrature,
        "theta0_deg": float(theta0 / DEG),
        "seed": seed,
    }
    if temperature is not None:
        settings["temperature"] = temperature.describe()
    if model == "averaged":
        k = params.bryan_factor
        arw = params.angle_random_walk * np.sqrt(np.diff(time)) * rng.standard_normal(n - 1) * (-k)
        energy0 = 1.0
        q0 = 2.0 * quadrature_ratio / (1.0 + quadrature_ratio**2) * energy0
        states = averaged.run(
            params,
            profile.angle,
            time,
            controls=controls,
            theta0=theta0,
            energy0=energy0,
            quadrature0=q0,
            arw_increments=arw,
            substeps=substeps,
            temperature_of_t=temperature_of_t,
        )
        theta, energy, quad = states[:, 0], states[:, 1], states[:, 2]
        measured = measured_pattern_angle(theta, energy, quad, params)
    else:
        from cvgnav import fast  # the fast-variable model (issue 5)

        slow = fast.simulate_slow_states(
            params,
            profile,
            time,
            controls=controls,
            theta0=theta0,
            quadrature_ratio=quadrature_ratio,
            rng=rng,
            temperature_of_t=temperature_of_t,
        )
        theta, energy, quad, measured = slow["theta"], slow["energy"], slow["quadrature"], slow["measured_theta"]
    case_angle = profile.angle(time)
    gyro, measured_theta = readout(measured, float(measured[0]), params, rng)
    table = case_angle.copy()
    if table_noise > 0:
        table = table + table_noise * rng.standard_normal(n)
    table[~reference.mask(time)] = np.nan
    return SimulationResult(
        time=time,
        rate=profile.rate(time),
        case_angle=case_angle,
        pattern_angle=theta,
        energy=energy,
        quadrature=quad,
        gyro_angle=gyro,
        measured_pattern_angle=measured_theta,
        table_angle=table,
        params=params,
        settings=settings,
        temperature=temp,
    )
