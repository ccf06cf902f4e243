"""The ``torchcam3d`` command: one subcommand per task.

Subcommands are registered in :data:`SUBCOMMANDS` as
``name -> (module, add_arguments function, run function, help)``.  Each module keeps its heavy
imports inside the run function so that building the parser stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
import threading

SUBCOMMANDS: dict[str, tuple[str, str, str, str]] = {
    "demo": (
        "torchcam3d._demo", "add_arguments", "run",
        "the main job: BARF-style pose + scene refinement on the bundled lego views",
    ),
    "refine": (
        "torchcam3d.refine.cli", "add_refine_arguments", "run_refine",
        "3D joint pose + scene refinement (BARF) from a YAML config",
    ),
    "splat": (
        "torchcam3d.refine.cli_splat", "add_arguments", "run",
        "3D joint pose + Gaussian-splatting scene refinement (BARF protocol) from a YAML config",
    ),
    "planar": (
        "torchcam3d.refine.cli", "add_planar_arguments", "run_planar",
        "2D planar image alignment with sl(3) homographies (BARF's planar experiment)",
    ),
    "calibrate": (
        "torchcam3d.geometry.calibrate_cli", "add_arguments", "run",
        "calibrate a camera from chessboard images (Zhang's method + Levenberg-Marquardt)",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog="torchcam3d", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, add_fn, run_fn, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module, _run=run_fn)
        getattr(importlib.import_module(module), add_fn)(p)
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
    try:
        with terminate_as_interrupt():
            return int(getattr(importlib.import_module(args._module), args._run)(args) or 0)
    except KeyboardInterrupt:  # a second Ctrl-C: the last checkpoint on disk is whole
        print("interrupted: stopped at once; the last checkpoint is kept (--resume continues "
              "from it)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
