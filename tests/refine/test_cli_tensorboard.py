"""``--log tensorboard``: the event files a run writes, and the error without tensorboard."""

import json
import subprocess
import sys

import pytest

from torchcam3d.cli import main

_REFINE = ["--no-progress", "--set", "iterations=4", "--set", "log_every=2", "--set",
           "rays_per_batch=32", "--set", "num_samples=8", "--set", "test_iterations=0",
           "--set", "threads=1", "--set", "learn_focal=true", "--set", "focal_init_error=0.05"]
_SPLAT = ["--no-progress", "--set", "iterations=4", "--set", "log_every=2", "--set",
          "num_gaussians=200", "--set", "hull_resolution=16", "--set", "split_progress=[]",
          "--set", "pyramid=[1]", "--set", "pyramid_progress=[]", "--set", "views_per_step=[3]",
          "--set", "test_iterations=0", "--set", "threads=1"]
_PLANAR = ["--no-progress", "--set", "iterations=4", "--set", "crop=32", "--set", "log_every=2",
           "--set", "grid_resolutions=[4, 8]", "--set", "threads=1"]


def _events(folder):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    scalars = {tag: [(e.step, e.value) for e in acc.Scalars(tag)]
               for tag in acc.Tags()["scalars"]}
    images = {tag: [(e.step, e.width, e.height) for e in acc.Images(tag)]
              for tag in acc.Tags()["images"]}
    return scalars, images


def test_refine_logs_losses_pose_errors_evaluation_and_heldout_images(tmp_path):
    pytest.importorskip("tensorboard")
    out = tmp_path / "run"
    assert main(["refine", "--out", str(out), "--log", "tensorboard", *_REFINE]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    scalars, images = _events(out / "tensorboard")
    assert set(scalars) == {"loss", "pose/rotation_error_deg", "pose/translation_error_x100",
                            "pose/focal", "eval/rotation_error_deg",
                            "eval/translation_error_x100", "eval/psnr_heldout",
                            "eval/ssim_heldout", "eval/focal_error_pct"}
    history = metrics["history"]
    assert [h["iteration"] for h in history] == [2, 4]
    for tag, key in (("loss", "loss"), ("pose/rotation_error_deg", "rotation_error_deg"),
                     ("pose/translation_error_x100", "translation_error_x100"),
                     ("pose/focal", "focal")):
        assert [s for s, _ in scalars[tag]] == [2, 4]
        assert [v for _, v in scalars[tag]] == pytest.approx([h[key] for h in history],
                                                             rel=1e-6)
    for key in ("rotation_error_deg", "translation_error_x100", "psnr_heldout", "ssim_heldout",
                "focal_error_pct"):
        assert scalars[f"eval/{key}"] == [(4, pytest.approx(metrics[key], rel=1e-6))]
    # the first four held-out views of the bundled 100x100 lego data side by side, at the last
    # iteration
    assert set(images) == {"heldout/render", "heldout/target"}
    for tag in images:
        assert images[tag] == [(4, 400, 100)]
    # logging reads only: the same run without it gives the same numbers
    assert main(["refine", "--out", str(tmp_path / "plain"), *_REFINE]) == 0
    plain = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert not (tmp_path / "plain" / "tensorboard").exists()
    assert plain["history"] == history
    for key in ("rotation_error_deg", "translation_error_x100", "psnr_heldout", "per_camera",
                "focal_error_pct"):
        assert plain[key] == metrics[key]


def test_splat_logs_losses_and_pose_errors(tmp_path):
    pytest.importorskip("tensorboard")
    out = tmp_path / "run"
    assert main(["splat", "--out", str(out), "--log", "tensorboard", *_SPLAT]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    scalars, images = _events(out / "tensorboard")
    assert set(scalars) == {"loss", "pose/rotation_error_deg", "pose/translation_error_x100",
                            "eval/rotation_error_deg", "eval/translation_error_x100",
                            "eval/psnr_heldout", "eval/ssim_heldout"}
    assert [v for _, v in scalars["pose/rotation_error_deg"]] == pytest.approx(
        [h["rotation_error_deg"] for h in metrics["history"]], rel=1e-6)
    assert [s for s, _ in scalars["loss"]] == [2, 4]
    assert set(images) == {"heldout/render", "heldout/target"}


def test_planar_logs_the_run_and_its_baseline_in_their_folders(tmp_path):
    pytest.importorskip("tensorboard")
    out = tmp_path / "run"
    assert main(["planar", "--out", str(out), "--log", "tensorboard", "--baselines",
                 *_PLANAR]) == 0
    for folder in (out, out / "full_pe"):
        metrics = json.loads((folder / "metrics.json").read_text())
        scalars, images = _events(folder / "tensorboard")
        assert set(scalars) == {"loss", "warp/warp_error", "eval/warp_error", "eval/psnr"}
        assert [s for s, _ in scalars["warp/warp_error"]] == [2, 4]
        assert [v for _, v in scalars["warp/warp_error"]] == pytest.approx(
            [h["warp_error"] for h in metrics["history"]], rel=1e-6)
        assert scalars["eval/psnr"] == [(4, pytest.approx(metrics["psnr"], rel=1e-6))]
        assert set(images) == {"patches/render", "patches/target"}
        # the five 32x32 patches of the default config side by side
        assert images["patches/render"] == images["patches/target"] == [(4, 5 * 32, 32)]
    assert len(list(out.glob("tensorboard/events.out.tfevents.*"))) == 1


@pytest.mark.parametrize("command", ["refine", "demo", "splat", "planar"])
def test_missing_tensorboard_is_one_line_and_exit_2_before_training(command, tmp_path,
                                                                    monkeypatch, capsys):
    # an entry of None in sys.modules makes the import raise ImportError
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    out = tmp_path / "run"
    assert main([command, "--out", str(out), "--log", "tensorboard", "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        "error: --log tensorboard needs the tensorboard package: "
        "pip install torchcam3d[tensorboard]"]
    assert "config (" not in captured.out  # stopped before the run was set up
    assert not out.exists()


def test_show_config_does_not_need_tensorboard(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    assert main(["planar", "--out", str(tmp_path / "x"), "--log", "tensorboard",
                 "--show-config", "--set", "iterations=7"]) == 0
    assert "iterations: 7" in capsys.readouterr().out
    assert not (tmp_path / "x").exists()


def test_default_log_imports_no_tensorboard_and_writes_no_events(tmp_path):
    out = tmp_path / "run"
    code = ("import sys\nfrom torchcam3d.cli import main\n"
            f"assert main(['planar', '--out', {str(out)!r}, *{_PLANAR!r}]) == 0\n"
            "print(sorted(m for m in sys.modules if 'tensorboard' in m))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "[]"
    assert (out / "metrics.json").is_file() and not (out / "tensorboard").exists()
