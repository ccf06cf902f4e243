"""torchcam3d: differentiable cameras, multi-view geometry and small renderers for PyTorch.

Subpackages (docs/architecture.md): :mod:`~torchcam3d.lie`, :mod:`~torchcam3d.cameras`,
:mod:`~torchcam3d.geometry`, :mod:`~torchcam3d.optim`, :mod:`~torchcam3d.render`,
:mod:`~torchcam3d.scene`, :mod:`~torchcam3d.refine`, :mod:`~torchcam3d.io`,
:mod:`~torchcam3d.viz`, and the command line :mod:`~torchcam3d.cli`. Each is imported on first
use (``tc.geometry``, ``tc.PinholeCamera``), so ``import torchcam3d`` is instant and imports
no torch.

Examples:
    >>> import torch, torchcam3d as tc
    >>> cam = tc.PinholeCamera.from_fov(60.0, height=48, width=64)
    >>> pixels, depth = cam.project(torch.tensor([[0.0, 0.0, 2.0]]))
    >>> pixels
    tensor([[[32., 24.]]])
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("torchcam3d")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_SUBPACKAGES = ("lie", "cameras", "geometry", "optim", "render", "scene", "refine", "io", "viz",
                "cli", "cpu")
_NAMES = {  # top-level name -> the module that defines it
    "ShapeError": "._checks",
    "set_backend": "._backend",
    "get_backend": "._backend",
    "native_status": "._native",
    **{name: ".cameras" for name in (
        "CameraBase", "PinholeCamera", "FisheyeCamera", "OrthographicCamera", "concat_cameras",
        "look_at_view_transform", "from_opencv", "from_blender", "from_pytorch3d",
        "from_kornia")},
}

__all__ = ["__version__", *_NAMES, *_SUBPACKAGES]


def __getattr__(name: str):
    """Subpackages and the top-level names are imported on first use, so that ``import
    torchcam3d`` (and ``torchcam3d --help``) does not import torch."""
    if name in _SUBPACKAGES:
        value = import_module(f"{__name__}.{name}")
    elif name in _NAMES:
        value = getattr(import_module(_NAMES[name], __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
