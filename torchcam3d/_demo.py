"""``torchcam3d demo``: the README quick start.

Runs the default 3D BARF refinement (the fields of :class:`~torchcam3d.refine.multiview.
RefineConfig`, which ``configs/barf_lego.yaml`` restates) on the bundled 100x100 lego views:
the training cameras are perturbed with BARF's se(3) noise, scene and poses are optimised
jointly, and the run ends with a table of the aligned pose errors and the held-out PSNR.
``--baselines`` adds the no-refinement and no-coarse-to-fine baselines on the same draw.

Without ``--out`` the run goes to ``runs/demo``, or to the first of ``runs/demo-2``,
``runs/demo-3``, ... that holds no run yet: running the demo again starts a new run and never
overwrites an earlier one (``--resume`` continues ``runs/demo`` instead).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d demo``."""
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: runs/demo, or runs/demo-N when that "
                             "holds a run)")
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML overriding the defaults (default: the built-in fast config)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override one config field (repeatable)")
    parser.add_argument("--baselines", action="store_true",
                        help="also run the baselines on the same perturbation draw")
    parser.add_argument("--resume", action="store_true", help="resume from OUT/checkpoint.pt")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit status."""
    from .refine.cli import run_refine

    if args.out is None:
        args.out = _free_folder(Path("runs/demo"), args.resume)
    return run_refine(args)


def _free_folder(base: Path, resume: bool) -> Path:
    """``base``, or with ``resume`` False the first ``base-N`` (N >= 2) without a checkpoint."""
    if resume or not any(base.glob("**/checkpoint.pt")):
        return base
    n = 2
    while any(base.with_name(f"{base.name}-{n}").glob("**/checkpoint.pt")):
        n += 1
    return base.with_name(f"{base.name}-{n}")
