"""torchcam3d.render (under construction)."""
