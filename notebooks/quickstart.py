# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # cvgnav quickstart: periodic bias of a whole-angle gyro, and three ways to remove it
#
# The seed gyro (the thesis's: f_r = 4 kHz, Q = 3×10⁴, ΔQ = 10³, k ≈ 0.376) on a turntable.
# Everything here is SI inside; the log and the plots speak degrees.

# %%
import numpy as np
import matplotlib.pyplot as plt

from cvgnav.params import SEED_GYRO, DEG
from cvgnav.profiles import ConstantRate, SineRate, ReferenceSegments
from cvgnav.simulate import simulate
from cvgnav.logio import TurntableLog
from cvgnav import ekf
from cvgnav.lsq import correct_lsq
from cvgnav.thesis import correct_thesis
from cvgnav.calibration import Calibration, apply_calibration

gyro = SEED_GYRO
print(f"Delta(1/tau) = {gyro.damping_mismatch:.5f} 1/s, lock-in {gyro.lock_in_rate / DEG:.2f} deg/s, "
      f"error amplitude at 180 deg/s {gyro.error_amplitude(180 * DEG) / DEG:.3f} deg")

# %% [markdown]
# ## 1. The thesis's experiment: a constant 180 deg/s, 60 s at 500 Hz
#
# The thesis fits a least-squares line, then a least-squares sinusoid, and subtracts the sinusoid.

# %%
sim = simulate(gyro, ConstantRate(180 * DEG), duration=60, sample_rate=500, rng=np.random.default_rng(0))
log = TurntableLog.from_simulation(sim)
thesis = correct_thesis(log, bryan_factor=log.bryan_factor())
print("figure of merit std(err)/std(err1):", round(thesis.summary()["figure_of_merit"], 3))

# %% [markdown]
# ## 2. A varying rate: where a sinusoid in time no longer describes the error
#
# The error is periodic in the pattern angle θ, not in time. The filter's model lives in θ.

# %%
sim = simulate(gyro, SineRate(120 * DEG, 90 * DEG, 8.0), duration=60, sample_rate=500,
               rng=np.random.default_rng(1))
log = TurntableLog.from_simulation(sim)
results = {"thesis batch": correct_thesis(log, bryan_factor=log.bryan_factor()), "lsq": correct_lsq(log, bryan_factor=log.bryan_factor()), "ekf": ekf.correct_log(log)}
raw = sim.gyro_angle - sim.case_angle
print(f"{'method':<14}{'RMS error (deg)':>16}{'x readout noise':>16}")
print(f"{'uncorrected':<14}{np.sqrt(np.mean(raw**2)) / DEG:>16.4f}{np.sqrt(np.mean(raw**2)) / gyro.readout_noise:>16.2f}")
for name, r in results.items():
    err = r.to_frame()["corrected_angle_deg"].to_numpy() * DEG - sim.case_angle
    print(f"{name:<14}{np.sqrt(np.mean(err**2)) / DEG:>16.4f}{np.sqrt(np.mean(err**2)) / gyro.readout_noise:>16.2f}")

# %%
fig, ax = plt.subplots(figsize=(9, 4))
ax.plot(sim.time, raw / DEG, color="0.7", lw=0.5, label="uncorrected")
for name, r in results.items():
    err = r.to_frame()["corrected_angle_deg"].to_numpy() - sim.case_angle / DEG
    ax.plot(sim.time, err, lw=0.6, label=name)
ax.set_ylim(-3, 3)  # the thesis fit of a sinusoid in time runs off the scale on a varying rate
ax.set_xlabel("time (s)"); ax.set_ylabel("angle error (deg)"); ax.legend(); ax.grid(alpha=0.3)

# %% [markdown]
# ## 3. Calibrate once, use it where there is no turntable
#
# Save the filter's estimate with its covariance; apply it to a run with a different profile and no reference at all.

# %%
cal = Calibration.from_ekf(results["ekf"], log)
print(cal.summary())
field = simulate(gyro, ConstantRate(-75 * DEG), duration=60, sample_rate=500,
                 reference=ReferenceSegments(()), rng=np.random.default_rng(2))
out = apply_calibration(TurntableLog.from_simulation(field), cal)
err = out.corrected_angle - field.case_angle
print(f"RMS {np.sqrt(np.mean(err**2)) / gyro.readout_noise:.2f} x readout noise; "
      f"{100 * np.mean(np.abs(err) <= out.corrected_angle_sigma):.0f} % of samples within 1 sigma")
