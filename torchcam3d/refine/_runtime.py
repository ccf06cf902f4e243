"""Process-level helpers of the training loops: interrupts between steps, scoped thread counts.

Both restore what they change when they exit, so a library call leaves the process as it
found it.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from ..cpu import torch_threads

__all__ = ["StopRequest", "deferred_interrupts", "torch_threads", "frozen"]


class StopRequest:
    """Set by :func:`deferred_interrupts` when SIGINT or SIGTERM arrives."""

    def __init__(self) -> None:
        self.requested = False
        self.signal: int | None = None


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[StopRequest]:
    """While active (in the main thread), Ctrl-C (SIGINT) and SIGTERM only set a flag.

    A training loop checks ``stop.requested`` between steps, so an interrupt never leaves a
    half-done step (the scene stepped, the poses not) in the checkpoint it then writes: the
    run resumes exactly where it stopped. A second signal while the first is pending raises
    :class:`KeyboardInterrupt` at once (the last checkpoint on disk stays whole). The previous
    handlers are restored on exit. Outside the main thread nothing is installed.

    Examples:
        >>> import os, signal
        >>> with deferred_interrupts() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.requested
        True
    """
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        if stop.requested:
            raise KeyboardInterrupt(f"signal {signum} (second)")
        stop.requested, stop.signal = True, signum

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def frozen(parameters) -> Iterator[None]:
    """``requires_grad=False`` on ``parameters`` for the block, each flag restored after.

    Examples:
        >>> import torch
        >>> p = torch.nn.Parameter(torch.zeros(2))
        >>> with frozen([p]):
        ...     p.requires_grad
        False
        >>> p.requires_grad
        True
    """
    parameters = list(parameters)
    flags = [p.requires_grad for p in parameters]
    for p in parameters:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, flag in zip(parameters, flags, strict=True):
            p.requires_grad_(flag)
