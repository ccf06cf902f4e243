"""Joint pose + scene refinement (BARF): perturbations, optimiser, alignment, metrics, experiments.

The experiment modules (``multiview``, ``planar``, ``splat``) are imported on demand;
``distributed`` holds the data-parallel helpers.
"""

from .config import ConfigError, config_to_dict, load_config, replace_config
from .driver import RefinementResult, run_refinement
from .joint import (
    JointOptimizer,
    NonFiniteLossError,
    OptimConfig,
    current_poses,
    focal_lr,
    pose_lr,
    refinement_cameras,
)
from .metrics import (
    Sim3,
    align_cameras,
    apply_sim3_to_cameras,
    common_rotation,
    pose_errors,
    psnr,
    rotation_error_deg,
    ssim,
    translation_error,
    umeyama_sim3,
)
from .perturb import perturb_rotation_translation, perturb_se3
from .schema import (
    DataConfig,
    EvalConfig,
    FieldConfig,
    GaussianConfig,
    ProtocolConfig,
    RefineConfig,
    RunConfig,
    SplatConfig,
    SplatTrainConfig,
    TrainConfig,
)

__all__ = [
    "ConfigError",
    "load_config",
    "run_refinement",
    "RefinementResult",
    "replace_config",
    "config_to_dict",
    "JointOptimizer",
    "NonFiniteLossError",
    "refinement_cameras",
    "current_poses",
    "OptimConfig",
    "pose_lr",
    "focal_lr",
    "Sim3",
    "umeyama_sim3",
    "align_cameras",
    "apply_sim3_to_cameras",
    "pose_errors",
    "common_rotation",
    "rotation_error_deg",
    "translation_error",
    "psnr",
    "ssim",
    "ProtocolConfig",
    "DataConfig",
    "EvalConfig",
    "FieldConfig",
    "GaussianConfig",
    "RefineConfig",
    "RunConfig",
    "SplatConfig",
    "SplatTrainConfig",
    "TrainConfig",
    "perturb_se3",
    "perturb_rotation_translation",
]
