"""One unit of a sweep: a batch of snippets of one sequence through one method (the front-end in one batched
call, or the ORB baseline snippet by snippet), scored snippet by snippet."""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..datasets import open_dataset
from ..datasets.base import image_size
from ..evaluation.snippets import relative_poses
from ..evaluation.protocols import Method, Scoring
from ..frontend.pipeline import run_snippets
from ..predictors import make_predictor, predictor_params
from ..predictors.base import Predictor
from .layout import RunLayout
from .metrics import COLUMNS, confusion_rows, keyframe_confusions, miou_of, trajectory_errors
from .plan import Source, Unit


@dataclass
class UnitResult:
    """What one unit produced: its rows of snippets.csv and segmentation.csv, and per snippet the timestamps,
    estimated camera-to-first-camera poses and ground truth (for the trajectory files)."""

    unit: Unit
    rows: list[dict]
    seg_rows: list[dict]
    trajectories: dict = field(default_factory=dict)  # start -> (timestamps (L,), T_c0_c (L,4,4), gt (L,4,4) | None)
    figure: dict | None = None  # maps of one keyframe for the outlier-mask figure (first unit of a 'full' run)
    files: dict = field(default_factory=dict)  # RUN-relative path -> bytes a remote task wrote (ray_executor)


class CachedPredictions(Predictor):
    """A predictor's frames remembered (least recently used first out, ``capacity`` frames): every setting of a
    sweep runs the same snippets, so each keyframe is predicted once, not once per setting. Sound because every
    predictor here is a function of (sequence, frame) (the simulated one is seeded by both)."""

    def __init__(self, inner: Predictor, capacity: int = 48):
        self.inner = inner
        self.name = inner.name
        self.needs_ground_truth = inner.needs_ground_truth
        self.capacity = int(capacity)
        self._frames: OrderedDict = OrderedDict()

    def check(self, sequence) -> None:
        self.inner.check(sequence)

    def predict_frame(self, sequence, index):
        key = (sequence.name, str(sequence.root), int(index))
        if key in self._frames:
            self._frames.move_to_end(key)
            return self._frames[key]
        out = self.inner.predict_frame(sequence, index)
        self._frames[key] = out
        if len(self._frames) > self.capacity:
            self._frames.popitem(last=False)
        return out


class CachedFrames:
    """A Sequence whose gray images and ground-truth labels are remembered (least recently used out, ``capacity``
    frames): the settings of a sweep run the same snippets one after the other, so each frame is decoded once.
    Everything else is the wrapped sequence's."""

    def __init__(self, inner, capacity: int = 64):
        self.inner = inner
        self.capacity = int(capacity)
        self._gray: OrderedDict = OrderedDict()
        self._labels: OrderedDict = OrderedDict()

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, i):
        return self.inner[i]

    def _remember(self, cache: OrderedDict, key, make):
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        cache[key] = value = make()
        if len(cache) > self.capacity:
            cache.popitem(last=False)
        return value

    def gray(self, i: int):
        return self._remember(self._gray, int(i), lambda: self.inner.gray(int(i)))

    def labels(self, i: int):
        """The ground-truth class map of frame i (None where the dataset has none)."""
        return self._remember(self._labels, int(i), lambda: self.inner[int(i)].semantics)


class Context:
    """Opened datasets, sequences and predictors of one process, reused across units."""

    def __init__(self, sources: list[Source], device: str = "cpu", run_dir=None):
        self.sources = sources
        self.device = device
        self.run_dir = run_dir  # where whole-sequence runs write their maps and point clouds
        self._seqs: dict = {}
        self._predictors: dict = {}

    def sequence(self, si: int, name: str, native_size: bool = False):
        """The sequence ``name`` of source ``si`` at the working resolution (or the images' own size)."""
        key = (si, name, native_size)
        if key not in self._seqs:
            src = self.sources[si]
            size = src.size
            if native_size:
                seq0 = self.sequence(si, name)
                images = getattr(seq0, "images", None)
                size = image_size(images[0]) if images else (seq0.height, seq0.width)
            self._seqs[key] = CachedFrames(open_dataset(src.root, kind=src.kind, size=size).sequence(name))
        return self._seqs[key]

    def predictor(self, si: int, name: str):
        key = (si, name)
        if key not in self._predictors:
            src = self.sources[si]
            params = predictor_params(src.predictor, src.config.predictor, str(self.device))  # a network: --device
            self._predictors[key] = CachedPredictions(
                make_predictor(src.predictor, self.sequence(si, name), params=params))
        return self._predictors[key]


def _gt_labels(seq: CachedFrames, indices) -> dict[int, np.ndarray]:
    """Ground-truth class maps of the given frames (empty when the sequence has none)."""
    if not getattr(seq, "has_semantics", False) or seq.class_names is None:
        return {}
    out = {}
    for i in indices:
        sem = seq.labels(int(i))
        if sem is not None:
            out[int(i)] = sem
    return out


_NAN_METRICS = dict.fromkeys(("zhou_ate", "zhou_ate_rmse", "sim3_ate", "valid_ratio", "miou_raw", "miou_fused",
                              "t_rel", "r_rel", "photometric_error", "translation_condition", "posterior_shift",
                              "converged_share"), float("nan"))


def health_values(res) -> dict:
    """The snippet's health columns (frontend.health) from a SnippetResult: the worst tracked frame's photometric
    error and translation condition number, the keyframes' mean posterior shift and converged share."""
    tracked = slice(1, None)
    kfs = res.keyframes
    return {
        "photometric_error": float(np.max(res.photometric_error[tracked])) if len(res.indices) > 1 else 0.0,
        "translation_condition": float(np.max(res.translation_condition[tracked])) if len(res.indices) > 1 else 1.0,
        "posterior_shift": float(np.mean([k.posterior_shift for k in kfs])) if kfs else float("nan"),
        "converged_share": float(np.mean([k.converged_share for k in kfs])) if kfs else float("nan"),
    }


def _row(unit: Unit, start: int, **values) -> dict:
    """One row of snippets.csv in COLUMNS order: the unit's keys, ``values``, NaN for the metrics not given."""
    row = {"protocol": unit.protocol.value, "dataset": unit.dataset, "sequence": unit.sequence,
           "snippet_length": unit.length, "start": int(start), "method": unit.method.value,
           "setting": "" if unit.setting is None else unit.setting.name,
           **_NAN_METRICS, **values}
    return {k: row[k] for k in COLUMNS}


def _gt(seq, w):
    """(ground truth camera-to-world, the same relative to the first frame) of frames w, or (None, None)."""
    if seq.poses is None:
        return None, None
    gt = seq.poses[w]
    return gt, relative_poses(gt)


def run_unit(ctx: Context, unit: Unit, want_figure: bool = False) -> UnitResult:
    """Run and score one unit (see the module docstring)."""
    if unit.method == Method.FRONTEND and unit.protocol == Scoring.SEQUENCE:
        return _run_sequence(ctx, unit)
    if unit.method == Method.FRONTEND:
        return _run_frontend(ctx, unit, want_figure)
    if unit.method == Method.ORB_SHORT:
        return _run_orb(ctx, unit)
    raise ValueError(f"unknown method {unit.method!r}")


def _run_frontend(ctx: Context, unit: Unit, want_figure: bool) -> UnitResult:
    src = ctx.sources[unit.source]
    seq = ctx.sequence(unit.source, unit.sequence)
    windows = [np.arange(s, s + unit.length) for s in unit.starts]
    t0 = time.perf_counter()
    results = run_snippets(seq, windows, ctx.predictor(unit.source, unit.sequence), unit.setting,
                           params=src.config.frontend, device=ctx.device, keep_maps=want_figure)
    seconds = (time.perf_counter() - t0) / len(windows)
    rows, seg_rows, traj = [], [], {}
    n_classes = len(seq.class_names) if seq.class_names else 0
    figure = None
    for w, res in zip(windows, results):
        gt, gt_rel = _gt(seq, w)
        err = trajectory_errors(gt, res.T_c0_c)
        cms = keyframe_confusions(res.keyframes, _gt_labels(seq, [k.index for k in res.keyframes]), n_classes) \
            if n_classes else None
        row = _row(unit, w[0], zhou_ate=err["zhou_ate"], zhou_ate_rmse=err["zhou_ate_rmse"], sim3_ate=err["sim3_ate"],
                   valid_ratio=float(np.mean(res.valid_ratio[1:])) if len(w) > 1 else 1.0,
                   keyframes=int(res.is_keyframe[1:].sum()), failed=bool(res.failed), reason=res.failure_reason,
                   seconds=seconds, miou_raw=miou_of(cms[0] if cms else None),
                   miou_fused=miou_of(cms[1] if cms else None), ground_truth=gt is not None, **health_values(res))
        rows.append(row)
        if cms:
            base = {k: row[k] for k in ("protocol", "sequence", "start", "method", "setting")}
            seg_rows += confusion_rows(cms[0], "raw", base) + confusion_rows(cms[1], "fused", base)
        traj[int(w[0])] = (seq.timestamps[w], res.T_c0_c, gt_rel)
        if want_figure and figure is None and res.keyframes and res.keyframes[0].inlier_prob is not None:
            kf = res.keyframes[0]
            figure = {"image": seq[kf.index].color, "prior_mask": kf.prior_inlier_prob,
                      "inlier_prob": kf.inlier_prob, "sequence": seq.name, "frame": kf.index}
    return UnitResult(unit, rows, seg_rows, traj, figure)


def _run_orb(ctx: Context, unit: Unit) -> UnitResult:
    from ..baselines.frame_store import FrameStore
    from ..baselines.orb_short import OrbShortParams, orb_short

    seq = ctx.sequence(unit.source, unit.sequence, native_size=True)
    params = OrbShortParams()
    store = FrameStore(seq.gray, params, keep=2 * unit.length)  # overlapping snippets read and detect a frame once
    rows, traj = [], {}
    for s in unit.starts:
        w = np.arange(s, s + unit.length)
        t0 = time.perf_counter()
        images, feats = [store.uint8(int(i)) for i in w], [store.features(int(i)) for i in w]
        res = orb_short(images, seq.K, params, features=feats)
        seconds = time.perf_counter() - t0  # with the reading and detection of the frames new to the store
        gt, gt_rel = _gt(seq, w)
        err = trajectory_errors(None if res.failed else gt, res.T_c0_c)  # a failed snippet has no score
        rows.append(_row(unit, s, zhou_ate=err["zhou_ate"], zhou_ate_rmse=err["zhou_ate_rmse"],
                         sim3_ate=err["sim3_ate"], keyframes=0, failed=bool(res.failed), reason=res.reason,
                         seconds=seconds, ground_truth=gt is not None))
        traj[int(s)] = (seq.timestamps[w], res.T_c0_c, gt_rel)
    return UnitResult(unit, rows, [], traj)


def _run_sequence(ctx: Context, unit: Unit) -> UnitResult:
    """A whole sequence end to end (track_sequence: poses, keyframe maps, point cloud under
    RUN/sequences/<dataset>/<sequence>/<setting>/), scored by sim(3) ATE and KITTI t_rel / r_rel."""
    from ..evaluation.kitti_metrics import kitti_t_rel_r_rel
    from ..track_sequence import track_sequence

    src = ctx.sources[unit.source]
    seq = ctx.sequence(unit.source, unit.sequence)
    out_dir = RunLayout(ctx.run_dir).sequence_output(unit.dataset, unit.sequence, unit.setting)
    out = track_sequence(seq, unit.setting, ctx.predictor(unit.source, unit.sequence), src.config,
                         out_dir, device=ctx.device)
    res = out.result
    w = res.indices
    gt, gt_rel = _gt(seq, w)
    err = trajectory_errors(gt, res.T_c0_c)
    t_rel = r_rel = float("nan")
    if gt is not None and np.isfinite(res.T_c0_c).all():
        rel = kitti_t_rel_r_rel(gt_rel, res.T_c0_c)
        t_rel, r_rel = float(rel.t_rel), float(rel.r_rel)
    row = _row(unit, int(w[0]), sim3_ate=err["sim3_ate"], valid_ratio=float(np.mean(res.valid_ratio[1:])),
               keyframes=int(res.is_keyframe[1:].sum()), failed=bool(res.failed), reason=res.failure_reason,
               seconds=float(out.summary["seconds"]), t_rel=t_rel, r_rel=r_rel, ground_truth=gt is not None,
               **health_values(res))
    return UnitResult(unit, [row], [], {int(w[0]): (seq.timestamps[w], res.T_c0_c, gt_rel)})
