"""``torchcam3d refine``: 3D joint pose + scene refinement (BARF) from a YAML config.

``torchcam3d refine --config configs/barf_lego.yaml --out DIR [--baselines] [--set ...]``
shows progress, writes ``DIR/metrics.json``, figures (pose error against iterations, camera
frustums before and after alignment, held-out renders), the refined cameras
(``DIR/cameras/colmap``, ``DIR/cameras/transforms.json``) and ends with a table of results.

Launched by ``torchrun`` (``torchrun --nproc_per_node=2 -m torchcam3d refine ...``), the run is
data-parallel (:mod:`torchcam3d.refine.distributed`): rank 0 writes the outputs and shows the
progress; the other ranks compute the same run in a scratch folder.
"""

from __future__ import annotations

import argparse

from ._common import (
    _scratch_output,
    add_experiment_arguments,
    load_run_config,
    refine_one,
    run_experiment,
)

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser, default_out: str | None = "runs/refine"
                  ) -> None:
    """Arguments of ``torchcam3d refine``."""
    add_experiment_arguments(parser, default_out)


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d refine``; returns the exit status."""
    from ..refine import distributed
    from ..refine.multiview import RefineConfig

    cfg = load_run_config(RefineConfig, args)  # loaded once, for the device and for the run
    if isinstance(cfg, int):
        return cfg
    distributed.init_from_env(cfg.data.device)  # the backend follows the device (NCCL: CUDA)
    if distributed.is_main_process():
        return _run_refine(args, cfg, main_process=True)
    with _scratch_output(args):
        return _run_refine(args, cfg, main_process=False)


def _run_refine(args: argparse.Namespace, cfg, *, main_process: bool) -> int:
    from ..refine.multiview import BASELINES, RefineConfig

    return run_experiment(args, RefineConfig, BASELINES, refine_one, "barf",
                          main_process=main_process, cfg=cfg)
