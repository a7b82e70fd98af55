"""Gyro parameters: the truth that drives the simulators.

The resonator of DESIGN 2.1 and the error sources of its readout, as one
frozen object in SI units with every derived quantity as a property, read
and written as TOML (degrees and deg/h at the file boundary).

This object is the *truth*; the filter's model of the gyro is a separate
object (``cvgnav.ekf``), as the filter must not peek at the truth.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H, DEG_PER_RT_H  # noqa: F401  (re-exported for old imports)


def bryan_factor_cylinder(mode: int = 2, radius: float = 0.013, height: float = 0.020) -> float:
    """Bryan (angular gain) factor of a cylindrical resonator.

    Parameters
    ----------
    mode : int
        Circumferential mode number n (2 for the usual wine-glass mode).
    radius, height : float
        Resonator radius r and height h, m.

    Returns
    -------
    float
        k, dimensionless.

    Notes
    -----
    Thesis eq. 2.9:

    .. math:: k = \\frac{n}{n^2 + 1 + \\frac{3}{n^2} (r/h)^2}

    For n = 2, r = 13 mm, h = 20 mm this gives k = 0.3762 (the thesis's 0.38).
    """
    if mode < 1:
        raise InputError(f"mode number must be >= 1, got {mode}")
    if radius <= 0 or height <= 0:
        raise InputError(f"radius and height must be positive, got r={radius}, h={height}")
    n = float(mode)
    return n / (n * n + 1.0 + (3.0 / (n * n)) * (radius / height) ** 2)


#: Readout noise that makes the thesis's figure of merit (3.79) come out on the
#: seed gyro at 180 deg/s: for a sinusoid of amplitude A under white noise
#: sigma, std(err)/std(err1) = sqrt(A^2/2 + sigma^2)/sigma, so
#: sigma = A / sqrt(2 (3.79^2 - 1)) = 0.450 deg / 5.17 = 0.087 deg.
THESIS_LIKE_READOUT_NOISE_DEG = 0.087


@dataclass(frozen=True)
class GyroParameters:
    """Whole-angle gyro: resonator and readout errors (truth), SI units.

    Parameters
    ----------
    resonant_frequency : float
        Mean resonant frequency f_r, Hz.
    quality_factor : float
        Mean quality factor Q.
    quality_factor_mismatch : float
        Q mismatch Delta Q: Q_1 = Q - Delta Q / 2 along theta_tau.
    frequency_mismatch : float
        Delta f = f_2 - f_1, Hz.
    bryan_factor : float
        Angular gain k.
    theta_tau : float
        Axis of the shorter time constant tau_1, rad from the X electrode.
    theta_omega : float
        Axis of the lower frequency omega_1, rad.
    drift : float
        Constant drift of the indicated case angle, rad/s.
    readout_noise : float
        White noise on the indicated angle, rad (1 sigma per sample).
    angle_random_walk : float
        Angle random walk of the indicated angle, rad/sqrt(s).
    quantization : float
        LSB of the indicated angle, rad (0: none).
    """

    resonant_frequency: float = 4000.0
    quality_factor: float = 3.0e4
    quality_factor_mismatch: float = 1.0e3
    frequency_mismatch: float = 0.03
    bryan_factor: float = bryan_factor_cylinder()
    theta_tau: float = 15.0 * DEG
    theta_omega: float = 40.0 * DEG
    drift: float = 0.0
    readout_noise: float = THESIS_LIKE_READOUT_NOISE_DEG * DEG
    angle_random_walk: float = 0.0
    quantization: float = 0.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"gyro parameter {field.name} must be a finite number, got {value!r}")
        if self.resonant_frequency <= 0:
            raise InputError(f"resonant_frequency must be positive, got {self.resonant_frequency}")
        if self.quality_factor <= 0:
            raise InputError(f"quality_factor must be positive, got {self.quality_factor}")
        if abs(self.quality_factor_mismatch) >= 2.0 * self.quality_factor:
            raise InputError(
                f"|quality_factor_mismatch| must be below 2 Q = {2 * self.quality_factor:g}, "
                f"got {self.quality_factor_mismatch}"
            )
        if not 0.0 < self.bryan_factor <= 1.0:
            raise InputError(f"bryan_factor must lie in (0, 1], got {self.bryan_factor}")
        for name in ("readout_noise", "angle_random_walk", "quantization"):
            if getattr(self, name) < 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)}")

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
    def lock_in_rate(self) -> float:
        """Damping lock-in rate |Delta(1/tau)| / (2k), rad/s (case rate)."""
        return abs(self.damping_mismatch) / (2.0 * self.bryan_factor)

    @property
    def dead_zone_rate(self) -> float:
        """Frequency-split dead zone |Delta omega| / (2k), rad/s, without quadrature control."""
        return abs(self.frequency_mismatch_rad) / (2.0 * self.bryan_factor)

    def error_amplitude(self, rate: float) -> float:
        """Amplitude of the periodic case-angle error at a constant rate, rad.

        Notes
        -----
        DESIGN 2.4: :math:`\\Delta(1/\\tau) / (4 k^2 \\Omega)` (thesis eq. 3.10
        divided by k to go from pattern angle to case angle).
        """
        return abs(self.damping_mismatch) / (4.0 * self.bryan_factor**2 * abs(rate))

    def mean_precession_rate(self, rate: float) -> float:
        """Mean pattern precession rate above lock-in, rad/s (0 inside lock-in).

        Notes
        -----
        Adler equation: :math:`-\\mathrm{sgn}(\\Omega)\\sqrt{(k\\Omega)^2 - (\\Delta(1/\\tau)/2)^2}`.
        """
        kw = self.bryan_factor * rate
        half = 0.5 * self.damping_mismatch
        if abs(kw) <= abs(half):
            return 0.0
        return -math.copysign(math.sqrt(kw * kw - half * half), rate)

    def pendulum_coefficients(self) -> tuple[float, float, float, float, float, float]:
        """Damping and stiffness coefficients of the fast equations (DESIGN 2.2).

        Returns
        -------
        (d_xx, d_yy, d_xy, k_xx, k_yy, k_xy)
            1/s and rad^2/s^2:
            d_xx = 2/tau + Delta(1/tau) cos 2 theta_tau, d_yy = 2/tau - Delta(1/tau) cos 2 theta_tau,
            d_xy = Delta(1/tau) sin 2 theta_tau, k_xx = w^2 - w Delta w cos 2 theta_w,
            k_yy = w^2 + w Delta w cos 2 theta_w, k_xy = -w Delta w sin 2 theta_w.
        """
        d, dm, w, dw = 2 * self.mean_decay_rate, self.damping_mismatch, self.omega, self.frequency_mismatch_rad
        c2t, s2t = math.cos(2 * self.theta_tau), math.sin(2 * self.theta_tau)
        c2w, s2w = math.cos(2 * self.theta_omega), math.sin(2 * self.theta_omega)
        return (d + dm * c2t, d - dm * c2t, dm * s2t, w * w - w * dw * c2w, w * w + w * dw * c2w, -w * dw * s2w)

    def replace(self, **changes: float) -> "GyroParameters":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # --- TOML ----------------------------------------------------------------
    def to_toml(self) -> str:
        """The parameters as TOML text, in file units (deg, deg/h, deg/sqrt(h))."""
        lines = ["# cvgnav gyro parameters", "[resonator]"]
        for key, value in self._file_values()["resonator"].items():
            lines.append(f"{key} = {value!r}")
        lines += ["", "[errors]"]
        for key, value in self._file_values()["errors"].items():
            lines.append(f"{key} = {value!r}")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        """Nested dictionary in file units, as written to TOML and JSON sidecars."""
        return self._file_values()

    def _file_values(self) -> dict:
        return {
            "resonator": {
                "resonant_frequency_hz": float(self.resonant_frequency),
                "quality_factor": float(self.quality_factor),
                "quality_factor_mismatch": float(self.quality_factor_mismatch),
                "frequency_mismatch_hz": float(self.frequency_mismatch),
                "bryan_factor": float(self.bryan_factor),
                "theta_tau_deg": float(self.theta_tau / DEG),
                "theta_omega_deg": float(self.theta_omega / DEG),
            },
            "errors": {
                "drift_deg_per_h": float(self.drift / DEG_PER_H),
                "readout_noise_deg": float(self.readout_noise / DEG),
                "angle_random_walk_deg_per_rt_h": float(self.angle_random_walk / DEG_PER_RT_H),
                "quantization_deg": float(self.quantization / DEG),
            },
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "parameters") -> "GyroParameters":
        """Build from the nested file-unit dictionary of :meth:`to_dict`.

        Missing keys take the seed defaults. A ``[geometry]`` table
        (``mode``, ``radius_mm``, ``height_mm``) may give the Bryan factor by
        the cylinder formula instead of ``bryan_factor``.
        """
        scale = {
            "resonant_frequency_hz": ("resonant_frequency", 1.0),
            "quality_factor": ("quality_factor", 1.0),
            "quality_factor_mismatch": ("quality_factor_mismatch", 1.0),
            "frequency_mismatch_hz": ("frequency_mismatch", 1.0),
            "bryan_factor": ("bryan_factor", 1.0),
            "theta_tau_deg": ("theta_tau", DEG),
            "theta_omega_deg": ("theta_omega", DEG),
            "drift_deg_per_h": ("drift", DEG_PER_H),
            "readout_noise_deg": ("readout_noise", DEG),
            "angle_random_walk_deg_per_rt_h": ("angle_random_walk", DEG_PER_RT_H),
            "quantization_deg": ("quantization", DEG),
        }
        allowed = {"resonator", "errors", "geometry"}
        values: dict[str, float] = {}
        for table, content in data.items():
            if table not in allowed:
                raise InputError(f"{source}: unknown table [{table}] (expected one of {sorted(allowed)})")
            if not isinstance(content, dict):
                raise InputError(f"{source}: [{table}] must be a table")
            if table == "geometry":
                unknown = set(content) - {"mode", "radius_mm", "height_mm"}
                if unknown:
                    raise InputError(f"{source}: unknown key {sorted(unknown)[0]!r} in [geometry]")
                try:
                    k = bryan_factor_cylinder(
                        int(content.get("mode", 2)),
                        float(content.get("radius_mm", 13.0)) * 1e-3,
                        float(content.get("height_mm", 20.0)) * 1e-3,
                    )
                except (TypeError, ValueError) as exc:
                    raise InputError(f"{source}: bad [geometry]: {exc}") from None
                values.setdefault("bryan_factor", k)
                continue
            for key, value in content.items():
                if key not in scale:
                    raise InputError(f"{source}: unknown key {key!r} in [{table}]")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise InputError(f"{source}: {key} must be a number, got {value!r}")
                name, factor = scale[key]
                values[name] = float(value) * factor
        if "bryan_factor" in data.get("resonator", {}):
            values["bryan_factor"] = float(data["resonator"]["bryan_factor"])
        try:
            return cls(**values)
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "GyroParameters":
        """Read parameters from a TOML file (see :meth:`to_toml` for the layout)."""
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


SEED_GYRO = GyroParameters()
"""The thesis's gyro (DESIGN 2.1), the default everywhere."""
