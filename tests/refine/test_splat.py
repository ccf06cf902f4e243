"""The splatting refinement: config validation, rendering, a tiny end-to-end run, resume, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from torchcam3d.cameras import PinholeCamera
from torchcam3d.lie import se3_inverse
from torchcam3d.refine.config import ConfigError, load_config, replace_config
from torchcam3d.refine.driver import run_refinement
from torchcam3d.refine.splat import (
    SplatConfig,
    baseline_configs,
    render_cloud,
)
from torchcam3d.scene.gaussians import GaussianCloud

SIZE, VIEWS = 32, 12


def _cameras(cam_from_world: torch.Tensor, focal: float, **kw) -> PinholeCamera:
    """``SIZE x SIZE`` pinhole cameras of one focal, principal point at the image centre."""
    K = torch.tensor([[focal, 0.0, SIZE / 2], [0.0, focal, SIZE / 2], [0.0, 0.0, 1.0]],
                     dtype=cam_from_world.dtype)
    return PinholeCamera(K=K, cam_from_world=cam_from_world, height=SIZE, width=SIZE, **kw)


def _orbit(n: int) -> torch.Tensor:
    """``(n, 4, 4)`` cam_from_world of cameras on a sphere of radius 3 looking at the origin."""
    cams = []
    for i in range(n):
        az = 2 * math.pi * i / n
        el = 0.5 * math.sin(3 * az)
        eye = [3 * math.cos(el) * math.cos(az), 3 * math.cos(el) * math.sin(az), 3 * math.sin(el)]
        cam = PinholeCamera.look_at(eye, [0.0, 0, 0], [0.0, 0, -1], fov=40.0, height=SIZE,
                                    width=SIZE)
        cams.append(cam.cam_from_world[0].double())
    return torch.stack(cams)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    """A Blender folder of a random colourful Gaussian cloud seen from VIEWS cameras."""
    from PIL import Image

    folder = tmp_path_factory.mktemp("splat_scene")
    (folder / "train").mkdir()
    g = torch.Generator().manual_seed(3)
    means = 0.5 * (2 * torch.rand(300, 3, generator=g, dtype=torch.float64) - 1)
    cloud = GaussianCloud(means, 0.07, torch.rand(300, 3, generator=g, dtype=torch.float64),
                          0.8)
    T = _orbit(VIEWS)
    focal = 0.5 * SIZE / math.tan(math.radians(20.0))
    with torch.no_grad():
        images = render_cloud(cloud, _cameras(T, focal))
    gl = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    frames = []
    for i in range(VIEWS):
        rgb = (images[i].permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
        rgba = np.concatenate((rgb, np.full((SIZE, SIZE, 1), 255, np.uint8)), -1)
        Image.fromarray(rgba, "RGBA").save(folder / "train" / f"r_{i}.png")
        frames.append({"file_path": f"./train/r_{i}",
                       "transform_matrix": (se3_inverse(T[i]) @ gl).tolist()})
    meta = {"camera_angle_x": 2 * math.atan(0.5 * SIZE / focal), "frames": frames}
    (folder / "transforms_train.json").write_text(json.dumps(meta))
    return folder


def _tiny(scene_dir, **kw) -> SplatConfig:
    base = dict(data=str(scene_dir), holdout_every=6, noise_std=0.04, num_gaussians=400,
                split_progress=(), bounds=(-1.0, 1.0), hull_resolution=24, hull_fraction=0.7,
                init_scale=0.07, iterations=150, pyramid=(2, 1), pyramid_progress=(0.5,),
                views_per_step=(5, 5), test_iterations=3, log_every=50, checkpoint_every=20,
                threads=1, dtype="float64", lr_pose=(1e-2, 1e-3), pose_warmup=0.2)
    base.update(kw)
    return replace_config(SplatConfig(), **base)


def test_tiny_run_reduces_pose_error(scene_dir, tmp_path):
    m = run_refinement(_tiny(scene_dir), tmp_path, progress=False).metrics
    # measured: 3.9 -> 1.8 deg, 6.8 -> 4.7 (x100)
    assert m["rotation_error_deg"] < 0.6 * m["initial_rotation_error_deg"]
    assert m["translation_error_x100"] < 0.8 * m["initial_translation_error_x100"]
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("rotation_error_deg", "translation_error_x100", "psnr_heldout", "seconds",
                "cpu_seconds", "ssim_heldout"):
        assert math.isfinite(saved[key])
    assert saved["psnr_heldout"] > 15


def test_resume_matches_uninterrupted_run(scene_dir, tmp_path):
    cfg = _tiny(scene_dir, iterations=30, split_progress=(0.4,), test_iterations=0)
    full = run_refinement(cfg, tmp_path / "full", progress=False)
    run_refinement(cfg, tmp_path / "part", progress=False, stop_after=20)
    resumed = run_refinement(cfg, tmp_path / "part", progress=False, resume=True)
    assert resumed.metrics["iterations_done"] == 30
    a = full.trainer.cam_from_world()
    b = resumed.trainer.cam_from_world()
    torch.testing.assert_close(a, b)
    assert len(full.trainer.cloud) == len(resumed.trainer.cloud) == 800


def test_no_refine_baseline_keeps_initial_poses(scene_dir, tmp_path):
    cfg = baseline_configs(_tiny(scene_dir, iterations=5, test_iterations=0))["no_refine"]
    m = run_refinement(cfg, tmp_path, progress=False).metrics
    assert m["rotation_error_deg"] == pytest.approx(m["initial_rotation_error_deg"], rel=1e-6)


def test_no_c2f_baseline_is_single_level_with_final_size():
    cfg = replace_config(SplatConfig(), num_gaussians=500, split_progress=(0.2, 0.5))
    base = baseline_configs(cfg)["no_c2f"]
    assert base.train.pyramid == (1,) and base.scene.split_progress == ()
    assert base.scene.num_gaussians == 2000
    assert base.train.views_per_step == cfg.train.views_per_step[-1:]
    assert set(baseline_configs(cfg)) == {"no_refine", "no_c2f"}


@pytest.mark.parametrize("override, match", [
    ("pyramid_progress=[0.5]", "pyramid_progress needs 2 values"),
    ("views_per_step=[4]", "views_per_step needs 3 values"),
    ("pyramid=[0,1,1]", "factors >= 1"),
    ("num_gaussian=3", "unknown config key 'num_gaussian'"),
    ("init=sphere", "expected one of"),
])
def test_config_errors(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(SplatConfig, None, [override])


def test_default_config_file_loads():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "barf_lego_splat.yaml"
    cfg = load_config(SplatConfig, path, ["seed=2"])
    assert cfg.protocol.seed == 2 and cfg.data.data == "lego_100"
    assert cfg.protocol.noise_std == 0.15


def test_render_cloud_pose_gradient_and_coarse_size():
    cloud = GaussianCloud(torch.zeros(1, 3, dtype=torch.float64), 0.2,
                          torch.full((1, 3), 0.3, dtype=torch.float64), 0.9)
    cams = _cameras(_orbit(2), 40.0, learn_pose=True)
    img = render_cloud(cloud, cams, factor=4)
    assert img.shape == (2, 3, SIZE // 4, SIZE // 4)
    shifted = img[:, :, :, : SIZE // 8].sum()
    shifted.backward()
    grad = cams.delta.grad
    assert grad is not None and torch.isfinite(grad).all() and float(grad.abs().sum()) > 0


def test_cli_writes_metrics_and_table(scene_dir, tmp_path, capsys):
    from torchcam3d.cli import main

    out = tmp_path / "cli"
    rc = main(["splat", "--out", str(out), "--no-progress", "--set", f"data={scene_dir}",
               "--set", "iterations=4", "--set", "holdout_every=6", "--set", "num_gaussians=200",
               "--set", "bounds=[-1.0,1.0]", "--set", "hull_resolution=16",
               "--set", "split_progress=[]", "--set", "pyramid=[1]",
               "--set", "pyramid_progress=[]", "--set", "views_per_step=[3]",
               "--set", "test_iterations=1", "--set", "hull_fraction=0.7"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"rotation_error_deg", "translation_error_x100", "psnr_heldout",
            "seconds"} <= set(metrics)
    assert "rotation_error_deg" in capsys.readouterr().out
    assert (out / "config.json").is_file()


def test_cli_bad_config_exit_code(tmp_path, capsys):
    from torchcam3d.cli import main

    assert main(["splat", "--out", str(tmp_path), "--set", "pyramid=[2]"]) == 2
    assert "pyramid_progress" in capsys.readouterr().err
