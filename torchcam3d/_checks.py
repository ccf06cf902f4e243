"""Input validation shared by every module.

All user-facing functions validate their tensors with these helpers so that bad input
raises a :class:`ShapeError` (a :class:`ValueError`) naming the argument, the expected and
the actual shape, or a :class:`ValueError` for non-finite / degenerate data (docs/errors.md).
Every message names the argument(s) at fault:

* shapes: :func:`check_shape`, :func:`broadcast_batch`, :func:`check_nonempty`;
* dtypes: :func:`check_floating` (``TypeError``), :func:`check_supported_float` (``TypeError``
  for float16 / bfloat16 where linear algebra needs float32 / float64);
* agreement: :func:`check_same_device_dtype` (``ValueError`` naming both arguments and their
  dtypes or devices; ``None`` entries are skipped);
* values: :func:`check_finite`, :func:`check_positive`, :func:`check_in_range`,
  :func:`check_range_param` (Python numbers of option objects);
* degeneracy: :func:`check_rank`, :func:`check_not_collinear`, :func:`check_baseline`.
"""

from __future__ import annotations

import functools
import inspect
import numbers
from collections.abc import Sequence

import torch

__all__ = [
    "ShapeError",
    "check_shape",
    "check_finite",
    "check_same_device_dtype",
    "check_floating",
    "check_positive",
    "check_in_range",
    "check_range_param",
    "check_supported_float",
    "check_nonempty",
    "check_rank",
    "check_not_collinear",
    "check_baseline",
    "validate_args",
    "as_tensor_like",
    "broadcast_batch",
]


class ShapeError(ValueError):
    """A tensor argument has the wrong shape."""


def broadcast_batch(*named: tuple[str, Sequence[int]]) -> torch.Size:
    """The broadcast of batch shapes ``(name, shape)``, or a :class:`ShapeError` naming them.

    Same rule as :func:`torch.broadcast_shapes`, in plain Python: that one imports
    ``torch._refs`` (and sympy) on its first call, about 0.7 s, and costs ~0.1 ms per call.

    Examples:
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

    Examples:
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
    if x.device.type == "meta":  # no values to check
        return
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def check_positive(x: torch.Tensor | float, name: str) -> None:
    """Raise ``ValueError`` unless every element of ``x`` is strictly positive and finite."""
    t = torch.as_tensor(x)
    if t.device.type == "meta":  # no values to check
        return
    if not bool(torch.isfinite(t).all()) or not bool((t > 0).all()):
        shown = t.tolist() if t.numel() < 8 else "a tensor with non-positive entries"
        raise ValueError(f"{name} must be positive and finite, got {shown}")


def check_same_device_dtype(*named: tuple[str, torch.Tensor | None]) -> None:
    """Raise ``ValueError`` if the tensors do not share one device and one dtype.

    The message names both arguments and their devices (checked first) or dtypes; torchcam3d
    never moves or casts a tensor argument to agree with another. ``None`` entries (optional
    arguments not given) and non-tensors are skipped.

    Examples:
        >>> check_same_device_dtype(("a", torch.zeros(1)), ("b", torch.zeros(2)), ("c", None))
    """
    named = tuple((n, t) for n, t in named if isinstance(t, torch.Tensor))
    if len(named) < 2:
        return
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


def check_supported_float(x: torch.Tensor, name: str) -> None:
    """Raise ``TypeError`` unless ``x`` is float32 or float64 (or complex of those).

    Used where the computation needs LU / SVD / Cholesky, which torch does not implement for
    float16 and bfloat16 on every device; the message names the argument and its dtype.
    """
    check_floating(x, name)
    if x.dtype in (torch.float16, torch.bfloat16):
        raise TypeError(
            f"{name} has dtype {x.dtype}; torchcam3d needs float32 or float64 here (half "
            "precision has no LU / SVD in torch): convert with .float() and back"
        )


def check_nonempty(x: torch.Tensor, dim: int, name: str, what: str = "entries") -> None:
    """Raise :class:`ShapeError` if ``x.shape[dim] == 0``."""
    if x.shape[dim] == 0:
        raise ShapeError(
            f"{name} must have at least one {what} along dimension {dim}, got shape "
            f"{tuple(x.shape)}"
        )


def check_in_range(
    x: torch.Tensor | float,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ``ValueError`` unless every element of ``x`` is finite and within the bounds.

    ``low_open`` / ``high_open`` exclude the bound itself.

    Examples:
        >>> check_in_range(torch.tensor([0.0, 0.5, 1.0]), "opacities", 0.0, 1.0)
    """
    t = torch.as_tensor(x).detach()
    if t.numel() == 0 or t.device.type == "meta":
        return
    if not t.is_floating_point():
        t = t.double()
    ok = torch.isfinite(t)
    if low is not None:
        ok = ok & ((t > low) if low_open else (t >= low))
    if high is not None:
        ok = ok & ((t < high) if high_open else (t <= high))
    if not bool(ok.all()):
        lo = "(-inf" if low is None else ("(" if low_open else "[") + f"{low:g}"
        hi = "inf)" if high is None else f"{high:g}" + (")" if high_open else "]")
        bad = t[~ok]
        if bad.numel() == 1:
            shown = f"{bad.item():g}"
        elif bad.numel() < 6:
            shown = str(bad.tolist())
        else:
            shown = f"{bad.numel()} entries such as {bad[0].item():g}"
        raise ValueError(f"{name} must be finite and in {lo}, {hi}, got {shown}")


def check_range_param(value, name: str, low: float | None = None, high: float | None = None, *,
                      low_open: bool = False, high_open: bool = False,
                      integer: bool = False) -> None:
    """Range check of a Python number (an option such as ``LMConfig.tau``): ``ValueError``
    naming ``name`` unless ``value`` is a real number (an integer when ``integer``), finite and
    within the bounds (``TypeError`` for a non-number)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        if isinstance(value, torch.Tensor) and value.numel() == 1:
            value = value.item()
        else:
            raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    if integer and not float(value).is_integer():
        raise ValueError(f"{name} must be an integer, got {value!r}")
    check_in_range(float(value), name, low, high, low_open=low_open, high_open=high_open)


def _rank(M: torch.Tensor, rtol: float | None) -> torch.Tensor:
    sv = torch.linalg.svdvals(M.detach().to(torch.float64))
    tol = (1e3 * torch.finfo(M.dtype).eps) if rtol is None else rtol
    top = sv[..., :1].clamp_min(torch.finfo(torch.float64).tiny)
    return ((sv > tol * top) & (sv[..., :1] > 0)).sum(-1)


def check_rank(M: torch.Tensor, name: str, rank: int, *, rtol: float | None = None,
               what: str = "") -> None:
    """Raise ``ValueError`` unless every matrix of ``M (..., m, n)`` has rank at least ``rank``.

    Singular values below ``rtol`` (default ``1000 eps`` of ``M``'s dtype) times the largest
    count as zero; an all-zero matrix has rank 0.

    Examples:
        >>> check_rank(torch.eye(3), "E", 2)
    """
    if M.numel() == 0 or M.device.type == "meta":
        return
    r = _rank(M, rtol)
    if bool((r < rank).any()):
        low = int(r.min())
        extra = f" ({what})" if what else ""
        raise ValueError(f"{name} is degenerate: rank {low} < {rank}{extra}")


def check_not_collinear(points: torch.Tensor, name: str, *, rtol: float | None = None) -> None:
    """Raise ``ValueError`` if all points of a set ``(..., N, D)`` lie on one line (or coincide).

    Examples:
        >>> check_not_collinear(torch.tensor([[0.0, 0], [1, 0], [0, 1]]), "pixels")
    """
    if points.shape[-2] < 3:
        raise ValueError(f"{name} has fewer than 3 points, which are always collinear")
    centred = points.detach() - points.detach().mean(-2, keepdim=True)
    if bool((_rank(centred, rtol) < 2).any()):
        raise ValueError(f"all points of {name} are collinear (degenerate configuration)")


def check_baseline(centres: torch.Tensor, name: str, *, rtol: float | None = None) -> None:
    """Raise ``ValueError`` if homogeneous camera centres ``(V, 4)`` are all the same point.

    Views from one centre see the same rays: depth along them is not determined.
    """
    c = centres.detach()
    c = c / c.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(c.dtype).tiny)
    if _rank(c, rtol if rtol is not None else 1e-9) < 2:
        raise ValueError(
            f"{name} have no baseline: every camera centre is the same point, so depth along "
            "the rays is not determined"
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


def validate_args(*, agree: Sequence[str] = (), floating: Sequence[str] | bool = (),
                  supported: Sequence[str] | bool = (), finite: Sequence[str] = (),
                  broadcast: bool = False, **shapes: Sequence[int | str | None]):
    """Decorator: check the shapes of named tensor arguments and that they agree in dtype and
    device, before the function runs.

    ``shapes`` maps argument names to :func:`check_shape` specs (named sizes must agree across
    arguments); ``agree`` lists further arguments that join the dtype / device check (every
    argument of ``shapes`` does). Arguments passed as ``None`` are skipped, so optional
    tensors are checked only when given. Optional checks, each naming the argument:

    * ``floating``: these arguments (``True``: all of ``shapes``) need a floating-point dtype
      (:func:`check_floating`);
    * ``supported``: these (``True``: all) need float32 / float64, for LU / SVD
      (:func:`check_supported_float`);
    * ``finite``: these must hold no NaN / inf (:func:`check_finite`);
    * ``broadcast``: the batch dimensions (those matched by ``"..."``) of the arguments must
      broadcast together (:func:`broadcast_batch`).

    Examples:
        >>> @validate_args(H=("...", 3, 3), points=("...", "N", 2))
        ... def f(H, points):
        ...     return points
        >>> f(torch.eye(3), torch.zeros(4, 2)).shape
        torch.Size([4, 2])
    """

    def decorate(fn):
        names = list(inspect.signature(fn).parameters)
        watched = list(dict.fromkeys([*shapes, *agree]))
        floats = set(shapes) if floating is True else set(floating)
        lu = set(shapes) if supported is True else set(supported)
        where = {n: names.index(n) for n in dict.fromkeys([*watched, *floats, *lu, *finite])}

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            bound: dict[str, tuple[int, str]] = {}
            tensors = []
            batches = []
            for n in watched:
                i = where[n]
                v = args[i] if i < len(args) else kwargs.get(n)
                if v is None:
                    continue
                if n in shapes:
                    for dim, size in check_shape(v, shapes[n], n).items():
                        first = bound.setdefault(dim, (size, n))
                        if first[0] != size:
                            raise ShapeError(
                                f"{n} must have shape {_format(shapes[n])} with {dim} = "
                                f"{first[0]} as {first[1]}, got {tuple(v.shape)}"
                            )
                    spec = list(shapes[n])
                    if spec and spec[0] == "...":
                        batches.append((n, tuple(v.shape[: v.dim() - len(spec) + 1])))
                if isinstance(v, torch.Tensor):
                    if n in lu:
                        check_supported_float(v, n)
                    elif n in floats:
                        check_floating(v, n)
                tensors.append((n, v))
            check_same_device_dtype(*tensors)
            if broadcast and len(batches) > 1:
                broadcast_batch(*batches)
            for n in finite:
                i = where[n]
                v = args[i] if i < len(args) else kwargs.get(n)
                if isinstance(v, torch.Tensor):
                    check_finite(v, n)
            return fn(*args, **kwargs)

        return wrapper

    return decorate
