# Fast planar alignment (BARF protocol, CPU-friendly representation):
# five 180x180 patches of cat.jpg, sl(3) warps h ~ N(0, 0.1^2) + (+-0.2, +-0.2), patch 0 fixed.
# Multi-resolution 2D grids with the coarse-to-fine schedule over levels, random pixel batches.
# Known shortfall: this does not recover the warps (seed 0: 0.30 -> 0.39); see docs/barf.md.
field: grid
coarse_to_fine: [0.0, 0.4]
grid_resolutions: [8, 16, 32, 64, 128, 256, 512]
grid_features: 4
grid_hidden: 64
iterations: 2000
pixels_per_batch: 8192
lr_grid: [0.01, 0.001]
lr_field: [0.001, 0.0001]
lr_warp: [0.001, 0.0001]
