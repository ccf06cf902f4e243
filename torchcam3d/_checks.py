"""Input validation shared by every module.

All user-facing functions validate their tensors with these helpers so that bad input
raises a :class:`ShapeError` (a :class:`ValueError`) naming the argument, the expected and
the actual shape, or a :class:`ValueError` for non-finite / degenerate data.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = [
    "ShapeError",
    "check_shape",
    "check_finite",
    "check_same_device_dtype",
    "check_floating",
    "check_positive",
    "as_tensor_like",
    "broadcast_batch",
]


class ShapeError(ValueError):
    """A tensor argument has the wrong shape."""


def broadcast_batch(*named: tuple[str, Sequence[int]]) -> torch.Size:
    """The broadcast of batch shapes ``(name, shape)``, or a :class:`ShapeError` naming them.

    Same rule as :func:`torch.broadcast_shapes`, in plain Python: that one imports
    ``torch._refs`` (and sympy) on its first call, about 0.7 s, and costs ~0.1 ms per call.

    Example:
        >>> broadcast_batch(("R", (4, 1)), ("t", (3,)))
        torch.Size([4, 3])
    """
    ndim = max((len(shape) for _, shape in named), default=0)
    out = [1] * ndim
    for _, shape in named:
        for i, d in enumerate(shape, start=ndim - len(shape)):
            if d != 1:
                if out[i] not in (1, d):
                    listed = ", ".join(f"{n} {tuple(s)}" for n, s in named)
                    raise ShapeError(f"batch shapes do not broadcast: {listed}")
                out[i] = d
    return torch.Size(out)


def _format(spec: Sequence[int | str | None]) -> str:
    parts = ("..." if s == "..." else ("*" if s is None else str(s)) for s in spec)
    return "(" + ", ".join(parts) + ")"


def check_shape(x: torch.Tensor, spec: Sequence[int | str | None], name: str) -> dict[str, int]:
    """Check ``x.shape`` against ``spec`` and return the sizes bound to named dimensions.

    ``spec`` entries are ints (exact size), strings (a named size that must agree wherever the
    same name appears), ``None`` (any size) or a single leading ``"..."`` (any number of batch
    dimensions, including none).

    Args:
        x: tensor to check.
        spec: expected shape, e.g. ``("...", 3)`` or ``("N", "P", 2)``.
        name: the argument's name, used in the error message.

    Returns:
        Mapping of the named dimensions to their sizes.

    Raises:
        ShapeError: if ``x`` is not a tensor or its shape does not match.

    Example:
        >>> check_shape(torch.zeros(4, 3), ("N", 3), "points")
        {'N': 4}
    """
    if not isinstance(x, torch.Tensor):
        raise ShapeError(
            f"{name} must be a torch.Tensor of shape {_format(spec)}, got {type(x).__name__}"
        )
    spec = list(spec)
    shape = tuple(x.shape)
    if spec and spec[0] == "...":
        tail = spec[1:]
        ok = len(shape) >= len(tail)
        dims = shape[len(shape) - len(tail):] if ok else ()
    else:
        tail = spec
        ok = len(shape) == len(tail)
        dims = shape
    bound: dict[str, int] = {}
    if ok:
        for s, d in zip(tail, dims, strict=True):
            if isinstance(s, int) and s != d:
                ok = False
            elif isinstance(s, str):
                if bound.setdefault(s, d) != d:
                    ok = False
    if not ok:
        raise ShapeError(f"{name} must have shape {_format(spec)}, got {tuple(shape)}")
    return bound


def check_floating(x: torch.Tensor, name: str) -> None:
    """Raise ``TypeError`` unless ``x`` has a floating-point dtype."""
    if not x.is_floating_point():
        raise TypeError(f"{name} must have a floating-point dtype, got {x.dtype}")


def check_finite(x: torch.Tensor, name: str) -> None:
    """Raise ``ValueError`` if ``x`` holds NaN or infinity.

    Skipped while tracing / compiling is not a concern here: the check is one reduction.
    """
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def check_positive(x: torch.Tensor | float, name: str) -> None:
    """Raise ``ValueError`` unless every element of ``x`` is strictly positive and finite."""
    t = torch.as_tensor(x)
    if not bool(torch.isfinite(t).all()) or not bool((t > 0).all()):
        shown = t.tolist() if t.numel() < 8 else "a tensor with non-positive entries"
        raise ValueError(f"{name} must be positive and finite, got {shown}")


def check_same_device_dtype(*named: tuple[str, torch.Tensor]) -> None:
    """Raise ``ValueError`` if the tensors do not share one device and one dtype.

    Example:
        >>> check_same_device_dtype(("a", torch.zeros(1)), ("b", torch.zeros(2)))
    """
    first_name, first = named[0]
    for name, t in named[1:]:
        if t.device != first.device:
            raise ValueError(
                f"{name} is on {t.device} but {first_name} is on {first.device}; "
                "move them to one device"
            )
        if t.dtype != first.dtype:
            raise ValueError(
                f"{name} has dtype {t.dtype} but {first_name} has dtype {first.dtype}; "
                "torchcam3d never casts silently, convert one of them explicitly"
            )


def as_tensor_like(x, like: torch.Tensor, name: str) -> torch.Tensor:
    """Turn numbers / sequences into a tensor on ``like``'s device and dtype.

    Tensors are returned unchanged except that a mismatched dtype or device raises (no silent
    casting).
    """
    if isinstance(x, torch.Tensor):
        check_same_device_dtype(("reference", like), (name, x))
        return x
    return torch.as_tensor(x, dtype=like.dtype, device=like.device)
