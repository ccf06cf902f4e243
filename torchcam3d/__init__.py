"""torchcam3d: differentiable cameras, multi-view geometry and small renderers for PyTorch.

Subpackages (DESIGN.md section 1): :mod:`~torchcam3d.lie`, :mod:`~torchcam3d.cameras`,
:mod:`~torchcam3d.geometry`, :mod:`~torchcam3d.optim`, :mod:`~torchcam3d.render`,
:mod:`~torchcam3d.scene`, :mod:`~torchcam3d.refine`, :mod:`~torchcam3d.io`,
:mod:`~torchcam3d.viz`.
"""

from importlib.metadata import PackageNotFoundError, version

from . import lie
from ._checks import ShapeError

try:
    __version__ = version("torchcam3d")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["ShapeError", "lie", "__version__"]
