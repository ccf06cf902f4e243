# BARF's real-world experiment on the LLFF fern scene: 20 handheld photos (bundled at 1/8 and
# 1/16 resolution) with COLMAP's poses as the reference. Every training camera starts at the
# identity pose (no synthetic noise); the last 10 % of the views (2) are held out; the world is
# scaled as BARF scales LLFF scenes (0.75 x the smallest near bound = 1), so translation errors
# (x100, after Sim(3) alignment over the training cameras) compare with BARF's table.
# Forward-facing: samples uniform in disparity from depth 1 to infinity, the feature grids in
# the NDC of the identity camera; view-independent colour (view-dependent colour lets the scene
# absorb pose error on this scene); a total-variation penalty on the grids (grid_tv: without it
# floaters that explain single views hold the cameras in a wrong solution), the pose residuals'
# rotation about a point at the scene's depth (pose_pivot) and the rig's common pose mode
# removed from every step (centre_pose_gradient); 20000 iterations at 1/16 resolution
# (252x189), under 30 minutes on a 2-core CPU. docs/barf.md has the numbers, which do not
# reach BARF's.
data: llff_fern
factor: 16
holdout_last: 0.1
rescale: near_bound
background: 0.0
init_poses: identity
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
