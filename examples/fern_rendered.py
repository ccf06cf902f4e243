"""The fern refinement on images that the model can represent exactly.

Usage::

    torchcam3d refine --config configs/barf_fern.yaml --out runs/fern   # a trained model
    python examples/fern_rendered.py runs/fern [key=value ...]          # e.g. seed=1

Renders the trained model of a finished forward-facing run at COLMAP's training poses (mapped
into the model's world by the Sim(3) that aligns the run's cameras to COLMAP's), then runs the
run's own config on these renders instead of the photos: every camera from the identity again,
``key=value`` overriding the config. The renders hold nothing the model class cannot
represent (no detail finer than the grid, no view-dependent effects, no lens distortion), so
the error left at the end is the method's own (optimisation, resolution, iterations) and the
difference from the real run's error is what the photos' departures from the model cost.
Prints the pose errors every 1000 iterations and at the end, in the real run's units.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from torchcam3d.refine import (
    JointOptimizer,
    RefineConfig,
    align_cameras,
    apply_sim3_to_cameras,
    load_config,
    pose_errors,
)
from torchcam3d.refine.metrics import pose_error_summary
from torchcam3d.refine.multiview import render_images, setup


def rendered_views(run: Path) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The run's model rendered at the true training poses: ``(images (N, 3, H, W), true
    cam_from_world (N, 4, 4) in the model's world, scale)``, ``scale`` converting the model
    world's lengths to the run's."""
    cfg = load_config(RefineConfig, run / "config.json")
    _, model, true_train, _, _ = setup(cfg)
    model.load_state_dict(torch.load(run / "checkpoint.pt", weights_only=True)["trainer"])
    true_train = true_train.double()
    _, sim = align_cameras(model.cam_from_world().detach().double(), true_train)
    true_in_model = apply_sim3_to_cameras(true_train, sim.inverse())
    images = render_images(model, model.cameras.at_poses(true_in_model.to(model.cameras.dtype)),
                           cfg.evaluation.eval_chunk)
    return images.clamp(0, 1), true_in_model, float(sim.scale)


def errors(opt: JointOptimizer, truth: torch.Tensor, scale: float) -> dict:
    est = opt.cam_from_world().detach().to(truth.dtype)
    out = pose_error_summary(pose_errors(est, truth, undefined="nan"), truth)
    out["translation_error_x100"] *= scale
    return out


def main(argv: list[str]) -> dict:
    if not argv or "=" in argv[0]:
        raise SystemExit(__doc__)
    run = Path(argv[0])
    if not (run / "checkpoint.pt").is_file():
        raise SystemExit(f"{run} holds no checkpoint.pt of a finished run")
    images, truth, scale = rendered_views(run)
    cfg = load_config(RefineConfig, run / "config.json", argv[1:])
    _, base, _, _, _ = setup(cfg)
    opt = JointOptimizer(base.field, base.cameras, images.to(base.colors.dtype), base.config,
                         base.generator)
    torch.set_num_threads(cfg.run.threads)
    for it in range(1, cfg.train.iterations + 1):
        opt.step(check_finite=it % 100 == 0)
        if it % 1000 == 0 or it == cfg.train.iterations:
            e = errors(opt, truth, scale)
            print(f"iteration {it}: rotation {e['rotation_error_deg']:.3f} deg (common "
                  f"{e['rotation_common_deg']:.3f}, per camera {e['rotation_residual_deg']:.3f}), "
                  f"translation {e['translation_error_x100']:.3f} (x100)", flush=True)
    return e


if __name__ == "__main__":
    main(sys.argv[1:])
