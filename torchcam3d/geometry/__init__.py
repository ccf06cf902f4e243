"""torchcam3d.geometry (under construction)."""
