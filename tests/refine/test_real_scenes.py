"""The refinement on captured scenes: LLFF / COLMAP data, forward-facing sampling, identity
initialisation, BARF's LLFF split and scale, and the export of the refined cameras."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import torchcam3d
from torchcam3d.io import load_scene
from torchcam3d.refine.config import ConfigError, load_config
from torchcam3d.refine.data import load_multiview
from torchcam3d.refine.driver import run_refinement
from torchcam3d.refine.multiview import perturb, rescaled, split_views
from torchcam3d.refine.schema import ProtocolConfig, RefineConfig

ROOT = Path(__file__).resolve().parents[2]
FERN = Path(torchcam3d.__file__).resolve().parent / "data" / "llff_fern"
_TINY = ["grid_resolutions=[4, 8]", "grid_hidden=8", "rays_per_batch=32", "num_samples=8",
         "iterations=6", "log_every=3", "checkpoint_every=100", "test_iterations=2",
         "eval_chunk=8192", "threads=1"]


def test_llff_split_and_scale():
    train, test = split_views(20, 10, holdout_last=0.1)
    assert test.tolist() == [18, 19] and train.tolist() == list(range(18))
    data = load_multiview("llff_fern", factor=16)
    assert data.images.shape == (20, 3, 189, 252) and data.bounds is not None
    scaled = rescaled(data, "near_bound")
    assert float(scaled.bounds[:, 0].min()) == pytest.approx(1 / 0.75)
    s, A, b = scaled.world_from_file
    # the mean camera is at the identity: centres average to 0, rotations to the identity
    T = scaled.cam_from_world.double()
    centres = -(T[:, :3, :3].transpose(1, 2) @ T[:, :3, 3:])[..., 0]
    torch.testing.assert_close(centres.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-6,
                               rtol=0)
    U, _, Vh = torch.linalg.svd(T[:, :3, :3].sum(0))
    torch.testing.assert_close(U @ Vh, torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0)
    # relative poses are those of the data, translations scaled by s
    rel = T[1] @ torch.linalg.inv(T[0])
    rel0 = data.cam_from_world[1].double() @ torch.linalg.inv(data.cam_from_world[0].double())
    torch.testing.assert_close(rel[:3, :3], rel0[:3, :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(rel[:3, 3], s * rel0[:3, 3], atol=1e-5, rtol=0)
    torch.testing.assert_close(scaled.to_file_frame(T), data.cam_from_world.double(),
                               atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="depth bounds"):
        rescaled(load_multiview("lego_100"), "near_bound")


def test_identity_initialisation():
    T = torch.randn(5, 4, 4)
    init = perturb(ProtocolConfig(init_poses="identity"), T)
    assert torch.equal(init, torch.eye(4).expand(5, 4, 4))


def test_fern_config_runs_end_to_end_and_exports_its_cameras(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    cfg = load_config(RefineConfig, ROOT / "configs" / "barf_fern.yaml", _TINY)
    assert cfg.protocol.init_poses == "identity" and cfg.scene.far == float("inf")
    r = run_refinement(cfg, tmp_path, progress=False)
    m = r.metrics
    assert np.isnan(m["initial_rotation_error_deg"])  # all cameras at the identity: undefined
    assert np.isfinite(m["rotation_error_deg"]) and np.isfinite(m["psnr_heldout"])
    assert r.renders.shape == (2, 3, 189, 252) and len(r.true_train) == 18
    rec = pycolmap.Reconstruction(str(tmp_path / "cameras" / "colmap"))
    assert rec.num_images() == 18
    names = sorted(im.name for im in rec.images.values())
    assert names == sorted(p.name for p in sorted((FERN / "images_16").iterdir())[:18])
    again = load_scene(tmp_path / "cameras", images=False)
    assert again.kind == "transforms" and len(again) == 18


def test_export_undoes_the_rescale_and_keeps_the_data_frame(tmp_path):
    """Starting from the data's poses without learning them, the export is the data."""
    cfg = load_config(RefineConfig, ROOT / "configs" / "barf_fern.yaml",
                      _TINY + ["init_poses=perturb", "noise_std=0", "learn_poses=false",
                               "test_iterations=0"])
    run_refinement(cfg, tmp_path, progress=False)
    exported = load_scene(tmp_path / "cameras", images=False).cameras
    truth = load_scene(FERN, factor=16, images=False).cameras
    torch.testing.assert_close(exported.cam_from_world, truth.cam_from_world[:18],
                               atol=2e-6, rtol=0)
    torch.testing.assert_close(exported.K, truth.K[:18].to(exported.K.dtype))


def test_refinement_on_a_colmap_scene_with_distortion(tmp_path):
    """A COLMAP project (images/ + sparse/0, SIMPLE_RADIAL) trains with its distortion."""
    scene = tmp_path / "fern_colmap"
    shutil.copytree(FERN / "images_8", scene / "images")
    shutil.copytree(ROOT / "tests" / "data" / "colmap_fern", scene / "sparse" / "0")
    cfg = load_config(RefineConfig, ROOT / "configs" / "barf_fern.yaml",
                      _TINY + [f"data={scene}", "factor=1", "test_iterations=0",
                               "init_poses=perturb", "noise_std=0.01"])
    r = run_refinement(cfg, tmp_path / "run", progress=False)
    assert r.trainer.cameras.distortion is not None
    assert float(r.trainer.cameras.distortion[0, 0]) != 0.0  # COLMAP's k, as read
    assert np.isfinite(r.metrics["rotation_error_deg"])
    assert r.metrics["initial_rotation_error_deg"] > 0


def test_data_distortion_reaches_the_rays_and_the_export(tmp_path):
    """``data.distortion`` replaces the file's (none in LLFF): the training cameras' rays
    go through it, and the exported COLMAP model and transforms.json carry it."""
    pycolmap = pytest.importorskip("pycolmap")
    k = [0.02, -0.01, 0.0, 0.0]
    cfg = load_config(RefineConfig, ROOT / "configs" / "barf_fern.yaml",
                      _TINY + ["init_poses=perturb", "noise_std=0", "learn_poses=false",
                               "test_iterations=0", f"distortion={k}"])
    r = run_refinement(cfg, tmp_path, progress=False)
    cams = r.trainer.cameras
    torch.testing.assert_close(cams.distortion, torch.tensor(k).expand(18, 4))
    corner = torch.tensor([[0.5, 0.5]])
    _, d = cams.rays(corner, index=torch.tensor([0]))
    _, d0 = cams._like(cams.K.detach(), cams.cam_from_world.detach(), None).rays(
        corner, index=torch.tensor([0]))
    assert float((d - d0).norm()) > 1e-3  # the corner ray moved with the distortion
    cam = next(iter(pycolmap.Reconstruction(str(tmp_path / "cameras" / "colmap"))
                    .cameras.values()))
    assert cam.model.name == "RADIAL"  # the smallest COLMAP model that holds k1, k2
    assert cam.params[3:5].tolist() == pytest.approx(k[:2], abs=1e-7)
    again = load_scene(tmp_path / "cameras", images=False).cameras
    torch.testing.assert_close(again.distortion[:, :2].float(), torch.tensor(k[:2]).expand(18, 2))


def test_data_distortion_is_checked():
    for value, match in (("[0.1]", "4, 5 or 8 finite"), ("[.nan, 0, 0, 0]", "4, 5 or 8 finite"),
                         ("[1, 2, 3]", "4, 5 or 8 finite")):
        with pytest.raises(ConfigError, match=match):
            load_config(RefineConfig, None, [f"distortion={value}"])
    from torchcam3d.cameras import OrthographicCamera
    from torchcam3d.refine.data import MultiViewData, with_distortion

    ortho = OrthographicCamera(K=torch.tensor([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]),
                               height=48, width=64)
    with pytest.raises(ValueError, match="OrthographicCamera has no distortion model"):
        with_distortion(MultiViewData(torch.zeros(1, 3, 48, 64), ortho, ["a"]), [0.1, 0, 0, 0])
    from torchcam3d.cameras import FisheyeCamera

    fisheye = FisheyeCamera(K=ortho.K[0], height=48, width=64, distortion=torch.zeros(4))
    with pytest.raises(ValueError, match=r"FisheyeCamera must have D in \(4,\)"):
        with_distortion(MultiViewData(torch.zeros(1, 3, 48, 64), fisheye, ["a"]), [0.1] * 5)
    from torchcam3d.refine.schema import SplatConfig

    with pytest.raises(ConfigError, match="pinhole cameras only"):
        load_config(SplatConfig, None, ["distortion=[0.1, 0, 0, 0]"])


def test_the_fern_configs_load():
    for name, init in (("barf_fern.yaml", "identity"), ("barf_fern_perturbed.yaml", "perturb")):
        cfg = load_config(RefineConfig, ROOT / "configs" / name)
        assert cfg.protocol.init_poses == init and cfg.scene.forward_facing
        assert cfg.data.rescale == "near_bound" and cfg.data.holdout_last == 0.1
        assert cfg.scene.grid_tv == 0.1 and cfg.protocol.pose_pivot == (0.0, 0.0, 2.0)


def test_no_refinement_baseline_of_an_identity_run_reports_nan(tmp_path):
    """All training cameras at the identity: the alignment is undefined, errors NaN, no
    held-out renders (instead of an exception)."""
    cfg = load_config(RefineConfig, ROOT / "configs" / "barf_fern.yaml",
                      _TINY + ["learn_poses=false", "iterations=2"])
    r = run_refinement(cfg, tmp_path, progress=False)
    assert np.isnan(r.metrics["rotation_error_deg"]) and r.renders is None


def test_load_multiview_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="does not apply to a Blender folder"):
        load_multiview("lego_100", factor=2)
    with pytest.raises(FileNotFoundError, match="no scene 'no_such_scene'"):
        load_multiview("no_such_scene")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no transforms.json, no poses_bounds.npy"):
        load_multiview(tmp_path / "empty")
