"""Simulator driver: a gyro on a turntable, to a turntable log and its truth.

:func:`simulate` runs the averaged model (``cvgnav.averaged``) and adds the
readout errors of :class:`~cvgnav.params.GyroParameters`; the fast-variable
model plugs in through ``model="fast"`` (``cvgnav.fast``) and returns the
same :class:`SimulationResult`, so everything downstream runs on either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from cvgnav import averaged
from cvgnav.averaged import ControlLoops
from cvgnav.errors import InputError
from cvgnav.params import GyroParameters
from cvgnav.profiles import ConstantRate, Profile, ReferenceSegments
from cvgnav.units import DEG

MAX_SAMPLES = 50_000_000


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
        The electronics' pattern angle, theta_0 - k * gyro_angle, rad.
    table_angle : ndarray, shape (N,)
        Table reference angle, rad; NaN outside the reference segments.
    params : GyroParameters
        The gyro that was simulated.
    settings : dict
        Profile, duration, sample rate, controls, seed and model, for the record.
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

    @property
    def indicated_error(self) -> np.ndarray:
        """Indicated minus true case angle, rad (readout errors included)."""
        return self.gyro_angle - self.case_angle

    def to_frame(self) -> pd.DataFrame:
        """The turntable log (DESIGN 5.1 columns, degrees)."""
        return pd.DataFrame(
            {
                "time_s": self.time,
                "gyro_angle_deg": self.gyro_angle / DEG,
                "table_angle_deg": self.table_angle / DEG,
                "pattern_angle_deg": self.measured_pattern_angle / DEG,
            }
        )

    def truth_frame(self) -> pd.DataFrame:
        """The truth kept beside the log (degrees, deg/s; E and Q normalised)."""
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


def readout(
    pattern_angle: np.ndarray, theta0: float, params: GyroParameters, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Indicated case angle and logged pattern angle from the true pattern angle.

    White readout noise then quantisation act on the indicated angle
    alpha_g = -(theta - theta_0)/k; the logged pattern angle is
    theta_0 - k alpha_g, so the two columns agree exactly.
    """
    k = params.bryan_factor
    gyro = -(pattern_angle - theta0) / k
    if params.readout_noise > 0:
        gyro = gyro + params.readout_noise * rng.standard_normal(gyro.shape)
    if params.quantization > 0:
        gyro = np.round(gyro / params.quantization) * params.quantization
    return gyro, theta0 - k * gyro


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
) -> SimulationResult:
    """Simulate the gyro on a turntable.

    Parameters
    ----------
    params : GyroParameters
        The gyro (truth).
    profile : Profile, optional
        Table rate profile; default a constant 180 deg/s.
    duration : float
        Length of the run, s.
    sample_rate : float
        Log rate, Hz.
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
        Initial q/a (ignored with ideal quadrature control).
    table_noise : float
        White noise of the table reference angle, rad.
    substeps : int, optional
        RK4 substeps per sample of the averaged model.
    seed : int, optional
        Recorded in ``settings`` only; the randomness comes from ``rng``.

    Returns
    -------
    SimulationResult
    """
    profile = profile or ConstantRate(180.0 * DEG)
    reference = reference or ReferenceSegments(None)
    controls = controls or ControlLoops()
    if not duration > 0:
        raise InputError(f"duration must be positive, got {duration}")
    if not sample_rate > 0:
        raise InputError(f"sample rate must be positive, got {sample_rate}")
    n = int(round(duration * sample_rate)) + 1
    if n < 2:
        raise InputError("duration times sample rate gives fewer than two samples")
    if n > MAX_SAMPLES:
        raise InputError(f"{n} samples is more than this simulator holds in memory ({MAX_SAMPLES})")
    time = np.arange(n) / sample_rate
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
        )
        theta, energy, quad = states[:, 0], states[:, 1], states[:, 2]
    elif model == "fast":
        from cvgnav import fast  # the fast-variable model (issue 5)

        theta, energy, quad = fast.simulate_slow_states(
            params, profile, time, controls=controls, theta0=theta0, quadrature_ratio=quadrature_ratio, rng=rng
        )
    else:
        raise InputError(f"model must be 'averaged' or 'fast', got {model!r}")
    case_angle = profile.angle(time)
    gyro, measured_theta = readout(theta, theta0, params, rng)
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
    )
