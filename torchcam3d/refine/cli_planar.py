"""``torchcam3d planar``: module form (``add_arguments`` / ``run``) of :mod:`torchcam3d.refine.cli`.

Also runnable as ``python -m torchcam3d.refine.cli_planar --config ... --out ...``.
"""

from __future__ import annotations

import argparse
import sys

from .cli import add_planar_arguments as add_arguments
from .cli import run_planar as run

__all__ = ["add_arguments", "run"]


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run."""
    parser = argparse.ArgumentParser(prog="torchcam3d planar")
    add_arguments(parser)
    return int(run(parser.parse_args(argv)) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
