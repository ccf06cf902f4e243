"""``python -m torchcam3d`` and ``torchrun -m torchcam3d``: the :mod:`torchcam3d.cli` entry."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
