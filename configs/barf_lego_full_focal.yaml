# Learnable intrinsics at full resolution: the full config's scene and poses (lego at 200x200,
# 14000 iterations; configs/barf_lego_full.yaml now runs 20000) with one shared focal length
# learned as a log-space residual, initialised 5% too long. The focal has its own Adam group:
# a ramp over the first 5% of the run, then a decay from 1e-3 to 1e-5 that ends where the
# focal is frozen, at the start of coarse-to-fine (focal_end = 0.1, focal_anneal). Measured on
# these views: the focal drifts during coarse-to-fine and nothing pulls it back once the scene
# has formed, and at a constant rate it wanders by +-0.3-0.5% before coarse-to-fine (an earlier
# version of this file, lr_focal [1e-3, 1e-4] over the whole run with a 20% ramp,
# froze seed 3 at +1.07%). docs/barf.md, "Learnable intrinsics at 200x200".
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
lr_focal: [0.001, 0.00001]
focal_warmup: 0.05
focal_end: 0.1
focal_anneal: true
