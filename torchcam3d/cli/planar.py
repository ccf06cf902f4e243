"""``torchcam3d planar``: BARF's planar image alignment from a YAML config.

``torchcam3d planar --config configs/barf_planar.yaml --out DIR [--baselines] [--set ...]``
shows progress, writes ``DIR/metrics.json`` and figures (warp error curve, patches) and ends
with a table; ``--baselines`` adds the full-positional-encoding baseline on the same draw.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._common import (
    _print_outcome,
    add_common_arguments,
    add_resume_argument,
    format_table,
    have_matplotlib,
    prepare_run,
)

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d planar``."""
    add_common_arguments(parser, "runs/planar")
    parser.add_argument("--baselines", action="store_true",
                        help="also run the full-positional-encoding baseline on the same draw")
    add_resume_argument(parser)


def _planar_one(cfg, out: Path, resume: bool, progress: bool) -> dict:
    from ..refine.planar import _crop_grid, run_planar, warp_points
    from ..refine.plots import plot_history, plot_planar

    m = run_planar(cfg, out, progress=progress, resume=resume)
    image, pred, truth = m.pop("_images")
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
    from ..refine.config import ConfigError
    from ..refine.joint import NonFiniteLossError
    from ..refine.planar import PlanarConfig

    prepared = prepare_run(PlanarConfig, args)
    if isinstance(prepared, int):
        return prepared
    cfg, out = prepared
    rows = []
    resume, progress = getattr(args, "resume", False), not args.no_progress
    try:
        main = _planar_one(cfg, out, resume, progress)
        rows.append(("barf", main))
        if getattr(args, "baselines", False) and not main["interrupted"]:
            import dataclasses

            base_cfg = dataclasses.replace(cfg, coarse_to_fine=None)
            base = _planar_one(base_cfg, out / "full_pe", resume, progress)
            rows.append(("full_pe", base))
            main["baselines"] = {"full_pe": {k: base[k] for k in ("warp_error", "psnr",
                                                                  "seconds")}}
            (out / "metrics.json").write_text(json.dumps(main, indent=2))
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:  # a baseline's checkpoint from another config
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_table(rows, ["warp_error", "psnr", "initial_warp_error", "seconds"]))
    _print_outcome(rows, out)
    return 0
