"""The depth + outlier-mask network a training run starts from (``training.backbone``) and its learning rates."""

from __future__ import annotations

from torch import nn

from ..networks.dispnet import DispNet
from ..networks.espdepth import BACKBONE as ESPNET_BACKBONE
from ..networks.espdepth import ESPDepthNet
from .params import TrainingParams

__all__ = ["depth_network", "param_groups"]


def depth_network(params: TrainingParams) -> DispNet | ESPDepthNet:
    """DispNet at ``params.width`` from scratch (Xavier init), or ESPDepthNet with the Cityscapes encoder weights
    shipped in the package (``frontend_eval/models/espnet_cityscapes.pth``) and a freshly initialised decoder."""
    if params.backbone == ESPNET_BACKBONE:
        from ..models import ESPNET_CITYSCAPES

        net = ESPDepthNet()
        net.load_encoder(ESPNET_CITYSCAPES)
        return net
    return DispNet(params.width, {"disp": 1, "mask": 1})


def param_groups(modules: list[nn.Module], params: TrainingParams) -> list[dict]:
    """Adam parameter groups: a pretrained encoder at ``pretrained_lr_scale`` x the learning rate, the rest at it."""
    pretrained, rest = [], []
    for m in modules:
        enc = {id(p) for p in m.encoder_parameters()} if isinstance(m, ESPDepthNet) else set()
        for p in m.parameters():
            (pretrained if id(p) in enc else rest).append(p)
    groups = [{"params": rest, "lr": params.learning_rate}]
    if pretrained:
        groups.append({"params": pretrained, "lr": params.learning_rate * params.pretrained_lr_scale})
    return groups
