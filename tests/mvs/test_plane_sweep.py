"""The plane sweep's pieces against hand-derived values (the plane-induced warp, ZNCC), and the sweep against known
depth: a textured plane at a known inverse depth, and a rendered synthetic street's depth ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend_eval.datasets import open_dataset, synthetic
from frontend_eval.mvs.plane_sweep import PlaneSweepParams, box_mean, fill, sweep, warp_to_reference, zncc

K = torch.tensor([[200.0, 0, 100], [0, 200.0, 40], [0, 0, 1]], dtype=torch.float64)


def _pose(t) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth random texture in [0, 1] (sums of a few random sinusoids), as a function so it can be shifted."""
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(0.05, 0.6, (12, 2)) * rng.choice([-1, 1], (12, 2))
    phases = rng.uniform(0, 2 * np.pi, 12)

    def at(u, v):
        return 0.5 + 0.04 * sum(np.sin(f[0] * u + f[1] * v + p) for f, p in zip(freqs, phases))

    return at


def test_the_plane_warp_moves_a_pixel_by_the_disparity_of_its_inverse_depth():
    """Pure sideways translation t_x: u_src = u + fx t_x rho, v unchanged (Hartley & Zisserman eq. 13.2 with R = I)."""
    img = torch.zeros(80, 200)
    rho = torch.tensor([0.0, 0.1, 0.25], dtype=torch.float64)
    _, inside, uv = warp_to_reference(img, K, _pose([0.5, 0, 0]), rho)
    v, u = torch.meshgrid(torch.arange(80.0), torch.arange(200.0), indexing="ij")
    for k, r in enumerate(rho):
        assert torch.allclose(uv[k, ..., 0], u + 200 * 0.5 * float(r), atol=1e-4)
        assert torch.allclose(uv[k, ..., 1], v, atol=1e-4)
    assert bool(inside[2, 0, 0, 0]) and not bool(inside[2, 0, 0, -1])  # 25 px right of the last column: outside


def test_the_box_mean_averages_over_the_part_of_the_window_inside_the_image():
    """A 7x7 box: at the corner it is the mean of the 4x4 block there, in the interior of the full 7x7 block, next to
    an edge of the 7x4 part inside; the OpenCV path (CPU float32) and torch's avg_pool2d path (float64) agree with a
    loop over each pixel's window."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (2, 1, 10, 12))
    want = np.empty_like(x)
    for i in range(10):
        for j in range(12):
            want[:, 0, i, j] = x[:, 0, max(i - 3, 0):i + 4, max(j - 3, 0):j + 4].mean(axis=(1, 2))
    assert want[0, 0, 0, 0] == pytest.approx(x[0, 0, :4, :4].mean())
    assert want[0, 0, 5, 0] == pytest.approx(x[0, 0, 2:9, :4].mean())
    for t in (torch.from_numpy(x.astype(np.float32)), torch.from_numpy(x)):
        got = box_mean(t, 7).double().numpy()
        assert np.allclose(got, want, atol=1e-6), t.dtype


def test_zncc_is_one_under_gain_and_offset_minus_one_under_negation_and_matches_numpy():
    rng = np.random.default_rng(1)
    ref = torch.from_numpy(rng.uniform(0, 1, (1, 1, 20, 24)).astype(np.float32))
    m = box_mean(ref, 5)
    var = (box_mean(ref * ref, 5) - m * m).clamp_min(0)
    other = torch.from_numpy(rng.uniform(0, 1, (1, 1, 20, 24)).astype(np.float32))
    got = zncc(ref, m, var, torch.cat([0.5 * ref + 0.2, 1 - ref, other]), 5)
    assert torch.allclose(got[0, 0, 2:-2, 2:-2], torch.ones(16, 20), atol=1e-3)
    assert torch.allclose(got[1, 0, 2:-2, 2:-2], -torch.ones(16, 20), atol=1e-3)
    a, b = ref[0, 0, 8:13, 10:15].double().numpy(), other[0, 0, 8:13, 10:15].double().numpy()
    want = ((a - a.mean()) * (b - b.mean())).mean() / (a.std() * b.std())
    assert float(got[2, 0, 10, 12]) == pytest.approx(want, abs=1e-4)


def test_a_textured_plane_comes_back_at_its_inverse_depth():
    """A fronto-parallel plane at rho = 0.2137 (between planes) seen from x = -1, -0.5, +0.5, +1: the shifted
    textures; on the confident pixels the sweep picks the nearest plane (within half a spacing everywhere) and the
    parabola refines it to a median error below a tenth of a spacing."""
    H, W, rho = 80, 200, 0.2137
    tex = _texture(H, W)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ref = torch.from_numpy(tex(u, v).astype(np.float32))
    xs = [-1.0, -0.5, 0.5, 1.0]
    # the reference camera's point seen from a camera at x = c is at u - fx c rho there: X_src = X_ref - c
    srcs = [torch.from_numpy(tex(u + 200 * c * rho, v).astype(np.float32)) for c in xs]
    poses = [_pose([-c, 0, 0]) for c in xs]
    p = PlaneSweepParams(planes=64, min_inv_depth=0.01, max_inv_depth=0.5)
    out = sweep(ref, srcs, K, poses, ([0, 1], [2, 3]), p)
    spacing = (0.5 - 0.01) / 63
    conf = out.confident
    assert float(conf.float().mean()) > 0.5
    err = (out.inv_depth[conf] - rho).abs()
    assert float(err.max()) < 0.5 * spacing
    assert float(err.median()) < 0.1 * spacing
    assert float(out.score[conf].min()) >= p.min_zncc


def test_a_neighbour_in_neither_half_counts_in_the_mean_score():
    """Three neighbours, the halves [0] and [1]: the third (in neither) still enters the mean over all neighbours.
    The score is, where every neighbour sees every plane's window, the best over the planes of the three
    neighbours' mean ZNCC, each computed here plane by plane with warp_to_reference and zncc; with halves [0] and
    [1, 2] (the same mean) it is the same, and without the third neighbour it differs."""
    H, W, rho = 60, 160, 0.2
    tex = _texture(H, W, seed=4)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ref = torch.from_numpy(tex(u, v).astype(np.float32))
    xs = [-0.5, 0.5, 0.25]
    srcs = [torch.from_numpy((tex(u + 200 * c * rho, v) + 0.02 * tex(3 * u, 2 * v + c)).astype(np.float32))
            for c in xs]
    poses = [_pose([-c, 0, 0]) for c in xs]
    p = PlaneSweepParams(planes=32, min_inv_depth=0.01, max_inv_depth=0.5)
    rest = sweep(ref, srcs, K, poses, ([0], [1]), p)
    halves = sweep(ref, srcs, K, poses, ([0], [1, 2]), p)
    two = sweep(ref, srcs[:2], K, poses[:2], ([0], [1]), p)
    r = ref[None, None]
    m = box_mean(r, p.window)
    var = (box_mean(r * r, p.window) - m * m).clamp_min(0)
    scores, seen = [], torch.ones(H, W, dtype=torch.bool)
    for img, T in zip(srcs, poses):
        warped, inside, _ = warp_to_reference(img, K, T, p.inv_depths())
        scores.append(zncc(r, m, var, warped, p.window)[:, 0])
        seen &= (box_mean(inside, p.window)[:, 0] > 0.999).all(0)
    want = (sum(scores) / 3).amax(0)
    assert float(seen.float().mean()) > 0.3
    assert torch.allclose(rest.score[seen], want[seen], atol=1e-5)
    assert torch.allclose(rest.score, halves.score, atol=1e-6)
    assert float((rest.score - two.score).abs()[seen].max()) > 1e-3


def test_a_flat_image_has_no_confident_pixel_and_fill_refuses_it():
    flat = torch.full((40, 60), 0.5)
    out = sweep(flat, [flat, flat], K, [_pose([-1, 0, 0]), _pose([1, 0, 0])], ([0], [1]),
                PlaneSweepParams(planes=16))
    assert not bool(out.confident.any())
    with pytest.raises(ValueError, match="no confident pixel"):
        fill(out.inv_depth.numpy(), out.confident.numpy())


def test_bad_sweep_input_is_refused():
    img = torch.rand(30, 40)
    T = _pose([1, 0, 0])
    with pytest.raises(ValueError, match="one size"):
        sweep(img, [img, torch.rand(30, 41)], K, [T, T], ([0], [1]))
    with pytest.raises(ValueError, match="at least 2 neighbours"):
        sweep(img, [img], K, [T], ([0], [0]))
    with pytest.raises(ValueError, match="disjoint"):
        sweep(img, [img, img], K, [T, T], ([0], [0]))
    for bad in (dict(planes=4), dict(window=4), dict(min_inv_depth=0.5, max_inv_depth=0.1), dict(min_zncc=2.0)):
        with pytest.raises(ValueError, match="plane sweep"):
            PlaneSweepParams(**bad)


def test_fill_keeps_the_confident_values_and_interpolates_a_ramp():
    """Inverse depth a linear ramp, confident on a sparse random quarter: kept exactly there, within 3% elsewhere."""
    rng = np.random.default_rng(2)
    v, u = np.mgrid[0:64, 0:96]
    ramp = (0.05 + 0.004 * u + 0.002 * v).astype(np.float32)
    conf = rng.uniform(size=ramp.shape) < 0.25
    out = fill(np.where(conf, ramp, 7.0).astype(np.float32), conf)
    assert np.array_equal(out[conf], ramp[conf])
    assert out.dtype == np.float32 and (out > 0).all()
    assert np.median(np.abs(out[~conf] / ramp[~conf] - 1)) < 0.03


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 5-frame synthetic street at 128x416 with depth ground truth and exact poses."""
    root = tmp_path_factory.mktemp("sweep_street")
    synthetic.generate("street", root, frames=5, seed=3, height=128, width=416)
    ds = open_dataset(root, size=(128, 416))
    return ds.sequence(ds.sequence_names[0])


def test_the_sweep_with_true_poses_recovers_a_rendered_streets_depth(street):
    """Frame 2 of a rendered street from frames 0, 1, 3, 4 and their true poses: on the confident pixels (a fair
    share of the image) the median relative depth error against the renderer's depth is below 3%."""
    r, nb = 2, [0, 1, 3, 4]
    T_ref = street.poses[r]
    poses = [torch.from_numpy(np.linalg.inv(street.poses[n]) @ T_ref) for n in nb]
    step = float(np.median([np.linalg.norm(poses[i][:3, 3]) for i in (1, 2)]))
    for T in poses:
        T[:3, 3] /= step
    out = sweep(torch.from_numpy(street.gray(r)), [torch.from_numpy(street.gray(n)) for n in nb],
                torch.from_numpy(np.asarray(street.K, np.float64)), poses, ([0, 1], [2, 3]))
    conf = out.confident.numpy()
    depth = street[r].depth
    ok = conf & np.isfinite(depth) & (depth > 0)
    assert ok.mean() > 0.15
    rel = np.abs(step / out.inv_depth.numpy()[ok] / depth[ok] - 1)
    assert np.median(rel) < 0.03


def _street_sweep(street, device="cpu"):
    """Frame 2 of the street swept against frames 0, 1, 3, 4 with their true poses (one frame step = 1), on device."""
    r, nb = 2, [0, 1, 3, 4]
    poses = [torch.from_numpy(np.linalg.inv(street.poses[n]) @ street.poses[r]) for n in nb]
    step = float(np.median([np.linalg.norm(poses[i][:3, 3]) for i in (1, 2)]))
    for T in poses:
        T[:3, 3] /= step
    return sweep(torch.from_numpy(street.gray(r)).to(device), [torch.from_numpy(street.gray(n)).to(device) for n in nb],
                 torch.from_numpy(np.asarray(street.K, np.float64)), poses, ([0, 1], [2, 3]))


def test_the_sweep_off_the_cpu_box_sums_by_avg_pool2d_as_the_cpu_does_by_opencv(street, monkeypatch):
    """Off the CPU (a GPU) the ZNCC window means are torch's avg_pool2d, not OpenCV's box filter. Run here with that
    path forced, the sweep chooses the same planes: the two box means agree to float rounding, so at most a
    handful of near-tied pixels change confidence, and the inverse depths of the pixels both call confident agree to
    a twentieth of the plane spacing (the rounding moves only the parabola's sub-plane offset)."""
    import torch.nn.functional as F

    from frontend_eval import native
    from frontend_eval.mvs import plane_sweep

    with native.disabled():  # the torch loop (on the CPU the C kernels would take it)
        cpu = _street_sweep(street)
        x = torch.rand(3, 1, 20, 30)
        assert torch.allclose(F.avg_pool2d(x, 7, stride=1, padding=3, count_include_pad=False), box_mean(x, 7),
                              atol=1e-6)
        monkeypatch.setattr(plane_sweep, "box_mean", lambda t, w: F.avg_pool2d(t, w, stride=1, padding=w // 2,
                                                                              count_include_pad=False))
        pooled = _street_sweep(street)
    same = cpu.confident == pooled.confident
    assert same.float().mean() > 0.999
    both = cpu.confident & pooled.confident
    p = PlaneSweepParams()
    spacing = (p.max_inv_depth - p.min_inv_depth) / (p.planes - 1)
    assert both.float().mean() > 0.15
    assert (cpu.inv_depth[both] - pooled.inv_depth[both]).abs().max() < 0.05 * spacing


def test_the_sweep_refuses_neighbours_on_another_device_than_the_reference():
    img = torch.rand(30, 40)
    T = _pose([1, 0, 0])
    with pytest.raises(ValueError, match="reference's device cpu"):
        sweep(img, [img, torch.rand(30, 40, device="meta")], K, [T, T], ([0], [1]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (run the suite with one to check)")
def test_the_sweep_on_a_gpu_gives_the_cpu_sweep(street):
    """On CUDA the sweep returns its maps on the GPU, and they are the CPU's to float rounding (its sampling and
    sums round differently, so a near tie may pick the neighbouring plane: within one spacing everywhere, a twentieth
    of it on 99.9 % of the pixels)."""
    cpu, gpu = _street_sweep(street), _street_sweep(street, "cuda")
    assert gpu.inv_depth.device.type == "cuda" and gpu.confident.device.type == "cuda"
    same = cpu.confident == gpu.confident.cpu()
    assert same.float().mean() > 0.999
    both = cpu.confident & gpu.confident.cpu()
    p = PlaneSweepParams()
    spacing = (p.max_inv_depth - p.min_inv_depth) / (p.planes - 1)
    diff = (cpu.inv_depth[both] - gpu.inv_depth.cpu()[both]).abs()
    assert diff.max() < spacing and (diff < 0.05 * spacing).float().mean() > 0.999
