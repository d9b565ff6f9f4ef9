"""Parameters of the front-end, named after the paper's symbols, each with its unit (loaded from configs/*.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ..predictors.base import InvalidPrediction
from ..validation import Choice, check_number

__all__ = ["DepthSearchParams", "FrontendParams", "KeyframeParams", "Normalisation", "PatchDepth", "PosteriorParams",
           "PosteriorParts", "SemanticParams", "Solver", "TrackingParams", "check_iterations"]


class Solver(Choice):
    """The step of the alignment's iterations: Gauss-Newton, or Levenberg-Marquardt with DSO's λ schedule."""

    GN = "gn"
    LM = "lm"


class Normalisation(Choice):
    """What eq. (5)'s data term is averaged over: the pixels in view V, as printed (1/|V|), or all pixels with a
    valid inverse depth D, those that left V charged the Huber cost of one threshold residual, huber(δ) = δ²/2
    (1/|D|): without that charge a pose that pushes hard pixels out of view looks cheaper (results/real)."""

    VALID = "valid"
    DEPTH = "depth"


class PatchDepth(Choice):
    """How the depth search places the 3x3 patch at a candidate: every pixel at the same step of its own range
    μ ± 2σ (the paper's "entire patch discretized together"), or all nine at the centre's candidate."""

    PER_PIXEL = "per_pixel"
    CENTRE = "centre"


class PosteriorParts(Choice):
    """What the posterior update changes: the whole state (the paper), only the inlier ratio's Beta (μ, σ stay the
    prior's), or only the inverse depth's Gaussian (α, β stay the prior's)."""

    BOTH = "both"
    INLIER_RATIO = "inlier_ratio"
    INVERSE_DEPTH = "inverse_depth"


@dataclass(frozen=True)
class TrackingParams:
    """Direct image alignment, eq. (5) (paper §IV "Pose Estimation"; defaults after DSO and LSD-SLAM)."""

    pyramid_levels: int = 4  # number of pyramid levels (level 0 = full resolution), -
    iterations: tuple[int, ...] = (20, 20, 15, 10)  # max iterations per level, coarse -> fine, one per level, -
    huber_delta: float = 9.0 / 255.0  # Huber threshold on the residual, intensity units on [0, 1] (DSO 9/255)
    w_affine: float = 1e-4  # weight w of the affine regulariser w[(a-1)^2 + b^2], same units as the mean Huber cost
    solver: Solver = Solver.GN  # 'gn' (Gauss-Newton) or 'lm' (Levenberg-Marquardt), -
    normalisation: Normalisation = Normalisation.DEPTH  # 'depth': eq. (5) over the pixels with depth, those out of
    #                                 view at huber(delta); 'valid': over |V| as printed in the paper, -
    lm_lambda0: float = 0.01  # initial LM damping at each level (H_ii *= 1 + lambda), -
    min_valid_ratio: float = 0.1  # fail below this |V| / (#pixels with valid depth) at level 0, fraction
    step_tol: float = 1e-4  # converged when ||increment|| (8 params: m, rad, -, -) falls below this
    rel_cost_tol: float = 1e-4  # converged when an accepted step lowers the cost by less than this fraction
    min_z: float = 1e-3  # points closer than this in front of the current camera are excluded, depth units (m)
    max_translation_jump: float = 0.5  # fail if |t - t_init| exceeds this times the keyframe median depth, -
    max_rotation_jump_deg: float = 30.0  # fail if the rotation moves further than this from the guess, degrees
    max_cost_increase: float = 0.5  # fail if the final cost exceeds the guess's cost by this fraction, -
    accumulate_float64: bool = False  # form J^T W J in float64 (else float32 row sums, added up in float64), -
    check_coarse_levels: bool = True  # a finer level starts from the coarser level's result only where its own cost
    #                                   is not lower at the coarser level's start (else from that start), -
    multistart_levels: int = 1  # coarsest levels on which extra initial guesses are aligned before picking one, -
    cpu_chunk_pixels: int = 65536  # on the CPU, align at most this many pixels (batch x level) at a time, so the
    #                                working set stays in cache (0: the whole batch at once), pixels
    min_affine_gain: float = 0.25  # fail if the affine gain a ends below this (e.g. a black frame), -
    max_affine_gain: float = 4.0  # fail if the affine gain a ends above this, -
    min_image_std: float = 0.005  # fail if the current frame's intensity std is below this (no texture), [0,1]
    max_photometric_error: float = float("inf")  # fail if the final mean weighted |residual| at level 0 is above this
    #                                 (a pose that does not explain the frame), intensity [0,1]

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range (inf allowed on the 'fail if above' bounds)."""
        check_number("pyramid_levels", self.pyramid_levels, ge=1, integer=True)
        object.__setattr__(self, "iterations", check_iterations(self.iterations, self.pyramid_levels))
        check_number("huber_delta", self.huber_delta, gt=0)
        check_number("w_affine", self.w_affine, ge=0)
        object.__setattr__(self, "solver", Solver.parse(self.solver, "solver"))
        object.__setattr__(self, "normalisation", Normalisation.parse(self.normalisation, "normalisation"))
        check_number("lm_lambda0", self.lm_lambda0, gt=0)
        check_number("min_valid_ratio", self.min_valid_ratio, ge=0, le=1)
        check_number("step_tol", self.step_tol, gt=0)
        check_number("rel_cost_tol", self.rel_cost_tol, gt=0)
        check_number("min_z", self.min_z, gt=0)
        check_number("max_translation_jump", self.max_translation_jump, gt=0, finite=False)
        check_number("max_rotation_jump_deg", self.max_rotation_jump_deg, gt=0, finite=False)
        check_number("max_cost_increase", self.max_cost_increase, ge=0, finite=False)
        if not isinstance(self.accumulate_float64, (bool, np.bool_)):
            raise ValueError(f"accumulate_float64 must be true or false, got {self.accumulate_float64!r}")
        if not isinstance(self.check_coarse_levels, (bool, np.bool_)):
            raise ValueError(f"check_coarse_levels must be true or false, got {self.check_coarse_levels!r}")
        check_number("multistart_levels", self.multistart_levels, ge=0, integer=True)
        check_number("cpu_chunk_pixels", self.cpu_chunk_pixels, ge=0, integer=True)
        check_number("min_affine_gain", self.min_affine_gain, ge=0)
        check_number("max_affine_gain", self.max_affine_gain, gt=0, finite=False)
        if not self.min_affine_gain < self.max_affine_gain:
            raise ValueError(f"min_affine_gain ({self.min_affine_gain:g}) must be below max_affine_gain "
                             f"({self.max_affine_gain:g})")
        check_number("min_image_std", self.min_image_std, ge=0)
        check_number("max_photometric_error", self.max_photometric_error, gt=0, finite=False)


def check_iterations(iterations, levels: int) -> tuple[int, ...]:
    """``iterations`` as a tuple of ints, one per pyramid level, each >= 0 and at least one > 0; else ValueError."""
    if isinstance(iterations, (str, bytes)) or not hasattr(iterations, "__len__"):
        raise ValueError(f"iterations must be a list of {levels} integers (one per pyramid level), got {iterations!r}")
    its = tuple(iterations)
    if len(its) != levels:
        raise ValueError(f"iterations needs one entry per level ({levels}), got {its}")
    bad = [v for v in its if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0]
    if bad:
        raise ValueError(f"iterations must be integers >= 0 (max iterations per level, coarse -> fine), got {its}: "
                         f"{bad[0]!r} is not")
    if not any(v > 0 for v in its):
        raise ValueError(f"iterations must have at least one level with > 0 iterations, got {its}")
    return tuple(int(v) for v in its)


@dataclass(frozen=True)
class KeyframeParams:
    """Keyframe insertion (paper §IV-A) and keyframe criteria (§IV-E)."""

    sigma0_ratio: float = 0.1  # sigma0 = sigma0_ratio * mu0: prior std of inverse depth as a fraction of the
    #                            prediction, -
    alpha0_plus_beta0: float = 10.0  # alpha0 + beta0: Beta prior pseudo-count (its mean alpha0/(alpha0+beta0) =
    #                                  mask), -
    mask_eps: float = 1e-3  # the mask is clipped to [eps, 1 - eps] so that alpha0, beta0 > 0, probability
    max_frames: int = 10  # N: insert a keyframe once this many frames were tracked against the current one, frames
    min_valid_ratio: float = 0.5  # insert a keyframe when |V| / (pixels with depth) falls below this, fraction

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("sigma0_ratio", self.sigma0_ratio, gt=0)
        check_number("alpha0_plus_beta0", self.alpha0_plus_beta0, gt=0)
        check_number("mask_eps", self.mask_eps, gt=0, lt=0.5)
        check_number("max_frames", self.max_frames, ge=1, integer=True)
        check_number("min_valid_ratio", self.min_valid_ratio, ge=0, le=1)


@dataclass(frozen=True)
class DepthSearchParams:
    """Discrete depth search (paper §IV-C): grid over mu +- 2 sigma maximising 3x3 NCC."""

    n_samples: int = 8  # inverse-depth candidates over mu +- n_sigma * sigma (16 gave the same ATE, 2x slower), count
    n_sigma: float = 2.0  # half-width of the search range in sigma, -
    ncc_threshold: float = 0.5  # best NCC below this gives no measurement (REMODE: 0.5), -
    min_patch_std: float = 0.01  # keyframe 3x3 patches with a smaller intensity std are textureless: no
    #                              measurement, [0,1]
    patch_depth: PatchDepth = PatchDepth.PER_PIXEL  # 'per_pixel': every patch pixel takes the same step of its own
    #                                 range (the paper's "whole patch discretised together"); 'centre': the centre's
    #                                 depth (9x slower), -
    min_inv_depth: float = 1e-3  # lower clamp of the search range, 1/m
    tau_lambda_px: float = 1.0  # tau_lambda: assumed one-pixel matching std along the epipolar line, px
    cpu_chunk_pixels: int = 65536  # on the CPU, search at most this many pixels (batch x image) at a time (cache), px

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("n_samples", self.n_samples, ge=2, integer=True)
        check_number("n_sigma", self.n_sigma, gt=0)
        check_number("ncc_threshold", self.ncc_threshold, ge=-1, le=1)
        check_number("min_patch_std", self.min_patch_std, ge=0)
        object.__setattr__(self, "patch_depth", PatchDepth.parse(self.patch_depth, "patch_depth"))
        check_number("min_inv_depth", self.min_inv_depth, gt=0)
        check_number("tau_lambda_px", self.tau_lambda_px, gt=0)
        check_number("cpu_chunk_pixels", self.cpu_chunk_pixels, ge=0, integer=True)

    def search_options(self) -> dict:
        """discrete_depth_search's keyword arguments: every field here, by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class PosteriorParams:
    """Gaussian x Beta posterior update (paper §IV-D, Vogiatzis & Hernández 2011)."""

    inv_depth_range: float = 2.0  # width of the uniform outlier distribution [d_min, d_max] in inverse depth, 1/m
    min_sigma2: float = 1e-12  # floor of the posterior variance, (1/m)^2
    failed_match_penalty: bool = True  # a textured pixel that matches nowhere in mu +- 2 sigma adds 1 to beta (SVO), -
    parts: PosteriorParts = PosteriorParts.BOTH  # 'both': mu, sigma and alpha, beta (the paper); 'inlier_ratio':
    #                         alpha, beta only (a prior more accurate than the search's measurements keeps its depth:
    #                         results/cnn/real/posterior_update.md); 'inverse_depth': mu, sigma only, -

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("inv_depth_range", self.inv_depth_range, gt=0)
        check_number("min_sigma2", self.min_sigma2, gt=0)
        if not isinstance(self.failed_match_penalty, bool):
            raise ValueError(f"failed_match_penalty must be true or false, got {self.failed_match_penalty!r}")
        object.__setattr__(self, "parts", PosteriorParts.parse(self.parts, "parts"))


@dataclass(frozen=True)
class SemanticParams:
    """Keyframe propagation of class probabilities (paper §IV-E, SemanticFusion)."""

    min_inlier_prob: float = 0.5  # only last-keyframe pixels with alpha/(alpha+beta) at least this are propagated,
    #                               prob.

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("min_inlier_prob", self.min_inlier_prob, ge=0, le=1)


@dataclass(frozen=True)
class FrontendParams:
    """Everything Algorithm 1 needs besides the setting and the predictor."""

    keyframe: KeyframeParams = field(default_factory=KeyframeParams)
    tracking: TrackingParams = field(default_factory=TrackingParams)
    constant_motion: bool = True  # initialise each frame's pose by the constant-motion model (off for ScanNet), -
    initial_forward_guesses: tuple[float, ...] = (0.02, 0.05, 0.1)  # extra starts for a frame with no motion
    #                                 history: forward moves of these fractions of the median depth ([] = none), -
    rotation_guesses_deg: tuple[float, ...] = ()  # extra starts for every frame: the guess turned by each of these
    #                                 angles about the current camera's x, y and z axes, both ways (6 per angle, DSO's
    #                                 rotation fan; [] = none), degrees
    retry_rotation_guesses_deg: tuple[float, ...] = (3.0, 6.0, 12.0, 16.0)  # a frame whose tracking failed (diverged,
    #                                 implausible gain, too few valid pixels) is tracked once more from the guess, the
    #                                 last pose and the guess turned by these angles about each axis, chosen over the
    #                                 two coarsest levels, with a = 1, b = 0 ([] = no retry), degrees
    depth_search: DepthSearchParams = field(default_factory=DepthSearchParams)
    posterior: PosteriorParams = field(default_factory=PosteriorParams)
    semantics: SemanticParams = field(default_factory=SemanticParams)
    invalid_prediction: InvalidPrediction = InvalidPrediction.ERROR  # NaN/inf/<=0 inverse depth or mask outside
    #                                 [0,1]: 'error' or 'mask' (counted), -

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        if not isinstance(self.constant_motion, bool):
            raise ValueError(f"constant_motion must be true or false, got {self.constant_motion!r}")
        guesses = self.initial_forward_guesses
        if isinstance(guesses, (str, bytes)) or not hasattr(guesses, "__len__"):
            raise ValueError(f"initial_forward_guesses must be a list of numbers, got {self.initial_forward_guesses!r}")
        for i, g in enumerate(self.initial_forward_guesses):
            check_number(f"initial_forward_guesses[{i}]", g, gt=0)
        for name in ("rotation_guesses_deg", "retry_rotation_guesses_deg"):
            rot = getattr(self, name)
            if isinstance(rot, (str, bytes)) or not hasattr(rot, "__len__"):
                raise ValueError(f"{name} must be a list of numbers, got {rot!r}")
            for i, g in enumerate(rot):
                check_number(f"{name}[{i}]", g, gt=0, le=90)
        object.__setattr__(self, "invalid_prediction",
                           InvalidPrediction.parse(self.invalid_prediction, "invalid_prediction"))
