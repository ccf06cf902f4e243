import json
import math

import pytest
import torch
from torch import nn

from torchcam3d.cameras import PinholeCamera
from torchcam3d.refine.config import config_to_dict, load_config, replace_config
from torchcam3d.refine.driver import run_refinement
from torchcam3d.refine.joint import (
    JointOptimizer,
    NonFiniteLossError,
    OptimConfig,
    current_poses,
    dolly_factor,
    focal_lr,
    pose_lr,
    refinement_cameras,
)
from torchcam3d.refine.metrics import pose_errors
from torchcam3d.refine.multiview import RefineConfig
from torchcam3d.refine.perturb import perturb_rotation_translation, perturb_se3


class BlobField(nn.Module):
    """A known, smooth, colourful blob; ``offset`` is a learnable colour residual (starts exact)."""

    def __init__(self):
        super().__init__()
        self.offset = nn.Parameter(torch.zeros(3))

    def set_progress(self, progress):
        pass

    def forward(self, points, directions):
        r2 = points.square().sum(-1)
        density = 8 * torch.exp(-r2 / 0.5)
        rgb = torch.sigmoid(torch.stack((4 * points[..., 0], 4 * points[..., 1],
                                         4 * points[..., 2]), -1) + self.offset)
        return rgb, density


def _look_at_origin(n, radius=3.0):
    cams = []
    for i in range(n):
        a = 2 * math.pi * i / n
        c = torch.tensor([radius * math.cos(a), radius * math.sin(a), 1.0 + 0.3 * (i % 3)])
        z = -c / c.norm()
        x = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0]))
        x = x / x.norm()
        y = torch.linalg.cross(z, x)
        R = torch.stack((x, y, z))
        T = torch.eye(4)
        T[:3, :3], T[:3, 3] = R, -R @ c
        cams.append(T)
    return torch.stack(cams)


def _cameras(cam_from_world, focal, height, width):
    """Pinhole cameras of one focal, principal point at the image centre (BARF's intrinsics)."""
    K = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]],
                     dtype=cam_from_world.dtype)
    return PinholeCamera(K=K, cam_from_world=cam_from_world, height=height, width=width)


def _refinement_cameras(cams, focal, size, **kw):
    """The training cameras of a refinement started at ``cams`` (square ``size`` images)."""
    return refinement_cameras(_cameras(cams, focal, size, size), cams, **kw)


def _optimizer(cams, images, iterations, generator):
    cfg = OptimConfig(iterations=iterations, rays_per_batch=128, num_samples=16,
                      importance_samples=0, near=1.5, far=4.5, background=1.0,
                      lr_scene=(1e-3, 1e-4), lr_grid=(1e-2, 1e-3), lr_pose=(2e-2, 1e-3))
    cameras = _refinement_cameras(cams, 15.0, images.shape[-1])
    return JointOptimizer(BlobField(), cameras, images, cfg, generator)


def _render_truth(cams, size=12):
    opt = _optimizer(cams, torch.zeros(len(cams), 3, size, size), 1, torch.Generator())
    rows, cols = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    pix = torch.stack((cols, rows), -1).reshape(-1, 2).float() + 0.5
    with torch.no_grad():
        origins, directions = opt.cameras.rays(pix)  # (N, P, 3) each
        imgs = [opt.render(o, d, stratified=False).color
                for o, d in zip(origins, directions, strict=True)]
    return torch.stack(imgs).reshape(len(cams), size, size, 3).permute(0, 3, 1, 2)


def test_tiny_joint_refinement_reduces_pose_error():
    true = _look_at_origin(8)
    images = _render_truth(true)
    init = perturb_rotation_translation(true, 2.0, 0.03, torch.Generator().manual_seed(1))
    opt = _optimizer(init, images, 100, torch.Generator().manual_seed(0))
    before = pose_errors(init, true)["rotation_deg"].mean()
    for _ in range(100):
        opt.step()
    after = pose_errors(opt.cam_from_world().detach(), true)["rotation_deg"].mean()
    assert after < 0.5 * before


def _reference_rays(cam_from_world, K, pix):
    """Rays through pixels written out from K (not through the camera module): the reference
    the refinement's camera-module rays are checked against."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    d_cam = torch.stack(((pix[:, 0] - cx) / fx, (pix[:, 1] - cy) / fy,
                         torch.ones(len(pix))), -1)
    d_cam = d_cam / d_cam.norm(dim=-1, keepdim=True)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    return (-(R.T @ t)).expand(len(pix), 3), d_cam @ R


@pytest.mark.parametrize("intrinsics", ["exact", "centred"])
def test_refinement_on_an_off_centre_principal_point_and_fx_ne_fy(intrinsics):
    # Images of cameras with fx != fy and a principal point far from the centre, rendered
    # through rays written out from K; the refinement's cameras carry the same K (their rays
    # come from the camera module) and recover the poses. With BARF's centred K and square
    # pixels instead, the poses end degrees off: the intrinsics do reach the rays.
    size, true = 12, _look_at_origin(8)
    K = torch.tensor([[17.0, 0.0, 4.6], [0.0, 13.0, 7.3], [0.0, 0.0, 1.0]])
    field = BlobField()
    rows, cols = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    pix = torch.stack((cols, rows), -1).reshape(-1, 2).float() + 0.5
    cfg = OptimConfig(iterations=150, rays_per_batch=128, num_samples=16,
                      importance_samples=0, near=1.5, far=4.5, background=1.0,
                      lr_scene=(1e-3, 1e-4), lr_grid=(1e-2, 1e-3), lr_pose=(2e-2, 1e-3))
    probe = JointOptimizer(field, refinement_cameras(
        PinholeCamera(K=K, cam_from_world=true, height=size, width=size), true),
        torch.zeros(8, 3, size, size), cfg, torch.Generator())
    with torch.no_grad():
        images = torch.stack([probe.render(*_reference_rays(T, K, pix), stratified=False).color
                              for T in true]).reshape(8, size, size, 3).permute(0, 3, 1, 2)
    init = perturb_rotation_translation(true, 2.0, 0.03, torch.Generator().manual_seed(1))
    K_used = K if intrinsics == "exact" else torch.tensor(
        [[15.0, 0.0, size / 2], [0.0, 15.0, size / 2], [0.0, 0.0, 1.0]])
    cams = refinement_cameras(PinholeCamera(K=K_used, cam_from_world=init, height=size,
                                            width=size), init)
    opt = JointOptimizer(BlobField(), cams, images, cfg, torch.Generator().manual_seed(0))
    before = float(pose_errors(init, true, align=False)["rotation_deg"].mean())
    for _ in range(150):
        opt.step()
    after = float(pose_errors(opt.cam_from_world().detach(), true,
                              align=False)["rotation_deg"].mean())
    # measured: 3.18 -> 0.48 degrees with the exact K, 3.18 -> 6.35 with the centred one
    if intrinsics == "exact":
        assert after < 0.25 * before, (before, after)
    else:
        assert after > 0.5 * before, (before, after)


def test_pose_learning_rate_ramps_then_decays_exponentially():
    cfg = OptimConfig(iterations=200, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.0, far=2.0, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-4), pose_warmup=0.1)
    decay = [1e-2 * (1e-2) ** (i / 200) for i in range(200)]
    lrs = [pose_lr(cfg, i) for i in range(200)]
    for i in range(200):
        ramp = min(1.0, (i + 1) / 20)
        assert lrs[i] == pytest.approx(decay[i] * ramp, rel=1e-12)
    no_warmup = OptimConfig(**{**cfg.__dict__, "pose_warmup": 0})
    assert pose_lr(no_warmup, 0) == 1e-2


def test_focal_has_its_own_schedule_and_parameter_group():
    cfg = OptimConfig(iterations=100, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-4), pose_warmup=0.1,
                      lr_focal=(1e-3, 1e-5), focal_warmup=0.5)
    for i in (0, 10, 49, 50, 99):
        assert focal_lr(cfg, i) == pytest.approx(
            1e-3 * (1e-2) ** (i / 100) * min(1.0, (i + 1) / 50), rel=1e-12)
    # Unset, the focal follows the pose schedule.
    same = OptimConfig(**{**cfg.__dict__, "lr_focal": None, "focal_warmup": None})
    assert [focal_lr(same, i) for i in range(100)] == [pose_lr(same, i) for i in range(100)]
    true = _look_at_origin(8)
    images = _render_truth(true)
    cameras = _refinement_cameras(true, 15.0, images.shape[-1], learn_focal=True)
    opt = JointOptimizer(BlobField(), cameras, images, cfg, torch.Generator().manual_seed(0))
    opt.step()
    opt.step()
    lrs = {g["name"]: g["lr"] for g in opt.pose_optimizer.param_groups}
    assert lrs == {"pose": pose_lr(cfg, 1), "focal": focal_lr(cfg, 1)}


def test_pose_warmup_damps_the_first_pose_steps():
    true = _look_at_origin(8)
    images = _render_truth(true)
    init = perturb_rotation_translation(true, 2.0, 0.03, torch.Generator().manual_seed(1))
    moved = []
    for warmup in (0.0, 0.5):
        opt = _optimizer(init, images, 100, torch.Generator().manual_seed(0))
        opt.config = OptimConfig(**{**opt.config.__dict__, "pose_warmup": warmup})
        opt.step()
        moved.append(float(opt.cameras.delta.detach().abs().max()))
    # Adam's first step moves every parameter by about its learning rate: 1/50 of it here.
    assert moved[1] == pytest.approx(moved[0] / 50, rel=1e-3)


def test_nan_loss_stops_with_a_clear_message():
    true = _look_at_origin(4)
    opt = _optimizer(true, torch.full((4, 3, 8, 8), float("nan")), 5, torch.Generator())
    with pytest.raises(NonFiniteLossError, match="loss is nan at iteration 0"):
        opt.step()


def test_se3_perturbation_matches_barf_scale():
    cams = torch.eye(4).expand(2000, 4, 4)
    noisy = perturb_se3(cams, 0.15, torch.Generator().manual_seed(0))
    rot = pose_errors(noisy, cams, align=False)["rotation_deg"]
    # |omega| ~ 0.15 * chi(3): mean 0.15 * 1.596 rad = 13.7 degrees.
    assert float(rot.mean()) == pytest.approx(13.7, abs=0.5)
    again = perturb_se3(cams, 0.15, torch.Generator().manual_seed(0))
    assert torch.equal(noisy, again)


def _tiny(tmp_path, name, **kw):
    cfg = load_config(RefineConfig, None, [
        "grid_resolutions=[4, 8]", "grid_hidden=8", "rays_per_batch=32", "num_samples=8",
        "iterations=6", "holdout_every=0", "log_every=2", "checkpoint_every=100",
        "occupancy_warmup=2", "occupancy_every=2", "pose_warmup=0.6", "threads=1"])
    return run_refinement(cfg, tmp_path / name, progress=False, **kw).metrics


def test_resume_matches_an_uninterrupted_run(tmp_path):
    full = _tiny(tmp_path, "full")
    part = _tiny(tmp_path, "resumed", stop_after=3)
    assert part["iterations_done"] == 3
    resumed = _tiny(tmp_path, "resumed", resume=True)
    assert resumed["iterations_done"] == 6
    a = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)["trainer"]
    b = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)["trainer"]
    for key, value in a["field"].items():
        torch.testing.assert_close(b["field"][key], value, rtol=0, atol=0)
    for key, value in a["cameras"].items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(b["cameras"][key], value, rtol=0, atol=0)
    # the default run re-registers at iterations 3 (the stop point) and 4 (after the resume)
    assert [r["iteration"] for r in a["reregistrations"]] == [3, 4]
    assert b["reregistrations"] == a["reregistrations"]
    assert resumed["rotation_error_deg"] == full["rotation_error_deg"]
    metrics = json.loads((tmp_path / "resumed" / "metrics.json").read_text())
    by_iteration = {h["iteration"]: h for h in metrics["history"]}
    for h in full["history"]:  # the resumed history also holds the stop point (iteration 3)
        assert by_iteration[h["iteration"]] == h


def test_stopped_learned_focal_run_reports_the_focal_so_far(tmp_path):
    cfg = load_config(RefineConfig, None, [
        "grid_resolutions=[4, 8]", "grid_hidden=8", "rays_per_batch=32", "num_samples=8",
        "iterations=6", "holdout_every=0", "log_every=2", "checkpoint_every=100",
        "threads=1", "learn_focal=true", "focal_init_error=0.05", "reregister_at=[]"])
    result = run_refinement(cfg, tmp_path / "f", progress=False, stop_after=4)
    part = result.metrics
    assert part["iterations_done"] == 4
    assert part["focal"] == part["history"][-1]["focal"]
    assert part["focal"] != pytest.approx(0.0)
    true_focal = result.data.focal  # the data's own focal length
    assert part["focal_error_pct"] == pytest.approx(100 * (part["focal"] / true_focal - 1))
    assert 3.0 < part["focal_error_pct"] < 7.0  # started 5 % long, four small steps since


@pytest.mark.parametrize("name, base, keys, values", [
    # the learned-focal configs at 100x100 keep the 8000 iterations they were measured with
    ("barf_lego_focal", "barf_lego",
     {"iterations", "learn_focal", "focal_init_error", "lr_focal", "focal_warmup"},
     (8000, 0.05, (1e-3, 1e-4), False, 1.0, False)),
    ("barf_lego_focal_near", "barf_lego",
     {"iterations", "learn_focal", "focal_init_error", "lr_focal", "focal_warmup",
      "focal_dolly", "reregister_at"},
     (8000, 0.01, (2e-4, 2e-5), True, 1.0, False)),
    ("barf_lego_full_focal", "barf_lego_full",
     {"iterations", "learn_focal", "focal_init_error", "lr_focal", "focal_warmup", "focal_end",
      "focal_anneal"},
     (14000, 0.05, (1e-3, 1e-5), False, 0.1, True)),
])
def test_focal_configs_are_their_base_config_plus_the_focal_keys(name, base, keys, values):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs"
    focal = load_config(RefineConfig, root / f"{name}.yaml")
    other = load_config(RefineConfig, root / f"{base}.yaml")
    flat_focal, flat_other = config_to_dict(focal), config_to_dict(other)
    differ = {k for section in flat_other for k in flat_other[section]
              if flat_focal[section][k] != flat_other[section][k]}
    assert differ == keys
    assert focal.protocol.learn_focal
    t = focal.train
    assert (t.iterations, focal.protocol.focal_init_error, t.lr_focal, t.focal_dolly,
            t.focal_end, t.focal_anneal) == values


def test_check_finite_loss_names_the_value_and_iteration():
    from torchcam3d.refine.joint import check_finite_loss

    check_finite_loss(torch.tensor(1.0), 0)
    with pytest.raises(NonFiniteLossError, match="loss is inf at iteration 7: stopping"):
        check_finite_loss(torch.tensor(float("inf")), 7)


def test_focal_dolly_scales_the_camera_centres_and_is_a_dolly_zoom():
    init = _look_at_origin(3).double()
    plain = _refinement_cameras(init, 20.0, 32, learn_focal=True)
    dolly = _refinement_cameras(init, 20.0, 32, learn_focal=True)
    assert torch.equal(current_poses(dolly, True), current_poses(plain, False))  # equal at zero
    assert torch.equal(current_poses(plain), plain.cam_from_world)  # focal_dolly off by default
    with torch.no_grad():
        for p in (plain, dolly):
            p.dlog_focal.fill_(0.05)
            p.delta.normal_(0, 0.01, generator=torch.Generator().manual_seed(0))
    assert float(dolly_factor(dolly).detach()) == pytest.approx(math.exp(0.05), rel=1e-12)
    cams_p, cams_d = current_poses(plain, False), current_poses(dolly, True)
    centres = lambda c: -(c[:, :3, :3].transpose(-1, -2) @ c[:, :3, 3:]).squeeze(-1)  # noqa: E731
    torch.testing.assert_close(centres(cams_d), centres(cams_p) * math.exp(0.05))
    torch.testing.assert_close(cams_d[:, :3, :3], cams_p[:, :3, :3])
    # The optimiser's rays start at the dolly-scaled centres, with the unscaled directions.
    cfg = OptimConfig(iterations=1, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-4), focal_dolly=True)
    images = torch.zeros(3, 3, 32, 32, dtype=init.dtype)
    opt = JointOptimizer(BlobField().double(), dolly, images, cfg, torch.Generator())
    torch.testing.assert_close(opt.cam_from_world(), cams_d, rtol=0, atol=0)
    view = torch.tensor([2, 0])
    pix = torch.tensor([[3.5, 20.5], [16.0, 16.0]], dtype=init.dtype)
    origins, directions = opt.train_rays(view, pix)
    torch.testing.assert_close(origins, centres(cams_d)[view])
    torch.testing.assert_close(directions, plain.rays(pix, index=view)[1])
    # The coupling needs one focal shared by every view.
    per_view = _cameras(init, 20.0, 32, 32)
    with pytest.raises(ValueError, match="focal_dolly needs one focal"):
        dolly_factor(per_view)
    with pytest.raises(ValueError, match="focal_dolly needs one focal"):
        JointOptimizer(BlobField().double(), per_view, images, cfg, torch.Generator())

    def project(cameras, focal_dolly, offset):
        # Camera i looks at the world origin; the point sits at ``offset`` in its camera axes
        # from the origin (offset[2] is the depth offset).
        with torch.no_grad():
            cameras.delta.zero_()
        cam = current_poses(cameras, focal_dolly)
        point = init[:, :3, :3].transpose(-1, -2) @ offset  # (N, 3) world points
        x = (cam[:, :3, :3] @ point.unsqueeze(-1)).squeeze(-1) + cam[:, :3, 3]
        return (cameras.K @ x.unsqueeze(-1)).squeeze(-1)[:, :2] / x[:, 2:]

    def focal_gradient(cameras, focal_dolly, offset):
        offset = torch.tensor(offset, dtype=init.dtype)
        g, = torch.autograd.grad(project(cameras, focal_dolly, offset).sum(), cameras.dlog_focal)
        return abs(float(g))

    # A dolly zoom: points at the origin's depth keep their image whatever the focal...
    assert focal_gradient(dolly, True, [0.3, -0.2, 0.0]) < 1e-4  # float32 look-at cameras
    assert focal_gradient(plain, False, [0.3, -0.2, 0.0]) > 1.0
    # ...points nearer or farther move (perspective), far less than without the coupling.
    assert 0 < focal_gradient(dolly, True, [0.3, -0.2, 0.4]) < 0.3 * focal_gradient(
        plain, False, [0.3, -0.2, 0.4])


def test_focal_dolly_is_off_by_default_and_not_in_the_state_dict():
    cams = _look_at_origin(2)
    cameras = _refinement_cameras(cams, 20.0, 8, learn_focal=True)
    cfg = OptimConfig(iterations=1, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-4))
    assert not cfg.focal_dolly and not RefineConfig().train.focal_dolly
    opt = JointOptimizer(BlobField(), cameras, torch.zeros(2, 3, 8, 8), cfg, torch.Generator())
    with torch.no_grad():
        cameras.dlog_focal.fill_(0.05)
    assert torch.equal(opt.cam_from_world(), cameras.cam_from_world)  # no dolly scaling
    state = cameras.state_dict()
    assert set(state) == {"init_cam_from_world", "init_focal", "init_principal", "delta",
                          "dlog_focal", "dprincipal", "_extra_state"}
    assert not any("dolly" in k for k in state["_extra_state"])


def _focal_schedule_config(focal_warmup: float) -> OptimConfig:
    return OptimConfig(iterations=100, rays_per_batch=8, num_samples=4, importance_samples=0,
                       near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                       lr_grid=(1e-2, 1e-3), lr_pose=(1e-2, 1e-4), pose_warmup=0.1,
                       lr_focal=(1e-3, 1e-5), focal_warmup=focal_warmup)


def test_focal_end_freezes_the_focal_for_the_rest_of_the_run():
    base = _focal_schedule_config(0.2)
    early = OptimConfig(**{**base.__dict__, "focal_end": 0.1})
    assert [focal_lr(early, i) for i in range(10)] == [focal_lr(base, i) for i in range(10)]
    assert focal_lr(early, 9) > 0
    assert [focal_lr(early, i) for i in range(10, 101)] == [0.0] * 91
    # the pose schedule ignores the focal's freeze
    assert [pose_lr(early, i) for i in range(100)] == [pose_lr(base, i) for i in range(100)]
    for end in (0.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="focal_end must satisfy"):
            OptimConfig(**{**base.__dict__, "focal_end": end})


def test_focal_anneal_ends_the_decay_where_the_focal_is_frozen():
    base = OptimConfig(**{**_focal_schedule_config(0.02).__dict__, "focal_end": 0.5})
    ann = OptimConfig(**{**base.__dict__, "focal_anneal": True})
    rates = [focal_lr(ann, i) for i in range(100)]
    assert rates[50:] == [0.0] * 50
    # ramp over 2 steps, then lr_focal[0] -> lr_focal[1] over the 50 learning iterations
    assert rates[0] == pytest.approx(1e-3 / 2)
    assert rates[49] == pytest.approx(1e-3 * (1e-2) ** (49 / 50))
    assert rates[49] < 2e-5 < [focal_lr(base, i) for i in range(100)][49]
    with pytest.raises(ValueError, match="focal_anneal needs focal_end < 1"):
        OptimConfig(**{**base.__dict__, "focal_end": 1.0, "focal_anneal": True})


def test_save_checkpoint_replaces_whole_and_leaves_no_temporary(tmp_path):
    from torchcam3d.refine.joint import save_checkpoint

    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"iteration": 1, "x": torch.arange(3)}, path)
    save_checkpoint({"iteration": 2, "x": torch.arange(4)}, path)
    state = torch.load(path, weights_only=True)
    assert state["iteration"] == 2 and torch.equal(state["x"], torch.arange(4))
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]
    with pytest.raises((RuntimeError, OSError)):
        save_checkpoint({"iteration": 3}, tmp_path / "missing" / "checkpoint.pt")
    assert torch.load(path, weights_only=True)["iteration"] == 2


def test_load_checkpoint_checks_the_config_and_the_file(tmp_path):
    import json

    from torchcam3d.refine.config import ConfigError, config_to_dict
    from torchcam3d.refine.joint import load_checkpoint, save_checkpoint
    from torchcam3d.refine.multiview import RefineConfig

    path = tmp_path / "checkpoint.pt"
    cfg = replace_config(RefineConfig(), seed=2, iterations=50)
    save_checkpoint({"x": torch.arange(3), "config": json.dumps(config_to_dict(cfg))}, path)
    for mmap in (False, True):
        state = load_checkpoint(path, replace_config(cfg, threads=2), mmap=mmap)
        assert torch.equal(state["x"], torch.arange(3))
    with pytest.raises(ConfigError, match=r"protocol.seed \(2 there, 3 now\), "
                       r"train.iterations \(50 there, 60 now\)"):
        load_checkpoint(path, replace_config(cfg, seed=3, iterations=60))
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "none.pt", cfg)


def test_training_clock_sums_ticks_and_skips_time_before_a_restart():
    import time

    from torchcam3d.refine.joint import _TrainingClock

    clock = _TrainingClock.from_state({"seconds": 10.0})  # a checkpoint without cpu_seconds
    assert clock.as_dict() == {"seconds": 10.0, "cpu_seconds": 0.0}
    time.sleep(0.05)
    clock.restart()  # the sleep is not training time
    clock.tick()
    assert 10.0 <= clock.seconds < 10.04
    end = time.process_time() + 0.05
    while time.process_time() < end:  # busy: counts as wall and CPU time
        pass
    clock.tick()
    assert clock.seconds >= 10.05 and clock.cpu_seconds >= 0.05
    again = _TrainingClock(**clock.as_dict())
    assert again.as_dict() == clock.as_dict()


def _grid_optimizer(cams, images, grid_tv, generator):
    from torchcam3d.scene.fields import GridField

    cfg = OptimConfig(iterations=10, rays_per_batch=64, num_samples=8, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(2e-2, 1e-3), grid_tv=grid_tv,
                      occupancy_every=0)
    torch.manual_seed(0)
    field = GridField(resolutions=[4, 8], features=2, hidden=8, coarse_to_fine=None)
    return JointOptimizer(field, _refinement_cameras(cams, 15.0, images.shape[-1]), images,
                          cfg, generator)


def test_grid_tv_adds_the_penalty_to_the_objective_not_to_the_reported_loss():
    true = _look_at_origin(4)
    images = _render_truth(true, size=8)
    opts = [_grid_optimizer(true, images, w, torch.Generator().manual_seed(0))
            for w in (0.0, 0.5, 0.5)]
    for opt in opts[:2]:
        opt.scene_optimizer.step = lambda: None  # keep the gradients of the first step
    plain, smooth, check = opts
    assert float(plain.step()) == float(smooth.step())  # same batch and state: same MSE
    check.field.zero_grad()
    (0.5 * check.field.total_variation()).backward()
    named = dict(plain.field.named_parameters())
    grids = 0
    for n, p in smooth.field.named_parameters():
        tv = dict(check.field.named_parameters())[n].grad
        if tv is None:  # the decoder: no penalty
            torch.testing.assert_close(p.grad, named[n].grad, atol=0, rtol=0)
            continue
        grids += 1
        assert float(tv.abs().max()) > 0
        torch.testing.assert_close(p.grad, named[n].grad + tv, atol=1e-7, rtol=1e-6)
    assert grids == 2


def test_grid_tv_needs_a_grid_field_and_a_non_negative_weight():
    true = _look_at_origin(3)
    images = torch.zeros(3, 3, 8, 8)
    cfg = OptimConfig(iterations=10, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(2e-2, 1e-3), grid_tv=0.1)
    with pytest.raises(ValueError, match="grid_tv > 0 needs a grid field"):
        JointOptimizer(BlobField(), _refinement_cameras(true, 15.0, 8), images, cfg,
                       torch.Generator())
    from torchcam3d.scene.fields import NDCField, NeuralField

    wrapped = NDCField(NeuralField(2, None, 8, 2, 4, None), 15.0, 15.0, 8, 8, 1.0)
    with pytest.raises(ValueError, match="got a NDCField without one"):
        JointOptimizer(wrapped, _refinement_cameras(true, 15.0, 8), images, cfg,
                       torch.Generator())
    with pytest.raises(ValueError, match="grid_tv must be >= 0"):
        OptimConfig(**{**cfg.__dict__, "grid_tv": -1.0})
    from torchcam3d.refine.config import ConfigError

    with pytest.raises(ConfigError, match="grid_tv needs field: grid"):
        load_config(RefineConfig, None, ["scene.field=mlp", "scene.grid_tv=0.1"])
    assert load_config(RefineConfig, None, ["scene.grid_tv=0.1"]).scene.grid_tv == 0.1


def test_pose_pivot_reaches_the_refinement_cameras_and_reregistration():
    from torchcam3d.refine.reregister import _set_pose

    true = _look_at_origin(3)
    cams = _refinement_cameras(true, 15.0, 8, pose_pivot=(0.0, 0.0, 2.0))
    assert cams.pose_pivot == (0.0, 0.0, 2.0) and cams.pose_frame == "world"
    target = perturb_rotation_translation(true[1:2], 10.0, 0.3,
                                          torch.Generator().manual_seed(3))[0]
    _set_pose(cams, 1, target, None)  # delta such that S exp(delta) S^-1 reaches the target
    torch.testing.assert_close(cams.cam_from_world[1].detach(), target, atol=1e-5, rtol=0)
    cfg = load_config(RefineConfig, None, ["protocol.pose_pivot=[0, 0, 2]"])
    assert cfg.protocol.pose_pivot == (0.0, 0.0, 2.0)


def test_centre_pose_gradient_removes_the_cameras_common_mode():
    true = _look_at_origin(5)
    images = _render_truth(true)
    init = perturb_rotation_translation(true, 2.0, 0.03, torch.Generator().manual_seed(1))
    grads = []
    for centre in (False, True):
        opt = _optimizer(init, images, 10, torch.Generator().manual_seed(0))
        opt.config = OptimConfig(**{**opt.config.__dict__, "centre_pose_gradient": centre})
        opt = JointOptimizer(opt.field, opt.cameras, images, opt.config,
                             torch.Generator().manual_seed(0))
        opt.step()
        grads.append(opt.cameras.delta.grad.clone())
    plain, centred = grads
    assert float(plain.mean(0).abs().max()) > 1e-4  # there is a common mode to remove
    torch.testing.assert_close(centred, plain - plain.mean(0), atol=1e-7, rtol=1e-6)
    torch.testing.assert_close(centred.mean(0), torch.zeros(6), atol=1e-7, rtol=0)


def test_centre_pose_gradient_needs_the_world_frame():
    true = _look_at_origin(3)
    cfg = OptimConfig(iterations=10, rays_per_batch=8, num_samples=4, importance_samples=0,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-3, 1e-4),
                      lr_grid=(1e-2, 1e-3), lr_pose=(2e-2, 1e-3), centre_pose_gradient=True)
    cams = _refinement_cameras(true, 15.0, 8, pose_frame="camera")
    with pytest.raises(ValueError, match="centre_pose_gradient needs pose_frame='world'"):
        JointOptimizer(BlobField(), cams, torch.zeros(3, 3, 8, 8), cfg, torch.Generator())
