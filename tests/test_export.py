"""Calibration export as a C header (cvgnav.firmware, `cvgnav calibration export`): compiled and checked."""

import shutil
import subprocess

import numpy as np
import pytest

from cvgnav.calibration import Calibration
from cvgnav.cli import main
from cvgnav.ekf_model import EkfModel, EkfSettings
from cvgnav.ekf_process import process
from cvgnav.firmware import c_header, c_number

GCC = shutil.which("gcc")
ANGLES = np.array([0.0, 0.3, -1.2, 2.5, 7.0, 100.0])

PROGRAM = r"""
#include <stdio.h>
#include "cal.h"
int main(void) {
    static const double estimate[] = CVGNAV_ESTIMATE;
    static const double covariance[] = CVGNAV_COVARIANCE;
    static const char *const names[] = CVGNAV_STATE_NAMES;
    const double angles[] = {ANGLES};
    printf("%d %.17g %.17g %.17g\n", CVGNAV_STATE_COUNT, CVGNAV_BRYAN_FACTOR, CVGNAV_DAMPING_MISMATCH,
           CVGNAV_THETA_TAU);
    for (int i = 0; i < CVGNAV_STATE_COUNT; i++) printf("%s %.17g\n", names[i], estimate[i]);
    for (int i = 0; i < CVGNAV_STATE_COUNT * CVGNAV_STATE_COUNT; i++) printf("%.17g\n", covariance[i]);
    for (unsigned i = 0; i < sizeof angles / sizeof angles[0]; i++) printf("%.17g\n", cvgnav_drift_rate(angles[i]));
    return 0;
}
"""


def _calibration(states, seed):
    rng = np.random.default_rng(seed)
    m = len(states)
    scale = {"drift": 1e-5, "scale_factor_error": 1e-3, "bryan_factor_error": 1e-4}
    estimate = np.array([rng.normal(0, scale.get(s, 0.02)) for s in states])
    a = rng.normal(size=(m, m)) * 1e-4
    return Calibration(
        states=tuple(states),
        estimate=estimate,
        covariance=a @ a.T + 1e-10 * np.eye(m),
        bryan_factor=0.38 + 0.01 * rng.random(),
        theta_reference="first_sample",
        readout_noise=1e-4,
        method="ekf",
        source_log="run.csv",
        source_log_sha256="ab" * 32,
        created_utc="2024-01-01T00:00:00+00:00",
    )


def _python_rate(cal, theta):
    """The filter's own process over one step at a constant pattern angle: f_e - e = dt * rate (dt = 1 s)."""
    settings = EkfSettings(
        harmonic4="harmonic4_cos" in cal.states, estimate_scale_factor_error="scale_factor_error" in cal.states
    )
    model = EkfModel.from_settings(settings, bryan_factor=cal.bryan_factor, readout_noise=1e-4)
    x = np.zeros(len(model.state_names))
    for name, value in zip(cal.states, cal.estimate, strict=True):
        x[model.state_names.index(name)] = value
    return float(process(x, dt=1.0, theta0=theta, theta1=theta, model=model)[0])


def _compile_and_run(tmp_path, header):
    (tmp_path / "cal.h").write_text(header)
    source = PROGRAM.replace("ANGLES", ", ".join(c_number(a) for a in ANGLES))
    (tmp_path / "main.c").write_text(source)
    exe = tmp_path / "main"
    cmd = [GCC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", str(tmp_path / "main.c"), "-o", str(exe), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()


@pytest.mark.skipif(GCC is None, reason="gcc is not installed")
@pytest.mark.parametrize(
    "states",
    [
        ("damping_mismatch_cos", "damping_mismatch_sin", "drift"),
        ("damping_mismatch_cos", "damping_mismatch_sin", "drift", "harmonic4_cos", "harmonic4_sin"),
        (
            "damping_mismatch_cos",
            "damping_mismatch_sin",
            "drift",
            "harmonic4_cos",
            "harmonic4_sin",
            "scale_factor_error",
        ),
    ],
)
def test_header_compiles_and_matches_the_model(tmp_path, states):
    cal = _calibration(states, seed=len(states))
    out = _compile_and_run(tmp_path, c_header(cal, source="cal.json"))
    m = len(states)
    count, k, delta, theta_tau = out[0].split()
    summary = cal.summary()
    assert int(count) == m and float(k) == cal.bryan_factor
    assert float(delta) == summary["damping_mismatch_per_s"]
    assert float(theta_tau) == pytest.approx(np.deg2rad(summary["theta_tau_deg"]), rel=1e-15)
    assert [line.split()[0] for line in out[1 : 1 + m]] == list(states)
    assert [float(line.split()[1]) for line in out[1 : 1 + m]] == list(cal.estimate)  # %.17g round-trips exactly
    assert [float(v) for v in out[1 + m : 1 + m + m * m]] == list(cal.covariance.ravel())
    rates = np.array([float(v) for v in out[1 + m + m * m :]])
    expected = np.array([_python_rate(cal, t) for t in ANGLES])
    assert np.max(np.abs(expected)) > 1e-3  # the periodic term is exercised, not only the drift
    np.testing.assert_allclose(rates, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))


def test_header_provenance_and_closed_form():
    cal = _calibration(("damping_mismatch_cos", "damping_mismatch_sin", "drift", "bryan_factor_error"), seed=1)
    text = c_header(cal, source="cal.json")
    for needle in ("#ifndef CVGNAV_CALIBRATION_H", "#endif", "cal.json", "ab" * 32, "2024-01-01T00:00:00+00:00",
                   "run.csv", "CVGNAV_BRYAN_FACTOR_ERROR", "rad/s"):  # fmt: skip
        assert needle in text, needle
    theta = 0.7  # the closed form of docs/ekf.md against the filter's process, the reference of the C test
    base = _calibration(("damping_mismatch_cos", "damping_mismatch_sin", "drift"), seed=1)
    assert _python_rate(base, theta) == pytest.approx(
        -(base.estimate[0] * np.sin(2 * theta) - base.estimate[1] * np.cos(2 * theta)) / (2 * base.bryan_factor)
        + base.estimate[2],
        rel=1e-12,
    )
    assert (
        c_number(3.0) == "3.0"
        and c_number(0.1) == "0.10000000000000001"
        and c_number(-2e-300) == "-2.0000000000000001e-300"
    )


@pytest.mark.skipif(GCC is None, reason="gcc is not installed")
def test_cli_export(tmp_path):
    cal = _calibration(("damping_mismatch_cos", "damping_mismatch_sin", "drift"), seed=5)
    path = cal.save(tmp_path / "cal.json")
    header = tmp_path / "cal.h"
    assert main(["calibration", "export", str(path), "--out", str(header)]) == 0
    assert header.read_text() == c_header(Calibration.load(path), source=str(path))
    assert main(["calibration", "export", str(path), "--out", str(header)]) == 2  # exists, no --force
    assert main(["calibration", "export", str(path), "--out", str(header), "--force"]) == 0
    before = path.read_bytes()
    assert main(["calibration", "export", str(path), "--out", str(path), "--force"]) == 2  # the input is protected
    assert path.read_bytes() == before
    (tmp_path / "bad.json").write_text("{}")
    assert main(["calibration", "export", str(tmp_path / "bad.json"), "--out", str(tmp_path / "bad.h")]) == 2
    assert not (tmp_path / "bad.h").exists()
    lines = _compile_and_run(tmp_path, header.read_text())
    assert int(lines[0].split()[0]) == 3
