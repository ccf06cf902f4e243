# The default lego config with a 4x shorter schedule (2000 iterations; the learning-rate
# decays and the coarse-to-fine range shrink with it): about one minute of training on an idle
# 2-core machine, for quick checks. The results in docs/barf.md ("2000 iterations") used it.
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
iterations: 2000
rays_per_batch: 512
num_samples: 96
near: 2.5
far: 5.5
lr_grid: [0.02, 0.002]
lr_scene: [0.005, 0.0005]
lr_pose: [0.005, 0.00005]
pose_warmup: 0.05
background_ray_weight: 0.1
