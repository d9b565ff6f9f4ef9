"""Tests of frontend_eval.geometry: Lie-group round trips, projection, sampling, pyramids."""

import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from frontend_eval import geometry as G

finite = st.floats(-1.0, 1.0, allow_nan=False)
vec3 = st.lists(finite, min_size=3, max_size=3)


def _axis_angle(axis, angle):
    """Rotation vector angle * axis / |axis| (axis bounded away from 0)."""
    a = np.asarray(axis, dtype=np.float64) + np.array([1e-3, 0, 0])
    return a / np.linalg.norm(a) * angle


@settings(max_examples=200, deadline=None)
@given(vec3, st.floats(0.0, 3.1, allow_nan=False), vec3)
def test_se3_exp_log_round_trip(axis, angle, v):
    xi = torch.tensor(np.concatenate([np.asarray(v) * 5, _axis_angle(axis, angle)]), dtype=torch.float64)
    T = G.se3_exp(xi)
    assert torch.allclose(G.se3_log(T), xi, atol=1e-10)
    assert torch.allclose(G.se3_exp(G.se3_log(T)), T, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec3, st.floats(0.0, np.pi, allow_nan=False))
def test_so3_log_exp_round_trip(axis, angle):
    w = torch.tensor(_axis_angle(axis, angle), dtype=torch.float64)
    R = G.so3_exp(w)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(G.so3_exp(G.so3_log(R)), R, atol=1e-9)  # log is ambiguous only in sign at exactly pi


@settings(max_examples=100, deadline=None)
@given(vec3, st.floats(0.0, 3.0, allow_nan=False), vec3)
def test_se3_exp_matches_expm(axis, angle, v):
    xi = np.concatenate([np.asarray(v) * 3, _axis_angle(axis, angle)])
    M = np.zeros((4, 4))
    M[:3, :3] = G.hat(torch.tensor(xi[3:])).numpy()
    M[:3, 3] = xi[:3]
    ref = scipy.linalg.expm(M)
    assert np.allclose(G.se3_exp(torch.tensor(xi)).numpy(), ref, atol=1e-10)
    assert np.allclose(G.se3_exp(torch.tensor(xi, dtype=torch.float32)).numpy(), ref, atol=2e-6)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-5, 1e-3, 0.2, 0.6])
def test_small_angle_float32_stable(scale):
    torch.manual_seed(0)
    xi = torch.randn(64, 6, dtype=torch.float64) * scale
    for dt, tol in [(torch.float32, 3e-6), (torch.float64, 1e-14)]:
        T = G.se3_exp(xi.to(dt))
        assert torch.isfinite(T).all()
        assert torch.allclose(T.double(), G.se3_exp(xi), atol=tol)
        assert torch.allclose(G.se3_log(T).double(), xi, atol=tol)


def test_so3_log_near_pi():
    for ang in [np.pi - 1e-7, np.pi - 1e-3, np.pi - 0.05, np.pi]:
        w = torch.tensor(_axis_angle([0.3, -0.5, 0.8], ang), dtype=torch.float64)
        R = G.so3_exp(w)
        assert torch.allclose(G.so3_exp(G.so3_log(R)), R, atol=1e-9)


def test_hat_vee_and_cross():
    a, b = torch.randn(5, 3), torch.randn(5, 3)
    assert torch.allclose((G.hat(a) @ b[..., None])[..., 0], torch.cross(a, b, dim=-1), atol=1e-6)
    assert torch.allclose(G.vee(G.hat(a)), a)


def test_invert_pose():
    xi = torch.randn(7, 6, dtype=torch.float64)
    T = G.se3_exp(xi)
    assert torch.allclose(G.invert_pose(T) @ T, torch.eye(4, dtype=torch.float64).expand(7, 4, 4), atol=1e-12)


def _K(B=2, dtype=torch.float64):
    K = torch.tensor([[241.0, 0, 203.6], [0, 244.7, 63.1], [0, 0, 1]], dtype=dtype)
    return K.expand(B, 3, 3).clone()


def test_pixel_grid():
    g = G.pixel_grid(3, 4)
    assert g.shape == (3, 4, 2)
    assert g[2, 1].tolist() == [1.0, 2.0]  # (u, v)


def test_project_backproject_identity():
    torch.manual_seed(1)
    B, H, W = 2, 16, 20
    rho = torch.rand(B, H, W, dtype=torch.float64) + 0.05
    K = _K(B)
    X = G.backproject(rho, K)
    assert X.shape == (B, H, W, 3)
    assert torch.allclose(X[..., 2], 1 / rho)
    uv, z = G.project(X, K)
    assert torch.allclose(uv, G.pixel_grid(H, W, dtype=torch.float64).expand(B, H, W, 2), atol=1e-10)
    assert torch.allclose(z, 1 / rho)
    # through a rigid motion and back
    T = G.se3_exp(torch.randn(B, 6, dtype=torch.float64) * 0.1)
    Y = G.transform_points(T, X)
    assert torch.allclose(G.transform_points(G.invert_pose(T), Y), X, atol=1e-10)


def test_bilinear_sample_linear_ramp_exact():
    B, H, W = 2, 12, 17
    g = G.pixel_grid(H, W, dtype=torch.float64)
    img = (0.3 * g[..., 0] - 0.7 * g[..., 1] + 2.0).expand(B, H, W).clone()
    torch.manual_seed(2)
    uv = torch.rand(B, 5, 6, 2, dtype=torch.float64) * torch.tensor([W - 1.0, H - 1.0], dtype=torch.float64)
    uv[0, 0, 0] = torch.tensor([W - 1.0, H - 1.0], dtype=torch.float64)  # corner exactly
    uv[0, 0, 1] = torch.tensor([-0.01, 3.0], dtype=torch.float64)  # outside
    uv[0, 0, 2] = torch.tensor([float("nan"), 3.0], dtype=torch.float64)
    vals, inside = G.bilinear_sample(img, uv)
    expect = 0.3 * uv[..., 0] - 0.7 * uv[..., 1] + 2.0
    assert vals.shape == (B, 5, 6) and inside.shape == (B, 5, 6)
    assert not inside[0, 0, 1] and not inside[0, 0, 2]
    assert inside.sum() == B * 30 - 2
    assert torch.allclose(vals[inside], expect[inside], atol=1e-12)
    # multi-channel
    vals_c, inside_c = G.bilinear_sample(torch.stack([img, 2 * img], 1), uv)
    assert vals_c.shape == (B, 2, 5, 6)
    assert torch.allclose(vals_c[:, 1][inside], 2 * expect[inside], atol=1e-12)


def test_image_gradients_ramp():
    g = G.pixel_grid(8, 9, dtype=torch.float64)
    img = (0.3 * g[..., 0] - 0.7 * g[..., 1])[None]
    gx, gy = G.image_gradients(img)
    assert torch.allclose(gx[0, :, 1:-1], torch.full((8, 7), 0.3, dtype=torch.float64))
    assert torch.allclose(gy[0, 1:-1, :], torch.full((6, 9), -0.7, dtype=torch.float64))
    assert (gx[..., 0] == 0).all() and (gx[..., -1] == 0).all() and (gy[..., 0, :] == 0).all()


def test_pyramid_shapes_and_mean():
    img = torch.rand(2, 128, 416)
    pyr = G.pyramid(img, 4)
    assert [tuple(p.shape) for p in pyr] == [(2, 128, 416), (2, 64, 208), (2, 32, 104), (2, 16, 52)]
    assert torch.allclose(pyr[3].mean(), img.mean(), atol=1e-6)
    assert G.pyramid(torch.rand(1, 3, 8, 8), 2)[1].shape == (1, 3, 4, 4)


@pytest.mark.parametrize("level", [0, 1, 2, 3])
def test_pyramid_intrinsics_consistent(level):
    torch.manual_seed(3)
    K = _K(1)
    X = torch.randn(1, 50, 3, dtype=torch.float64)
    X[..., 2] = X[..., 2].abs() + 1.0
    uv0, _ = G.project(X, K)
    uvl, _ = G.project(X, G.pyramid_intrinsics(K, level))
    s = 2.0**level
    assert torch.allclose(uvl, (uv0 + 0.5) / s - 0.5, atol=1e-10)


def test_pyramid_intrinsics_match_averaged_ramp():
    """A linear ramp in level-0 pixels, averaged 2x2, equals the ramp at the mapped level-1 pixel centres."""
    g = G.pixel_grid(16, 16, dtype=torch.float64)
    img = (0.3 * g[..., 0] + 0.1 * g[..., 1])[None]
    lvl1 = G.downsample(img)
    g1 = G.pixel_grid(8, 8, dtype=torch.float64)
    u0, v0 = 2 * (g1[..., 0] + 0.5) - 0.5, 2 * (g1[..., 1] + 0.5) - 0.5  # inverse of (x + 0.5)/2 - 0.5
    assert torch.allclose(lvl1[0], 0.3 * u0 + 0.1 * v0)


def test_shape_errors():
    with pytest.raises(ValueError):
        G.se3_exp(torch.zeros(5))
    with pytest.raises(ValueError):
        G.backproject(torch.ones(4, 4), _K(1))


def test_float32_dtype_and_device_follow_inputs():
    xi = torch.zeros(3, 6)
    assert G.se3_exp(xi).dtype == torch.float32
    X = G.backproject(torch.ones(1, 4, 5), _K(1, torch.float32))
    assert X.dtype == torch.float32


def test_pixel_rays_against_inverse_intrinsics():
    """K^-1 (u, v, 1) per pixel against numpy's inverse, for one shared camera (cached, expanded) and two cameras."""
    K1 = torch.tensor([[241.0, 0.5, 203.6], [0.0, 244.7, 63.1], [0.0, 0.0, 1.0]], dtype=torch.float64)
    K2 = torch.tensor([[300.0, 0.0, 100.0], [0.0, 290.0, 50.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    H, W = 7, 9
    v, u = np.mgrid[0:H, 0:W]
    pix = np.stack([u, v, np.ones_like(u)], 0).reshape(3, -1).astype(np.float64)
    for Ks in (torch.stack([K1, K1, K1]), torch.stack([K1, K2])):
        for _ in range(2):  # the second call of the shared camera is served from the cache
            rays = G.pixel_rays(Ks, H, W)
            assert rays.shape == (len(Ks), 3, H, W)
            for b in range(len(Ks)):
                ref = (np.linalg.inv(Ks[b].numpy()) @ pix).reshape(3, H, W)
                assert np.allclose(rays[b].numpy(), ref, atol=1e-12)


def _rodrigues_by_hand(xi: np.ndarray) -> np.ndarray:
    """exp of xi = (v, w) from the closed forms, θ = |w|, k = w/θ, K = [k]x written out: R = I + sin θ K + (1 − cos θ)
    K², t = (I + (1 − cos θ)/θ K + (θ − sin θ)/θ K²) v: (6,) -> (4,4)."""
    v, w = xi[:3], xi[3:]
    th = np.linalg.norm(w)
    k = w / th
    Km = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(th) * Km + (1 - np.cos(th)) * Km @ Km
    T[:3, 3] = (np.eye(3) + (1 - np.cos(th)) / th * Km + (th - np.sin(th)) / th * Km @ Km) @ v
    return T


@pytest.mark.parametrize("angle", [0.05, 0.4, 1.0, 2.5, 3.1])
def test_se3_exp_matches_rodrigues_for_tensors_and_numpy(angle):
    """se3_exp of a torch tensor and of a numpy array (the alignment solver's host state) against the closed form."""
    rng = np.random.default_rng(int(angle * 100))
    xi = np.concatenate([rng.normal(size=(16, 3)), _axis_angle(rng.normal(size=3), angle)[None].repeat(16, 0)], 1)
    xi[:, 3:] *= rng.choice([-1.0, 1.0], size=(16, 1))
    ref = np.stack([_rodrigues_by_hand(x) for x in xi])
    T_np = G.se3_exp(xi)
    assert isinstance(T_np, np.ndarray) and T_np.dtype == np.float64
    np.testing.assert_allclose(T_np, ref, atol=1e-12)
    np.testing.assert_allclose(G.se3_exp(torch.from_numpy(xi)).numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(G.so3_exp(xi[:, 3:]), ref[:, :3, :3], atol=1e-12)


def test_se3_exp_numpy_equals_torch_near_zero():
    """The same formulas for both kinds of input, in the Taylor branch too; exp(0) is exactly the identity."""
    rng = np.random.default_rng(4)
    xi = rng.normal(size=(32, 6)) * np.array([0.1] * 3 + [1e-4] * 3)
    xi[:4] = 0.0
    T_np = G.se3_exp(xi)
    np.testing.assert_allclose(T_np, G.se3_exp(torch.from_numpy(xi)).numpy(), rtol=0, atol=1e-16)
    np.testing.assert_array_equal(T_np[:4], np.broadcast_to(np.eye(4), (4, 4, 4)))
