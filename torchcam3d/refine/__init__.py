"""torchcam3d.refine (under construction)."""
