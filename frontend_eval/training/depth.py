"""The self-supervised depth + outlier-mask task (Zhang & Leonard 2021, §III-B): DispNet predicts inverse depth and
the mask W(p) from the target image, PoseNet the relative poses from the window; the loss is ``total_loss``
(view-synthesis photometric error weighted by W, normalised by |V|; cross-entropy toward an all-ones mask;
edge-aware smoothness)."""

from __future__ import annotations

import numpy as np
import torch

from ..evaluation.auc import roc_auc
from ..networks.losses import LossWeights, inverse_warp, photometric_loss, total_loss
from ..networks.posenet import PoseNet, pose_vec_to_mat, stack_window
from .backbone import depth_network, param_groups
from .distributed import shared_denominator, sharing
from .params import TrainingParams
from .precision import as_float32, full_precision, to_device
from .windows import TrainingWindows

__all__ = ["DepthTask"]

EVAL_WINDOWS = 16  # windows (evenly spaced) of the per-epoch evaluation


class DepthTask:
    """Networks, one optimiser step and the per-epoch evaluation of depth + mask training on ``data`` windows."""

    model = "depth"
    #: What an --init checkpoint may lack: a label-supervised depth checkpoint has no PoseNet (it starts afresh).
    optional_at_init = ("pose_architecture",)
    log_columns = ("total", "photometric", "mask", "smooth", "geometry", "eval_photometric_unweighted",
                   "eval_mask_mean", "eval_mask_auc_dynamic")

    def __init__(self, data: TrainingWindows, params: TrainingParams, device: torch.device):
        self.data, self.params, self.device = data, params, device
        self.depth = depth_network(params).to(device)
        self.pose = PoseNet(data.window - 1, params.width, translation_scale=params.translation_scale,
                            rotation_scale=params.rotation_scale).to(device)
        self.weights = LossWeights(smooth_weight=params.smooth_weight, mask_weight=params.mask_weight,
                                   ssim_weight=params.ssim_weight, min_reprojection=params.min_reprojection,
                                   automask=params.automask, geometry_consistency=params.geometry_consistency,
                                   self_discovered_mask=params.self_discovered_mask)
        n = len(data)
        self.eval_indices = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(EVAL_WINDOWS, n))})

    # -- what the loop saves and restores ----------------------------------------------------------------------
    def parameters(self):
        return list(self.depth.parameters()) + list(self.pose.parameters())

    def param_groups(self) -> list[dict]:
        """The optimiser's parameter groups (a pretrained encoder learns slower)."""
        return param_groups([self.depth, self.pose], self.params)

    def architecture(self) -> dict:
        """What a checkpoint must match to initialise these networks: their configs (no label set)."""
        return {"architecture": self.depth.config, "pose_architecture": self.pose.config, "class_names": None}

    def checkpoint_content(self) -> dict:
        """The networks' architecture and weights (CPU tensors) for a checkpoint."""
        return {**self.architecture(),
                "state_dict": {k: v.detach().cpu() for k, v in self.depth.state_dict().items()},
                "pose_state_dict": {k: v.detach().cpu() for k, v in self.pose.state_dict().items()}}

    def load(self, data: dict) -> None:
        """Weights from a checkpoint written by ``checkpoint_content`` (or, to initialise from, a label-supervised
        depth checkpoint: the depth network only, the PoseNet keeps its random weights)."""
        self.depth.load_state_dict(data["state_dict"])
        if data.get("pose_state_dict") is not None:
            self.pose.load_state_dict(data["pose_state_dict"])

    def train(self, mode: bool = True) -> None:
        self.depth.train(mode)
        self.pose.train(mode)

    # -- one step ------------------------------------------------------------------------------------------------
    def make_batch(self, indices, flips=None) -> tuple[torch.Tensor, ...]:
        """(target, source_1 .. source_{window-1}, K) CPU tensors of windows ``indices`` (mirrored where ``flips``):
        a pure function of its arguments and ``self.data`` (DataLoader workers build it)."""
        tgt, srcs, K = self.data.batch(indices, flips)
        return (tgt, *srcs, K)

    def _batch(self, indices, flips=None):
        """The windows' (target, sources, K) on the task's device."""
        tgt, *srcs, K = to_device(self.make_batch(indices, flips), self.device)
        return tgt, srcs, K

    def loss_on(self, batch, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """total_loss on a ``make_batch`` batch -> (loss, unweighted terms); the networks run under the loop's
        autocast, the loss (view synthesis) in float32; in a DDP step |V| counts every process's share. With
        SC-SfMLearner's terms the depth network also predicts the sources (one pass over target and sources); in the
        first ``pose_warmup_steps`` steps it runs without gradients (only the PoseNet learns)."""
        tgt, *srcs, K = to_device(batch, self.device)
        n = tgt.shape[0]
        both = self.weights.needs_source_depth
        with torch.set_grad_enabled(torch.is_grad_enabled() and step >= self.params.pose_warmup_steps):
            out = self.depth(torch.cat([tgt, *srcs]) if both else tgt)
        disp, mask = as_float32(out["disp"]), as_float32(out["mask"])
        source_disp = None
        if both:  # per scale: the target's first n rows, then each source's
            source_disp = [list(d[n:].split(n)) for d in disp]
            disp, mask = [d[:n] for d in disp], [m[:n] for m in mask]
        poses = self.pose(stack_window(tgt, srcs))
        with full_precision(self.device):
            loss, parts = total_loss(tgt, srcs, disp, mask, as_float32(poses), K, self.weights,
                                     shared_denominator if sharing() else None, source_disp)
        return loss, {"total": float(loss.detach()), **{k: float(v) for k, v in parts.items()}}

    def loss(self, indices, flips=None, step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """total_loss on the windows ``indices`` (mirrored where ``flips``): loss_on(make_batch(indices, flips))."""
        return self.loss_on(self.make_batch(indices, flips), step)

    # -- per-epoch evaluation and sample --------------------------------------------------------------------------
    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        """On fixed windows, full resolution, eval mode: the photometric error with W = 1 (does view synthesis
        improve, whatever the mask does), the mean mask, and the AUC of 1 - W against the dynamic-object ground
        truth where the sequences have one (NaN otherwise)."""
        self.train(False)
        errs, masks, dyn = [], [], []
        for i in self.eval_indices:
            tgt, srcs, K = self._batch([i])
            out = self.depth(tgt)
            poses = self.pose(stack_window(tgt, srcs))
            T = pose_vec_to_mat(poses)
            ones = torch.ones_like(out["mask"])
            e = [float(photometric_loss(tgt, *inverse_warp(s, out["disp"], T[:, j], K), ones))
                 for j, s in enumerate(srcs)]
            errs.append(float(np.mean(e)))
            m = out["mask"][0, 0].cpu().numpy()
            masks.append(m)
            win = self.data.windows[i]
            gt = self.data.cache.get(win.sequence, win.target).dynamic
            dyn.append(gt)
        self.train(True)
        auc = float("nan")
        if all(d is not None for d in dyn):
            d = np.stack(dyn)
            if d.any() and not d.all():
                auc = roc_auc(1.0 - np.stack(masks), d)
        return {"eval_photometric_unweighted": float(np.mean(errs)), "eval_mask_mean": float(np.mean(masks)),
                "eval_mask_auc_dynamic": auc}

    @torch.no_grad()
    def sample(self, index: int) -> dict[str, np.ndarray]:
        """The sample window's target image (H,W,3), predicted inverse depth (H,W) and mask (H,W), eval mode."""
        self.train(False)
        tgt, _, _ = self._batch([index])
        out = self.depth(tgt)
        self.train(True)
        return {"image": tgt[0].permute(1, 2, 0).cpu().numpy(), "inv_depth": out["disp"][0, 0].cpu().numpy(),
                "mask": out["mask"][0, 0].cpu().numpy()}
