# Full 3D refinement: lego at 200x200 with a finer grid and more iterations.
data: lego_200
noise: se3
noise_std: 0.15
field: grid
coarse_to_fine: [0.1, 0.5]
grid_resolutions: [16, 32, 64, 128]
grid_features: 4
iterations: 10000
rays_per_batch: 2048
num_samples: 96
near: 2.0
far: 6.0
lr_grid: [0.02, 0.001]
lr_scene: [0.005, 0.0005]
lr_pose: [0.003, 0.00001]
