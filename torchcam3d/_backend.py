"""The kernel backend: eager PyTorch (the default) or ``torch.compile``-d kernels.

``torchcam3d.set_backend("compiled")`` routes undistortion, the fused projection, the
no-gradient ``PinholeCamera.project`` / ``unproject`` kernels and the soft mesh rasteriser's
elementwise kernels through :func:`torch.compile` (it needs a C++ compiler
and costs tens of seconds on first use, cached on disk by PyTorch afterwards; results agree
with the eager kernels to rounding). The environment variable ``TORCHCAM3D_COMPILE=1`` makes
``"compiled"`` the starting value. Used as a context manager the change is scoped:

    >>> import torchcam3d as tc
    >>> with tc.set_backend("eager"):
    ...     tc.get_backend()
    'eager'
"""

from __future__ import annotations

import os

__all__ = ["BACKENDS", "set_backend", "get_backend"]

BACKENDS = ("eager", "compiled")
_current = ["compiled" if os.environ.get("TORCHCAM3D_COMPILE", "0") == "1" else "eager"]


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
    """Select the kernel backend, ``"eager"`` or ``"compiled"``.

    Takes effect at once; used as ``with set_backend(...):`` it is undone when the block ends.

    Raises:
        ValueError: an unknown backend name.
    """
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    previous, _current[0] = _current[0], name
    return _BackendScope(previous)


def get_backend() -> str:
    """The current kernel backend, ``"eager"`` or ``"compiled"``."""
    return _current[0]
