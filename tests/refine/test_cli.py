import argparse
import json

import pytest

from torchcam3d.cli import planar as cli_planar
from torchcam3d.cli import refine as cli_refine
from torchcam3d.cli._common import format_table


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
    args = _parse(cli_planar, ["--out", str(tmp_path), "--no-progress", "--baselines",
                               "--set", "iterations=2", "--set", "crop=32", "--set", "log_every=1",
                               "--set", "grid_resolutions=[4, 8]", "--set", "threads=1"])
    assert cli_planar.run(args) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert {"warp_error", "psnr", "seconds"} <= set(metrics)
    assert {"warp_error", "psnr"} <= set(metrics["baselines"]["full_pe"])
    assert (tmp_path / "patches.png").is_file() and (tmp_path / "warp_error.png").is_file()
    assert "warp_error" in capsys.readouterr().out


def test_planar_cli_resumes_and_refuses_a_checkpoint_of_another_config(tmp_path, capsys):
    common = ["--out", str(tmp_path), "--no-progress", "--set", "crop=32", "--set",
              "grid_resolutions=[4, 8]", "--set", "threads=1", "--set", "log_every=1"]
    assert cli_planar.run(_parse(cli_planar, common + ["--set", "iterations=2"])) == 0
    written = (tmp_path / "config.json").read_text()
    args = _parse(cli_planar, common + ["--resume", "--set", "iterations=3"])
    assert cli_planar.run(args) == 2
    assert "iterations (2 there, 3 now)" in capsys.readouterr().err
    assert (tmp_path / "config.json").read_text() == written  # left as it was
    assert cli_planar.run(_parse(cli_planar, common + ["--resume", "--set", "iterations=2"])) == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["iterations_done"] == 2


def test_refine_cli_refuses_a_checkpoint_of_another_seed(tmp_path, capsys):
    common = ["--out", str(tmp_path), "--no-progress", "--set", "iterations=2", "--set",
              "rays_per_batch=32", "--set", "num_samples=8", "--set", "test_iterations=0",
              "--set", "threads=1"]
    assert cli_refine.run(_parse(cli_refine, common)) == 0
    assert cli_refine.run(_parse(cli_refine, common + ["--resume", "--set", "seed=1"])) == 2
    assert "seed (0 there, 1 now)" in capsys.readouterr().err


def test_refine_table_shows_the_learned_focal_and_its_error(tmp_path, capsys):
    def run(out, *extra):
        return cli_refine.run(_parse(cli_refine, [
            "--out", str(out), "--no-progress", "--set", "iterations=2", "--set",
            "rays_per_batch=32", "--set", "num_samples=8", "--set", "test_iterations=0",
            "--set", "threads=1", *extra]))

    assert run(tmp_path / "fixed") == 0
    assert "focal_error_pct" not in capsys.readouterr().out  # fixed focal: no focal columns
    assert run(tmp_path / "f", "--baselines", "--set", "learn_focal=true", "--set",
               "focal_init_error=0.05") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "config (RefineConfig):"  # the merged config comes first
    table = next(i for i, line in enumerate(lines) if line.startswith("run "))
    head, _, row, no_refine, no_c2f = lines[table:table + 5]
    metrics = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert head.split()[-2:] == ["focal", "focal_error_pct"]
    assert row.split()[-1] == f"{metrics['focal_error_pct']:.4f}"
    assert 4.0 < metrics["focal_error_pct"] < 6.0  # 5 % long, two small steps since
    # the baselines carry the focal too; "no refinement" keeps the initial focal as it is
    base = metrics["baselines"]
    assert base["no_refine"]["focal_error_pct"] == pytest.approx(5.0, abs=1e-4)
    assert no_refine.split()[-1] == f"{base['no_refine']['focal_error_pct']:.4f}"
    assert 4.0 < base["no_c2f"]["focal_error_pct"] < 6.0
    assert base["no_c2f"]["focal_error_pct"] != base["no_refine"]["focal_error_pct"]
    assert no_c2f.split()[-1] == f"{base['no_c2f']['focal_error_pct']:.4f}"


def test_format_table():
    table = format_table([("a", {"x": 1.0, "y": "z"})], ["x", "y", "w"])
    assert table.splitlines()[2].split() == ["a", "1.0000", "z", "-"]


def test_sigterm_stops_refine_with_checkpoint_and_metrics(tmp_path):
    # `kill` (SIGTERM) during training: like Ctrl-C, the run stops with a whole checkpoint,
    # the metrics so far (interrupted) and the hint to resume, instead of dying silently
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torchcam3d", "refine", "--no-progress", "--out", str(out),
           "--set", "iterations=100000", "--set", "rays_per_batch=32", "--set", "num_samples=16",
           "--set", "log_every=5", "--set", "checkpoint_every=5", "--set", "test_iterations=0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoint.pt").is_file():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert "interrupted" in stdout and "--resume" in stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True and 5 <= metrics["iterations_done"] < 100000
    assert "rotation_error_deg" in metrics
    import torch

    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert len(state["history"]) >= 1
    assert not list(out.glob("*.tmp"))


def test_terminate_as_interrupt_restores_the_handler():
    import signal

    from torchcam3d.cli import terminate_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with terminate_as_interrupt():
        assert signal.getsignal(signal.SIGTERM) is not before
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is before


_USER_ERRORS = [  # (files to create, argv after --out, a phrase of the one-line message)
    ({"bad.yaml": b"data: [unclosed\n"}, ["--config", "{d}/bad.yaml"], "bad.yaml:2: invalid YAML"),
    ({}, ["--config", "{d}"], "is a folder, not a YAML file"),
    ({"nonutf.yaml": b"\xff\xfe: 1\n"}, ["--config", "{d}/nonutf.yaml"], "is not UTF-8 text"),
    ({}, ["--config", "{d}/missing.yaml"], "missing.yaml does not exist"),
    ({}, ["--set", "iterations=[1"], "override 'iterations=[1'"),
    ({}, ["--set", "holdout_every=1"], "leaves 0 to train on"),
    ({}, ["--set", "iterations=-5"], "iterations must be >= 1"),
    ({}, ["--set", "checkpoint_every=0"], "checkpoint_every must be > 0"),
    ({}, ["--set", "near=6"], "need 0 < near < far"),
    ({}, ["--set", "num_samples=0"], "num_samples must be >= 1"),
    ({}, ["--set", "grid_resolutions=[]"], "grid_resolutions must hold sizes"),
    ({}, ["--set", "lr_pose=[-1, 1]"], "learning rates must be > 0"),
    ({}, ["--set", "far=.inf"], "far = inf needs forward_facing"),
    ({}, ["--set", "holdout_last=1.5"], "holdout_last must be in [0, 1)"),
]


@pytest.mark.parametrize("files, argv, message", _USER_ERRORS)
def test_user_errors_are_one_line_and_exit_2(tmp_path, capsys, files, argv, message):
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    argv = [a.format(d=tmp_path) for a in argv]
    args = _parse(cli_refine, ["--out", str(tmp_path / "out"), "--no-progress",
                               "--set", "iterations=2", *argv])
    assert cli_refine.run(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_out_that_is_a_file_and_unreadable_checkpoints_exit_2(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    args = _parse(cli_refine, ["--out", str(tmp_path / "afile"), "--no-progress"])
    assert cli_refine.run(args) == 2
    assert "is a file" in capsys.readouterr().err
    import torch

    for name, write in (("truncated", lambda p: p.write_bytes(b"PK\x03\x04" + b"\0" * 40)),
                        ("foreign", lambda p: torch.save({"weights": torch.zeros(2)}, p))):
        (tmp_path / name).mkdir()
        write(tmp_path / name / "checkpoint.pt")
        args = _parse(cli_refine, ["--out", str(tmp_path / name), "--resume", "--no-progress",
                                   "--set", "iterations=2"])
        assert cli_refine.run(args) == 2
        err = capsys.readouterr().err
        assert "checkpoint" in err and "Traceback" not in err


def test_calibrate_cli_user_errors(tmp_path, capsys):
    from torchcam3d.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", "x.jpg", "--square", "0"])
    assert exit_.value.code == 2 and "--square must be a positive length" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "missing.jpg"), "--out", str(tmp_path)]) == 2
    assert "do not exist" in capsys.readouterr().err
