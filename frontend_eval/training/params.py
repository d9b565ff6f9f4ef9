"""Training parameters of the depth + outlier-mask network and of the semantic network (the ``training`` section)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TrainingParams"]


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
    mask_weight: float = 0.2  # cross-entropy of the mask toward all-ones, per scale; W < 1 only where sum_j e_j > this (SfMLearner's KITTI 0.2)
    smooth_weight: float = 1e-3  # edge-aware smoothness of mean-normalised inverse depth at scale 0, halved per scale
    ssim_weight: float = 0.0  # share of (1-SSIM)/2 in the photometric error, the rest L1 (0 = SfMLearner, 0.85 = monodepth2)
    translation_scale: float = 1.0  # PoseNet output -> translation multiplier (SfMLearner 0.01, too slow to learn; see PoseNet)
    rotation_scale: float = 0.01  # PoseNet output -> axis-angle multiplier (SfMLearner 0.01), rad
    flip: bool = True  # augment by mirroring windows left-right with probability 0.5 (cx mirrored too)
    seed: int = 0  # seeds the initial weights and the window order of every epoch
    sample_frame: int = -1  # frame drawn in the per-epoch sample PNG (-1 = the middle frame of the first sequence)

    def __post_init__(self) -> None:
        """Reject values the training loop cannot use, naming the key."""
        if not (math.isfinite(self.width) and self.width > 0):
            raise ValueError(f"training.width must be > 0, got {self.width!r}")
        if self.window < 2 or self.window % 2 == 0:
            raise ValueError(f"training.window must be an odd number >= 3 (target in the middle), got {self.window!r}")
        if self.window_stride < 1:
            raise ValueError(f"training.window_stride must be >= 1, got {self.window_stride!r}")
        if self.batch_size < 1:
            raise ValueError(f"training.batch_size must be >= 1, got {self.batch_size!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"training.learning_rate must be > 0, got {self.learning_rate!r}")
        if not 0 <= self.adam_beta1 < 1:
            raise ValueError(f"training.adam_beta1 must be in [0, 1), got {self.adam_beta1!r}")
        if self.epochs < 1:
            raise ValueError(f"training.epochs must be >= 1, got {self.epochs!r}")
        if self.steps_per_epoch < 0:
            raise ValueError(f"training.steps_per_epoch must be >= 0, got {self.steps_per_epoch!r}")
        for name in ("mask_weight", "smooth_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"training.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.ssim_weight <= 1:
            raise ValueError(f"training.ssim_weight must be in [0, 1], got {self.ssim_weight!r}")
        for name in ("translation_scale", "rotation_scale"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"training.{name} must be > 0, got {getattr(self, name)!r}")
