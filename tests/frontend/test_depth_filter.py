"""Keyframe prior, Vogiatzis–Hernández posterior update and the one-pixel τ², against independent truths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend_eval import native
from frontend_eval.frontend.backend import Backend
from frontend_eval.frontend.depth_filter import (
    search_range,
    tau2_one_pixel,
    update_posterior,
    updated_parts,
    vogiatzis_update,
)
from frontend_eval.frontend.params import PosteriorParams
from frontend_eval.frontend.keyframe_prior import DepthState, keyframe_prior


# ---------------------------------------------------------------- independent references (written from the formulas)
def scalar_update(mu, sigma2, a, b, x, tau2, z_range):
    """The Vogiatzis & Hernández 2011 update as SVO writes it (Forster et al. 2014), literally, in Python floats."""
    s2 = 1.0 / (1.0 / sigma2 + 1.0 / tau2)
    m = s2 * (mu / sigma2 + x / tau2)
    var = sigma2 + tau2
    n = math.exp(-0.5 * (x - mu) ** 2 / var) / math.sqrt(2 * math.pi * var)
    c1 = a / (a + b) * n
    c2 = b / (a + b) * 1.0 / z_range
    norm = c1 + c2
    c1, c2 = c1 / norm, c2 / norm
    f = c1 * (a + 1) / (a + b + 1) + c2 * a / (a + b + 1)
    e = c1 * (a + 1) * (a + 2) / ((a + b + 1) * (a + b + 2)) + c2 * a * (a + 1) / ((a + b + 1) * (a + b + 2))
    mu_new = c1 * m + c2 * mu
    sigma2_new = c1 * (s2 + m * m) + c2 * (sigma2 + mu * mu) - mu_new * mu_new
    a_new = (e - f) / (f - e / f)
    b_new = a_new * (1 - f) / f
    return mu_new, sigma2_new, a_new, b_new


def grid_posterior_moments(mu, sigma2, a, b, x, tau2, z_range, n_d=1500, n_rho=1500):
    """Exact posterior N(d; μ, σ²)·Beta(ρ; a, b)·[ρ N(x; d, τ²) + (1 − ρ)/z_range] on a (d, ρ) midpoint grid:
    returns E[d], Var[d], E[ρ], E[ρ²]."""
    sigma = math.sqrt(sigma2)
    lo = min(mu, x) - 10 * sigma
    hi = max(mu, x) + 10 * sigma
    d = lo + (np.arange(n_d) + 0.5) * (hi - lo) / n_d
    rho = (np.arange(n_rho) + 0.5) / n_rho
    log_prior_d = -0.5 * (d - mu) ** 2 / sigma2
    log_beta = (a - 1) * np.log(rho) + (b - 1) * np.log1p(-rho)
    lik_in = np.exp(-0.5 * (x - d) ** 2 / tau2) / math.sqrt(2 * math.pi * tau2)
    P = np.exp(log_prior_d - log_prior_d.max())[:, None] * np.exp(log_beta - log_beta.max())[None, :]
    P = P * (rho[None, :] * lik_in[:, None] + (1 - rho[None, :]) / z_range)
    P /= P.sum()
    Ed = (P.sum(1) * d).sum()
    Vd = (P.sum(1) * (d - Ed) ** 2).sum()
    pr = P.sum(0)
    return Ed, Vd, (pr * rho).sum(), (pr * rho**2).sum()


def _t(*vals, dtype=torch.float64):
    return [torch.tensor(v, dtype=dtype).view(1, 1, -1) for v in vals]


CASES = [
    # mu, sigma2, a, b, x, tau2, z_range
    (0.5, 0.05**2, 10.0, 10.0, 0.52, 0.01**2, 2.0),  # inlier-looking
    (0.5, 0.05**2, 10.0, 10.0, 0.75, 0.02**2, 2.0),  # in the tail: mostly outlier
    (0.25, 0.03**2, 3.0, 7.0, 0.27, 0.03**2, 1.0),  # low prior inlier probability
    (1.2, 0.2**2, 20.0, 2.0, 0.9, 0.1**2, 5.0),  # confident inlier prior, broad measurement
    (0.1, 0.01**2, 2.0, 2.0, 0.105, 0.005**2, 0.5),
]


# ---------------------------------------------------------------- keyframe prior
def test_keyframe_prior_matches_paper_definition():
    mu0 = torch.tensor([[[0.2, 0.5], [1.0, 2.0]]])
    m = torch.tensor([[[0.0, 0.3], [0.9, 1.0]]])
    s = keyframe_prior(mu0, m, sigma0_ratio=0.1, alpha0_plus_beta0=20.0, mask_eps=1e-3)
    assert torch.allclose(s.mu, mu0)
    assert torch.allclose(s.sigma, 0.1 * mu0)
    assert torch.allclose(s.alpha + s.beta, torch.full_like(mu0, 20.0))
    expected = m.clamp(1e-3, 1 - 1e-3)
    assert torch.allclose(s.inlier_probability, expected)
    assert (s.alpha > 0).all() and (s.beta > 0).all()


def test_keyframe_prior_rejects_bad_shapes():
    with pytest.raises(ValueError):
        keyframe_prior(torch.ones(2, 3), torch.ones(2, 3), 0.1, 10.0)
    with pytest.raises(ValueError):
        keyframe_prior(torch.ones(1, 2, 3), torch.ones(1, 3, 2), 0.1, 10.0)


# ---------------------------------------------------------------- update equations
@pytest.mark.parametrize("case", CASES)
def test_update_matches_scalar_reference(case):
    ref = scalar_update(*case)
    mu, s2, a, b, x, t2, zr = case
    out = vogiatzis_update(*_t(mu, s2, a, b, x, t2), zr)
    got = [float(o.item()) for o in out]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_update_matches_scalar_reference_float32_batch():
    rng = np.random.default_rng(0)
    n = 500
    mu = rng.uniform(0.05, 2.0, n)
    s2 = (rng.uniform(0.02, 0.3, n) * mu) ** 2
    a = rng.uniform(1.0, 50.0, n)
    b = rng.uniform(1.0, 50.0, n)
    x = mu + rng.normal(0, 1, n) * np.sqrt(s2) * rng.uniform(0.2, 3.0, n)
    t2 = (rng.uniform(0.01, 0.2, n) * mu) ** 2
    ref = np.array([scalar_update(*v, 3.0) for v in zip(mu, s2, a, b, x, t2)])
    tens = [torch.tensor(v, dtype=torch.float32).view(2, 10, 25) for v in (mu, s2, a, b, x, t2)]
    out = vogiatzis_update(*tens, 3.0)
    got = np.stack([o.double().numpy().ravel() for o in out], axis=1)
    np.testing.assert_allclose(got[:, 0], ref[:, 0], rtol=1e-5)
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=2e-4)
    np.testing.assert_allclose(got[:, 2:], ref[:, 2:], rtol=2e-4)


@pytest.mark.parametrize("case", CASES)
def test_update_matches_brute_force_moment_matching(case):
    mu, s2, a, b, x, t2, zr = case
    Ed, Vd, Er, Er2 = grid_posterior_moments(*case)
    mu_n, s2_n, a_n, b_n = (float(o.item()) for o in vogiatzis_update(*_t(mu, s2, a, b, x, t2), zr))
    assert mu_n == pytest.approx(Ed, rel=1e-6, abs=1e-6 * math.sqrt(s2))
    assert s2_n == pytest.approx(Vd, rel=1e-4)
    # Beta(a', b') moments
    assert a_n / (a_n + b_n) == pytest.approx(Er, rel=1e-5)
    assert a_n * (a_n + 1) / ((a_n + b_n) * (a_n + b_n + 1)) == pytest.approx(Er2, rel=1e-5)


def _state(B, H, W, mu, sigma, a, b, dtype=torch.float64):
    def full(v):
        return torch.full((B, H, W), float(v), dtype=dtype)

    return DepthState(full(mu), full(sigma**2), full(a), full(b))


def _stream(state, draw, t2, z_range, steps=100):
    """``steps`` updates of ``state`` at every pixel by a measurement ``draw()`` of variance ``t2``."""
    has = torch.ones(state.mu.shape, dtype=torch.bool)
    for _ in range(steps):
        x = draw()
        state = update_posterior(state, x, torch.full_like(x, t2), has, z_range=z_range)
    return state


def test_inlier_stream_converges_to_truth():
    gen = torch.Generator().manual_seed(1)
    B, H, W = 2, 8, 8
    true_rho, tau = 0.5, 0.02
    state = _state(B, H, W, 0.6, 0.1, 5.0, 5.0, dtype=torch.float32)
    state = _stream(state, lambda: true_rho + tau * torch.randn(B, H, W, generator=gen), tau**2, z_range=2.0)
    err = (state.mu - true_rho).abs()
    assert err.mean() < 0.005 and err.max() < 0.015  # ~ tau / sqrt(100) = 0.002 per pixel
    assert state.sigma.max() < 0.004  # from 0.1
    assert state.inlier_probability.min() > 0.9  # from 0.5


def test_outlier_stream_drives_inlier_probability_down():
    gen = torch.Generator().manual_seed(2)
    B, H, W = 2, 8, 8
    lo, hi = 0.0, 2.0
    state = _state(B, H, W, 0.5, 0.05, 10.0, 10.0, dtype=torch.float32)
    state = _stream(state, lambda: lo + (hi - lo) * torch.rand(B, H, W, generator=gen), 0.01**2, z_range=hi - lo)
    assert state.inlier_probability.mean() < 0.15
    assert state.inlier_probability.max() < 0.25  # from 0.5
    assert torch.isfinite(state.mu).all() and (state.sigma2 > 0).all()


def test_no_measurement_pixels_unchanged_and_failed_match_penalty():
    gen = torch.Generator().manual_seed(3)
    state = _state(1, 4, 4, 0.5, 0.05, 10.0, 10.0)
    x = 0.5 + 0.01 * torch.randn(1, 4, 4, generator=gen, dtype=torch.float64)
    has = torch.rand(1, 4, 4, generator=gen) > 0.5
    x_bad = torch.where(has, x, torch.full_like(x, float("nan")))  # garbage where there is no measurement
    out = update_posterior(state, x_bad, torch.full_like(x, 1e-4), has, z_range=2.0)
    for name in ("mu", "sigma2", "alpha", "beta"):
        new, old = getattr(out, name), getattr(state, name)
        assert torch.equal(new[~has], old[~has])
        assert not torch.equal(new[has], old[has])
    pen = update_posterior(state, x_bad, torch.full_like(x, 1e-4), has, z_range=2.0, svo_failed_match_penalty=True)
    assert torch.equal(pen.beta[~has], state.beta[~has] + 1)
    assert torch.equal(pen.alpha[~has], state.alpha[~has])
    failed = torch.zeros_like(has)
    failed[0, 0, 0] = True
    has2 = torch.zeros_like(has)
    pen2 = update_posterior(
        state, x, torch.full_like(x, 1e-4), has2, 2.0, failed_match=failed, svo_failed_match_penalty=True
    )
    assert pen2.beta[0, 0, 0] == 11.0 and torch.equal(pen2.beta.flatten()[1:], state.beta.flatten()[1:])


def test_updated_parts_keeps_the_factors_not_named():
    before = DepthState(*(torch.full((1, 2, 2), v, dtype=torch.float64) for v in (0.5, 0.01, 7.0, 3.0)))
    after = DepthState(*(torch.full((1, 2, 2), v, dtype=torch.float64) for v in (0.4, 0.004, 8.0, 3.5)))
    assert updated_parts(before, after, "both") is after
    inlier = updated_parts(before, after, "inlier_ratio")
    assert (inlier.mu == 0.5).all() and (inlier.sigma2 == 0.01).all()
    assert (inlier.alpha == 8.0).all() and (inlier.beta == 3.5).all()
    depth = updated_parts(before, after, "inverse_depth")
    assert (depth.mu == 0.4).all() and (depth.sigma2 == 0.004).all()
    assert (depth.alpha == 7.0).all() and (depth.beta == 3.0).all()
    with pytest.raises(ValueError, match="inlier_ratio"):
        updated_parts(before, after, "beta")
    with pytest.raises(ValueError, match="parts"):
        PosteriorParams(parts="beta")
    assert PosteriorParams(parts="inlier_ratio").parts == "inlier_ratio"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_update_numerically_safe(dtype):
    # far tail (C1 underflows), near-certain Beta, tiny variances, huge tau2
    mu, s2, a, b, x, t2 = _t(
        [0.5, 0.5, 0.5, 0.5, 0.5], [1e-4, 1e-4, 1e-12, 1e-4, 1e-4], [10, 1e6, 10, 1e-3, 10],
        [10, 1e-3, 10, 1e6, 10], [50.0, 0.5, 0.5 + 1e-6, 0.5, 0.5], [1e-6, 1e-6, 1e-12, 1e-4, 1e12], dtype=dtype,
    )
    out = vogiatzis_update(mu, s2, a, b, x, t2, 2.0)
    for o in out:
        assert torch.isfinite(o).all()
    mu_n, s2_n, a_n, b_n = out
    assert (s2_n > 0).all() and (a_n > 0).all() and (b_n > 0).all()
    # the far-tail measurement is an outlier: μ, σ² unchanged, b -> b + 1
    assert mu_n[0, 0, 0].item() == pytest.approx(0.5)
    assert s2_n[0, 0, 0].item() == pytest.approx(1e-4, rel=1e-5)
    assert a_n[0, 0, 0].item() == pytest.approx(10.0, rel=1e-4)
    assert b_n[0, 0, 0].item() == pytest.approx(11.0, rel=1e-4)


# ---------------------------------------------------------------- one-pixel uncertainty
def _K(fx, fy, cx, cy, B=1, dtype=torch.float64):
    K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]], dtype=dtype)
    return K.expand(B, 3, 3).clone()


def _translation(t, B=1, dtype=torch.float64):
    T = torch.eye(4, dtype=dtype).expand(B, 4, 4).clone()
    T[:, :3, 3] = torch.tensor(t, dtype=dtype)
    return T


@pytest.mark.parametrize("baseline", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("tau_lambda", [1.0, 2.0])
def test_tau2_sideways_translation_fronto_parallel(baseline, tau_lambda):
    fx = 300.0
    B, H, W = 2, 12, 16
    gen = torch.Generator().manual_seed(4)
    mu = 0.2 + torch.rand(B, H, W, generator=gen, dtype=torch.float64)
    sigma = 0.05 * mu
    K = _K(fx, 280.0, W / 2, H / 2, B)
    T_f_kf = _translation([-baseline, 0.0, 0.0], B)  # the frame sits `baseline` to the right of the keyframe
    tau2 = tau2_one_pixel(mu, sigma, T_f_kf, K, tau_lambda_px=tau_lambda)
    expected = (1.0 / (fx * baseline)) ** 2 * tau_lambda**2  # δλ = fx·baseline·δρ
    torch.testing.assert_close(tau2, torch.full_like(tau2, expected), rtol=1e-9, atol=0)


def test_tau2_clamped_range_and_no_parallax():
    K = _K(200.0, 200.0, 8, 6)
    mu = torch.full((1, 12, 16), 0.05, dtype=torch.float64)
    sigma = torch.full_like(mu, 0.1)  # μ − 2σ < 0: the range is clamped at min_inv_depth
    lo, hi = search_range(mu, sigma, min_inv_depth=1e-3)
    assert torch.allclose(lo, torch.full_like(lo, 1e-3)) and torch.allclose(hi, torch.full_like(hi, 0.25))
    tau2 = tau2_one_pixel(mu, sigma, _translation([0.3, 0.0, 0.0]), K, min_inv_depth=1e-3)
    torch.testing.assert_close(tau2, torch.full_like(tau2, 1.0 / (200 * 0.3) ** 2))
    # pure rotation / no motion: no parallax -> huge τ²
    tau2_0 = tau2_one_pixel(mu, sigma, _translation([0.0, 0.0, 0.0]), K, tau2_max=1e8)
    assert (tau2_0 == 1e8).all()
    # a huge τ² barely moves μ
    state = DepthState(mu, sigma**2, torch.full_like(mu, 10.0), torch.full_like(mu, 10.0))
    out = update_posterior(state, mu + 0.05, tau2_0, torch.ones_like(mu, dtype=torch.bool), 2.0)
    assert (out.mu - mu).abs().max() < 1e-6


def test_backend_argument_selects_the_path():
    """backend= decides the path of update_posterior and tau2_one_pixel: a torch backend gives what the run with the
    kernels switched off gives (float32 CPU inputs, which the kernels would take)."""
    gen = torch.Generator().manual_seed(5)
    shape = (2, 12, 16)
    mu = 0.2 + torch.rand(shape, generator=gen)
    sigma = 0.05 * mu
    T = _translation([0.2, 0.05, -0.1], 2, torch.float32)
    K = _K(200.0, 190.0, 8, 6, 2, torch.float32)
    state = DepthState(mu, sigma**2, torch.full_like(mu, 8.0), torch.full_like(mu, 4.0))
    x = mu * (1 + 0.03 * torch.randn(shape, generator=gen))
    has = torch.rand(shape, generator=gen) > 0.3
    torch_backend = Backend("torch", "chosen by the test")
    tau2 = tau2_one_pixel(mu, sigma, T, K, backend=torch_backend)
    out = update_posterior(state, x, tau2, has, 2.0, backend=torch_backend)
    with native.disabled():
        tau2_ref = tau2_one_pixel(mu, sigma, T, K)
        ref = update_posterior(state, x, tau2_ref, has, 2.0)
    assert torch.equal(tau2, tau2_ref)
    for name in ("mu", "sigma2", "alpha", "beta"):
        assert torch.equal(getattr(out, name), getattr(ref, name)), name
