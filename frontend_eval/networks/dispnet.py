"""DispNet encoder-decoder of SfMLearner (Zhou et al., CVPR 2017), with named multi-scale prediction heads.

Zhang & Leonard 2021, §III-B / §V: the depth network and the semantic network both have the DispNet architecture
(Mayer et al. 2016) as used by SfMLearner and vid2depth; the depth network's decoder predicts inverse depth
(disparity) and the outlier mask W(p) at the 4 finest scales, the semantic network predicts class logits.

Layout (channels at width 1.0, k = kernel size, every conv followed by ReLU except the prediction convs):

    encoder  conv1..conv7: stride-2 conv k + stride-1 conv k, k = 7, 5, 3, 3, 3, 3, 3,
             channels 32, 64, 128, 256, 512, 512, 512 (stage s is at 1/2^s resolution)
    decoder  upconv7..upconv1: 3x3 stride-2 transposed conv, channels 512, 512, 256, 128, 64, 32, 16,
             cropped to the skip's size (``crop_like``) and concatenated with the skip conv(s-1)
             (and, at iconv3..iconv1, the upsampled prediction of the fed-back head), then iconv: 3x3 conv
    heads    predict_<name><k> for k = 4..1 (1/8, 1/4, 1/2, 1/1 resolution): 3x3 conv on iconv<k>

With ``heads={"disp": 1}`` and ``width=1.0`` the parameter names and shapes are those of SfmLearner-Pytorch's
``DispNetS``; with the default ``{"disp": 1, "mask": 1}`` only the ``predict_mask*`` convs are added (the mask is
not fed back), so depth weights trained without a mask still load (the paper initialised from vid2depth weights).
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "DISP_ALPHA",
    "DISP_BETA",
    "DispNet",
    "N_SCALES",
    "check_input_size",
    "crop_like",
    "from_known_config",
    "init_xavier",
    "probs",
    "scaled_width",
]

ENCODER_CHANNELS = (32, 64, 128, 256, 512, 512, 512)
ENCODER_KERNELS = (7, 5, 3, 3, 3, 3, 3)
DECODER_CHANNELS = (512, 512, 256, 128, 64, 32, 16)
N_SCALES = 4  # predictions at 1/1, 1/2, 1/4, 1/8 resolution
DISP_ALPHA = 10.0  # SfMLearner's DISP_SCALING: disp = alpha * sigmoid(x) + beta
DISP_BETA = 0.01  # SfMLearner's MIN_DISP
MIN_CHANNELS = 4
DEFAULT_HEADS = {"disp": 1, "mask": 1}


def scaled_width(channels: int, width: float) -> int:
    """Channel count of a layer under the width multiplier: max(4, round(channels * width))."""
    return max(MIN_CHANNELS, int(round(channels * width)))


def init_xavier(module: nn.Module) -> None:
    """SfMLearner's init: xavier-uniform weights and zero biases for every (transposed) conv."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def crop_like(x: Tensor, ref: Tensor) -> Tensor:
    """x cropped to ref's (H, W) from the top-left (the extra row / column of an upconv is the last one)."""
    return x[:, :, : ref.shape[2], : ref.shape[3]]


def from_known_config(cls, d: dict[str, Any], known: set[str]):
    """``cls(**d)``, a network freshly built from its config; ValueError naming the keys of ``d`` not in ``known``."""
    unknown = set(d) - set(known)
    if unknown:
        raise ValueError(f"{cls.__name__}.from_config: unknown keys {sorted(unknown)}")
    return cls(**d)


def probs(logits: Tensor) -> Tensor:
    """Softmax class probabilities over the channel dimension of (B, C, H, W) logits."""
    return torch.softmax(logits, dim=1)


def _downsample_conv(c_in: int, c_out: int, k: int) -> nn.Sequential:
    """Encoder stage: stride-2 k x k conv + ReLU, then stride-1 k x k conv + ReLU."""
    p = (k - 1) // 2
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, k, stride=2, padding=p),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, k, padding=p),
        nn.ReLU(inplace=True),
    )


def _conv(c_in: int, c_out: int) -> nn.Sequential:
    """Decoder iconv: 3x3 conv + ReLU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.ReLU(inplace=True))


def _upconv(c_in: int, c_out: int) -> nn.Sequential:
    """Decoder upconv: 3x3 stride-2 transposed conv (exactly doubles H, W) + ReLU."""
    up = nn.ConvTranspose2d(c_in, c_out, 3, stride=2, padding=1, output_padding=1)
    return nn.Sequential(up, nn.ReLU(inplace=True))


def _predict(c_in: int, c_out: int) -> nn.Sequential:
    """Prediction conv: 3x3, no activation (the head's activation is applied in DispNet.activate)."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1))


def _upsample2(x: Tensor, ref: Tensor) -> Tensor:
    """Bilinear x2 upsampling (align_corners=False, as SfMLearner) cropped to ref's size."""
    return crop_like(F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False), ref)


def check_input_size(x: Tensor, channels: int = 3) -> None:
    """Raise ValueError unless x is (B, channels, H, W) with H, W positive multiples of 2^(N_SCALES-1) = 8."""
    if x.dim() != 4 or x.shape[1] != channels:
        raise ValueError(f"DispNet: expected a (B, {channels}, H, W) image batch, got shape {tuple(x.shape)}")
    h, w = int(x.shape[2]), int(x.shape[3])
    m = 2 ** (N_SCALES - 1)
    if h < 1 or w < 1 or h % m or w % m:
        raise ValueError(f"DispNet: input size {h}x{w} (HxW) is not a positive multiple of {m} in both dims")


def _check_heads(heads: dict[str, int]) -> dict[str, int]:
    """Validated copy of a head-name -> channels mapping."""
    if not heads:
        raise ValueError("DispNet: heads must name at least one head")
    out: dict[str, int] = {}
    for name, c in heads.items():
        if not (isinstance(name, str) and name.isidentifier()):
            raise ValueError(f"DispNet: head name {name!r} is not an identifier")
        if isinstance(c, bool) or not isinstance(c, int) or c < 1:
            raise ValueError(f"DispNet: head {name!r} needs a positive int channel count, got {c!r}")
        out[name] = c
    return out


class DispNet(nn.Module):
    """SfMLearner's DispNet with named heads; forward maps (B,3,H,W) images in [0,1] to per-head predictions.

    Head activations (by name): ``disp``: alpha * sigmoid + beta, inverse depth in (beta, alpha + beta) =
    (0.01, 10.01) with SfMLearner's constants (closed in float32, where sigmoid saturates for |z| > ~17); ``mask``:
    sigmoid, the outlier mask = expected inlier probability W(p) in [0, 1]; any other name (e.g. ``logits`` of the
    semantic network): raw, use ``probs`` for softmax.
    The ``feedback`` head (default: the first head) is upsampled and concatenated into iconv3..iconv1 as
    SfMLearner does with disp; the other heads are side outputs.

    Input normalisation: x -> 2x - 1 (SfMLearner's Normalize(mean=0.5, std=0.5), vid2depth's image * 2 - 1).
    H and W must be positive multiples of 8 = 2^(N_SCALES-1) so every scale s is exactly (H/2^s, W/2^s); the
    7 stride-2 stages round up (ceil) and the upconvs are cropped back, so e.g. 128x416 and 240x320 both work.

    Returns in training mode {head: [4 tensors (B, c, H/2^s, W/2^s), s = 0..3, finest first]};
    in eval mode {head: (B, c, H, W)}.
    """

    def __init__(
        self,
        width: float = 1.0,
        heads: dict[str, int] | None = None,
        *,
        alpha: float = DISP_ALPHA,
        beta: float = DISP_BETA,
        feedback: str | None = None,
        in_channels: int = 3,
    ) -> None:
        super().__init__()
        width = float(width)
        if not (math.isfinite(width) and width > 0):
            raise ValueError(f"DispNet: width must be a positive finite number, got {width!r}")
        self.width = width
        self.heads = _check_heads(dict(DEFAULT_HEADS) if heads is None else dict(heads))
        self.feedback = next(iter(self.heads)) if feedback is None else feedback
        if self.feedback not in self.heads:
            raise ValueError(f"DispNet: feedback head {self.feedback!r} is not one of {list(self.heads)}")
        self.alpha, self.beta = float(alpha), float(beta)
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"DispNet: in_channels must be a positive integer, got {in_channels!r}")
        self.in_channels = in_channels

        enc = [scaled_width(c, width) for c in ENCODER_CHANNELS]
        dec = [scaled_width(c, width) for c in DECODER_CHANNELS]
        fb = self.heads[self.feedback]
        c_in = in_channels
        for s, (c, k) in enumerate(zip(enc, ENCODER_KERNELS), start=1):
            self.add_module(f"conv{s}", _downsample_conv(c_in, c, k))
            c_in = c
        # upconv{s} / iconv{s} for s = 7..1; decoder index i = 7 - s
        skip = [enc[5], enc[4], enc[3], enc[2], enc[1], enc[0], 0]
        extra = [0, 0, 0, 0, fb, fb, fb]
        for i, s in enumerate(range(7, 0, -1)):
            self.add_module(f"upconv{s}", _upconv(c_in, dec[i]))
            self.add_module(f"iconv{s}", _conv(dec[i] + skip[i] + extra[i], dec[i]))
            c_in = dec[i]
        for name, c in self.heads.items():
            for k in range(N_SCALES, 0, -1):
                self.add_module(f"predict_{name}{k}", _predict(dec[7 - k], c))
        init_xavier(self)

    # -- configuration -------------------------------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """JSON-able constructor arguments: width, heads, alpha, beta, feedback (and in_channels when not 3, so the
        configs of RGB networks stay what they were)."""
        out = {
            "width": self.width,
            "heads": dict(self.heads),
            "alpha": self.alpha,
            "beta": self.beta,
            "feedback": self.feedback,
        }
        if self.in_channels != 3:
            out["in_channels"] = self.in_channels
        return out

    def to_dict(self) -> dict[str, Any]:
        """Same as ``config``."""
        return self.config

    @classmethod
    def from_config(cls, d: dict[str, Any]) -> DispNet:
        """A freshly initialised DispNet with the architecture described by ``config``."""
        return from_known_config(cls, d, {"width", "heads", "alpha", "beta", "feedback", "in_channels"})

    # -- forward ----------------------------------------------------------------------------------------------------
    def activate(self, name: str, x: Tensor) -> Tensor:
        """Head activation: disp -> alpha*sigmoid+beta, mask -> sigmoid, anything else -> identity."""
        if name == "disp":
            return self.alpha * torch.sigmoid(x) + self.beta
        if name == "mask":
            return torch.sigmoid(x)
        return x

    def _predict_all(self, k: int, feat: Tensor) -> dict[str, Tensor]:
        """Every head's activated prediction predict_<name><k>(feat)."""
        return {name: self.activate(name, getattr(self, f"predict_{name}{k}")(feat)) for name in self.heads}

    def forward(self, x: Tensor) -> dict[str, Any]:
        """Per-head predictions: training {head: [4 scales, finest first]}, eval {head: (B, c, H, W)}."""
        if not torch.jit.is_tracing():  # checked in Python; a trace keeps its sizes symbolic
            check_input_size(x, self.in_channels)
        x = 2.0 * x - 1.0
        skips = [x]
        for s in range(1, 8):
            skips.append(getattr(self, f"conv{s}")(skips[-1]))
        feat = skips[7]
        preds: list[dict[str, Tensor]] = []  # coarsest first
        for s in range(7, 0, -1):
            ref = skips[s - 1]
            parts = [crop_like(getattr(self, f"upconv{s}")(feat), ref)]
            if s > 1:
                parts.append(ref)
            if s <= N_SCALES - 1:
                parts.append(_upsample2(preds[-1][self.feedback], ref))
            feat = getattr(self, f"iconv{s}")(torch.cat(parts, dim=1))
            if s <= N_SCALES:
                preds.append(self._predict_all(s, feat))
        if self.training:
            return {name: [p[name] for p in reversed(preds)] for name in self.heads}
        return dict(preds[-1])
