"""Parameters of the front-end, named after the paper's symbols, each with its unit (loaded from configs/*.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..validation import check_number
from .tracking import TrackingParams


@dataclass(frozen=True)
class KeyframeParams:
    """Keyframe insertion (paper §IV-A) and keyframe criteria (§IV-E)."""

    sigma0_ratio: float = 0.1  # sigma0 = sigma0_ratio * mu0: prior std of inverse depth as a fraction of the prediction, -
    alpha0_plus_beta0: float = 10.0  # alpha0 + beta0: Beta prior pseudo-count (its mean alpha0/(alpha0+beta0) = mask), -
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
    min_patch_std: float = 0.01  # keyframe 3x3 patches with a smaller intensity std are textureless: no measurement, [0,1]
    patch_depth: str = "per_pixel"  # 'per_pixel': every patch pixel takes the same step of its own range (the paper's
    #                                 "whole patch discretised together"); 'centre': the centre's depth (9x slower), -
    min_inv_depth: float = 1e-3  # lower clamp of the search range, 1/m
    tau_lambda_px: float = 1.0  # tau_lambda: assumed one-pixel matching std along the epipolar line, px
    cpu_chunk_pixels: int = 65536  # on the CPU, search at most this many pixels (batch x image) at a time (cache), px

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("n_samples", self.n_samples, ge=2, integer=True)
        check_number("n_sigma", self.n_sigma, gt=0)
        check_number("ncc_threshold", self.ncc_threshold, ge=-1, le=1)
        check_number("min_patch_std", self.min_patch_std, ge=0)
        if self.patch_depth not in ("centre", "per_pixel"):
            raise ValueError(f"patch_depth must be 'centre' or 'per_pixel', got {self.patch_depth!r}")
        check_number("min_inv_depth", self.min_inv_depth, gt=0)
        check_number("tau_lambda_px", self.tau_lambda_px, gt=0)
        check_number("cpu_chunk_pixels", self.cpu_chunk_pixels, ge=0, integer=True)


@dataclass(frozen=True)
class PosteriorParams:
    """Gaussian x Beta posterior update (paper §IV-D, Vogiatzis & Hernandez)."""

    inv_depth_range: float = 2.0  # width of the uniform outlier distribution [d_min, d_max] in inverse depth, 1/m
    min_sigma2: float = 1e-12  # floor of the posterior variance, (1/m)^2
    failed_match_penalty: bool = True  # a textured pixel that matches nowhere in mu +- 2 sigma adds 1 to beta (SVO), -

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        check_number("inv_depth_range", self.inv_depth_range, gt=0)
        check_number("min_sigma2", self.min_sigma2, gt=0)
        if not isinstance(self.failed_match_penalty, bool):
            raise ValueError(f"failed_match_penalty must be true or false, got {self.failed_match_penalty!r}")


@dataclass(frozen=True)
class SemanticParams:
    """Keyframe propagation of class probabilities (paper §IV-E, SemanticFusion)."""

    min_inlier_prob: float = 0.5  # only last-keyframe pixels with alpha/(alpha+beta) at least this are propagated, prob.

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
    depth_search: DepthSearchParams = field(default_factory=DepthSearchParams)
    posterior: PosteriorParams = field(default_factory=PosteriorParams)
    semantics: SemanticParams = field(default_factory=SemanticParams)
    invalid_prediction: str = "error"  # NaN/inf/<=0 inverse depth or mask outside [0,1]: 'error' or 'mask' (counted), -

    def __post_init__(self):
        """ValueError naming the field when a value is outside its range."""
        if not isinstance(self.constant_motion, bool):
            raise ValueError(f"constant_motion must be true or false, got {self.constant_motion!r}")
        if isinstance(self.initial_forward_guesses, (str, bytes)) or not hasattr(self.initial_forward_guesses, "__len__"):
            raise ValueError(f"initial_forward_guesses must be a list of numbers, got {self.initial_forward_guesses!r}")
        for i, g in enumerate(self.initial_forward_guesses):
            check_number(f"initial_forward_guesses[{i}]", g, gt=0)
        if self.invalid_prediction not in ("error", "mask"):
            raise ValueError(f"invalid_prediction must be 'error' or 'mask', got {self.invalid_prediction!r}")
