"""SfMLearner's pose network (the pose branch of PoseExpNet, Zhou et al. CVPR 2017), used only in training.

Zhang & Leonard 2021, §III-B: the outlier mask is predicted by the depth network from a single image, so the pose
network has no explainability decoder. Input: the target frame and N source frames stacked on channels; output:
for each source, the 6-DoF relative pose (t, w) of T_{target->source} (X_s = R(w) X_t + t, the R, t of paper
eq. 3 from I to I'), scaled by 0.01 as SfMLearner (``translation_scale`` / ``rotation_scale`` change that: Adam moves
the last layer's output by about the learning rate per step, so with 0.01 a translation of ~1 m per frame at the
depth scale the network starts from takes thousands of steps to reach; ``frontend-eval train`` uses a larger one).

Layout (channels at width 1.0): 7 stride-2 conv + ReLU, kernels 7, 5, 3, 3, 3, 3, 3, channels
16, 32, 64, 128, 256, 256, 256, then a 1x1 conv to 6N channels (pose_pred) and global average pooling.
Parameter names match SfmLearner-Pytorch's ``PoseExpNet(output_exp=False)``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from ..geometry import so3_exp
from .dispnet import from_known_config, init_xavier, scaled_width

__all__ = ["POSE_SCALING", "PoseNet", "pose_vec_to_mat", "stack_window"]

ENCODER_CHANNELS = (16, 32, 64, 128, 256, 256, 256)
ENCODER_KERNELS = (7, 5, 3, 3, 3, 3, 3)
POSE_SCALING = 0.01


def _conv(c_in: int, c_out: int, k: int) -> nn.Sequential:
    """Pose encoder stage: stride-2 k x k conv + ReLU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=2, padding=(k - 1) // 2), nn.ReLU(inplace=True))


def stack_window(target: Tensor, sources: list[Tensor] | tuple[Tensor, ...]) -> Tensor:
    """The pose network input: target (B,3,H,W) and N sources concatenated on channels -> (B, 3(1+N), H, W)."""
    return torch.cat([target, *sources], dim=1)


def pose_vec_to_mat(vec: Tensor) -> Tensor:
    """T = [[R, t], [0, 1]], R = exp([w]x) = I + sin θ/θ [w]x + (1-cos θ)/θ² [w]x², θ = |w|: (..,6) -> (..,4,4)."""
    if vec.shape[-1:] != (6,):
        raise ValueError(f"pose_vec_to_mat: expected shape (..., 6), got {tuple(vec.shape)}")
    t, w = vec[..., :3], vec[..., 3:]
    R = so3_exp(w)
    top = torch.cat([R, t[..., :, None]], dim=-1)
    bottom = torch.zeros(*vec.shape[:-1], 1, 4, dtype=vec.dtype, device=vec.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


class PoseNet(nn.Module):
    """SfMLearner's pose CNN: (B, 3(1+N), H, W) images in [0,1] -> (B, N, 6) poses (t, w axis-angle), x 0.01.

    Input normalisation: x -> 2x - 1, as DispNet. Any H, W >= 1 works (the stride-2 convs round up and the
    prediction is globally averaged).
    """

    def __init__(self, n_sources: int = 2, width: float = 1.0, translation_scale: float = POSE_SCALING,
                 rotation_scale: float = POSE_SCALING) -> None:
        super().__init__()
        if isinstance(n_sources, bool) or not isinstance(n_sources, int) or n_sources < 1:
            raise ValueError(f"PoseNet: n_sources must be a positive int, got {n_sources!r}")
        width = float(width)
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"PoseNet: width must be a positive finite number, got {width!r}")
        self.n_sources, self.width = n_sources, width
        self.translation_scale, self.rotation_scale = float(translation_scale), float(rotation_scale)
        for name in ("translation_scale", "rotation_scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PoseNet: {name} must be a positive finite number, got {v!r}")
        c_in = 3 * (1 + n_sources)
        for s, (c, k) in enumerate(zip(ENCODER_CHANNELS, ENCODER_KERNELS), start=1):
            c = scaled_width(c, width)
            self.add_module(f"conv{s}", _conv(c_in, c, k))
            c_in = c
        self.pose_pred = nn.Conv2d(c_in, 6 * n_sources, kernel_size=1)
        init_xavier(self)

    @property
    def config(self) -> dict[str, Any]:
        """JSON-able constructor arguments: n_sources, width, translation_scale, rotation_scale."""
        return {"n_sources": self.n_sources, "width": self.width, "translation_scale": self.translation_scale,
                "rotation_scale": self.rotation_scale}

    def to_dict(self) -> dict[str, Any]:
        """Same as ``config``."""
        return self.config

    @classmethod
    def from_config(cls, d: dict[str, Any]) -> PoseNet:
        """A freshly initialised PoseNet with the architecture described by ``config``."""
        return from_known_config(cls, d, {"n_sources", "width", "translation_scale", "rotation_scale"})

    def forward(self, x: Tensor) -> Tensor:
        """Relative poses T_{target->source_i} as (B, N, 6) = (tx, ty, tz, wx, wy, wz): the raw prediction times
        translation_scale (t) and rotation_scale (w), both 0.01 by default as SfMLearner."""
        c = 3 * (1 + self.n_sources)
        if not torch.jit.is_tracing() and (x.dim() != 4 or x.shape[1] != c):
            raise ValueError(
                f"PoseNet: expected (B, {c}, H, W) = target + {self.n_sources} sources, got shape {tuple(x.shape)}"
            )
        f = 2.0 * x - 1.0
        for s in range(1, 8):
            f = getattr(self, f"conv{s}")(f)
        pose = self.pose_pred(f).mean(dim=(2, 3))
        pose = pose.view(pose.shape[0], self.n_sources, 6)
        return torch.cat([self.translation_scale * pose[..., :3], self.rotation_scale * pose[..., 3:]], dim=-1)
