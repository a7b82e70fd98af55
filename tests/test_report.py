"""cvgnav report: one self-contained HTML page."""

import re
from pathlib import Path

from cvgnav.cli import main

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample_steps.csv"


def test_report_is_self_contained_and_complete(tmp_path, capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(SAMPLE), "--out", str(out)]) == 0
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>")
    # nothing fetched from elsewhere: every image is inline
    assert not re.search(r'(src|href)="(http|//|file:)', page)
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(images) == 4 and all(len(i) > 10_000 for i in images)
    for text in (
        "The log",
        "The corrections",
        "gyro (uncorrected)",
        "lsq",
        "ekf",
        "assumes a constant table rate",
        "simulator sidecar",
    ):
        assert text in page
    # a report is never written over an existing file
    assert main(["report", str(SAMPLE), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_report_refuses_a_log_without_reference(tmp_path, capsys):
    log = tmp_path / "noref.csv"
    log.write_text("time_s,gyro_angle_deg\n0,0\n0.1,1\n0.2,2\n")
    assert main(["report", str(log), "--out", str(tmp_path / "r.html")]) == 2
    assert "no reference samples" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()
