"""torchcam3d.viz (under construction)."""
