"""The supervised semantic task (Zhang & Leonard 2021, §V): a DispNet with a ``logits`` head trained by pixel-wise
cross-entropy on labelled frames (ScanNet label-filt, the synthetic semantic_gt), at the 4 scales of the decoder."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..evaluation.segmentation import ConfusionMatrix
from ..labels import IGNORE_LABEL
from ..networks.dispnet import DispNet
from .backbone import param_groups
from .distributed import shared_denominator, sharing
from .params import TrainingParams
from .precision import as_float32, full_precision, to_device
from .windows import LabelledFrames

__all__ = ["SemanticTask", "multiscale_cross_entropy"]

EVAL_FRAMES = 16


def multiscale_cross_entropy(logits: list[torch.Tensor], labels: torch.Tensor, denominator=None) -> torch.Tensor:
    """L = mean_s CE(logits_s, labels_s), labels_s = labels[::2^s, ::2^s] (nearest), 255 ignored, mean over labelled px.

    A scale with no labelled pixel contributes 0 (not NaN). ``denominator(count)``, when given, turns the labelled
    pixel count into the divisor (a DDP step: ``distributed.shared_denominator``, the count over every share)."""
    total = logits[0].new_zeros(())
    for s, z in enumerate(logits):
        lab = labels[:, :: 2**s, :: 2**s][:, : z.shape[2], : z.shape[3]]
        n = (lab != IGNORE_LABEL).sum()
        if denominator is not None:
            n = denominator(n)
        if n > 0:
            total = total + F.cross_entropy(z, lab, ignore_index=IGNORE_LABEL, reduction="sum") / n
    return total / len(logits)


class SemanticTask:
    """Network, one optimiser step and the per-epoch evaluation of semantic training on ``data`` frames."""

    model = "semantic"
    optional_at_init: tuple[str, ...] = ()  # every network an --init checkpoint must have
    log_columns = ("total", "cross_entropy", "pixel_accuracy", "eval_miou", "eval_pixel_accuracy")

    def __init__(self, data: LabelledFrames, params: TrainingParams, device: torch.device):
        self.data, self.params, self.device = data, params, device
        self.n_classes = len(data.class_names)
        self.net = DispNet(params.width, {"logits": self.n_classes}).to(device)
        n = len(data)
        self.eval_indices = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(EVAL_FRAMES, n))})

    def parameters(self):
        return list(self.net.parameters())

    def param_groups(self) -> list[dict]:
        """The optimiser's parameter groups: one, at the learning rate (the semantic DispNet has no pretrained part)."""
        return param_groups([self.net], self.params)

    def architecture(self) -> dict:
        """What a checkpoint must match to initialise this network: its config and label set."""
        return {"architecture": self.net.config, "class_names": list(self.data.class_names)}

    def checkpoint_content(self) -> dict:
        """Architecture, weights (CPU) and label set for a checkpoint."""
        return {**self.architecture(),
                "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()}}

    def load(self, data: dict) -> None:
        self.net.load_state_dict(data["state_dict"])

    def train(self, mode: bool = True) -> None:
        self.net.train(mode)

    def make_batch(self, indices, flips=None) -> tuple[torch.Tensor, ...]:
        """(images, labels) CPU tensors of frames ``indices`` (mirrored where ``flips``): a pure function of its
        arguments and ``self.data`` (DataLoader workers build it)."""
        return tuple(self.data.batch(indices, flips))

    def loss_on(self, batch, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """Multi-scale cross-entropy on a ``make_batch`` batch: -> (loss, {total, cross_entropy, pixel_accuracy});
        the network runs under the loop's autocast, the loss in float32."""
        img, lab = to_device(batch, self.device)
        logits = self.net(img)["logits"]
        with full_precision(self.device):
            logits = as_float32(logits)
            loss = multiscale_cross_entropy(logits, lab, shared_denominator if sharing() else None)
        with torch.no_grad():
            keep = lab != IGNORE_LABEL
            if sharing():  # this share's correct pixels over the labelled pixels of every share (DDP)
                n = shared_denominator(keep.sum())
                acc = float((logits[0].argmax(1) == lab)[keep].float().sum() / n) if n > 0 else float("nan")
            else:
                acc = float((logits[0].argmax(1) == lab)[keep].float().mean()) if keep.any() else float("nan")
        v = float(loss.detach())
        return loss, {"total": v, "cross_entropy": v, "pixel_accuracy": acc}

    def loss(self, indices, flips=None, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """Multi-scale cross-entropy on frames ``indices``: loss_on(make_batch(indices, flips), step)."""
        return self.loss_on(self.make_batch(indices, flips), step)

    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        """mIoU and pixel accuracy of the argmax on fixed labelled frames (classes present in them)."""
        self.train(False)
        cm = ConfusionMatrix(self.n_classes)
        for i in self.eval_indices:
            img, lab = self.data.batch([i])
            pred = self.net(img.to(self.device))["logits"].argmax(1).cpu().numpy()
            cm.update(lab.numpy(), pred)
        self.train(True)
        return {"eval_miou": float(cm.miou(present_only=True)), "eval_pixel_accuracy": float(cm.pixel_accuracy())}

    @torch.no_grad()
    def sample(self, index: int) -> dict[str, np.ndarray]:
        """The sample frame's image (H,W,3), predicted labels (H,W) and ground-truth labels (H,W)."""
        self.train(False)
        img, lab = self.data.batch([index])
        pred = self.net(img.to(self.device))["logits"].argmax(1)[0].cpu().numpy()
        self.train(True)
        return {"image": img[0].permute(1, 2, 0).numpy(), "labels": pred, "ground_truth": lab[0].numpy()}
