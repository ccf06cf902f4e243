"""Shared pieces of the run subcommands: arguments, config loading, the experiment driver, the
results table and figures.

Every run subcommand takes ``--config``, ``--out``, ``--set KEY=VALUE``, ``--show-config``,
``--no-progress``, ``--log {none,tensorboard}``, ``--resume`` and ``--baselines``. The config
is printed when a run starts; user errors (a bad config, an occupied or unusable ``--out``, an
unreadable checkpoint, ``--log tensorboard`` without tensorboard installed) are one line on
stderr and exit code 2. ``--log`` is a command-line choice, not a config key: like
``--no-progress`` it changes what is reported, never the numbers, so ``config.json`` and the
checks of ``--resume`` do not see it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

__all__ = ["add_common_arguments", "add_resume_argument", "add_experiment_arguments",
           "format_table", "have_matplotlib", "load_run_config", "prepare_run", "run_experiment",
           "save_refinement_figures", "refine_one", "config_yaml"]


def add_common_arguments(parser: argparse.ArgumentParser, default_out: str | None) -> None:
    """``--config``, ``--out``, ``--set KEY=VALUE``, ``--show-config``, ``--no-progress`` and
    ``--log`` of every experiment."""
    from ._board import INSTALL, LOG_CHOICES

    parser.add_argument("--config", type=Path, default=None,
                        help="YAML file overriding the defaults")
    parser.add_argument("--out", type=Path, default=None if default_out is None else
                        Path(default_out), help="output folder")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override one config field (repeatable)")
    parser.add_argument("--show-config", action="store_true",
                        help="print the merged config (defaults, --config, --set) and exit")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--log", choices=LOG_CHOICES, default="none",
                        help="tensorboard: also write the losses, pose errors and held-out "
                             f"images to OUT/tensorboard ({INSTALL})")


def add_resume_argument(parser: argparse.ArgumentParser) -> None:
    """``--resume``: continue from ``OUT/checkpoint.pt`` (and the baselines' checkpoints)."""
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt when it exists")


def add_experiment_arguments(parser: argparse.ArgumentParser, default_out: str | None) -> None:
    """The common arguments plus ``--baselines`` and ``--resume`` of the 3D experiments."""
    add_common_arguments(parser, default_out)
    parser.add_argument("--baselines", action="store_true",
                        help="also run the baselines (no refinement, no coarse-to-fine) on the "
                             "same perturbation draw")
    add_resume_argument(parser)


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


def have_matplotlib() -> bool:
    """Whether matplotlib is importable (figures are skipped, with a note, when it is not)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("matplotlib is not installed: skipping the figures "
              "(pip install torchcam3d[viz])", file=sys.stderr)
        return False
    return True


def load_run_config(config_class, args: argparse.Namespace):
    """The merged config (defaults, ``--config``, ``--set``), or exit status 2 after printing
    the error (one line)."""
    from ..refine.config import ConfigError, load_config

    try:
        return load_config(config_class, args.config, args.overrides)
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


def prepare_run(config_class, args: argparse.Namespace, cfg=None):
    """Load the config (YAML + ``--set``), create the output folder and write ``config.json``.

    With ``--resume`` and a checkpoint in the output folder, the checkpoint's config must
    match (:func:`~torchcam3d.refine.joint.load_checkpoint`); ``config.json`` is then
    left as it is on a mismatch. Without ``--resume``, an output folder that already holds a
    checkpoint (of the run or of a baseline) is refused rather than overwritten.

    With ``--show-config`` the merged config is printed and nothing else happens; otherwise
    it is printed before the run starts.

    Args:
        config_class: the experiment's config dataclass.
        args: the parsed arguments.
        cfg: the config when the caller has loaded it already (:func:`load_run_config`).

    Returns ``(config, out)``, or an exit status: 2 after printing the error for a bad config
    or an occupied output folder, 0 after ``--show-config``.
    """
    from ..refine.config import ConfigError, config_to_dict
    from ..refine.joint import load_checkpoint

    out = Path(args.out)
    ckpt = out / "checkpoint.pt"
    if getattr(args, "show_config", False):
        cfg = load_run_config(config_class, args) if cfg is None else cfg
        if isinstance(cfg, int):
            return cfg
        print(config_yaml(cfg), end="")
        return 0
    if out.exists() and not out.is_dir():
        print(f"error: --out {out} is a file; choose a folder", file=sys.stderr)
        return 2
    if not getattr(args, "resume", False) and out.is_dir() and any(out.glob("**/checkpoint.pt")):
        print(f"error: {out} already holds a run ({next(out.glob('**/checkpoint.pt'))}): pass "
              "--resume to continue it, or choose another --out", file=sys.stderr)
        return 2
    cfg = load_run_config(config_class, args) if cfg is None else cfg
    if isinstance(cfg, int):
        return cfg
    try:
        if getattr(args, "resume", False) and ckpt.is_file():
            load_checkpoint(ckpt, cfg, mmap=True)  # the config check only: no tensor read
    except (ConfigError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not getattr(args, "quiet", False):
        print(f"config ({type(cfg).__name__}):\n{config_yaml(cfg)}", end="", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    return cfg, out


def config_yaml(cfg) -> str:
    """The config as YAML, one section per mapping (what ``--show-config`` prints)."""
    import yaml

    from ..refine.config import config_to_dict

    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False, default_flow_style=None,
                          width=100)


def _print_outcome(rows: list[tuple[str, dict]], out: Path) -> None:
    if any(m["interrupted"] for _, m in rows):
        print(f"interrupted: checkpoint and metrics so far in {out} (rerun with --resume)")
    else:
        print(f"results in {out}")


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
    from ..refine.metrics import pose_errors
    from ..refine.plots import plot_cameras, plot_history, plot_views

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


_EVAL_KEYS = ["rotation_error_deg", "translation_error_x100", "psnr_heldout", "ssim_heldout",
              "focal_error_pct"]


def refine_one(cfg, out: Path, resume: bool, progress: bool, log: str = "none") -> dict:
    """One 3D run (any scene model) with its figures and, with ``log="tensorboard"``, its
    TensorBoard events (on the main process); its metrics."""
    from ..refine.distributed import is_main_process
    from ..refine.driver import run_refinement
    from ._board import Board

    main = is_main_process()
    with Board(out if log == "tensorboard" and main else None) as board:
        r = run_refinement(cfg, out, resume=resume, progress=progress, on_log=board.on_log)
        if r.renders is not None:  # the run finished and was evaluated
            board.final(r.metrics, _EVAL_KEYS, r.metrics["iterations_done"],
                        {"heldout/render": r.renders, "heldout/target": r.test_images})
    if main:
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
    args.out, args.no_progress, args.quiet = Path(scratch.name), True, True
    return scratch


def run_experiment(args: argparse.Namespace, config_class, baselines: dict, run_one, name: str,
                   *, main_process: bool = True, cfg=None, keys: list[str] | None = None,
                   table_keys: list[str] | None = None) -> int:
    """Shared driver of the experiments: the run, its baselines on the same draw, the table.

    Args:
        args: parsed arguments (``config``, ``out``, ``overrides``, ``no_progress``, ``resume``,
            ``baselines``, ``log``).
        config_class: the experiment's config dataclass.
        baselines: baseline name -> config fields to replace.
        run_one: ``run_one(cfg, out, resume, progress, log) -> metrics``.
        name: the run's row name in the table.
        main_process: print the table (False on non-zero data-parallel ranks).
        cfg: the config when the caller has loaded it already (:func:`load_run_config`).
        keys: the metrics of each baseline kept under ``baselines`` in ``metrics.json``
            (default: the 3D errors, PSNR, SSIM and seconds).
        table_keys: the table's columns (default: ``keys`` and the initial rotation error);
            with a learned focal, ``focal`` and ``focal_error_pct`` are added to both.

    Returns:
        The exit status: 0, 1 after a non-finite loss, 2 for a bad config or a missing
        ``--log`` backend.
    """

    from ..refine.config import ConfigError, replace_config
    from ..refine.joint import NonFiniteLossError
    from ._board import require

    keys = _KEYS if keys is None else keys
    table_keys = keys + ["initial_rotation_error_deg"] if table_keys is None else table_keys
    log = getattr(args, "log", "none")
    if not getattr(args, "show_config", False) and (status := require(log)) is not None:
        return status
    prepared = prepare_run(config_class, args, cfg)
    if isinstance(prepared, int):
        return prepared
    cfg, out = prepared
    rows = []
    try:
        main = run_one(cfg, out, args.resume, not args.no_progress, log)
        rows.append((name, main))
        focal = ["focal", "focal_error_pct"] if "focal_error_pct" in main else []
        if getattr(args, "baselines", False) and not main["interrupted"]:
            main["baselines"] = {}
            for base, change in baselines.items():
                m = run_one(replace_config(cfg, **change), out / base, args.resume,
                            not args.no_progress, log)
                rows.append((base, m))
                main["baselines"][base] = {k: m.get(k) for k in keys + focal}
            (out / "metrics.json").write_text(json.dumps(main, indent=2))
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:  # a baseline's checkpoint from another config
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not main_process:
        return 0
    print(format_table(rows, table_keys + focal))
    _print_outcome(rows, out)
    return 0
