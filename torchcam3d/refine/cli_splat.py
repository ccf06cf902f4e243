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

from .cli import add_experiment_arguments, refine_one, run_experiment

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d splat``."""
    add_experiment_arguments(parser, "runs/splat")


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d splat``; returns the exit status."""
    from .splat import BASELINES, SplatConfig

    return run_experiment(args, SplatConfig, BASELINES, refine_one, "splat")


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run."""
    parser = argparse.ArgumentParser(prog="torchcam3d splat")
    add_arguments(parser)
    return int(run(parser.parse_args(argv)) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
