"""Data-parallel refinement under :mod:`torch.distributed` (``torchrun``; gloo on CPU, NCCL on GPU).

Every process holds the whole scene and all pose corrections. Each iteration every process
draws the *same* full ray batch from the shared seed (so no rays are exchanged), renders its own
contiguous shard of it, and the gradients are averaged with one ``all_reduce`` before the
optimisers step. The parameters therefore stay identical on all processes, and a run on W
processes computes the same updates as one process with the same total batch (up to the order
of floating-point summation).

Launch the CLI with ``torchrun --nproc_per_node=2 -m torchcam3d refine --config ...``:
:func:`init_from_env` starts the process group from the variables ``torchrun`` sets.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import torch
import torch.distributed as dist

__all__ = ["init_from_env", "world_size", "rank", "is_main_process", "shard",
           "all_reduce_mean", "all_reduce_gradients"]


def init_from_env(device: torch.device | str = "cpu") -> bool:
    """Start the default process group when launched by ``torchrun`` (``WORLD_SIZE > 1``).

    Uses NCCL for CUDA devices and gloo otherwise. Returns whether the run is distributed;
    does nothing (returns True) when a group is already initialised.

    Examples:
        >>> os.environ.get("WORLD_SIZE", "1") != "1" or init_from_env() is False
        True
    """
    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size() > 1
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if not dist.is_available():
        raise RuntimeError("WORLD_SIZE > 1 but this PyTorch build has no torch.distributed")
    backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return True


def world_size() -> int:
    """Number of processes (1 without an initialised process group)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def rank() -> int:
    """This process's rank (0 without an initialised process group)."""
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def is_main_process() -> bool:
    """True on rank 0: the process that writes outputs and shows progress."""
    return rank() == 0


def shard(batch_size: int) -> slice:
    """Rows of a ``batch_size`` batch that this process renders (contiguous, equal sizes).

    Raises:
        ValueError: if ``batch_size`` is not a multiple of the world size.

    Examples:
        >>> shard(8)  # one process renders everything
        slice(0, 8, None)
    """
    w, r = world_size(), rank()
    if batch_size % w:
        raise ValueError(f"rays_per_batch={batch_size} must be a multiple of the number of "
                         f"processes ({w}) for data-parallel refinement")
    n = batch_size // w
    return slice(r * n, (r + 1) * n)


def all_reduce_mean(value: torch.Tensor) -> torch.Tensor:
    """Mean of a tensor over processes (the tensor itself with one process)."""
    if world_size() == 1:
        return value
    out = value.detach().clone()
    dist.all_reduce(out)
    return out / world_size()


def all_reduce_gradients(params: Iterable[torch.Tensor]) -> None:
    """Average ``.grad`` of ``params`` over processes, in place, with one ``all_reduce``.

    A parameter keeps ``grad = None`` only if it has no gradient on every process (Adam skips
    such parameters, so this matches a single-process run); otherwise missing gradients count
    as zeros.
    """
    w = world_size()
    if w == 1:
        return
    params = [p for p in params if p.requires_grad]
    if not params:
        return
    ref = params[0]
    has = torch.tensor([p.grad is not None for p in params], dtype=ref.dtype, device=ref.device)
    flat = torch.cat([has] + [(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                              .to(ref.dtype) for p in params])
    dist.all_reduce(flat)
    has, offset = flat[:len(params)], len(params)
    for p, seen in zip(params, has.tolist(), strict=True):
        n = p.numel()
        if seen > 0:
            p.grad = (flat[offset:offset + n] / w).reshape(p.shape).to(p.dtype)
        offset += n
