# Cleaning up a real capture's poses: the LLFF fern scene (configs/barf_fern.yaml) with the
# training cameras starting at COLMAP's poses perturbed by BARF's se(3) noise (std 0.15 per
# component, in the scene scale of barf_fern.yaml) instead of at the identity. The scene and
# pose keys are those of barf_fern.yaml.
data: llff_fern
factor: 16
holdout_last: 0.1
rescale: near_bound
background: 0.0
init_poses: perturb
noise: se3
noise_std: 0.15
field: grid
forward_facing: true
pose_pivot: [0.0, 0.0, 2.0]
near: 1.0
far: .inf
coarse_to_fine: [0.1, 0.5]
grid_resolutions: [16, 32, 64]
grid_features: 4
grid_bounds: [-1.3, 1.3]
grid_tv: 0.1
view_freqs: null
threads: 1
iterations: 20000
rays_per_batch: 512
num_samples: 64
lr_grid: [0.02, 0.002]
lr_scene: [0.005, 0.0005]
lr_pose: [0.01, 0.0001]
pose_warmup: 0.05
centre_pose_gradient: true
background_ray_weight: 1.0
reregister_at: []
occupancy_every: 0
