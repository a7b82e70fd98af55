"""The bias rate at every sample from the kernel (issue 14 item 1, DESIGN 5.2 bias_rate_deg_s)."""

import math

import numpy as np
import pytest

from cvgnav import ekf, navigation
from cvgnav.logio import TurntableLog
from cvgnav.params import SEED_GYRO
from cvgnav.profiles import ReferenceSegments, SineRate
from cvgnav.simulate import simulate
from cvgnav.stream import correct_stream
from cvgnav.units import DEG

GYRO = SEED_GYRO.replace(effort_noise=1e-3)


def _log(efforts=False, seed=3):
    r = simulate(GYRO, SineRate(120 * DEG, 90 * DEG, 7.0), duration=20.0, rng=np.random.default_rng(seed),
                 reference=ReferenceSegments(((0.0, 8.0), (14.0, 15.0))), efforts=efforts)  # fmt: skip
    return r, TurntableLog.from_simulation(r)


@pytest.mark.parametrize("efforts", [False, True], ids=["table", "efforts"])
def test_the_kernels_bias_rate_is_the_navigation_modules(efforts):
    """Row by row in the kernel (cvgnav.navigation_kernel.bias_rate_row plus the update's readout share)
    against cvgnav.navigation.bias_rate over the kept run, and the python paths against the kernel."""
    _, log = _log(efforts)
    inputs = ekf.filter_inputs(log, GYRO.bryan_factor)
    setup = ekf.assemble_filter(bryan_factor=GYRO.bryan_factor, theta_origin=float(inputs["pattern_angle"][0]),
                                settings=ekf.resolve_measurements(ekf.EkfSettings(), inputs),
                                gyro_angle=inputs["gyro_angle"], time=inputs["time"],
                                efforts=(inputs.get("amplitude_effort"), inputs.get("quadrature_effort")))  # fmt: skip
    run = ekf.run_filter(setup.model, keep_full=True, **inputs)
    whole = navigation.bias_rate(run)
    np.testing.assert_allclose(run.bias_rate, whole.rate, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(np.sqrt(run.bias_rate_variance), whole.sigma, rtol=1e-9)
    assert (
        np.all(np.isfinite(run.bias_rate)) and np.ptp(run.bias_rate) > 0.5 * GYRO.damping_mismatch / GYRO.bryan_factor
    )
    for backend in ("numpy", "filterpy"):
        ref = ekf.run_filter(setup.model, backend=backend, **inputs)
        scale = np.sqrt(ref.bias_rate_variance)
        assert np.max(np.abs(run.bias_rate - ref.bias_rate) / scale) < 1e-7
        np.testing.assert_allclose(run.bias_rate_variance, ref.bias_rate_variance, rtol=1e-7)


def test_the_output_table_and_the_stream_carry_the_bias_rate(tmp_path):
    r, log = _log()
    settings = ekf.EkfSettings(readout_noise_deg=GYRO.readout_noise / DEG)  # the stream estimates it on a chunk
    frame = ekf.correct_log(log, settings=settings).to_frame()
    assert {"bias_rate_deg_s", "bias_rate_sigma_deg_s"} <= set(frame.columns)
    assert np.all(frame["bias_rate_sigma_deg_s"] > 0)
    path = tmp_path / "run.csv"
    log.frame.to_csv(path, index=False)
    out = tmp_path / "out.csv"
    correct_stream(path, out, chunk_rows=3000, progress=False, bryan_factor=GYRO.bryan_factor, settings=settings)
    import pandas as pd

    streamed = pd.read_csv(out)
    assert len(streamed) == len(frame)
    np.testing.assert_allclose(streamed["bias_rate_deg_s"], frame["bias_rate_deg_s"], rtol=1e-9, atol=1e-15)
    model = ekf.correct_log(log).model
    state = ekf.initial_state(model)
    for i in range(3):
        state, step = ekf.step(state, model, time=r.time[i], gyro_angle=r.gyro_angle[i],
                               pattern_angle=r.measured_pattern_angle[i], table_angle=r.table_angle[i])  # fmt: skip
        assert math.isfinite(step.bias_rate) and step.bias_rate_sigma > 0
