# Learnable intrinsics at full resolution: the full config (configs/barf_lego_full.yaml, lego at
# 200x200) with one shared focal length learned as a log-space residual, initialised 5% too
# long. The focal has its own Adam group (1e-3 -> 1e-4, ramping up over the first 20% of the
# run) and is frozen from the start of coarse-to-fine on (focal_end = 0.1): measured on these
# views, it drifts during coarse-to-fine (-1.3 to -1.4% on two of three seeds by iteration 3500
# with the plain schedule) and nothing pulls it back once the scene has formed
# (docs/barf.md, "Learnable intrinsics").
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
iterations: 14000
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
learn_focal: true
focal_init_error: 0.05
lr_focal: [0.001, 0.0001]
focal_warmup: 0.2
focal_end: 0.1
