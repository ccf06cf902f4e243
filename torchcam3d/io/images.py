"""Image files to ``(3, H, W)`` float tensors, with alpha composited over a background.

PNG alpha is straight (not premultiplied) by default: ``rgb * alpha + background * (1 -
alpha)``, as BARF and NeRF composite the synthetic Blender views. Images without alpha are
returned as they are. Files are decoded with Pillow; an unreadable file raises ``ValueError``
naming it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

__all__ = ["read_image", "read_images"]


def read_image(path: str | Path, *, background: float = 1.0, premultiplied: bool = False,
               dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Read one image as ``(3, H, W)`` in ``[0, 1]``.

    Args:
        path: an image file Pillow reads (PNG, JPEG, ...).
        background: grey level composited behind transparent pixels.
        premultiplied: the file's colour is premultiplied by alpha (``rgb + background *
            (1 - alpha)``).
        dtype: floating dtype of the result.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not an image Pillow can decode, or ``background`` is not in
            ``[0, 1]``.

    Examples:
        >>> import tempfile, pathlib
        >>> from PIL import Image
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "a.png"
        >>> Image.new("RGBA", (4, 2), (255, 0, 0, 0)).save(path)  # transparent red
        >>> read_image(path, background=0.5)[:, 0, 0]
        tensor([0.5000, 0.5000, 0.5000])
    """
    from PIL import Image, UnidentifiedImageError

    if not 0.0 <= float(background) <= 1.0:
        raise ValueError(f"background must be in [0, 1], got {background}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no image file {path}")
    try:
        with Image.open(path) as im:
            has_alpha = "A" in im.getbands() or "transparency" in im.info
            rgba = np.asarray(im.convert("RGBA" if has_alpha else "RGB"), dtype=np.float64)
    except (UnidentifiedImageError, OSError) as err:
        raise ValueError(f"{path}: not a readable image ({err})") from None
    rgba = rgba / 255.0
    rgb = rgba[..., :3]
    if has_alpha:
        alpha = rgba[..., 3:]
        rgb = rgb + background * (1 - alpha) if premultiplied else \
            rgb * alpha + background * (1 - alpha)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).clamp(0, 1).to(dtype)


def read_images(paths: Sequence[str | Path], **kwargs) -> torch.Tensor:
    """Read images of one size as ``(N, 3, H, W)`` (keywords of :func:`read_image`).

    Raises:
        ValueError: no paths, or images of different sizes (naming the first that differs).
    """
    if len(paths) == 0:
        raise ValueError("read_images needs at least one path")
    images = [read_image(p, **kwargs) for p in paths]
    for p, im in zip(paths, images, strict=True):
        if im.shape != images[0].shape:
            raise ValueError(f"{p}: image of size {tuple(im.shape[1:])}, the first one "
                             f"({paths[0]}) is {tuple(images[0].shape[1:])}")
    return torch.stack(images)
