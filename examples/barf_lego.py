"""Joint pose + scene refinement of the bundled lego views (BARF on a CPU).

Usage::

    python examples/barf_lego.py [key=value ...]      # e.g. seed=1 iterations=500

Perturbs the 90 training cameras with BARF's se(3) noise, optimises a multi-resolution grid
field and the camera corrections jointly (coarse-to-fine over the grid levels), then prints the
Sim(3)-aligned pose errors and the held-out PSNR.
"""

import sys
from pathlib import Path

from torchcam3d.refine import RefineConfig, load_config, run_refinement


def main(argv: list[str]) -> None:
    config_file = Path(__file__).resolve().parents[1] / "configs" / "barf_lego.yaml"
    cfg = load_config(RefineConfig, config_file if config_file.is_file() else None, argv)
    metrics = run_refinement(cfg, "runs/example_lego").metrics
    print(f"rotation error {metrics['initial_rotation_error_deg']:.2f} -> "
          f"{metrics['rotation_error_deg']:.3f} deg, translation "
          f"{metrics['initial_translation_error_x100']:.2f} -> "
          f"{metrics['translation_error_x100']:.3f} (x100)")
    if "psnr_heldout" in metrics:
        print(f"held-out PSNR {metrics['psnr_heldout']:.2f} dB")


if __name__ == "__main__":
    main(sys.argv[1:])
