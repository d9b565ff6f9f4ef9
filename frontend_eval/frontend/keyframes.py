"""Keyframes of Algorithm 1: when one is due (paper §IV-E "Keyframe Criteria"), inserting one (§IV-A "Keyframe
Insertion": prediction -> prior; §IV-E "Keyframe Propagation": class probabilities propagated and fused), and the
record a keyframe leaves when it is replaced (KeyframeMap)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .. import geometry as G
from ..datasets.base import Sequence
from ..errors import DataError
from ..predictors.base import Prediction, Predictor
from .backend import Backend
from .batch_state import BatchState
from .health import converged_share, posterior_shift
from .keyframe_prior import DepthState, keyframe_prior
from .params import FrontendParams, KeyframeParams
from .semantic_fusion import class_labels, propagate_and_fuse
from .settings import Setting

__all__ = ["KeyframeMap", "check_prediction", "close_keyframes", "insert_keyframes", "keyframe_depth_prior",
           "keyframe_due", "predict_keyframes"]


@dataclass
class KeyframeMap:
    """One keyframe of a snippet at the end of its life: pose, labels, and (if kept) its per-pixel maps."""

    frame: int  # position in the snippet
    index: int  # frame index in the sequence
    T_c0_kf: np.ndarray  # (4,4) keyframe-to-first-camera
    raw_labels: np.ndarray | None  # (H,W) uint8 argmax of the keyframe's own prediction
    fused_labels: np.ndarray | None  # (H,W) uint8 argmax after propagation + fusion
    mu: np.ndarray | None = None  # (H,W) posterior inverse depth, 1/m
    sigma2: np.ndarray | None = None  # (H,W) posterior variance, (1/m)^2
    inlier_prob: np.ndarray | None = None  # (H,W) alpha/(alpha+beta)
    prior_inlier_prob: np.ndarray | None = None  # (H,W) the prior mask alpha0/(alpha0+beta0)
    prior_mu: np.ndarray | None = None  # (H,W) the predicted inverse depth
    posterior_shift: float = float("nan")  # health.posterior_shift: median |mu - mu0| / sigma0 at the end, sigma0
    converged_share: float = float("nan")  # health.converged_share: share of pixels with sigma <= sigma0 / 2


def keyframe_due(frames_since_kf: Tensor, valid_ratio: Tensor, tracking_failed: Tensor,
                 params: KeyframeParams) -> Tensor:
    """Paper §IV-E keyframe criteria: N = max_frames frames tracked since the keyframe, or the valid-pixel ratio |V|
    of the last tracking below min_valid_ratio; and a frame whose tracking failed (so that the snippet goes on from
    it): frames_since_kf (B,) int, valid_ratio (B,) fraction, tracking_failed (B,) bool -> (B,) bool."""
    return (frames_since_kf >= params.max_frames) | (valid_ratio < params.min_valid_ratio) | tracking_failed


def check_prediction(pred: Prediction, seq: Sequence, indices: list[int], predictor_name: str,
                     policy: str = "error") -> tuple[Prediction, list[int]]:
    """Validate a keyframe prediction against its sequence: wrong shape -> DataError naming the frame; NaN/inf or
    non-positive inverse depth, or a mask outside [0, 1] -> DataError (policy 'error') or those pixels masked out
    (inverse depth 0, inlier probability 0) and counted (policy 'mask'). Returns (prediction, bad pixels per frame)."""
    H, W = seq.height, seq.width
    if tuple(pred.inv_depth.shape[1:]) != (H, W):
        raise DataError(seq.root, f"predictor {predictor_name} returned {tuple(pred.inv_depth.shape[1:])} for frame "
                                  f"{indices[0]}, expected the working resolution {(H, W)}")
    inv, inl, sig = pred.inv_depth, pred.inlier_prob, pred.sigma_ratio
    a, m = inv.detach().cpu().numpy(), inl.detach().cpu().numpy()  # numpy: torch's bool ops are slow on the CPU
    with np.errstate(invalid="ignore"):
        bad_np = ~np.isfinite(a) | (a <= 0) | ~np.isfinite(m) | (m < 0) | (m > 1)
        if sig is not None:
            s = sig.detach().cpu().numpy()
            bad_np |= ~np.isfinite(s) | (s <= 0)
    counts = [int(c) for c in bad_np.reshape(len(bad_np), -1).sum(1)]
    if not any(counts):
        return pred, counts
    if policy == "error":
        b = next(k for k, c in enumerate(counts) if c)
        raise DataError(seq.root, f"predictor {predictor_name} gave {counts[b]} pixels of frame {indices[b]} with "
                                  "non-finite or non-positive inverse depth, a mask outside [0, 1]"
                                  + ("" if sig is None else " or a non-positive sigma_ratio")
                                  + " (set frontend.invalid_prediction: mask to mask them out instead)")
    bad = torch.from_numpy(bad_np).to(inv.device)
    inv = torch.where(bad, torch.zeros_like(inv), inv)
    inl = torch.where(bad, torch.zeros_like(inl), inl)
    if sig is not None:
        sig = torch.where(bad, torch.ones_like(sig), sig)  # any positive value: the pixel is masked out
    return Prediction(inv, inl, pred.class_probs, sig), counts


def predict_keyframes(predictor: Predictor, sequences: list[Sequence], indices: list[int],
                      policy: str = "error") -> tuple[Prediction, list[int]]:
    """Algorithm 1, "predict the depth map, outlier mask, and semantic segmentation": batched, checked prediction
    for keyframe ``indices[i]`` of ``sequences[i]`` (grouped by sequence, order kept) -> (Prediction on the CPU,
    inverse depth and mask (n,H,W) float32, class probabilities (n,C,H,W) and sigma_ratio (n,H,W) or None; invalid
    pixels per element)."""
    parts: dict[int, tuple[list[int], Prediction]] = {}
    groups: dict[int, list[int]] = {}
    for pos, seq in enumerate(sequences):
        groups.setdefault(id(seq), []).append(pos)
    for key, positions in groups.items():
        seq = sequences[positions[0]]
        idx_here = [indices[p] for p in positions]
        parts[key] = (positions, *check_prediction(predictor.predict(seq, idx_here), seq, idx_here, predictor.name,
                                                   policy))
    B = len(sequences)
    invalid = [0] * B
    first = next(iter(parts.values()))[1]
    for positions, _, counts in parts.values():
        for p, c in zip(positions, counts):
            invalid[p] = c
    inv = torch.empty((B,) + tuple(first.inv_depth.shape[1:]), dtype=torch.float32)
    inl = torch.empty_like(inv)
    probs = None if first.class_probs is None else torch.empty((B,) + tuple(first.class_probs.shape[1:]))
    sigma = None if first.sigma_ratio is None else torch.empty_like(inv)
    for positions, pred, _ in parts.values():
        idx = torch.tensor(positions)
        inv[idx] = pred.inv_depth.float()
        inl[idx] = pred.inlier_prob.float()
        if probs is not None:
            if pred.class_probs is None:
                raise ValueError("predictor returned class probabilities for some sequences and not others")
            probs[idx] = pred.class_probs.float()
        if sigma is not None:
            if pred.sigma_ratio is None:
                raise ValueError("predictor returned sigma_ratio for some sequences and not others")
            sigma[idx] = pred.sigma_ratio.float()
    return Prediction(inv, inl, probs, sigma), invalid


def keyframe_depth_prior(pred: Prediction, setting: Setting, params: KeyframeParams, device) -> DepthState:
    """Algorithm 1, "initialize α, β, μ and σ from the predicted depth map and outlier mask" (§IV-A prior,
    keyframe_prior); the mask is the prediction with O.M., all ones without; σ0 / μ0 is the prediction's own
    sigma_ratio where it has one, params.sigma0_ratio otherwise: pred (B,H,W) -> DepthState (B,H,W)."""
    mask = pred.inlier_prob if setting.outlier_mask else torch.ones_like(pred.inlier_prob)
    ratio = params.sigma0_ratio if pred.sigma_ratio is None else pred.sigma_ratio.to(device)
    return keyframe_prior(pred.inv_depth.to(device), mask.to(device), ratio, params.alpha0_plus_beta0,
                          params.mask_eps)


def close_keyframes(st: BatchState, sel: Tensor, keep_maps: bool, on_keyframe, backend: Backend) -> None:
    """Append the KeyframeMap of the current keyframe of every snippet b with sel[b] (B,) bool to st.keyframes[b].

    keep_maps: keep its final μ, σ², inlier probability and prior in the map. on_keyframe(b, KeyframeMap): called
    with the maps filled; with it and without keep_maps, the maps are handed over instead of kept."""
    with_maps = keep_maps or on_keyframe is not None
    closing = torch.nonzero(sel).flatten()
    idx = closing.to(st.prior_mu.device)
    mu0, s0 = st.prior_mu.index_select(0, idx), st.prior.sigma2.index_select(0, idx)
    shift = dict(zip(closing.tolist(), posterior_shift(st.depth.mu.index_select(0, idx), mu0, s0).tolist()))
    share = dict(zip(closing.tolist(), converged_share(st.depth.sigma2.index_select(0, idx), mu0, s0).tolist()))
    for b in map(int, closing):
        kfm = KeyframeMap(
            frame=st.kf_frame[b],
            index=int(st.windows[b][st.kf_frame[b]]),
            T_c0_kf=st.T_w_kf[b].cpu().numpy().copy(),
            raw_labels=None if st.probs_raw is None else class_labels(st.probs_raw[b], backend),
            fused_labels=None if st.probs_fused is None else class_labels(st.probs_fused[b], backend),
            posterior_shift=float(shift[b]),
            converged_share=float(share[b]),
        )
        if with_maps:
            kfm.mu = st.depth.mu[b].cpu().numpy().copy()
            kfm.sigma2 = st.depth.sigma2[b].cpu().numpy().copy()
            kfm.inlier_prob = st.depth.inlier_probability[b].cpu().numpy().copy()
            kfm.prior_inlier_prob = st.prior.inlier_probability[b].cpu().numpy().copy()
            kfm.prior_mu = st.prior_mu[b].cpu().numpy().copy()
        if on_keyframe is not None:
            on_keyframe(b, kfm)
            if not keep_maps:
                kfm.mu = kfm.sigma2 = kfm.inlier_prob = kfm.prior_inlier_prob = kfm.prior_mu = None
        st.keyframes[b].append(kfm)


def insert_keyframes(st: BatchState, i: int, I_f: Tensor, sel: Tensor, predictor: Predictor, setting: Setting,
                     params: FrontendParams) -> None:
    """Algorithm 1, "insert a keyframe (I_i)" and "fuse the semantic class probabilities between the last keyframe
    and this keyframe", for every snippet b with sel[b] (B,) bool: frame i (image I_f (B,H,W), its tracked pose)
    becomes the keyframe, its prediction gives the prior (keyframe_depth_prior), and the last keyframe's class
    probabilities, propagated with its latest μ and the relative pose, are fused with the new ones (eq. 9)."""
    dev = st.I_kf.device
    sel_dev = sel.to(dev)
    sel_idx = [int(b) for b in torch.nonzero(sel).flatten()]
    pred, invalid = predict_keyframes(predictor, [st.sequences[b] for b in sel_idx],
                                      [int(st.windows[b][i]) for b in sel_idx], params.invalid_prediction)
    for b, c in zip(sel_idx, invalid):
        st.invalid_prediction_pixels[b] += c
    # the new predictions scattered into full-batch tensors (the others' values are computed, then not taken)
    idx = torch.tensor(sel_idx, device=dev)
    inv_depth = st.prior_mu.clone()
    inv_depth[idx] = pred.inv_depth.to(dev)
    inlier = torch.ones_like(st.prior_mu)
    inlier[idx] = pred.inlier_prob.to(dev)
    sigma = None
    if pred.sigma_ratio is not None:
        sigma = torch.full_like(st.prior_mu, params.keyframe.sigma0_ratio)
        sigma[idx] = pred.sigma_ratio.to(dev)
    prior = keyframe_depth_prior(Prediction(inv_depth, inlier, None, sigma), setting, params.keyframe, dev)
    if st.probs_raw is not None and pred.class_probs is not None:
        T_new_old = (G.invert_pose(st.T_w_c[:, i]) @ st.T_w_kf).to(torch.float32)
        raw = st.probs_raw.clone()
        raw[idx] = pred.class_probs.to(dev)
        fused = propagate_and_fuse(st.probs_fused, st.depth.mu, st.depth.inlier_probability, T_new_old, st.K, raw,
                                   params.semantics.min_inlier_prob)
        m4 = sel_dev[:, None, None, None]
        st.probs_raw = torch.where(m4, raw, st.probs_raw)
        st.probs_fused = torch.where(m4, fused, st.probs_fused)
    m = sel_dev[:, None, None]
    st.depth = st.depth.masked_update(prior, m)
    st.prior = st.prior.masked_update(prior, m)
    st.prior_mu = torch.where(m, inv_depth, st.prior_mu)
    st.I_kf = torch.where(m, I_f, st.I_kf)
    st.T_w_kf = torch.where(m, st.T_w_c[:, i], st.T_w_kf)
    st.ab = torch.where(sel_dev[:, None], torch.tensor([1.0, 0.0], dtype=torch.float32, device=dev), st.ab)
    st.frames_since_kf = torch.where(sel, torch.zeros_like(st.frames_since_kf), st.frames_since_kf)
    st.is_keyframe[:, i] = sel
    for b in sel_idx:
        st.kf_frame[b] = i
