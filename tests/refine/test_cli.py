import argparse
import json

from torchcam3d.refine import cli_planar, cli_refine
from torchcam3d.refine.cli import format_table


def _parse(module, argv):
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser.parse_args(argv)


def test_unknown_key_exits_with_status_2_naming_the_key(tmp_path, capsys):
    args = _parse(cli_refine, ["--out", str(tmp_path), "--set", "iterashuns=3"])
    assert cli_refine.run(args) == 2
    assert "iterashuns" in capsys.readouterr().err


def test_wrong_type_exits_with_status_2(tmp_path, capsys):
    args = _parse(cli_planar, ["--out", str(tmp_path), "--set", "iterations=many"])
    assert cli_planar.run(args) == 2
    assert "'iterations': expected int" in capsys.readouterr().err


def test_planar_cli_writes_metrics_figures_and_table(tmp_path, capsys):
    args = _parse(cli_planar, ["--out", str(tmp_path), "--no-progress", "--baseline",
                               "--set", "iterations=2", "--set", "crop=32", "--set", "log_every=1",
                               "--set", "grid_resolutions=[4, 8]", "--set", "threads=1"])
    assert cli_planar.run(args) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert {"warp_error", "psnr", "seconds"} <= set(metrics)
    assert {"warp_error", "psnr"} <= set(metrics["baselines"]["full_pe"])
    assert (tmp_path / "patches.png").is_file() and (tmp_path / "warp_error.png").is_file()
    assert "warp_error" in capsys.readouterr().out


def test_format_table():
    table = format_table([("a", {"x": 1.0, "y": "z"})], ["x", "y", "w"])
    assert table.splitlines()[2].split() == ["a", "1.0000", "z", "-"]
