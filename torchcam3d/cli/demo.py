"""``torchcam3d demo``: the README quick start, ``torchcam3d refine`` with the default config.

The default config (the fields of :class:`~torchcam3d.refine.schema.RefineConfig`, which
``configs/barf_lego.yaml`` restates) refines BARF-perturbed cameras and a scene on the bundled
100x100 lego views and ends with a table of the aligned pose errors and the held-out PSNR. It
takes every option of ``refine``; without ``--out`` the run goes to ``runs/demo``, or to the
first of ``runs/demo-2``, ``runs/demo-3``, ... that holds no run yet, so running the demo again
never overwrites an earlier run (``--resume`` continues ``runs/demo``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from . import refine

__all__ = ["add_arguments", "run", "free_folder"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``torchcam3d refine``, with ``--out`` chosen as above."""
    refine.add_arguments(parser, default_out=None)


def run(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit status."""
    if args.out is None:
        args.out = free_folder(Path("runs/demo"), args.resume)
    return refine.run(args)


def free_folder(base: Path, resume: bool) -> Path:
    """``base``, or with ``resume`` False the first ``base-N`` (N >= 2) without a checkpoint."""
    if resume or not any(base.glob("**/checkpoint.pt")):
        return base
    n = 2
    while any(base.with_name(f"{base.name}-{n}").glob("**/checkpoint.pt")):
        n += 1
    return base.with_name(f"{base.name}-{n}")
