"""``--log tensorboard``: the training curves, final errors and images of a run in TensorBoard.

Each run (and each baseline, in its own folder) writes event files to ``RUN/tensorboard/``, so
``tensorboard --logdir OUT`` shows the run and its baselines side by side. Tags, with the
training iteration as the step:

- ``loss``: the training loss at every logging step (``log_every``);
- ``pose/rotation_error_deg``, ``pose/translation_error_x100`` (3D; after the Sim(3)
  alignment), ``pose/focal`` (a learned focal, pixels), ``warp/warp_error`` (planar);
- ``eval/<metric>`` once, at the last iteration of a run that finished: the evaluation's
  numbers (3D: ``rotation_error_deg``, ``translation_error_x100``, ``psnr_heldout``,
  ``ssim_heldout``, ``focal_error_pct``; planar: ``warp_error``, ``psnr``);
- images, at the same step: ``heldout/render`` and ``heldout/target`` (3D: the first four
  held-out views after test-time pose refinement, side by side), ``patches/render`` and
  ``patches/target`` (planar: the first 16 patches).

TensorBoard is optional (``pip install torchcam3d[tensorboard]``); nothing here is imported
unless ``--log tensorboard`` is given.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["INSTALL", "LOG_CHOICES", "require", "Board"]

LOG_CHOICES = ("none", "tensorboard")
INSTALL = "pip install torchcam3d[tensorboard]"

_TAGS = {"loss": "loss", "rotation_error_deg": "pose/rotation_error_deg",
         "translation_error_x100": "pose/translation_error_x100", "focal": "pose/focal",
         "warp_error": "warp/warp_error"}


def require(log: str) -> int | None:
    """None when ``log`` can be served; else print one line and return exit status 2."""
    if log != "tensorboard":
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        print(f"error: --log tensorboard needs the tensorboard package: {INSTALL}",
              file=sys.stderr)
        return 2
    return None


class Board:
    """One run's TensorBoard writer (``folder/tensorboard``); a context manager that closes it.

    ``Board(None)`` (logging off) accepts every call and writes nothing.
    """

    def __init__(self, folder: Path | None):
        self.writer = None
        if folder is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(log_dir=str(Path(folder) / "tensorboard"))

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc) -> bool:
        if self.writer is not None:
            self.writer.close()
        return False

    @property
    def on_log(self):
        """The training loop's hook (None when logging is off): writes one history entry."""
        return None if self.writer is None else self.history_entry

    def history_entry(self, entry: dict) -> None:
        """The numbers of one history entry at step ``entry["iteration"]``."""
        step = int(entry["iteration"])
        for key, value in entry.items():
            if key != "iteration" and isinstance(value, int | float):
                self.writer.add_scalar(_TAGS.get(key, f"train/{key}"), float(value), step)

    def final(self, metrics: dict, keys, step: int, images: dict | None = None,
              limit: int = 4) -> None:
        """``eval/<key>`` for the numeric ``keys`` in ``metrics`` and the first ``limit`` of each
        ``(V, 3, H, W)`` image batch in ``images`` (one image, side by side), at ``step``."""
        if self.writer is None:
            return
        for key in keys:
            if isinstance(metrics.get(key), int | float):
                self.writer.add_scalar(f"eval/{key}", float(metrics[key]), step)
        for tag, batch in (images or {}).items():
            if batch is not None:
                batch = batch[:limit].detach().float().clamp(0, 1).cpu()
                self.writer.add_images(tag, batch, step, dataformats="NCHW")
