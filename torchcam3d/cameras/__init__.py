"""torchcam3d.cameras (under construction)."""
