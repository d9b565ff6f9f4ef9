"""Algorithm 1 of the paper, batch-first: B independent snippets (frame windows) run through the front-end at once.

For every snippet: the first frame is a keyframe (prediction -> prior); each following frame is tracked against the
keyframe (direct alignment, constant-motion guess), then -- with P.U. -- every keyframe pixel's inverse depth is
re-measured by the NCC grid search and fused by the Gaussian x Beta update; a new keyframe is inserted when the
keyframe criteria fire (frames since the keyframe, valid-pixel ratio, or a tracking failure), and the class
probabilities of the last keyframe are propagated onto it and fused (SemanticFusion).

Algorithm 1, line by line:
  insert a keyframe (I_1)                     predict_keyframes, keyframe_depth_prior, BatchState.start
  estimate T_i against the keyframe           track_frame (constant-motion guess, eq. 5 direct alignment)
  update the depth map of the keyframe        search_keyframe_depth (eq. 6 NCC grid search)   [P.U.]
  update α, β, μ, σ of every keyframe pixel   update_keyframe_depth (Vogiatzis & Hernández)   [P.U.]
  the keyframe criteria are satisfied         keyframe_due (§IV-E, plus a tracking failure)
  insert a keyframe (I_i); fuse semantics     close_keyframes, insert_keyframes (eq. 9)

Poses are returned relative to each snippet's first frame (``T_c0_c``, camera-to-first-camera). Keyframes are
inserted per snippet, so the B elements of a batch may switch keyframes at different frames; every tensor op runs
on all B at once with masks. Every frame may start from several poses (the guess, a fan of rotated guesses, forward
guesses without a motion history); a frame whose tracking failed is tried once more from a wider fan
(_retry_failed), and if that fails too it keeps the guess as its pose, is flagged ``failed`` with the reason, and
becomes a new keyframe so that the snippet continues; any failed frame makes the whole snippet a failed snippet for
evaluation.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .. import geometry as G
from ..datasets.base import Sequence
from ..predictors.base import Predictor
from .backend import Backend, select_backend
from .batch_state import BatchState, FrameReader
from .depth_filter import update_posterior, updated_parts
from .depth_search import DepthSearchResult, discrete_depth_search
from .keyframes import close_keyframes, insert_keyframes, keyframe_depth_prior, keyframe_due, predict_keyframes
from .params import DepthSearchParams, FrontendParams, PosteriorParams
from .pyramid import median_depth, valid_inverse_depth
from .settings import Setting
from .tracking import DATA_FAILURES, TrackingResult, constant_motion_guess, track

__all__ = ["SnippetResult", "run_snippets"]

log = logging.getLogger(__name__)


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
    translation_condition: np.ndarray  # (L,) health.translation_condition of the frame's tracking (1 for frame 0)
    a: np.ndarray  # (L,) affine gain against the keyframe
    b: np.ndarray  # (L,) affine offset against the keyframe
    frame_failed: np.ndarray  # (L,) bool
    reasons: list  # (L,) failure reason per frame, '' if none
    keyframes: list = field(default_factory=list)  # KeyframeMap, in order
    seconds: float = 0.0  # wall time of the batch this snippet ran in, divided by B
    stage_seconds: dict = field(default_factory=dict)  # the batch's host wall time per stage (read, tracking,
    #   depth_search, posterior_update, keyframes), divided by B; on CUDA these time kernel launches, not the kernels
    invalid_prediction_pixels: int = 0  # keyframe prediction pixels masked out (NaN/inf/<= 0), policy 'mask'
    backend: str = ""  # the path the front-end's steps took and why, e.g. "native (C kernels ...)"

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


def _forward_guesses(T_init: Tensor, mu: Tensor, fractions) -> Tensor | None:
    """Extra initial guesses for a frame with no motion history (the first tracked frame of a snippet):
    translations along the keyframe's optical axis of f x median scene depth for each f in ``fractions`` (like DSO's
    multiple motion guesses; a forward-moving camera is otherwise often caught in a local minimum): -> (C,B,4,4)."""
    if not fractions:
        return None
    mu_cpu = mu.detach().cpu()  # on the CPU: the same numbers whatever the device
    med = median_depth(mu_cpu, valid_inverse_depth(mu_cpu))  # lower median of 1/μ over usable μ, NaN where none
    med = torch.where(torch.isnan(med), torch.ones_like(med), med).to(mu.device)  # 1 where none
    guesses = []
    for f in fractions:
        T = T_init.clone()
        T[:, 2, 3] = T[:, 2, 3] - f * med  # X_f = X_kf - t: the camera moved forward by f * median depth
        guesses.append(T)
    return torch.stack(guesses)


def _rotation_guesses(T_init: Tensor, angles_deg) -> Tensor | None:
    """Extra initial guesses against fast rotation (DSO's fan of rotation perturbations): T_init (B,4,4) turned by
    ±angle about the current camera's x, y and z axes for each angle in ``angles_deg``, R_δ T_init -> (6·n,B,4,4)."""
    if not angles_deg:
        return None
    eye = torch.zeros(6, dtype=torch.float64)
    guesses = []
    for ang in angles_deg:
        for axis in range(3):
            for sign in (1.0, -1.0):
                xi = eye.clone()
                xi[3 + axis] = sign * float(np.radians(ang))
                R = G.se3_exp(xi[None]).to(T_init.device, T_init.dtype)
                guesses.append(R @ T_init)
    return torch.stack(guesses)


def _extra_guesses(T_init: Tensor, mu: Tensor, history: bool, params: FrontendParams) -> Tensor | None:
    """Every extra start of a frame: the forward guesses without a motion history, the rotation fan always."""
    parts = [g for g in (None if history else _forward_guesses(T_init, mu, params.initial_forward_guesses),
                         _rotation_guesses(T_init, params.rotation_guesses_deg)) if g is not None]
    return torch.cat(parts) if parts else None


def _retry_failed(res: TrackingResult, inputs: tuple, T_init: Tensor, T_last: Tensor, params: FrontendParams,
                  backend: Backend) -> TrackingResult:
    """Track the failed elements of ``res`` once more (DSO's recovery: try more starts before giving a frame up):
    from the guess T_init, the last pose T_last (zero motion) and the guess turned by each retry angle about each
    axis, chosen over the two coarsest levels, from a = 1, b = 0. inputs: (I_f, I_kf, μ, K, weights or None), all
    (B, ...). Where the retry succeeds its result replaces the failure (iterations add up) -> TrackingResult."""
    redo = [b for b, r in enumerate(res.reasons) if r and not r.startswith(DATA_FAILURES)]
    if not redo or not params.retry_rotation_guesses_deg:
        return res
    dev = T_init.device
    idx = torch.tensor(redo, dtype=torch.long, device=dev)
    I_f, I_kf, mu, K, weights = (None if x is None else x.index_select(0, idx) for x in inputs)
    T0 = T_init.index_select(0, idx)
    guesses = torch.cat([T_last.index_select(0, idx).to(T0.dtype)[None],
                         _rotation_guesses(T0, params.retry_rotation_guesses_deg)])
    tp = dataclasses.replace(params.tracking, multistart_levels=min(2, params.tracking.pyramid_levels))
    sub = track(I_f, I_kf, mu, K, weights=weights, T_f_kf_init=T0, params=tp, extra_guesses=guesses, backend=backend)
    fixed = [k for k in range(len(redo)) if not sub.reasons[k]]
    log.debug("tracking retried %d failed pair(s), %d recovered", len(redo), len(fixed))
    if not fixed:
        return res
    out = dataclasses.replace(res, reasons=list(res.reasons))
    src = torch.tensor(fixed, dtype=torch.long)
    dst = torch.tensor([redo[k] for k in fixed], dtype=torch.long)
    for f in dataclasses.fields(TrackingResult):
        if f.name == "reasons":
            continue
        whole, part = getattr(out, f.name).clone(), getattr(sub, f.name)
        part = part.index_select(0, src.to(part.device))
        if f.name == "iterations":
            part = part + whole.index_select(0, dst.to(whole.device))
        whole[dst.to(whole.device)] = part.to(whole.dtype)
        setattr(out, f.name, whole)
    for k in fixed:
        out.reasons[redo[k]] = ""
    return out


class TrackedFrame(NamedTuple):
    """What tracking frame i hands to the later steps of Algorithm 1."""

    result: TrackingResult  # the alignment of every snippet (NaN pose, a, b where it failed)
    T_f_kf: Tensor  # (B,4,4) float32 keyframe -> frame: the tracked pose, the initial guess where tracking failed
    ok: Tensor  # (B,) bool, CPU: tracking succeeded


def track_frame(st: BatchState, i: int, I_f: Tensor, setting: Setting, params: FrontendParams,
                backend: Backend) -> TrackedFrame:
    """Algorithm 1, "estimate T_i for I_i against the keyframe": eq. 5 direct alignment of frame i (I_f (B,H,W)) to
    each snippet's keyframe, weighted by E[ρ] = α/(α+β) with D.W. (else uniformly), from the constant-motion guess
    (DSO) of the last two poses, or -- without a motion history -- the last pose plus forward guesses. Records in st
    the frame's pose (the guess where tracking failed), a, b and diagnostics, and one more frame since the keyframe."""
    dev = st.I_kf.device
    history = params.constant_motion and i >= 2  # the two poses the constant-motion model needs
    if history:  # camera-to-first-camera poses, so keyframe switches do not matter
        T_guess = G.orthonormalize_pose(constant_motion_guess(st.T_w_c[:, i - 1], st.T_w_c[:, i - 2]))
    else:
        T_guess = st.T_w_c[:, i - 1]
    T_f_kf_init = (G.invert_pose(T_guess) @ st.T_w_kf).to(torch.float32)
    weights = st.depth.inlier_probability if setting.down_weighting else None
    guesses = _extra_guesses(T_f_kf_init, st.depth.mu, history, params)
    res = track(I_f, st.I_kf, st.depth.mu, st.K, weights=weights, T_f_kf_init=T_f_kf_init, ab_init=st.ab,
                params=params.tracking, extra_guesses=guesses, backend=backend)
    if bool(res.failed.any()):
        T_last = (G.invert_pose(st.T_w_c[:, i - 1]) @ st.T_w_kf).to(torch.float32)
        res = _retry_failed(res, (I_f, st.I_kf, st.depth.mu, st.K, weights), T_f_kf_init, T_last, params, backend)
    ok = ~res.failed.cpu()
    okd = ok.to(dev)
    T_f_kf = torch.where(okd[:, None, None], res.T_f_kf, T_f_kf_init)
    T_tracked = G.orthonormalize_pose(st.T_w_kf @ G.invert_pose(G.orthonormalize_pose(T_f_kf.double())))
    st.T_w_c[:, i] = torch.where(okd[:, None, None], T_tracked, T_guess)
    st.ab = torch.where(okd[:, None], torch.stack([res.a, res.b], -1), st.ab)
    st.valid_ratio[:, i] = res.valid_ratio.cpu()
    st.photometric_error[:, i] = res.photometric_error.cpu()
    st.iterations[:, i] = res.iterations.cpu()
    st.translation_condition[:, i] = res.translation_condition.cpu()
    st.a[:, i], st.b[:, i] = st.ab[:, 0].cpu(), st.ab[:, 1].cpu()
    st.failed[:, i] = ~ok
    for b, reason in enumerate(res.reasons):
        st.reasons[b][i] = reason
    st.frames_since_kf += 1
    return TrackedFrame(res, T_f_kf, ok)


def search_keyframe_depth(st: BatchState, I_f: Tensor, tracked: TrackedFrame, params: DepthSearchParams,
                          backend: Backend) -> DepthSearchResult:
    """Algorithm 1, "update the depth map of the keyframe given T_i": eq. 6, each keyframe pixel's inverse depth
    re-measured by the 3x3 NCC grid search over μ ± n_sigma·σ in frame i (I_f (B,H,W)) at the tracked pose and
    affine a, b, with its variance τ² = (δd/δλ)² τ_λ² (eq. 8, one pixel along the epipolar line) -> (B,H,W) each."""
    return discrete_depth_search(st.I_kf, I_f, st.depth.mu, st.depth.sigma, tracked.T_f_kf, st.K, a=st.ab[:, 0],
                                 b=st.ab[:, 1], backend=backend, **params.search_options())


def update_keyframe_depth(st: BatchState, search: DepthSearchResult, tracked: TrackedFrame, params: PosteriorParams,
                          backend: Backend) -> None:
    """Algorithm 1, "update α, β, μ and σ for each pixel in the keyframe": the Gaussian x Beta posterior update
    (§IV-D, Vogiatzis & Hernández 2011) of st.depth with the search's measurements, SVO's penalty on failed matches,
    of the factors params.parts names; a frame whose tracking failed measures nothing."""
    okd = tracked.ok.to(st.I_kf.device)[:, None, None]
    after = update_posterior(st.depth, search.measurement, search.tau2, search.has_measurement & okd,
                             params.inv_depth_range, failed_match=search.failed_match & okd,
                             svo_failed_match_penalty=params.failed_match_penalty, min_sigma2=params.min_sigma2,
                             backend=backend)
    st.depth = updated_parts(st.depth, after, params.parts.value)


class StageClock:
    """Host wall time per stage of a run, summed over its frames (on CUDA it times kernel launches, not kernels)."""

    STAGES = ("read", "tracking", "depth_search", "posterior_update", "keyframes")

    def __init__(self):
        self.seconds = dict.fromkeys(self.STAGES, 0.0)

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        yield
        self.seconds[stage] += time.perf_counter() - t0


def run_snippets(
    sequences: Sequence | list[Sequence],
    windows: list[np.ndarray],
    predictor: Predictor,
    setting: Setting,
    params: FrontendParams | None = None,
    device: str | torch.device = "cpu",
    keep_maps: bool = False,
    on_keyframe=None,
    backend: Backend | None = None,
) -> list[SnippetResult]:
    """Algorithm 1 on B snippets at once: ``windows[b]`` (L frame indices, the same L for all) of ``sequences[b]``
    (one Sequence for all, or one per window; all at the same working resolution) -> B SnippetResults.

    keep_maps: keep each keyframe's final mu, sigma^2 and inlier probability (and its prior) in the results.
    on_keyframe(b, KeyframeMap): called when a keyframe is closed, with its maps filled; with it, the maps are
    handed over (e.g. written to disk) instead of kept, so a whole sequence runs in constant memory.
    backend: the path every step takes (default: select_backend(device, params.tracking.accumulate_float64))."""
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
    backend = backend or select_backend(device, params.tracking.accumulate_float64)
    log.debug("front-end: %d snippets of %d frames, setting %s, backend %s", B, L, setting.name, backend)

    K = torch.stack([torch.as_tensor(s.K, dtype=torch.float32) for s in seqs]).to(device)
    read = FrameReader(seqs, windows, device)
    pred, invalid = predict_keyframes(predictor, seqs, [int(w[0]) for w in windows], params.invalid_prediction)
    prior = keyframe_depth_prior(pred, setting, params.keyframe, device)
    probs = None if pred.class_probs is None else pred.class_probs.to(device)
    st = BatchState.start(seqs, windows, K, read(0), prior, pred.inv_depth.to(device), probs, invalid)
    clock = StageClock()
    for i in range(1, L):
        with clock("read"):
            I_f = read(i)
        with clock("tracking"):
            tracked = track_frame(st, i, I_f, setting, params, backend)
        if setting.posterior_update:
            with clock("depth_search"):
                search = search_keyframe_depth(st, I_f, tracked, params.depth_search, backend)
            with clock("posterior_update"):
                update_keyframe_depth(st, search, tracked, params.posterior, backend)
        due = keyframe_due(st.frames_since_kf, st.valid_ratio[:, i], st.failed[:, i], params.keyframe)
        if i < L - 1 and bool(due.any()):
            with clock("keyframes"):
                close_keyframes(st, due, keep_maps, on_keyframe, backend)
                insert_keyframes(st, i, I_f, due, predictor, setting, params)
    close_keyframes(st, torch.ones(B, dtype=torch.bool), keep_maps, on_keyframe, backend)
    return _results(st, setting, backend, clock, (time.perf_counter() - t_start) / B)


def _results(st: BatchState, setting: Setting, backend: Backend, clock: StageClock,
             seconds: float) -> list[SnippetResult]:
    """One SnippetResult per snippet of the finished batch state; seconds and stage times per snippet."""
    B = len(st.windows)
    T_np = st.T_w_c.cpu().numpy()
    return [
        SnippetResult(
            sequence=st.sequences[b].name,
            indices=st.windows[b],
            setting=setting.name,
            T_c0_c=T_np[b],
            is_keyframe=st.is_keyframe[b].numpy(),
            valid_ratio=st.valid_ratio[b].numpy(),
            photometric_error=st.photometric_error[b].numpy(),
            iterations=st.iterations[b].numpy(),
            translation_condition=st.translation_condition[b].numpy(),
            a=st.a[b].numpy(),
            b=st.b[b].numpy(),
            frame_failed=st.failed[b].numpy(),
            reasons=st.reasons[b],
            keyframes=st.keyframes[b],
            seconds=seconds,
            stage_seconds={k: v / B for k, v in clock.seconds.items()},
            invalid_prediction_pixels=st.invalid_prediction_pixels[b],
            backend=str(backend),
        )
        for b in range(B)
    ]
