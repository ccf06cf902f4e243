"""Command-line front ends of the refinement experiments.

``torchcam3d planar --config configs/barf_planar.yaml --out DIR [--set key=value ...]``
(:func:`add_planar_arguments` / :func:`run_planar`) and
``torchcam3d refine --config configs/barf_lego.yaml --out DIR [--baselines] [--set ...]``
(:func:`add_refine_arguments` / :func:`run_refine`). Each run shows tqdm progress, writes
``DIR/metrics.json`` and PNG figures, and ends with a table of results.

Launched by ``torchrun`` (``torchrun --nproc_per_node=2 -m torchcam3d refine ...``), the 3D
refinement is data-parallel (:mod:`torchcam3d.refine.distributed`): rank 0 writes the outputs
and shows the progress; the other ranks compute the same run in a scratch folder.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

__all__ = ["add_planar_arguments", "run_planar", "add_refine_arguments", "run_refine",
           "format_table", "add_common_arguments", "prepare_run", "have_matplotlib",
           "run_experiment", "save_refinement_figures", "refine_one", "add_experiment_arguments",
           "add_resume_argument"]


def add_common_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    """``--config``, ``--out``, ``--set KEY=VALUE`` and ``--no-progress`` of every experiment."""
    parser.add_argument("--config", type=Path, default=None, help="YAML file overriding fields")
    parser.add_argument("--out", type=Path, default=Path(default_out), help="output folder")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override one config field (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def format_table(rows: list[tuple[str, dict]], keys: list[str]) -> str:
    """A plain-text table: one row per (name, metrics), one column per key."""
    head = ["run"] + keys
    body = [[name] + [f"{m[k]:.4f}" if isinstance(m.get(k), float) else str(m.get(k, "-"))
                      for k in keys] for name, m in rows]
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    line = "  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    rest = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    return "\n".join([line, sep, *rest])


def add_planar_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d planar``."""
    add_common_arguments(parser, "runs/planar")
    parser.add_argument("--baseline", action="store_true",
                        help="also run the full-positional-encoding baseline on the same draw")
    add_resume_argument(parser)


def add_resume_argument(parser: argparse.ArgumentParser) -> None:
    """``--resume``: continue from ``OUT/checkpoint.pt`` (and the baselines' checkpoints)."""
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt when it exists")


def have_matplotlib() -> bool:
    """Whether matplotlib is importable (figures are skipped, with a note, when it is not)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("matplotlib is not installed: skipping the figures "
              "(pip install torchcam3d[viz])", file=sys.stderr)
        return False
    return True


def _planar_one(cfg, out: Path, resume: bool, progress: bool) -> dict:
    from .planar import _crop_grid, run_planar, warp_points
    from .plots import plot_history, plot_planar

    m = run_planar(cfg, out, progress=progress, resume=resume)
    image, pred, truth = m.pop("_images")
    if not have_matplotlib():
        return m
    if m["history"]:
        plot_history(m["history"], ["warp_error", "loss"], out / "warp_error.png", "planar")
    import torch

    h, w = image.shape[-2:]
    grid = _crop_grid(h, w, cfg.crop, torch.float64).reshape(cfg.crop, cfg.crop, 2)
    corners = grid[[0, 0, -1, -1], [0, -1, -1, 0]]
    scale = max(h, w)

    def to_pix(warps):
        pts = warp_points(corners.expand(len(warps), -1, -1), torch.tensor(warps).double())
        return [[((x / w * scale + 1) / 2 * w, (y / h * scale + 1) / 2 * h) for x, y in p]
                for p in pts.tolist()]

    plot_planar(image, to_pix(m["warps_true"]), to_pix(m["warps_estimated"]), pred, truth,
                out / "patches.png")
    return m


def prepare_run(config_class, args: argparse.Namespace):
    """Load the config (YAML + ``--set``), create the output folder and write ``config.json``.

    With ``--resume`` and a checkpoint in the output folder, the checkpoint's config must
    match (:func:`~torchcam3d.refine.joint.load_checkpoint`); ``config.json`` is then
    left as it is on a mismatch. Without ``--resume``, an output folder that already holds a
    checkpoint (of the run or of a baseline) is refused rather than overwritten.

    Returns ``(config, out)``, or ``None`` after printing the error for a bad config or an
    occupied output folder.
    """
    from .config import ConfigError, config_to_dict, load_config
    from .joint import load_checkpoint

    out = Path(args.out)
    ckpt = out / "checkpoint.pt"
    if out.exists() and not out.is_dir():
        print(f"error: --out {out} is a file; choose a folder", file=sys.stderr)
        return None
    if not getattr(args, "resume", False) and out.is_dir() and any(out.glob("**/checkpoint.pt")):
        print(f"error: {out} already holds a run ({next(out.glob('**/checkpoint.pt'))}): pass "
              "--resume to continue it, or choose another --out", file=sys.stderr)
        return None
    try:
        cfg = load_config(config_class, args.config, args.overrides)
        if getattr(args, "resume", False) and ckpt.is_file():
            load_checkpoint(ckpt, cfg, mmap=True)  # the config check only: no tensor read
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return None
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    return cfg, out


def run_planar(args: argparse.Namespace) -> int:
    """Run ``torchcam3d planar``; returns the exit status."""
    from .config import ConfigError
    from .joint import NonFiniteLossError
    from .planar import PlanarConfig

    prepared = prepare_run(PlanarConfig, args)
    if prepared is None:
        return 2
    cfg, out = prepared
    rows = []
    resume, progress = getattr(args, "resume", False), not args.no_progress
    try:
        main = _planar_one(cfg, out, resume, progress)
        rows.append(("barf", main))
        if getattr(args, "baseline", False) and not main["interrupted"]:
            import dataclasses

            base_cfg = dataclasses.replace(cfg, coarse_to_fine=None)
            base = _planar_one(base_cfg, out / "full_pe", resume, progress)
            rows.append(("full_pe", base))
            main["baselines"] = {"full_pe": {k: base[k] for k in ("warp_error", "psnr",
                                                                  "seconds")}}
            (out / "metrics.json").write_text(json.dumps(main, indent=2))
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:  # a baseline's checkpoint from another config
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_table(rows, ["warp_error", "psnr", "initial_warp_error", "seconds"]))
    _print_outcome(rows, out)
    return 0


def _print_outcome(rows: list[tuple[str, dict]], out: Path) -> None:
    if any(m["interrupted"] for _, m in rows):
        print(f"interrupted: checkpoint and metrics so far in {out} (rerun with --resume)")
    else:
        print(f"results in {out}")


def add_refine_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``torchcam3d refine``."""
    add_experiment_arguments(parser, "runs/refine")


def add_experiment_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    """The common arguments plus ``--baselines`` and ``--resume`` of the 3D experiments."""
    add_common_arguments(parser, default_out)
    parser.add_argument("--baselines", action="store_true",
                        help="also run the baselines (no refinement, no coarse-to-fine) on the "
                             "same perturbation draw")
    add_resume_argument(parser)


_KEYS = ["rotation_error_deg", "translation_error_x100", "psnr_heldout", "ssim_heldout",
         "seconds"]


def save_refinement_figures(metrics: dict, out: Path, initial, estimated, true_train, renders,
                            test_images) -> None:
    """``pose_error.png``, ``cameras.png`` and ``views.png`` of a 3D run (needs matplotlib).

    Args:
        metrics: the run's metrics (its ``history`` is plotted).
        out: output folder.
        initial: ``(N, 4, 4)`` initial (perturbed) training cameras.
        estimated: ``(N, 4, 4)`` estimated training cameras.
        true_train: ``(N, 4, 4)`` true training cameras.
        renders: ``(V, 3, H, W)`` held-out renders, or None.
        test_images: ``(V, 3, H, W)`` held-out images.
    """
    from .metrics import pose_errors
    from .plots import plot_cameras, plot_history, plot_views

    if not have_matplotlib():
        return
    if metrics["history"]:
        plot_history(metrics["history"], ["rotation_error_deg", "translation_error_x100"],
                     out / "pose_error.png", "pose error after Sim(3) alignment")
    before = pose_errors(initial, true_train, undefined="nan")["aligned"]
    after = pose_errors(estimated.detach(), true_train)["aligned"]
    plot_cameras(true_train, before, after, out / "cameras.png")
    if renders is not None:
        plot_views(renders, test_images, out / "views.png")


def refine_one(cfg, out: Path, resume: bool, progress: bool) -> dict:
    """One 3D run (any scene model) with its figures (on the main process); its metrics."""
    from .distributed import is_main_process
    from .driver import run_refinement

    r = run_refinement(cfg, out, resume=resume, progress=progress)
    if is_main_process():
        save_refinement_figures(r.metrics, out, r.trainer.cameras.init_cam_from_world,
                                r.trainer.cam_from_world(), r.true_train, r.renders,
                                r.test_images)
    return r.metrics


def _scratch_output(args: argparse.Namespace) -> tempfile.TemporaryDirectory:
    """Point a non-zero rank's outputs at a scratch folder (with the checkpoint to resume)."""
    scratch = tempfile.TemporaryDirectory(prefix="torchcam3d-rank")
    real = Path(args.out)
    for ckpt in real.glob("**/checkpoint.pt") if args.resume and real.is_dir() else []:
        target = Path(scratch.name) / ckpt.relative_to(real)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ckpt, target)
    args.out, args.no_progress = Path(scratch.name), True
    return scratch


def run_refine(args: argparse.Namespace) -> int:
    """Run ``torchcam3d refine``; returns the exit status."""
    from . import distributed
    from .config import ConfigError, load_config
    from .multiview import RefineConfig

    try:  # the process group's backend follows the run's device (NCCL for CUDA)
        device = load_config(RefineConfig, args.config, args.overrides).data.device
    except (ConfigError, FileNotFoundError):
        device = "cpu"  # the error is reported where the config is loaded for the run
    distributed.init_from_env(device)
    if distributed.is_main_process():
        return _run_refine(args, main_process=True)
    with _scratch_output(args):
        return _run_refine(args, main_process=False)


def _run_refine(args: argparse.Namespace, *, main_process: bool) -> int:
    from .multiview import BASELINES, RefineConfig

    return run_experiment(args, RefineConfig, BASELINES, refine_one, "barf",
                          main_process=main_process)


def run_experiment(args: argparse.Namespace, config_class, baselines: dict, run_one, name: str,
                   *, main_process: bool = True) -> int:
    """Shared driver of the 3D experiments: the run, its baselines on the same draw, the table.

    Args:
        args: parsed arguments (``config``, ``out``, ``overrides``, ``no_progress``, ``resume``,
            ``baselines``).
        config_class: the experiment's config dataclass.
        baselines: baseline name -> config fields to replace.
        run_one: ``run_one(cfg, out, resume, progress) -> metrics``.
        name: the run's row name in the table.
        main_process: print the table (False on non-zero data-parallel ranks).

    Returns:
        The exit status: 0, 1 after a non-finite loss, 2 for a bad config.
    """

    from .config import ConfigError, replace_config
    from .joint import NonFiniteLossError

    prepared = prepare_run(config_class, args)
    if prepared is None:
        return 2
    cfg, out = prepared
    rows = []
    try:
        main = run_one(cfg, out, args.resume, not args.no_progress)
        rows.append((name, main))
        focal = ["focal", "focal_error_pct"] if "focal_error_pct" in main else []
        if getattr(args, "baselines", False) and not main["interrupted"]:
            main["baselines"] = {}
            for base, change in baselines.items():
                m = run_one(replace_config(cfg, **change), out / base, args.resume,
                            not args.no_progress)
                rows.append((base, m))
                main["baselines"][base] = {k: m.get(k) for k in _KEYS + focal}
            (out / "metrics.json").write_text(json.dumps(main, indent=2))
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:  # a baseline's checkpoint from another config
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not main_process:
        return 0
    print(format_table(rows, _KEYS + ["initial_rotation_error_deg"] + focal))
    _print_outcome(rows, out)
    return 0
