r"""A calibration as a C header for firmware (``cvgnav calibration export``).

The header carries a :class:`cvgnav.calibration.Calibration` to a gyro's
embedded code: its provenance in a comment, every parameter as a
``#define`` in SI units printed with ``%.17g`` (so that each double
round-trips), the covariance as a row-major initializer list with its
dimension and state names, and the filter's bias model as one inline
function. Arrays are initializer macros (``static const double P[] =
CVGNAV_COVARIANCE;``), so a translation unit that does not use them
compiles without an unused-variable warning.

Notes
-----
The drift rate of the indicated angle at pattern angle theta is the EKF's
process model (docs/ekf.md, :func:`cvgnav.ekf_process.transition`):

.. math:: \dot e(\theta) = -\frac{1 + s_f}{2k}\,(c \sin 2\theta - s \cos 2\theta
          + c_4 \sin 4\theta - s_4 \cos 4\theta) + D

with the 4-theta term and the scale-factor error s_f only where the
calibration carries them. A carried Bryan-factor error epsilon is exported as
a constant and not applied: the filter applies it to the pattern angle about
the first sample of a log, theta = theta_0 + (1 + epsilon)(theta_in - theta_0),
which firmware does before calling the function. The pickoff errors are a
readout term, not a rate, and are exported as constants only.
"""

from __future__ import annotations

import math

from cvgnav import __version__
from cvgnav.calibration import Calibration
from cvgnav.units import DEG

__all__ = ["c_header", "c_number"]

GUARD = "CVGNAV_CALIBRATION_H"


def c_number(value: float) -> str:
    """A finite double as a C literal that round-trips (``%.17g``, always a floating literal).

    Parameters
    ----------
    value : float
        Finite.

    Returns
    -------
    str
    """
    text = format(float(value), ".17g")
    return text if any(ch in text for ch in ".en") else text + ".0"


def _comment(text: str) -> str:
    return str(text).replace("*/", "* /")


def c_header(calibration: Calibration, *, source: str = "calibration") -> str:
    """The C header text of a calibration (module notes).

    Parameters
    ----------
    calibration : Calibration
        The saved parameters (SI).
    source : str
        Where the calibration was read from, for the provenance comment.

    Returns
    -------
    str
        The header, ending with a newline.
    """
    cal, names = calibration, calibration.states
    value = dict(zip(names, (float(v) for v in cal.estimate), strict=True))
    summary = cal.summary()
    m = len(names)
    lines = [
        f"/* cvgnav calibration for firmware, exported by cvgnav {__version__} from {_comment(source)}.",
        f" * source log: {_comment(cal.source_log)}",
        f" * source log SHA-256: {cal.source_log_sha256}",
        f" * calibration created (UTC): {cal.created_utc}; method: {cal.method}",
        f" * Bryan factor k = {c_number(cal.bryan_factor)}; theta reference: {cal.theta_reference}",
        " * Units: SI. Damping-mismatch phasor (c, s) and the 4-theta term in 1/s, drift in rad/s,",
        " * angles in rad, scale-factor, Bryan-factor and pickoff errors dimensionless.",
        " * Drift rate of the indicated angle at pattern angle theta (the EKF's model, docs/ekf.md):",
        " *   -(1 + sf)/(2k) (c sin 2theta - s cos 2theta + c4 sin 4theta - s4 cos 4theta) + D",
        " * with c4, s4 and sf only where the calibration carries them.",
        " */",
        f"#ifndef {GUARD}",
        f"#define {GUARD}",
        "",
        "#include <math.h>",
        "",
        f"#define CVGNAV_BRYAN_FACTOR {c_number(cal.bryan_factor)}",
        f"#define CVGNAV_READOUT_NOISE {c_number(cal.readout_noise)} /* rad */",
        f"#define CVGNAV_DAMPING_MISMATCH {c_number(summary['damping_mismatch_per_s'])} /* Delta(1/tau), 1/s */",
        f"#define CVGNAV_DAMPING_MISMATCH_SIGMA {c_number(summary['damping_mismatch_sigma_per_s'])} /* 1/s */",
        f"#define CVGNAV_THETA_TAU {c_number(summary['theta_tau_deg'] * DEG)} /* rad */",
        f"#define CVGNAV_THETA_TAU_SIGMA {c_number(summary['theta_tau_sigma_deg'] * DEG)} /* rad */",
    ]
    for name in names:
        sigma = math.sqrt(max(float(cal.covariance[names.index(name), names.index(name)]), 0.0))
        lines.append(f"#define CVGNAV_{name.upper()} {c_number(value[name])} /* 1 sigma {c_number(sigma)} */")
        lines.append(f"#define CVGNAV_HAS_{name.upper()} 1")
    covariance = ", ".join(c_number(v) for v in cal.covariance.ravel())
    lines += [
        "",
        f"#define CVGNAV_STATE_COUNT {m}",
        "#define CVGNAV_STATE_NAMES { " + ", ".join(f'"{n}"' for n in names) + " }",
        "#define CVGNAV_ESTIMATE { " + ", ".join(c_number(value[n]) for n in names) + " }",
        f"/* covariance, row-major, {m} x {m}, SI, in CVGNAV_STATE_NAMES order */",
        "#define CVGNAV_COVARIANCE { " + covariance + " }",
        "",
        "/* Drift rate of the indicated angle, rad/s, at pattern angle theta, rad. */",
        "static inline double cvgnav_drift_rate(double theta)",
        "{",
        "    double periodic = CVGNAV_DAMPING_MISMATCH_COS * sin(2.0 * theta)"
        " - CVGNAV_DAMPING_MISMATCH_SIN * cos(2.0 * theta);",
    ]
    if "harmonic4_cos" in value:
        lines.append(
            "    periodic += CVGNAV_HARMONIC4_COS * sin(4.0 * theta) - CVGNAV_HARMONIC4_SIN * cos(4.0 * theta);"
        )
    gain = "(1.0 + CVGNAV_SCALE_FACTOR_ERROR)" if "scale_factor_error" in value else "1.0"
    lines += [
        f"    return -{gain} * periodic / (2.0 * CVGNAV_BRYAN_FACTOR) + CVGNAV_DRIFT;",
        "}",
        "",
        f"#endif /* {GUARD} */",
        "",
    ]
    return "\n".join(lines)
