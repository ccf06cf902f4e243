"""CPU runtime settings: OpenMP's wait policy and thread counts, chosen for shared CPUs.

PyTorch's CPU kernels run on an OpenMP thread pool. With OpenMP's default wait policy an idle
pool thread spins for a while before it sleeps, and every parallel region waits for its
slowest thread. That is the fastest setting on a quiet machine. On a machine whose cores are
busy with other work (a data loader, another training run, a test suite) the spinning threads
take time from the processes that need it and a thread that lost its core holds up the whole
region: the soft mesh rasteriser then ran 3.8x its quiet time, against 1.2x with the passive
policy (Results, "Shared CPUs", has every measured operation). The passive policy costs on a
quiet machine instead: waking a sleeping thread for each parallel region made 1M-point
projections 2.5-3x slower on the 2-core virtual machine measured.

* ``OMP_WAIT_POLICY=PASSIVE`` makes idle threads sleep at once. OpenMP reads it when PyTorch is
  loaded, so it must be in the environment before ``import torch``. :func:`prefer_passive_wait`
  sets it (unless the variable is already set) and says whether it can still take effect; the
  ``torchcam3d`` command does this before it imports torch (its training loops run on one
  thread, which no wait policy slows down).
* The functions made of many small tensor operations (``bundle_adjust`` below 100,000
  observations, ``find_homography``, ``find_fundamental``, ``find_essential``, ``solve_pnp``)
  run on one torch thread (:func:`torch_threads`), which is as fast on a quiet machine and
  does not wait for a second core on a busy one.

On a shared machine, start programs as::

    import torchcam3d as tc
    tc.cpu.prefer_passive_wait()   # before the first `import torch`
    import torch

or export ``OMP_WAIT_POLICY=PASSIVE`` in the shell; on a dedicated machine keep OpenMP's default.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["prefer_passive_wait", "torch_threads"]


def prefer_passive_wait() -> bool:
    """Ask OpenMP to put idle threads to sleep at once (``OMP_WAIT_POLICY=PASSIVE``).

    The variable is set only when it is not set already (a user's own choice wins). OpenMP
    reads it once, when PyTorch loads it, so the call has an effect only before the first
    ``import torch`` of the process.

    Returns:
        ``True`` when the environment asks for the passive policy (set here, or by the user
        before); ``False`` when torch was imported first without it or the user chose
        another policy.

    Examples:
        >>> import os, torchcam3d as tc
        >>> isinstance(tc.cpu.prefer_passive_wait(), bool)
        True
    """
    if "torch" not in sys.modules:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE"


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """``torch.set_num_threads(n)`` for the block (``n <= 0``: unchanged), then restored.

    The thread count is process-wide: other Python threads running torch code meanwhile see
    it too.

    Examples:
        >>> import torch
        >>> from torchcam3d.cpu import torch_threads
        >>> before = torch.get_num_threads()
        >>> with torch_threads(1):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    import torch

    before = torch.get_num_threads()
    if n > 0 and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
