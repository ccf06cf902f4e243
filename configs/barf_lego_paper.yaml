# BARF's own Blender protocol (options/barf_blender.yaml) at 100x100: the 8x256 MLP with
# L = 10 / 4, 128 samples on [2, 6], 1024 rays, 200k iterations, scene 5e-4 -> 1e-4 and poses
# 1e-3 -> 1e-5. About 10 s per iteration on 2 CPU cores: for GPUs.
data: lego_100
field: mlp
xyz_freqs: 10
view_freqs: 4
mlp_width: 256
mlp_depth: 8
coarse_to_fine: [0.1, 0.5]
iterations: 200000
rays_per_batch: 1024
num_samples: 128
lr_scene: [0.0005, 0.0001]
lr_pose: [0.001, 0.00001]
