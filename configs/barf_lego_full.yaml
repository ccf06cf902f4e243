# Full 3D refinement: lego at 200x200 (90 training views), BARF's se(3) perturbation (std 0.15),
# the default recipe (coarse-to-fine over grid levels [0.1, 0.5], view-dependent colour,
# pose learning-rate warm-up, empty-space skipping) with a fourth, 128^3 grid level, more rays
# and samples per iteration and a longer schedule (20000 iterations: 14000 ended at 0.104 deg).
# Fused Adam keeps the 8.4M-value grid cheap.
data: lego_200
noise: se3
noise_std: 0.15
field: grid
coarse_to_fine: [0.1, 0.5]
grid_resolutions: [16, 32, 64, 128]
grid_features: 4
grid_bounds: [-1.3, 1.3]
view_freqs: 4
threads: 1
iterations: 20000
rays_per_batch: 1024
num_samples: 128
near: 2.5
far: 5.5
lr_grid: [0.02, 0.002]
lr_scene: [0.005, 0.0005]
lr_pose: [0.005, 0.00005]
pose_warmup: 0.05
background_ray_weight: 0.1
fused_adam: true
