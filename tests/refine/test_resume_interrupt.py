"""Ctrl-C / SIGTERM at any moment, then --resume: bitwise the uninterrupted run."""

import os
import signal
import threading

import pytest
import torch

from torchcam3d.refine.config import load_config
from torchcam3d.refine.driver import run_refinement
from torchcam3d.refine.joint import JointOptimizer
from torchcam3d.refine.multiview import RefineConfig

_TINY = ["iterations=40", "rays_per_batch=48", "num_samples=12", "log_every=5",
         "checkpoint_every=1000", "test_iterations=0", "holdout_every=10",
         "grid_resolutions=[8,16]", "occupancy_warmup=10", "occupancy_every=10",
         "reregister_at=[0.5]", "reregister_factor=1.5"]


def _state(path):
    return torch.load(path / "checkpoint.pt", weights_only=True)


def _equal(a, b, where=""):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.parametrize(("signum", "at"), [(signal.SIGINT, 13), (signal.SIGTERM, 21)])
def test_interrupt_mid_step_then_resume_is_bitwise_the_uninterrupted_run(
        tmp_path, monkeypatch, signum, at):
    cfg = load_config(RefineConfig, None, _TINY)
    full = run_refinement(cfg, tmp_path / "full", progress=False).metrics
    assert not full["interrupted"] and full["iterations_done"] == 40

    step = JointOptimizer.step
    fired = []

    def step_with_signal(self, *args, **kwargs):
        if self.iteration == at and not fired:  # the signal lands inside this step
            fired.append(True)
            threading.Timer(0.001, os.kill, (os.getpid(), signum)).start()
            kwargs["_delay"] = True
        delay = kwargs.pop("_delay", False)
        out = step(self, *args, **kwargs)
        if delay:
            threading.Event().wait(0.05)  # the timer fires before this step returns
        return out

    monkeypatch.setattr(JointOptimizer, "step", step_with_signal)
    part = run_refinement(cfg, tmp_path / "split", progress=False).metrics
    monkeypatch.undo()
    assert fired and part["interrupted"] and part["iterations_done"] == at + 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers restored
    rest = run_refinement(cfg, tmp_path / "split", resume=True, progress=False).metrics
    assert not rest["interrupted"] and rest["iterations_done"] == 40
    a, b = _state(tmp_path / "full"), _state(tmp_path / "split")
    _equal(a["trainer"], b["trainer"], "trainer")
    assert a["history"] == b["history"]
    assert "trainer" in a
    for key in ("rotation_error_deg", "translation_error_x100", "psnr_heldout"):
        assert full[key] == rest[key]


def test_cli_refuses_an_output_folder_holding_a_run(tmp_path, capsys):
    from torchcam3d.cli import main

    (tmp_path / "checkpoint.pt").write_bytes(b"not touched")
    assert main(["refine", "--out", str(tmp_path), "--no-progress", "--set", "iterations=2"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (tmp_path / "checkpoint.pt").read_bytes() == b"not touched"


def test_library_runs_restore_the_thread_count_and_the_global_rng(tmp_path):
    cfg = load_config(RefineConfig, None, _TINY + ["iterations=3", "threads=1"])
    torch.set_num_threads(2)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    run_refinement(cfg, tmp_path, progress=False)
    assert torch.get_num_threads() == 2
    assert torch.equal(torch.rand(3), expected)


def test_the_demo_never_overwrites_an_earlier_run(tmp_path):
    from torchcam3d.cli.demo import free_folder as _free_folder

    base = tmp_path / "runs" / "demo"
    assert _free_folder(base, resume=False) == base  # nothing there yet
    base.mkdir(parents=True)
    (base / "config.json").write_text("{}")
    assert _free_folder(base, resume=False) == base  # no checkpoint: nothing to lose
    (base / "checkpoint.pt").write_bytes(b"run 1")
    assert _free_folder(base, resume=False) == tmp_path / "runs" / "demo-2"
    assert _free_folder(base, resume=True) == base
    (tmp_path / "runs" / "demo-2" / "no_c2f").mkdir(parents=True)
    (tmp_path / "runs" / "demo-2" / "no_c2f" / "checkpoint.pt").write_bytes(b"baseline")
    assert _free_folder(base, resume=False) == tmp_path / "runs" / "demo-3"
