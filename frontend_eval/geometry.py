"""Batched camera geometry for the front-end: SE(3)/SO(3) exp/log, (back-)projection (paper eq. 3),
bilinear sampling, image gradients and pyramids.

Conventions: batch-first torch tensors, any float dtype, any device (outputs follow the inputs); hat, so3_exp and
se3_exp also take numpy arrays (the alignment's host-side solver state is float64 numpy), with the same formulas.
Pixel coordinates are (u, v) = (column, row) with pixel centres at integer coordinates.
Twists are xi = (v, w): translation part first, rotation part last.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "backproject",
    "backproject_planar",
    "bilinear_sample",
    "downsample",
    "hat",
    "image_gradients",
    "invert_pose",
    "pixel_grid",
    "pixel_rays",
    "project",
    "projected_rays",
    "pyramid",
    "pyramid_intrinsics",
    "se3_exp",
    "se3_log",
    "so3_exp",
    "so3_log",
    "transform_points",
    "vee",
]


def _check_last(x: torch.Tensor, n: int, name: str) -> None:
    """Raise ValueError unless x has shape (..., n)."""
    if x.shape[-1:] != (n,):
        raise ValueError(f"{name}: expected shape (..., {n}), got {tuple(x.shape)}")


def _check_mat(x: torch.Tensor, n: int, name: str) -> None:
    """Raise ValueError unless x has shape (..., n, n)."""
    if x.shape[-2:] != (n, n):
        raise ValueError(f"{name}: expected shape (..., {n}, {n}), got {tuple(x.shape)}")


def _small_angle_threshold(dtype) -> float:
    """Angle below which the Taylor series (to theta^6) is more accurate than the closed forms."""
    return 0.1 if dtype in (torch.float64, np.float64) else 0.5


def _xp(x):
    """The array module of x: numpy for a numpy array, else torch (both spell these functions alike)."""
    return np if isinstance(x, np.ndarray) else torch


def _eye3(x):
    """The 3x3 identity in x's dtype (and device), broadcastable against (...,3,3)."""
    if isinstance(x, np.ndarray):
        return np.eye(3, dtype=x.dtype)
    return torch.eye(3, dtype=x.dtype, device=x.device)


def _zeros(x, shape: tuple):
    """Zeros of ``shape`` in x's dtype (and device)."""
    if isinstance(x, np.ndarray):
        return np.zeros(shape, dtype=x.dtype)
    return torch.zeros(shape, dtype=x.dtype, device=x.device)


def hat(w):
    """Skew-symmetric matrix [w]x with [w]x y = w x y: (...,3) -> (...,3,3), tensor or numpy array."""
    _check_last(w, 3, "hat")
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = _xp(w).zeros_like(x)
    return _xp(w).stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*w.shape[:-1], 3, 3)


def vee(W: torch.Tensor) -> torch.Tensor:
    """Inverse of hat, using the antisymmetric part: (...,3,3) -> (...,3)."""
    _check_mat(W, 3, "vee")
    return 0.5 * torch.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]], dim=-1
    )


def _rodrigues_coeffs(theta2):
    """A = sin(t)/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3 from t^2, Taylor near 0: (...) -> 3 x (...)."""
    xp = _xp(theta2)
    thr = _small_angle_threshold(theta2.dtype)
    small = theta2 < thr * thr
    t2s = xp.where(small, theta2, xp.zeros_like(theta2))
    A_s = 1 - t2s / 6 * (1 - t2s / 20 * (1 - t2s / 42))
    B_s = 0.5 - t2s / 24 * (1 - t2s / 30 * (1 - t2s / 56))
    C_s = 1.0 / 6 - t2s / 120 * (1 - t2s / 42 * (1 - t2s / 72))
    t2l = xp.where(small, xp.ones_like(theta2), theta2)
    t = xp.sqrt(t2l)
    s, c = xp.sin(t), xp.cos(t)
    A_l = s / t
    B_l = (1 - c) / t2l
    C_l = (t - s) / (t2l * t)
    return xp.where(small, A_s, A_l), xp.where(small, B_s, B_l), xp.where(small, C_s, C_l)


def so3_exp(w):
    """Rodrigues R = I + A [w]x + B [w]x^2 (stable near 0): (...,3) -> (...,3,3), tensor or numpy array."""
    _check_last(w, 3, "so3_exp")
    A, B, _ = _rodrigues_coeffs((w * w).sum(-1))
    W = hat(w)
    return _eye3(w) + A[..., None, None] * W + B[..., None, None] * (W @ W)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Inverse Rodrigues w = theta * axis, theta in [0, pi], robust near 0 and pi: (...,3,3) -> (...,3)."""
    _check_mat(R, 3, "so3_log")
    s_vec = vee(R)  # = sin(theta) * axis
    sin_t = torch.linalg.vector_norm(s_vec, dim=-1)
    cos_t = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) * 0.5).clamp(-1.0, 1.0)
    theta = torch.atan2(sin_t, cos_t)
    # general / small-angle branch: w = theta / sin(theta) * vee(R)
    small = theta < 1e-3  # theta / sin(theta) has no cancellation: Taylor only where sin(theta) ~ 0
    t2 = theta * theta
    ratio_s = 1 + t2 / 6 * (1 + 7 * t2 / 60)  # theta / sin(theta), Taylor (error ~ theta^6)
    ratio_l = theta / torch.where(small, torch.ones_like(sin_t), sin_t)
    w_gen = torch.where(small, ratio_s, ratio_l)[..., None] * s_vec
    # near-pi branch: R + I = 2 cos^2(theta/2) I + 2 sin^2(theta/2) n n^T -> pick the largest column of n n^T
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    S = 0.5 * (R + R.transpose(-1, -2)) - cos_t[..., None, None] * eye  # = (1 - cos) n n^T
    diag = torch.diagonal(S, dim1=-2, dim2=-1)
    k = diag.argmax(-1)
    col = torch.gather(S, -1, k[..., None, None].expand(*S.shape[:-1], 1)).squeeze(-1)
    n = col / torch.linalg.vector_norm(col, dim=-1, keepdim=True).clamp_min(torch.finfo(R.dtype).tiny)
    sign = torch.where((n * s_vec).sum(-1) < 0, -torch.ones_like(theta), torch.ones_like(theta))
    w_pi = (sign * theta)[..., None] * n
    near_pi = theta > torch.pi - 0.1
    return torch.where(near_pi[..., None], w_pi, w_gen)


def se3_exp(xi):
    """SE(3) exponential [[R, V v], [0, 1]], V = I + B[w]x + C[w]x^2, xi = (v, w): (...,6) -> (...,4,4), tensor or
    numpy array (the alignment's solver composes its increments with it, T <- exp(xi) T)."""
    _check_last(xi, 6, "se3_exp")
    v, w = xi[..., :3], xi[..., 3:]
    A, B, C = _rodrigues_coeffs((w * w).sum(-1))
    W = hat(w)
    W2 = W @ W
    eye = _eye3(xi)
    R = eye + A[..., None, None] * W + B[..., None, None] * W2
    V = eye + B[..., None, None] * W + C[..., None, None] * W2
    t = (V @ v[..., None])[..., 0]
    T = _zeros(xi, (*xi.shape[:-1], 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """SE(3) logarithm xi = (V^-1 t, log R), V^-1 = I - [w]x/2 + D [w]x^2: (...,4,4) -> (...,6)."""
    _check_mat(T, 4, "se3_log")
    w = so3_log(T[..., :3, :3])
    theta2 = (w * w).sum(-1)
    thr = _small_angle_threshold(T.dtype)
    small = theta2 < thr * thr
    t2s = torch.where(small, theta2, torch.zeros_like(theta2))
    D_s = 1.0 / 12 + t2s / 720 + t2s * t2s / 30240
    t2l = torch.where(small, torch.ones_like(theta2), theta2)
    th = torch.sqrt(t2l)
    half = 0.5 * th
    D_l = (1 - half * torch.cos(half) / torch.sin(half)) / t2l
    D = torch.where(small, D_s, D_l)
    W = hat(w)
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand_as(W)
    Vinv = eye - 0.5 * W + D[..., None, None] * (W @ W)
    v = (Vinv @ T[..., :3, 3:4])[..., 0]
    return torch.cat([v, w], dim=-1)


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Rigid inverse [[R^T, -R^T t], [0, 1]]: (...,4,4) -> (...,4,4)."""
    _check_mat(T, 4, "invert_pose")
    Rt = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1
    return out


def orthonormalize_pose(T: torch.Tensor) -> torch.Tensor:
    """Nearest rigid transform: R <- U diag(1, 1, det(U V^T)) V^T from the SVD of R, t kept: (...,4,4) -> (...,4,4).

    Composing poses (e.g. the constant-motion model T_{i-1} T_{i-2}^-1 T_{i-1}) with the transpose as inverse
    amplifies any non-orthonormality geometrically; projecting back onto SE(3) after each composition stops it."""
    _check_mat(T, 4, "orthonormalize_pose")
    U, _, Vh = torch.linalg.svd(T[..., :3, :3])
    d = torch.det(U @ Vh)
    D = torch.ones(T.shape[:-2] + (3,), dtype=T.dtype, device=T.device)
    D[..., 2] = d
    out = T.clone()
    out[..., :3, :3] = U @ (D[..., :, None] * Vh)
    out[..., 3, :] = torch.tensor([0, 0, 0, 1], dtype=T.dtype, device=T.device)
    return out


def pixel_grid(H: int, W: int, device=None, dtype=None) -> torch.Tensor:
    """Pixel coordinates p = (u, v), centres at integers: -> (H,W,2)."""
    dtype = dtype or torch.get_default_dtype()
    v, u = torch.meshgrid(
        torch.arange(H, device=device, dtype=dtype), torch.arange(W, device=device, dtype=dtype), indexing="ij"
    )
    return torch.stack([u, v], dim=-1)


_RAY_CACHE: dict = {}


def pixel_rays(K: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """Rays K^-1 [u, v, 1]^T of every pixel, planar layout: K (B,3,3) -> (B,3,H,W) (third row 1).
    When all B intrinsics are equal (one camera) the rays of the last few cameras are cached and returned as an
    expanded view: the front-end asks for the same rays at every frame. Read-only."""
    _check_mat(K, 3, "pixel_rays")
    B = K.shape[0]
    if B == 0 or not torch.equal(K, K[:1].expand_as(K)):
        return _pixel_rays(K, H, W)
    key = (K[0].detach().cpu().numpy().tobytes(), H, W, K.dtype, str(K.device))
    hit = _RAY_CACHE.get(key)
    if hit is None:
        hit = _pixel_rays(K[:1], H, W)
        if len(_RAY_CACHE) >= 16:
            _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
        _RAY_CACHE[key] = hit
    return hit.expand(B, 3, H, W)


def _pixel_rays(K: torch.Tensor, H: int, W: int) -> torch.Tensor:
    B = K.shape[0]
    v = torch.arange(H, device=K.device, dtype=K.dtype).view(1, H, 1)
    u = torch.arange(W, device=K.device, dtype=K.dtype).view(1, 1, W)
    fx, fy = K[:, 0, 0].view(B, 1, 1), K[:, 1, 1].view(B, 1, 1)
    cx, cy = K[:, 0, 2].view(B, 1, 1), K[:, 1, 2].view(B, 1, 1)
    s = K[:, 0, 1].view(B, 1, 1)
    y = ((v - cy) / fy).expand(B, H, W)
    x = (u - cx - s * y) / fx
    return torch.stack([x, y, torch.ones_like(x)], dim=1)


def backproject_planar(inv_depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Eq. (3) inner part X = K^-1 [u, v, 1]^T / rho, planar layout: inv_depth (B,H,W), K (B,3,3) -> (B,3,H,W)."""
    if inv_depth.dim() != 3:
        raise ValueError(f"backproject: inv_depth must be (B,H,W), got {tuple(inv_depth.shape)}")
    _check_mat(K, 3, "backproject")
    B, H, W = inv_depth.shape
    return pixel_rays(K.to(inv_depth.dtype), H, W) * inv_depth.reciprocal()[:, None]


def backproject(inv_depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Eq. (3) inner part X = K^-1 [u, v, 1]^T / rho: inv_depth (B,H,W), K (B,3,3) -> (B,H,W,3)."""
    return backproject_planar(inv_depth, K).permute(0, 2, 3, 1)


def projected_rays(T: torch.Tensor, K: torch.Tensor, H: int, W: int, M: torch.Tensor | None = None):
    """The warp of eqs. (2)-(3) as a line in inverse depth: for keyframe pixel p at inverse depth rho,
    M K (R K^-1 p~ / rho + t) ∝ q(rho) = P + rho kt with P = M K R K^-1 p~, kt = M K t, and the depth in the current
    camera is z = q_z / rho (M a 3x3 map applied after K, identity if None): T (B,4,4), K (B,3,3)
    -> (P (B,3,H,W), kt (B,3,1,1))."""
    B = T.shape[0]
    MK = K if M is None else M @ K
    P = (MK @ T[:, :3, :3] @ pixel_rays(K, H, W).reshape(B, 3, -1)).view(B, 3, H, W)
    kt = (MK @ T[:, :3, 3:]).view(B, 3, 1, 1)
    return P, kt


def transform_points(T: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """X' = R X + t per batch element: T (B,4,4), X (B,...,3) -> (B,...,3)."""
    _check_mat(T, 4, "transform_points")
    _check_last(X, 3, "transform_points")
    B = X.shape[0]
    Xf = X.reshape(B, -1, 3)
    out = Xf @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3]
    return out.reshape(X.shape)


def project(X: torch.Tensor, K: torch.Tensor):
    """Eq. (3) d' [u', v', 1]^T = K X: X (B,...,3), K (B,3,3) -> (uv (B,...,2), z (B,...)); z ~ 0 gives huge uv."""
    _check_last(X, 3, "project")
    _check_mat(K, 3, "project")
    B = X.shape[0]
    Xf = X.reshape(B, -1, 3)
    z = Xf[..., 2]
    tiny = torch.finfo(X.dtype).eps
    z_safe = torch.where(z.abs() < tiny, torch.full_like(z, tiny), z)
    K = K.to(X.dtype)
    x, y = Xf[..., 0] / z_safe, Xf[..., 1] / z_safe
    u = K[:, None, 0, 0] * x + K[:, None, 0, 1] * y + K[:, None, 0, 2]
    v = K[:, None, 1, 1] * y + K[:, None, 1, 2]
    uv = torch.stack([u, v], dim=-1)
    return uv.reshape(*X.shape[:-1], 2), z.reshape(X.shape[:-1])


def bilinear_sample(img: torch.Tensor, uv: torch.Tensor):
    """Bilinear I(u, v) (grid_sample, align_corners=True, zeros outside): img (B,H,W)|(B,C,H,W), uv (B,H',W',2)
    -> (values (B,H',W')|(B,C,H',W'), inside (B,H',W') = 2x2 support in the image)."""
    squeeze = img.dim() == 3
    if squeeze:
        img = img[:, None]
    if img.dim() != 4 or uv.dim() != 4 or uv.shape[-1] != 2 or uv.shape[0] != img.shape[0]:
        raise ValueError(f"bilinear_sample: bad shapes img {tuple(img.shape)}, uv {tuple(uv.shape)}")
    H, W = img.shape[-2:]
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    # keep non-finite / far coordinates away from grid_sample's integer conversion
    u = torch.where(inside, u, torch.full_like(u, -2.0))
    v = torch.where(inside, v, torch.full_like(v, -2.0))
    gx = u * (2.0 / max(W - 1, 1)) - 1.0
    gy = v * (2.0 / max(H - 1, 1)) - 1.0
    grid = torch.stack([gx, gy], dim=-1).to(img.dtype)
    out = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return (out[:, 0] if squeeze else out), inside


def image_gradients(img: torch.Tensor):
    """Central differences gx = (I[u+1] - I[u-1]) / 2, gy likewise, zero on the border: (B,H,W) -> 2 x (B,H,W)."""
    gx = torch.zeros_like(img)
    gy = torch.zeros_like(img)
    gx[..., :, 1:-1] = 0.5 * (img[..., :, 2:] - img[..., :, :-2])
    gy[..., 1:-1, :] = 0.5 * (img[..., 2:, :] - img[..., :-2, :])
    return gx, gy


def downsample(img: torch.Tensor) -> torch.Tensor:
    """2x2 block average (odd last row/column dropped): (B,[C,]H,W) -> (B,[C,]H//2,W//2)."""
    H, W = img.shape[-2:]
    x = img[..., : H // 2 * 2, : W // 2 * 2]
    return 0.25 * (x[..., 0::2, 0::2] + x[..., 1::2, 0::2] + x[..., 0::2, 1::2] + x[..., 1::2, 1::2])


def pyramid(img: torch.Tensor, levels: int) -> list:
    """Image pyramid [I_0, ..., I_{levels-1}], I_{l+1} = downsample(I_l): (B,[C,]H,W) -> list of levels tensors."""
    if levels < 1:
        raise ValueError(f"pyramid: levels must be >= 1, got {levels}")
    out = [img]
    for _ in range(levels - 1):
        out.append(downsample(out[-1]))
    return out


def pyramid_intrinsics(K: torch.Tensor, level: int) -> torch.Tensor:
    """K at pyramid level l: f / 2^l, c' = (c + 0.5) / 2^l - 0.5 (2x2 averaging): (...,3,3) -> (...,3,3)."""
    _check_mat(K, 3, "pyramid_intrinsics")
    s = 2.0**level
    Kl = K.clone()
    Kl[..., 0, 0] = K[..., 0, 0] / s
    Kl[..., 0, 1] = K[..., 0, 1] / s
    Kl[..., 1, 1] = K[..., 1, 1] / s
    Kl[..., 0, 2] = (K[..., 0, 2] + 0.5) / s - 0.5
    Kl[..., 1, 2] = (K[..., 1, 2] + 0.5) / s - 0.5
    return Kl
