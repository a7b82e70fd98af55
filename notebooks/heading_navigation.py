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
# # Heading navigation: the gyro's bias states inside your own filterpy filter
#
# A vehicle turns, drives straight and stops. Its yaw gyro is the seed whole-angle CVG, whose error
# is periodic in the pattern angle (cvgnav's model). It gets a GNSS heading fix every 20 s (σ 0.3°)
# and knows when it is stopped (heading constant, value unknown). Before the drive the gyro was
# calibrated on a turntable: (c, s, D) are known to a calibration's σ.
#
# Two heading filters, both filterpy, both with the same vehicle model ([ψ, ω], white yaw
# acceleration, zero-rate updates while stopped):
#
# * **block**: the state is [ψ, ω] plus `cvgnav.nav_block.GyroBlock`; the indicated angle is a
#   measurement of ψ + the gyro's error, with the readout noise (white) as R; the fixes measure ψ.
# * **corrected**: cvgnav corrects the gyro (the fixes as its reference, with their σ; the stops as its
#   stationary rows) and the heading filter takes the corrected angle as a heading measurement with its
#   marginal σ, every sample.
#
# Both see the same information, and their heading errors come out alike. Their σ do not: the
# corrected angle's error is mostly the gyro filter's slowly varying estimation error, not white,
# and a filter that treats it as white becomes over-confident. (cvgnav's corrected angle with its σ,
# taken as the heading sample by sample, is honest: the row "cvgnav alone".) The experiment behind
# this notebook, with the long drives, is `experiments/heading_filter.py` (docs/heading_filter.md).

# %%
import inspect
import sys
from pathlib import Path

import numpy as np

import cvgnav

sys.path.insert(0, str(Path(cvgnav.__file__).resolve().parents[1] / "experiments"))
import heading_filter as hf  # noqa: E402

# %% [markdown]
# ## The filter with the block, as written in the experiment
#
# Per step: the vehicle's F, Q and the block's (at the gyro's pattern angles), block-diagonal; the
# gyro's indicated angle updates ψ and the block together (H = [1 + s, 0, H_b]); a fix updates ψ;
# a stop updates ω = 0.

# %%
print(inspect.getsource(hf.block_heading_filter))

# %% [markdown]
# ## 50 drives: heading error, and whether each filter's σ is honest
#
# The NEES (ψ̂ − ψ)²/P_ψψ averaged over the drives, at every half second, against the two-sided 95 %
# band of χ²(50)/50. A consistent filter stays inside it (about 95 % of epochs).

# %%
args = hf.parser().parse_args(["--seeds", "50", "--duration", "60", "--sample-rate", "20", "--fix-interval", "20"])
table, sc, one, errors, variances, epochs = hf.study(args)
low, high = hf.nees_band(args.seeds)
print(f"NEES band of {args.seeds} drives: [{low:.3f}, {high:.3f}]")
print(table.round(3).to_string())

# %%
fig = hf.draw(sc, one, errors, variances, epochs)

# %% [markdown]
# ## Verdict

# %%
block, corrected = table.loc["block"], table.loc["corrected"]
consistent = low <= block.mean_nees <= high and block.epochs_in_band >= 0.9
print(f"block: heading RMS {block.heading_rms_deg:.3f} deg, {100 * block.inside_1sigma:.0f} % inside 1 sigma, "
      f"mean NEES {block.mean_nees:.2f}: {'consistent' if consistent else 'NOT consistent'}")
print(f"corrected: heading RMS {corrected.heading_rms_deg:.3f} deg, {100 * corrected.inside_1sigma:.0f} % inside "
      f"1 sigma, mean NEES {corrected.mean_nees:.1f}: over-confident by {np.sqrt(corrected.mean_nees):.1f}x in sigma")
