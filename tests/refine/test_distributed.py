"""Data-parallel refinement: 2 gloo processes match one process with the same total batch."""

import math
import os
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from torchcam3d.cameras import PinholeCamera
from torchcam3d.refine import distributed
from torchcam3d.refine.joint import JointOptimizer, OptimConfig, refinement_cameras
from torchcam3d.scene.fields import GridField

STEPS = 12


def _problem():
    """A tiny float64 problem: grid field, 3 perturbed cameras, random images."""
    torch.manual_seed(0)
    field = GridField(resolutions=(4, 8), features=2, hidden=8, coarse_to_fine=(0.0, 0.5),
                      occupancy_resolution=8).double()
    cams = []
    for i in range(3):
        a = 2 * math.pi * i / 3
        c = torch.tensor([3 * math.cos(a), 3 * math.sin(a), 1.0], dtype=torch.float64)
        z = -c / c.norm()
        x = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        x = x / x.norm()
        R = torch.stack((x, torch.linalg.cross(z, x), z))
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3], T[:3, 3] = R, -R @ c
        cams.append(T)
    cams = torch.stack(cams)
    K = torch.tensor([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]], dtype=torch.float64)
    data = PinholeCamera(K=K, cam_from_world=cams, height=8, width=8)
    cameras = refinement_cameras(data, cams, learn_focal=True)
    images = torch.rand(3, 3, 8, 8, dtype=torch.float64)
    cfg = OptimConfig(iterations=STEPS, rays_per_batch=32, num_samples=8, importance_samples=4,
                      near=1.5, far=4.5, background=1.0, lr_scene=(1e-2, 1e-3),
                      lr_grid=(5e-2, 5e-3), lr_pose=(1e-2, 1e-3), occupancy_warmup=4,
                      occupancy_every=4, background_ray_weight=0.5)
    return JointOptimizer(field, cameras, images, cfg, torch.Generator().manual_seed(3))


def _tensors(module: torch.nn.Module) -> dict:
    """The tensors of a state dict (a camera module's also holds its settings, a dict)."""
    return {k: v for k, v in module.state_dict().items() if isinstance(v, torch.Tensor)}


def _train() -> tuple[list[float], dict]:
    opt = _problem()
    losses = [float(opt.step()) for _ in range(STEPS)]  # step returns a 0-dim tensor
    state = {k: v.detach().clone() for k, v in opt.field.state_dict().items()}
    state.update({"cameras." + k: v.detach().clone() for k, v in _tensors(opt.cameras).items()})
    return losses, state


def _worker(rank: int, world: int, store: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    try:
        losses, state = _train()
        if rank == 0:
            torch.save({"losses": losses, "state": state}, out)
    finally:
        dist.destroy_process_group()


def test_two_processes_match_one_process(tmp_path):
    torch.set_num_threads(1)
    losses, state = _train()
    out = tmp_path / "rank0.pt"
    mp.start_processes(_worker, args=(2, str(tmp_path / "store"), str(out)), nprocs=2,
                       start_method="spawn", join=True)
    got = torch.load(out, weights_only=True)
    assert got["losses"] == pytest.approx(losses, rel=1e-10)
    assert state.keys() == got["state"].keys()
    moved = 0
    for k, v in state.items():
        torch.testing.assert_close(got["state"][k], v, rtol=1e-9, atol=1e-11, msg=k)
        moved += int(not torch.equal(v, _problem_state()[k]))
    assert moved >= 3  # the run did change grids, MLP and poses


def _problem_state() -> dict:
    opt = _problem()
    state = dict(opt.field.state_dict())
    state.update({"cameras." + k: v for k, v in _tensors(opt.cameras).items()})
    return state


def test_single_process_helpers():
    assert distributed.world_size() == 1 and distributed.rank() == 0
    assert distributed.is_main_process()
    assert distributed.shard(6) == slice(0, 6)
    x = torch.tensor([1.0, 2.0])
    assert distributed.all_reduce_mean(x) is x
    if os.environ.get("WORLD_SIZE", "1") == "1":
        assert distributed.init_from_env() is False


def test_shard_needs_a_multiple_of_the_world_size(monkeypatch):
    monkeypatch.setattr(distributed, "world_size", lambda: 3)
    monkeypatch.setattr(distributed, "rank", lambda: 1)
    assert distributed.shard(9) == slice(3, 6)
    with pytest.raises(ValueError, match="multiple of the number of processes"):
        distributed.shard(8)


@pytest.mark.slow
def test_torchrun_cli_matches_single_process(tmp_path):
    # End to end: `torchrun --nproc_per_node=2 -m torchcam3d refine` equals one process.
    import json
    import shutil
    import subprocess
    import sys

    torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    common = ["refine", "--no-progress", "--set", "iterations=30", "--set", "rays_per_batch=64",
              "--set", "test_iterations=0", "--set", "log_every=10"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-m", "torchcam3d", *common, "--out", str(tmp_path / "one")],
                   check=True, env=env, capture_output=True)
    subprocess.run([torchrun, "--nproc_per_node=2", "-m", "torchcam3d", *common, "--out",
                    str(tmp_path / "two")], check=True, env=env, capture_output=True)
    one, two = (json.loads((tmp_path / n / "metrics.json").read_text()) for n in ("one", "two"))
    assert two["rotation_error_deg"] == pytest.approx(one["rotation_error_deg"], rel=1e-4)
    assert [h["loss"] for h in two["history"]] == pytest.approx(
        [h["loss"] for h in one["history"]], rel=1e-4)
    assert not list(tmp_path.glob("two/**/torchcam3d-rank*"))
