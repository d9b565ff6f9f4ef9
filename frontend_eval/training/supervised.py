"""The depth + outlier-mask network learned from per-frame inverse-depth labels (``training.supervision: labels``):
synthetic ground truth, or pseudo-labels such as multi-view stereo depth, as supervised monocular depth networks
learn from KITTI's LiDAR (Eigen et al. 2014). DispNet keeps its ``disp`` and ``mask`` heads, so the checkpoint is a
``depth`` checkpoint the network predictor reads like any other.

- depth: the scale-invariant log error ``silog`` (Eigen et al. 2014, eq. 4) at the 4 decoder scales, each upsampled
  to the label's resolution; label pixels of confidence <= 0.5 weigh ``unconfident_weight``;
- mask: the expected inlier probability the front-end needs is the chance that the prior's depth at a pixel is
  right, so W(p) learns, by binary cross-entropy at every scale, the target ``mask_target`` = exp(-|e - ē| / s)
  of the network's own (detached, scale-aligned) log-depth error on the confident label pixels;
- photometric augmentation of the input (``augment``) and left-right flips.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..evaluation.auc import roc_auc
from .augment import photometric_augment
from .backbone import depth_network, param_groups
from .distributed import share_offset
from .labels import DepthLabelFrames
from .params import TrainingParams
from .precision import as_float32, full_precision, to_device

__all__ = ["LabelledDepthTask", "mask_target", "silog"]

EVAL_FRAMES = 16  # frames (evenly spaced) of the per-epoch evaluation
CONFIDENT = 0.5  # label confidence above which a pixel counts as measured
WRONG_DEPTH = 0.1  # |scale-aligned log error| above which the evaluation counts a pixel's depth as wrong


def _wmean(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-image weighted mean over (1, H, W): sum(w x) / max(sum w, eps), shape (B,)."""
    return (w * x).flatten(1).sum(1) / w.flatten(1).sum(1).clamp_min(1e-8)


def silog(log_pred: torch.Tensor, log_label: torch.Tensor, weight: torch.Tensor, lam: float) -> torch.Tensor:
    """Eigen et al. 2014 eq. 4 per image, averaged: sqrt(mean_w e^2 - lam (mean_w e)^2), e = log_pred - log_label."""
    e = log_pred - log_label
    var = _wmean(e * e, weight) - lam * _wmean(e, weight) ** 2
    return var.clamp_min(1e-8).sqrt().mean()


def mask_target(log_pred: torch.Tensor, log_label: torch.Tensor, weight: torch.Tensor, scale: float) -> torch.Tensor:
    """W* = exp(-|e - ē| / scale), e the log-depth error and ē its per-image weighted mean (scale-aligned), detached."""
    e = (log_pred - log_label).detach()
    e = e - _wmean(e, weight).view(-1, 1, 1, 1)
    return torch.exp(-e.abs() / scale)


class LabelledDepthTask:
    """Network, one optimiser step and the per-epoch evaluation of label-supervised depth + mask training."""

    model = "depth"
    optional_at_init: tuple[str, ...] = ()  # every network an --init checkpoint must have
    log_columns = ("total", "silog", "mask", "eval_silog", "eval_abs_rel", "eval_mask_mean", "eval_mask_auc_wrong")

    def __init__(self, data: DepthLabelFrames, params: TrainingParams, device: torch.device):
        self.data, self.params, self.device = data, params, device
        self.depth = depth_network(params).to(device)
        n = len(data)
        self.eval_indices = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(EVAL_FRAMES, n))})

    # -- what the loop saves and restores ----------------------------------------------------------------------
    def parameters(self):
        return list(self.depth.parameters())

    def param_groups(self) -> list[dict]:
        """The optimiser's parameter groups (a pretrained encoder learns slower)."""
        return param_groups([self.depth], self.params)

    def architecture(self) -> dict:
        """What a checkpoint must match to initialise this network: its config (no PoseNet, no label set)."""
        return {"architecture": self.depth.config, "class_names": None}

    def checkpoint_content(self) -> dict:
        """The network's architecture and weights (CPU tensors) for a checkpoint."""
        return {**self.architecture(), "state_dict": {k: v.detach().cpu() for k, v in self.depth.state_dict().items()}}

    def load(self, data: dict) -> None:
        """Weights from a depth checkpoint (a self-supervised one's PoseNet is not needed)."""
        self.depth.load_state_dict(data["state_dict"])

    def train(self, mode: bool = True) -> None:
        self.depth.train(mode)

    # -- one step ------------------------------------------------------------------------------------------------
    def make_batch(self, indices, flips=None) -> tuple[torch.Tensor, ...]:
        """(images, inverse-depth labels, confidences) CPU tensors of frames ``indices`` (mirrored where ``flips``)."""
        return self.data.batch(indices, flips)

    def _weights(self, inv: torch.Tensor, conf: torch.Tensor) -> torch.Tensor:
        """Per-pixel loss weight: 1 on confident labels, unconfident_weight on the rest, 0 where there is none."""
        w = torch.where(conf > CONFIDENT, torch.ones_like(conf), torch.full_like(conf, self.params.unconfident_weight))
        return w * (inv > 0)

    def loss_on(self, batch, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """silog of every scale + mask_weight * BCE(W, mask_target) on one batch -> (loss, unweighted terms)."""
        img, inv, conf = to_device(batch, self.device)
        gen = torch.Generator().manual_seed(int(self.params.seed) * 1_000_003 + int(step))
        img = photometric_augment(img, self.params.augment, gen, skip=share_offset())  # DDP: the share's draws
        out = self.depth(img)
        with full_precision(self.device):  # the loss in float32 under CUDA autocast (BCE refuses 16 bits)
            depth_loss, mask_loss = self._terms(as_float32(out["disp"]), as_float32(out["mask"]), inv, conf)
        loss = depth_loss + self.params.mask_weight * mask_loss
        return loss, {"total": float(loss.detach()), "silog": float(depth_loss.detach()),
                      "mask": float(mask_loss.detach())}

    def _terms(self, disps, masks, inv: torch.Tensor, conf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(silog, mask BCE), each the mean over the decoder's scales upsampled to the label's resolution."""
        w = self._weights(inv, conf)
        confident = (conf > CONFIDENT).float() * (inv > 0)
        log_label = torch.log(inv.clamp_min(1e-6))
        hw = inv.shape[-2:]
        depth_loss = inv.new_zeros(())
        mask_loss = inv.new_zeros(())
        for disp, mask in zip(disps, masks):
            d = F.interpolate(disp, size=hw, mode="bilinear", align_corners=False)
            m = F.interpolate(mask, size=hw, mode="bilinear", align_corners=False).clamp(1e-4, 1 - 1e-4)
            log_d = torch.log(d)
            depth_loss = depth_loss + silog(log_d, log_label, w, self.params.silog_lambda)
            target = mask_target(log_d, log_label, confident, self.params.mask_error_scale)
            bce = F.binary_cross_entropy(m, target, reduction="none")
            mask_loss = mask_loss + _wmean(bce, confident).mean()
        return depth_loss / len(disps), mask_loss / len(disps)

    def loss(self, indices, flips, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """loss_on(make_batch(indices, flips), step)."""
        return self.loss_on(self.make_batch(indices, flips), step)

    # -- per-epoch evaluation and sample --------------------------------------------------------------------------
    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        """On fixed frames, eval mode, confident label pixels: silog, the median-scaled absolute relative error of
        depth, the mean mask, and the AUC of 1 - W against 'the depth is wrong' (|aligned log error| > 0.1)."""
        self.train(False)
        sil, rel, masks, wrong = [], [], [], []
        for i in self.eval_indices:
            img, inv, conf = to_device(self.make_batch([i]), self.device)
            out = self.depth(img)
            ok = (conf > CONFIDENT) & (inv > 0)
            if not bool(ok.any()):
                continue
            log_d, log_l = torch.log(out["disp"]), torch.log(inv.clamp_min(1e-6))
            sil.append(float(silog(log_d, log_l, ok.float(), self.params.silog_lambda)))
            e_raw = (log_d - log_l)[ok]  # log(label depth / predicted depth)
            e = e_raw - e_raw.median()
            rel.append(float((torch.exp(-e) - 1.0).abs().mean()))  # |s * pred - label| / label, s the median ratio
            masks.append(out["mask"][ok].cpu().numpy())
            wrong.append((e.abs() > WRONG_DEPTH).cpu().numpy())
        self.train(True)
        auc = float("nan")
        if masks:
            m, bad = np.concatenate(masks), np.concatenate(wrong)
            if bad.any() and not bad.all():
                auc = roc_auc(1.0 - m, bad)
        return {"eval_silog": float(np.mean(sil)) if sil else float("nan"),
                "eval_abs_rel": float(np.mean(rel)) if rel else float("nan"),
                "eval_mask_mean": float(np.mean(np.concatenate(masks))) if masks else float("nan"),
                "eval_mask_auc_wrong": auc}

    @torch.no_grad()
    def sample(self, index: int) -> dict[str, np.ndarray]:
        """The sample frame's image (H,W,3), predicted inverse depth (H,W) and mask (H,W), eval mode."""
        self.train(False)
        img = self.make_batch([index])[0].to(self.device)
        out = self.depth(img)
        self.train(True)
        return {"image": img[0].permute(1, 2, 0).cpu().numpy(), "inv_depth": out["disp"][0, 0].cpu().numpy(),
                "mask": out["mask"][0, 0].cpu().numpy()}
