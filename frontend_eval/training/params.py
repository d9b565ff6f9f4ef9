"""Training parameters of the depth + outlier-mask network and of the semantic network (the ``training`` section)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..validation import check_rules

__all__ = ["TrainingParams"]


def _positive(v) -> bool:
    """Finite and > 0."""
    return math.isfinite(v) and v > 0


#: How the depth network learns: from view synthesis (the paper's self-supervision) or from per-frame inverse-depth
#: labels (synthetic ground truth, or pseudo-labels such as the shared MVS priors).
SUPERVISIONS = ("photometric", "labels")
#: The depth network's architecture: SfMLearner's DispNet (from scratch, ``width``) or the ESPNet-encoder network
#: started from ESPNet's Cityscapes weights (``networks/espdepth.py``).
BACKBONES = ("dispnet", "espnet-cityscapes")


# TrainingParams' checks, (field, rejects(value), what it must be) in the order they run
_RULES = (
    ("width", lambda v: not _positive(v), "> 0"),
    ("window", lambda v: v < 2 or v % 2 == 0, "an odd number >= 3 (target in the middle)"),
    ("window_stride", lambda v: v < 1, ">= 1"),
    ("batch_size", lambda v: v < 1, ">= 1"),
    ("learning_rate", lambda v: not v > 0, "> 0"),
    ("adam_beta1", lambda v: not 0 <= v < 1, "in [0, 1)"),
    ("epochs", lambda v: v < 1, ">= 1"),
    ("steps_per_epoch", lambda v: v < 0, ">= 0"),
    ("mask_weight", lambda v: not v >= 0, ">= 0"),
    ("smooth_weight", lambda v: not v >= 0, ">= 0"),
    ("ssim_weight", lambda v: not 0 <= v <= 1, "in [0, 1]"),
    ("translation_scale", lambda v: not _positive(v), "> 0"),
    ("rotation_scale", lambda v: not _positive(v), "> 0"),
    ("supervision", lambda v: v not in SUPERVISIONS, "one of: " + ", ".join(SUPERVISIONS)),
    ("silog_lambda", lambda v: not 0 <= v <= 1, "in [0, 1]"),
    ("unconfident_weight", lambda v: not 0 <= v <= 1, "in [0, 1]"),
    ("mask_error_scale", lambda v: not _positive(v), "> 0"),
    ("augment", lambda v: not 0 <= v <= 1, "in [0, 1]"),
    ("backbone", lambda v: v not in BACKBONES, "one of: " + ", ".join(BACKBONES)),
    ("pretrained_lr_scale", lambda v: not (math.isfinite(v) and 0 <= v <= 1), "in [0, 1]"),
    ("workers", lambda v: isinstance(v, bool) or not isinstance(v, int) or v < 0, "an integer >= 0"),
    ("amp", lambda v: not isinstance(v, bool), "true or false"),
    ("min_reprojection", lambda v: not isinstance(v, bool), "true or false"),
    ("automask", lambda v: not isinstance(v, bool), "true or false"),
    ("geometry_consistency", lambda v: not (math.isfinite(v) and v >= 0), ">= 0"),
    ("self_discovered_mask", lambda v: not isinstance(v, bool), "true or false"),
    ("pose_warmup_steps", lambda v: isinstance(v, bool) or not isinstance(v, int) or v < 0, "an integer >= 0"),
)


@dataclass(frozen=True)
class TrainingParams:
    """How `frontend-eval train` trains (the networks run at the dataset's working resolution)."""

    width: float = 1.0  # DispNet / PoseNet channel multiplier (1.0 = SfMLearner's DispNetS; 0.125-0.25 trains on a CPU)
    window: int = 3  # frames per training window: the centre one is the target, the others its sources (odd), frames
    window_stride: int = 1  # frames between the frames of a window (1 = consecutive), frames
    batch_size: int = 4  # windows (depth) or labelled frames (semantic) per optimiser step, count
    learning_rate: float = 2e-4  # Adam step size (SfMLearner: 2e-4)
    adam_beta1: float = 0.9  # Adam beta1 (SfMLearner: 0.9)
    epochs: int = 10  # passes over the windows (the CLI's --epochs overrides), count
    steps_per_epoch: int = 0  # optimiser steps per epoch (0 = one pass over all windows / labelled frames), count
    mask_weight: float = 0.2  # cross-entropy of the mask toward all-ones, per scale; W < 1 only where sum_j e_j > this
    #                           (SfMLearner's KITTI 0.2)
    smooth_weight: float = 1e-3  # edge-aware smoothness of mean-normalised inverse depth at scale 0, halved per scale
    ssim_weight: float = 0.0  # share of (1-SSIM)/2 in the photometric error, the rest L1 (0 = SfMLearner,
    #                           0.85 = monodepth2)
    min_reprojection: bool = False  # photometric: per pixel the smallest error over the sources instead of their sum
    #                                 (monodepth2's minimum reprojection: a pixel occluded in one source is not
    #                                 blamed for it)
    automask: bool = False  # photometric, with min_reprojection: leave out the pixels no warp explains better than
    #                         no motion (monodepth2's auto-masking: a car moving with the camera, a still camera)
    geometry_consistency: float = 0.0  # photometric: weight of SC-SfMLearner's depth-consistency loss between the
    #                                    target's depth and each source's own prediction (Bian et al. 2019: 0.5;
    #                                    keeps the scale of the depth the same from frame to frame; 0 = off)
    self_discovered_mask: bool = False  # photometric: weight each source's photometric error by 1 - its depth
    #                                     inconsistency (SC-SfMLearner's self-discovered mask: moving objects,
    #                                     occlusions)
    pose_warmup_steps: int = 0  # photometric: the first this many optimiser steps train the PoseNet only, the depth
    #                             network held fixed (a fresh PoseNet on a depth network started with --init: its
    #                             first random poses would otherwise pull the depth along), steps
    translation_scale: float = 1.0  # PoseNet output -> translation multiplier (SfMLearner 0.01, too slow to learn;
    #                                 see PoseNet)
    rotation_scale: float = 0.01  # PoseNet output -> axis-angle multiplier (SfMLearner 0.01), rad
    flip: bool = True  # augment by mirroring windows left-right with probability 0.5 (cx mirrored too)
    seed: int = 0  # seeds the initial weights and the window order of every epoch
    supervision: str = "photometric"  # photometric (view synthesis, Zhang & Leonard §III-B) or labels (per-frame
    #                                   inverse-depth labels: `train --labels`)
    silog_lambda: float = 0.85  # labels: scale-invariant share of the log error (Eigen et al. 2014; 0 = log L2,
    #                             1 = fully scale-invariant)
    unconfident_weight: float = 0.2  # labels: weight of label pixels with confidence <= 0.5 (interpolated fill)
    mask_error_scale: float = 0.15  # labels: the mask learns W* = exp(-|log-depth error| / this), log units (~16 %)
    augment: float = 0.0  # photometric augmentation strength (gain, gamma, noise, blur; 0 = off, 1 = full ranges)
    backbone: str = "dispnet"  # the depth network: dispnet (from scratch at ``width``) or espnet-cityscapes
    #                            (ESPNet's Cityscapes encoder + a depth/mask decoder; ``width`` is then unused)
    pretrained_lr_scale: float = 0.2  # espnet-cityscapes: the pretrained encoder's learning rate, x learning_rate
    #                                   (0 = frozen encoder)
    sample_frame: int = -1  # frame drawn in the per-epoch sample PNG (-1 = the middle frame of the first sequence)
    workers: int = 0  # DataLoader worker processes building the batches (0 = in the training process); results do
    #                   not depend on it, count
    amp: bool = True  # mixed precision on CUDA: bfloat16 autocast where the GPU has it (float32's exponent range,
    #                   so no loss scaling), else float16 + GradScaler; losses in float32. Ignored on the CPU
    #                   (float32, runs bit for bit reproducible)

    def __post_init__(self) -> None:
        """Reject values the training loop cannot use, naming the key."""
        check_rules(self, _RULES, "training.{name} must be {rule}, got {value!r}")
        if self.automask and not self.min_reprojection:
            raise ValueError("training.automask needs training.min_reprojection: true (the auto-mask compares the "
                             "smallest reprojection error with the smallest error of no motion)")

