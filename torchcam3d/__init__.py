"""torchcam3d: differentiable cameras, multi-view geometry and small renderers for PyTorch.

Subpackages (DESIGN.md section 1): :mod:`~torchcam3d.lie`, :mod:`~torchcam3d.cameras`,
:mod:`~torchcam3d.geometry`, :mod:`~torchcam3d.optim`, :mod:`~torchcam3d.render`,
:mod:`~torchcam3d.scene`, :mod:`~torchcam3d.refine`, :mod:`~torchcam3d.io`,
:mod:`~torchcam3d.viz`.  ``lie`` and ``cameras`` are imported with the package; the others on
first attribute access (``tc.geometry``), so ``import torchcam3d`` stays light.

Example:
    >>> import torch, torchcam3d as tc
    >>> cam = tc.PinholeCamera.from_fov(60.0, height=48, width=64)
    >>> pixels, depth = cam.project(torch.tensor([[0.0, 0.0, 2.0]]))
    >>> pixels
    tensor([[[32., 24.]]])
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

from . import cameras, lie
from ._checks import ShapeError
from .cameras import (
    CameraBase,
    FisheyeCamera,
    OrthographicCamera,
    PinholeCamera,
    concat_cameras,
    from_blender,
    from_kornia,
    from_opencv,
    from_pytorch3d,
    look_at_view_transform,
)

try:
    __version__ = version("torchcam3d")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_LAZY_SUBPACKAGES = ("geometry", "optim", "render", "scene", "refine", "io", "viz")

__all__ = [
    "__version__",
    "ShapeError",
    "CameraBase",
    "PinholeCamera",
    "FisheyeCamera",
    "OrthographicCamera",
    "concat_cameras",
    "look_at_view_transform",
    "from_opencv",
    "from_blender",
    "from_pytorch3d",
    "from_kornia",
    "lie",
    "cameras",
    *_LAZY_SUBPACKAGES,
]


def __getattr__(name: str):
    if name in _LAZY_SUBPACKAGES:
        module = import_module(f"{__name__}.{name}")
        globals()[name] = module
        return module
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
