"""The kernel backend: native C kernels (the default), eager PyTorch, or ``torch.compile``.

- ``"native"`` (the default): the operations that have a C kernel (:mod:`torchcam3d._native`;
  today the no-gradient ``PinholeCamera.unproject``, the mesh rasteriser's face selection,
  the float64 homography and PnP estimators' model evaluations, bundle adjustment's
  projection and reduced camera system) run it, built on first use with the system C
  compiler and cached on disk; without a compiler they run their PyTorch kernels, silently
  (:func:`torchcam3d.native_status` says which).  Everything else is eager PyTorch.
- ``"eager"``: PyTorch kernels only.
- ``"compiled"``: undistortion, the fused projection, the no-gradient
  ``PinholeCamera.project`` / ``unproject`` kernels and the soft mesh rasteriser's
  elementwise kernels go through :func:`torch.compile` (it needs a C++ compiler and costs
  tens of seconds on first use, cached on disk by PyTorch afterwards).

Results agree across backends to rounding (the native face selection: bit for bit).  The
environment variable ``TORCHCAM3D_BACKEND`` sets the starting value
(``TORCHCAM3D_COMPILE=1`` is the same as ``TORCHCAM3D_BACKEND=compiled``).  Used as a
context manager the change is scoped:

    >>> import torchcam3d as tc
    >>> with tc.set_backend("eager"):
    ...     tc.get_backend()
    'eager'
"""

from __future__ import annotations

import os

__all__ = ["BACKENDS", "set_backend", "get_backend"]

BACKENDS = ("native", "eager", "compiled")


def _initial() -> str:
    name = os.environ.get("TORCHCAM3D_BACKEND", "")
    if name:
        if name not in BACKENDS:
            raise ValueError(f"TORCHCAM3D_BACKEND must be one of {BACKENDS}, got {name!r}")
        return name
    return "compiled" if os.environ.get("TORCHCAM3D_COMPILE", "0") == "1" else "native"


_current = [_initial()]


class _BackendScope:
    """What :func:`set_backend` returns: ``with`` restores the previous backend on exit."""

    def __init__(self, previous: str):
        self.previous = previous

    def __enter__(self) -> _BackendScope:
        return self

    def __exit__(self, *exc) -> bool:
        _current[0] = self.previous
        return False

    def __repr__(self) -> str:
        return f"set_backend({_current[0]!r})"


def set_backend(name: str) -> _BackendScope:
    """Select the kernel backend, ``"native"`` (the default), ``"eager"`` or ``"compiled"``.

    Takes effect at once; used as ``with set_backend(...):`` it is undone when the block ends.

    Raises:
        ValueError: an unknown backend name.
    """
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    previous, _current[0] = _current[0], name
    return _BackendScope(previous)


def get_backend() -> str:
    """The current kernel backend, ``"native"``, ``"eager"`` or ``"compiled"``."""
    return _current[0]
