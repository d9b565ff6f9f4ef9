"""Tests of frontend_eval.frontend.tracking on analytically rendered scenes (CPU).

The scene, in keyframe camera coordinates (x right, y down, z forward, metres): a ground plane y = 1.6 and a
fronto-parallel wall z = 12, both carrying a multi-scale solid sinusoid texture; optionally an independently moving
textured box. Images are rendered by ray casting with 4x4 supersampling; the keyframe inverse depth is exact at the
pixel centres. The current frame is rendered from a known T_kf_f and photometrically mapped by a, b.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend_eval import geometry as G
from frontend_eval import native
from frontend_eval.frontend.backend import Backend, select_backend
from frontend_eval.frontend.params import Normalisation, Solver
from frontend_eval.frontend.photometric import (
    affine_regulariser,
    huber_loss,
    huber_weight,
    jacobian,
    normal_equations,
    normaliser,
    photometric_objective,
    residual_sums,
    warp_residuals,
)
from frontend_eval.frontend.pyramid import build_levels
from frontend_eval.frontend.solver import damped_step
from frontend_eval.frontend.tracking import (
    TrackingParams,
    constant_motion_guess,
    photometric_cost,
    track,
)

H, W = 128, 416
K_KITTI = torch.tensor([[241.0, 0.0, 203.6], [0.0, 244.7, 63.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
GROUND_Y, WALL_Z = 1.6, 12.0
BOX_MIN = torch.tensor([-1.0, -1.0, 6.0], dtype=torch.float64)
BOX_MAX = torch.tensor([2.5, 1.6, 8.0], dtype=torch.float64)


# Texture scales, m. SMOOTH (>= 50 px periods on the wall) keeps the bias of bilinear interpolation of I_f (it
# attenuates contrast by ~ω²/12 per component, which shows up as a gain bias on a) below 1e-3; DETAILED (>= 12 px)
# constrains the pose more strongly and is used for the moving-object scene.
SMOOTH = (2.5, 5.0, 10.0, 25.0)
DETAILED = (0.6, 1.5, 4.0, 10.0)


def _texture_bank(seed: int, wavelengths, per_scale=6, z_squash=0.15):
    """Random solid-sinusoid texture: frequencies (M,3) rad/m, phases (M,), amplitudes (M,)."""
    g = torch.Generator().manual_seed(seed)
    freqs, phases, amps = [], [], []
    for lam in wavelengths:
        d = torch.randn(per_scale, 3, generator=g, dtype=torch.float64)
        d = d / d.norm(dim=-1, keepdim=True)
        d[:, 2] *= z_squash  # slower along z: the foreshortened ground does not alias, the crease stays continuous
        freqs.append(d * (2 * math.pi / lam))
        phases.append(torch.rand(per_scale, generator=g, dtype=torch.float64) * 2 * math.pi)
        amps.append(torch.full((per_scale,), 0.17 / (len(wavelengths) * per_scale) ** 0.5, dtype=torch.float64))
    return torch.cat(freqs), torch.cat(phases), torch.cat(amps)


def solid_texture(P: torch.Tensor, bank) -> torch.Tensor:
    """tex(P) = 0.5 + Σ a_k sin(f_k·P + φ_k): (...,3) -> (...)."""
    f, ph, a = bank
    return 0.5 + (torch.sin(P @ f.T + ph) * a).sum(-1)


TEXTURES = {name: (_texture_bank(1, wl), _texture_bank(2, wl))
            for name, wl in (("smooth", SMOOTH), ("detailed", DETAILED))}


def _box_hit(o, d, bmin, bmax):
    """Slab ray/AABB entry distance (inf where missed): o (3,), d (...,3) -> (...)."""
    with np.errstate(divide="ignore"):
        inv = 1.0 / d
    t1, t2 = (bmin - o) * inv, (bmax - o) * inv
    tmin = torch.minimum(t1, t2).amax(-1)
    tmax = torch.maximum(t1, t2).amin(-1)
    hit = (tmax >= tmin) & (tmin > 1e-6)
    return torch.where(hit, tmin, torch.full_like(tmin, math.inf))


def render(T_kf_c: torch.Tensor, box_offset=None, texture="smooth", K=K_KITTI, ss=1):
    """Ray-cast the scene from camera pose T_kf_c (4,4), box shifted by box_offset (3,) or absent, ss x ss samples
    a pixel: -> (image (H,W), inverse depth (H,W), box mask (H,W))."""
    static_tex, box_tex = TEXTURES[texture]
    T_kf_c = T_kf_c.to(torch.float64)
    R, o = T_kf_c[:3, :3], T_kf_c[:3, 3]
    Kinv = torch.linalg.inv(K)
    offs = (torch.arange(ss, dtype=torch.float64) + 0.5) / ss - 0.5

    def cast(du, dv):
        uv = G.pixel_grid(H, W, dtype=torch.float64) + torch.tensor([du, dv], dtype=torch.float64)
        ray_c = torch.cat([uv, torch.ones(H, W, 1, dtype=torch.float64)], -1) @ Kinv.T  # z = 1 in camera
        d = ray_c @ R.T
        inf = torch.full((H, W), math.inf, dtype=torch.float64)
        t_g = torch.where(d[..., 1] > 1e-9, (GROUND_Y - o[1]) / d[..., 1], inf)
        t_w = torch.where(d[..., 2] > 1e-9, (WALL_Z - o[2]) / d[..., 2], inf)
        t_s = torch.minimum(t_g, t_w)
        P = o + t_s[..., None] * d
        val = solid_texture(P, static_tex)
        t, is_box = t_s, torch.zeros(H, W, dtype=torch.bool)
        if box_offset is not None:
            off = torch.as_tensor(box_offset, dtype=torch.float64)
            t_b = _box_hit(o, d, BOX_MIN + off, BOX_MAX + off)
            is_box = t_b < t_s
            Pb = o + torch.where(is_box, t_b, torch.zeros_like(t_b))[..., None] * d - off
            val = torch.where(is_box, solid_texture(Pb, box_tex), val)
            t = torch.where(is_box, t_b, t_s)
        return val, t, is_box

    img = torch.zeros(H, W, dtype=torch.float64)
    for du in offs:
        for dv in offs:
            img += cast(float(du), float(dv))[0]
    img /= ss * ss
    _, t, is_box = cast(0.0, 0.0)
    return img, 1.0 / t, is_box  # ray has unit camera-z, so t is the depth


def pose(tx=0.0, ty=0.0, tz=0.0, rx_deg=0.0, ry_deg=0.0, rz_deg=0.0) -> torch.Tensor:
    """T from translation (m) and rotation vector (deg): -> (4,4) float64."""
    w = torch.deg2rad(torch.tensor([rx_deg, ry_deg, rz_deg], dtype=torch.float64))
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = G.so3_exp(w)
    T[:3, 3] = torch.tensor([tx, ty, tz], dtype=torch.float64)
    return T


T_KF_F_TRUE = pose(0.05, -0.02, 1.0, 0.5, -1.0, 0.3)  # ~1 m forward, ~1.2 deg rotation
A_TRUE, B_TRUE = 1.08, -0.03


def make_pair(T_kf_f=T_KF_F_TRUE, a=A_TRUE, b=B_TRUE, box_motion=None, texture="smooth"):
    """Keyframe at identity and current frame from T_kf_f with I_f = a·tex + b: -> (I_kf, I_f, μ, box mask in the
    keyframe, outlier mask = box in the keyframe or occluded by the box in the current frame), all (H,W)."""
    box0 = None if box_motion is None else torch.zeros(3, dtype=torch.float64)
    box1 = None if box_motion is None else torch.as_tensor(box_motion, dtype=torch.float64)
    I_kf, mu, mask = render(torch.eye(4, dtype=torch.float64), box0, texture)
    I_f, _, mask_f = render(T_kf_f, box1, texture)
    X = G.backproject(mu[None], K_KITTI[None])
    uv, _ = G.project(G.transform_points(torch.linalg.inv(T_kf_f)[None], X), K_KITTI[None])
    occluded, _ = G.bilinear_sample(mask_f[None].double(), uv)
    return I_kf, a * I_f + b, mu, mask, mask | (occluded[0] > 0)


def pose_errors(T_f_kf_est: torch.Tensor, T_kf_f_true: torch.Tensor):
    """(translation error m, rotation error deg) of an estimated T_f_kf against the true T_kf_f."""
    E = T_f_kf_est.double() @ T_kf_f_true
    return float(E[:3, 3].norm()), float(torch.rad2deg(G.so3_log(E[:3, :3]).norm()))


def _batch(*xs):
    return [x[None].float() for x in xs]


@pytest.fixture(scope="module")
def clean_pair():
    return make_pair()


@pytest.fixture(scope="module")
def box_pair():
    return make_pair(box_motion=BOX_MOTION, texture="detailed")


BOX_MOTION = (0.6, 0.0, 0.8)  # the box moves right and away between the frames, m


EXACT = TrackingParams(w_affine=0.0)


def _track_clean(clean_pair, **kwargs):
    """``track`` of the noise-free pair (keyword arguments passed on)."""
    I_kf, I_f, mu, _, _ = clean_pair
    return track(*_batch(I_f, I_kf, mu), K_KITTI[None].float(), **kwargs)


def _assert_recovers_truth(res, t_tol, r_tol, ab_tol):
    """Tracking succeeded, the pose is within ``t_tol`` / ``r_tol`` and a, b within ``ab_tol`` of the truth."""
    assert not res.failed[0], res.reasons
    et, er = pose_errors(res.T_f_kf[0], T_KF_F_TRUE)
    assert et < t_tol and er < r_tol, (et, er)
    assert abs(float(res.a[0]) - A_TRUE) < ab_tol and abs(float(res.b[0]) - B_TRUE) < ab_tol


def test_noise_free_from_identity(clean_pair):
    res = _track_clean(clean_pair, params=EXACT)
    _assert_recovers_truth(res, 1e-3, 0.01, 1e-3)
    assert float(res.valid_ratio[0]) > 0.7
    assert float(res.photometric_error[0]) < 2e-3
    assert torch.allclose(res.T_kf_f[0].double(), torch.linalg.inv(res.T_f_kf[0].double()), atol=1e-5)


def test_noise_free_from_perturbed_guess_default_regulariser(clean_pair):
    T_init = (pose(0.1, 0.05, -0.2, 0.3, 0.5, -0.2) @ torch.linalg.inv(T_KF_F_TRUE))[None].float()
    res = _track_clean(clean_pair, T_f_kf_init=T_init)
    # the regulariser pulls a, b slightly towards (1, 0)
    _assert_recovers_truth(res, 2e-3, 0.02, 1e-2)


def test_regulariser_pulls_affine_towards_identity(clean_pair):
    I_kf, I_f, mu, _, _ = clean_pair
    res = track(*_batch(I_f, I_kf, mu), K_KITTI[None].float(), params=TrackingParams(w_affine=10.0))
    assert not res.failed[0]
    assert abs(float(res.a[0]) - 1.0) < abs(A_TRUE - 1.0) / 2 and abs(float(res.b[0])) < abs(B_TRUE) / 2


def test_moving_object_masked_beats_uniform(box_pair):
    """~28% of the keyframe on a box that moves 1 m between the frames. Measured (GN, w = 0): object mask 5.8 mm /
    0.016 deg (the rest is the background the box newly occludes), object + occlusion mask 0.27 mm / 0.001 deg,
    uniform weights 457 mm / 1.74 deg."""
    I_kf, I_f, mu, mask, outliers = box_pair
    frac = float(mask.double().mean())
    assert 0.25 < frac < 0.4, frac
    K = K_KITTI[None].float()
    errs = {}
    for name, Wt in (("object", ~mask), ("outliers", ~outliers), ("uniform", torch.ones_like(mask))):
        res = track(*_batch(I_f, I_kf, mu), K, weights=Wt.float()[None], params=EXACT)
        errs[name] = pose_errors(res.T_f_kf[0], T_KF_F_TRUE) if not res.failed[0] else (math.inf, math.inf)
    assert errs["object"][0] < 15e-3 and errs["object"][1] < 0.05, errs
    assert errs["outliers"][0] < 1e-3 and errs["outliers"][1] < 0.005, errs
    assert errs["uniform"][0] > 0.1 and errs["uniform"][0] > 20 * errs["object"][0], errs
    assert errs["uniform"][1] > 20 * errs["object"][1], errs


def test_batched_equals_one_at_a_time(clean_pair, box_pair):
    I_kf0, I_f0, mu0, _, _ = clean_pair
    I_kf1, I_f1, mu1, mask1, _ = box_pair
    K0 = K_KITTI.float()
    K1 = K0.clone()  # same camera; each element has its own scene, weights and initial guess
    I_f = torch.stack([I_f0, I_f1]).float()
    I_kf = torch.stack([I_kf0, I_kf1]).float()
    mu = torch.stack([mu0, mu1]).float()
    Wt = torch.stack([torch.ones_like(mu0), (~mask1).double()]).float()
    T_init = torch.stack([torch.eye(4), pose(0.0, 0.0, -0.8).float()])
    K = torch.stack([K0, K1])
    res = track(I_f, I_kf, mu, K, weights=Wt, T_f_kf_init=T_init)
    for i in range(2):
        r1 = track(I_f[i : i + 1], I_kf[i : i + 1], mu[i : i + 1], K[i : i + 1], Wt[i : i + 1], T_init[i : i + 1])
        assert torch.allclose(res.T_f_kf[i], r1.T_f_kf[0], atol=2e-5)
        assert torch.allclose(res.a[i], r1.a[0], atol=2e-5) and torch.allclose(res.b[i], r1.b[0], atol=2e-5)
        assert int(res.iterations[i]) == int(r1.iterations[0])
        assert int(res.n_valid[i]) == int(r1.n_valid[0])
    assert not res.failed.any()


def test_failures_are_flagged_not_returned_as_poses(clean_pair):
    I_kf, I_f, mu, _, _ = clean_pair
    I_f, I_kf, mu = I_f.float(), I_kf.float(), mu.float()
    bad_depth = torch.full_like(mu, float("nan"))
    bad_depth[:10] = -1.0
    absurd = pose(0.0, 0.0, -50.0).float()  # the camera 50 m behind: everything projects off-image / behind
    flipped = pose(ry_deg=180.0).float()
    I_fs = torch.stack([I_f, I_f, I_f, I_f])
    I_kfs = torch.stack([I_kf, I_kf, I_kf, I_kf])
    mus = torch.stack([bad_depth, mu, mu, mu])
    inits = torch.stack([torch.eye(4), torch.linalg.inv(absurd), flipped, torch.full((4, 4), float("nan"))])
    res = track(I_fs, I_kfs, mus, K_KITTI.float().expand(4, 3, 3), T_f_kf_init=inits)
    assert res.failed.all(), res.reasons
    assert "inverse depth" in res.reasons[0]
    assert all(res.reasons)
    assert "diverged" in res.reasons[1]
    assert "valid ratio" in res.reasons[2]
    assert "non-finite" in res.reasons[3]
    assert torch.isnan(res.T_f_kf).all() and torch.isnan(res.a).all() and torch.isnan(res.b).all()


def test_levenberg_marquardt_converges(clean_pair):
    res = _track_clean(clean_pair, params=TrackingParams(w_affine=0.0, solver="lm"))
    _assert_recovers_truth(res, 1e-3, 0.01, 1e-3)


def test_photometric_cost_minimal_at_truth(clean_pair):
    """Over |V| the noise-free pair's cost at the truth is a fraction of the cost 5 cm off; over |D| both carry the
    same charge of the pixels that leave the view (huber(δ) each), so only the order is asserted there."""
    I_kf, I_f, mu, _, _ = clean_pair
    args = (*_batch(I_f, I_kf, mu), K_KITTI[None].float())
    ab = torch.tensor([[A_TRUE, B_TRUE]])
    T_true = torch.linalg.inv(T_KF_F_TRUE)[None].float()
    T_off = pose(0.05)[None].float() @ T_true
    valid = TrackingParams(normalisation="valid")
    c_true, n, _ = photometric_cost(*args, T_true, ab, params=valid)
    c_off, _, _ = photometric_cost(*args, T_off, ab, params=valid)
    assert float(c_true[0]) < 0.2 * float(c_off[0]) and int(n[0]) > 0
    c_true_d, _, _ = photometric_cost(*args, T_true, ab)
    c_off_d, _, _ = photometric_cost(*args, T_off, ab)
    assert float(c_true_d[0]) < float(c_off_d[0])


def test_constant_motion_guess():
    T1, T2 = pose(tz=-2.0), pose(tz=-1.0)  # T_f_kf of frames 2 and 1: moving 1 m forward a frame
    assert torch.allclose(constant_motion_guess(T1[None], T2[None])[0], pose(tz=-3.0), atol=1e-12)


def test_params_validation():
    with pytest.raises(ValueError):
        TrackingParams(pyramid_levels=3)
    with pytest.raises(ValueError, match="solver must be 'gn' or 'lm', got 'newton'"):
        TrackingParams(solver="newton")
    p = TrackingParams(solver="lm")
    assert p.solver is Solver.LM and p.solver == "lm" and f"{p.solver}" == "lm"


def test_shape_errors(clean_pair):
    I_kf, I_f, mu, _, _ = clean_pair
    with pytest.raises(ValueError):
        track(I_f.float(), I_kf.float(), mu.float(), K_KITTI.float())


def test_device_torch_path_matches_the_cpu_default(clean_pair, device):
    """The torch path on ``--device`` (the GPU path under ``pytest --device cuda``) against the CPU default (the
    C kernels where they load)."""
    I_kf, I_f, mu, _, _ = clean_pair
    args = [*_batch(I_f, I_kf, mu), K_KITTI[None].float()]
    r_cpu = track(*args)
    r_dev = track(*[a.to(device) for a in args], backend=Backend("torch", "the device under test"))
    assert r_dev.T_f_kf.device.type == device.type
    assert torch.allclose(r_dev.T_f_kf.cpu(), r_cpu.T_f_kf, atol=1e-4)


def test_analytic_jacobian_matches_finite_differences(clean_pair):
    """∂r/∂(v, ω, a, b) of the left-multiplicative increment T ← exp(δ)T against central differences (float64), with
    I_f a linear ramp, for which bilinear sampling and the central-difference gradient are both exact."""
    I_kf, _, mu, _, _ = clean_pair
    uv = G.pixel_grid(H, W, dtype=torch.float64)
    I_f = 0.2 + 0.0015 * uv[..., 0] + 0.004 * uv[..., 1]
    lv = build_levels(I_f[None], I_kf[None], mu[None], K_KITTI[None], torch.ones_like(mu)[None], 1)[0]
    T = (pose(0.01, 0.0, 0.05, 0.1, 0.2, 0.0) @ torch.linalg.inv(T_KF_F_TRUE))[None]
    ab = torch.tensor([[1.05, -0.02]], dtype=torch.float64)
    w = warp_residuals(lv, T, ab, 1e-3)
    J = jacobian(lv, w)[0].permute(0, 2, 1).reshape(-1, 9)[:, :8].clone()
    eps = 1e-6
    num = torch.zeros_like(J)
    for k in range(8):
        d = torch.zeros(1, 8, dtype=torch.float64)
        d[0, k] = eps
        rp = warp_residuals(lv, G.se3_exp(d[:, :6]) @ T, ab + d[:, 6:], 1e-3).r
        rm = warp_residuals(lv, G.se3_exp(-d[:, :6]) @ T, ab - d[:, 6:], 1e-3).r
        num[:, k] = ((rp - rm) / (2 * eps))[0].reshape(-1)
    # pixels whose warp lands >= 2 px inside the image (the gradient image is zero on its border)
    uvw = G.project(w.Y.flatten(2).transpose(1, 2), lv.K)[0][0]
    ok = (w.valid[0].reshape(-1) > 0) & (uvw[:, 0] > 2) & (uvw[:, 0] < W - 3) & (uvw[:, 1] > 2) & (uvw[:, 1] < H - 3)
    assert int(ok.sum()) > 10000
    for k in range(8):
        rel = (J[ok, k] - num[ok, k]).norm() / num[ok, k].norm()
        assert rel < 1e-5, (k, float(rel))


def test_huber_loss_and_irls_weight_agree():
    r = torch.linspace(-0.2, 0.2, 2001, dtype=torch.float64, requires_grad=True)
    delta = 9.0 / 255.0
    rho = huber_loss(r, delta)
    (grad,) = torch.autograd.grad(rho.sum(), r)
    assert torch.allclose(grad, huber_weight(r, delta) * r, atol=1e-12)  # ρ'(r) = w(r) r
    ref = torch.where(r.abs() <= delta, 0.5 * r * r, delta * (r.abs() - 0.5 * delta))
    assert torch.allclose(rho, ref, atol=1e-15)


def test_cache_sized_chunks_give_the_same_result(clean_pair, box_pair):
    """cpu_chunk_pixels only changes how the batch is cut into pieces, not the numbers."""
    I_kf0, I_f0, mu0, _, _ = clean_pair
    I_kf1, I_f1, mu1, mask1, _ = box_pair
    I_f = torch.stack([I_f0, I_f1, I_f0]).float()
    I_kf = torch.stack([I_kf0, I_kf1, I_kf0]).float()
    mu = torch.stack([mu0, mu1, mu0]).float()
    Wt = torch.stack([torch.ones_like(mu0), (~mask1).double(), torch.ones_like(mu0)]).float()
    T_init = torch.stack([torch.eye(4), pose(0.0, 0.0, -0.8).float(), pose(0.05, 0.0, -0.3).float()])
    K = K_KITTI.float().expand(3, 3, 3)
    with native.disabled():  # chunks are a torch-path device (the native pass streams row by row)
        whole = track(I_f, I_kf, mu, K, Wt, T_init, params=TrackingParams(cpu_chunk_pixels=0))
        pieces = track(I_f, I_kf, mu, K, Wt, T_init, params=TrackingParams(cpu_chunk_pixels=H * W))  # 1 at level 0
    assert torch.equal(whole.T_f_kf, pieces.T_f_kf) and torch.equal(whole.iterations, pieces.iterations)
    assert torch.equal(whole.a, pieces.a) and torch.equal(whole.cost, pieces.cost)


def test_huber_weight_and_loss_hand_values():
    """δ = 0.1: ρ(r) = r²/2 inside, δ(|r| − δ/2) outside; the IRLS weight min(1, δ/|r|)."""
    r = torch.tensor([0.0, 0.05, -0.1, 0.2, -0.4], dtype=torch.float64)
    torch.testing.assert_close(huber_weight(r, 0.1), torch.tensor([1.0, 1.0, 1.0, 0.5, 0.25], dtype=torch.float64))
    torch.testing.assert_close(huber_loss(r, 0.1),
                               torch.tensor([0.0, 0.00125, 0.005, 0.015, 0.035], dtype=torch.float64))


def test_cost_of_eq5_on_a_2x2_image_by_hand():
    """Eq. (5) on a 2x2 image at the identity pose (every pixel maps onto itself): r = I_f − (a I_kf + b) =
    (0.03, −0.09, 0.29, 0), Huber (δ = 0.1) (0.00045, 0.00405, 0.024, 0), weighted by W = (1, 0.5, 0.25, 1) and
    normalised by |V|, plus w[(a−1)² + b²] = 0.01 (0.1² + 0.05²); then with the third pixel's depth invalid."""
    I_kf = torch.tensor([[[0.2, 0.4], [0.6, 0.8]]], dtype=torch.float64)
    I_f = torch.tensor([[[0.2, 0.3], [0.9, 0.83]]], dtype=torch.float64)
    Wt = torch.tensor([[[1.0, 0.5], [0.25, 1.0]]], dtype=torch.float64)
    K = torch.tensor([[[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    T, ab = torch.eye(4, dtype=torch.float64)[None], torch.tensor([[1.1, -0.05]], dtype=torch.float64)
    params = TrackingParams(huber_delta=0.1, w_affine=0.01)
    mu = torch.ones_like(I_kf)
    cost, n, err = photometric_cost(I_f, I_kf, mu, K, T, ab, Wt, params)
    assert int(n[0]) == 4
    assert float(cost[0]) == pytest.approx((0.00045 + 0.5 * 0.00405 + 0.25 * 0.024) / 4 + 0.01 * 0.0125, rel=1e-9)
    assert float(err[0]) == pytest.approx((0.03 + 0.5 * 0.09 + 0.25 * 0.29) / 4, rel=1e-9)
    mu[0, 1, 0] = float("nan")
    cost, n, err = photometric_cost(I_f, I_kf, mu, K, T, ab, Wt, params)
    assert int(n[0]) == 3
    assert float(cost[0]) == pytest.approx((0.00045 + 0.5 * 0.00405) / 3 + 0.01 * 0.0125, rel=1e-9)
    assert float(err[0]) == pytest.approx((0.03 + 0.5 * 0.09) / 3, rel=1e-9)
    # the same through the named pieces, and |V| = 0 gives an infinite cost
    ab_np = ab.numpy()
    assert affine_regulariser(ab_np, 0.01)[0] == pytest.approx(0.000125, rel=1e-12)
    assert np.isinf(photometric_objective(np.array([[0.0, 0.0, 4.0, 1.0]]), ab_np, 0.01, 0.1)[0])


@pytest.mark.parametrize("normalisation", ["depth", "valid"])
def test_cost_of_eq5_with_pixels_leaving_the_view_by_hand(normalisation):
    """The 2x2 image moved by t_x = 0.25 at depth 1 (fx = 2): the left column lands on u = 0.5 (I_f sampled half
    way along its rows: 0.25, 0.865), the right column on u = 1.5, outside. r = (0.08, 0.255), Huber (δ = 0.1)
    (0.0032, 0.0205), W = (1, 0.25) on V. 'valid': (0.0032 + 0.25·0.0205) / |V| = 2; 'depth': the two pixels that
    left (W = 0.5, 1) are charged δ²/2 each and the sum is over |D| = 4; plus w[(a−1)² + b²] = 0.000125."""
    I_kf = torch.tensor([[[0.2, 0.4], [0.6, 0.8]]], dtype=torch.float64)
    I_f = torch.tensor([[[0.2, 0.3], [0.9, 0.83]]], dtype=torch.float64)
    Wt = torch.tensor([[[1.0, 0.5], [0.25, 1.0]]], dtype=torch.float64)
    K = torch.tensor([[[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    T, ab = torch.eye(4, dtype=torch.float64)[None], torch.tensor([[1.1, -0.05]], dtype=torch.float64)
    T[0, 0, 3] = 0.25
    params = TrackingParams(huber_delta=0.1, w_affine=0.01, normalisation=normalisation)
    cost, n, err = photometric_cost(I_f, I_kf, torch.ones_like(I_kf), K, T, ab, Wt, params)
    data_v = 0.0032 + 0.25 * 0.0205
    expected = (data_v + 0.5 * 0.1**2 * (0.5 + 1.0)) / 4 if normalisation == "depth" else data_v / 2
    assert int(n[0]) == 2
    assert float(cost[0]) == pytest.approx(expected + 0.000125, rel=1e-9)
    assert float(err[0]) == pytest.approx((0.08 + 0.25 * 0.255) / 2, rel=1e-9)


@pytest.mark.parametrize("normalisation", ["depth", "valid"])
def test_normal_equations_are_the_irls_system_of_eq5(clean_pair, normalisation):
    """g is the gradient of eq. (5) (central differences of the cost over (v, ω, a, b)), and H = JᵀΩJ/|V| + 2w E_ab
    with J from central differences of the residual and Ω = W min(1, δ/|r|) (float64, I_f a linear ramp so that
    bilinear sampling and its gradient image are exact; pixels landing near the border get W = 0)."""
    I_kf, _, mu, _, _ = clean_pair
    uv = G.pixel_grid(H, W, dtype=torch.float64)
    I_f = 0.2 + 0.0015 * uv[..., 0] + 0.004 * uv[..., 1]
    T = (pose(0.01, 0.0, 0.05, 0.1, 0.2, 0.0) @ torch.linalg.inv(T_KF_F_TRUE))[None]
    ab = torch.tensor([[1.05, -0.02]], dtype=torch.float64)
    delta, w_aff = 0.01, 0.3
    lv = build_levels(I_f[None], I_kf[None], mu[None], K_KITTI[None], torch.ones_like(mu)[None], 1)[0]
    uvw = G.project(warp_residuals(lv, T, ab, 1e-3).Y.flatten(2).transpose(1, 2), lv.K)[0][0].view(H, W, 2)
    inner = (uvw[..., 0] > 2) & (uvw[..., 0] < W - 3) & (uvw[..., 1] > 2) & (uvw[..., 1] < H - 3)
    g_ = torch.Generator().manual_seed(0)
    Wt = torch.where(inner, 0.2 + 0.8 * torch.rand(H, W, generator=g_, dtype=torch.float64), torch.zeros_like(mu))
    lv = build_levels(I_f[None], I_kf[None], mu[None], K_KITTI[None], Wt[None], 1)[0]
    w = warp_residuals(lv, T, ab, 1e-3)
    sums = residual_sums(w, lv, delta)
    Hm, g = normal_equations(lv, w, normaliser(sums, Normalisation(normalisation)), ab.numpy(), delta, w_aff)

    def cost(d):
        T_d, ab_d = G.se3_exp(d[None, :6]) @ T, ab + d[None, 6:]
        s = residual_sums(warp_residuals(lv, T_d, ab_d, 1e-3), lv, delta)
        assert s[0, 0] == sums[0, 0]  # the same V
        return photometric_objective(s, ab_d.numpy(), w_aff, delta, Normalisation(normalisation))[0]

    eps = 1e-6
    g_num, J_num = np.zeros(8), []
    for k in range(8):
        d = torch.zeros(8, dtype=torch.float64)
        d[k] = eps
        g_num[k] = (cost(d) - cost(-d)) / (2 * eps)
        rp = warp_residuals(lv, G.se3_exp(d[None, :6]) @ T, ab + d[None, 6:], 1e-3).r
        rm = warp_residuals(lv, G.se3_exp(-d[None, :6]) @ T, ab - d[None, 6:], 1e-3).r
        J_num.append(((rp - rm) / (2 * eps)).reshape(-1).numpy())
    np.testing.assert_allclose(g[0], g_num, rtol=1e-5, atol=1e-6 * np.abs(g_num).max())
    J_num = np.stack(J_num, 1)  # (N, 8)
    r = w.r.reshape(-1).numpy()
    omega = (lv.W * w.valid).reshape(-1).numpy() * np.minimum(1.0, delta / np.maximum(np.abs(r), 1e-300))
    n = sums[0, 2] if normalisation == "depth" else sums[0, 0]  # |D| or |V|
    H_ref = (J_num * omega[:, None]).T @ J_num / n + np.diag([0.0] * 6 + [2 * w_aff] * 2)
    assert 0.05 < (np.abs(r) > delta).mean() < 0.95  # both branches of the Huber norm occur
    np.testing.assert_allclose(Hm[0], H_ref, rtol=1e-5, atol=1e-6 * np.abs(H_ref).max())


def test_damped_step_hand_values():
    """δ = −(H + λ diag H)⁻¹ g: Gauss-Newton (λ = 0) and LM (λ = 0.5) on a diagonal H; a NaN system gives no step."""
    Hd = np.diag(np.arange(1.0, 9.0) * 2.0)
    H_ = np.stack([Hd, Hd, np.full((8, 8), np.nan)])
    g = np.ones((3, 8))
    step = damped_step(H_, g, np.array([0.0, 0.5, 0.0]))
    np.testing.assert_allclose(step[0], -1.0 / np.diag(Hd), rtol=1e-9)
    np.testing.assert_allclose(step[1], -1.0 / (1.5 * np.diag(Hd)), rtol=1e-9)
    np.testing.assert_array_equal(step[2], 0.0)


def test_backend_argument_selects_the_path(clean_pair):
    """backend= decides the path: a torch backend gives what the run with the kernels switched off gives, and the
    default is the backend select_backend picks."""
    I_kf, I_f, mu, _, _ = clean_pair
    args = (*_batch(I_f, I_kf, mu), K_KITTI[None].float())
    via_arg = track(*args, backend=Backend("torch", "chosen by the test"))
    with native.disabled():
        ref = track(*args)
    assert torch.equal(via_arg.T_f_kf, ref.T_f_kf) and torch.equal(via_arg.iterations, ref.iterations)
    default = track(*args)
    chosen = track(*args, backend=select_backend("cpu"))
    assert torch.equal(default.T_f_kf, chosen.T_f_kf) and torch.equal(default.cost, chosen.cost)


def test_a_pose_that_leaves_the_frame_unexplained_fails(clean_pair):
    """max_photometric_error: the converged pair's mean weighted |r| (about 1e-3 here, noise free) passes a bound
    above it and fails one below it, with the error and the bound in the reason."""
    I_kf, I_f, mu, _, _ = clean_pair
    args = (*_batch(I_f, I_kf, mu), K_KITTI[None].float())
    ok = track(*args, params=TrackingParams(max_photometric_error=0.05))
    err = float(ok.photometric_error[0])
    assert not bool(ok.failed[0]) and err < 0.05
    bad = track(*args, params=TrackingParams(max_photometric_error=err / 2))
    assert bool(bad.failed[0]) and bad.reasons[0].startswith(f"photometric error {err:.3g} above {err / 2:g}")
