"""The ``calibrate`` subcommand module (add_arguments / run) on the bundled images."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from torchcam3d.cli import calibrate as calibrate_cli

pytest.importorskip("cv2")
DATA = Path(__file__).resolve().parent / "data" / "calibration"


def _parse(argv):
    parser = argparse.ArgumentParser()
    calibrate_cli.add_arguments(parser)
    return parser.parse_args(argv)


def test_cli_writes_yaml_metrics_and_plot(tmp_path, capsys):
    from torchcam3d.io.opencv_yaml import read_opencv_calibration

    images = sorted(str(p) for p in DATA.glob("left*.jpg"))
    args = _parse([*images, "--board", "9x6", "--square", "0.025", "--out", str(tmp_path)])
    assert calibrate_cli.run(args) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["rms_px"] < 0.5 and len(metrics["per_view_rms_px"]) == 14
    assert (tmp_path / "reprojection_errors.png").stat().st_size > 1000
    cams = read_opencv_calibration(tmp_path / "calibration.yml")
    assert len(cams) == 14 and abs(float(cams.K[0, 0, 0]) - metrics["K_torchcam3d"][0][0]) < 1e-6
    assert abs(float(cams.cx[0]) - metrics["K_torchcam3d"][0][2]) < 1e-6  # +0.5 shift round trip
    assert "RMS error" in capsys.readouterr().out


def test_cli_too_few_images(tmp_path, capsys):
    args = _parse([str(DATA / "left01.jpg"), "--out", str(tmp_path)])
    assert calibrate_cli.run(args) == 1
    assert "at least 3" in capsys.readouterr().out


def test_board_argument_validation():
    with pytest.raises(SystemExit):
        _parse(["x.jpg", "--board", "nine-by-six"])
    with pytest.raises(SystemExit):
        _parse(["x.jpg", "--board", "1x6"])
    assert _parse(["x.jpg", "--board", "7X5"]).board == (7, 5)
