"""Gyro parameters: the truth that drives the simulators.

The resonator of DESIGN 2.1, its 4-theta harmonics, the errors of its
electronics (pickoffs, forcers, scale factor, readout noise) and the
temperature dependence of its damping, as one frozen object in SI units with
every derived quantity as a property, read and written as TOML (degrees,
deg/h, ppm and degC at the file boundary).

Every field is described once, in :data:`FIELDS` (file table and key, unit
factor, accepted range); validation, TOML reading and writing and the
``cvgnav params`` rows all read that table. The model behind each new term,
its sign convention and the test that checks it are in ``docs/error_model.md``.

This is the *truth*; the filter's model of the gyro is ``cvgnav.ekf``'s own.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cvgnav import validate
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H  # noqa: F401  (re-exported for old imports)

PPM = 1e-6  # one part per million


def bryan_factor_cylinder(mode: int = 2, radius: float = 0.013, height: float = 0.020) -> float:
    r"""Bryan (angular gain) factor of a cylindrical resonator.

    Parameters
    ----------
    mode : int
        Circumferential mode number n (2 for the usual wine-glass mode), 1 to 20.
    radius, height : float
        Resonator radius r and height h, m.

    Returns
    -------
    float
        k, dimensionless.

    Notes
    -----
    Thesis eq. 2.9:

    .. math:: k = \frac{n}{n^2 + 1 + \frac{3}{n^2} (r/h)^2}

    For n = 2, r = 13 mm, h = 20 mm this gives k = 0.3762 (the thesis's 0.38).
    """
    if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or not 1 <= mode <= 20:
        raise InputError(f"mode number must be an integer from 1 to 20, got {mode!r:.40}")
    radius = validate.finite("radius", radius, low=1e-6, high=10.0)
    height = validate.finite("height", height, low=1e-6, high=10.0)
    n = float(mode)
    return n / (n * n + 1.0 + (3.0 / (n * n)) * (radius / height) ** 2)


#: Readout noise that makes the thesis's figure of merit (3.79) come out on the
#: seed gyro at 180 deg/s: for a sinusoid of amplitude A under white noise
#: sigma, std(err)/std(err1) = sqrt(A^2/2 + sigma^2)/sigma, so
#: sigma = A / sqrt(2 (3.79^2 - 1)) = 0.450 deg / 5.17 = 0.087 deg.
THESIS_LIKE_READOUT_NOISE_DEG = 0.087

_ANGLE_LIMIT = 4 * math.pi  # axes are defined mod pi; beyond two turns a value is a typo


class Field(NamedTuple):
    """How one :class:`GyroParameters` field is stored, shown and checked.

    Attributes
    ----------
    name, table, key : str
        Field name (SI value), its TOML table and key.
    factor, low, high : float
        SI value = file value * factor; accepted range of the SI value (inclusive).
    label, unit : str
        Row label and file unit for ``cvgnav params``.
    """

    name: str
    table: str
    key: str
    factor: float
    low: float
    high: float
    label: str
    unit: str


_R, _E, _L, _T = "resonator", "errors", "electronics", "temperature"
_A, _RW = _ANGLE_LIMIT, DEG_PER_RT_H
FIELDS: tuple[Field, ...] = (
    Field("resonant_frequency", _R, "resonant_frequency_hz", 1.0, 1e-3, 1e7, "resonant frequency f_r", "Hz"),
    Field("quality_factor", _R, "quality_factor", 1.0, 10.0, 1e10, "quality factor Q", ""),
    Field("quality_factor_mismatch", _R, "quality_factor_mismatch", 1.0, -1e10, 1e10, "Q mismatch dQ", ""),
    Field("frequency_mismatch", _R, "frequency_mismatch_hz", 1.0, -1e7, 1e7, "frequency mismatch df", "Hz"),
    Field("bryan_factor", _R, "bryan_factor", 1.0, *validate.BRYAN_FACTOR_RANGE, "Bryan factor k", ""),
    Field("theta_tau", _R, "theta_tau_deg", DEG, -_A, _A, "theta_tau", "deg"),
    Field("theta_omega", _R, "theta_omega_deg", DEG, -_A, _A, "theta_omega", "deg"),
    Field("damping_harmonic4", _R, "damping_harmonic4_per_s", 1.0, -1e9, 1e9, "4-theta damping D4", "1/s"),
    Field("theta_tau4", _R, "theta_tau4_deg", DEG, -_A, _A, "theta_tau4", "deg"),
    Field("frequency_harmonic4", _R, "frequency_harmonic4_hz", 1.0, -1e7, 1e7, "4-theta frequency df4", "Hz"),
    Field("theta_omega4", _R, "theta_omega4_deg", DEG, -_A, _A, "theta_omega4", "deg"),
    Field("drift", _E, "drift_deg_per_h", DEG_PER_H, -1e6 * DEG_PER_H, 1e6 * DEG_PER_H, "drift", "deg/h"),
    Field("readout_noise", _E, "readout_noise_deg", DEG, 0.0, 90 * DEG, "readout noise", "deg"),
    Field("angle_random_walk", _E, "angle_random_walk_deg_per_rt_h", _RW, 0.0, 1e4 * _RW, "ARW", "deg/rt(h)"),
    Field("quantization", _E, "quantization_deg", DEG, 0.0, 90 * DEG, "quantisation step", "deg"),
    Field("pickoff_gain_asymmetry", _L, "pickoff_gain_asymmetry", 1.0, -0.5, 0.5, "pickoff gain asymmetry", ""),
    Field("theta_pickoff", _L, "theta_pickoff_deg", DEG, -_A, _A, "theta_pickoff", "deg"),
    Field("pickoff_misalignment", _L, "pickoff_misalignment_deg", DEG, -30 * DEG, 30 * DEG, "misalignment", "deg"),
    Field("forcer_gain_asymmetry", _L, "forcer_gain_asymmetry", 1.0, -0.5, 0.5, "forcer gain asymmetry", ""),
    Field("theta_forcer", _L, "theta_forcer_deg", DEG, -_A, _A, "theta_forcer", "deg"),
    Field("scale_factor_error", _L, "scale_factor_error_ppm", PPM, -0.1, 0.1, "scale-factor error", "ppm"),
    Field("effort_noise", _E, "effort_noise_per_s", 1.0, 0.0, 1e3, "loop-effort noise", "1/s"),
    Field("actuator_gain_error", _L, "actuator_gain_error", 1.0, -0.5, 0.5, "actuator gain error g", ""),
    Field("reference_temperature", _T, "reference_c", 1.0, -273.15, 1000.0, "reference temperature", "C"),
    Field("damping_mismatch_per_c", _T, "damping_mismatch_per_s_per_c", 1.0, -1e3, 1e3, "dD(1/tau)/dT", "1/s/C"),
    Field("theta_tau_per_c", _T, "theta_tau_deg_per_c", DEG, -math.pi, math.pi, "d theta_tau/dT", "deg/C"),
    Field("mean_decay_rate_per_c", _T, "mean_decay_rate_per_s_per_c", 1.0, -1e3, 1e3, "d(1/tau)/dT", "1/s/C"),
)
"""Every field: file table and key, unit, accepted range (see :class:`Field`)."""

_TABLES = (_R, _E, _L, _T)


@dataclass(frozen=True)
class GyroParameters:
    """Whole-angle gyro: resonator, electronics and readout errors (truth), SI units.

    Parameters
    ----------
    resonant_frequency : float
        Mean resonant frequency f_r, Hz.
    quality_factor : float
        Mean quality factor Q (at least 10: the averaged model needs 1/Q small).
    quality_factor_mismatch : float
        Q mismatch Delta Q: Q_1 = Q - Delta Q / 2 along theta_tau; |Delta Q| < Q.
    frequency_mismatch : float
        Delta f = f_2 - f_1, Hz; |Delta f| + |Delta f_4| < f_r.
    bryan_factor : float
        Angular gain k.
    theta_tau : float
        Axis of the shorter time constant tau_1, rad from the X electrode.
    theta_omega : float
        Axis of the lower frequency omega_1, rad.
    damping_harmonic4 : float
        D_4, 1/s: amplitude of the 4-theta damping harmonic; the energy decays
        faster by D_4 cos 4(theta - theta_tau4) (docs/error_model.md 1).
    theta_tau4, theta_omega4 : float
        Axes of the 4-theta damping and stiffness harmonics, rad (mod pi/2).
    frequency_harmonic4 : float
        Delta f_4, Hz: amplitude of the 4-theta stiffness harmonic; the
        pattern's frequency is lower by Delta f_4 / 2 cos 4(theta - theta_omega4).
    drift : float
        Constant drift of the indicated case angle, rad/s.
    readout_noise : float
        White noise on the indicated angle, rad (1 sigma per sample).
    angle_random_walk : float
        Angle random walk of the indicated angle, rad/sqrt(s).
    quantization : float
        LSB of the indicated angle, rad (0: none).
    pickoff_gain_asymmetry, theta_pickoff : float
        delta: the pickoffs read 1 + delta/2 along theta_pickoff (rad) and
        1 - delta/2 across it (docs/error_model.md 2).
    pickoff_misalignment : float
        mu, rad: the y pickoff reads along (sin mu, cos mu) instead of (0, 1).
    forcer_gain_asymmetry, theta_forcer : float
        gamma: the control force's component along theta_forcer (rad) is
        scaled by 1 + gamma (acts through the amplitude and quadrature loops).
    scale_factor_error : float
        sigma: the electronics indicate (1 + sigma) times -(theta_m - theta_m0)/k.
    effort_noise, actuator_gain_error : float
        Logged loop efforts' white noise (1/s, rad/s; 1 sigma per sample); g: forces are 1/(1 + g) of commanded.
    reference_temperature : float
        Temperature at which the resonator fields hold, degC.
    damping_mismatch_per_c, theta_tau_per_c, mean_decay_rate_per_c : float
        d Delta(1/tau)/dT (1/s/degC), d theta_tau/dT (rad/degC) and d(1/tau)/dT
        (1/s/degC; the energy decay rate 2/tau changes twice as fast).
    """

    resonant_frequency: float = 4000.0
    quality_factor: float = 3.0e4
    quality_factor_mismatch: float = 1.0e3
    frequency_mismatch: float = 0.03
    bryan_factor: float = bryan_factor_cylinder()
    theta_tau: float = 15.0 * DEG
    theta_omega: float = 40.0 * DEG
    damping_harmonic4: float = 0.0
    theta_tau4: float = 0.0
    frequency_harmonic4: float = 0.0
    theta_omega4: float = 0.0
    drift: float = 0.0
    readout_noise: float = THESIS_LIKE_READOUT_NOISE_DEG * DEG
    angle_random_walk: float = 0.0
    quantization: float = 0.0
    pickoff_gain_asymmetry: float = 0.0
    theta_pickoff: float = 0.0
    pickoff_misalignment: float = 0.0
    forcer_gain_asymmetry: float = 0.0
    theta_forcer: float = 0.0
    scale_factor_error: float = 0.0
    effort_noise: float = 0.0
    actuator_gain_error: float = 0.0
    reference_temperature: float = 25.0
    damping_mismatch_per_c: float = 0.0
    theta_tau_per_c: float = 0.0
    mean_decay_rate_per_c: float = 0.0

    def __post_init__(self) -> None:
        for field in FIELDS:
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"gyro parameter {field.name} must be a finite number, got {value!r}")
            if not field.low <= value <= field.high:
                unit = f" {field.unit}" if field.unit else ""
                raise InputError(
                    f"gyro parameter {field.name} must lie in [{field.low / field.factor:g}, "
                    f"{field.high / field.factor:g}]{unit}, got {value / field.factor:g}"
                )
        if abs(self.quality_factor_mismatch) >= self.quality_factor:
            raise InputError(
                f"gyro parameter quality_factor_mismatch must be smaller than quality_factor = "
                f"{self.quality_factor:g} in magnitude, got {self.quality_factor_mismatch:g}"
            )
        if abs(self.frequency_mismatch) + abs(self.frequency_harmonic4) >= self.resonant_frequency:
            raise InputError(
                "gyro parameters frequency_mismatch and frequency_harmonic4 must add up (in magnitude) to less "
                f"than resonant_frequency = {self.resonant_frequency:g} Hz"
            )
        if abs(self.damping_mismatch) + abs(self.damping_harmonic4) >= 2.0 * self.mean_decay_rate:
            raise InputError(
                "gyro parameter damping_harmonic4 too large: with the damping mismatch it must stay below "
                f"2/tau = {2 * self.mean_decay_rate:.6g} 1/s, or the damping turns negative on some axis"
            )

    # --- derived quantities -------------------------------------------------
    @property
    def omega(self) -> float:
        """Mean angular resonant frequency omega = 2 pi f_r, rad/s."""
        return 2.0 * math.pi * self.resonant_frequency

    @property
    def tau_1(self) -> float:
        """Shorter amplitude time constant, s, tau_1 = Q_1 / (pi f_r), along theta_tau."""
        return (self.quality_factor - 0.5 * self.quality_factor_mismatch) / (math.pi * self.resonant_frequency)

    @property
    def tau_2(self) -> float:
        """Longer amplitude time constant, s, tau_2 = Q_2 / (pi f_r)."""
        return (self.quality_factor + 0.5 * self.quality_factor_mismatch) / (math.pi * self.resonant_frequency)

    @property
    def mean_decay_rate(self) -> float:
        """1/tau = (1/tau_1 + 1/tau_2) / 2, 1/s."""
        return 0.5 * (1.0 / self.tau_1 + 1.0 / self.tau_2)

    @property
    def tau(self) -> float:
        """Mean amplitude time constant tau, s (about Q / (pi f_r))."""
        return 1.0 / self.mean_decay_rate

    @property
    def damping_mismatch(self) -> float:
        """Delta(1/tau) = 1/tau_1 - 1/tau_2, 1/s (about pi f_r Delta Q / Q^2)."""
        return 1.0 / self.tau_1 - 1.0 / self.tau_2

    @property
    def frequency_mismatch_rad(self) -> float:
        """Delta omega = 2 pi Delta f, rad/s."""
        return 2.0 * math.pi * self.frequency_mismatch

    @property
    def frequency_harmonic4_rad(self) -> float:
        """Delta omega_4 = 2 pi Delta f_4, rad/s."""
        return 2.0 * math.pi * self.frequency_harmonic4

    @property
    def lock_in_rate(self) -> float:
        """Damping lock-in rate |Delta(1/tau)| / (2k), rad/s (case rate)."""
        return abs(self.damping_mismatch) / (2.0 * self.bryan_factor)

    @property
    def dead_zone_rate(self) -> float:
        """Frequency-split dead zone |Delta omega| / (2k), rad/s, without quadrature control."""
        return abs(self.frequency_mismatch_rad) / (2.0 * self.bryan_factor)

    @property
    def has_temperature_dependence(self) -> bool:
        """True when any temperature coefficient is nonzero."""
        return any(
            getattr(self, n) != 0.0 for n in ("damping_mismatch_per_c", "theta_tau_per_c", "mean_decay_rate_per_c")
        )

    def error_amplitude(self, rate: float) -> float:
        r"""Amplitude of the periodic case-angle error at a constant rate, rad.

        Parameters
        ----------
        rate : float
            Table rate Omega, rad/s (nonzero).

        Returns
        -------
        float
            rad.

        Notes
        -----
        DESIGN 2.4: :math:`\Delta(1/\tau) / (4 k^2 \Omega)` (thesis eq. 3.10
        divided by k to go from pattern angle to case angle).
        """
        return abs(self.damping_mismatch) / (4.0 * self.bryan_factor**2 * abs(rate))

    def mean_precession_rate(self, rate: float) -> float:
        r"""Mean pattern precession rate above lock-in, rad/s (0 inside lock-in).

        Parameters
        ----------
        rate : float
            Table rate Omega, rad/s.

        Returns
        -------
        float
            rad/s.

        Notes
        -----
        Adler equation: :math:`-\mathrm{sgn}(\Omega)\sqrt{(k\Omega)^2 - (\Delta(1/\tau)/2)^2}`.
        """
        kw = self.bryan_factor * rate
        half = 0.5 * self.damping_mismatch
        if abs(kw) <= abs(half):
            return 0.0
        return -math.copysign(math.sqrt(kw * kw - half * half), rate)

    def temperature_terms(self, temperature_c: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """1/tau, Delta(1/tau) and theta_tau at the given temperatures (linear model).

        Parameters
        ----------
        temperature_c : ndarray or float
            Resonator temperature, degC.

        Returns
        -------
        mean_decay_rate, damping_mismatch, theta_tau : ndarray
            1/s, 1/s and rad, same shape as ``temperature_c``.

        Notes
        -----
        :math:`p(T) = p(T_{ref}) + (dp/dT)(T - T_{ref})` for each of the three
        (docs/error_model.md 5). The Bryan factor has no temperature term: it
        depends on the mode shape and the ratio r/h only, and isotropic thermal
        expansion leaves both unchanged.
        """
        dt = np.asarray(temperature_c, dtype=float) - self.reference_temperature
        return (
            self.mean_decay_rate + self.mean_decay_rate_per_c * dt,
            self.damping_mismatch + self.damping_mismatch_per_c * dt,
            self.theta_tau + self.theta_tau_per_c * dt,
        )

    def at_temperature(self, temperature_c: float) -> "GyroParameters":
        """The gyro at one temperature: Q, Delta Q and theta_tau of :meth:`temperature_terms`.

        Parameters
        ----------
        temperature_c : float
            degC.

        Returns
        -------
        GyroParameters
            A copy whose reference temperature is ``temperature_c``.

        Raises
        ------
        InputError
            When the coefficients make the damping absurd at that temperature.
        """
        temperature_c = validate.finite("temperature", temperature_c, low=-273.15, high=1000.0)
        if not self.has_temperature_dependence:
            return self.replace(reference_temperature=temperature_c)
        m, d, th = (float(v) for v in self.temperature_terms(temperature_c))
        if not (m > 0 and abs(d) < 2 * m):
            raise InputError(
                f"at {temperature_c:g} C the temperature coefficients give 1/tau = {m:.4g} 1/s and "
                f"Delta(1/tau) = {d:.4g} 1/s: the damping must stay positive on both axes"
            )
        pf = math.pi * self.resonant_frequency
        q1, q2 = pf / (m + 0.5 * d), pf / (m - 0.5 * d)
        try:
            return self.replace(
                quality_factor=0.5 * (q1 + q2),
                quality_factor_mismatch=q2 - q1,
                theta_tau=th,
                reference_temperature=temperature_c,
            )
        except InputError as exc:
            raise InputError(f"at {temperature_c:g} C: {exc}") from None

    def pendulum_coefficients(self, pattern_angle: float = 0.0) -> tuple[float, float, float, float, float, float]:
        """Damping and stiffness coefficients of the fast equations (DESIGN 2.2).

        Parameters
        ----------
        pattern_angle : float
            theta, rad: where the 4-theta harmonics are evaluated (they make
            the anisotropy depend on the pattern angle; no effect without them).

        Returns
        -------
        (d_xx, d_yy, d_xy, k_xx, k_yy, k_xy)
            1/s and rad^2/s^2. With (c, s) = Delta(1/tau)(cos 2 theta_tau, sin 2 theta_tau)
            + D_4 (cos(4 theta_tau4 - 2 theta), sin(4 theta_tau4 - 2 theta)):
            d_xx = 2/tau + c, d_yy = 2/tau - c, d_xy = s; likewise the stiffness
            with (c_w, s_w) = Delta w (cos 2 theta_w, sin 2 theta_w) + Delta w_4 (...):
            k_xx = w^2 - w c_w, k_yy = w^2 + w c_w, k_xy = -w s_w.
        """
        d, w = 2 * self.mean_decay_rate, self.omega
        (c, s), (cw, sw) = self.anisotropy_phasors(pattern_angle)
        return (d + c, d - c, s, w * w - w * cw, w * w + w * cw, -w * sw)

    def anisotropy_phasors(self, pattern_angle: float = 0.0) -> tuple[tuple[float, float], tuple[float, float]]:
        """(c, s) of the damping anisotropy (1/s) and (c_w, s_w) of the frequency split (rad/s) at theta.

        Parameters
        ----------
        pattern_angle : float
            theta, rad (see :meth:`pendulum_coefficients`).

        Returns
        -------
        ((c, s), (c_w, s_w)) : tuple of tuple of float
        """
        pd, pk = 4 * self.theta_tau4 - 2 * pattern_angle, 4 * self.theta_omega4 - 2 * pattern_angle
        dm, d4 = self.damping_mismatch, self.damping_harmonic4
        dw, w4 = self.frequency_mismatch_rad, self.frequency_harmonic4_rad
        return (
            (
                dm * math.cos(2 * self.theta_tau) + d4 * math.cos(pd),
                dm * math.sin(2 * self.theta_tau) + d4 * math.sin(pd),
            ),
            (
                dw * math.cos(2 * self.theta_omega) + w4 * math.cos(pk),
                dw * math.sin(2 * self.theta_omega) + w4 * math.sin(pk),
            ),
        )

    def replace(self, **changes: float) -> "GyroParameters":
        """A copy with some fields changed (``changes``: field names and their new SI values)."""
        return dataclasses.replace(self, **changes)

    def describe_rows(self) -> list[tuple[str, float | str, str]]:
        """Rows of ``cvgnav params``: (label, value in file units, unit), fields then derived quantities.

        Returns
        -------
        list of (str, float or str, str)
        """
        rows: list[tuple[str, float | str, str]] = [(f.label, getattr(self, f.name) / f.factor, f.unit) for f in FIELDS]
        rows += [
            ("tau (mean)", self.tau, "s"),
            ("tau_1 / tau_2", f"{self.tau_1:.6g} / {self.tau_2:.6g}", "s"),
            ("damping mismatch D(1/tau)", self.damping_mismatch, "1/s"),
            ("frequency mismatch dw", self.frequency_mismatch_rad, "rad/s"),
            ("damping lock-in rate D(1/tau)/(2k)", self.lock_in_rate / DEG, "deg/s"),
            ("frequency dead zone dw/(2k)", self.dead_zone_rate / DEG, "deg/s"),
            ("error amplitude at 180 deg/s", self.error_amplitude(180 * DEG) / DEG, "deg"),
        ]
        return rows

    def to_toml(self) -> str:
        """The parameters as TOML text, in file units (deg, deg/h, deg/sqrt(h), ppm, degC).

        Returns
        -------
        str
        """
        blocks = ["\n".join([f"[{t}]", *(f"{k} = {v!r}" for k, v in c.items())]) for t, c in self.to_dict().items()]
        return "# cvgnav gyro parameters\n" + "\n\n".join(blocks) + "\n"

    def to_dict(self) -> dict:
        """Nested dictionary in file units, as written to TOML and JSON sidecars.

        Returns
        -------
        dict
            ``{table: {key: value}}``.
        """
        out: dict[str, dict[str, float]] = {table: {} for table in _TABLES}
        for f in FIELDS:
            out[f.table][f.key] = float(getattr(self, f.name) / f.factor)
        return out

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "parameters") -> "GyroParameters":
        """Build from the nested file-unit dictionary of :meth:`to_dict`.

        Missing keys take the seed defaults. A ``[geometry]`` table
        (``mode``, ``radius_mm``, ``height_mm``) may give the Bryan factor by
        the cylinder formula instead of ``bryan_factor``.

        Parameters
        ----------
        data : dict
            ``{table: {key: value}}`` in file units.
        source : str
            Where it came from, for the messages.

        Returns
        -------
        GyroParameters
        """
        keys = {(f.table, f.key): f for f in FIELDS}
        allowed = {*_TABLES, "geometry"}
        values: dict[str, float] = {}
        for table, content in data.items():
            if table not in allowed:
                raise InputError(f"{source}: unknown table [{table}] (expected one of {sorted(allowed)})")
            if not isinstance(content, dict):
                raise InputError(f"{source}: [{table}] must be a table")
            if table == "geometry":
                values.setdefault("bryan_factor", _geometry_bryan_factor(content, source))
                continue
            for key, value in content.items():
                field = keys.get((table, key))
                if field is None:
                    raise InputError(f"{source}: unknown key {key!r} in [{table}]")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise InputError(f"{source}: {key} must be a number, got {value!r:.40}")
                if isinstance(value, int) and abs(value) > 1e300:  # float() would overflow
                    raise InputError(f"{source}: {key} is far out of range, got {value!r:.40}")
                values[field.name] = float(value) * field.factor
        if "bryan_factor" in data.get("resonator", {}):
            values["bryan_factor"] = float(data["resonator"]["bryan_factor"])
        try:
            return cls(**values)
        except (InputError, OverflowError) as exc:
            raise InputError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "GyroParameters":
        """Read parameters from a TOML file (see :meth:`to_toml` for the layout).

        Parameters
        ----------
        path : str or Path
            The file.

        Returns
        -------
        GyroParameters
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(f"{path}: cannot read gyro parameters: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise InputError(f"{path}: gyro parameters are not UTF-8 text") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_dict(data, source=str(path))


def _geometry_bryan_factor(content: dict, source: str) -> float:
    """The Bryan factor of a ``[geometry]`` table (mode, radius_mm, height_mm), every value checked."""
    unknown = set(content) - {"mode", "radius_mm", "height_mm"}
    if unknown:
        raise InputError(f"{source}: unknown key {sorted(unknown)[0]!r} in [geometry]")
    mode = content.get("mode", 2)
    if isinstance(mode, float) and mode.is_integer():
        mode = int(mode)
    for key in ("radius_mm", "height_mm"):
        value = content.get(key, 1.0)
        if not isinstance(value, bool) and isinstance(value, int) and abs(value) > 1e300:
            raise InputError(f"{source}: bad [geometry]: {key} is far out of range")
    try:
        radius = validate.finite("[geometry] radius_mm", content.get("radius_mm", 13.0))
        height = validate.finite("[geometry] height_mm", content.get("height_mm", 20.0))
        return bryan_factor_cylinder(mode, radius * 1e-3, height * 1e-3)
    except InputError as exc:
        raise InputError(f"{source}: bad [geometry]: {exc}") from None


SEED_GYRO = GyroParameters()
"""The thesis's gyro (DESIGN 2.1), the default everywhere."""
