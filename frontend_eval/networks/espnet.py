"""ESPNet (Mehta, Rastegari, Caspi, Shapiro, Hajishirzi, ECCV 2018) for Cityscapes semantic segmentation.

Written from the paper (§3: the ESP module, HFF, strided ESP, input reinforcement, the encoder-decoder "ESPNet" of
Fig. 4) and from the tensor names and shapes of the authors' Cityscapes state dict
(``../shared/models/espnet_cityscapes/espnet_p_2_q_8.pth``), so that ``load_state_dict(..., strict=True)`` matches
all 189 tensors. Module attribute names follow the state dict's keys (``encoder.level2_0.c1.conv.weight`` ...).

Layout (p, q = depth multipliers, C = classes; spatial size at the right)::

    level1   CBR 3x3/2, 3 -> 16                                                H/2
    b1       BR on [level1, image/2]                        16 + 3 = 19         H/2
    level2_0 strided ESP, 19 -> 64                                             H/4
    level2   p x ESP 64 -> 64 (residual)                                        H/4
    b2       BR on [level2_0, level2, image/4]            64 + 64 + 3 = 131    H/4
    level3_0 strided ESP, 131 -> 128                                           H/8
    level3   q x ESP 128 -> 128 (residual)                                      H/8
    b3       BR on [level3_0, level3]                       128 + 128 = 256     H/8
    encoder.classifier   1x1 conv 256 -> C                                      H/8
    decoder: br (BN) -> up_l3 (deconv 2x2/2)                                    H/4
             [level3_C(b2) (1x1 131 -> C), up] -> combine_l2_l3 (BR, ESP 2C -> C, no residual)
             up_l2 (deconv 2x2/2, BR)                                           H/2
             [up, level1] (C + 16) -> conv (CBR 3x3 -> C)                       H/2
             classifier (deconv 2x2/2, C -> C)                                  H

Batch norms use eps = 1e-3 (the paper does not state it). It matters: several running variances in the state dict
are ~0 (dead channels), and with PyTorch's default 1e-5 the labels on a KITTI city frame become nonsense (pole /
traffic light everywhere) while 1e-3 gives road, buildings, sky and people. The concatenation orders (b1, b2, b3,
the decoder's two joins) and where ``br`` sits were chosen so the batch statistics of real frames match the stored
running means/variances best. Input: normalised BGR (see :func:`espnet_input`); H and W divisible by 8.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import DataError
from ..labels import CITYSCAPES19

# The README of the shared weights: BGR order, per-channel mean and std (in 0..255 units), then divided by 255.
ESPNET_MEAN_BGR = (72.3923111, 82.90893555, 73.15840149)
ESPNET_STD_BGR = (45.3192215, 46.15289307, 44.91483307)
CITYSCAPES_CLASSES = [*CITYSCAPES19, "none"]  # argmax 0..18 = Cityscapes trainIds, 19 = none of these
ESPNET_CITYSCAPES = Path("models") / "espnet_cityscapes" / "espnet_p_2_q_8.pth"  # under ../shared
#: sha256 of that state dict, and of its copy shipped in the package (``frontend_eval/models/espnet_cityscapes.pth``)
ESPNET_CITYSCAPES_SHA256 = "343b0e77e8545d36113c4f3efbf1ee349256f25c97c9f9d5ddefe45f2f49763e"
BN_EPS = 1e-3
DILATIONS = (1, 2, 4, 8, 16)  # K = 5 branches, dilation 2^(k-1) (§3.1)


class BR(nn.Module):
    """Batch norm + PReLU (the "BR" after every concatenation, §3 / Fig. 4)."""

    def __init__(self, c: int):
        super().__init__()
        self.bn = nn.BatchNorm2d(c, eps=BN_EPS)
        self.act = nn.PReLU(c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(x))


class CBR(nn.Module):
    """k x k conv (no bias, 'same' padding) + batch norm + PReLU (the first layer and the decoder's 3x3 conv)."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, stride: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, stride=stride, padding=(k - 1) // 2, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=BN_EPS)
        self.act = nn.PReLU(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class C(nn.Module):
    """k x k conv without bias, norm or activation (the 1x1 reduction and class projections)."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, stride: int = 1, dilation: int = 1):
        super().__init__()
        pad = (k - 1) // 2 * dilation
        self.conv = nn.Conv2d(c_in, c_out, k, stride=stride, padding=pad, dilation=dilation, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


def _split(c_out: int, k: int = len(DILATIONS)) -> tuple[int, int]:
    """Branch widths: d = c_out // K for K - 1 branches, the first (dilation 1) takes the remainder (§3.1, d = M/K)."""
    d = c_out // k
    return d, c_out - (k - 1) * d


class _Pyramid(nn.Module):
    """Reduce, split-transform with dilated 3x3 convs (dilation 1..16), hierarchical feature fusion (§3.1, Fig. 1)."""

    def __init__(self, c_in: int, c_out: int, reduce_k: int, stride: int):
        super().__init__()
        d, d1 = _split(c_out)
        self.c1 = C(c_in, d, reduce_k, stride=stride)
        self.d1 = C(d, d1, 3, dilation=1)
        self.d2 = C(d, d, 3, dilation=2)
        self.d4 = C(d, d, 3, dilation=4)
        self.d8 = C(d, d, 3, dilation=8)
        self.d16 = C(d, d, 3, dilation=16)

    def pyramid(self, x: torch.Tensor) -> torch.Tensor:
        """HFF: the dilated outputs are summed cumulatively (d2, d2+d4, ...) before concatenation with d1 (Fig. 1b)."""
        r = self.c1(x)
        fused, acc = [self.d1(r)], None
        for branch in (self.d2, self.d4, self.d8, self.d16):
            y = branch(r)
            acc = y if acc is None else acc + y
            fused.append(acc)
        return torch.cat(fused, 1)


class ESP(_Pyramid):
    """ESP module (§3.1, Fig. 1b): 1x1 reduce, dilated pyramid + HFF, residual add (when shapes match), then BR."""

    def __init__(self, c_in: int, c_out: int, residual: bool = True):
        super().__init__(c_in, c_out, reduce_k=1, stride=1)
        if residual and c_in != c_out:
            raise ValueError(f"a residual ESP module needs c_in == c_out, got {c_in} -> {c_out}")
        self.residual = residual
        self.bn = BR(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pyramid(x)
        return self.bn(x + y if self.residual else y)


class StridedESP(_Pyramid):
    """Strided ESP (§3.1, Fig. 3c): the reduction is a 3x3 stride-2 conv, no residual, then batch norm + PReLU."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__(c_in, c_out, reduce_k=3, stride=2)
        self.bn = nn.BatchNorm2d(c_out, eps=BN_EPS)
        self.act = nn.PReLU(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.pyramid(x)))


class BNAct(nn.Module):
    """BR applied to a concatenation (the ``b1``/``b2``/``b3`` keys: ``bn`` + ``act`` on the joined features)."""

    def __init__(self, c: int):
        super().__init__()
        self.bn = nn.BatchNorm2d(c, eps=BN_EPS)
        self.act = nn.PReLU(c)

    def forward(self, *parts: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(torch.cat(parts, 1)))


def downsample_image(x: torch.Tensor) -> torch.Tensor:
    """Input image reinforcement (§3.2): the image halved by 3x3 average pooling (stride 2), same size as a level."""
    return F.avg_pool2d(x, 3, stride=2, padding=1)


class ESPNetEncoder(nn.Module):
    """The ESPNet-C encoder (Fig. 4c): CBR, strided ESP + p ESP, strided ESP + q ESP, with input reinforcement."""

    def __init__(self, p: int = 2, q: int = 8, classes: int = 20):
        super().__init__()
        self.level1 = CBR(3, 16, 3, stride=2)
        self.b1 = BNAct(16 + 3)
        self.level2_0 = StridedESP(16 + 3, 64)
        self.level2 = nn.ModuleList([ESP(64, 64) for _ in range(p)])
        self.b2 = BNAct(64 + 64 + 3)
        self.level3_0 = StridedESP(64 + 64 + 3, 128)
        self.level3 = nn.ModuleList([ESP(128, 128) for _ in range(q)])
        self.b3 = BNAct(128 + 128)
        self.classifier = C(256, classes, 1)

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(level1 output, b1, b2, b3): the features the decoder taps (H/2, H/2, H/4, H/8)."""
        img2 = downsample_image(x)
        img4 = downsample_image(img2)
        l1 = self.level1(x)
        f1 = self.b1(l1, img2)
        d2 = self.level2_0(f1)
        y = d2
        for block in self.level2:
            y = block(y)
        f2 = self.b2(y, d2, img4)
        d3 = self.level3_0(f2)
        y = d3
        for block in self.level3:
            y = block(y)
        f3 = self.b3(d3, y)
        return l1, f1, f2, f3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.features(x)[3])


def _deconv(c_in: int, c_out: int) -> nn.ConvTranspose2d:
    """2x2 stride-2 deconvolution without bias (the decoder's learned 2x upsampling, Fig. 4d)."""
    return nn.ConvTranspose2d(c_in, c_out, 2, stride=2, bias=False)


class ESPNet(nn.Module):
    """ESPNet (Fig. 4d): the ESPNet-C encoder with the light decoder (deconvolutions + level skips) to full size."""

    def __init__(self, p: int = 2, q: int = 8, classes: int = 20):
        super().__init__()
        if p < 1 or q < 1 or classes < 1:
            raise ValueError(f"p, q and classes must be positive, got p={p}, q={q}, classes={classes}")
        self.p, self.q, self.classes = int(p), int(q), int(classes)
        self.encoder = ESPNetEncoder(p, q, classes)
        self.level3_C = C(64 + 64 + 3, classes, 1)
        self.br = nn.BatchNorm2d(classes, eps=BN_EPS)
        self.conv = CBR(16 + classes, classes, 3)
        self.up_l3 = nn.Sequential(_deconv(classes, classes))
        self.combine_l2_l3 = nn.Sequential(BR(2 * classes), ESP(2 * classes, classes, residual=False))
        self.up_l2 = nn.Sequential(_deconv(classes, classes), BR(classes))
        self.classifier = _deconv(classes, classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) normalised BGR (H, W divisible by 8) -> (B, classes, H, W) class scores."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"ESPNet expects (B, 3, H, W) input, got {tuple(x.shape)}")
        if x.shape[2] % 8 or x.shape[3] % 8:
            raise ValueError(f"ESPNet needs H and W divisible by 8, got {x.shape[2]}x{x.shape[3]}")
        l1, _, f2, f3 = self.encoder.features(x)
        y = self.up_l3(self.br(self.encoder.classifier(f3)))  # H/8 -> H/4
        y = self.up_l2(self.combine_l2_l3(torch.cat([self.level3_C(f2), y], 1)))  # H/4 -> H/2
        y = self.conv(torch.cat([y, l1], 1))
        return self.classifier(y)  # H/2 -> H


def espnet_input(rgb: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(H, W, 3) RGB image (uint8 0..255, or float in [0, 1]) -> (1, 3, H, W) float32 ESPNet input.

    The README's normalisation, exactly: BGR channel order, values in 0..255, minus the per-channel mean, divided by
    the per-channel std, then divided by 255 (sic: the authors' evaluation script does all three). A float image is
    taken to be in [0, 1] and multiplied by 255 first.
    """
    t = torch.as_tensor(np.asarray(rgb) if not isinstance(rgb, torch.Tensor) else rgb)
    if t.ndim != 3 or t.shape[2] != 3:
        raise ValueError(f"espnet_input expects an (H, W, 3) RGB image, got shape {tuple(t.shape)}")
    x = t.to(torch.float32) / 255.0 if t.dtype == torch.uint8 else t.to(torch.float32)
    return espnet_normalise(x.permute(2, 0, 1).unsqueeze(0)).contiguous()


def espnet_normalise(rgb: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) float RGB in [0, 1] -> ESPNet input x = (255 rgb[BGR] - mean) / std / 255 (the README's, batched).

    The same numbers as :func:`espnet_input`, on the tensor's device and for a whole batch.
    """
    if rgb.ndim != 4 or rgb.shape[1] != 3:
        raise ValueError(f"espnet_normalise expects a (B, 3, H, W) RGB batch, got shape {tuple(rgb.shape)}")
    bgr = rgb.to(torch.float32).flip(1) * 255.0
    mean = torch.tensor(ESPNET_MEAN_BGR, dtype=torch.float32, device=rgb.device).view(1, 3, 1, 1)
    std = torch.tensor(ESPNET_STD_BGR, dtype=torch.float32, device=rgb.device).view(1, 3, 1, 1)
    return (bgr - mean) / std / 255.0


def load_espnet_cityscapes(path: str | Path, p: int = 2, q: int = 8) -> ESPNet:
    """The authors' Cityscapes ESPNet from ``path`` (a state dict), loaded strictly, in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "ESPNet Cityscapes weights not found (expected the state dict espnet_p_2_q_8.pth)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any unreadable file is a data error naming it
        raise DataError(path, f"cannot read the ESPNet state dict: {exc}") from exc
    if not isinstance(state, dict):
        raise DataError(path, f"expected a state dict, got {type(state).__name__}")
    model = ESPNet(p=p, q=q, classes=len(CITYSCAPES_CLASSES))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise DataError(path, f"state dict does not match ESPNet(p={p}, q={q}): {exc}") from exc
    return model.eval()
