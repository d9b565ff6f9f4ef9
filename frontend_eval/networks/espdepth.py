"""A depth + outlier-mask network on ESPNet's Cityscapes-trained encoder (``training.backbone: espnet-cityscapes``).

The encoder is ESPNet-C (Mehta et al., ECCV 2018; :class:`~.espnet.ESPNetEncoder`), initialised from the authors'
Cityscapes weights shipped in the package, so the depth network starts from features learned on 2975 real street
images instead of from nothing (what ImageNet pretraining does for Monodepth2). The decoder is DispNet-like: at each
of the encoder's scales (H/8, H/4, H/2) and at full resolution, a 3x3 conv + ELU on the upsampled coarser decoder
features joined with the encoder's skip features there (input reinforcement included), and a 3x3 prediction conv
per head. Heads and activations are DispNet's: ``disp`` = alpha * sigmoid + beta (inverse depth, 1/m), ``mask`` =
sigmoid (the outlier mask W(p)).

Layout (channels; spatial size)::

    encoder  l1 (16, H/2), b1 = [l1, image/2] (19, H/2), b2 (131, H/4), b3 (256, H/8)      ESPNet-C, pretrained
    decoder  dec3 = conv(b3) -> 128                                                       H/8   predict_*4
             dec2 = conv([up(dec3), b2]) -> 64                                             H/4   predict_*3
             dec1 = conv([up(dec2), b1, l1]) -> 32                                         H/2   predict_*2
             dec0 = conv([up(dec1), image]) -> 16                                          H     predict_*1

The encoder's batch norms keep their Cityscapes statistics (they stay in eval mode while training: batches of 4
frames are too few to re-estimate them). Input: (B, 3, H, W) RGB in [0, 1] (gray frames as three equal channels),
converted here to ESPNet's normalised BGR; H and W multiples of 8. The forward contract is DispNet's: training
{head: [4 scales, finest first]}, eval {head: (B, c, H, W)}.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import DataError
from .dispnet import DISP_ALPHA, DISP_BETA, N_SCALES, check_input_size, from_known_config
from .espnet import ESPNET_MEAN_BGR, ESPNET_STD_BGR, ESPNetEncoder

__all__ = ["BACKBONE", "ESPDepthNet"]

BACKBONE = "espnet-cityscapes"  # the architecture entry's ``backbone`` value
DECODER_CHANNELS = (128, 64, 32, 16)  # dec3, dec2, dec1, dec0
SKIP_CHANNELS = (256, 131, 19 + 16, 3)  # b3; b2; b1 + l1; the image


def _conv(c_in: int, c_out: int) -> nn.Sequential:
    """Decoder conv: 3x3 + ELU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.ELU(inplace=True))


def _up(x: Tensor, ref: Tensor) -> Tensor:
    """Bilinear upsampling of x to ref's (H, W)."""
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class ESPDepthNet(nn.Module):
    """ESPNet-C encoder + a 4-scale decoder predicting inverse depth and the outlier mask (module docstring)."""

    def __init__(self, heads: dict[str, int] | None = None, *, alpha: float = DISP_ALPHA, beta: float = DISP_BETA,
                 backbone: str = BACKBONE) -> None:
        super().__init__()
        if backbone != BACKBONE:
            raise ValueError(f"ESPDepthNet: backbone must be {BACKBONE!r}, got {backbone!r}")
        self.heads = dict({"disp": 1, "mask": 1} if heads is None else heads)
        if set(self.heads) - {"disp", "mask"} or any(c != 1 for c in self.heads.values()):
            raise ValueError(f"ESPDepthNet: heads must be disp and/or mask with 1 channel each, got {self.heads}")
        self.alpha, self.beta = float(alpha), float(beta)
        self.encoder = ESPNetEncoder(p=2, q=8, classes=20)
        del self.encoder.classifier  # the class projection is not used for depth
        self.register_buffer("mean", torch.tensor(ESPNET_MEAN_BGR).view(1, 3, 1, 1) / 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(ESPNET_STD_BGR).view(1, 3, 1, 1) / 255.0, persistent=False)
        c_in = [SKIP_CHANNELS[0]] + [d + s for d, s in zip(DECODER_CHANNELS[:-1], SKIP_CHANNELS[1:])]
        for k, (ci, co) in enumerate(zip(c_in, DECODER_CHANNELS)):
            self.add_module(f"dec{3 - k}", _conv(ci, co))
        for name in self.heads:
            for k in range(N_SCALES, 0, -1):  # predict_<name>4 at H/8 ... predict_<name>1 at H
                self.add_module(f"predict_{name}{k}", nn.Conv2d(DECODER_CHANNELS[N_SCALES - k], 1, 3, padding=1))

    # -- configuration -------------------------------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """JSON-able constructor arguments (the checkpoint's ``architecture``; ``backbone`` tells it from DispNet's)."""
        return {"backbone": BACKBONE, "heads": dict(self.heads), "alpha": self.alpha, "beta": self.beta}

    @classmethod
    def from_config(cls, d: dict[str, Any]) -> ESPDepthNet:
        """A freshly initialised network with the architecture ``config`` describes."""
        return from_known_config(cls, d, {"backbone", "heads", "alpha", "beta"})

    def load_encoder(self, path: str | Path) -> None:
        """The encoder's weights from ESPNet's Cityscapes state dict at ``path`` (its ``encoder.*`` tensors, strictly,
        without the class projection); DataError naming the file when it is not that state dict."""
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a data error naming it
            raise DataError(path, f"cannot read the ESPNet state dict: {exc}") from None
        enc = {k[len("encoder."):]: v for k, v in state.items()
               if k.startswith("encoder.") and not k.startswith("encoder.classifier.")}
        try:
            self.encoder.load_state_dict(enc, strict=True)
        except RuntimeError as exc:
            raise DataError(path, f"not ESPNet(p=2, q=8)'s Cityscapes state dict: {exc}") from None

    def encoder_parameters(self) -> list[nn.Parameter]:
        """The pretrained encoder's parameters (trained at ``training.pretrained_lr_scale`` x the learning rate)."""
        return list(self.encoder.parameters())

    def train(self, mode: bool = True) -> ESPDepthNet:
        """Train / eval mode; the encoder's batch norms stay in eval mode (their Cityscapes statistics)."""
        super().train(mode)
        for m in self.encoder.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()
        return self

    # -- forward ----------------------------------------------------------------------------------------------------
    def activate(self, name: str, x: Tensor) -> Tensor:
        """Head activation: disp -> alpha*sigmoid+beta, mask -> sigmoid."""
        return self.alpha * torch.sigmoid(x) + self.beta if name == "disp" else torch.sigmoid(x)

    def forward(self, x: Tensor) -> dict[str, Any]:
        """Per-head predictions: training {head: [4 scales, finest first]}, eval {head: (B, 1, H, W)}."""
        if not torch.jit.is_tracing():
            check_input_size(x, 3)
        bgr = (x.flip(1) - self.mean) / self.std
        l1, b1, b2, b3 = self.encoder.features(bgr)
        d3 = self.dec3(b3)
        d2 = self.dec2(torch.cat([_up(d3, b2), b2], 1))
        d1 = self.dec1(torch.cat([_up(d2, b1), b1, l1], 1))
        d0 = self.dec0(torch.cat([_up(d1, x), x], 1))
        feats = (d0, d1, d2, d3)  # finest first: predict_*1 .. predict_*4
        preds = {name: [self.activate(name, getattr(self, f"predict_{name}{k + 1}")(f)) for k, f in enumerate(feats)]
                 for name in self.heads}
        if self.training:
            return preds
        return {name: p[0] for name, p in preds.items()}
