"""torchcam3d.optim (under construction)."""
