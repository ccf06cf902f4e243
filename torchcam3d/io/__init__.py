"""torchcam3d.io (under construction)."""
