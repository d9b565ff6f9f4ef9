"""The CNNs of the front-end (Zhang & Leonard 2021, §III-B): SfMLearner's DispNet for inverse depth + outlier mask
(and, with a ``logits`` head, the semantic network) and SfMLearner's pose network, used only in training."""

from .dispnet import DISP_ALPHA, DISP_BETA, N_SCALES, DispNet, crop_like, init_xavier, probs, scaled_width
from .posenet import POSE_SCALING, PoseNet, pose_vec_to_mat, stack_window

__all__ = [
    "DISP_ALPHA",
    "DISP_BETA",
    "N_SCALES",
    "POSE_SCALING",
    "DispNet",
    "PoseNet",
    "crop_like",
    "init_xavier",
    "pose_vec_to_mat",
    "probs",
    "scaled_width",
    "stack_window",
]
