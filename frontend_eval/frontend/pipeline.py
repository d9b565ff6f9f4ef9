"""Algorithm 1 of the paper, batch-first: B independent snippets (frame windows) run through the front-end at once.

For every snippet: the first frame is a keyframe (prediction -> prior); each following frame is tracked against the
keyframe (direct alignment, constant-motion guess), then -- with P.U. -- every keyframe pixel's inverse depth is
re-measured by the NCC grid search and fused by the Gaussian x Beta update; a new keyframe is inserted when the
keyframe criteria fire (frames since the keyframe, valid-pixel ratio, or a tracking failure), and the class
probabilities of the last keyframe are propagated onto it and fused (SemanticFusion).

Poses are returned relative to each snippet's first frame (``T_c0_c``, camera-to-first-camera). Keyframes are
inserted per snippet, so the B elements of a batch may switch keyframes at different frames; every tensor op runs
on all B at once with masks. A frame whose tracking failed keeps the constant-motion guess as its pose, is flagged
``failed`` with the reason, and becomes a new keyframe so that the snippet continues; any failed frame makes the
whole snippet a failed snippet for evaluation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from .. import geometry as G
from .. import native
from ..datasets.base import Sequence
from ..errors import DataError
from ..predictors.base import Prediction, Predictor
from .depth_filter import update_posterior
from .depth_search import discrete_depth_search
from .keyframe_prior import DepthState, keyframe_prior
from .params import FrontendParams
from .semantic_fusion import fuse_class_probs, propagate_class_probs
from .settings import Setting
from .tracking import track

__all__ = ["KeyframeMap", "SnippetResult", "run_snippets"]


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


@dataclass
class SnippetResult:
    """What the front-end produced for one snippet."""

    sequence: str
    indices: np.ndarray  # (L,) frame indices in the sequence
    setting: str
    T_c0_c: np.ndarray  # (L,4,4) camera-to-first-camera poses
    is_keyframe: np.ndarray  # (L,) bool
    valid_ratio: np.ndarray  # (L,) |V| ratio of the frame's tracking (1 for the first frame)
    photometric_error: np.ndarray  # (L,) mean weighted |residual| after tracking, intensity [0,1]
    iterations: np.ndarray  # (L,) Gauss-Newton/LM iterations
    a: np.ndarray  # (L,) affine gain against the keyframe
    b: np.ndarray  # (L,) affine offset against the keyframe
    frame_failed: np.ndarray  # (L,) bool
    reasons: list  # (L,) failure reason per frame, '' if none
    keyframes: list = field(default_factory=list)  # KeyframeMap, in order
    seconds: float = 0.0  # wall time of the batch this snippet ran in, divided by B
    stage_seconds: dict = field(default_factory=dict)  # the batch's host wall time per stage (read, tracking,
    #   depth_search, posterior_update, keyframes), divided by B; on CUDA these time kernel launches, not the kernels
    invalid_prediction_pixels: int = 0  # keyframe prediction pixels masked out (NaN/inf/<= 0), policy 'mask'

    @property
    def start(self) -> int:
        return int(self.indices[0])

    @property
    def failed(self) -> bool:
        return bool(self.frame_failed.any())

    @property
    def failure_reason(self) -> str:
        for i, r in enumerate(self.reasons):
            if r:
                return f"frame {int(self.indices[i])}: {r}"
        return ""

    @property
    def n_keyframes(self) -> int:
        return int(self.is_keyframe.sum())


def check_prediction(pred: Prediction, seq: Sequence, indices: list[int], predictor_name: str,
                     policy: str = "error") -> tuple[Prediction, list[int]]:
    """Validate a keyframe prediction against its sequence: wrong shape -> DataError naming the frame; NaN/inf or
    non-positive inverse depth, or a mask outside [0, 1] -> DataError (policy 'error') or those pixels masked out
    (inverse depth 0, inlier probability 0) and counted (policy 'mask'). Returns (prediction, bad pixels per frame)."""
    H, W = seq.height, seq.width
    if tuple(pred.inv_depth.shape[1:]) != (H, W):
        raise DataError(seq.root, f"predictor {predictor_name} returned {tuple(pred.inv_depth.shape[1:])} for frame "
                                  f"{indices[0]}, expected the working resolution {(H, W)}")
    inv, inl = pred.inv_depth, pred.inlier_prob
    a, m = inv.detach().cpu().numpy(), inl.detach().cpu().numpy()  # numpy: torch's bool ops are slow on the CPU
    with np.errstate(invalid="ignore"):
        bad_np = ~np.isfinite(a) | (a <= 0) | ~np.isfinite(m) | (m < 0) | (m > 1)
    counts = [int(c) for c in bad_np.reshape(len(bad_np), -1).sum(1)]
    if not any(counts):
        return pred, counts
    if policy == "error":
        b = next(k for k, c in enumerate(counts) if c)
        raise DataError(seq.root, f"predictor {predictor_name} gave {counts[b]} pixels of frame {indices[b]} with "
                                  "non-finite or non-positive inverse depth or a mask outside [0, 1] (set "
                                  "frontend.invalid_prediction: mask to mask them out instead)")
    bad = torch.from_numpy(bad_np).to(inv.device)
    inv = torch.where(bad, torch.zeros_like(inv), inv)
    inl = torch.where(bad, torch.zeros_like(inl), inl)
    return Prediction(inv, inl, pred.class_probs), counts


def _predict(predictor: Predictor, sequences: list[Sequence], indices: list[int],
             policy: str = "error") -> tuple[Prediction, list[int]]:
    """Batched, checked prediction for keyframe ``indices[i]`` of ``sequences[i]`` (grouped by sequence, order kept)
    -> (Prediction, invalid pixels per element)."""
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
    for positions, pred, _ in parts.values():
        idx = torch.tensor(positions)
        inv[idx] = pred.inv_depth.float()
        inl[idx] = pred.inlier_prob.float()
        if probs is not None:
            if pred.class_probs is None:
                raise ValueError("predictor returned class probabilities for some sequences and not others")
            probs[idx] = pred.class_probs.float()
    return Prediction(inv, inl, probs), invalid


def _prior(pred: Prediction, setting: Setting, params: FrontendParams, device) -> DepthState:
    """Keyframe prior of §IV-A; the mask is the prediction (O.M.) or all ones."""
    mask = pred.inlier_prob if setting.outlier_mask else torch.ones_like(pred.inlier_prob)
    kp = params.keyframe
    return keyframe_prior(pred.inv_depth.to(device), mask.to(device), kp.sigma0_ratio, kp.alpha0_plus_beta0, kp.mask_eps)


def _take(state: DepthState, new: DepthState, sel: Tensor) -> DepthState:
    """``state`` with the batch elements ``sel`` (B,) bool replaced by ``new`` (same B)."""
    m = sel[:, None, None]
    return DepthState(*(torch.where(m, getattr(new, k), getattr(state, k)) for k in ("mu", "sigma2", "alpha", "beta")))


def _argmax_labels(probs: Tensor | None, b: int) -> np.ndarray | None:
    """Labels of element b's class probabilities (C,H,W): the first class of highest probability, uint8 (H,W)."""
    if probs is None:
        return None
    if native.usable(probs):
        return native.argmax_classes(probs[b])
    # max(0).indices: the first maximal class like argmax(0), ~5x faster over the class dimension on the CPU
    return probs[b].max(0).indices.to(torch.uint8).cpu().numpy()


def _median_depth(mu: np.ndarray) -> float:
    """The lower median (as torch.median) of the depth 1/μ over the pixels with finite μ > 0; 1 where none."""
    v = mu[np.isfinite(mu) & (mu > 0)]
    if v.size == 0:
        return 1.0
    d = np.float32(1.0) / v
    k = (d.size - 1) // 2
    return float(np.partition(d, k)[k])


def _forward_guesses(T_init: Tensor, mu: Tensor, fractions) -> Tensor | None:
    """Extra initial guesses for a frame with no motion history (the first tracked frame of a snippet):
    translations along the keyframe's optical axis of f x median scene depth for each f in ``fractions`` (like DSO's
    multiple motion guesses; a forward-moving camera is otherwise often caught in a local minimum): -> (C,B,4,4)."""
    if not fractions:
        return None
    med = mu.new_tensor([_median_depth(m) for m in mu.detach().cpu().numpy()])
    guesses = []
    for f in fractions:
        T = T_init.clone()
        T[:, 2, 3] = T[:, 2, 3] - f * med  # X_f = X_kf - t: the camera moved forward by f * median depth
        guesses.append(T)
    return torch.stack(guesses)


def run_snippets(
    sequences: Sequence | list[Sequence],
    windows: list[np.ndarray],
    predictor: Predictor,
    setting: Setting,
    params: FrontendParams | None = None,
    device: str | torch.device = "cpu",
    keep_maps: bool = False,
    on_keyframe=None,
) -> list[SnippetResult]:
    """Algorithm 1 on B snippets at once: ``windows[b]`` (L frame indices, the same L for all) of ``sequences[b]``
    (one Sequence for all, or one per window; all at the same working resolution) -> B SnippetResults.

    keep_maps: keep each keyframe's final mu, sigma^2 and inlier probability (and its prior) in the results.
    on_keyframe(b, KeyframeMap): called when a keyframe is closed, with its maps filled; with it, the maps are
    handed over (e.g. written to disk) instead of kept, so a whole sequence runs in constant memory."""
    t_start = time.perf_counter()
    params = params or FrontendParams()
    device = torch.device(device)
    B = len(windows)
    if B == 0:
        return []
    seqs = list(sequences) if isinstance(sequences, (list, tuple)) else [sequences] * B
    if len(seqs) != B:
        raise ValueError(f"{len(seqs)} sequences for {B} windows")
    windows = [np.asarray(w, dtype=np.int64) for w in windows]
    L = len(windows[0])
    if any(len(w) != L for w in windows) or L < 1:
        raise ValueError("all windows of a batch must have the same length >= 1")

    dt = torch.float32

    frames_read: dict = {}  # (sequence, frame index) -> gray, the frames of the previous step

    def gray_at(i: int) -> Tensor:
        """Frame i of every snippet, gray, (B,H,W) on the device. Read lazily (a whole sequence never sits in
        memory); a frame read at the previous step is reused: overlapping snippets (stride 1) need frame j at
        step i in one snippet and at step i + 1 in the one that starts a frame earlier."""
        nonlocal frames_read
        now: dict = {}
        for b in range(B):
            key = (id(seqs[b]), int(windows[b][i]))
            if key not in now:
                now[key] = frames_read[key] if key in frames_read else seqs[b].gray(key[1])
        frames_read = now
        return torch.stack([torch.from_numpy(now[(id(seqs[b]), int(windows[b][i]))]) for b in range(B)]).to(device, dt)

    K = torch.stack([torch.as_tensor(seqs[b].K, dtype=dt) for b in range(B)]).to(device)

    eye = torch.eye(4, dtype=torch.float64, device=device)
    T_w_c = torch.full((B, L, 4, 4), float("nan"), dtype=torch.float64, device=device)
    T_w_c[:, 0] = eye
    is_kf = torch.zeros(B, L, dtype=torch.bool)
    is_kf[:, 0] = True
    valid_ratio = torch.ones(B, L)
    photo = torch.zeros(B, L)
    iters = torch.zeros(B, L, dtype=torch.int64)
    a_all = torch.ones(B, L)
    b_all = torch.zeros(B, L)
    failed = torch.zeros(B, L, dtype=torch.bool)
    reasons = [[""] * L for _ in range(B)]

    # keyframe state
    kf_frame = [0] * B
    policy = params.invalid_prediction
    pred, invalid_px = _predict(predictor, seqs, [int(w[0]) for w in windows], policy)
    state = _prior(pred, setting, params, device)
    prior_state = state
    prior_mu = pred.inv_depth.to(device)
    I_kf = gray_at(0)
    T_w_kf = T_w_c[:, 0].clone()
    probs_raw = None if pred.class_probs is None else pred.class_probs.to(device)
    probs_fused = probs_raw
    ab = torch.tensor([1.0, 0.0], dtype=dt, device=device).repeat(B, 1)
    since_kf = torch.zeros(B, dtype=torch.int64)
    keyframes: list[list[KeyframeMap]] = [[] for _ in range(B)]

    def close_keyframe(b: int) -> None:
        kfm = KeyframeMap(
            frame=kf_frame[b],
            index=int(windows[b][kf_frame[b]]),
            T_c0_kf=T_w_kf[b].cpu().numpy().copy(),
            raw_labels=_argmax_labels(probs_raw, b),
            fused_labels=_argmax_labels(probs_fused, b),
        )
        if keep_maps or on_keyframe is not None:
            kfm.mu = state.mu[b].cpu().numpy().copy()
            kfm.sigma2 = state.sigma2[b].cpu().numpy().copy()
            kfm.inlier_prob = state.inlier_probability[b].cpu().numpy().copy()
            kfm.prior_inlier_prob = prior_state.inlier_probability[b].cpu().numpy().copy()
            kfm.prior_mu = prior_mu[b].cpu().numpy().copy()
        if on_keyframe is not None:
            on_keyframe(b, kfm)
            if not keep_maps:
                kfm.mu = kfm.sigma2 = kfm.inlier_prob = kfm.prior_inlier_prob = kfm.prior_mu = None
        keyframes[b].append(kfm)

    tp, ds, kp = params.tracking, params.depth_search, params.keyframe
    stage = dict.fromkeys(("read", "tracking", "depth_search", "posterior_update", "keyframes"), 0.0)
    for i in range(1, L):
        t0 = time.perf_counter()
        I_f = gray_at(i)
        t1 = time.perf_counter()
        stage["read"] += t1 - t0
        # initial guess: constant motion (world frame, so keyframe switches do not matter) or the last pose
        T_prev = T_w_c[:, i - 1]
        if params.constant_motion and i >= 2:
            T_guess = G.orthonormalize_pose(T_prev @ (G.invert_pose(T_w_c[:, i - 2]) @ T_prev))
        else:
            T_guess = T_prev
        T_f_kf_init = (G.invert_pose(T_guess) @ T_w_kf).to(dt)
        weights = state.inlier_probability if setting.down_weighting else None
        has_history = params.constant_motion and i >= 2
        guesses = None if has_history else _forward_guesses(T_f_kf_init, state.mu, params.initial_forward_guesses)
        res = track(I_f, I_kf, state.mu, K, weights=weights, T_f_kf_init=T_f_kf_init, ab_init=ab, params=tp,
                    extra_guesses=guesses)
        ok = ~res.failed.cpu()
        t2 = time.perf_counter()
        stage["tracking"] += t2 - t1
        okd = ok.to(device)
        T_f_kf = torch.where(okd[:, None, None], res.T_f_kf, T_f_kf_init)
        T_tracked = G.orthonormalize_pose(T_w_kf @ G.invert_pose(G.orthonormalize_pose(T_f_kf.double())))
        T_w_c[:, i] = torch.where(okd[:, None, None], T_tracked, T_guess)
        ab = torch.where(okd[:, None], torch.stack([res.a, res.b], -1), ab)
        valid_ratio[:, i] = res.valid_ratio.cpu()
        photo[:, i] = res.photometric_error.cpu()
        iters[:, i] = res.iterations.cpu()
        a_all[:, i], b_all[:, i] = ab[:, 0].cpu(), ab[:, 1].cpu()
        failed[:, i] = ~ok
        for b in range(B):
            reasons[b][i] = res.reasons[b]

        if setting.posterior_update:
            search = discrete_depth_search(
                I_kf, I_f, state.mu, state.sigma, T_f_kf, K, a=ab[:, 0], b=ab[:, 1],
                n_samples=ds.n_samples, min_inv_depth=ds.min_inv_depth, ncc_threshold=ds.ncc_threshold,
                min_patch_std=ds.min_patch_std, patch_depth=ds.patch_depth, tau_lambda_px=ds.tau_lambda_px,
                n_sigma=ds.n_sigma, cpu_chunk_pixels=ds.cpu_chunk_pixels,
            )
            t3 = time.perf_counter()
            stage["depth_search"] += t3 - t2
            has = search.has_measurement & okd[:, None, None]
            failed_match = search.failed_match & okd[:, None, None]
            state = update_posterior(state, search.measurement, search.tau2, has, params.posterior.inv_depth_range,
                                     failed_match=failed_match,
                                     svo_failed_match_penalty=params.posterior.failed_match_penalty,
                                     min_sigma2=params.posterior.min_sigma2)
            stage["posterior_update"] += time.perf_counter() - t3

        since_kf += 1
        new_kf = (since_kf >= kp.max_frames) | (res.valid_ratio.cpu() < kp.min_valid_ratio) | ~ok
        if i == L - 1 or not bool(new_kf.any()):
            continue
        t4 = time.perf_counter()
        sel = new_kf.to(device)
        sel_idx = [b for b in range(B) if bool(new_kf[b])]
        for b in sel_idx:
            close_keyframe(b)
        pred_new, bad_new = _predict(predictor, [seqs[b] for b in sel_idx], [int(windows[b][i]) for b in sel_idx],
                                     policy)
        for b, c in zip(sel_idx, bad_new):
            invalid_px[b] += c
        # scatter the new predictions into full-batch tensors
        full_inv = prior_mu.clone()
        full_inl = torch.ones_like(prior_mu)
        idx = torch.tensor(sel_idx, device=device)
        full_inv[idx] = pred_new.inv_depth.to(device)
        full_inl[idx] = pred_new.inlier_prob.to(device)
        new_pred = Prediction(full_inv, full_inl)
        new_state = _prior(new_pred, setting, params, device)
        if probs_raw is not None and pred_new.class_probs is not None:
            T_new_old = (G.invert_pose(T_w_c[:, i]) @ T_w_kf).to(dt)
            prop, has_prior = propagate_class_probs(probs_fused, state.mu, state.inlier_probability, T_new_old, K,
                                                    params.semantics.min_inlier_prob)
            raw_new = probs_raw.clone()
            raw_new[idx] = pred_new.class_probs.to(device)
            fused_new = fuse_class_probs(prop, raw_new, has_prior)
            m4 = sel[:, None, None, None]
            probs_raw = torch.where(m4, raw_new, probs_raw)
            probs_fused = torch.where(m4, fused_new, probs_fused)
        state = _take(state, new_state, sel)
        prior_state = _take(prior_state, new_state, sel)
        prior_mu = torch.where(sel[:, None, None], full_inv, prior_mu)
        I_kf = torch.where(sel[:, None, None], I_f, I_kf)
        T_w_kf = torch.where(sel[:, None, None], T_w_c[:, i], T_w_kf)
        ab = torch.where(sel[:, None], torch.tensor([1.0, 0.0], dtype=dt, device=device), ab)
        since_kf = torch.where(new_kf, torch.zeros_like(since_kf), since_kf)
        is_kf[:, i] = new_kf
        for b in sel_idx:
            kf_frame[b] = i
        stage["keyframes"] += time.perf_counter() - t4

    for b in range(B):
        close_keyframe(b)
    seconds = (time.perf_counter() - t_start) / B
    T_np = T_w_c.cpu().numpy()
    out = []
    for b in range(B):
        out.append(SnippetResult(
            sequence=seqs[b].name,
            indices=windows[b],
            setting=setting.name,
            T_c0_c=T_np[b],
            is_keyframe=is_kf[b].numpy(),
            valid_ratio=valid_ratio[b].numpy(),
            photometric_error=photo[b].numpy(),
            iterations=iters[b].numpy(),
            a=a_all[b].numpy(),
            b=b_all[b].numpy(),
            frame_failed=failed[b].numpy(),
            reasons=reasons[b],
            keyframes=keyframes[b],
            seconds=seconds,
            stage_seconds={k: v / B for k, v in stage.items()},
            invalid_prediction_pixels=invalid_px[b],
        ))
    return out
