"""``orb_short``: a feature-based baseline on short snippets, like the paper's "ORB-SLAM (short)" row (ORB-SLAM run
on 5-frame snippets only), measured here with OpenCV instead of ORB-SLAM itself. It reads images alone.

Per snippet of L >= 2 gray images:

1. ORB keypoints and descriptors in every image (``detect``), matched by brute-force Hamming distance with Lowe's
   ratio test, one to one (``match``);
2. frames 0 and k (``init_frame``, default 1: the first pair; with ``wait_for_parallax`` the next frame is tried
   while the pair shows no translation, as ORB-SLAM's initialiser waits): a translation check
   (``rotation_only_flow``: identical frames and pure rotations fail here), essential matrix by RANSAC (MAGSAC++ by
   default), ``recoverPose`` (cheirality) and triangulation of the inlier matches (``initialise``,
   ``triangulate``); frame k's translation has unit length, which is the snippet's one scale;
3. every other frame in order: PnP by RANSAC against the triangulated points (``pnp``), the 2D-3D matches found
   through frames 0 and k's keypoints of the points and through the nearest solved frame's inliers; then (with
   ``bundle_adjust``, the default) a bundle adjustment of all frames solved so far and the points, as ORB-SLAM's
   local BA would. Without it the later frames of a forward-moving snippet inherit the depth errors of points
   triangulated over a one-frame baseline (the points still visible 3-4 frames on are the far ones): over the 47
   KITTI-sample snippets the mean Zhou ATE is 0.080 m without and 0.014 m with it.

Known limitation: on a forward-moving pair the essential matrix can be ambiguous at ORB's pixel noise, and a wrong
(R, t) for frames 0-k yields a self-consistent reconstruction that bundle adjustment does not undo and no check here
detects; such a snippet is returned as a success with a poor pose (none of the 47 KITTI-sample snippets; 1 and 7 of
26 on two synthetic streets at 256x832 had a Zhou ATE above 0.1 m).

Poses are camera-to-first-camera ``T_c0_c[i]``: they map camera-i coordinates into camera-0 coordinates, the
inverse of the world-to-camera ``[R | t]`` that recoverPose / solvePnP return for camera i when camera 0 is the
world. A snippet that cannot be initialised or tracked is returned failed, with its reason and NaN poses (frame 0
excepted): never a made-up pose. Malformed input raises ValueError. Deterministic: the same input gives the same
output (fixed RNG seeds, no randomness elsewhere).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..validation import check_rules

__all__ = ["BaselineResult", "Features", "OrbShortParams", "bundle_adjust", "detect", "initialise", "match",
           "orb_short", "pnp", "rotation_only_flow", "triangulate"]


_ESSENTIAL_METHODS = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}
_SCALE_WEIGHT = 100.0  # bundle adjustment's gauge residual weight x (|t_1| - 1), px per unit (any |t_1| fits equally)
_FAR = 1e4  # recoverPose's cheirality test ignores points farther than this many baselines (its default, 50, drops
#             most correct points of a forward-moving pair); triangulate() filters by parallax instead


# OrbShortParams' checks, (field, rejects(value), what it must be) in the order they run; _MESSAGE shows the value
# as str() (the method name: as repr())
_MESSAGE = "{name} must be {rule}, got {value}"
_COUNT_RULES = tuple((name, lambda v: int(v) < 1, ">= 1") for name in (
    "n_features", "n_levels", "min_matches", "ransac_iterations", "min_inliers", "min_points", "pnp_iterations",
    "min_pnp_inliers", "ba_iterations"))
_ORB_RULES = (
    ("scale_factor", lambda v: not v > 1, "> 1"),
    ("fast_threshold", lambda v: not 0 < v < 255, "in (0, 255)"),
)
_METHOD_RULES = (
    ("essential_method", lambda v: v not in _ESSENTIAL_METHODS, f"one of {', '.join(_ESSENTIAL_METHODS)}"),
)
_ESTIMATION_RULES = (
    ("ratio", lambda v: not 0 < v <= 1, "in (0, 1]"),
    ("max_hamming", lambda v: not 0 <= v <= 256, "in [0, 256]"),
    ("confidence", lambda v: not 0 < v < 1, "in (0, 1)"),
    *((name, lambda v: not v > 0, "> 0") for name in ("ransac_px", "pnp_reproj_px", "ba_huber_px")),
    ("min_flow_px", lambda v: not v >= 0, ">= 0"),
    ("min_parallax_deg", lambda v: not 0 <= v < 90, "in [0, 90)"),
    ("min_pnp_inliers", lambda v: v < 4, ">= 4 (PnP needs 4 points)"),
)


@dataclass(frozen=True)
class OrbShortParams:
    """Settings of the ORB short-snippet baseline (OpenCV ORB, 5-point RANSAC, triangulation, PnP RANSAC)."""

    n_features: int = 2000  # ORB keypoints kept per image (best Harris scores over the whole pyramid), count
    scale_factor: float = 1.2  # ORB pyramid ratio between consecutive levels (ORB-SLAM: 1.2), -
    n_levels: int = 8  # ORB pyramid levels (ORB-SLAM: 8), count
    fast_threshold: int = 20  # FAST corner threshold on 8-bit intensities (OpenCV default), gray levels of 255
    ratio: float = 0.8  # Lowe's ratio test: best Hamming distance must be below ratio x the second best, -
    max_hamming: int = 64  # matches with a larger Hamming distance are dropped, bits (of 256)
    min_matches: int = 30  # fewer ORB matches (frame 0-1, or frame i to the points) fail the snippet, count
    init_frame: int = 1  # the frame paired with frame 0 for the essential matrix and triangulation (1: the first
    #                      pair; -1: the last frame, widest baseline); its |t| = 1 sets the snippet's scale, index
    wait_for_parallax: bool = True  # as ORB-SLAM's initialiser waits for parallax: when frames 0 and init_frame show
    #                                 no translation, pair frame 0 with the next frame, and so on (slow hand-held
    #                                 snippets: 30 ScanNet-like frames whose first pair moved < 2 px), -
    essential_method: str = "magsac"  # essential-matrix estimator: 'magsac' (OpenCV USAC MAGSAC++) or 'ransac' (classic
    #                                   RANSAC); on the KITTI sample 'ransac' at 1 px picked a wrong translation
    #                                   direction (> 10 deg off) on 4 of 50 frame pairs and 'magsac' at 0.5 px on
    #                                   none, -
    ransac_px: float = 0.5  # essential-matrix RANSAC threshold (MAGSAC: its upper bound): epipolar distance, px
    confidence: float = 0.999  # RANSAC confidence of the essential matrix and of PnP, probability
    ransac_iterations: int = 1000  # most essential-matrix RANSAC iterations, count
    min_inliers: int = 30  # fewer essential-matrix inliers passing recoverPose's cheirality check fail, count
    min_flow_px: float = 2.0  # frames 0 and k must show translation: the 90th percentile of the matches' distance
    #                           from where the best pure rotation moves them must reach this (identical frames: 0;
    #                           pure rotation: 0.9-1.2 px; KITTI and synthetic street pairs: >= 2.6 px), px
    min_parallax_deg: float = 0.1  # a point whose two rays (frames 0, k) meet at a smaller angle is not
    #                                triangulated (its depth is unconstrained; ORB-SLAM: 0.36), degrees
    min_points: int = 30  # fewer triangulated points fail the initialisation (too little parallax), count
    pnp_reproj_px: float = 2.0  # max reprojection error of a triangulated point (frames 0, k), a PnP inlier and an
    #                             observation kept after bundle adjustment, px
    pnp_iterations: int = 200  # PnP RANSAC iterations, count
    min_pnp_inliers: int = 15  # a later frame with fewer PnP inliers fails the snippet, count
    bundle_adjust: bool = True  # after each PnP, refine all poses so far and the points by bundle adjustment (as
    #                             ORB-SLAM's local BA does); False: poses straight from recoverPose / PnP, -
    ba_iterations: int = 20  # most Levenberg-Marquardt iterations of one bundle adjustment, count
    ba_huber_px: float = 1.0  # Huber kernel width of the bundle adjustment's reprojection errors, px
    seed: int = 0  # cv2.setRNGSeed before the RANSAC calls (determinism), -

    def __post_init__(self):
        check_rules(self, _COUNT_RULES, _MESSAGE)
        if int(self.init_frame) == 0:
            raise ValueError("init_frame must name a frame other than frame 0 "
                             "(1 = the first pair, -1 = the last frame)")
        check_rules(self, _ORB_RULES, _MESSAGE)
        check_rules(self, _METHOD_RULES)  # the name quoted
        check_rules(self, _ESTIMATION_RULES, _MESSAGE)


@dataclass
class BaselineResult:
    """Poses of one snippet from a baseline, or why it failed."""

    T_c0_c: np.ndarray  # (L, 4, 4) float64 camera-to-first-camera poses; frame 0 identity; all others NaN if failed
    failed: bool  # True when the snippet could not be initialised or a frame could not be tracked
    reason: str  # '' when not failed; otherwise one sentence naming the frame and what was too few or missing
    n_points: int  # triangulated points used for PnP (0 when the initialisation failed), count
    seconds: float  # wall time of the call, s


@dataclass(frozen=True)
class Features:
    """ORB keypoints of one image: pixel positions (N, 2) float64 and descriptors (N, 32) uint8 (N may be 0)."""

    pts: np.ndarray
    desc: np.ndarray

    def __len__(self) -> int:
        return len(self.pts)


class _Failure(Exception):
    """A data problem that fails the snippet (carries the reason); caught inside orb_short, never escapes it."""


class _NoParallax(_Failure):
    """Frames 0 and k show no translation (a later frame may: see OrbShortParams.wait_for_parallax)."""


# ----------------------------------------------------------------------------------------------------------------
# Input checks


def _as_uint8(img, i: int) -> np.ndarray:
    """Image ``i`` as a contiguous (H, W) uint8 array (float in [0, 1] scaled by 255 and rounded); ValueError if not."""
    a = np.asarray(img)
    if a.ndim != 2:
        raise ValueError(f"image {i} must be a 2-D gray image (H, W), got shape {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"image {i} is empty (shape {a.shape})")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"image {i} must be uint8 or float in [0, 1], got dtype {a.dtype}")
    if not np.isfinite(a).all():
        raise ValueError(f"image {i} has non-finite values")
    lo, hi = float(a.min()), float(a.max())
    if lo < 0 or hi > 1:
        raise ValueError(f"float image {i} must lie in [0, 1], found values in [{lo:.4g}, {hi:.4g}]")
    return np.ascontiguousarray(np.round(a.astype(np.float64) * 255.0).astype(np.uint8))


def _check_input(images, K) -> tuple[list[np.ndarray], np.ndarray]:
    """The images as uint8 of one shape and K as (3, 3) float64; ValueError naming what is malformed."""
    if isinstance(images, np.ndarray) and images.ndim != 3:
        raise ValueError(f"images must be a sequence of (H, W) images or an (L, H, W) array, got shape {images.shape}")
    try:
        n = len(images)
    except TypeError:
        raise ValueError(f"images must be a sequence of gray images, got {type(images).__name__}") from None
    if n < 2:
        raise ValueError(f"a snippet needs at least 2 images, got {n}")
    imgs = [_as_uint8(im, i) for i, im in enumerate(images)]
    for i, im in enumerate(imgs[1:], start=1):
        if im.shape != imgs[0].shape:
            raise ValueError(f"image {i} has shape {im.shape} but image 0 has {imgs[0].shape}: one K needs one size")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a 3x3 intrinsics matrix, got shape {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError("K has non-finite entries")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise ValueError(f"K's last row must be [0, 0, 1], got {K[2].tolist()}")
    return imgs, K


# ----------------------------------------------------------------------------------------------------------------
# Geometry helpers


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 4x4 matrix [R | t; 0 0 0 1]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def _inverse_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """inv([R | t]) = [R^T | -R^T t]: camera-to-world of a world-to-camera [R | t] (4x4)."""
    return _pose(R.T, -R.T @ np.ravel(t))


def _project(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of points X (N, 3) in the camera with world-to-camera [R | t]."""
    Xc = X @ R.T + np.ravel(t)[None, :]
    h = Xc @ K.T
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[:, :2] / h[:, 2:3]
    return uv, z


def _ray_angles_deg(X: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """Angle (degrees) at each point X (N, 3) between its rays to the origin (camera 0) and to centre c1."""
    a = X
    b = X - c1[None, :]
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# ----------------------------------------------------------------------------------------------------------------
# Steps


def detect(img: np.ndarray, params: OrbShortParams) -> Features:
    """ORB keypoints and descriptors of one uint8 gray image (empty Features when it has no corners)."""
    orb = cv2.ORB_create(nfeatures=int(params.n_features), scaleFactor=float(params.scale_factor),
                         nlevels=int(params.n_levels), fastThreshold=int(params.fast_threshold))
    kps, desc = orb.detectAndCompute(img, None)
    if desc is None or len(kps) == 0:
        return Features(np.zeros((0, 2)), np.zeros((0, 32), dtype=np.uint8))
    pts = np.array([kp.pt for kp in kps], dtype=np.float64)
    return Features(pts, desc)


def match(desc_a: np.ndarray, desc_b: np.ndarray, params: OrbShortParams) -> np.ndarray:
    """(M, 2) index pairs (row of desc_a, row of desc_b): Hamming nearest neighbours passing the ratio test and
    max_hamming, one-to-one (of several rows of a matching one row of b, the closest wins, ties to the first)."""
    if len(desc_a) < 1 or len(desc_b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False).knnMatch(desc_a, desc_b, k=2)
    rows = []
    for m in knn:
        if len(m) < 2:
            continue
        best, second = m
        if best.distance <= params.max_hamming and best.distance < params.ratio * second.distance:
            rows.append((best.queryIdx, best.trainIdx, best.distance))
    if not rows:
        return np.zeros((0, 2), dtype=np.int64)
    arr = np.array(rows, dtype=np.float64)
    order = np.lexsort((arr[:, 0], arr[:, 2]))  # by distance, then query index: deterministic
    _, first = np.unique(arr[order, 1], return_index=True)
    keep = np.sort(order[first])
    return arr[keep, :2].astype(np.int64)


def triangulate(K: np.ndarray, R: np.ndarray, t: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                params: OrbShortParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points in camera-0 coordinates from pixel matches p0, p1 (N, 2) of cameras [I | 0] and [R | t] (DLT), with
    the mask of those in front of both cameras, reprojecting within pnp_reproj_px in both and with ray parallax of
    at least min_parallax_deg; returns (X (N, 3), keep (N,) bool, parallax (N,) degrees)."""
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([R, np.reshape(t, (3, 1))])
    X4 = cv2.triangulatePoints(P0, P1, p0.T.astype(np.float64), p1.T.astype(np.float64))
    w = X4[3]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (X4[:3] / w).T
    finite = np.isfinite(X).all(axis=1) & (np.abs(w) > 1e-12)
    X = np.where(finite[:, None], X, 0.0)
    uv0, z0 = _project(K, np.eye(3), np.zeros(3), X)
    uv1, z1 = _project(K, R, t, X)
    e0 = np.linalg.norm(uv0 - p0, axis=1)
    e1 = np.linalg.norm(uv1 - p1, axis=1)
    c1 = -R.T @ np.ravel(t)
    parallax = np.where(finite, _ray_angles_deg(X, c1), 0.0)
    keep = (finite & (z0 > 0) & (z1 > 0) & (e0 <= params.pnp_reproj_px) & (e1 <= params.pnp_reproj_px)
            & (parallax >= params.min_parallax_deg))
    return X, keep, parallax


@dataclass(frozen=True)
class _Map:
    """The initialisation: frame k's world-to-camera [R | t] (|t| = 1), the points (M, 3) in camera-0 coordinates
    and, for each point, its keypoint index in frame 0 (kp0) and in frame k (kp1)."""

    R: np.ndarray
    t: np.ndarray
    X: np.ndarray
    kp0: np.ndarray
    kp1: np.ndarray


def rotation_only_flow(K: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> float:
    """90th percentile of the pixel distance between p1 (N, 2) and p0 moved by the best pure camera rotation (rays
    aligned by Kabsch, refitted once on the better half): ~ the noise when the camera only rotated, 0 if static."""
    if len(p0) < 3:
        return 0.0
    Ki = np.linalg.inv(K)
    r0 = np.c_[p0, np.ones(len(p0))] @ Ki.T
    r1 = np.c_[p1, np.ones(len(p1))] @ Ki.T
    r0 /= np.linalg.norm(r0, axis=1)[:, None]
    r1 /= np.linalg.norm(r1, axis=1)[:, None]
    use = np.ones(len(p0), dtype=bool)
    for _ in range(2):
        U, _, Vt = np.linalg.svd(r1[use].T @ r0[use])
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt  # r1 ~ R r0
        uv, z = _project(K, R, np.zeros(3), r0)
        err = np.where(z > 0, np.linalg.norm(uv - p1, axis=1), np.inf)
        use = err <= np.median(err)
    return float(np.percentile(err, 90))


def initialise(f0: Features, f1: Features, K: np.ndarray, params: OrbShortParams, k: int = 1) -> _Map:
    """Frame k's pose relative to frame 0 (essential matrix RANSAC + recoverPose, unit translation) and the
    triangulated inlier matches; raises _Failure with the reason when the pair cannot initialise the snippet."""
    for j, f in ((0, f0), (k, f1)):
        if len(f) < params.min_matches:
            raise _Failure(f"frame {j}: only {len(f)} ORB features (need {params.min_matches})")
    m = match(f0.desc, f1.desc, params)
    if len(m) < params.min_matches:
        raise _Failure(f"frame {k}: only {len(m)} ORB matches with frame 0 (need {params.min_matches})")
    p0, p1 = f0.pts[m[:, 0]], f1.pts[m[:, 1]]
    flow = rotation_only_flow(K, p0, p1)
    if flow < params.min_flow_px:
        raise _NoParallax(f"frame {k}: its {len(m)} ORB matches with frame 0 move only {flow:.2f} px (90th percentile) "
                       f"beyond a pure rotation (need {params.min_flow_px:g}): no parallax, the camera did not "
                       "translate (identical frames, a static camera or a pure rotation)")
    cv2.setRNGSeed(int(params.seed))
    E, mask = cv2.findEssentialMat(p0, p1, K, method=_ESSENTIAL_METHODS[params.essential_method],
                                   prob=float(params.confidence),
                                   threshold=float(params.ransac_px), maxIters=int(params.ransac_iterations))
    if E is None or mask is None or E.shape[0] < 3 or E.shape[1] != 3 or not np.isfinite(E).all():
        raise _Failure(f"frame {k}: no essential matrix found from {len(m)} ORB matches with frame 0")
    best = None
    for c in range(E.shape[0] // 3):  # the 5-point solver may return several candidates: keep the best supported
        n_good, R, t, _, _ = cv2.recoverPose(E[3 * c:3 * c + 3], p0, p1, K, distanceThresh=_FAR,
                                             mask=mask.copy())
        if best is None or n_good > best[0]:
            best = (int(n_good), R, t)
    n_good, R, t = best
    if n_good < params.min_inliers:
        raise _Failure(f"frame {k}: only {n_good} of {len(m)} ORB matches are essential-matrix inliers in front of "
                       f"both cameras (need {params.min_inliers})")
    sel = np.flatnonzero(np.ravel(mask) > 0)  # every inlier: triangulate() applies its own cheirality test
    flow = rotation_only_flow(K, p0[sel], p1[sel])
    if flow < params.min_flow_px:
        raise _NoParallax(f"frame {k}: its {len(sel)} essential-matrix inliers move only {flow:.2f} px "
                          f"(90th percentile) beyond a pure rotation (need {params.min_flow_px:g}): frames 0 and {k} "
                          "differ by a rotation alone, translation and structure are undetermined")
    X, keep, parallax = triangulate(K, R, t, p0[sel], p1[sel], params)
    n_pts = int(keep.sum())
    if n_pts < params.min_points:
        med = float(np.median(parallax)) if len(parallax) else 0.0
        raise _Failure(f"frame {k}: only {n_pts} of {len(sel)} inlier matches triangulate with parallax >= "
                       f"{params.min_parallax_deg:g} deg (need {params.min_points}; median parallax {med:.3f} deg): "
                       f"too little baseline between frames 0 and {k}")
    idx = sel[keep]
    return _Map(R=R, t=np.ravel(t), X=X[keep], kp0=m[idx, 0], kp1=m[idx, 1])


def _correspondences(pairs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Merge (keypoint, point id) pair lists into one-to-one (keypoints, point ids): a keypoint given two different
    points and a point given two different keypoints are both dropped."""
    allp = np.unique(np.concatenate(pairs, axis=0), axis=0) if pairs else np.zeros((0, 2), dtype=np.int64)
    if len(allp) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    kp_ids, kp_counts = np.unique(allp[:, 0], return_counts=True)
    pt_ids, pt_counts = np.unique(allp[:, 1], return_counts=True)
    ok = np.isin(allp[:, 0], kp_ids[kp_counts == 1]) & np.isin(allp[:, 1], pt_ids[pt_counts == 1])
    return allp[ok, 0], allp[ok, 1]


def pnp(X: np.ndarray, uv: np.ndarray, K: np.ndarray, params: OrbShortParams, frame: int
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of one frame from 3D points X (N, 3) and their pixels uv (N, 2) (EPnP RANSAC, then
    Levenberg-Marquardt on the inliers) and the inlier indices; raises _Failure with the reason when it fails."""
    if len(X) < params.min_matches:
        raise _Failure(f"frame {frame}: only {len(X)} ORB matches with the triangulated points (need "
                       f"{params.min_matches})")
    obj = np.ascontiguousarray(X, dtype=np.float64)
    img = np.ascontiguousarray(uv, dtype=np.float64)
    cv2.setRNGSeed(int(params.seed))
    ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, K, None, iterationsCount=int(params.pnp_iterations),
                                             reprojectionError=float(params.pnp_reproj_px),
                                             confidence=float(params.confidence), flags=cv2.SOLVEPNP_EPNP)
    n_in = 0 if inl is None else len(inl)
    if not ok or n_in < params.min_pnp_inliers:
        raise _Failure(f"frame {frame}: PnP found only {n_in} inliers among {len(X)} matches with the triangulated "
                       f"points (need {params.min_pnp_inliers})")
    inl = np.ravel(inl)
    rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    t = np.ravel(tvec)
    if not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise _Failure(f"frame {frame}: PnP gave a non-finite pose")
    uv_hat, z = _project(K, R, t, obj)
    err = np.linalg.norm(uv_hat - img, axis=1)
    inl = np.flatnonzero((z > 0) & (err <= params.pnp_reproj_px))
    if len(inl) < params.min_pnp_inliers:
        raise _Failure(f"frame {frame}: after refinement only {len(inl)} of {len(X)} matches reproject within "
                       f"{params.pnp_reproj_px:g} px (need {params.min_pnp_inliers})")
    return R, t, inl


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors r (N, 3) (axis x angle, radians)."""
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-12
    Kx = _hat(r / np.where(small, 1.0, theta)[:, None])
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    R = np.eye(3)[None] + s * Kx + (1 - c) * (Kx @ Kx)
    R[small] = np.eye(3)
    return R


def _hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices (N, 3, 3) of vectors v (N, 3): hat(v) @ w = v x w."""
    H = np.zeros((len(v), 3, 3))
    H[:, 0, 1], H[:, 0, 2], H[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    return H - np.transpose(H, (0, 2, 1))


def _ba_residuals(K, R, t, Q, obs_frame, obs_pid, obs_uv):
    """Per observation of a point Q = (a, b, rho) (camera-0 ray (a, b, 1), inverse depth rho) in its camera
    (R, t): the reprojection residual (N, 2), and what the Jacobians reuse, (Rf, q, Rm = R ray, tf, Y = Rm + rho t,
    z). The point projects as R (a, b, 1) + rho t (scale-free)."""
    Rf = R[obs_frame]
    q = Q[obs_pid]
    ray = np.stack([q[:, 0], q[:, 1], np.ones(len(q))], axis=1)
    Rm = np.einsum("nij,nj->ni", Rf, ray)
    tf = t[obs_frame]
    Y = Rm + q[:, 2:3] * tf
    z = np.maximum(Y[:, 2], 1e-9)
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    u = (fx * Y[:, 0] + s * Y[:, 1]) / z + K[0, 2]
    v = fy * Y[:, 1] / z + K[1, 2]
    e = np.stack([u - obs_uv[:, 0], v - obs_uv[:, 1]], axis=1)
    return e, (Rf, q, Rm, tf, Y, z)


def _huber_cost(e: np.ndarray, Y: np.ndarray, huber_px: float) -> float:
    """The total Huber cost of the residuals e (N, 2) of the points in front of their camera (Y[:, 2] > 0)."""
    norm = np.linalg.norm(e, axis=1)
    front = Y[:, 2] > 1e-9
    return float(np.sum(np.where(norm <= huber_px, 0.5 * norm ** 2, huber_px * (norm - 0.5 * huber_px))[front]))


def _ba_terms(K, R, t, Q, obs_frame, obs_pid, obs_uv, huber_px):
    """Per observation of a point Q = (a, b, rho): residual (N, 2), Huber weight (N,), Jacobians w.r.t. its
    camera's (rotation, translation) left increment (N, 2, 6) and w.r.t. (a, b, rho) (N, 2, 3); and the total Huber
    cost (``_ba_residuals``, ``_huber_cost``)."""
    e, (Rf, q, Rm, tf, Y, z) = _ba_residuals(K, R, t, Q, obs_frame, obs_pid, obs_uv)
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    Jp = np.zeros((len(z), 2, 3))
    Jp[:, 0, 0], Jp[:, 0, 1], Jp[:, 0, 2] = fx / z, s / z, -(fx * Y[:, 0] + s * Y[:, 1]) / z ** 2
    Jp[:, 1, 1], Jp[:, 1, 2] = fy / z, -fy * Y[:, 1] / z ** 2
    A = np.concatenate([-Jp @ _hat(Rm), Jp * q[:, 2, None, None]], axis=2)  # R <- exp(dtheta) R, t <- t + dt
    B = Jp @ np.stack([Rf[:, :, 0], Rf[:, :, 1], tf], axis=2)  # d e / d (a, b, rho)
    norm = np.linalg.norm(e, axis=1)
    front = Y[:, 2] > 1e-9
    w = np.where(front, np.where(norm <= huber_px, 1.0, huber_px / np.maximum(norm, 1e-12)), 0.0)
    return e, w, A, B, _huber_cost(e, Y, huber_px)


def _sum_by(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """out[k] = sum of values[i] over i with index[i] == k, for k < n (values (N, ...), out (n, ...))."""
    flat = values.reshape(len(values), -1)
    out = np.stack([np.bincount(index, weights=flat[:, j], minlength=n) for j in range(flat.shape[1])], axis=1)
    return out.reshape((n,) + values.shape[1:])


def bundle_adjust(K: np.ndarray, Tcw: list[np.ndarray], X: np.ndarray, obs_frame: np.ndarray, obs_pid: np.ndarray,
                  obs_uv: np.ndarray, params: OrbShortParams) -> tuple[list[np.ndarray], np.ndarray]:
    """World-to-camera poses Tcw[1:] and points X (M, 3, camera-0 coordinates, in front of camera 0) minimising the
    Huber-robust reprojection error of the observations (index into Tcw, point, pixel): Levenberg-Marquardt
    over inverse-depth points with the Schur complement on the points; Tcw[0] (frame 0) is held at the identity and
    a stiff gauge term keeps |t| of Tcw[1] (frame k) at 1, the snippet's scale. A point that ends behind camera 0
    (or came in NaN) comes back as NaN."""
    L, M = len(Tcw), len(X)
    n = L - 1
    R = np.stack([T[:3, :3] for T in Tcw])
    t = np.stack([T[:3, 3] for T in Tcw])
    lost = ~np.isfinite(X).all(axis=1)  # points dropped earlier (no observations left): parked, returned NaN
    X = np.where(lost[:, None], [0.0, 0.0, 1.0], X)
    X = np.stack([X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], 1.0 / X[:, 2]], axis=1)  # (a, b, rho)
    huber = float(params.ba_huber_px)

    def total(R, t, X):
        e, parts = _ba_residuals(K, R, t, X, obs_frame, obs_pid, obs_uv)
        cost = _huber_cost(e, parts[4], huber)
        return cost + 0.5 * (_SCALE_WEIGHT * (np.linalg.norm(t[1]) - 1.0)) ** 2

    lam = 1e-3
    cost = total(R, t, X)
    moving = obs_frame > 0
    fm, pm = obs_frame[moving] - 1, obs_pid[moving]
    for _ in range(int(params.ba_iterations)):
        e, w, A, B, _ = _ba_terms(K, R, t, X, obs_frame, obs_pid, obs_uv, huber)
        wBt = np.transpose(B * w[:, None, None], (0, 2, 1))  # (N, 3, 2)
        Hxx = _sum_by(obs_pid, wBt @ B, M)
        gx = _sum_by(obs_pid, (wBt @ e[:, :, None])[:, :, 0], M)
        wAt = np.transpose(A[moving] * w[moving, None, None], (0, 2, 1))  # (N', 6, 2)
        Hpp = _sum_by(fm, wAt @ A[moving], n)
        gp = _sum_by(fm, (wAt @ e[moving, :, None])[:, :, 0], n)
        Hpx = _sum_by(fm * M + pm, wAt @ B[moving], n * M).reshape(n, M, 6, 3)
        Hpx_flat = np.transpose(Hpx, (0, 2, 1, 3)).reshape(6 * n, 3 * M)  # rows (frame, 6), columns (point, 3)
        # gauge: r = W (|t_1| - 1), d r / d t_1 = W t_1 / |t_1|
        nt = np.linalg.norm(t[1])
        jt = _SCALE_WEIGHT * t[1] / nt
        Hpp[0, 3:, 3:] += np.outer(jt, jt)
        gp[0, 3:] += jt * _SCALE_WEIGHT * (nt - 1.0)
        Hpp_full = np.zeros((6 * n, 6 * n))
        for k in range(n):
            Hpp_full[6 * k:6 * k + 6, 6 * k:6 * k + 6] = Hpp[k]
        while True:
            Hxx_d = Hxx + (lam * np.einsum("nii->ni", Hxx) + 1e-12)[:, :, None] * np.eye(3)[None]
            Hinv = np.linalg.inv(Hxx_d)
            HpxHinv = (np.transpose(Hpx, (1, 0, 2, 3)) @ Hinv[:, None]).transpose(1, 2, 0, 3).reshape(6 * n, 3 * M)
            S = Hpp_full + lam * np.diag(np.diag(Hpp_full)) - HpxHinv @ Hpx_flat.T
            b = -gp.ravel() + HpxHinv @ gx.ravel()
            try:
                dp = np.linalg.solve(S, b)
            except np.linalg.LinAlgError:
                dp = None
            if dp is not None and np.isfinite(dp).all():
                rhs = gx + (Hpx_flat.T @ dp).reshape(M, 3)
                dx = -(Hinv @ rhs[:, :, None])[:, :, 0]
                dp = dp.reshape(n, 6)
                R_new = R.copy()
                R_new[1:] = _rodrigues(dp[:, :3]) @ R[1:]
                t_new = t.copy()
                t_new[1:] += dp[:, 3:]
                X_new = X + dx
                cost_new = total(R_new, t_new, X_new)
                if np.isfinite(cost_new) and cost_new < cost:
                    break
            lam *= 10.0
            if lam > 1e8:
                return [_pose(R[k], t[k]) for k in range(L)], _from_inverse_depth(X, lost)
        converged = cost - cost_new < 1e-6 * cost
        R, t, X, cost = R_new, t_new, X_new, cost_new
        lam = max(lam / 10.0, 1e-7)
        if converged:
            break
    return [_pose(R[k], t[k]) for k in range(L)], _from_inverse_depth(X, lost)


def _from_inverse_depth(Q: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """Camera-0 points (M, 3) of (a, b, rho) rays and inverse depths; NaN rows where rho <= 0 or lost."""
    with np.errstate(divide="ignore", invalid="ignore"):
        X = np.stack([Q[:, 0], Q[:, 1], np.ones(len(Q))], axis=1) / Q[:, 2:3]
    X[~(Q[:, 2] > 0) | lost] = np.nan
    return X


def _reprojection_errors(K: np.ndarray, Tcw: list[np.ndarray], X: np.ndarray, obs_frame: np.ndarray,
                         obs_pid: np.ndarray, obs_uv: np.ndarray) -> np.ndarray:
    """Pixel distance between each observation and its point's projection (inf behind the camera)."""
    err = np.empty(len(obs_pid))
    for f in np.unique(obs_frame):
        sel = obs_frame == f
        uv, z = _project(K, Tcw[f][:3, :3], Tcw[f][:3, 3], X[obs_pid[sel]])
        err[sel] = np.where(z > 0, np.linalg.norm(uv - obs_uv[sel], axis=1), np.inf)
    return err


def _track(feats: list[Features], K: np.ndarray, m: _Map, k: int, params: OrbShortParams) -> list[np.ndarray]:
    """World-to-camera 4x4 poses of all frames (frame 0 identity, frame k from the initialisation, |t_k| = 1): PnP
    of every other frame in order against the points, each followed (with bundle_adjust) by a bundle adjustment of
    all frames so far; 2D-3D matches come from frames 0 and k's descriptors of the points and from the inlier
    keypoints of the nearest frame already solved."""
    L = len(feats)
    M = len(m.X)
    X = m.X.copy()
    pid = np.arange(M)
    slots = [0, k]  # solved frames, in the order bundle_adjust sees them (slot 0 fixed, slot 1 carries the scale)
    Tcw = [np.eye(4), _pose(m.R, m.t)]
    obs_slot = np.r_[np.zeros(M, dtype=np.int64), np.ones(M, dtype=np.int64)]
    obs_pid = np.r_[pid, pid]
    obs_kp = np.r_[m.kp0, m.kp1]  # keypoint index of each observation in its frame
    obs_uv = np.concatenate([feats[0].pts[m.kp0], feats[k].pts[m.kp1]])
    tracked = {0: (m.kp0, pid), k: (m.kp1, pid)}  # frame -> (its keypoints, their point ids) that are inliers
    for i in (j for j in range(1, L) if j != k):
        f = feats[i]
        near = min(slots, key=lambda j: (abs(j - i), j))
        pairs = []
        for src in dict.fromkeys((0, k, near)):  # 2D-3D candidates through each source frame's keypoints
            src_kp, src_pid = tracked[src]
            mm = match(feats[src].desc[src_kp], f.desc, params)  # (row of src_kp, keypoint of frame i)
            if len(mm):
                pairs.append(np.stack([mm[:, 1], src_pid[mm[:, 0]]], axis=1))
        kps, pids = _correspondences(pairs)
        R, t, inl = pnp(X[pids], f.pts[kps], K, params, i)
        kps, pids = kps[inl], pids[inl]
        slots.append(i)
        Tcw.append(_pose(R, t))
        obs_slot = np.r_[obs_slot, np.full(len(pids), len(slots) - 1, dtype=np.int64)]
        obs_pid = np.r_[obs_pid, pids]
        obs_kp = np.r_[obs_kp, kps]
        obs_uv = np.concatenate([obs_uv, f.pts[kps]])
        if params.bundle_adjust:
            Tcw, X = bundle_adjust(K, Tcw, X, obs_slot, obs_pid, obs_uv, params)
            good = _reprojection_errors(K, Tcw, X, obs_slot, obs_pid, obs_uv) <= params.pnp_reproj_px
            n_good = int(good[obs_slot == len(slots) - 1].sum())
            if n_good < params.min_pnp_inliers:
                raise _Failure(f"frame {i}: after bundle adjustment only {n_good} of its matches with the "
                               f"triangulated points reproject within {params.pnp_reproj_px:g} px (need "
                               f"{params.min_pnp_inliers})")
            obs_slot, obs_pid, obs_kp, obs_uv = obs_slot[good], obs_pid[good], obs_kp[good], obs_uv[good]
        for j, src in enumerate(slots):  # every solved frame's inlier keypoints and their points
            sel = obs_slot == j
            tracked[src] = (obs_kp[sel], obs_pid[sel])
    scale = 1.0 / np.linalg.norm(Tcw[1][:3, 3])  # exactly the initial pair's unit translation
    out = [None] * L
    for j, T in zip(slots, Tcw):
        T = T.copy()
        T[:3, 3] *= scale
        out[j] = T
    return out


def orb_short(images, K, params: OrbShortParams | None = None, features: list[Features] | None = None
              ) -> BaselineResult:
    """Camera-to-first-camera poses of a short snippet from ORB features alone (essential matrix on frames 0-1,
    triangulation, PnP for the rest), or a failed result with its reason; images: sequence of L >= 2 gray images
    (H, W), uint8 or float in [0, 1]; K (3, 3) intrinsics of those images; features: each image's ``detect`` with
    the same params, already detected (a FrameStore's), instead of detecting them here. ValueError on malformed
    input."""
    start = time.perf_counter()
    p = OrbShortParams() if params is None else params
    imgs, K = _check_input(images, K)
    L = len(imgs)
    if features is not None and (len(features) != L or not all(isinstance(f, Features) for f in features)):
        raise ValueError(f"features must be one Features per image ({L}), got {len(features)} "
                         f"({', '.join(sorted({type(f).__name__ for f in features}))})")
    if not -L < p.init_frame < L or p.init_frame % L == 0:
        raise ValueError(f"init_frame {p.init_frame} does not name a frame other than 0 in a snippet of {L} images")
    k = p.init_frame % L
    T = np.full((L, 4, 4), np.nan)
    T[0] = np.eye(4)
    n_points = 0
    try:
        feats = list(features) if features is not None else [detect(im, p) for im in imgs]
        while True:
            try:
                m = initialise(feats[0], feats[k], K, p, k)
                break
            except _NoParallax:
                if not p.wait_for_parallax or k + 1 >= L:
                    raise
                k += 1
        n_points = len(m.X)
        world_to_cam = _track(feats, K, m, k, p)
    except _Failure as exc:
        return BaselineResult(T_c0_c=T, failed=True, reason=str(exc), n_points=n_points,
                              seconds=time.perf_counter() - start)
    for i, Tcw in enumerate(world_to_cam[1:], start=1):
        T[i] = _inverse_pose(Tcw[:3, :3], Tcw[:3, 3])
    T[0] = np.eye(4)
    if not np.isfinite(T).all():  # cannot happen after the checks above; never return a partial pose
        bad = int(np.flatnonzero(~np.isfinite(T.reshape(L, -1)).all(axis=1))[0])
        T = np.full((L, 4, 4), np.nan)
        T[0] = np.eye(4)
        return BaselineResult(T_c0_c=T, failed=True, reason=f"frame {bad}: non-finite pose", n_points=n_points,
                              seconds=time.perf_counter() - start)
    return BaselineResult(T_c0_c=T, failed=False, reason="", n_points=n_points, seconds=time.perf_counter() - start)
