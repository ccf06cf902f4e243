"""torchcam3d.scene (under construction)."""
