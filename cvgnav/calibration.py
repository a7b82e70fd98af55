"""Calibrations that travel: save the periodic-bias parameters, apply them, refine them in run.

A navigation engineer calibrates a gyro on the turntable once, then uses it
where there is no turntable. A :class:`Calibration` is the estimate of the
gyro's periodic-bias parameters with their full covariance, in the EKF's
parameterisation: the rows of :data:`cvgnav.ekf_model.STATES` marked
``parameter`` (names, order and SI units come from that table):

=========================  =====  ==========================================
state                      unit   meaning
=========================  =====  ==========================================
``damping_mismatch_cos``   1/s    c = Delta(1/tau) cos 2 theta_tau
``damping_mismatch_sin``   1/s    s = Delta(1/tau) sin 2 theta_tau
``drift``                  rad/s  constant drift of the indicated angle
``harmonic4_cos/sin``      1/s    optional 4-theta term
``bryan_factor_error``     1      optional relative error of k
=========================  =====  ==========================================

File format (JSON, ``"format": "cvgnav-calibration"``, ``"version": 1``)
------------------------------------------------------------------------
``states`` (names above, in order), ``units``, ``estimate`` (SI), ``covariance``
(full, SI), ``bryan_factor`` (k the parameters were estimated with),
``theta_reference`` (``"pattern_angle_deg"``: theta_tau from the X electrode,
the log had the pattern angle; ``"first_sample"``: relative to the log's
first sample), ``readout_noise_deg``, ``method`` (``ekf``, ``lsq``), ``filter_settings``,
``source_log``, ``source_log_sha256``, ``created_utc``, ``temperature_reference_c`` and
a ``summary`` (DESIGN 5.2 keys). Readers refuse any other format or version.

Applying (:func:`apply_calibration`)
------------------------------------
The calibration becomes the EKF's prior: x0 = (0, estimate), P0 =
blockdiag(sigma_e0^2, covariance); with reference segments the filter refines
it, without it only predicts (the parameter covariance propagates into
``corrected_angle_sigma_deg``; the angle relative to the first sample,
sigma_e0 ~ 0). Temperature coefficients travel with their T_0
(``temperature_reference_c``), which the filter of the new log then uses.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cvgnav import ekf, results, validate
from cvgnav.ekf_model import STATES, EkfSettings, active_states, damping_mismatch_estimate
from cvgnav.errors import InputError
from cvgnav.units import DEG, DEG_PER_H

if TYPE_CHECKING:  # pragma: no cover
    from cvgnav.logio import TurntableLog

FORMAT = "cvgnav-calibration"
VERSION = 1
UNITS = {spec.name: spec.unit for spec in STATES if spec.parameter}
"""SI unit of every state a calibration may carry (from the state table)."""
REQUIRED_STATES = tuple(spec.name for spec in STATES if spec.parameter and spec.option is None)
"""The states every calibration carries, first and in this order."""
MAGNITUDE_LIMITS = {"1/s": 100.0, "rad/s": 1.0, "1": 0.5, "1/s/K": 10.0}
"""Largest |estimate| and 1 sigma by state unit (SI): a 100 1/s damping phasor, 1 rad/s of drift, a 50 %
relative error or 10 1/s per K is no gyro's; past these a file is refused, not propagated into NaN."""
STATE_LIMITS = {"frequency_mismatch_cos": 100.0, "frequency_mismatch_sin": 100.0}
"""Limits by state where its unit's does not fit (SI): 16 Hz (100 rad/s) of frequency split is no gyro's."""
BRYAN_FACTOR_TOLERANCE = 1e-6
"""Relative difference of k above which a calibration does not fit a log."""
ANGLE_FLOOR = 1e-9
"""Prior 1 sigma of the angle error at the first sample of a log without reference, rad."""


def file_digest(path: Path | None) -> str | None:
    """SHA-256 of a file, or None.

    Parameters
    ----------
    path : Path or None
        The file.

    Returns
    -------
    str or None
        Hex digest (None: no such file).
    """
    if path is None or not Path(path).is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Calibration:
    """Periodic-bias parameters of one gyro with their full covariance (SI).

    Attributes
    ----------
    states : tuple of str
        Parameter names, in order (module table).
    estimate : ndarray, shape (m,)
        Estimates, SI.
    covariance : ndarray, shape (m, m)
        Full covariance, SI.
    bryan_factor : float
        k the parameters were estimated with.
    theta_reference : str
        ``"pattern_angle_deg"`` or ``"first_sample"`` (what theta_tau is measured from).
    readout_noise : float
        Readout noise of the calibration log, rad.
    method : str
        ``"ekf"`` or ``"lsq"``.
    filter_settings : dict
        The EKF knobs used (empty for lsq).
    source_log, source_log_sha256, created_utc : str or None
        Where the calibration came from, and when.
    temperature_reference : float or None
        T_0, degC, at which (c, s) and d hold when the temperature
        coefficients are carried (file key ``temperature_reference_c``; :mod:`cvgnav.ekf_temperature`).
    """

    states: tuple[str, ...]
    estimate: np.ndarray
    covariance: np.ndarray
    bryan_factor: float
    theta_reference: str
    readout_noise: float
    method: str
    filter_settings: dict = field(default_factory=dict)
    source_log: str | None = None
    source_log_sha256: str | None = None
    created_utc: str | None = None
    temperature_reference: float | None = None

    def __post_init__(self):
        m = len(self.states)
        est = np.asarray(self.estimate, dtype=float)
        cov = np.asarray(self.covariance, dtype=float)
        if tuple(self.states[: len(REQUIRED_STATES)]) != REQUIRED_STATES:
            raise InputError(f"calibration states must start with {', '.join(REQUIRED_STATES)}")
        unknown = [s for s in self.states if s not in UNITS]
        if unknown:
            raise InputError(f"calibration has an unknown state {unknown[0]!r}")
        if est.shape != (m,) or cov.shape != (m, m):
            raise InputError(f"calibration estimate/covariance must have shapes ({m},) and ({m}, {m})")
        if not (np.all(np.isfinite(est)) and np.all(np.isfinite(cov))):
            raise InputError("calibration estimate and covariance must be finite")
        for i, name in enumerate(self.states):
            limit = STATE_LIMITS.get(name, MAGNITUDE_LIMITS.get(UNITS[name]))
            if limit is not None and not (abs(est[i]) <= limit and cov[i, i] <= limit**2):
                raise InputError(
                    f"calibration {name} = {est[i]:.6g} {UNITS[name]} (1 sigma {np.sqrt(max(cov[i, i], 0.0)):.3g}) "
                    f"is outside what a gyro can have (|value| and 1 sigma at most {limit:g} {UNITS[name]})"
                )
        scale = max(float(np.max(np.abs(np.diag(cov)))) if m else 0.0, 1e-300)  # round-off is relative to it
        if (
            not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-9 * scale)
            or np.min(np.linalg.eigvalsh(cov)) < -1e-12 * scale
        ):
            raise InputError("calibration covariance must be symmetric positive semi-definite")
        if "damping_mismatch_temperature_cos" in self.states and self.temperature_reference is None:
            raise InputError("calibration carries temperature coefficients but no temperature_reference_c")
        validate.bryan_factor(self.bryan_factor, source="calibration")
        if self.theta_reference not in (results.PATTERN_ANGLE_LOGGED, results.FIRST_SAMPLE):
            raise InputError(f"calibration theta_reference {self.theta_reference!r} is not known")
        object.__setattr__(self, "estimate", est)
        object.__setattr__(self, "covariance", 0.5 * (cov + cov.T))

    # --- the parameters in user terms ------------------------------------------------
    def summary(self) -> dict:
        """DESIGN 5.2 keys: Delta(1/tau), theta_tau, drift and their 1 sigma.

        Returns
        -------
        dict
            ``method``, ``damping_mismatch_per_s``, ``theta_tau_deg``,
            ``drift_deg_per_h`` with their sigma, ``bryan_factor``, ``theta_reference``.
        """
        est = damping_mismatch_estimate(self.estimate, self.covariance, self.states)
        i_drift = self.states.index("drift")
        return {
            "method": self.method,
            "damping_mismatch_per_s": est["damping_mismatch"],
            "damping_mismatch_sigma_per_s": est["damping_mismatch_sigma"],
            "theta_tau_deg": est["theta_tau"] / DEG,
            "theta_tau_sigma_deg": est["theta_tau_sigma"] / DEG,
            "drift_deg_per_h": float(self.estimate[i_drift]) / DEG_PER_H,
            "drift_sigma_deg_per_h": math.sqrt(self.covariance[i_drift, i_drift]) / DEG_PER_H,
            "bryan_factor": self.bryan_factor,
            "theta_reference": self.theta_reference,
        } | ({} if self.temperature_reference is None else {"temperature_reference_c": self.temperature_reference})

    # --- construction ------------------------------------------------------------------
    @classmethod
    def from_ekf(cls, correction: ekf.EkfCorrection, log: TurntableLog | None = None) -> Calibration:
        """The parameter block of an EKF run's final estimate (the angle error is dropped).

        Parameters
        ----------
        correction : EkfCorrection or StreamResult
            A filter run (its ``model``, ``settings``, ``pattern_angle_logged``
            and :meth:`~cvgnav.ekf.EkfCorrection.parameter_estimate`).
        log : TurntableLog, optional
            The log it ran on (provenance).

        Returns
        -------
        Calibration
        """
        x, P = correction.parameter_estimate()
        model = correction.model
        keep = [i for i, spec in enumerate(model.states) if spec.parameter]
        settings = {k: v for k, v in correction.settings.__dict__.items()}
        return cls(
            states=tuple(model.state_names[i] for i in keep),
            estimate=x[keep],
            covariance=P[np.ix_(keep, keep)],
            bryan_factor=model.bryan_factor,
            theta_reference=results.theta_tau_reference(correction.pattern_angle_logged),
            readout_noise=correction.model.readout_noise,
            method="ekf",
            filter_settings=settings,
            temperature_reference=model.temperature_reference if math.isfinite(model.temperature_reference) else None,
            **_provenance(log),
        )

    @classmethod
    def from_lsq(cls, result, log: TurntableLog | None = None) -> Calibration:
        """From a :class:`cvgnav.batch.LsqResult`: (Delta, theta_tau, D) mapped to (c, s, D).

        The covariance goes through the Jacobian of c = Delta cos 2 theta_tau,
        s = Delta sin 2 theta_tau (first order). The fitted offset (and scale,
        when fitted) belong to that log and are not carried.

        Parameters
        ----------
        result : LsqResult
            The least-squares fit (``parameter_names``, ``parameters``,
            ``covariance``, ``bryan_factor``, ``theta_tau_origin``, ``residual_std``).
        log : TurntableLog, optional
            The log it ran on (provenance).

        Returns
        -------
        Calibration
        """
        names = list(result.parameter_names)
        idx = [names.index(n) for n in ("damping_mismatch", "theta_tau", "drift")]
        amp, th, drift = (float(result.parameters[i]) for i in idx)
        cov = np.asarray(result.covariance, dtype=float)[np.ix_(idx, idx)]
        c2, s2 = math.cos(2 * th), math.sin(2 * th)
        J = np.array([[c2, -2 * amp * s2, 0.0], [s2, 2 * amp * c2, 0.0], [0.0, 0.0, 1.0]])
        return cls(
            states=REQUIRED_STATES,
            estimate=np.array([amp * c2, amp * s2, drift]),
            covariance=J @ cov @ J.T,
            bryan_factor=float(result.bryan_factor),
            theta_reference=results.theta_tau_reference(result.theta_tau_origin == "logged pattern angle"),
            readout_noise=float(result.residual_std),
            method="lsq",
            **_provenance(log),
        )

    # --- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON document (module notes).

        Returns
        -------
        dict
        """
        return {
            "format": FORMAT,
            "version": VERSION,
            "created_utc": self.created_utc,
            "method": self.method,
            "source_log": self.source_log,
            "source_log_sha256": self.source_log_sha256,
            "bryan_factor": self.bryan_factor,
            "theta_reference": self.theta_reference,
            "readout_noise_deg": self.readout_noise / DEG,
            "states": list(self.states),
            "units": {s: UNITS[s] for s in self.states},
            "estimate": [float(v) for v in self.estimate],
            "covariance": [[float(v) for v in row] for row in self.covariance],
            "filter_settings": self.filter_settings,
            "temperature_reference_c": self.temperature_reference,
            "summary": self.summary(),
        }

    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write the calibration JSON atomically (never over a file without ``force``).

        Parameters
        ----------
        path : str or Path
            The JSON document to write (:meth:`to_dict`).
        force : bool
            Overwrite a calibration already there.

        Returns
        -------
        Path
            Where it went.
        """
        from cvgnav.logio import write_json

        return write_json(self.to_dict(), path, force=force)

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "calibration") -> Calibration:
        """Parse and check a calibration document.

        Parameters
        ----------
        data : dict
            The JSON document.
        source : str
            Where it came from, for messages.

        Returns
        -------
        Calibration
        """
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise InputError(f'{source}: not a cvgnav calibration (no "format": "{FORMAT}")')
        version = data.get("version")
        if version != VERSION:
            raise InputError(
                f"{source}: calibration format version {version!r} is not known (this cvgnav reads version {VERSION})"
            )
        try:
            return cls(
                states=tuple(str(s) for s in data["states"]),
                estimate=np.asarray(data["estimate"], dtype=float),
                covariance=np.asarray(data["covariance"], dtype=float),
                bryan_factor=float(data["bryan_factor"]),
                theta_reference=str(data["theta_reference"]),
                readout_noise=float(data.get("readout_noise_deg") or 0.0) * DEG,
                method=str(data.get("method", "unknown")),
                filter_settings=dict(data.get("filter_settings") or {}),
                source_log=data.get("source_log"),
                source_log_sha256=data.get("source_log_sha256"),
                created_utc=data.get("created_utc"),
                temperature_reference=None if (t0 := data.get("temperature_reference_c")) is None else float(t0),
            )
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
        except KeyError as exc:
            raise InputError(f"{source}: calibration lacks the key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"{source}: malformed calibration: {str(exc).splitlines()[0]}") from None

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration file; one clear error for anything that is not one.

        Parameters
        ----------
        path : str or Path
            The JSON file.

        Returns
        -------
        Calibration
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(f"{path}: calibration file not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(
                f"{path}: not a cvgnav calibration (not readable JSON: {str(exc).splitlines()[0]})"
            ) from None
        return cls.from_dict(data, source=str(path))

    # --- fitting a log -----------------------------------------------------------------
    def check_fits(self, log: TurntableLog, bryan_factor: float) -> None:
        """Refuse (InputError) a log this calibration does not describe.

        Parameters
        ----------
        log : TurntableLog
            The log (or its first rows): its name and whether it logs the pattern angle.
        bryan_factor : float
            k of the log.
        """
        if abs(bryan_factor - self.bryan_factor) > BRYAN_FACTOR_TOLERANCE * self.bryan_factor:
            raise InputError(
                f"calibration was made with Bryan factor k = {self.bryan_factor:.6g} but the log "
                f"{log.name} uses k = {bryan_factor:.6g}: not the same gyro model (give --bryan-factor "
                "if the log's k is wrong)"
            )
        if self.theta_reference == results.PATTERN_ANGLE_LOGGED and not log.has_pattern_angle:
            raise InputError(
                f"calibration measures theta_tau from the X electrode (its log had pattern_angle_deg) but "
                f"{log.name} has no pattern_angle_deg: the bias cannot be placed in this log's pattern angle"
            )
        if self.theta_reference == results.FIRST_SAMPLE and log.has_pattern_angle:
            raise InputError(
                f"calibration measures theta_tau from its log's first pattern angle (that log had no "
                f"pattern_angle_deg) but {log.name} logs the pattern angle: recalibrate on a log with "
                "pattern_angle_deg"
            )

    def prior(self, settings: EkfSettings, *, has_reference: bool) -> tuple[np.ndarray, np.ndarray]:
        """(x0, P0) of the EKF for ``settings``, with this calibration as the parameter prior.

        Parameters
        ----------
        settings : EkfSettings
            The filter's knobs (which states, the defaults of those the calibration lacks).
        has_reference : bool
            Whether the log has reference samples: a diffuse angle prior; else
            the angle is relative to the first sample (:data:`ANGLE_FLOOR`).

        Returns
        -------
        x0 : ndarray, shape (n,)
        P0 : ndarray, shape (n, n)
            In the layout of the filter's states (:func:`cvgnav.ekf_model.active_states`), SI.
        """
        states = active_states(settings)
        n = len(states)
        x0 = np.zeros(n)
        P0 = np.zeros((n, n))
        where = {s: i for i, s in enumerate(self.states)}
        for i, spec in enumerate(states):
            if not spec.parameter:  # the angle error belongs to the log, not to the gyro
                P0[i, i] = spec.prior_sigma(settings) ** 2 if has_reference else ANGLE_FLOOR**2
            elif spec.name in where:
                x0[i] = self.estimate[where[spec.name]]
                for j, other in enumerate(states):
                    if other.name in where:
                        P0[i, j] = self.covariance[where[spec.name], where[other.name]]
            else:
                P0[i, i] = spec.prior_sigma(settings) ** 2
        return x0, P0


def filter_prior(
    calibration: Calibration, settings: EkfSettings | None = None, *, has_reference: bool, inflation: float = 1.0
) -> tuple[EkfSettings, tuple[np.ndarray, np.ndarray]]:
    """The filter settings and prior (x0, P0) that put ``calibration`` in front of a log.

    The optional states the calibration carries are switched on; its
    covariance is scaled by ``inflation`` squared (an aged calibration).

    Parameters
    ----------
    calibration : Calibration
        The saved parameters.
    settings : EkfSettings, optional
        The filter's knobs; default :class:`~cvgnav.ekf_model.EkfSettings`.
    has_reference : bool
        Whether the log has reference samples (:meth:`Calibration.prior`).
    inflation : float
        Scale of the calibration's 1 sigma, > 0.

    Returns
    -------
    settings : EkfSettings
        ``settings`` with the calibration's optional states switched on.
    prior : (x0, P0)
        Shapes (n,) and (n, n), SI: for :func:`cvgnav.ekf.assemble_filter`.
    """
    if not inflation > 0:
        raise InputError(f"calibration inflation must be positive, got {inflation}")
    from cvgnav import model_selection

    settings = settings or EkfSettings()
    # a calibration fixes the error model: its states, plus any the user switched on or named;
    # there is no selection from the data, whose prior would not fit the calibration's
    carried = model_selection.groups_of(calibration.states)
    if settings.model == "auto":
        knobs_on = [g for g, knob in model_selection.option_groups().items() if getattr(settings, knob)]
        groups = tuple(set(carried) | set(knobs_on))
    else:
        groups = model_selection.parse_model(settings.model)
        missing = [g for g in carried if g not in groups]
        if missing:
            raise InputError(
                f"the calibration carries {', '.join(missing)}, which the model {settings.model!r} lacks: "
                f"give a model with it (e.g. model={model_selection.model_name(tuple(set(groups) | set(carried)))})"
            )
    settings = model_selection.resolve_settings(settings.replace(model=model_selection.model_name(groups)))
    if calibration.temperature_reference is not None and settings.temperature_coefficients is not False:
        # its (c, s) hold at its T_0, and its coefficients carry them to the log's temperatures
        settings = settings.replace(
            temperature_coefficients=True, temperature_reference_c=calibration.temperature_reference
        )
    x0, P0 = calibration.prior(settings, has_reference=has_reference)
    block = [i for i, spec in enumerate(active_states(settings)) if spec.parameter]
    P0[np.ix_(block, block)] *= inflation**2
    return settings, (x0, P0)


def start_filter(
    calibration: Calibration,
    *,
    readout_noise: float,
    has_reference: bool = False,
    settings: EkfSettings | None = None,
    theta_origin: float = 0.0,
    inflation: float = 1.0,
) -> tuple[ekf.EkfModel, ekf.FilterState]:
    """An EKF model and prior state from a calibration, for sample-by-sample use.

    Feed the result to :func:`cvgnav.ekf.step` one sample at a time (inside a
    navigation filter, say); it gives the numbers :func:`apply_calibration`
    gives on the whole log.

    Parameters
    ----------
    calibration : Calibration
        The saved parameters.
    readout_noise : float
        sigma_r of the gyro's indicated angle, rad.
    has_reference : bool
        Whether reference samples will come (diffuse angle prior) or not
        (angle relative to the first sample).
    settings : EkfSettings, optional
        The filter's knobs.
    theta_origin : float
        Pattern angle of the first sample, rad (used by the Bryan-factor-error state).
    inflation : float
        Scale of the calibration's 1 sigma.

    Returns
    -------
    (EkfModel, FilterState)
    """
    settings, prior = filter_prior(calibration, settings, has_reference=has_reference, inflation=inflation)
    setup = ekf.assemble_filter(
        bryan_factor=calibration.bryan_factor,
        theta_origin=theta_origin,
        settings=settings,
        readout_noise=readout_noise,
        prior=prior,
    )
    return setup.model, setup.state


def _provenance(log) -> dict:
    path = getattr(log, "path", None)
    return {
        "source_log": str(path) if path is not None else (None if log is None else log.name),
        "source_log_sha256": file_digest(path),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def apply_calibration(
    log: TurntableLog,
    calibration: Calibration,
    *,
    bryan_factor: float | None = None,
    settings: EkfSettings | None = None,
    smooth: bool = False,
    inflation: float = 1.0,
) -> ekf.EkfCorrection:
    """Correct a log with a saved calibration as the filter's prior.

    Parameters
    ----------
    log : TurntableLog
        With reference segments the calibration is refined (in-run
        calibration); with none it is applied, and its covariance propagates
        into the corrected angle's sigma.
    calibration : Calibration
        The saved parameters.
    bryan_factor : float, optional
        k of the log (default ``log.bryan_factor()``); must match the calibration's.
    settings : EkfSettings, optional
        Filter knobs; by default the defaults, with the optional states the
        calibration carries switched on.
    smooth : bool
        Add the RTS pass.
    inflation : float
        Scale the calibration's 1 sigma by this factor (covariance by its
        square), for a calibration that may have aged.

    Returns
    -------
    EkfCorrection
    """
    k = log.bryan_factor(bryan_factor)
    calibration.check_fits(log, k)
    # the log's own measurements (efforts, stationary rows) refine the calibration too: decided here,
    # before the prior fixes the layout
    settings = ekf.resolve_measurements(settings or EkfSettings(), ekf.filter_inputs(log, k))
    settings, prior = filter_prior(
        calibration, settings, has_reference=bool(np.any(log.reference_mask)), inflation=inflation
    )
    return ekf.correct_log(log, bryan_factor=k, smooth=smooth, settings=settings, prior=prior)
