"""Discrete depth search on analytically rendered planes with a known pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend_eval import native
from frontend_eval.frontend.backend import Backend
from frontend_eval.frontend.depth_filter import search_range
from frontend_eval.frontend.depth_search import (
    candidate_inv_depths,
    discrete_depth_search,
)
from frontend_eval.frontend.params import DepthSearchParams, PatchDepth

H, W = 60, 80
FX = FY = 120.0
CX, CY = (W - 1) / 2, (H - 1) / 2
N_SAMPLES = 16


def _K():
    return torch.tensor([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]], dtype=torch.float64)


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


class Plane:
    """Plane n·X = d in keyframe coordinates with a procedural texture; a flat (textureless) disc on it."""

    def __init__(self, n, d, flat_centre=None, flat_radius=0.0, seed=0):
        self.n = np.asarray(n, float) / np.linalg.norm(n)
        self.d = float(d)
        a = np.cross(self.n, [0.0, 1.0, 0.0] if abs(self.n[1]) < 0.9 else [1.0, 0.0, 0.0])
        self.e1 = a / np.linalg.norm(a)
        self.e2 = np.cross(self.n, self.e1)
        rng = np.random.default_rng(seed)
        k = 12
        ang = rng.uniform(0, np.pi, k)
        wavelength = rng.uniform(0.12, 0.5, k)  # metres: ~4-15 px at 4 m with fx = 120
        self.freq = np.stack([np.cos(ang), np.sin(ang)], 1) * (2 * np.pi / wavelength)[:, None]
        self.phase = rng.uniform(0, 2 * np.pi, k)
        self.amp = rng.uniform(0.5, 1.0, k)
        self.flat_centre = None if flat_centre is None else np.asarray(flat_centre, float)
        self.flat_radius = flat_radius

    def texture(self, X):
        """Intensity in about [0.1, 0.9] at keyframe points X (..., 3)."""
        st = np.stack([X @ self.e1, X @ self.e2], -1)
        val = (np.sin(st @ self.freq.T + self.phase) * self.amp).sum(-1)
        val = 0.5 + 0.4 * val / self.amp.sum() * 2.2
        if self.flat_centre is not None:
            flat = np.linalg.norm(X - self.flat_centre, axis=-1) < self.flat_radius
            val = np.where(flat, 0.5, val)
        return np.clip(val, 0.02, 0.98)

    def render(self, R_f_kf, t_f_kf):
        """(image (H,W), inverse depth (H,W)) seen by a camera with pose T_f_kf = [R, t] (keyframe -> camera)."""
        v, u = np.mgrid[0:H, 0:W].astype(float)
        rays = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1)
        R_kf_f = R_f_kf.T
        origin = -R_kf_f @ t_f_kf  # camera centre in keyframe coordinates
        dirs = rays @ R_kf_f.T  # ray directions in keyframe coordinates (z_cam = 1)
        lam = (self.d - self.n @ origin) / (dirs @ self.n)  # = depth in that camera
        X = origin + lam[..., None] * dirs
        return self.texture(X), 1.0 / lam


def _scene(plane, R, t, affine=(1.0, 0.0)):
    """Tensors for a keyframe at the origin and a frame at T_f_kf = [R, t] (current frame intensities a·I + b)."""
    I_kf, rho_kf = plane.render(np.eye(3), np.zeros(3))
    I_f, _ = plane.render(R, t)
    I_f = affine[0] * I_f + affine[1]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t

    def f32(a):
        return torch.tensor(a, dtype=torch.float32)[None]

    return f32(I_kf), f32(I_f), f32(rho_kf), torch.tensor(T, dtype=torch.float32)[None], _K().float()[None]


def _true_projection(rho, T, K):
    """Pixel (u, v) in the current frame of every keyframe pixel at inverse depth rho: (1,H,W) -> (1,H,W,2)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    X = torch.stack([(u - CX) / FX, (v - CY) / FY, torch.ones_like(u)], -1) / rho[0].double()[..., None]
    Xf = X @ T[0, :3, :3].double().T + T[0, :3, 3].double()
    return torch.stack([FX * Xf[..., 0] / Xf[..., 2] + CX, FY * Xf[..., 1] / Xf[..., 2] + CY], -1)[None]


def _smooth_perturbation(seed, amplitude=1.0):
    """A smooth field in [−amplitude, amplitude] (units of σ), (1,H,W)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    f = sum(np.sin(rng.uniform(0.02, 0.08) * u + rng.uniform(0.02, 0.08) * v + rng.uniform(0, 6.3)) for _ in range(3))
    f = f / np.abs(f).max() * amplitude
    return torch.tensor(f, dtype=torch.float32)[None]


PLANES = {
    "fronto_parallel": (lambda: Plane([0, 0, 1], 4.0, flat_centre=[0.9, -0.4, 4.0], flat_radius=0.35, seed=1)),
    "slanted": (lambda: Plane([0.35, -0.2, 1.0], 3.5, seed=2)),
}
MOTIONS = {
    "sideways_0.6m": (np.eye(3), np.array([-0.6, 0.0, 0.0])),
    "diag_0.8m_rot": (_rot([0.2, 1.0, 0.1], 0.05), np.array([-0.5, 0.25, -0.55])),
}


def _evaluate(plane_key, motion_key, perturb="smooth", sigma_ratio=0.1, **kwargs):
    plane = PLANES[plane_key]()
    R, t = MOTIONS[motion_key]
    affine = kwargs.pop("affine", (1.0, 0.0))
    I_kf, I_f, rho, T, K = _scene(plane, R, t, affine)
    sigma = sigma_ratio * rho
    if perturb == "smooth":
        mu = rho + _smooth_perturbation(7) * sigma
    else:  # iid per pixel, in [−σ, σ]
        mu = rho + (2 * torch.rand(rho.shape, generator=torch.Generator().manual_seed(8)) - 1) * sigma
    sigma = sigma_ratio * mu  # the prior's σ is a fraction of the (perturbed) prediction, as in the paper
    res = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, a=affine[0], b=affine[1], n_samples=N_SAMPLES, **kwargs)
    lo, hi = search_range(mu, sigma, 1e-3)
    step = (hi - lo) / (N_SAMPLES - 1)
    uv = _true_projection(rho, T, K)
    # evaluation set: interior keyframe pixels whose true 3x3 match is well inside the frame, textured patch
    inside = (uv[..., 0] > 2) & (uv[..., 0] < W - 3) & (uv[..., 1] > 2) & (uv[..., 1] < H - 3)
    inside[:, :2] = inside[:, -2:] = False
    inside[:, :, :2] = inside[:, :, -2:] = False
    pad = torch.nn.functional.pad(I_kf[:, None], (1, 1, 1, 1), mode="replicate")
    patch_std = torch.nn.functional.unfold(pad, 3).std(dim=1, unbiased=False).view(1, H, W)
    textured = patch_std > 0.03
    return res, rho, mu, sigma, step, inside, textured, patch_std, uv


@pytest.mark.parametrize("motion_key", list(MOTIONS))
@pytest.mark.parametrize("plane_key", list(PLANES))
def test_search_finds_true_inverse_depth(plane_key, motion_key):
    res, rho, mu, sigma, step, inside, textured, _, _ = _evaluate(plane_key, motion_key)
    sel = inside & textured
    assert sel.sum() > 300
    good = res.has_measurement & ((res.measurement - rho).abs() <= step * 1.0001)
    frac = good[sel].float().mean().item()
    assert frac >= 0.9, f"{plane_key}/{motion_key}: {frac:.3f} of textured pixels within one grid step"
    # measurements, where made, are mostly right (outliers are for the Beta to handle)
    frac_right = good[res.has_measurement & sel].float().mean().item()
    assert frac_right >= 0.95
    assert torch.isfinite(res.tau2).all() and (res.tau2 > 0).all()


@pytest.mark.parametrize("patch_depth", ["per_pixel", "centre"])
def test_search_modes_and_paper_ncc_with_affine_light(patch_depth):
    """Both patch readings, eq. (6)'s un-centred NCC with I'_kf = a·I_kf + b, on a brightness-changed frame."""
    for zero_mean, thr in ((True, 0.5), (False, 0.95)):
        res, rho, mu, sigma, step, inside, textured, _, _ = _evaluate(
            "slanted", "sideways_0.6m", patch_depth=patch_depth, zero_mean=zero_mean, ncc_threshold=thr,
            affine=(1.15, -0.05),
        )
        sel = inside & textured
        good = res.has_measurement & ((res.measurement - rho).abs() <= step * 1.0001)
        assert good[sel].float().mean().item() >= 0.9, (patch_depth, zero_mean)


def test_centre_mode_robust_to_iid_prior_noise():
    res, rho, mu, sigma, step, inside, textured, _, _ = _evaluate(
        "fronto_parallel", "sideways_0.6m", perturb="iid", patch_depth="centre"
    )
    sel = inside & textured
    good = res.has_measurement & ((res.measurement - rho).abs() <= step * 1.0001)
    assert good[sel].float().mean().item() >= 0.9


def test_no_measurement_on_textureless_region():
    res, rho, mu, sigma, step, inside, textured, patch_std, uv = _evaluate("fronto_parallel", "sideways_0.6m")
    flat = patch_std < 1e-6  # inside the flat disc
    assert (flat & inside).sum() > 50
    assert not res.has_measurement[flat].any()


def test_no_measurement_where_the_patch_leaves_the_image():
    res, rho, mu, sigma, step, inside, textured, _, uv = _evaluate("fronto_parallel", "sideways_0.6m")
    K = _K().float()[None]
    T = torch.eye(4)[None]
    T[0, 0, 3] = -0.6
    lo, hi = search_range(mu, sigma, 1e-3)
    # sideways motion: u' = u − fx·0.6·ρ; the whole segment of candidates leaves the image on the left
    u = torch.arange(W, dtype=torch.float32).view(1, 1, W).expand(1, H, W)
    u_lo = u - FX * 0.6 * lo  # the largest u' over the range
    gone = u_lo < 1.0  # every candidate has a patch pixel at u' < 0
    assert gone.sum() > 200
    assert not res.has_measurement[gone].any()
    assert torch.isnan(res.best_ncc[u_lo < -1.0]).all()
    # keyframe border pixels (patch leaves the keyframe) never get one
    assert not res.has_measurement[:, 0].any() and not res.has_measurement[:, :, -1].any()
    # require_full_range: a pixel whose segment partly leaves the image gets none either
    res_full = discrete_depth_search(*_scene(PLANES["fronto_parallel"](), *MOTIONS["sideways_0.6m"])[:2], mu, sigma,
                                     T, K, n_samples=N_SAMPLES, require_full_range=True)
    u_hi = u - FX * 0.6 * hi  # the smallest u'
    partly = u_hi < 1.0
    assert not res_full.has_measurement[partly].any()
    assert res_full.has_measurement[~partly].sum() > 0


def test_no_measurement_behind_camera():
    # the frame moves 5 m forward through a plane 4 m away: every point is behind it
    plane = PLANES["fronto_parallel"]()
    I_kf, _, rho, _, K = _scene(plane, np.eye(3), np.zeros(3))
    T = torch.eye(4)[None]
    T[0, 2, 3] = -5.0
    res = discrete_depth_search(I_kf, I_kf, rho, 0.1 * rho, T, K, n_samples=8)
    assert not res.has_measurement.any()


def test_candidate_grid_shape_and_ends():
    lo = torch.rand(2, 3, 4)
    hi = lo + 1
    g = candidate_inv_depths(lo, hi, 5)
    assert g.shape == (5, 2, 3, 4)
    assert torch.allclose(g[0], lo) and torch.allclose(g[-1], hi) and torch.allclose(g[2], lo + 0.5)


def test_bad_inputs_raise():
    x = torch.ones(1, 5, 5)
    with pytest.raises(ValueError, match="patch_depth must be 'per_pixel' or 'centre', got 'bogus'"):
        discrete_depth_search(x, x, x, x, torch.eye(4)[None], _K().float()[None], patch_depth="bogus")
    with pytest.raises(ValueError):
        discrete_depth_search(x, x, torch.ones(1, 4, 5), x, torch.eye(4)[None], _K().float()[None])


@pytest.mark.parametrize("zero_mean", [True, False])
@pytest.mark.parametrize("motion_key", list(MOTIONS))
def test_fast_search_equals_reference(motion_key, zero_mean):
    """The fast path (rays moved along the translation, one sample of [I_f, 1], box sums) against the plain
    reference (backproject, transform, project, nine shifted copies) on a batch of two scenes, float64."""
    from frontend_eval.frontend.depth_search import discrete_depth_search_reference

    scenes = [_scene(PLANES["slanted"](), *MOTIONS[motion_key], (1.1, -0.05)),
              _scene(PLANES["fronto_parallel"](), *MOTIONS[motion_key], (0.9, 0.03))]
    I_kf, I_f, rho, T, K = (torch.cat([s[i] for s in scenes]).double() for i in range(5))
    mu = rho * (1.0 + 0.05 * _smooth_perturbation(3).double().expand_as(rho))
    sigma = 0.1 * mu
    a, b = torch.tensor([1.1, 0.9], dtype=torch.float64), torch.tensor([-0.05, 0.03], dtype=torch.float64)
    kw = dict(a=a, b=b, n_samples=8, zero_mean=zero_mean, ncc_threshold=0.5 if zero_mean else 0.95)
    fast = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, **kw)
    ref = discrete_depth_search_reference(I_kf, I_f, mu, sigma, T, K, **kw)
    assert fast.has_measurement.sum() > 0.3 * fast.has_measurement.numel()
    # compared away from the two outer rows/columns: under the sideways motion the top rows project exactly onto
    # v = 0, where "inside" is decided by rounding (the fast path accepts 1e-4 px beyond the last pixel centre)
    f, r = ([x[:, 2:-2, 2:-2] for x in res] for res in (fast, ref))
    assert torch.equal(f[1], r[1])  # has_measurement
    assert torch.equal(f[4], r[4])  # failed_match
    assert torch.equal(torch.isnan(f[2]), torch.isnan(r[2]))
    ok = r[1] | r[4]  # textured patches with a valid candidate (elsewhere the NCC is 0/0-like)
    assert torch.allclose(f[2][ok], r[2][ok], atol=1e-9)  # best NCC
    # the measurement: the same candidate, except at exact NCC ties (textureless-like patches with NCC ~ 1)
    differ = ~torch.isclose(f[0], r[0], rtol=1e-12, atol=0)
    assert differ.float().mean() < 1e-3 and torch.allclose(f[2][differ], r[2][differ], atol=1e-9)
    assert torch.allclose(fast.tau2, ref.tau2, rtol=1e-9)
    # the batch in cache-sized pieces (one element at a time) gives the same numbers
    pieces = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, cpu_chunk_pixels=H * W, **kw)
    for x, y in zip(pieces, fast):
        assert torch.equal(torch.nan_to_num(x, nan=-7.0), torch.nan_to_num(y, nan=-7.0))


def test_patch_depth_is_a_closed_set_of_strings():
    assert DepthSearchParams(patch_depth="centre").patch_depth is PatchDepth.CENTRE
    assert DepthSearchParams().patch_depth == "per_pixel" and f"{DepthSearchParams().patch_depth}" == "per_pixel"
    with pytest.raises(ValueError, match="patch_depth must be 'per_pixel' or 'centre', got 'edge'"):
        DepthSearchParams(patch_depth="edge")


def test_backend_argument_selects_the_path():
    """backend= decides the path: a torch backend on float32 CPU inputs (which the kernels would take) gives what
    the run with the kernels switched off gives."""
    I_kf, I_f, rho, T, K = _scene(PLANES["slanted"](), *MOTIONS["sideways_0.6m"], (1.1, -0.05))
    mu, sigma = rho * 1.02, 0.1 * rho
    kw = dict(a=1.1, b=-0.05, n_samples=8)
    via_arg = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, backend=Backend("torch", "chosen by the test"), **kw)
    with native.disabled():
        ref = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, **kw)
    assert via_arg.has_measurement.sum() > 100
    for x, y in zip(via_arg, ref):
        assert torch.equal(torch.nan_to_num(x, nan=-7.0), torch.nan_to_num(y, nan=-7.0))
