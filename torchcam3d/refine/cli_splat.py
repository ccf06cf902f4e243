"""``torchcam3d splat``: the splatting variant of the 3D refinement from a YAML config.

``torchcam3d splat --config configs/barf_lego_splat.yaml --out DIR [--baselines] [--set ...]``
shows tqdm progress, writes ``DIR/metrics.json`` (with the baselines' keys under
``baselines`` when ``--baselines`` is given), PNG figures (pose error against iterations,
camera frustums before/after alignment, rendered against true held-out views) and ends with a
table of results. Also runnable as ``python -m torchcam3d.refine.cli_splat``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from .cli import add_common_arguments, format_table, have_matplotlib, prepare_run

__all__ = ["add_arguments", "run"]

_KEYS = ["rotation_error_deg", "translation_error_x100", "psnr_heldout", "ssim_heldout",
         "seconds"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d splat``."""
    add_common_arguments(parser, "runs/splat")
    parser.add_argument("--baselines", action="store_true",
                        help="also run the baselines (no refinement, no coarse-to-fine) on the "
                             "same perturbation draw")
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt when it exists")


def _one(cfg, out: Path, resume: bool, progress: bool) -> dict:
    from .metrics import pose_errors
    from .plots import plot_cameras, plot_history, plot_views
    from .splat import run_splat

    m = run_splat(cfg, out, resume=resume, progress=progress)
    renders = m.pop("_renders", None)
    _, trainer, true_train, _, test_images = m.pop("_context")
    if not have_matplotlib():
        return m
    if m["history"]:
        plot_history(m["history"], ["rotation_error_deg", "translation_error_x100"],
                     out / "pose_error.png", "pose error after Sim(3) alignment")
    before = pose_errors(trainer.poses.init_cam_from_world, true_train)["aligned"]
    after = pose_errors(trainer.poses.cam_from_world().detach(), true_train)["aligned"]
    plot_cameras(true_train, before, after, out / "cameras.png")
    if renders is not None:
        plot_views(renders, test_images, out / "views.png")
    return m


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d splat``; returns the exit status."""
    from .joint import NonFiniteLossError
    from .splat import BASELINES, SplatConfig

    prepared = prepare_run(SplatConfig, args)
    if prepared is None:
        return 2
    cfg, out = prepared
    rows = []
    try:
        main = _one(cfg, out, args.resume, not args.no_progress)
        rows.append(("splat", main))
        if getattr(args, "baselines", False) and not main["interrupted"]:
            main["baselines"] = {}
            for name, change in BASELINES.items():
                m = _one(dataclasses.replace(cfg, **change), out / name, args.resume,
                         not args.no_progress)
                rows.append((name, m))
                main["baselines"][name] = {k: m.get(k) for k in _KEYS}
            (out / "metrics.json").write_text(json.dumps(main, indent=2))
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(format_table(rows, _KEYS + ["initial_rotation_error_deg"]))
    if main["interrupted"]:
        print(f"interrupted: checkpoint and metrics so far in {out} (rerun with --resume)")
    else:
        print(f"results in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run."""
    parser = argparse.ArgumentParser(prog="torchcam3d splat")
    add_arguments(parser)
    return int(run(parser.parse_args(argv)) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
