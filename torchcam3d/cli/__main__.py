"""``python -m torchcam3d.cli``: the same as ``python -m torchcam3d``."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
