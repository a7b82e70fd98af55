"""cvgnav: whole-angle Coriolis vibratory gyroscope simulation and periodic-bias correction.

Conventions (stated once, used everywhere)
------------------------------------------
Units
    SI inside the package: seconds, radians, rad/s, 1/s. Files and the command
    line speak degrees, deg/s and deg/h; conversion happens only at the
    boundary (``cvgnav.logio``, ``cvgnav.cli``), and names of non-SI values
    carry a unit suffix (``rate_deg_s``, ``drift_deg_per_h``).
Angles
    ``theta`` is the standing-wave (pattern) angle from the X electrode.
    ``theta_tau`` is the axis of the shorter amplitude time constant tau_1
    (the lower Q), ``theta_omega`` the axis of the lower frequency omega_1.
    The case turns at the table rate ``Omega`` (positive counter-clockwise).
Pattern dynamics (DESIGN 2.4, sign checked against the fast model)
    theta_dot = -k Omega + 1/2 Delta(1/tau) sin 2(theta - theta_tau)
    The indicated case angle is alpha_g = -(theta - theta_0) / k.
    (Delta(1/tau), theta_tau) and (-Delta(1/tau), theta_tau + 90 deg) are the
    same resonator; reports use Delta(1/tau) >= 0 and theta_tau in [-90, 90) deg.
Noise
    Readout noise is a white standard deviation per sample on the indicated
    angle (rad); angle random walk is a root PSD of the rate (rad/sqrt(s)),
    i.e. the angle error grows as ARW * sqrt(t); quantisation is the LSB of the
    indicated angle (rad). Randomness enters only through an explicit
    ``numpy.random.Generator``.

Modules, in dependency order
----------------------------
Foundations: ``units`` (unit constants), ``errors``, ``validate`` (the shared
range checks). The truth and its physics: ``params`` (gyro parameters, one
field table), ``readout`` (the demodulating electronics), ``averaged``
(slow-variable dynamics), ``fast`` (the two-dimensional pendulum at the
carrier), ``ratemode``, ``profiles`` (turntable and temperature profiles,
reference segments), ``simulate`` (the driver). Logs: ``repair`` (repair or
refuse, by rule), ``logio`` (reading), ``staging``, ``tables`` and ``outputs``
(writing, whole or absent). The methods, all returning a ``results``
interface: ``fitting`` and ``thesis`` (the thesis's batch method), ``lsq``
(physics least squares), the filter ``ekf_states`` (its one state table),
``ekf_model``, ``ekf_kernel``, ``ekf_run``, ``smoother``, ``filterpy_ekf`` (a
filterpy block), ``ekf`` (assembly and the log-level correction), ``stream``,
``calibration``; statistics: ``consistency``, ``monte_carlo``, ``study`` (the montecarlo command), ``allan``.
On top: ``workflow`` (the one policy of every command), ``compare``,
``plots``, ``report_figures``, ``report``, ``demo``, and the command line
``cli``, which only parses and prints.
"""

__version__ = "0.1.0"

from cvgnav import numba_cache

numba_cache.configure()  # before anything imports numba: its cache keyed on all the sources (cvgnav.numba_cache)

from cvgnav.errors import CvgnavError, InputError  # noqa: E402, F401
