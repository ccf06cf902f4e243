"""``torchcam3d splat``: the splatting variant of the 3D refinement from a YAML config.

``torchcam3d splat --config configs/barf_lego_splat.yaml --out DIR [--baselines] [--set ...]``
shows tqdm progress, writes ``DIR/metrics.json`` (with the baselines' keys under
``baselines`` when ``--baselines`` is given), PNG figures (pose error against iterations,
camera frustums before/after alignment, rendered against true held-out views) and ends with a
table of results. Also runnable as ``python -m torchcam3d.refine.cli_splat``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli import add_experiment_arguments, run_experiment, save_refinement_figures

__all__ = ["add_arguments", "run"]

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d splat``."""
    add_experiment_arguments(parser, "runs/splat")


def _one(cfg, out: Path, resume: bool, progress: bool) -> dict:
    from .splat import run_splat

    m = run_splat(cfg, out, resume=resume, progress=progress)
    renders = m.pop("_renders", None)
    _, trainer, true_train, _, test_images = m.pop("_context")
    save_refinement_figures(m, out, trainer.cameras.init_cam_from_world,
                            trainer.cameras.cam_from_world, true_train, renders, test_images)
    return m


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d splat``; returns the exit status."""
    from .splat import BASELINES, SplatConfig

    return run_experiment(args, SplatConfig, BASELINES, _one, "splat")


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run."""
    parser = argparse.ArgumentParser(prog="torchcam3d splat")
    add_arguments(parser)
    return int(run(parser.parse_args(argv)) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
