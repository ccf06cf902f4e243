# Splatting variant of the 3D refinement (torchcam3d splat): lego at 100x100, 90 training
# views, BARF's se(3) perturbation (std 0.15). The scene is a Gaussian cloud initialised from
# the visual hull of the training masks seen by the *perturbed* cameras, rendered by EWA
# splatting; coarse-to-fine over an image pyramid (1/4, 1/2, full resolution) while the cloud
# grows by splitting (1000 -> 2000 -> 4000 Gaussians).
data: lego_100
noise: se3
noise_std: 0.15
init: hull
num_gaussians: 1000
split_progress: [0.15, 0.4]
hull_resolution: 48
hull_fraction: 0.8
init_scale: 0.06
iterations: 2500
pyramid: [4, 2, 1]
pyramid_progress: [0.15, 0.4]
views_per_step: [24, 8, 4]
lr_pose: [0.01, 0.0001]
pose_warmup: 0.05
checkpoint_every: 100
log_every: 50
threads: 1
