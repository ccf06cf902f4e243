# Learnable intrinsics: the default 3D refinement (configs/barf_lego.yaml) with one shared focal
# length learned as a log-space residual, initialised 5% too long. The focal has its own Adam
# group: a slower rate than the poses (1e-3 -> 1e-4) that ramps up over the first 20% of the run,
# so that it moves only once the scene has formed. (The opt-in focal_dolly key and a delayed
# focal start were tried and measured worse or not better on seed 0: docs/barf.md,
# "Learnable intrinsics".)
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
iterations: 8000
rays_per_batch: 512
num_samples: 96
near: 2.5
far: 5.5
lr_grid: [0.02, 0.002]
lr_scene: [0.005, 0.0005]
lr_pose: [0.005, 0.00005]
pose_warmup: 0.05
background_ray_weight: 0.1
learn_focal: true
focal_init_error: 0.05
lr_focal: [0.001, 0.0001]
focal_warmup: 0.2
