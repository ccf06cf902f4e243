# Default 3D refinement (the README demo; 12000 iterations): lego at 100x100, 90 training views,
# BARF's se(3) perturbation (std 0.15), multi-resolution feature grids with coarse-to-fine
# over levels [0.1, 0.5], view-dependent colour (4 bands, as BARF), 96 stratified samples per
# ray, pose learning rate ramped up over the first 5% of the run, empty-space skipping, white
# background. = the RefineConfig defaults.
data: lego_100
noise: se3
noise_std: 0.15
field: grid
coarse_to_fine: [0.1, 0.5]
grid_resolutions: [16, 32, 64]
grid_features: 4
grid_bounds: [-1.3, 1.3]
view_freqs: 4
threads: 1
iterations: 12000
rays_per_batch: 512
num_samples: 96
near: 2.5
far: 5.5
lr_grid: [0.02, 0.002]
lr_scene: [0.005, 0.0005]
lr_pose: [0.005, 0.00005]
pose_warmup: 0.05
background_ray_weight: 0.1
