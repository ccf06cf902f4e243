"""CPU runtime settings: the allocator, OpenMP's wait policy and thread counts.

**The allocator.** glibc's ``malloc`` serves every block above a threshold (128 KiB, rising
with use to at most 32 MiB) with a fresh ``mmap`` and returns freed memory at the top of the
heap to the system soon after. Tensor code that allocates and frees the same few megabytes on
every call then pays for page faults and for zeroing new pages on each call, which costs as
much as the arithmetic of an elementwise kernel. :func:`tune_malloc` raises both thresholds,
so freed blocks are reused; ``import torchcam3d`` calls it once (on glibc systems; set
``TORCHCAM3D_MALLOC=default`` in the environment to keep glibc's settings).

PyTorch's CPU kernels run on an OpenMP thread pool. With OpenMP's default wait policy an idle
pool thread spins for a while before it sleeps, and every parallel region waits for its
slowest thread. On a machine whose cores are busy with other work (a data loader, another
training run, a test suite) the spinning threads take time from the processes that need it and
a thread that lost its core holds up the whole region, so an operation can run many times
slower than on a quiet machine. Two settings avoid that cliff:

* the **wait policy**: ``OMP_WAIT_POLICY=PASSIVE`` makes idle threads sleep at once. OpenMP
  reads it when PyTorch is loaded, so it must be in the environment before ``import torch``.
  :func:`prefer_passive_wait` sets it (unless the variable is already set) and says whether it
  can still take effect; the ``torchcam3d`` command does this before it imports torch.
* the **thread count**: one thread per core that is actually idle. :func:`recommended_threads`
  measures the idle cores over a short interval and :func:`set_threads` applies a count, or
  ``"auto"`` for the recommended one.

Library users who run beside other work should start their programs as::

    import torchcam3d as tc
    tc.cpu.prefer_passive_wait()   # before the first `import torch`
    import torch
    tc.set_threads(1)              # or "auto": one thread per idle core

or export ``OMP_WAIT_POLICY=PASSIVE`` in the shell. The measured effect of both settings is
in the documentation (Results, "Shared CPUs").
"""

from __future__ import annotations

import os
import sys
import time

__all__ = ["tune_malloc", "prefer_passive_wait", "idle_cores", "recommended_threads",
           "set_threads"]

_MIB = 1 << 20
# mallopt parameters of glibc's malloc.h
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3


def tune_malloc(mmap_threshold_mib: int = 32, trim_threshold_mib: int = 256,
                top_pad_mib: int = 16) -> bool:
    """Let glibc's ``malloc`` keep and reuse freed blocks of up to ``mmap_threshold_mib``.

    Blocks below ``mmap_threshold_mib`` (at most 32, glibc's largest accepted value) come from
    the heap instead of a fresh ``mmap``; up to
    ``trim_threshold_mib`` of free memory at the top of the heap is kept instead of being given
    back, and the heap grows by ``top_pad_mib`` extra at a time. The process keeps at most
    that much more memory than it uses, and repeated calls stop paying page faults. Other C
    libraries (musl, macOS, Windows) are left alone.

    Returns:
        ``True`` when glibc accepted the settings, ``False`` when they were not applied.

    Raises:
        ValueError: a size below 1 MiB, or ``mmap_threshold_mib`` above 32 (glibc would ignore
            it silently).

    Examples:
        >>> import torchcam3d as tc
        >>> isinstance(tc.cpu.tune_malloc(), bool)
        True
    """
    sizes = {"mmap_threshold_mib": mmap_threshold_mib, "trim_threshold_mib": trim_threshold_mib,
             "top_pad_mib": top_pad_mib}
    for name, value in sizes.items():
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if mmap_threshold_mib > 32:
        raise ValueError("mmap_threshold_mib must be at most 32 (glibc ignores larger values), "
                         f"got {mmap_threshold_mib}")
    libc = _glibc()
    if libc is None:
        return False
    ok = True
    for param, value in ((_M_MMAP_THRESHOLD, mmap_threshold_mib),
                         (_M_TRIM_THRESHOLD, trim_threshold_mib), (_M_TOP_PAD, top_pad_mib)):
        ok = bool(libc.mallopt(param, value * _MIB)) and ok
    return ok


def _glibc():
    """The process's C library when it is glibc (has ``mallopt`` and ``gnu_get_libc_version``),
    else ``None``."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018 (glibc only)
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        return libc
    except (OSError, AttributeError):
        return None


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


def _usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def _cpu_times() -> tuple[int, int] | None:
    """``(busy, total)`` jiffies of all CPUs from ``/proc/stat``, or ``None`` off Linux."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    values = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    idle = values[3] + values[4]
    return sum(values) - idle, sum(values)


def _process_cpu() -> float:
    """CPU seconds used so far by this process (all its threads)."""
    return time.process_time()


def idle_cores(sample_s: float = 0.05) -> float:
    """How many cores are idle, measured over ``sample_s`` seconds (Linux ``/proc/stat``).

    This process's own CPU use during the sample is not counted as busy. Off Linux, or when
    ``/proc/stat`` cannot be read, every usable core is reported idle.

    Raises:
        ValueError: ``sample_s`` not positive.

    Examples:
        >>> import torchcam3d as tc
        >>> 0.0 <= tc.cpu.idle_cores(0.01) <= __import__("os").cpu_count()
        True
    """
    if not sample_s > 0:
        raise ValueError(f"sample_s must be positive, got {sample_s!r}")
    cores = _usable_cores()
    first = _cpu_times()
    if first is None:
        return float(cores)
    own0, wall0 = _process_cpu(), time.monotonic()
    time.sleep(sample_s)
    second = _cpu_times()
    own, wall = _process_cpu() - own0, time.monotonic() - wall0
    if second is None or second[1] <= first[1]:
        return float(cores)
    busy_fraction = (second[0] - first[0]) / (second[1] - first[1])
    ncpu = os.cpu_count() or cores
    busy = max(0.0, busy_fraction * ncpu - own / max(wall, 1e-9))
    return float(min(cores, max(0.0, ncpu - busy)))


def recommended_threads(sample_s: float = 0.05, max_threads: int | None = None) -> int:
    """One thread per idle core (:func:`idle_cores`, rounded), between 1 and ``max_threads``.

    ``max_threads`` defaults to the number of cores this process may use.

    Raises:
        ValueError: ``max_threads`` below 1, or ``sample_s`` not positive.

    Examples:
        >>> import torchcam3d as tc
        >>> 1 <= tc.cpu.recommended_threads(0.01, max_threads=2) <= 2
        True
    """
    cap = _usable_cores() if max_threads is None else max_threads
    if not (isinstance(cap, int) and cap >= 1):
        raise ValueError(f"max_threads must be an integer >= 1, got {max_threads!r}")
    return max(1, min(cap, int(idle_cores(sample_s) + 0.5)))


def set_threads(threads: int | str = "auto") -> int:
    """``torch.set_num_threads`` with a count, or ``"auto"`` for :func:`recommended_threads`.

    Returns:
        The thread count now in force.

    Raises:
        ValueError: a count below 1 or a string other than ``"auto"``.

    Examples:
        >>> import torch, torchcam3d as tc
        >>> before = torch.get_num_threads()
        >>> tc.set_threads(1)
        1
        >>> tc.set_threads(before) == before
        True
    """
    if isinstance(threads, str):
        if threads != "auto":
            raise ValueError(f"threads must be an integer >= 1 or 'auto', got {threads!r}")
        n = recommended_threads()
    elif isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1:
        n = threads
    else:
        raise ValueError(f"threads must be an integer >= 1 or 'auto', got {threads!r}")
    import torch

    torch.set_num_threads(n)
    return torch.get_num_threads()
