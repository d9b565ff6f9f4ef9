"""A keyframe prior measured from the video itself (``multiview:INNER``): the plane sweep of ``frontend-eval
pseudo-labels`` over the keyframe's neighbours, with their poses from ORB features (no ground truth), where it is
confident; another predictor's prediction (the shipped network, say) everywhere else.

On frames no network saw, a single-image network's depth is about 20 % off (results/cnn/real); the sweep's confident
pixels are about 2–3 %, on half of a KITTI frame. So the prior says per pixel how good it is (``sigma_ratio``): the
measured pixels narrow, the network's wide, and their inlier probability lowered by ``filled_inlier_scale`` so that
tracking leans on what was measured. The output stays in the inner prediction's units: the sweep's inverse depth (in
1 / frame step under ORB poses) is scaled to the inner one by the median ratio over the measured pixels.

The keyframe's window (``window``): ``centred`` reaches ``radius`` frames to each side, so a front-end using this prior
waits ``radius`` frames after a keyframe before it has its prior (as a delayed-keyframe system does), and the sweep
sees the frames that the keyframe is then tracked against; ``past`` takes the 2 ``radius`` frames before the keyframe,
what an online front-end has already seen, so the posterior update measures from frames the prior never saw. Where
the window's ORB poses fail or too few pixels are confident (or, ``past``, the sequence has started too recently), the
frame falls back to the inner prediction with ``sigma_filled`` everywhere (a warning names the frame and why). The
sweep runs on the predictor's device (``run --device cuda``: the GPU); ORB and its bundle adjustment on the CPU.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..baselines.frame_store import FrameStore
from ..datasets.base import Sequence, load_gray, scale_intrinsics
from ..mvs.plane_sweep import PlaneSweepParams
from ..mvs.pseudo_labels import FrameLabel, PseudoLabelParams, label_frame, orb_resolution, past_window, window
from ..validation import check_rules
from .base import FramePrediction, Prediction, Predictor, stack_predictions

__all__ = ["WINDOWS", "MultiViewParams", "MultiViewPredictor", "combine"]

WINDOWS = ("centred", "past")

_RULES = [
    ("radius", lambda v: v < 1, ">= 1"),
    ("window", lambda v: v not in WINDOWS, f"one of {', '.join(WINDOWS)}"),
    ("sigma_measured", lambda v: not v > 0, "> 0"),
    ("sigma_filled", lambda v: not v > 0, "> 0"),
    ("filled_inlier_scale", lambda v: not 0 <= v <= 1, "in [0, 1]"),
    ("min_confident", lambda v: not 0 <= v < 1, "in [0, 1)"),
]
_MESSAGE = "predictor.multiview: {name} must be {rule} (got {value!r})"


@dataclass(frozen=True)
class MultiViewParams:
    """Options of the multiview predictor; ``sweep``: the plane sweep's, also for pseudo-labels (KITTI defaults)."""

    radius: int = 2  # neighbours on each side of the keyframe swept against (10 Hz KITTI: 2), count
    window: str = "centred"  # 'centred': radius frames each side; 'past': the 2 radius frames before the keyframe
    sigma_measured: float = 0.03  # sigma0 / mu0 of a pixel the sweep measured (its median error on KITTI 07: 2-3 %), -
    sigma_filled: float = 0.2  # sigma0 / mu0 of the others, the inner prediction's (the shipped network on an unseen
    # street: 0.20-0.23), -
    filled_inlier_scale: float = 0.5  # the inner mask is multiplied by this where the sweep measured nothing, -
    min_confident: float = 0.05  # a frame with a smaller share of measured pixels falls back to the inner prediction
    # alone, fraction
    sweep: PlaneSweepParams = field(default_factory=PlaneSweepParams)

    def __post_init__(self):
        check_rules(self, _RULES, _MESSAGE)

    def labels(self) -> PseudoLabelParams:
        """The pseudo-label parameters of the sweep (ORB poses)."""
        return PseudoLabelParams(radius=self.radius, poses="orb", min_confident=self.min_confident, sweep=self.sweep)


def combine(inner: FramePrediction, label: FrameLabel, params: MultiViewParams) -> FramePrediction:
    """The multiview prior of one frame: ρ = s·ρ_sweep where the sweep measured, ρ_inner elsewhere, s = median over
    the measured pixels of ρ_inner / ρ_sweep; σ0/μ0 sigma_measured there and sigma_filled elsewhere; the inner mask,
    times filled_inlier_scale where nothing was measured. Without a label: the inner prediction, sigma_filled."""
    shape = inner.inv_depth.shape
    if label.inv_depth is None:
        return FramePrediction(inner.inv_depth, inner.inlier_prob, inner.class_probs,
                               np.full(shape, params.sigma_filled, np.float32))
    if label.inv_depth.shape != shape:
        raise ValueError(f"multiview: the sweep's inverse depth is {label.inv_depth.shape}, the inner prediction's "
                         f"{shape}")
    conf = label.confident
    s = float(np.median(inner.inv_depth[conf] / label.inv_depth[conf]))
    inv = np.where(conf, s * label.inv_depth, inner.inv_depth).astype(np.float32)
    sigma = np.where(conf, params.sigma_measured, params.sigma_filled).astype(np.float32)
    mask = np.where(conf, inner.inlier_prob, inner.inlier_prob * params.filled_inlier_scale).astype(np.float32)
    return FramePrediction(inv, mask, inner.class_probs, sigma)


class MultiViewPredictor(Predictor):
    """``multiview:INNER``: ``combine`` of the inner predictor's prediction and the keyframe's plane sweep."""

    def __init__(self, inner: Predictor, params: MultiViewParams | None = None, device: str | None = None):
        from ..runtime import resolve_device

        self.inner = inner
        self.params = params or MultiViewParams()
        self.device = resolve_device(device or "cpu")  # where the plane sweep runs (ORB stays on the CPU)
        self.name = f"multiview:{inner.name}"
        self.needs_ground_truth = inner.needs_ground_truth
        self.fallbacks: dict[tuple[str, int], str] = {}  # (sequence, frame) -> why the sweep gave nothing
        self._stores: tuple | None = None  # (sequence, its stores at the working resolution and ORB's, ORB's K)

    def check(self, sequence: Sequence) -> None:
        """The inner predictor's check."""
        self.inner.check(sequence)

    def frames(self, index: int, n: int) -> list[int]:
        """The window keyframe ``index`` of an ``n``-frame sequence is swept over (``window``)."""
        if self.params.window == "past":
            return past_window(index, self.params.radius)
        return window(index, n, self.params.radius)

    def stores(self, sequence: Sequence) -> tuple[FrameStore, FrameStore, np.ndarray]:
        """The frame stores of ``sequence`` (the last one swept: a new sequence replaces them), at the working
        resolution and at ORB's (the same store where they coincide), and the intrinsics at ORB's: consecutive
        keyframes' windows overlap, so each frame is read and ORB-detected once."""
        if self._stores is None or self._stores[0] is not sequence:
            hw = (int(sequence.height), int(sequence.width))
            own = orb_resolution(sequence)
            images = getattr(sequence, "images", None)
            labels = self.params.labels()
            keep = 2 * (2 * self.params.radius + 1)  # a window (either kind) and the next one's
            work = FrameStore(sequence.gray, labels.orb, keep)
            if own != hw and images is not None:
                orb = FrameStore(lambda j: load_gray(images[j], own), labels.orb, keep)
                orb_K = scale_intrinsics(np.asarray(sequence.K, np.float64), hw, own)
            else:
                orb, orb_K = work, np.asarray(sequence.K, np.float64)
            self._stores = (sequence, work, orb, orb_K)
        return self._stores[1:]

    def sweep(self, sequence: Sequence, index: int) -> FrameLabel:
        """The plane sweep of keyframe ``index`` over its window at the working resolution, poses from ORB on the
        images at their own resolution where the sequence reads image files (as ``frontend-eval pseudo-labels``:
        at KITTI's 128x416 ORB's poses are far worse); a warning names a frame that gets no measurement, once."""
        frames = self.frames(index, len(sequence))
        work, orb, orb_K = self.stores(sequence)
        grays = {j: work.image(j) for j in frames}
        orb_grays, feats = {j: orb.uint8(j) for j in frames}, {j: orb.features(j) for j in frames}
        label = label_frame(index, sequence, grays, orb_grays, orb_K, self.params.labels(), frames, feats,
                            self.device)
        if label.inv_depth is None and (sequence.name, index) not in self.fallbacks:
            self.fallbacks[(sequence.name, index)] = label.reason
            warnings.warn(f"{self.name}: frame {index} of {sequence.name!r} has the inner prediction only "
                          f"({label.reason})", UserWarning, stacklevel=3)
        return label

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """The inner prediction of keyframe ``index`` with the sweep's measurements put in (``combine``)."""
        return combine(self.inner.predict_frame(sequence, index), self.sweep(sequence, index), self.params)

    def predict(self, sequence: Sequence, indices: list[int]) -> Prediction:
        """The inner predictor's batched prediction, each frame combined with its sweep."""
        pred = self.inner.predict(sequence, indices)

        def frame(k: int) -> FramePrediction:
            probs = None if pred.class_probs is None else pred.class_probs[k].numpy()
            return FramePrediction(pred.inv_depth[k].numpy(), pred.inlier_prob[k].numpy(), probs)

        return stack_predictions([combine(frame(k), self.sweep(sequence, int(i)), self.params)
                                  for k, i in enumerate(indices)])
