# Fast planar alignment (BARF protocol: cat.jpg, five 180x180 patches, sl(3) warps
# h ~ N(0, 0.1^2) + translations (+-0.2, +-0.2), patch 0 fixed), CPU-fast method: the field is
# the dense leave-one-out mosaic of the patches, the warps take coarse-to-fine
# Levenberg-Marquardt steps on the Gaussian-blurred photometric residual (blur 24 -> 0.5 px
# over progress [0, 0.7], then full resolution; translation first, then scale, shear and the
# projective terms). See docs/planar.md.
field: mosaic
coarse_to_fine: [0.0, 0.7]
blur: [24.0, 0.5]
dof_blur: [12.0, 8.0, 4.0]
reference_ramp: [0.0, 0.0]
window_ramp: 8.0
damping: 1.0
iterations: 60
log_every: 5
threads: 1
