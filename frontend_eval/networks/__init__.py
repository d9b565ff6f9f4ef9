"""The CNNs of the front-end (Zhang & Leonard 2021, §III-B): SfMLearner's DispNet for inverse depth + outlier mask
(and, with a ``logits`` head, the semantic network) and SfMLearner's pose network, used only in training; ESPNet
(Mehta et al. 2018) with the authors' Cityscapes weights for semantic labels."""

from .dispnet import DISP_ALPHA, DISP_BETA, N_SCALES, DispNet, crop_like, init_xavier, probs, scaled_width
from .espnet import CITYSCAPES_CLASSES, ESPNet, espnet_input, load_espnet_cityscapes
from .posenet import POSE_SCALING, PoseNet, pose_vec_to_mat, stack_window

__all__ = [
    "CITYSCAPES_CLASSES",
    "DISP_ALPHA",
    "DISP_BETA",
    "N_SCALES",
    "POSE_SCALING",
    "DispNet",
    "ESPNet",
    "PoseNet",
    "crop_like",
    "espnet_input",
    "init_xavier",
    "load_espnet_cityscapes",
    "pose_vec_to_mat",
    "probs",
    "scaled_width",
    "stack_window",
]
