"""The lock-in flag in plain Python, sample by sample (the python and filterpy paths of the filter).

A pattern locked to a damping axis (|Omega| < Delta(1/tau)/(2k)) makes the
gyro stand still. The filter keeps a block-averaged gyro rate over
``lock_in_window`` and flags samples where it is below ``lock_in_margin *
Delta_hat/(2k)`` (:mod:`cvgnav.ekf_kernel` notes). The compiled kernel keeps
its own copy of this rule; :class:`LockInMonitor` is the second one, which
:func:`cvgnav.ekf_run.run_filter` uses for its python backends, so the tests
compare two implementations of it.
"""

from __future__ import annotations

import math

import numpy as np

from cvgnav.ekf_model import EkfModel

__all__ = ["LockInMonitor"]


class LockInMonitor:
    """The lock-in flag (module notes) in plain Python, sample by sample.

    The compiled kernel keeps its own copy of this rule; the python and
    filterpy paths of :func:`run_filter` use this one, so the tests
    compare two implementations of it.

    Parameters
    ----------
    model : EkfModel
        Its k, lock-in window and margin.
    block_time, block_angle : float
        Start time (s) and indicated angle (rad) of the current averaging
        block; NaN before the first sample.
    block_rate : float
        Indicated rate over the last complete block, rad/s; NaN before one.
    """

    def __init__(
        self,
        model: EkfModel,
        *,
        block_time: float = math.nan,
        block_angle: float = math.nan,
        block_rate: float = math.nan,
    ):
        self.model = model
        self._cs = (model.index("damping_mismatch_cos"), model.index("damping_mismatch_sin"))
        self._cs_t = (model.index("damping_mismatch_temperature_cos"), model.index("damping_mismatch_temperature_sin"))
        self.block_time = block_time
        self.block_angle = block_angle
        self.block_rate = block_rate

    def flag(self, time: float, gyro_angle: float, x: np.ndarray, temperature: float = 0.0) -> bool:
        """Whether the sample at ``time`` lies in the lock-in zone of the estimate ``x``.

        Parameters
        ----------
        time : float
            Sample time, s (increasing from call to call).
        gyro_angle : float
            The pattern's angle in indicated units, theta / k, rad (the
            indicated angle plus any commanded virtual precession: the
            pattern's own precession is what locks in).
        x : ndarray, shape (n,)
            Posterior state at this sample.
        temperature : float
            The sample's Delta T, K: the phasor is taken at it (:mod:`cvgnav.ekf_temperature`).

        Returns
        -------
        bool
            |block rate| < margin * |(c, s)| / (2k); False until a block is complete.
        """
        model = self.model
        if math.isnan(self.block_time):
            self.block_time, self.block_angle = time, gyro_angle
        elif time - self.block_time >= model.lock_in_window:
            self.block_rate = (gyro_angle - self.block_angle) / (time - self.block_time)
            self.block_time, self.block_angle = time, gyro_angle
        c, s = x[self._cs[0]], x[self._cs[1]]
        if self._cs_t[0] >= 0:
            c, s = c + x[self._cs_t[0]] * temperature, s + x[self._cs_t[1]] * temperature
        amplitude = math.hypot(c, s)
        threshold = model.lock_in_margin * amplitude / (2.0 * model.bryan_factor)
        return not math.isnan(self.block_rate) and abs(self.block_rate) < threshold
