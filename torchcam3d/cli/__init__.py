"""The ``torchcam3d`` command: one module per subcommand.

Subcommands are registered in :data:`SUBCOMMANDS` as ``name -> (module, help)``; each module
(:mod:`~torchcam3d.cli.demo`, :mod:`~torchcam3d.cli.refine`, :mod:`~torchcam3d.cli.splat`,
:mod:`~torchcam3d.cli.planar`, :mod:`~torchcam3d.cli.calibrate`) has ``add_arguments(parser)``
and ``run(args) -> exit status`` and keeps its heavy imports (torch) inside ``run``, so that
``torchcam3d --help`` answers without importing torch. The shared run helpers are in
:mod:`~torchcam3d.cli._common`.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import threading

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("torchcam3d.cli.demo",
             "the main job: refine with the default config (BARF on the bundled lego views)"),
    "refine": ("torchcam3d.cli.refine",
               "3D joint pose + scene refinement (BARF) from a YAML config"),
    "splat": ("torchcam3d.cli.splat",
              "3D joint pose + Gaussian-splatting refinement (BARF protocol) from a YAML config"),
    "planar": ("torchcam3d.cli.planar",
               "2D planar image alignment with sl(3) homographies (BARF's planar experiment)"),
    "calibrate": ("torchcam3d.cli.calibrate",
                  "calibrate a camera from chessboard images (Zhang's method + "
                  "Levenberg-Marquardt)"),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand (defaults shown in ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="torchcam3d", description="torchcam3d: camera refinement experiments (BARF on "
        "lego, LLFF, COLMAP scenes) and chessboard calibration.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(p)
    return parser


@contextlib.contextmanager
def terminate_as_interrupt():
    """While active (in the main thread), SIGTERM raises :class:`KeyboardInterrupt`.

    The training commands stop on Ctrl-C with a resumable checkpoint and the metrics so far;
    this gives ``kill``, a batch scheduler's stop and the end of a background job (whose
    SIGINT the shell ignores) the same outcome instead of losing the run since its last
    checkpoint. The previous handler is restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``torchcam3d`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    # Before torch is imported: idle OpenMP threads sleep instead of spinning, so a run beside
    # other busy processes does not fall off a cliff (docs: Results, "Shared CPUs").
    from torchcam3d.cpu import prefer_passive_wait

    prefer_passive_wait()
    try:
        with terminate_as_interrupt():
            return int(importlib.import_module(args._module).run(args) or 0)
    except KeyboardInterrupt:  # a second Ctrl-C: the last checkpoint on disk is whole
        print("interrupted: stopped at once; the last checkpoint is kept (--resume continues "
              "from it)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
