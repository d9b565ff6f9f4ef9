"""What Algorithm 1 carries from one frame to the next for B snippets run at once: the current keyframe of each
snippet (image, pose, depth state, class probabilities), the poses so far (the motion history), and what is recorded
per frame; and the lazy reader of the frames that feed it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..datasets.base import Sequence
from .keyframe_prior import DepthState

__all__ = ["BatchState", "FrameReader"]


@dataclass
class BatchState:
    """B snippets of L frames between two frames of Algorithm 1. The keyframe fields hold each snippet's current
    keyframe (snippets switch keyframes at different frames); the (B,L) fields are filled frame by frame."""

    sequences: list[Sequence]  # (B,) the sequence of each snippet
    windows: list[np.ndarray]  # (B,) each (L,) int64 frame indices in its sequence
    K: Tensor  # (B,3,3) float32 intrinsics, px, on the device
    # the current keyframe of each snippet
    I_kf: Tensor  # (B,H,W) gray image, intensity [0,1]
    T_w_kf: Tensor  # (B,4,4) float64 keyframe-to-first-camera
    depth: DepthState  # (B,H,W) each: μ (1/m), σ² ((1/m)²), α, β; the prior until P.U. updates it
    prior: DepthState  # (B,H,W) each: the keyframe's prior μ0, σ0², α0, β0 (§IV-A)
    prior_mu: Tensor  # (B,H,W) the predicted inverse depth, 1/m
    probs_raw: Tensor | None  # (B,C,H,W) the keyframe's predicted class probabilities P(O = c | I_j)
    probs_fused: Tensor | None  # (B,C,H,W) P(c | I_0..j), propagated and fused (eq. 9)
    kf_frame: list[int]  # (B,) position of the keyframe in its snippet
    frames_since_kf: Tensor  # (B,) int64 CPU: frames tracked against the keyframe
    ab: Tensor  # (B,2) float32 affine (a, b) of the last tracked frame against the keyframe: the next frame's start
    # per frame of each snippet
    T_w_c: Tensor  # (B,L,4,4) float64 camera-to-first-camera, NaN until tracked: the motion history
    is_keyframe: Tensor  # (B,L) bool
    valid_ratio: Tensor  # (B,L) |V| ratio of the frame's tracking (1 for the first frame)
    photometric_error: Tensor  # (B,L) mean weighted |residual| after tracking, intensity [0,1]
    iterations: Tensor  # (B,L) int64 Gauss-Newton/LM iterations
    translation_condition: Tensor  # (B,L) float64 health.translation_condition of the frame's tracking (1 for the
    #                                first frame)
    a: Tensor  # (B,L) affine gain against the keyframe
    b: Tensor  # (B,L) affine offset against the keyframe
    failed: Tensor  # (B,L) bool: tracking failed
    reasons: list[list[str]]  # (B,L) failure reason, '' if none
    invalid_prediction_pixels: list[int]  # (B,) keyframe prediction pixels masked out, all keyframes so far
    keyframes: list[list]  # (B,) the closed KeyframeMaps of each snippet, in order

    @classmethod
    def start(cls, sequences: list[Sequence], windows: list[np.ndarray], K: Tensor, I_kf: Tensor, prior: DepthState,
              prior_mu: Tensor, probs: Tensor | None, invalid_prediction_pixels: list[int]) -> BatchState:
        """The state after Algorithm 1's first step, "insert a keyframe (I_1)": every snippet's first frame is its
        keyframe at the identity pose with the prior as its depth state and fused = raw class probabilities."""
        B, L, dev = len(windows), len(windows[0]), I_kf.device
        T_w_c = torch.full((B, L, 4, 4), float("nan"), dtype=torch.float64, device=dev)
        T_w_c[:, 0] = torch.eye(4, dtype=torch.float64, device=dev)
        is_keyframe = torch.zeros(B, L, dtype=torch.bool)
        is_keyframe[:, 0] = True
        return cls(
            sequences=sequences, windows=windows, K=K,
            I_kf=I_kf, T_w_kf=T_w_c[:, 0].clone(), depth=prior, prior=prior, prior_mu=prior_mu,
            probs_raw=probs, probs_fused=probs, kf_frame=[0] * B,
            frames_since_kf=torch.zeros(B, dtype=torch.int64),
            ab=torch.tensor([1.0, 0.0], dtype=torch.float32, device=dev).repeat(B, 1),
            T_w_c=T_w_c, is_keyframe=is_keyframe, valid_ratio=torch.ones(B, L), photometric_error=torch.zeros(B, L),
            iterations=torch.zeros(B, L, dtype=torch.int64),
            translation_condition=torch.ones(B, L, dtype=torch.float64), a=torch.ones(B, L), b=torch.zeros(B, L),
            failed=torch.zeros(B, L, dtype=torch.bool), reasons=[[""] * L for _ in range(B)],
            invalid_prediction_pixels=list(invalid_prediction_pixels), keyframes=[[] for _ in range(B)],
        )


class FrameReader:
    """Frame i of every snippet, gray (B,H,W) float32 on the device. Read lazily (a whole sequence never sits in
    memory); a frame read at the previous step is reused: overlapping snippets (stride 1) need frame j at step i in
    one snippet and at step i + 1 in the one that starts a frame earlier."""

    def __init__(self, sequences: list[Sequence], windows: list[np.ndarray], device: torch.device):
        self.sequences, self.windows, self.device = sequences, windows, device
        self._last: dict = {}  # (sequence, frame index) -> gray, the frames of the previous step

    def __call__(self, i: int) -> Tensor:
        keys = [(id(s), int(w[i])) for s, w in zip(self.sequences, self.windows)]
        now: dict = {}
        for seq, key in zip(self.sequences, keys):
            if key not in now:
                now[key] = self._last[key] if key in self._last else seq.gray(key[1])
        self._last = now
        return torch.stack([torch.from_numpy(now[k]) for k in keys]).to(self.device, torch.float32)
