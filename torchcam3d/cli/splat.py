"""``torchcam3d splat``: the 3D refinement with a Gaussian-splatting scene, from a YAML config.

``torchcam3d splat --config configs/barf_lego_splat.yaml --out DIR [--baselines] [--set ...]``
writes what ``torchcam3d refine`` writes.
"""

from __future__ import annotations

import argparse

from ._common import add_experiment_arguments, refine_one, run_experiment

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d splat``."""
    add_experiment_arguments(parser, "runs/splat")


def run(args: argparse.Namespace) -> int:
    """Run ``torchcam3d splat``; returns the exit status."""
    from ..refine.splat import BASELINES, SplatConfig

    return run_experiment(args, SplatConfig, BASELINES, refine_one, "splat")
