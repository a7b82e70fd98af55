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
# # Planning an in-run calibration: how long, and how often, must the reference be?
#
# The EKF learns the gyro's periodic bias (Δ(1/τ), θ_τ) and drift only while the table angle is
# logged. After the reference ends, the estimates' errors grow into the corrected angle: the drift's
# error linearly in time. A test is planned by trading the reference time it costs against the residual
# error it leaves. Here: a 240 s varying-rate run (120 ± 90 deg/s), the seed gyro with a 2 deg/h
# drift, three seeds, six reference plans. The full grid (23 plans, 600 s, 3 seeds) is
# `python experiments/calibration_planning.py`, whose functions this notebook uses; docs/calibration_planning.md
# has its numbers.

# %%
import importlib.util
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import cvgnav
from cvgnav import ekf
from cvgnav.units import DEG

ROOT = Path(cvgnav.__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("calibration_planning", ROOT / "experiments" / "calibration_planning.py")
planning = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = planning
spec.loader.exec_module(planning)

run = planning.QUICK_RUN
print(f"{run.profile.describe()} deg/s, {run.duration:g} s at {run.sample_rate:g} Hz; readout noise "
      f"{run.params.readout_noise / DEG:.3f} deg (the floor); drift {run.params.drift / planning.DEG_PER_H:g} deg/h")

# %% [markdown]
# ## 1. One run, two plans: a single 20 s reference, and the same followed by a 2 s fix every minute
#
# A plan keeps the table angle only inside its windows (`Plan.mask`); the EKF (default settings, the model
# chosen from the data) corrects the log. Grey: where the table angle is logged.

# %%
sim = run.simulate(0)
fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
for ax, plan in zip(axes, (planning.Plan(20.0), planning.Plan(2.0, 60.0, first=20.0))):
    logged = plan.mask(sim.time)
    corr = ekf.correct(time=sim.time, gyro_angle=sim.gyro_angle, pattern_angle=sim.measured_pattern_angle,
                       table_angle=np.where(logged, sim.table_angle, np.nan), bryan_factor=sim.params.bryan_factor)
    err = (corr.corrected_angle - sim.case_angle) / DEG
    sigma = corr.corrected_angle_sigma / DEG
    ax.fill_between(sim.time, -sigma, sigma, color="C0", alpha=0.25, lw=0, label="reported 1 sigma")
    ax.plot(sim.time, err, lw=0.4, color="C0", label="corrected minus true angle")
    ax.fill_between(sim.time, -1, 1, where=logged, color="0.6", alpha=0.3, lw=0, label="reference logged")
    ax.set_ylim(-0.6, 0.6)
    ax.set_ylabel("deg")
    ax.set_title(plan.name, fontsize=9)
    ax.grid(alpha=0.3)
axes[0].legend(fontsize=7, loc="lower left", ncol=3)
axes[-1].set_xlabel("time, s")
fig.tight_layout()

# %% [markdown]
# ## 2. The grid: residual error and convergence time against the reference time each plan costs
#
# `residual_after`: corrected RMS over the readout-noise floor, outside the reference, after the first window;
# `residual_end`: the same over the last 60 s; `inside_1sigma`: how honest the reported sigma is (0.68 when it
# is); `convergence_s`: when the Δ(1/τ) sigma first falls below 2 % of its estimate.

# %%
rows = planning.run_study(planning.QUICK_PLANS, run=run, seeds=(0, 1, 2))
summary = planning.summarise(rows)
print(planning.format_table(summary.drop(columns=["first_s", "length_s", "spacing_s", "seeds"])))

# %%
fig = planning.plot_tradeoff(summary)

# %% [markdown]
# ## 3. The recommendation: the least reference time that meets a target residual

# %%
recommendation = planning.recommend(summary)
print(planning.format_table(recommendation[recommendation["kind"] == "any"]))

# %% [markdown]
# Reading it: a single reference must last well past the filter's convergence (about 6 s here) and still leaves
# the drift's error to grow for the rest of the run (1.3× the floor after a 20 s reference, 1.6× over the last
# minute); short periodic fixes keep the end of the run at the floor but leave the start uncorrected until
# enough of them have come in. A first reference long enough to converge, then a short fix every minute,
# meets 1.05× everywhere with less than half the reference time of the single reference that does (26 s against 60 s).
