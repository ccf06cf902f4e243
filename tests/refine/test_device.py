"""The refinement's ``device`` key: every tensor of a run on it, draws made there."""

import pytest
import torch

from torchcam3d.refine.config import ConfigError, load_config, replace_config
from torchcam3d.refine.driver import run_refinement
from torchcam3d.refine.multiview import RefineConfig, run_device, setup

_TINY = ["iterations=6", "rays_per_batch=32", "num_samples=8", "log_every=3",
         "test_iterations=2", "test_rays=16", "holdout_every=25", "grid_resolutions=[8,16]",
         "occupancy_warmup=2", "occupancy_every=2", "reregister_at=[0.5]"]


def test_every_tensor_of_a_run_is_on_its_device(device):
    cfg = load_config(RefineConfig, None, _TINY + [f"device={device}"])
    _, opt, true_train, true_test, test_images = setup(cfg)
    tensors = [*opt.field.parameters(), *opt.field.buffers(), *opt.cameras.parameters(),
               *opt.cameras.buffers(), opt.colors, true_train, true_test, test_images]
    if opt.ray_cdf is not None:
        tensors.append(opt.ray_cdf)
    assert all(t.device.type == device.type for t in tensors)
    assert opt.generator.device.type == device.type
    view, pixels, target = opt.sample_batch()
    assert view.device.type == pixels.device.type == target.device.type == device.type
    loss = opt.step()
    assert loss.device.type == device.type and bool(torch.isfinite(loss))


def test_a_run_on_its_device_completes_with_finite_metrics(tmp_path, device):
    cfg = load_config(RefineConfig, None, _TINY + [f"device={device}"])
    m = run_refinement(cfg, tmp_path, progress=False).metrics
    assert m["iterations_done"] == 6 and len(m["history"]) == 2
    assert all(torch.isfinite(torch.tensor(m[k])) for k in
               ("rotation_error_deg", "translation_error_x100", "psnr_heldout"))


def test_cpu_device_is_the_default_bit_for_bit(tmp_path):
    a = run_refinement(load_config(RefineConfig, None, _TINY), tmp_path / "a",
                       progress=False).metrics
    b = run_refinement(load_config(RefineConfig, None, _TINY + ["device=cpu"]), tmp_path / "b",
                       progress=False).metrics
    assert a["history"] == b["history"] and a["psnr_heldout"] == b["psnr_heldout"]


def test_unknown_or_missing_devices_are_config_errors():
    with pytest.raises(ConfigError, match="device"):
        run_device(replace_config(RefineConfig(), device="tpu"))
    with pytest.raises(ConfigError, match="device"):
        run_device(replace_config(RefineConfig(), device="meta"))
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA"):
            run_device(replace_config(RefineConfig(), device="cuda"))
    else:
        with pytest.raises(ConfigError, match="does not exist"):
            run_device(replace_config(RefineConfig(),
                                      device=f"cuda:{torch.cuda.device_count()}"))
