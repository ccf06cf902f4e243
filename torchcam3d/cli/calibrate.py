"""``torchcam3d calibrate IMAGES... --board 9x6 --square 0.025 [--out DIR]``.

Detects chessboard corners (OpenCV), calibrates with :func:`calibrate_camera`, and writes
``DIR/calibration.yml`` (OpenCV-compatible: camera_matrix and distortion_coefficients in
OpenCV's pixel convention, per-view extrinsics as Rodrigues + translation), ``DIR/metrics.json``
and ``DIR/reprojection_errors.png``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_arguments", "run"]


def _square(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--square must be a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"--square must be a positive length, got {text!r}")
    return value


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--board must look like 9x6 (inner corners), got {text!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"--board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``calibrate`` options to ``parser``."""
    parser.add_argument("images", nargs="+", type=Path, help="chessboard images")
    parser.add_argument(
        "--board", type=_board, default=(9, 6), help="inner corners COLSxROWS (default 9x6)"
    )
    parser.add_argument(
        "--square", type=_square, default=0.025, help="square size in metres (default 0.025)"
    )
    parser.add_argument("--out", type=Path, default=Path("calibration_out"), help="output folder")
    parser.add_argument("--fix-aspect-ratio", action="store_true", help="keep fy/fx = 1")
    parser.add_argument(
        "--fix-principal-point", action="store_true", help="principal point at the centre"
    )
    parser.add_argument("--zero-tangent", action="store_true", help="p1 = p2 = 0")
    parser.add_argument("--rational", action="store_true", help="8 distortion coefficients")


def run(args: argparse.Namespace) -> int:
    """Run the calibration; returns the process exit code."""
    import sys

    missing = [p for p in args.images if not Path(p).is_file()]
    if missing:
        print(f"error: {len(missing)} image file(s) do not exist: "
              f"{', '.join(map(str, missing[:5]))}{' ...' if len(missing) > 5 else ''}",
              file=sys.stderr)
        return 2
    import cv2
    import torch
    from tqdm import tqdm

    from ..cameras import PinholeCamera
    from ..geometry.calibration import CalibrationConfig, calibrate_camera
    from ..geometry.primitives import chessboard_points
    from ..geometry.undistort import find_chessboard_corners
    from ..viz import plot_reprojection_errors

    cols, rows = args.board
    board = chessboard_points(cols, rows, args.square)
    obj, pix, used, size = [], [], [], None
    for path in tqdm(args.images, desc="corners", unit="img"):
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            print(f"warning: cannot read {path}, skipped")
            continue
        if size is not None and img.shape != size:
            print(f"warning: {path} has size {img.shape[::-1]}, expected {size[::-1]}; skipped")
            continue
        size = img.shape
        corners = find_chessboard_corners(img, (cols, rows))
        if corners is None:
            print(f"warning: no {cols}x{rows} chessboard in {path}")
            continue
        obj.append(board)
        pix.append(corners)
        used.append(path)
    if len(obj) < 3:
        print(f"error: found the board in {len(obj)} image(s); at least 3 are needed")
        return 1
    cfg = CalibrationConfig(
        num_coefficients=8 if args.rational else 5,
        fix_aspect_ratio=args.fix_aspect_ratio,
        fix_principal_point=args.fix_principal_point,
        zero_tangent=args.zero_tangent,
    )
    height, width = size
    res = calibrate_camera(obj, pix, height=height, width=width, config=cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    V, D = len(obj), res.distortion.shape[0]
    views = PinholeCamera(
        K=res.K.expand(V, 3, 3),
        cam_from_world=res.cam_from_board,
        height=height,
        width=width,
        distortion=res.distortion.expand(V, D),
    )
    extra = {
        "board_width": cols,
        "board_height": rows,
        "square_size": float(args.square),
        "avg_reprojection_error": float(res.rms),
        "per_view_reprojection_errors": res.per_view_rms[:, None].to(torch.float64),
    }
    _write_yaml(out / "calibration.yml", views, extra)
    plot_reprojection_errors(
        res.errors,
        path=out / "reprojection_errors.png",
        title=f"reprojection errors, RMS {float(res.rms):.3f} px",
    )
    metrics = {
        "rms_px": float(res.rms),
        "per_view_rms_px": res.per_view_rms.tolist(),
        "images": [str(p) for p in used],
        "K_torchcam3d": res.K.tolist(),
        "distortion": res.distortion.tolist(),
        "std_intrinsics": res.std_intrinsics.tolist(),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    print(f"\n{'quantity':<22}{'value':>14}")
    for name, value in (
        ("views", V),
        ("fx (px)", float(res.K[0, 0])),
        ("fy (px)", float(res.K[1, 1])),
        ("cx (px, ours)", float(res.K[0, 2])),
        ("cy (px, ours)", float(res.K[1, 2])),
        ("RMS error (px)", float(res.rms)),
    ):
        print(
            f"{name:<22}{value:>14.4f}" if isinstance(value, float) else f"{name:<22}{value:>14d}"
        )
    print(f"distortion: {[round(float(x), 6) for x in res.distortion]}")
    print(
        f"wrote {out / 'calibration.yml'}, {out / 'metrics.json'},", out / "reprojection_errors.png"
    )
    return 0


def _write_yaml(path: Path, cam, extra: dict) -> None:
    from ..io.opencv_yaml import write_opencv_calibration  # io sits above geometry: import lazily

    write_opencv_calibration(path, cam, **extra)
