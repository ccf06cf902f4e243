# Paper-faithful planar alignment (BARF sec. 4.1): MLP 34 -> 256x4 -> 3 with L = 8,
# coarse-to-fine [0, 0.4], Adam 1e-3 for the network and the warps, 5000 full-batch steps.
# Cost: 3.8 CPU s per step on one thread (measured over 2 steps), about 5 CPU hours in all.
field: mlp
num_freqs: 8
mlp_width: 256
mlp_depth: 4
coarse_to_fine: [0.0, 0.4]
iterations: 5000
pixels_per_batch: 0
lr_field: [0.001, 0.001]
lr_warp: [0.001, 0.001]
