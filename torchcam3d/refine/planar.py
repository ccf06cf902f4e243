"""BARF's planar image-alignment experiment (Lin et al. 2021, sec. 4.1; ``model/planar.py``).

Five ``crop x crop`` patches of one image are cut out through 8-dof homographies
``H = expm(A(h))`` (sl(3) generators in BARF's order, :func:`torchcam3d.lie.sl3_exp`), with
``h ~ N(0, 0.1^2 I_8)`` plus the translations (0, 0), (+-0.2, +-0.2) on ``h_1, h_2``, redrawn
until the warped crop corners stay inside the image; patch 0 is fixed at the identity. A 2D
field is fitted to the patches while the warps are recovered from zero; the warp error is the
mean ``|h_est - h_true|`` in sl(3) coordinates and the PSNR is that of the reconstructed
patches.

Fields (``PlanarConfig.field``): ``mlp`` is BARF's network trained jointly with the warps by
Adam (the paper-faithful config); ``grid`` the multi-resolution grids trained the same way (it
does not recover the warps, see ``docs/planar.md``); ``mosaic`` the fast default, a dense
mosaic field with coarse-to-fine Levenberg-Marquardt warps (:mod:`.planar_mosaic`).

Coordinates are BARF's normalised image coordinates: pixel centre ``(j + 0.5, i + 0.5)`` maps
to ``x = ((j + 0.5) / W * 2 - 1) * W / max(H, W)``, ``y`` likewise with ``H``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F

from ..lie.sl3 import sl3_act, sl3_exp, sl3_log
from ..scene.image_fields import ImageGridField, ImageMLP
from ._runtime import torch_threads
from .config import config_to_dict
from .joint import _TrainingClock, check_finite_loss, load_checkpoint, save_checkpoint
from .metrics import psnr

__all__ = ["PlanarConfig", "warp_points", "draw_warps",
           "relative_warps", "mosaic_schedule", "run_planar"]

_DATA_ROOT = Path(__file__).resolve().parent.parent / "data"


@dataclass(frozen=True)
class PlanarConfig:
    """Config of the planar homography-alignment experiment (``torchcam3d planar``)."""

    image: str = "cat.jpg"
    """Image file (a bundled name or a path)."""
    num_patches: int = 5
    """Number of patches (BARF: 5; the translation offsets cycle over 5 values)."""
    crop: int = 180
    """Patch size in pixels (BARF: 180)."""
    noise_h: float = 0.1
    """Standard deviation of the sl(3) perturbation (BARF: 0.1)."""
    noise_t: float = 0.2
    """Translation offsets +-noise_t of patches 1..4 (BARF: 0.2)."""
    seed: int = 0
    """Seed of the warp draw and of every other random choice."""
    field: Literal["grid", "mlp", "mosaic"] = "grid"
    """Image representation: multi-resolution 2D grids, BARF's MLP, or the dense mosaic with
    coarse-to-fine Levenberg-Marquardt warps (:mod:`torchcam3d.refine.planar_mosaic`, fast)."""
    coarse_to_fine: tuple[float, float] | None = (0.0, 0.4)
    """Progress range of the coarse-to-fine schedule (BARF: [0, 0.4]); null: full encoding."""
    num_freqs: int = 8
    """Positional-encoding bands of the MLP (BARF: 8)."""
    mlp_width: int = 256
    """Hidden width of the MLP (BARF: 256)."""
    mlp_depth: int = 4
    """Hidden layers of the MLP (BARF: 4)."""
    grid_resolutions: tuple[int, ...] = (8, 16, 32, 64, 128, 256, 512)
    """Grid sizes per level over the normalised square [-1, 1]^2."""
    grid_features: int = 4
    """Feature channels per grid level."""
    grid_hidden: int = 64
    """Hidden width of the grid decoder."""
    grid_init: float = 1e-1
    """Half-width of the uniform initialisation of the grid features (0: a constant field)."""
    iterations: int = 5000
    """Optimisation steps (BARF: 5000)."""
    pixels_per_batch: int = 0
    """Random pixels per step across all patches; 0 uses every pixel (BARF: full batch)."""
    lr_field: tuple[float, float] = (1e-3, 1e-3)
    """Start and end learning rate of the MLP weights (BARF: 1e-3 constant)."""
    lr_grid: tuple[float, float] = (1e-2, 1e-3)
    """Start and end learning rate of the grid features."""
    lr_warp: tuple[float, float] = (1e-3, 1e-3)
    """Start and end learning rate of the warp parameters (BARF: 1e-3 constant)."""
    gauge: Literal["first", "free"] = "first"
    """``first``: patch 0 held at the identity while optimising (BARF); ``free``: all warps
    are optimised and re-expressed relative to patch 0 (``log(H_0^-1 H_i)``) for evaluation."""
    blur: tuple[float, float] = (24.0, 0.5)
    """Mosaic: residual blur in pixels at the start and the end of ``coarse_to_fine`` (0 after)."""
    dof_blur: tuple[float, float, float] = (12.0, 8.0, 4.0)
    """Mosaic: blur (pixels) below which scale ``h5, h6``, shear ``h3, h4`` and the projective
    ``h7, h8`` are estimated (translation always)."""
    reference_ramp: tuple[float, float] = (0.0, 0.0)
    """Mosaic: progress range over which patches 1.. fade into the mosaic (before it, patches
    are aligned to patch 0 alone; ``(0, 0)``: only at the first step)."""
    window_ramp: float = 8.0
    """Mosaic: fall-off of the patch window at the patch border, in pixels."""
    damping: float = 1.0
    """Mosaic: initial Levenberg-Marquardt damping (relative to the diagonal)."""
    log_every: int = 100
    """Steps between warp-error evaluations (the error curve)."""
    checkpoint_every: int = 100
    """Steps between checkpoints (also written at the end and on Ctrl-C)."""
    threads: int = 2
    """``torch.set_num_threads`` for the run (0 leaves torch's default)."""


def warp_points(xy: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Apply ``sl3_exp(h) (B, 3, 3)`` to points ``xy (B, P, 2)`` -> ``(B, P, 2)``."""
    return sl3_act(sl3_exp(h), xy)


def _crop_grid(height: int, width: int, crop: int, dtype) -> torch.Tensor:
    """``(crop * crop, 2)`` normalised coordinates of the centre crop's pixel centres."""
    m = max(height, width)
    rows = torch.arange(height // 2 - crop // 2, height // 2 + crop // 2, dtype=dtype)
    cols = torch.arange(width // 2 - crop // 2, width // 2 + crop // 2, dtype=dtype)
    y = ((rows + 0.5) / height * 2 - 1) * height / m
    x = ((cols + 0.5) / width * 2 - 1) * width / m
    Y, X = torch.meshgrid(y, x, indexing="ij")
    return torch.stack((X, Y), dim=-1).reshape(-1, 2)


def _corners_inside(h: torch.Tensor, height: int, width: int, crop: int) -> bool:
    m = max(height, width)
    grid = _crop_grid(height, width, crop, h.dtype).reshape(crop, crop, 2)
    corners = grid[[0, 0, -1, -1], [0, -1, -1, 0]]  # (4, 2) pixel-centre corners
    warped = warp_points(corners[None], h[None])[0]
    X = (warped[:, 0] / width * m + 1) / 2 * width - 0.5
    Y = (warped[:, 1] / height * m + 1) / 2 * height - 0.5
    return bool(((X >= 0) & (X < width) & (Y >= 0) & (Y < height)).all())


def draw_warps(cfg: PlanarConfig, height: int, width: int) -> torch.Tensor:
    """``(num_patches, 8)`` true warps for ``cfg.seed`` (float64), patch 0 the identity."""
    g = torch.Generator().manual_seed(cfg.seed)
    t = cfg.noise_t
    offsets = [(0.0, 0.0), (-t, -t), (-t, t), (t, -t), (t, t)]
    warps = torch.zeros(cfg.num_patches, 8, dtype=torch.float64)
    for i in range(1, cfg.num_patches):
        for _ in range(1000):
            h = torch.randn(8, dtype=torch.float64, generator=g) * cfg.noise_h
            h[0] += offsets[i % 5][0]
            h[1] += offsets[i % 5][1]
            if _corners_inside(h, height, width, cfg.crop):
                break
        else:
            raise ValueError("could not draw a warp keeping the patch inside the image")
        warps[i] = h
    return warps


def sample_image(image: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Bilinear colours ``(B, P, 3)`` of ``image (3, H, W)`` at normalised ``xy (B, P, 2)``."""
    height, width = image.shape[-2:]
    m = max(height, width)
    scale = xy.new_tensor([m / width, m / height])
    grid = (xy * scale).unsqueeze(1)  # (B, 1, P, 2) in grid_sample's [-1, 1]
    out = F.grid_sample(image.expand(xy.shape[0], -1, -1, -1), grid, mode="bilinear",
                        align_corners=False)
    return out[:, :, 0].transpose(1, 2)


def load_image(name: str) -> torch.Tensor:
    """``(3, H, W)`` float image in [0, 1] from a path or a bundled file name."""
    import numpy as np
    from PIL import Image

    path = Path(name) if Path(name).is_file() else _DATA_ROOT / name
    if not path.is_file():
        raise FileNotFoundError(f"no image {name!r} (neither a file nor bundled in {_DATA_ROOT})")
    arr = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(arr).permute(2, 0, 1).contiguous()


def _build(cfg: PlanarConfig):
    with torch.random.fork_rng(devices=[]):  # the field's initialisation, global RNG kept
        torch.manual_seed(cfg.seed)
        if cfg.field == "mlp":
            field = ImageMLP(cfg.num_freqs, cfg.mlp_width, cfg.mlp_depth, cfg.coarse_to_fine)
        else:
            field = ImageGridField(cfg.grid_resolutions, cfg.grid_features, (-1.0, 1.0),
                                   cfg.coarse_to_fine, cfg.grid_hidden, cfg.grid_init)
    grid = [p for n, p in field.named_parameters() if "grid" in n]
    other = [p for n, p in field.named_parameters() if "grid" not in n]
    warp = torch.zeros(cfg.num_patches, 8, requires_grad=True)
    n = max(cfg.iterations, 1)
    groups = [(other, cfg.lr_field), (grid, cfg.lr_grid), ([warp], cfg.lr_warp)]
    params = [{"params": p, "lr": lr[0], "gamma": (lr[1] / lr[0]) ** (1 / n)}
              for p, lr in groups if p]
    return field, warp, torch.optim.Adam(params)


def _step(field, warp, adam, xy, targets, it, cfg, g) -> float:
    field.set_progress(it / cfg.iterations)
    b, p = targets.shape[:2]
    if 0 < cfg.pixels_per_batch < b * p:
        idx = torch.randint(0, b * p, (cfg.pixels_per_batch,), generator=g)
        patch, pix = idx // p, idx % p
        H = sl3_exp(warp)[patch]  # one matrix exponential per patch, not per pixel
        pred = field(sl3_act(H, xy[pix].unsqueeze(1))[:, 0])
        loss = (pred - targets[patch, pix]).square().mean()
    else:
        pred = field(warp_points(xy.expand(b, -1, -1), warp))
        loss = (pred - targets).square().mean()
    check_finite_loss(loss, it)
    adam.zero_grad(set_to_none=True)
    loss.backward()
    adam.step()
    if cfg.gauge == "first":
        with torch.no_grad():
            warp[0].zero_()  # patch 0 is the fixed reference frame (BARF: warp.fix_first)
    for group in adam.param_groups:
        group["lr"] *= group["gamma"]
    return float(loss.detach())


def relative_warps(warp: torch.Tensor) -> torch.Tensor:
    """Warps ``(N, 8)`` re-expressed in patch 0's frame: ``log(H_0^{-1} H_i)`` (row 0 is 0)."""
    H = sl3_exp(warp.detach().double())
    return sl3_log(torch.linalg.solve(H[:1], H))


def mosaic_schedule(cfg: PlanarConfig, progress: float) -> tuple[float, torch.Tensor, float]:
    """Coarse-to-fine state of the mosaic method at ``progress`` in ``[0, 1]``.

    Returns:
        ``(sigma, free, others)``: the residual blur in pixels, the ``(8,)`` bool mask of the
        estimated sl(3) parameters and the weight of patches ``1..N-1`` in the mosaic. Without
        ``coarse_to_fine``: ``(0, all, 1)``.

    Examples:
        >>> sigma, free, others = mosaic_schedule(PlanarConfig(field="mosaic"), 0.0)
        >>> sigma, free.tolist(), others
        (24.0, [True, True, False, False, False, False, False, False], 0.0)
    """
    free = torch.ones(8, dtype=torch.bool)
    if cfg.coarse_to_fine is None:
        return 0.0, free, 1.0
    start, end = cfg.coarse_to_fine
    if progress >= end:
        sigma = 0.0
    else:
        t = min(max((progress - start) / (end - start), 0.0), 1.0)
        sigma = cfg.blur[0] * (cfg.blur[1] / cfg.blur[0]) ** t
    scale, shear, projective = cfg.dof_blur
    free[4:6] = sigma < scale
    free[2:4] = sigma < shear
    free[6:8] = sigma < projective
    lo, hi = cfg.reference_ramp
    if hi > lo:
        others = min(max((progress - lo) / (hi - lo), 0.0), 1.0)
    else:
        others = float(progress > lo)
    return sigma, free, others


def _train_gradient(cfg, xy, targets, run) -> None:
    """Joint Adam on a grid or MLP field and the warps (progress in ``run``)."""
    field, warp, adam = _build(cfg)
    g = torch.Generator().manual_seed(cfg.seed)

    def render(w):  # at the progress training reached (1 after the last step)
        field.set_progress(run.iteration / cfg.iterations)
        return field(warp_points(xy.expand(cfg.num_patches, -1, -1), w))

    def get_state() -> dict:
        return {"field": field.state_dict(), "warp": warp.detach().clone(),
                "adam": adam.state_dict(), "generator": g.get_state()}

    def set_state(s: dict) -> None:
        field.load_state_dict(s["field"])
        with torch.no_grad():
            warp.copy_(s["warp"])
        adam.load_state_dict(s["adam"])
        g.set_state(s["generator"])

    for it in run.steps(warp, render, get_state, set_state):
        loss = _step(field, warp, adam, xy, targets, it, cfg, g)
        run.done(it, loss, warp)


def _train_mosaic(cfg, xy, targets, run, height, width) -> None:
    """The mosaic method (:mod:`.planar_mosaic`; progress in ``run``)."""
    from .planar_mosaic import MosaicAligner

    if cfg.gauge != "first":
        raise ValueError("field 'mosaic' keeps patch 0 fixed: it needs gauge 'first'")
    c = cfg.crop
    patches = targets.reshape(cfg.num_patches, c, c, 3).permute(0, 3, 1, 2).contiguous()
    aligner = MosaicAligner(patches, xy, height, width, cfg.window_ramp, cfg.damping)

    def render(w):
        image = aligner.mosaic(sl3_exp(w))
        return sample_image(image, warp_points(xy.expand(cfg.num_patches, -1, -1), w))

    def get_state() -> dict:
        return {"warp": run.warp, "damping": aligner.damping}

    def set_state(s: dict) -> None:
        run.warp, aligner.damping = s["warp"], s["damping"]

    for it in run.steps(torch.zeros(cfg.num_patches, 8), render, get_state, set_state):
        sigma, free, others = mosaic_schedule(cfg, it / cfg.iterations)
        warp, loss = aligner.step(run.warp, sigma, free, others)
        check_finite_loss(loss, it)
        run.warp = warp
        run.done(it, loss, warp)


class _Run:
    """Loop state of one planar run: the current warps and renderer of the method, the step
    range, the history, the training clocks and the checkpoint (the method's ``get_state()``
    plus these), written every ``checkpoint_every`` steps and on exit."""

    def __init__(self, cfg: PlanarConfig, true: torch.Tensor, out: Path, resume: bool,
                 end: int, bar, on_log=None) -> None:
        self.cfg, self.true, self.end, self.bar, self.on_log = cfg, true, end, bar, on_log
        self.warp = self.render = self.get_state = None
        self.iteration = 0
        self.ckpt = out / "checkpoint.pt"
        self.saved = load_checkpoint(self.ckpt, cfg) if resume and self.ckpt.is_file() else None
        self.history: list[dict] = []
        self.clock = _TrainingClock()

    def steps(self, warp, render, get_state, set_state) -> range:
        """Register the method's warps, renderer and state functions, restore the checkpoint
        through ``set_state`` when resuming, and return the remaining step indices."""
        self.warp, self.render, self.get_state = warp, render, get_state
        if self.saved is not None:
            set_state(self.saved["method"])
            self.iteration = int(self.saved["iteration"])
            self.history = list(self.saved["history"])
            self.clock = _TrainingClock.from_state(self.saved)
            self.bar.update(self.iteration)
        self.clock.restart()
        return range(self.iteration, self.end)

    def done(self, it: int, loss: float, warp: torch.Tensor) -> None:
        """Book-keeping after step ``it``: history, progress bar and periodic checkpoint."""
        self.iteration = it + 1
        self.bar.update(1)
        if (it + 1) % self.cfg.log_every == 0:
            err = float((relative_warps(warp) - self.true).norm(dim=-1).mean())
            self.history.append({"iteration": it + 1, "loss": loss, "warp_error": err})
            self.bar.set_postfix(loss=f"{loss:.4g}", warp_error=f"{err:.4f}")
            if self.on_log is not None:
                self.on_log(self.history[-1])
        if (it + 1) % self.cfg.checkpoint_every == 0:
            self.save()

    def save(self) -> None:
        """Write the checkpoint (after updating the clocks); a no-op before training starts."""
        self.clock.tick()
        if self.get_state is not None:
            save_checkpoint({"method": self.get_state(), "iteration": self.iteration,
                             "history": self.history, **self.clock.as_dict(),
                             "config": json.dumps(config_to_dict(self.cfg))}, self.ckpt)


def run_planar(cfg: PlanarConfig, out_dir: str | Path, progress: bool = True,
               resume: bool = False, stop_after: int | None = None, *, on_log=None) -> dict:
    """Run the planar experiment; write ``metrics.json`` and return the metrics.

    A checkpoint (``out_dir/checkpoint.pt``, loadable with ``weights_only=True``) is written
    every ``cfg.checkpoint_every`` steps and when the run ends or is interrupted (Ctrl-C).

    Args:
        cfg: the experiment config.
        out_dir: output folder.
        progress: show a tqdm bar.
        resume: continue from ``out_dir/checkpoint.pt`` when it exists (its config must match
            ``cfg`` up to ``threads``, ``log_every`` and ``checkpoint_every``).
        stop_after: stop after this step (with a checkpoint): for tests.
        on_log: called with each new ``history`` entry (a dict: ``iteration``, ``loss``,
            ``warp_error``) as it is recorded, e.g. to write it to TensorBoard; it only reads.

    Returns:
        dict with ``warp_error``, ``psnr``, ``initial_warp_error``, ``seconds`` (wall clock of
        training, over all resumed parts), ``cpu_seconds``, ``iterations_done``,
        ``per_patch_warp_error``, ``history``, ``interrupted`` (and private ``_images``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with torch_threads(cfg.threads):
        return _run_planar(cfg, out, progress, resume, stop_after, on_log)


def _run_planar(cfg: PlanarConfig, out: Path, progress: bool, resume: bool,
                stop_after: int | None, on_log=None) -> dict:
    from tqdm import tqdm

    image = load_image(cfg.image)
    _, height, width = image.shape
    true = draw_warps(cfg, height, width)
    xy = _crop_grid(height, width, cfg.crop, torch.float32)
    targets = sample_image(image, warp_points(xy.double().expand(cfg.num_patches, -1, -1),
                                              true).float())
    end = cfg.iterations if stop_after is None else min(stop_after, cfg.iterations)
    bar = tqdm(total=end, disable=not progress, desc="planar", dynamic_ncols=True)
    run = _Run(cfg, true, out, resume, end, bar, on_log)
    interrupted = False
    try:
        if cfg.field == "mosaic":
            _train_mosaic(cfg, xy, targets, run, height, width)
        else:
            _train_gradient(cfg, xy, targets, run)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    if run.warp is None:
        raise KeyboardInterrupt
    run.save()
    warp = run.warp.detach()
    with torch.no_grad():
        pred = run.render(warp).clamp(0, 1)
    per_patch = (relative_warps(warp) - true).norm(dim=-1)
    metrics = {
        "warp_error": float(per_patch.mean()),
        "psnr": float(psnr(pred, targets)),
        "initial_warp_error": float(true.norm(dim=-1).mean()),
        **run.clock.as_dict(),
        "iterations_done": run.iteration,
        "interrupted": interrupted,
        "per_patch_warp_error": per_patch.tolist(),
        "warps_estimated": relative_warps(warp).tolist(),
        "warps_true": true.tolist(),
        "history": run.history,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    shape = (cfg.num_patches, cfg.crop, cfg.crop, 3)
    metrics["_images"] = (image, pred.reshape(shape), targets.reshape(shape))
    return metrics
