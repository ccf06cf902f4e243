"""``torchcam3d planar``: BARF's planar image alignment from a YAML config.

``torchcam3d planar --config configs/barf_planar.yaml --out DIR [--baselines] [--set ...]``
shows progress, writes ``DIR/metrics.json`` and figures (warp error curve, patches) and ends
with a table; ``--baselines`` adds the full-positional-encoding baseline on the same draw.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import add_common_arguments, add_resume_argument, have_matplotlib, run_experiment

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d planar``."""
    add_common_arguments(parser, "runs/planar")
    parser.add_argument("--baselines", action="store_true",
                        help="also run the full-positional-encoding baseline on the same draw")
    add_resume_argument(parser)


def _planar_one(cfg, out: Path, resume: bool, progress: bool, log: str = "none") -> dict:
    from ..refine.planar import _crop_grid, run_planar, warp_points
    from ..refine.plots import plot_history, plot_planar
    from ._board import Board

    with Board(out if log == "tensorboard" else None) as board:
        m = run_planar(cfg, out, progress=progress, resume=resume, on_log=board.on_log)
        image, pred, truth = m.pop("_images")
        if not m["interrupted"]:
            board.final(m, ["warp_error", "psnr"], m["iterations_done"],
                        {"patches/render": pred.permute(0, 3, 1, 2),
                         "patches/target": truth.permute(0, 3, 1, 2)}, limit=16)
    if not have_matplotlib():
        return m
    if m["history"]:
        plot_history(m["history"], ["warp_error", "loss"], out / "warp_error.png", "planar")
    import torch

    h, w = image.shape[-2:]
    grid = _crop_grid(h, w, cfg.crop, torch.float64).reshape(cfg.crop, cfg.crop, 2)
    corners = grid[[0, 0, -1, -1], [0, -1, -1, 0]]
    scale = max(h, w)

    def to_pix(warps):
        pts = warp_points(corners.expand(len(warps), -1, -1), torch.tensor(warps).double())
        return [[((x / w * scale + 1) / 2 * w, (y / h * scale + 1) / 2 * h) for x, y in p]
                for p in pts.tolist()]

    plot_planar(image, to_pix(m["warps_true"]), to_pix(m["warps_estimated"]), pred, truth,
                out / "patches.png")
    return m


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d planar``; returns the exit status."""
    from ..refine.planar import PlanarConfig

    return run_experiment(args, PlanarConfig, {"full_pe": {"coarse_to_fine": None}}, _planar_one,
                          "barf", keys=["warp_error", "psnr", "seconds"],
                          table_keys=["warp_error", "psnr", "initial_warp_error", "seconds"])
