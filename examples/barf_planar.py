"""BARF's planar image alignment: recover five sl(3) homographies and the image jointly.

Usage::

    python examples/barf_planar.py [key=value ...]    # e.g. seed=2 coarse_to_fine=null
"""

import sys
from pathlib import Path

from torchcam3d.refine.config import load_config
from torchcam3d.refine.planar import PlanarConfig, run_planar


def main(argv: list[str]) -> None:
    config_file = Path(__file__).resolve().parents[1] / "configs" / "barf_planar.yaml"
    cfg = load_config(PlanarConfig, config_file if config_file.is_file() else None, argv)
    metrics = run_planar(cfg, "runs/example_planar")
    print(f"warp error {metrics['initial_warp_error']:.4f} -> {metrics['warp_error']:.4f}, "
          f"patch PSNR {metrics['psnr']:.2f} dB, {metrics['seconds']:.0f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
