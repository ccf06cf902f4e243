"""The one driver of the 3D refinement experiments: a scene model and the cameras, jointly.

:func:`run_refinement` runs any 3D experiment config: a radiance field
(:class:`~torchcam3d.refine.schema.RefineConfig`, trained by
:class:`~torchcam3d.refine.joint.JointOptimizer` on ray batches) or a Gaussian cloud
(:class:`~torchcam3d.refine.schema.SplatConfig`, trained by
:class:`~torchcam3d.refine.splat.SplatTrainer` on whole images). Both trainers offer the same
interface: ``iteration``, ``step(check_finite=...)``, ``cameras`` (the training views' camera
module), ``cam_from_world()``, ``focal()``, ``reregistrations``, ``state_dict()`` and
``load_state_dict()``; each experiment module provides ``setup(cfg)``, ``evaluate(...)`` and
``history_entry(...)``. The driver owns what they share: the checkpoint and its resumption,
the training loop (:func:`~torchcam3d.refine.joint.run_training`), the clocks, the metrics and
the returned :class:`RefinementResult`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ._runtime import torch_threads
from .config import config_to_dict
from .joint import _TrainingClock, load_checkpoint, run_training, save_checkpoint
from .metrics import pose_errors

__all__ = ["RefinementResult", "run_refinement", "export_cameras"]


@dataclass
class RefinementResult:
    """What :func:`run_refinement` returns.

    Attributes:
        metrics: what ``metrics.json`` holds: ``rotation_error_deg``,
            ``translation_error_x100`` (after BARF's Sim(3) alignment over the training
            cameras), ``psnr_heldout``, ``ssim_heldout``, ``seconds`` (wall clock of training),
            ``cpu_seconds`` (CPU time of training: what an idle machine needs),
            ``initial_*`` errors, ``per_camera``, ``history``, ``reregistrations``,
            ``iterations_done``, ``interrupted`` (true after Ctrl-C or SIGTERM); for learned
            focal lengths also ``focal`` (pixels) and ``focal_error_pct`` (against the data's).
        trainer: the trainer in its final state (its ``cameras``, its scene).
        data: the scene's images and true cameras.
        true_train, true_test: ``(N, 4, 4)`` true training and held-out cameras.
        test_images: ``(V, 3, H, W)`` held-out images.
        renders: ``(V, 3, H, W)`` held-out renders after test-time pose refinement, or
            ``None`` (a stopped run, or no held-out views).
    """

    metrics: dict
    trainer: Any
    data: Any
    true_train: torch.Tensor
    true_test: torch.Tensor
    test_images: torch.Tensor
    renders: torch.Tensor | None = None


class _phase:
    """A one-step progress bar around a phase of the run (setup, evaluation): its name while it
    runs, its duration when done."""

    def __init__(self, desc: str, enabled: bool):
        self.desc, self.enabled = desc, enabled

    def __enter__(self):
        from tqdm import tqdm

        self.bar = tqdm(total=1, desc=self.desc, disable=not self.enabled, dynamic_ncols=True,
                        bar_format="{desc}: {elapsed}")
        return self

    def __exit__(self, *exc):
        self.bar.update(1)
        self.bar.close()
        return False


def _experiment(cfg):
    """The experiment module of a config: ``multiview`` (radiance field) or ``splat``."""
    from .schema import RefineConfig, SplatConfig

    if isinstance(cfg, RefineConfig):
        from . import multiview

        return multiview, "refine"
    if isinstance(cfg, SplatConfig):
        from . import splat

        return splat, "splat"
    raise TypeError(f"run_refinement takes a RefineConfig or a SplatConfig, got "
                    f"{type(cfg).__name__}")


def run_refinement(cfg, out_dir: str | Path, *, resume: bool = False, progress: bool = True,
                   stop_after: int | None = None, on_log=None) -> RefinementResult:
    """Run one 3D refinement and its evaluation; write ``metrics.json`` and a checkpoint.

    Args:
        cfg: a :class:`~torchcam3d.refine.schema.RefineConfig` or
            :class:`~torchcam3d.refine.schema.SplatConfig`.
        out_dir: output folder (``checkpoint.pt``, ``metrics.json``).
        resume: continue from ``out_dir/checkpoint.pt`` when it exists (the checkpoint's
            config must match outside the run section).
        progress: show a tqdm bar.
        stop_after: stop (with a checkpoint, no evaluation) after this iteration.
        on_log: called with each new ``history`` entry (a dict: ``iteration``, ``loss``, the
            pose errors) as it is recorded, e.g. to write it to TensorBoard; it only reads.

    Returns:
        :class:`RefinementResult`.

    Raises:
        NonFiniteLossError: when the loss becomes NaN/inf (a checkpoint of the last good state
            is not overwritten).
        ConfigError: resuming a checkpoint written with another config.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with torch_threads(cfg.run.threads):
        return _run(cfg, out, resume, progress, stop_after, on_log)


def _run(cfg, out: Path, resume: bool, progress: bool, stop_after: int | None, on_log=None
         ) -> RefinementResult:
    from tqdm import tqdm

    module, desc = _experiment(cfg)
    with _phase("setup (data, scene, cameras)", progress):
        data, trainer, true_train, true_test, test_images = module.setup(cfg)
    ckpt = out / "checkpoint.pt"
    history: list[dict] = []
    clock = _TrainingClock()  # wall and process CPU time of training
    if resume and ckpt.is_file():
        state = load_checkpoint(ckpt, cfg)
        trainer.load_state_dict(state["trainer"])
        history, clock = list(state["history"]), _TrainingClock.from_state(state)
    initial = pose_errors(trainer.cameras.init_cam_from_world, true_train, undefined="nan")

    def save() -> None:
        save_checkpoint({"trainer": trainer.state_dict(), "history": history,
                         **clock.as_dict(), "config": json.dumps(config_to_dict(cfg))}, ckpt)

    def log(loss: float) -> None:
        history.append(module.history_entry(trainer, true_train, loss))
        bar.set_postfix(loss=f"{loss:.4f}", rot=f"{history[-1]['rotation_error_deg']:.3f}")
        if on_log is not None:
            on_log(history[-1])

    iterations = cfg.train.iterations
    end = iterations if stop_after is None else min(stop_after, iterations)
    bar = tqdm(total=end, initial=trainer.iteration, disable=not progress, desc=desc,
               dynamic_ncols=True)
    clock.restart()
    # a NonFiniteLossError propagates from here (no checkpoint of the bad state)
    interrupted = run_training(trainer, end, log_every=cfg.run.log_every,
                               checkpoint_every=cfg.run.checkpoint_every, log=log, save=save,
                               clock=clock, bar=bar)
    clock.tick()
    save()
    metrics: dict = {"initial_rotation_error_deg": float(initial["rotation_deg"].mean()),
                     "initial_translation_error_x100": float(100 * initial["translation"].mean()),
                     "iterations_done": trainer.iteration, "interrupted": interrupted}
    renders = None
    if interrupted or trainer.iteration < iterations:
        if history:  # the learned focal too, when there is one
            metrics.update({k: history[-1][k] for k in
                            ("rotation_error_deg", "translation_error_x100", "focal")
                            if k in history[-1]})
    else:
        t1 = time.perf_counter()
        with _phase("evaluation (alignment, test-time poses, held-out renders)", progress):
            result, renders = module.evaluate(trainer, true_train, true_test, test_images, cfg)
        metrics.update(result)
        metrics["seconds_eval"] = time.perf_counter() - t1
    metrics.update(clock.as_dict())
    if (cfg.protocol.learn_focal or cfg.protocol.focal_init_error) and "focal" in metrics:
        metrics["focal_error_pct"] = 100.0 * (metrics["focal"] / data.focal - 1.0)
    metrics["history"] = history
    metrics["reregistrations"] = list(trainer.reregistrations)
    if not interrupted and trainer.iteration >= iterations:
        export_cameras(trainer, data, cfg, out / "cameras")
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return RefinementResult(metrics, trainer, data, true_train, true_test, test_images, renders)


def export_cameras(trainer, data, cfg, folder: Path) -> None:
    """Write the refined training cameras as a COLMAP model (``folder/colmap``, binary) and a
    nerfstudio ``folder/transforms.json``, in the data's own world frame and scale.

    The poses are the trainer's current ones (the learned frame: the data's frame when the
    run starts from the data's poses, perturbed or not; an arbitrary similarity of it when
    every camera starts at the identity), the intrinsics the current ones (a learned focal
    included), ``DataConfig.rescale`` (centring and scale) undone. Nothing is written for
    data without image files.
    """
    from ..io import write_colmap_model, write_transforms_json
    from .multiview import split_views

    if data.image_paths is None:
        return
    train_idx, _ = split_views(len(data.names), cfg.data.holdout_every, cfg.data.holdout_last)
    cams = trainer.cameras
    T = data.to_file_frame(trainer.cam_from_world().detach().to(torch.float64).cpu())
    dist = None if cams.distortion is None else cams.distortion.detach().to(torch.float64).cpu()
    refined = cams._like(cams.K.detach().to(torch.float64).cpu(), T, dist)
    paths = [data.image_paths[i] for i in train_idx.tolist()]
    folder.mkdir(parents=True, exist_ok=True)
    try:
        write_colmap_model(folder / "colmap", {1: refined}, {1: [p.name for p in paths]},
                           format="bin")
    except ValueError:  # per-view intrinsics (a learned per-view focal): one camera id each
        write_colmap_model(folder / "colmap", {i + 1: refined[i] for i in range(len(paths))},
                           {i + 1: [p.name] for i, p in enumerate(paths)}, format="bin")
    write_transforms_json(folder / "transforms.json", refined, paths)
