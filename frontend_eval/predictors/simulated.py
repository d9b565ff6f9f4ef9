"""CNN-like keyframe predictions simulated from a synthetic sequence's ground truth, with configurable error levels.

Stands in for the paper's DispNet depth / outlier-mask / segmentation networks (§V-A, Fig. 2) on synthetic data:

- inverse depth: 1/depth_gt, blurred across depth discontinuities (a CNN's smooth edges), times a smooth
  low-frequency multiplicative error field exp(a·F(x)), times a log-normal global scale s = exp(σ·z) per keyframe;
  sky / no-depth pixels get 1/far_depth_m;
- outlier mask (expected inlier probability): low on moving objects (dynamic_gt, whole objects missed at a rate,
  their outlines jittered), on occlusion boundaries (depth discontinuities, dilated) and on thin structures (poles,
  traffic signs / lights, and lane markings found as thin bright road texture by a white top-hat), then smoothed
  and perturbed with smooth noise, as in Fig. 2;
- semantics: softmax of strength·(C·onehot) + smooth noise, C a confusion matrix favouring plausible mix-ups
  (road↔sidewalk, vegetation↔terrain, car↔truck, wall↔door, table↔desk, …).

Every random draw is seeded by (seed, sequence name, frame index, component), so a keyframe's prediction does not
depend on the batch it is predicted in.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, fields

import cv2
import numpy as np

from ..datasets.base import IGNORE_LABEL, Frame, Sequence
from ..errors import ConfigError, DataError
from .base import FramePrediction, Predictor, softmax
from .maps import depth_discontinuities, dilate, smooth_noise, upsampled_noise

__all__ = [
    "CONFUSABLE",
    "SimulatedPredictor",
    "SimulatedPredictorParams",
    "confusion_matrix",
    "drawn_scale",
    "frame_rng",
    "simulate_class_probs",
    "simulate_inlier_prob",
    "simulate_inv_depth",
]

# Plausible confusions of a segmentation CNN, by class name (Cityscapes-19 and ScanNet-20); symmetric.
CONFUSABLE = (
    ("road", "sidewalk"), ("sidewalk", "terrain"), ("building", "wall"), ("wall", "fence"), ("building", "fence"),
    ("vegetation", "terrain"), ("car", "truck"), ("truck", "bus"), ("bus", "train"), ("person", "rider"),
    ("motorcycle", "bicycle"), ("rider", "bicycle"), ("pole", "traffic sign"), ("pole", "traffic light"),
    ("building", "vegetation"), ("pole", "building"),
    ("wall", "door"), ("wall", "window"), ("wall", "picture"), ("window", "curtain"), ("curtain", "shower curtain"),
    ("table", "desk"), ("chair", "sofa"), ("sofa", "bed"), ("cabinet", "counter"), ("cabinet", "otherfurniture"),
    ("counter", "desk"), ("toilet", "sink"), ("sink", "bathtub"), ("bookshelf", "cabinet"),
    ("refridgerator", "cabinet"), ("door", "cabinet"), ("floor", "wall"),
)

# Indoor layouts whose scenes are static by construction (no dynamic ground truth to read).
STATIC_KINDS = ("scannet", "tum")

_COMPONENTS = {"scale": 1, "lowfreq": 2, "dynamic": 3, "mask_noise": 4, "semantic": 5}


@dataclass(frozen=True)
class SimulatedPredictorParams:
    """Error levels of the simulated CNN; every one set to its 'perfect' value gives the ground truth back."""

    seed: int = 0                         # base seed; draws depend only on (seed, sequence name, frame index)
    # inverse depth
    scale_sigma: float = 0.1              # std of the log of the per-keyframe global scale (log-normal), log units
    lowfreq_amplitude: float = 0.05       # std of the log of the smooth multiplicative error field, log units
    lowfreq_cells: int = 4                # coarse noise grid cells along the image height (wavelength ~ H/cells), cells
    edge_blur_px: float = 1.5             # Gaussian sigma of the inverse-depth blur across depth discontinuities, px
    far_depth_m: float = 80.0             # depth given to sky / no-depth pixels (inverse depth 1/far_depth_m), m
    discontinuity_ratio: float = 1.15     # inverse-depth max/min over a 3x3 window that marks a discontinuity, ratio
    discontinuity_min_jump: float = 0.005  # and the least inverse-depth jump across it, 1/m
    # outlier mask (expected inlier probability)
    static_mask_value: float = 0.95       # inlier probability of ordinary static pixels, probability
    dynamic_mask_value: float = 0.1       # inlier probability on detected moving objects, probability
    dynamic_miss_rate: float = 0.1        # chance a moving object (connected part of dynamic_gt) is missed, probability
    dynamic_jitter_px: int = 1            # random erosion/dilation of each detected object's outline, up to px
    boundary_mask_value: float = 0.4      # inlier probability on occlusion boundaries (depth discontinuities), prob.
    boundary_width_px: float = 2.0        # dilation radius of the occlusion boundaries, px
    thin_mask_value: float = 0.3          # inlier probability on thin structures (thin classes, lane markings), prob.
    thin_classes: tuple[str, ...] = ("pole", "traffic sign", "traffic light")  # class names treated as thin
    lane_classes: tuple[str, ...] = ("road",)  # classes on which thin bright texture counts as lane marking
    lane_tophat: float = 0.12             # white top-hat (7 px disc) of gray above which a road pixel is a marking,
    #                                       0..1 (0 = off)
    mask_blur_px: float = 1.0             # Gaussian smoothing of the mask (a CNN's smooth output), px
    mask_noise: float = 0.05              # std of the additive smooth mask noise, probability units
    mask_noise_px: float = 3.0            # correlation length of the mask noise, px
    # semantics
    semantic_strength: float = 4.5        # logit margin of the true class over unrelated classes, nats
    semantic_confusion: float = 0.5       # share of the margin given to plausibly confusable classes, fraction
    semantic_noise: float = 1.0           # std of the smooth per-class logit noise, nats
    semantic_noise_px: float = 4.0        # correlation length of the logit noise, px
    semantic_blur_px: float = 1.0         # blur of the one-hot labels (soft class boundaries), px

    @classmethod
    def from_dict(cls, d: dict | None) -> SimulatedPredictorParams:
        """Parameters from a mapping; unknown keys raise ConfigError naming them."""
        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown simulated predictor parameter(s): {', '.join(unknown)} "
                              f"(allowed: {', '.join(sorted(known))})")
        for k in ("thin_classes", "lane_classes"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def as_dict(self) -> dict:
        return asdict(self)


def frame_rng(seed: int, sequence_name: str, index: int, component: str) -> np.random.Generator:
    """The random stream of one (seed, sequence, frame, component): independent of batch order and of other parts."""
    key = [int(seed) & 0xFFFFFFFF, zlib.crc32(sequence_name.encode()), int(index), _COMPONENTS[component]]
    return np.random.default_rng(np.random.SeedSequence(key))


def drawn_scale(params: SimulatedPredictorParams, sequence_name: str, index: int) -> float:
    """The global scale s = exp(scale_sigma·z) multiplying keyframe ``index``'s inverse depth."""
    z = frame_rng(params.seed, sequence_name, index, "scale").standard_normal()
    return float(np.exp(params.scale_sigma * z))


def _valid_depth(depth: np.ndarray) -> np.ndarray:
    """Pixels with a depth measurement (finite and > 0)."""
    return np.isfinite(depth) & (depth > 0)


def true_inv_depth(depth: np.ndarray, far_depth_m: float) -> np.ndarray:
    """1/depth on measured pixels, 1/far_depth_m on sky / no-depth pixels (float32, 1/m)."""
    valid = _valid_depth(depth)
    inv = np.full(depth.shape, 1.0 / far_depth_m, dtype=np.float32)
    inv[valid] = (1.0 / depth[valid].astype(np.float64)).astype(np.float32)
    return inv


def _blur_edges(inv: np.ndarray, p: SimulatedPredictorParams) -> np.ndarray:
    """Inverse depth blurred by edge_blur_px within a band around depth discontinuities (elsewhere unchanged)."""
    if p.edge_blur_px <= 0:
        return inv
    edges = depth_discontinuities(inv, p.discontinuity_ratio, p.discontinuity_min_jump)
    if not edges.any():
        return inv
    blurred = cv2.GaussianBlur(inv, (0, 0), p.edge_blur_px, borderType=cv2.BORDER_REFLECT)
    dist = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 5)
    w = (np.clip(1.0 - dist / (3.0 * p.edge_blur_px), 0.0, 1.0) ** 2).astype(np.float32)  # 1 on an edge, 0 beyond 3σ
    return w * blurred + (1.0 - w) * inv


def simulate_inv_depth(depth: np.ndarray, p: SimulatedPredictorParams, sequence_name: str, index: int) -> np.ndarray:
    """CNN-like inverse depth (H, W) 1/m: s · exp(a·F) · blur_edges(1/depth_gt), sky → 1/far_depth_m."""
    inv = _blur_edges(true_inv_depth(depth, p.far_depth_m), p)
    out = inv * np.float32(drawn_scale(p, sequence_name, index))
    if p.lowfreq_amplitude > 0:
        field = upsampled_noise(frame_rng(p.seed, sequence_name, index, "lowfreq"), depth.shape, p.lowfreq_cells)
        out = out * np.exp(p.lowfreq_amplitude * field).astype(np.float32)
    return out.astype(np.float32)


def _class_ids(class_names: list[str] | None, wanted: tuple[str, ...]) -> list[int]:
    """Indices of the wanted class names present in the label set."""
    names = class_names or []
    return [names.index(n) for n in wanted if n in names]


def detected_dynamic(dynamic: np.ndarray, p: SimulatedPredictorParams, rng: np.random.Generator) -> np.ndarray:
    """The moving-object pixels the simulated CNN flags: each object missed with dynamic_miss_rate, outline jittered."""
    n, labels = cv2.connectedComponents(dynamic.astype(np.uint8), connectivity=8)
    out = np.zeros(dynamic.shape, dtype=bool)
    for k in range(1, n):
        missed = rng.random() < p.dynamic_miss_rate
        jitter = int(rng.integers(-p.dynamic_jitter_px, p.dynamic_jitter_px + 1)) if p.dynamic_jitter_px > 0 else 0
        if missed:
            continue
        obj = (labels == k).astype(np.uint8)
        if jitter != 0:
            ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(jitter) + 1, 2 * abs(jitter) + 1))
            obj = cv2.dilate(obj, ker) if jitter > 0 else cv2.erode(obj, ker)
        out |= obj > 0
    return out


def lane_markings(gray: np.ndarray, semantics: np.ndarray | None, lane_ids: list[int], threshold: float) -> np.ndarray:
    """Thin bright texture on road classes: white top-hat (gray − opening with a 7 px disc) above ``threshold``."""
    if threshold <= 0 or semantics is None or not lane_ids:
        return np.zeros(gray.shape, dtype=bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    tophat = cv2.morphologyEx(gray.astype(np.float32), cv2.MORPH_TOPHAT, k)
    return (tophat > threshold) & np.isin(semantics, lane_ids)


def simulate_inlier_prob(frame: Frame, class_names: list[str] | None, p: SimulatedPredictorParams,
                         sequence_name: str) -> np.ndarray:
    """Outlier mask (H, W) in [0, 1]: static value, lowered on moving objects, occlusion boundaries, thin structures."""
    h, w = frame.depth.shape
    m = np.full((h, w), p.static_mask_value, dtype=np.float32)
    inv = true_inv_depth(frame.depth, p.far_depth_m)
    boundary = dilate(depth_discontinuities(inv, p.discontinuity_ratio, p.discontinuity_min_jump), p.boundary_width_px)
    m[boundary] = np.minimum(m[boundary], p.boundary_mask_value)
    thin = lane_markings(frame.gray, frame.semantics, _class_ids(class_names, p.lane_classes), p.lane_tophat)
    if frame.semantics is not None:
        thin |= np.isin(frame.semantics, _class_ids(class_names, p.thin_classes))
    m[thin] = np.minimum(m[thin], p.thin_mask_value)
    if frame.dynamic is not None:
        dyn = detected_dynamic(frame.dynamic, p, frame_rng(p.seed, sequence_name, frame.index, "dynamic"))
        m[dyn] = p.dynamic_mask_value
    if p.mask_blur_px > 0:
        m = cv2.GaussianBlur(m, (0, 0), p.mask_blur_px, borderType=cv2.BORDER_REFLECT)
    if p.mask_noise > 0:
        rng = frame_rng(p.seed, sequence_name, frame.index, "mask_noise")
        m = m + p.mask_noise * smooth_noise(rng, (h, w), p.mask_noise_px)
    return np.clip(m, 0.0, 1.0).astype(np.float32)


def confusion_matrix(class_names: list[str], confusion: float) -> np.ndarray:
    """(C, C) logit mixing: identity plus ``confusion`` between plausibly confusable classes (CONFUSABLE)."""
    c = len(class_names)
    M = np.eye(c, dtype=np.float32)
    index = {n: i for i, n in enumerate(class_names)}
    for a, b in CONFUSABLE:
        if a in index and b in index:
            M[index[a], index[b]] = M[index[b], index[a]] = confusion
    return M


def simulate_class_probs(semantics: np.ndarray, class_names: list[str], p: SimulatedPredictorParams,
                         sequence_name: str, index: int) -> np.ndarray:
    """Softmax class probabilities (C, H, W): softmax(strength · M·blur(onehot) + noise · smooth N(0, 1))."""
    c = len(class_names)
    h, w = semantics.shape
    onehot = np.zeros((c, h, w), dtype=np.float32)
    known = semantics != IGNORE_LABEL
    known &= semantics < c
    yy, xx = np.nonzero(known)
    onehot[semantics[known].astype(np.int64), yy, xx] = 1.0
    if p.semantic_blur_px > 0:
        for k in range(c):
            if onehot[k].any():
                onehot[k] = cv2.GaussianBlur(onehot[k], (0, 0), p.semantic_blur_px, borderType=cv2.BORDER_REFLECT)
    M = confusion_matrix(class_names, p.semantic_confusion)
    logits = p.semantic_strength * np.einsum("pg,ghw->phw", M, onehot)
    if p.semantic_noise > 0:
        rng = frame_rng(p.seed, sequence_name, index, "semantic")
        logits = logits + p.semantic_noise * smooth_noise(rng, (c, h, w), p.semantic_noise_px)
    return softmax(logits, axis=0)


class SimulatedPredictor(Predictor):
    """Predictions derived from a sequence's ground truth (depth, semantics, dynamic objects) with seeded errors."""

    needs_ground_truth = True

    def __init__(self, params: SimulatedPredictorParams | dict | None = None):
        if params is None or isinstance(params, dict):
            params = SimulatedPredictorParams.from_dict(params)
        self.params = params
        self.name = "simulated"

    def check(self, sequence: Sequence) -> None:
        """DataError unless the sequence has depth and semantic ground truth (and dynamic masks outdoors)."""
        missing = []
        if not sequence.has_depth:
            missing.append("depth")
        if not sequence.has_semantics or not sequence.class_names:
            missing.append("semantics")
        if not missing and sequence.kind not in STATIC_KINDS and len(sequence) and sequence[0].dynamic is None:
            missing.append("dynamic objects")
        if missing:
            raise DataError(sequence.root, f"the simulated predictor needs ground truth this sequence lacks: "
                                           f"{', '.join(missing)} (use it on synthetic sequences, or pick "
                                           "files:DIR / sensor)")

    def predict_frame(self, sequence: Sequence, index: int) -> FramePrediction:
        """Simulated inverse depth, outlier mask and class probabilities of keyframe ``index``."""
        frame = sequence[index]
        where = frame.path if frame.path is not None else sequence.root
        if frame.depth is None:
            raise DataError(where, "the simulated predictor needs depth ground truth for this frame")
        if frame.semantics is None or not sequence.class_names:
            raise DataError(where, "the simulated predictor needs semantic ground truth for this frame")
        if frame.dynamic is None and sequence.kind not in STATIC_KINDS:
            raise DataError(where, "the simulated predictor needs dynamic-object ground truth for this frame")
        p = self.params
        inv = simulate_inv_depth(frame.depth, p, sequence.name, frame.index)
        mask = simulate_inlier_prob(frame, sequence.class_names, p, sequence.name)
        probs = simulate_class_probs(frame.semantics, sequence.class_names, p, sequence.name, frame.index)
        return FramePrediction(inv, mask, probs)
