"""The fused C kernels (frontend_eval.native) against the torch code they replace on the CPU, and their build.

Each kernel is compared with the eager torch path of the same function, run with ``native.disabled()``, on a
real synthetic street pair (moving cars, simulated predictions, a perturbed pose): the torch path is the
reference (it is also what runs on GPUs). Float32 arithmetic in a different order gives differences of order
1e-6 relative; the tolerances below are a few times that.

The build (native/build.py) is checked in fresh cache folders, in subprocesses: the header is the one interface
(a definition that disagrees with it does not compile), every missing piece of the toolchain falls back to the
torch path with its reason in status(), and the cache keeps builds per host/CPU and configuration.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from frontend_eval import geometry as G
from frontend_eval import native
from frontend_eval.datasets import open_dataset
from frontend_eval.frontend import photometric as PH
from frontend_eval.frontend import pyramid as PY
from frontend_eval.frontend import tracking as TR
from frontend_eval.frontend.depth_filter import tau2_one_pixel
from frontend_eval.frontend.depth_search import discrete_depth_search, discrete_depth_search_reference
from frontend_eval.frontend.params import TrackingParams
from frontend_eval.native import build
from frontend_eval.predictors import make_predictor

synthetic = pytest.importorskip("frontend_eval.datasets.synthetic")
needs_kernels = pytest.mark.skipif(not native.available(), reason=f"native kernels: {native.status()}")
NATIVE_DIR = Path(build.__file__).parent


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """(I_f, I_kf, μ, W, K, T_f_kf ground truth) for frames 0 (keyframe) and 2 of a street sequence, B = 2
    (the second element with a skewed K and half of the depth invalid)."""
    out = tmp_path_factory.mktemp("street")
    synthetic.generate("street", out, frames=4, seed=5)
    ds = open_dataset(out)
    seq = ds.sequence(ds.sequence_names[0])
    pred = make_predictor("simulated", seq).predict(seq, [0])
    kf, f = seq[0], seq[2]
    I_kf = torch.from_numpy(kf.gray).float()
    I_f = torch.from_numpy(f.gray).float()
    mu = torch.as_tensor(pred.inv_depth[0]).float()
    Wm = torch.as_tensor(pred.inlier_prob[0]).float()
    K = torch.from_numpy(seq.K).float()
    T_f_kf = torch.from_numpy(np.linalg.inv(f.T_w_c) @ kf.T_w_c).float()
    K2 = K.clone()
    K2[0, 1] = 3.0  # skew
    mu2 = mu.clone()
    mu2[:, : mu.shape[1] // 2] = float("nan")
    return (torch.stack([I_f, I_f]), torch.stack([I_kf, I_kf]), torch.stack([mu, mu2]), torch.stack([Wm, Wm]),
            torch.stack([K, K2]), torch.stack([T_f_kf, T_f_kf]))


def _perturbed(T: torch.Tensor) -> np.ndarray:
    xi = torch.tensor([0.02, -0.01, 0.05, 0.002, -0.003, 0.001], dtype=torch.float64)
    return (G.se3_exp(xi[None]) @ T.double()).numpy()


def _run(code: str, tmp_path: Path, **env) -> list[str]:
    """Run ``code`` in a fresh interpreter with its own kernel cache (tmp_path/cache): -> its stdout lines."""
    full = {**os.environ, "FRONTEND_EVAL_CACHE": str(tmp_path / "cache"), **env}
    for k in [k for k, v in full.items() if v is None]:
        del full[k]
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=full,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()


@needs_kernels
def test_level_data_matches_torch(pair):
    I_f, I_kf, mu, Wm, K, _ = pair
    nat = PY.build_levels(I_f, I_kf, mu, K, Wm, 4)
    with native.disabled():
        ref = PY.build_levels(I_f, I_kf, mu, K, Wm, 4)
    for a, b in zip(nat, ref):
        assert torch.equal(a.depth_ok, b.depth_ok)
        torch.testing.assert_close(a.W, b.W, rtol=1e-6, atol=1e-7)
        torch.testing.assert_close(a.I_kf, b.I_kf, rtol=1e-6, atol=1e-7)
        torch.testing.assert_close(a.I_f_stack, b.I_f_stack, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(a.X, b.X, rtol=1e-5, atol=1e-6)
        assert torch.equal(a.cam, b.cam)


@needs_kernels
@pytest.mark.parametrize("level", [0, 1, 3])
def test_track_level_matches_torch(pair, level):
    """fe_track_level's sums (|V|, Σ W huber(r), Σ W|r| and Σ W/max(|r|,δ) j jᵀ, as kernels.h documents them)
    against the torch warp, residual sums, abs error and IRLS normal equations of one level."""
    I_f, I_kf, mu, Wm, K, T = pair
    params = TrackingParams()
    delta, w = params.huber_delta, params.w_affine
    with native.disabled():
        lv = PY.build_levels(I_f, I_kf, mu, K, Wm, 4)[level]
    T_np, ab = _perturbed(T), np.array([[1.05, 0.02], [0.97, -0.01]])
    wp = PH.warp_residuals(lv, torch.from_numpy(T_np).float(), torch.from_numpy(ab).float(), params.min_z)
    sums = PH.residual_sums(wp, lv, delta)
    H_ref, g_ref = PH.normal_equations(lv, wp, sums[:, 0], ab, delta, w)
    abs_ref = PH.abs_error(wp, lv.W).double().numpy()

    out = native.track_level(lv.X, lv.I_kf, lv.W, lv.ok_f, lv.I_f_stack, lv.cam.numpy(), T_np, ab, params.min_z,
                             delta, True)
    n_valid = out[:, 45]
    assert n_valid.min() > 100
    np.testing.assert_array_equal(n_valid, sums[:, 0])  # the same pixels are in V
    np.testing.assert_allclose(out[:, 46], sums[:, 1], rtol=2e-5)
    np.testing.assert_allclose(out[:, 47] / n_valid, abs_ref, rtol=2e-5)
    np.testing.assert_array_equal(out[:, 48], sums[:, 2])  # |D|
    assert (out[:, 48] > n_valid).all()  # some pixels left the view
    np.testing.assert_allclose(out[:, 49], sums[:, 3], rtol=2e-5)  # Σ_{D∖V} W
    A = native.symmetric_9x9(out[:, :45]) * (delta / n_valid)[:, None, None]  # Ω = W δ / max(|r|, δ)
    H_n, g_n = A[:, :8, :8], A[:, :8, 8]
    H_n[:, 6, 6] += 2 * w
    H_n[:, 7, 7] += 2 * w
    g_n[:, 6] += 2 * w * (ab[:, 0] - 1)
    g_n[:, 7] += 2 * w * ab[:, 1]
    scale = np.abs(H_ref).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(H_n / scale, H_ref / scale, atol=2e-5)
    np.testing.assert_allclose(g_n, g_ref, atol=2e-5 * np.abs(g_ref).max())


@needs_kernels
def test_track_level_is_independent_of_threads_and_skips_inactive(pair):
    I_f, I_kf, mu, Wm, K, T = pair
    lv = PY.build_levels(I_f, I_kf, mu, K, Wm, 4)[0]
    args = (lv.X, lv.I_kf, lv.W, lv.ok_f, lv.I_f_stack, lv.cam.numpy(), _perturbed(T), np.array([[1.0, 0.0]] * 2),
            1e-3, 9 / 255, True)
    one = native.track_level(*args, min_pixels_per_thread=10**9)
    two = native.track_level(*args, min_pixels_per_thread=1)
    np.testing.assert_array_equal(one, two)
    part = native.track_level(*args, active=np.array([False, True]))
    np.testing.assert_array_equal(part[0], 0.0)
    np.testing.assert_array_equal(part[1], one[1])


@needs_kernels
@pytest.mark.parametrize("solver,multistart", [("gn", False), ("lm", False), ("gn", True)])
def test_track_matches_torch(pair, solver, multistart):
    """The whole coarse-to-fine alignment (fe_pyramid + fe_align, the controller in C, against the torch levels
    and the Python controller): the same pose (to 1e-4 m / rad), a, b, |V|, status and about the same iterations;
    with extra starts, the same start is chosen (a far one that must lose, and one near the truth)."""
    I_f, I_kf, mu, Wm, K, T = pair
    params = TrackingParams(solver=solver)
    init = torch.from_numpy(_perturbed(T)).float()
    guesses = None
    if multistart:
        far = init.clone()
        far[:, 2, 3] += 3.0
        guesses = torch.stack([far, T.float()])
    nat = TR.track(I_f, I_kf, mu, K, Wm, T_f_kf_init=init, params=params, extra_guesses=guesses)
    with native.disabled():
        ref = TR.track(I_f, I_kf, mu, K, Wm, T_f_kf_init=init, params=params, extra_guesses=guesses)
    assert not ref.failed.any() and not nat.failed.any()
    assert (nat.iterations - ref.iterations).abs().max() <= 2 + 0.1 * ref.iterations.max()
    torch.testing.assert_close(nat.T_f_kf, ref.T_f_kf, atol=1e-4, rtol=0)
    torch.testing.assert_close(nat.a, ref.a, atol=1e-4, rtol=0)
    torch.testing.assert_close(nat.b, ref.b, atol=1e-4, rtol=0)
    assert (nat.n_valid - ref.n_valid).abs().max() <= 0.001 * ref.n_valid.min()
    torch.testing.assert_close(nat.cost, ref.cost, rtol=1e-3, atol=0)
    # the health signal from fe_align's final sums against photometric.normal_equations at the torch estimate
    torch.testing.assert_close(nat.translation_condition, ref.translation_condition, rtol=2e-2, atol=0)
    # and it recovers the true pose as well as the torch path does
    err = lambda r: (r.T_f_kf[:, :3, 3] - T[:, :3, 3]).norm(dim=-1)  # noqa: E731
    assert (err(nat) - err(ref)).abs().max() < 1e-4


@needs_kernels
def test_align_is_independent_of_threads(pair):
    """fe_align shares the elements out over the threads: each element's numbers are bit-identical either way."""
    I_f, I_kf, mu, Wm, K, T = pair
    params = TrackingParams()
    levels, _ = native.pyramid(I_f, I_kf, mu, Wm, PY.pyramid_cameras(K, 4))
    Ts = np.stack([_perturbed(T), _perturbed(T)])
    Ts[1, :, 2, 3] += 0.5
    args = ([(lv.X, lv.I_kf, lv.W, lv.ok, lv.I_stack, lv.cam) for lv in levels], Ts, np.ones((2, 2, 2)) * [1, 0],
            np.ones((2, 2), bool), (10, 15, 20, 20), 1, False, params.min_z, params.huber_delta, params.w_affine,
            params.lm_lambda0, params.step_tol, params.rel_cost_tol)
    one = native.align(*args, min_pixels_per_thread=10**9)
    two = native.align(*args, min_pixels_per_thread=1)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    assert np.all(one[3] > 0) and np.isfinite(one[0]).all()


@needs_kernels
def test_pyramid_statistics_match_torch(pair):
    """fe_pyramid's per-element usable-pixel count, median depth (torch.nanmedian's lower median) and frame std."""
    I_f, I_kf, mu, Wm, K, _ = pair
    mu = mu.clone()
    mu[0, 0, :9] = 0.0  # not usable: <= 0
    mu[0, 1, :5] = -1.0
    _, stats = native.pyramid(I_f, I_kf, mu, Wm, PY.pyramid_cameras(K, 4))
    ok = PY.valid_inverse_depth(mu)
    np.testing.assert_array_equal(stats[:, 0], ok.sum((1, 2)).numpy())
    np.testing.assert_array_equal(stats[:, 1], PY.median_depth(mu, ok).double().numpy())
    np.testing.assert_allclose(stats[:, 2], I_f.reshape(2, -1).double().std(1).numpy(), rtol=1e-9)


@needs_kernels
@pytest.mark.parametrize("zero_mean", [True, False])
def test_depth_search_matches_torch(pair, zero_mean):
    I_f, I_kf, mu, _, K, T = pair
    mu = torch.nan_to_num(mu, nan=0.1)
    sigma = 0.2 * mu
    kw = dict(a=torch.tensor([1.02, 0.98]), b=torch.tensor([0.01, -0.02]), zero_mean=zero_mean,
              ncc_threshold=0.5 if zero_mean else 0.95, require_full_range=True)
    nat = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, **kw)
    with native.disabled():
        ref = discrete_depth_search(I_kf, I_f, mu, sigma, T, K, **kw)
    agree = (nat.has_measurement == ref.has_measurement).float().mean()
    assert agree > 0.999
    both = nat.has_measurement & ref.has_measurement
    assert both.sum() > 1000
    same = torch.isclose(nat.measurement, ref.measurement, rtol=1e-5) | ~both
    assert same.float().mean() > 0.999  # the rest are near-ties between two candidates
    # the winning scores where both measured, against the float64 reference implementation: the native pass is as
    # close to it as the torch float32 path (where the current patch is nearly flat, its variance Σw² − (Σw)²/9 is
    # float32 cancellation noise in either path)
    r64 = discrete_depth_search_reference(I_kf.double(), I_f.double(), mu.double(), sigma.double(), T.double(),
                                          K.double(), n_samples=8, **kw)
    err_nat = (nat.best_ncc.double() - r64.best_ncc)[both].abs()
    err_ref = (ref.best_ncc.double() - r64.best_ncc)[both].abs()
    for q in (0.5, 0.9, 0.99):
        assert torch.quantile(err_nat, q) <= 1.5 * torch.quantile(err_ref, q) + 1e-6, q
    assert torch.quantile(err_nat, 0.5) < 1e-5
    assert torch.equal(torch.isfinite(nat.best_ncc), torch.isfinite(ref.best_ncc))
    # τ² of the measurements (tau2_of in kernels.c, from the rays in pixels) against tau2_one_pixel's torch path
    # (float32 noise near the epipole, see test_tau2_matches_torch)
    with native.disabled():
        t2_ref = tau2_one_pixel(mu, sigma, T, K)
    rel = ((nat.tau2.double() - t2_ref.double()) / t2_ref.double()).abs().flatten()
    assert torch.quantile(rel, 0.5) < 1e-6 and torch.quantile(rel, 0.99) < 1e-4


def test_disabled_by_environment():
    code = "from frontend_eval import native; print(native.available(), native.status())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "FRONTEND_EVAL_NATIVE": "0"}).stdout
    assert out.split() == ["False", "disabled"]


def test_params_dataclass_unchanged_by_native():
    """The native path is an implementation detail: no tracking parameter selects it."""
    import dataclasses

    names = {f.name for f in dataclasses.fields(TrackingParams)}
    assert not any("native" in n for n in names)


@needs_kernels
def test_tau2_matches_torch(pair):
    _, _, mu, _, K, T = pair
    mu = torch.nan_to_num(mu, nan=0.1)
    mu[0, :4] = 1e-4  # far: clamped ranges; and some points behind the current camera after a turn
    T2 = T.clone()
    T2[1] = torch.from_numpy(_perturbed(T[1:2])[0]).float()
    T2[1, :3, 3] += torch.tensor([0.0, 0.0, -40.0])
    sigma = 0.2 * mu
    nat = tau2_one_pixel(mu, sigma, T2, K)
    with native.disabled():
        ref = tau2_one_pixel(mu, sigma, T2, K)
        r64 = tau2_one_pixel(mu.double(), sigma.double(), T2.double(), K.double())
    assert torch.equal(nat == 1e8, ref == 1e8)  # the same pixels without a usable parallax
    assert (ref == 1e8).any() and (ref < 1e8).float().mean() > 0.5
    # near the epipole δλ is a difference of nearly equal projections: float32 noise in both paths, so both are
    # held to the float64 computation
    err_nat = ((nat.double() - r64) / r64).abs()
    err_ref = ((ref.double() - r64) / r64).abs()
    for q in (0.5, 0.99, 0.9999):
        assert torch.quantile(err_nat.flatten(), q) <= 2 * torch.quantile(err_ref.flatten(), q) + 1e-6, q
    assert torch.quantile(err_nat.flatten(), 0.99) < 1e-4


@needs_kernels
def test_depth_search_threads_give_the_same_result(pair):
    """Split over elements (B >= threads) or over candidates (a single stream): bit-identical to one thread."""
    from frontend_eval.frontend.depth_search import _grid_normaliser, _ray_maps

    I_f, I_kf, mu, _, K, T = pair
    mu = torch.nan_to_num(mu, nan=0.1)
    H, W = mu.shape[1:]
    Mg, ktg = _ray_maps(T, K, _grid_normaliser(H, W))
    Mp, ktp = _ray_maps(T, K)
    ab = np.array([[1.02, 0.01], [0.98, -0.02]])
    for B in (1, 2):
        args = (I_kf[:B], I_f[:B], mu[:B], 0.2 * mu[:B], ab[:B], Mg[:B], ktg[:B], Mp[:B], ktp[:B], 8, True, True,
                1e-3, 2.0, 0.5, 0.01, 9e-8, 9 - 1e-4, 1.0, 1e-6, 1e8)
        one = native.depth_search(*args, min_pixels_per_thread=10**12)
        two = native.depth_search(*args, min_pixels_per_thread=1)
        assert one[1].sum() > 1000  # measurements were made
        for x, y in zip(one, two):
            assert torch.equal(x.nan_to_num(-7.0), y.nan_to_num(-7.0))


@needs_kernels
@pytest.mark.parametrize("penalty,with_failed", [(False, False), (True, True), (True, False)])
def test_posterior_matches_torch(penalty, with_failed):
    """fe_posterior against update_posterior's torch path, on states and measurements that cover the mixture's
    range: inliers near μ, outliers far in the Gaussian's tail (C1 underflows), vague and sharp priors, and
    measurements that do not count (NaN x, τ² <= 0, has False)."""
    from frontend_eval.frontend.depth_filter import update_posterior
    from frontend_eval.frontend.keyframe_prior import DepthState

    g = torch.Generator().manual_seed(3)
    shape = (2, 40, 50)
    mu = 0.05 + torch.rand(shape, generator=g)
    sigma2 = (mu * (0.01 + 0.3 * torch.rand(shape, generator=g))) ** 2
    a = 0.2 + 20 * torch.rand(shape, generator=g)
    b = 0.2 + 20 * torch.rand(shape, generator=g)
    far = torch.rand(shape, generator=g) < 0.3
    x = torch.where(far, mu + 1.5 * torch.rand(shape, generator=g), mu * (1 + 0.05 * torch.randn(shape, generator=g)))
    tau2 = (mu * 0.02 * (0.1 + torch.rand(shape, generator=g))) ** 2
    x[0, 0, :5] = float("nan")
    tau2[0, 1, :5] = 0.0
    has = torch.rand(shape, generator=g) < 0.8
    failed = (torch.rand(shape, generator=g) < 0.5) if with_failed else None
    state = DepthState(mu, sigma2, a, b)
    kw = dict(z_range=2.0, failed_match=failed, svo_failed_match_penalty=penalty, min_sigma2=1e-12)
    nat = update_posterior(state, x, tau2, has, **kw)
    with native.disabled():
        ref = update_posterior(state, x, tau2, has, **kw)
    for name in ("mu", "sigma2", "alpha", "beta"):
        torch.testing.assert_close(getattr(nat, name), getattr(ref, name), rtol=2e-5, atol=1e-7, msg=name)
    assert (ref.alpha < a - 0.5).any() and (ref.alpha > a + 0.5).any()  # both kinds of measurement occurred


@needs_kernels
def test_pipeline_is_independent_of_threads(tmp_path):
    """Determinism across machines: a batch of snippets through the whole front-end (native kernels) gives
    bit-identical poses and keyframe maps with 1 and 2 threads."""
    from frontend_eval.frontend.pipeline import run_snippets
    from frontend_eval.frontend.settings import get_setting

    synthetic.generate("street", tmp_path, frames=8, seed=2)
    ds = open_dataset(tmp_path)
    seq = ds.sequence(ds.sequence_names[0])
    pred = make_predictor("simulated", seq)
    wins = [np.arange(0, 5), np.arange(3, 8)]
    before = torch.get_num_threads()
    try:
        runs = []
        for n in (1, 2):
            torch.set_num_threads(n)
            runs.append(run_snippets(seq, wins, pred, get_setting("full"), keep_maps=True))
    finally:
        torch.set_num_threads(before)
    for x, y in zip(*runs):
        assert np.isfinite(x.T_c0_c).all()
        np.testing.assert_array_equal(x.T_c0_c, y.T_c0_c)
        np.testing.assert_array_equal(x.keyframes[0].mu, y.keyframes[0].mu)
        np.testing.assert_array_equal(x.keyframes[0].inlier_prob, y.keyframes[0].inlier_prob)


@needs_kernels
def test_argmax_classes_matches_torch():
    """Keyframe labels: the first class of highest probability, ties included (as torch's max(0).indices)."""
    g = torch.Generator().manual_seed(1)
    p = torch.rand(19, 40, 50, generator=g)
    p[:, :5] = 0.25  # ties between all classes: class 0
    p[3, 5:8] = p[7, 5:8] = 2.0  # a tie between 3 and 7: class 3
    ref = p.max(0).indices.to(torch.uint8).numpy()
    out = native.argmax_classes(p)
    np.testing.assert_array_equal(out, ref)
    assert (out[:5] == 0).all() and (out[5:8] == 3).all()


def _sweep_neighbour(seed: int):
    """A reference image, a neighbour and its pose for the plane sweep (a translation with a small rotation)."""
    g = torch.Generator().manual_seed(seed)
    H, W = 48, 80
    ref, img = torch.rand(H, W, generator=g), torch.rand(H, W, generator=g)
    img[:, :10] = 0.0  # a black band: zeros in the window sums
    K = torch.tensor([[70.0, 0, 40], [0, 70.0, 24], [0, 0, 1]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    c, s_ = np.cos(0.03), np.sin(0.03)
    T[:3, :3] = torch.tensor([[c, 0, s_], [0, 1, 0], [-s_, 0, c]], dtype=torch.float64)
    T[:3, 3] = torch.tensor([0.4, -0.1, -0.9], dtype=torch.float64)
    return ref, img, K, T


@needs_kernels
def test_sweep_grid_matches_warp_to_reference():
    """fe_sweep_grid's sampling grid gives warp_to_reference's samples and inside mask to the bit, planes from
    behind the camera (negative inverse depth) to near."""
    from frontend_eval.mvs import plane_sweep as PS

    _, img, K, T = _sweep_neighbour(0)
    H, W = img.shape
    planes = torch.linspace(-0.2, 1.5, 24, dtype=torch.float64)
    warped, inside, _ = PS.warp_to_reference(img, K, T, planes)
    Ap, b = PS._source_rays(K, T, H, W, img.device)
    grid, inside_n = native.sweep_grid(Ap, b, planes.float(), H, W)
    src = img[None, None].expand(len(planes), 1, H, W)
    warped_n = torch.nn.functional.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    assert 0.05 < inside.mean() < 0.95  # some of each
    assert torch.equal(inside_n, inside) and torch.equal(warped_n, warped)
    assert (grid[inside_n[:, 0] == 0] == 2.0).all()


@needs_kernels
@pytest.mark.parametrize("seed", [0, 1])
def test_sweep_scores_match_torch_and_do_not_depend_on_threads(seed):
    """fe_sweep_scores adds plane_sweep.zncc where box_mean(inside) > 0.999, and 1 to the counts there, exactly as
    the torch loop body does (to the bit), with one thread or several; it adds to what the sums held."""
    from frontend_eval.mvs import plane_sweep as PS

    ref, img, K, T = _sweep_neighbour(seed)
    H, W = img.shape
    planes = torch.linspace(0.002, 0.9, 16, dtype=torch.float64)
    warped, inside, _ = PS.warp_to_reference(img, K, T, planes)
    r = ref[None, None]
    rm = PS.box_mean(r, 7)
    rv = (PS.box_mean(r * r, 7) - rm ** 2).clamp_min(0)
    score = PS.zncc(r, rm, rv, warped, 7)[:, 0]
    ok = PS.box_mean(inside, 7)[:, 0] > 0.999
    start = torch.rand(16, H, W, generator=torch.Generator().manual_seed(9))
    want_sums = start + torch.where(ok, score, torch.zeros_like(score))
    want_counts = start + ok
    for per_thread in (10 ** 9, 1024):
        sums, counts = start.clone(), start.clone()
        native.sweep_scores(ref, rm[0, 0], rv[0, 0], warped, inside, PS._box_count(H, W, 7), 7, 1e-8, sums, counts,
                            min_pixels_per_thread=per_thread)
        assert torch.equal(sums, want_sums) and torch.equal(counts, want_counts)
    assert 0.05 < ok.float().mean() < 0.95
    with pytest.raises(ValueError, match="contiguous float32"):
        native.sweep_scores(ref, rm[0, 0], rv[0, 0], warped, inside, PS._box_count(H, W, 7), 7, 1e-8,
                            sums.transpose(1, 2), counts)
    with pytest.raises(ValueError, match=r"sums and counts \(D, H, W\)"):  # never a buffer too small for C
        native.sweep_scores(ref, rm[0, 0], rv[0, 0], warped, inside, PS._box_count(H, W, 7), 7, 1e-8, sums[:8],
                            counts[:8])


@needs_kernels
def test_plane_sweep_matches_torch_on_a_street(tmp_path):
    """The whole plane sweep of a rendered street frame (4 neighbours, 128 planes) gives the same maps to the bit
    with the kernels as with the torch loop (native.disabled())."""
    from frontend_eval.mvs.plane_sweep import sweep

    synthetic.generate("street", tmp_path, frames=5, seed=3, height=128, width=416)
    ds = open_dataset(tmp_path, size=(128, 416))
    seq = ds.sequence(ds.sequence_names[0])
    poses = [torch.from_numpy(np.linalg.inv(seq.poses[n]) @ seq.poses[2]) for n in (0, 1, 3, 4)]
    step = float(np.median([np.linalg.norm(poses[i][:3, 3]) for i in (1, 2)]))
    for T in poses:
        T[:3, 3] /= step
    args = (torch.from_numpy(seq.gray(2)), [torch.from_numpy(seq.gray(n)) for n in (0, 1, 3, 4)],
            torch.from_numpy(np.asarray(seq.K, np.float64)), poses, ([0, 1], [2, 3]))
    fast = sweep(*args)
    with native.disabled():
        ref = sweep(*args)
    assert fast.confident.float().mean() > 0.15
    for name in ("inv_depth", "confident", "score", "halves_disagree"):
        assert torch.equal(getattr(fast, name), getattr(ref, name)), name


# ---- the build: one interface, the fallbacks, the cache ------------------------------------------------------

_TRACK_TINY = """
import torch
from frontend_eval import native
from frontend_eval.frontend.backend import select_backend
from frontend_eval.frontend.tracking import track
I = torch.rand(1, 32, 48)
K = torch.tensor([[[40., 0, 24], [0, 40, 16], [0, 0, 1]]])
r = track(I, I, torch.full((1, 32, 48), 0.2), K)
print(native.available())
print(native.status())
print(select_backend("cpu").name, tuple(r.T_f_kf.shape))
"""


def test_header_declares_every_kernel_once():
    """kernels.h's cdef part holds only what cffi parses (no preprocessor line), and declares exactly the kernels
    that kernels.c defines (and, when loaded, that the cffi module exposes)."""
    header = (NATIVE_DIR / "kernels.h").read_text()
    cdef = build.cdef_text(header)
    assert not [ln for ln in cdef.splitlines() if ln.strip().startswith("#")]
    declared = re.findall(r"^int (fe_\w+)\(", cdef, re.MULTILINE)
    defined = re.findall(r"^int (fe_\w+)\(", (NATIVE_DIR / "kernels.c").read_text(), re.MULTILINE)
    assert len(declared) == len(set(declared)) == 9
    assert sorted(declared) == sorted(defined)
    if native.available():
        assert sorted(n for n in dir(native.lib()) if n.startswith("fe_")) == sorted(declared)


@needs_kernels
def test_a_definition_that_disagrees_with_the_header_does_not_build(tmp_path):
    """The compiler checks kernels.c against kernels.h: one parameter type changed in a copy of kernels.c is a
    build error, so the kernels are unavailable (status names the conflict) and tracking runs on the torch path."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "kernels.h").write_text((NATIVE_DIR / "kernels.h").read_text())
    c = (NATIVE_DIR / "kernels.c").read_text()
    defn = "int fe_tau2(int B, int H, int W, const float *lo, const float *hi, const float *P, const float *kt,"
    assert c.count(defn) == 1
    (src / "kernels.c").write_text(c.replace(defn, defn.replace("const float *kt", "const double *kt")))
    code = f"from frontend_eval.native import build; build.SOURCE_DIR = build.Path({str(src)!r})\n" + _TRACK_TINY
    lines = _run(code, tmp_path)
    assert lines[0] == "False"
    assert lines[1].startswith("unavailable: ") and "failed" in lines[1] and "conflicting types" in lines[1], lines
    assert "fe_tau2" in lines[1] and "kernels.c" in lines[1]
    assert lines[2] == "torch (1, 4, 4)"  # the torch path ran


@pytest.mark.parametrize("missing", ["compiler", "cffi", "python_headers"])
def test_a_missing_toolchain_falls_back_to_torch(tmp_path, missing):
    """No C compiler ($CC pointing nowhere and no cc/gcc/clang on PATH), no cffi, or no Python.h: the kernels are
    unavailable with that reason, and the front-end runs on the torch path."""
    env, pre = {}, ""
    if missing == "compiler":
        (tmp_path / "empty_bin").mkdir()
        env = {"CC": str(tmp_path / "no-such-cc"), "PATH": str(tmp_path / "empty_bin")}
    elif missing == "cffi":
        pre = "import sys; sys.modules['cffi'] = None\n"  # import cffi raises ImportError
    else:
        pre = ("import sysconfig; _p = sysconfig.get_paths; "
               "sysconfig.get_paths = lambda *a, **k: {**_p(*a, **k), 'include': '/nonexistent', "
               "'platinclude': '/nonexistent'}\n")
    lines = _run(pre + _TRACK_TINY, tmp_path, **env)
    expected = {"compiler": "unavailable: no C compiler found (tried $CC, cc, gcc, clang)",
                "cffi": "unavailable: cffi is not installed",
                "python_headers": "unavailable: no Python headers (Python.h not in /nonexistent"}[missing]
    assert lines[0] == "False"
    assert lines[1].startswith(expected), lines
    assert lines[2] == "torch (1, 4, 4)"
    assert not list((tmp_path / "cache").rglob("*.so"))  # nothing half-built left behind


@needs_kernels
def test_cache_is_per_host_and_flags_and_safe_for_concurrent_first_use(tmp_path):
    """Two first uses at once, with per-CPU flags from $FRONTEND_EVAL_NATIVE_FLAGS: both load the kernels, the
    flags reach the build (status) and its cache key; the build of another host survives, a stale build of this
    host's configuration (older sources) is removed, and no temporary file is left."""
    flag = "-DFRONTEND_EVAL_TEST_FLAG=1"
    code = """
    import json
    from frontend_eval import native
    from frontend_eval.native import build
    print(json.dumps([native.available(), native.status(), build.plan().config, build.plan().path.name]))
    """
    env = {**os.environ, "FRONTEND_EVAL_CACHE": str(tmp_path / "cache"), "FRONTEND_EVAL_NATIVE_FLAGS": flag}
    plain = _run("from frontend_eval.native import build; print(build.plan().config)", tmp_path,
                 FRONTEND_EVAL_NATIVE_FLAGS=None)[0]
    config = _run("from frontend_eval.native import build; print(build.plan().config)", tmp_path,
                  FRONTEND_EVAL_NATIVE_FLAGS=flag)[0]
    assert config != plain  # the flags are part of the key
    cache = tmp_path / "cache" / "native"
    cache.mkdir(parents=True)
    suffix = build.plan().path.name.split(".", 1)[1]
    other_host = cache / f"fe_kernels_{'0' * 16}_{'1' * 16}.{suffix}"
    stale = cache / f"fe_kernels_{config}_{'2' * 16}.{suffix}"
    plain_build = cache / f"fe_kernels_{plain}_{'3' * 16}.{suffix}"  # this host without the flags: kept
    for f in (other_host, stale, plain_build):
        f.write_bytes(b"a build")
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    import json

    results = []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        results.append(json.loads(out))
    for ok, status, cfg, name in results:
        assert ok and status.startswith("loaded (") and flag in status, status
        assert cfg == config and name.startswith(f"fe_kernels_{config}_") and name in status
    assert other_host.exists() and plain_build.exists() and not stale.exists()
    assert sorted(p.name for p in cache.iterdir()) == sorted([other_host.name, plain_build.name, results[0][3]])
