"""Training losses (frontend_eval.networks.losses) against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from frontend_eval.geometry import downsample, pyramid_intrinsics
from frontend_eval.networks.losses import (
    LossWeights,
    depth_inconsistency,
    dssim,
    geometry_consistency_loss,
    inverse_warp,
    mask_regulariser,
    min_reprojection_loss,
    photometric_loss,
    smoothness_loss,
    ssim,
    total_loss,
)
from frontend_eval.networks.posenet import pose_vec_to_mat

DT = torch.float64
H, W = 24, 32
FX, FY, CX, CY = 20.0, 18.0, 15.5, 11.5


def _K(B=1):
    K = torch.tensor([[FX, 0, CX], [0, FY, CY], [0, 0, 1]], dtype=DT)
    return K.expand(B, 3, 3).clone()


def _texture(u, v):
    """Smooth 3-channel texture I_c(u, v) (curvature small enough for bilinear interpolation to be ~1e-3 exact)."""
    return torch.stack([0.5 + 0.2 * torch.sin(0.15 * u + c) + 0.2 * torch.cos(0.1 * v + 2 * c) for c in range(3)])


def _grid(h=H, w=W):
    v, u = torch.meshgrid(torch.arange(h, dtype=DT), torch.arange(w, dtype=DT), indexing="ij")
    return u, v


def _pose(t, B=1):
    T = torch.eye(4, dtype=DT).repeat(B, 1, 1)
    T[:, :3, 3] = torch.tensor(t, dtype=DT)
    return T


# --- inverse_warp -------------------------------------------------------------------------------------------------
def test_identity_pose_reproduces_image():
    torch.manual_seed(0)
    src = torch.rand(2, 3, H, W, dtype=DT)
    inv = 0.1 + torch.rand(2, 1, H, W, dtype=DT)
    warped, valid = inverse_warp(src, inv, _pose([0, 0, 0], 2), _K(2))
    assert valid.shape == (2, 1, H, W) and valid.dtype == torch.bool
    assert valid[..., 1:-1, 1:-1].all()  # interior certainly valid (border may round out by ~1e-15 px)
    v3 = valid.expand_as(src)
    torch.testing.assert_close(warped[v3], src[v3], atol=1e-9, rtol=0)


def test_lateral_translation_of_plane_is_pixel_shift():
    Z, tx, ty = 4.0, 0.5, -0.3
    du, dv = FX * tx / Z, FY * ty / Z  # u' = u + fx tx / Z = u + 2.5, v' = v + fy ty / Z = v - 1.35
    u, v = _grid()
    src = _texture(u, v)[None]
    warped, valid = inverse_warp(src, torch.full((1, 1, H, W), 1 / Z, dtype=DT), _pose([tx, ty, 0]), _K())
    exp_valid = (u + du >= 0) & (u + du <= W - 1) & (v + dv >= 0) & (v + dv <= H - 1)
    assert torch.equal(valid[0, 0], exp_valid)
    expected = _texture(u + du, v + dv)
    m = exp_valid.expand(3, H, W)
    torch.testing.assert_close(warped[0][m], expected[m], atol=1.5e-3, rtol=0)
    assert (warped[0][~m] == 0).all()


def test_forward_translation_of_plane_scales_about_principal_point():
    Z, tz = 4.0, 1.0
    u, v = _grid()
    # X_s = X_t + (0, 0, tz): u' = cx + (u - cx) Z / (Z + tz), likewise v'
    us, vs = CX + (u - CX) * Z / (Z + tz), CY + (v - CY) * Z / (Z + tz)
    warped, valid = inverse_warp(_texture(u, v)[None], torch.full((1, 1, H, W), 1 / Z, dtype=DT), _pose([0, 0, tz]),
                                 _K())
    assert valid.all()
    torch.testing.assert_close(warped[0], _texture(us, vs), atol=1.5e-3, rtol=0)


def test_points_behind_camera_are_invalid():
    Z = 4.0
    u, v = _grid()
    # tz = -2Z puts the plane at z' = -Z: the naive projection u' = 2cx - u, v' = 2cy - v lies inside the image
    assert ((2 * CX - u >= 0) & (2 * CX - u <= W - 1)).all()
    inv = torch.full((1, 1, H, W), 1 / Z, dtype=DT)
    inv[..., : H // 2, :] = 1 / 20.0  # top half far away: z' = 20 - 8 = 12 > 0, in front, u' = cx + (u - cx) 20/12
    warped, valid = inverse_warp(_texture(u, v)[None], inv, _pose([0, 0, -2 * Z]), _K())
    assert not valid[..., H // 2 :, :].any()
    us, vs = CX + (u - CX) * 20 / 12, CY + (v - CY) * 20 / 12
    front = (us >= 0) & (us <= W - 1) & (vs >= 0) & (vs <= H - 1)
    assert front[: H // 2].any()
    assert torch.equal(valid[0, 0, : H // 2], front[: H // 2])
    assert (warped[..., H // 2 :, :] == 0).all()


# --- photometric_loss ----------------------------------------------------------------------------------------------
def _photo_case():
    target = torch.tensor([[0.5, 0.5], [0.2, 0.9]], dtype=DT).expand(3, 2, 2)[None].clone()
    diff = torch.tensor(  # per channel (c, row, col)
        [[[0.3, 0.1], [0.6, -0.5]], [[-0.3, 0.2], [0.6, 0.5]], [[0.3, -0.9], [0.6, -0.5]]], dtype=DT
    )
    warped = target + diff[None]  # channel-mean |diff|: [[0.3, 0.4], [0.6, 0.5]]
    valid = torch.tensor([[True, True], [False, True]])[None, None]
    mask = torch.tensor([[1.0, 0.5], [1.0, 0.2]], dtype=DT)[None, None]
    return target, warped, valid, mask


def test_photometric_hand_value_and_mask_weighting():
    target, warped, valid, mask = _photo_case()
    # |V| = 3; sum over V of W * e = 1*0.3 + 0.5*0.4 + 0.2*0.5 = 0.6
    assert photometric_loss(target, warped, valid, mask).item() == pytest.approx(0.6 / 3, abs=1e-12)
    # all-ones mask: (0.3 + 0.4 + 0.5) / 3
    assert photometric_loss(target, warped, valid, torch.ones_like(mask)).item() == pytest.approx(1.2 / 3, abs=1e-12)
    # all valid, ones mask: (0.3 + 0.4 + 0.6 + 0.5) / 4
    ones = torch.ones_like(valid)
    assert photometric_loss(target, warped, ones, torch.ones_like(mask)).item() == pytest.approx(1.8 / 4, abs=1e-12)
    # no valid pixel -> 0
    assert photometric_loss(target, warped, torch.zeros_like(valid), mask).item() == 0.0


def test_photometric_zero_for_identical_images():
    torch.manual_seed(1)
    x = torch.rand(2, 3, 8, 8, dtype=DT)
    valid = torch.ones(2, 1, 8, 8, dtype=torch.bool)
    mask = torch.rand(2, 1, 8, 8, dtype=DT)
    for a in (0.0, 0.85, 1.0):
        assert photometric_loss(x, x.clone(), valid, mask, ssim_weight=a).item() == pytest.approx(0.0, abs=1e-12)
    assert dssim(x, x.clone()).abs().max().item() < 1e-12
    assert photometric_loss(x, torch.rand_like(x), valid, mask, ssim_weight=0.85).item() > 0.01


def test_ssim_of_constant_images_hand_value():
    a, b = 0.3, 0.7
    x, y = torch.full((1, 1, 4, 4), a, dtype=DT), torch.full((1, 1, 4, 4), b, dtype=DT)
    C1 = 0.01**2  # zero variances: SSIM = (2ab + C1) C2 / ((a^2 + b^2 + C1) C2)
    torch.testing.assert_close(ssim(x, y), torch.full_like(x, (2 * a * b + C1) / (a * a + b * b + C1)))
    # photometric with ssim_weight = 1: (1 - SSIM) / 2 everywhere, mask 1
    got = photometric_loss(x.expand(1, 3, 4, 4), y.expand(1, 3, 4, 4), torch.ones(1, 1, 4, 4, dtype=torch.bool),
                           torch.ones(1, 1, 4, 4, dtype=DT), ssim_weight=1.0)
    assert got.item() == pytest.approx((1 - (2 * a * b + C1) / (a * a + b * b + C1)) / 2, abs=1e-12)


# --- mask_regulariser, smoothness ----------------------------------------------------------------------------------
def test_mask_regulariser_values():
    assert mask_regulariser(torch.ones(2, 1, 5, 5)).item() == pytest.approx(0.0, abs=1e-7)
    assert mask_regulariser(torch.full((2, 1, 5, 5), 0.5, dtype=DT)).item() == pytest.approx(-math.log(0.5), abs=1e-12)
    zero = mask_regulariser(torch.zeros(1, 1, 2, 2))
    assert torch.isfinite(zero) and zero.item() == pytest.approx(-math.log(1e-6), rel=1e-5)
    m = torch.tensor([[[[0.25, 1.0]]]], dtype=DT)  # mean(-log 0.25, -log 1)
    assert mask_regulariser(m).item() == pytest.approx(math.log(4) / 2, abs=1e-12)


def test_smoothness_values():
    img = torch.full((1, 3, 6, 9), 0.4, dtype=DT)
    assert smoothness_loss(torch.full((1, 1, 6, 9), 0.7, dtype=DT), img).item() == pytest.approx(0.0, abs=1e-12)
    a, b = 0.5, 0.1
    u, _ = _grid(6, 9)
    ramp = (a + b * u)[None, None]
    # d* = d / mean(d), mean(d) = a + b (W-1)/2: |dx d*| = b / mean(d) everywhere, dy = 0, flat image -> e^0 = 1
    expected = b / (a + b * (9 - 1) / 2)
    assert smoothness_loss(ramp, img).item() == pytest.approx(expected, rel=1e-6)
    # edge-aware: an image ramp of slope c in x in every channel damps it by e^{-c}
    c = 0.3
    img_ramp = (c * u).expand(1, 3, 6, 9)
    assert smoothness_loss(ramp, img_ramp).item() == pytest.approx(expected * math.exp(-c), rel=1e-6)
    # invariant to the scale of inverse depth
    assert smoothness_loss(5 * ramp, img).item() == pytest.approx(expected, rel=1e-6)


# --- total_loss ------------------------------------------------------------------------------------------------------
def _scene(h=16, w=24, B=2):
    u, v = _grid(h, w)
    K = torch.tensor([[12.0, 0, (w - 1) / 2], [0, 12.0, (h - 1) / 2], [0, 0, 1]], dtype=DT).expand(B, 3, 3).clone()
    return _texture(u, v)[None].expand(B, 3, h, w).clone(), K


def test_total_loss_zero_for_static_identity_scene():
    img, K = _scene()
    inv = [torch.full((2, 1, 16 >> s, 24 >> s), 0.3, dtype=DT) for s in range(4)]
    masks = [torch.ones(2, 1, 16 >> s, 24 >> s, dtype=DT) for s in range(4)]
    poses = torch.zeros(2, 2, 6, dtype=DT)
    for w in (LossWeights(), LossWeights(ssim_weight=0.85)):
        total, parts = total_loss(img, [img, img], inv, masks, poses, K, w)
        assert total.item() == pytest.approx(0.0, abs=1e-9)
        assert set(parts) == {"photometric", "mask", "smooth"}


def test_total_loss_combination_matches_terms():
    torch.manual_seed(2)
    img, K = _scene()
    srcs = [torch.rand_like(img), torch.rand_like(img)]
    inv = [0.2 + torch.rand(2, 1, 16 >> s, 24 >> s, dtype=DT) for s in range(2)]
    masks = [torch.rand(2, 1, 16 >> s, 24 >> s, dtype=DT) for s in range(2)]
    T = pose_vec_to_mat(0.05 * torch.randn(2, 2, 6, dtype=DT))
    w = LossWeights(smooth_weight=0.3, mask_weight=0.7, ssim_weight=0.5)
    total, parts = total_loss(img, srcs, inv, masks, T, K, w)
    expected = 0.0
    tgt, ss = img, srcs
    for s in range(2):
        if s:
            tgt, ss = downsample(tgt), [downsample(x) for x in ss]
        for j in range(2):
            warped, valid = inverse_warp(ss[j], inv[s], T[:, j], pyramid_intrinsics(K, s))
            expected += photometric_loss(tgt, warped, valid, masks[s], 0.5)
        expected += 0.7 * mask_regulariser(masks[s]) + 0.3 / 2**s * smoothness_loss(inv[s], tgt)
    torch.testing.assert_close(total, expected)
    with pytest.raises(ValueError):
        total_loss(img, srcs, inv, masks[:1], T, K, w)
    with pytest.raises(ValueError):
        LossWeights(ssim_weight=1.5)


def _row(*values):
    return torch.tensor(values, dtype=DT).reshape(1, 1, 1, -1)


def test_min_reprojection_and_automask_hand_values():
    """Target 0, so each error is the warped value. Two sources, four pixels; source 1 does not reach pixel 3:
    min_j e_j = [0.1, 0.1, 0.2, 0.9] over all 4 pixels (mean 0.325). The unwarped sources' errors are
    [0.05, 1, 1, 0.5]: the auto-mask keeps pixels 1 and 2 only (0.15); W = [1, 1, 0.5, 1] halves pixel 2."""
    tgt = _row(0, 0, 0, 0)
    warps = [(_row(0.1, 0.5, 0.2, 0.0), _row(1, 1, 1, 0).bool()), (_row(0.3, 0.1, 0.4, 0.9), _row(1, 1, 1, 1).bool())]
    sources = [_row(0.05, 1, 1, 1), _row(1, 1, 1, 0.5)]
    ones = torch.ones_like(tgt)
    assert min_reprojection_loss(tgt, sources, warps, ones).item() == pytest.approx(0.325)
    assert min_reprojection_loss(tgt, sources, warps, ones, automask=True).item() == pytest.approx(0.15)
    w = _row(1, 1, 0.5, 1)
    assert min_reprojection_loss(tgt, sources, warps, w, automask=True).item() == pytest.approx((0.1 + 0.1) / 2)
    none = [(x, torch.zeros_like(v)) for x, v in warps]
    assert min_reprojection_loss(tgt, sources, none, ones).item() == 0.0


def test_total_loss_with_min_reprojection_is_its_per_scale_sum():
    torch.manual_seed(3)
    img, K = _scene()
    srcs = [torch.rand_like(img), torch.rand_like(img)]
    inv = [0.2 + torch.rand(2, 1, 16 >> s, 24 >> s, dtype=DT) for s in range(2)]
    masks = [torch.rand(2, 1, 16 >> s, 24 >> s, dtype=DT) for s in range(2)]
    T = pose_vec_to_mat(0.05 * torch.randn(2, 2, 6, dtype=DT))
    w = LossWeights(smooth_weight=0.0, mask_weight=0.0, ssim_weight=0.85, min_reprojection=True, automask=True)
    total, parts = total_loss(img, srcs, inv, masks, T, K, w)
    expected, tgt, ss = 0.0, img, srcs
    for s in range(2):
        if s:
            tgt, ss = downsample(tgt), [downsample(x) for x in ss]
        warps = [inverse_warp(ss[j], inv[s], T[:, j], pyramid_intrinsics(K, s)) for j in range(2)]
        expected += min_reprojection_loss(tgt, ss, warps, masks[s], 0.85, True)
    torch.testing.assert_close(total, expected)
    torch.testing.assert_close(parts["photometric"], expected)


def test_gradients_flow_to_inv_depth_pose_and_mask():
    img, K = _scene()
    u, v = _grid(16, 24)
    src = _texture(u + 0.7, v - 0.4)[None].expand(2, 3, 16, 24).clone()
    inv = [torch.full((2, 1, 16 >> s, 24 >> s), 0.3, dtype=DT, requires_grad=True) for s in range(4)]
    masks = [torch.full((2, 1, 16 >> s, 24 >> s), 0.8, dtype=DT, requires_grad=True) for s in range(4)]
    pose = torch.tensor([0.02, -0.01, 0.01, 0.001, 0.002, -0.001], dtype=DT).repeat(2, 1, 1).requires_grad_(True)
    total, _ = total_loss(img, [src], inv, masks, pose, K, LossWeights(ssim_weight=0.5))
    total.backward()
    for g in [pose.grad] + [x.grad for x in inv] + [m.grad for m in masks]:
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0



# --- SC-SfMLearner's depth consistency (Bian et al. 2019) ------------------------------------------------------------
@pytest.mark.parametrize("t", [(0.3, 0.0, 0.0), (0.0, -0.2, 0.0), (0.0, 0.0, 0.5)])
def test_depth_inconsistency_of_a_translated_plane_is_the_hand_derived_scale_ratio(t):
    """A fronto-parallel plane at depth 4 stays fronto-parallel under a translation: in the source it is at depth
    4 + t_z at every pixel (X_s = X_t + t). A source prediction of exactly that gives D_diff = 0; c times that depth
    gives |c - 1| / (c + 1) wherever the target pixel reaches the source, and 0 elsewhere."""
    inv = torch.full((1, 1, H, W), 0.25, dtype=DT)
    T = _pose(t)
    true_source = torch.full_like(inv, 1 / (4.0 + t[2]))
    diff, valid = depth_inconsistency(inv, true_source, T, _K())
    assert valid.sum() > 0.4 * H * W and diff.abs().max().item() < 1e-12
    for c in (2.0, 0.8):
        diff, valid = depth_inconsistency(inv, true_source / c, T, _K())
        torch.testing.assert_close(diff[valid], torch.full_like(diff[valid], abs(c - 1) / (c + 1)))
        assert (diff[~valid] == 0).all()
        assert geometry_consistency_loss(diff, valid).item() == pytest.approx(abs(c - 1) / (c + 1))
    # valid is inverse_warp's: the same points, the same image bounds
    assert torch.equal(valid, inverse_warp(torch.zeros(1, 3, H, W, dtype=DT), inv, T, _K())[1])


def test_geometry_consistency_loss_is_the_mean_over_valid_pixels():
    diff = _row(0.1, 0.3, 0.7, 0.2)
    valid = _row(1, 1, 0, 1).bool()
    assert geometry_consistency_loss(diff, valid).item() == pytest.approx(0.2)
    assert geometry_consistency_loss(diff, torch.zeros_like(valid)).item() == 0.0


def test_min_reprojection_weights_the_chosen_source_by_its_own_weight():
    """Target 0; source 1 errs 0.2 at pixel 0 and 0.4 at pixel 1, source 2 the reverse: pixel 0 takes source 1's
    error times its weight 0.5, pixel 1 source 2's times 0.25 -> (0.1 + 0.05) / 2."""
    tgt = _row(0, 0)
    warps = [(_row(0.2, 0.4), _row(1, 1).bool()), (_row(0.4, 0.2), _row(1, 1).bool())]
    weights = [torch.full_like(tgt, 0.5), torch.full_like(tgt, 0.25)]
    got = min_reprojection_loss(tgt, [tgt, tgt], warps, torch.ones_like(tgt), source_weights=weights)
    assert got.item() == pytest.approx(0.075)


def _plane_pair(c: float, n_scales: int = 2):
    """A textured target, its two sources 0.4 to either side (a plane at depth 4 seen by translated cameras) and the
    sources' inverse depths, c times the true depth."""
    img, K = _scene()
    T = torch.stack([_pose([0.4, 0, 0], 2), _pose([-0.4, 0, 0], 2)], 1)
    srcs = [torch.rand_like(img), torch.rand_like(img)]
    inv = [torch.full((2, 1, 16 >> s, 24 >> s), 0.25, dtype=DT) for s in range(n_scales)]
    masks = [torch.full((2, 1, 16 >> s, 24 >> s), 0.9, dtype=DT) for s in range(n_scales)]
    src_inv = [[x / c, x / c] for x in inv]
    return img, srcs, inv, masks, T, K, src_inv


@pytest.mark.parametrize("min_reprojection", [False, True])
def test_total_loss_adds_the_geometry_term_and_the_self_discovered_mask_by_hand(min_reprojection):
    """The sources' depths c = 1.5 times the truth: D_diff = 0.5 / 2.5 = 0.2 on every valid pixel of both sources at
    both scales, so L_GC sums to 4 x 0.2 and adds 0.5 x 0.8; the self-discovered mask 1 - 0.2 scales the
    photometric term by 0.8; a consistent source depth (c = 1) leaves the photometric term as it is."""
    torch.manual_seed(4)
    img, srcs, inv, masks, T, K, src_inv = _plane_pair(1.5)
    base = LossWeights(min_reprojection=min_reprojection)
    plain_total, plain = total_loss(img, srcs, inv, masks, T, K, base)
    gc = LossWeights(min_reprojection=min_reprojection, geometry_consistency=0.5)
    total, parts = total_loss(img, srcs, inv, masks, T, K, gc, source_inv_depths=src_inv)
    assert parts["geometry"].item() == pytest.approx(4 * 0.2)
    assert total.item() == pytest.approx(plain_total.item() + 0.5 * 0.8)
    sdm = LossWeights(min_reprojection=min_reprojection, self_discovered_mask=True)
    _, parts = total_loss(img, srcs, inv, masks, T, K, sdm, source_inv_depths=src_inv)
    assert parts["photometric"].item() == pytest.approx(0.8 * plain["photometric"].item())
    _, parts = total_loss(img, srcs, inv, masks, T, K, sdm, source_inv_depths=_plane_pair(1.0)[-1])
    assert parts["photometric"].item() == pytest.approx(plain["photometric"].item())
    assert parts["geometry"].item() == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="need the 2 sources' inverse depths"):
        total_loss(img, srcs, inv, masks, T, K, gc)
    with pytest.raises(ValueError, match="geometry_consistency"):
        LossWeights(geometry_consistency=-1.0)


def test_geometry_term_pulls_the_source_depth_toward_the_target_one():
    """The gradient of L_GC moves a too-far source prediction (c = 1.5: depth 6 for 4) nearer."""
    img, srcs, inv, masks, T, K, src_inv = _plane_pair(1.5)
    src_inv = [[x.clone().requires_grad_(True) for x in scale] for scale in src_inv]
    total, _ = total_loss(img, srcs, inv, masks, T, K, LossWeights(geometry_consistency=1.0, smooth_weight=0.0,
                                                                   mask_weight=0.0),
                          source_inv_depths=src_inv)
    total.backward()
    g = src_inv[0][0].grad
    assert (g <= 0).all() and g.sum() < 0  # gradient descent raises the inverse depth, toward the truth
