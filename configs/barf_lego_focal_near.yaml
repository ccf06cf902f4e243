# Learnable intrinsics from a focal 1% too long: the default 3D refinement
# (configs/barf_lego.yaml) with one shared focal length learned from a start 1% too long,
# coupled to the camera distances (focal_dolly: the focal parameter moves the cameras with it, a
# dolly zoom, so it follows only the perspective signal, and the per-camera corrections take the
# image size). Slow focal rate 2e-4 -> 2e-5, ramped up over the first 20% of the run. Measured
# (docs/barf.md, "Learnable intrinsics"): from 1% long the focal ends within 0.3% on seeds 0-3; from 1%
# short it does not (-0.57% and -1.12% on seeds 0 and 2), and from 5% long it does not either
# (configs/barf_lego_focal.yaml). The coupled focal, too, leans short at 100x100.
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
focal_init_error: 0.01
lr_focal: [0.0002, 0.00002]
focal_warmup: 0.2
focal_dolly: true
# the re-registration of outlying cameras sets the module's poses directly and is not
# combined with the dolly-zoom coupling
reregister_at: []
