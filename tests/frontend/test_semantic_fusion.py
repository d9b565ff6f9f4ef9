"""SemanticFusion's normalised product and the keyframe-to-keyframe propagation of class probabilities."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend_eval import native
from frontend_eval.frontend.backend import Backend
from frontend_eval.frontend.semantic_fusion import (
    class_labels,
    fuse_class_probs,
    propagate_and_fuse,
    propagate_class_probs,
)


def _noisy_prediction(labels, C, noise, gen):
    """Softmax of one-hot logits plus independent Gaussian noise: (B,H,W) -> (B,C,H,W)."""
    onehot = torch.nn.functional.one_hot(labels, C).permute(0, 3, 1, 2).float()
    logits = 1.0 * onehot + noise * torch.randn(onehot.shape, generator=gen)
    return logits.softmax(dim=1)


def test_fusion_of_two_independent_predictions_beats_either():
    gen = torch.Generator().manual_seed(0)
    B, C, H, W = 2, 6, 64, 64
    labels = torch.randint(0, C, (B, H, W), generator=gen)
    p1 = _noisy_prediction(labels, C, 1.0, gen)
    p2 = _noisy_prediction(labels, C, 1.0, gen)
    fused = fuse_class_probs(p1, p2)

    def acc(p):
        return (p.argmax(1) == labels).float().mean().item()

    a1, a2, af = acc(p1), acc(p2), acc(fused)
    assert af > max(a1, a2) + 0.08, (a1, a2, af)
    torch.testing.assert_close(fused.sum(1), torch.ones(B, H, W))


def test_fusion_matches_hand_computed_product():
    prior = torch.tensor([0.5, 0.3, 0.2]).view(1, 3, 1, 1)
    prob = torch.tensor([0.2, 0.6, 0.2]).view(1, 3, 1, 1)
    # 0.10, 0.18, 0.04 -> / 0.32
    expected = torch.tensor([0.10, 0.18, 0.04]).view(1, 3, 1, 1) / 0.32
    torch.testing.assert_close(fuse_class_probs(prior, prob), expected)


def test_fusion_resets_to_uniform_when_product_underflows():
    prior = torch.tensor([[1.0, 0.0, 0.0], [1e-3, 0.5, 0.499]]).T.reshape(1, 3, 1, 2)
    prob = torch.tensor([[0.0, 1.0, 0.0], [0.998, 1e-5, 0.002 - 1e-5]]).T.reshape(1, 3, 1, 2)
    # totals: 0 and 1e-3·0.998 + 0.5e-5 + 0.499·0.00199 ≈ 2.0e-3 (> 1e-5: kept)
    fused = fuse_class_probs(prior, prob)
    torch.testing.assert_close(fused[0, :, 0, 0], torch.full((3,), 1 / 3))
    assert fused[0, :, 0, 1].argmax() == 0
    # a total just under the threshold resets too
    tiny_prior = torch.tensor([1e-3, 1e-3, 0.998]).view(1, 3, 1, 1)
    tiny_prob = torch.tensor([4e-3, 4e-3, 1e-9]).view(1, 3, 1, 1)  # total 8e-6 + ~1e-9 <= 1e-5
    torch.testing.assert_close(fuse_class_probs(tiny_prior, tiny_prob)[0, :, 0, 0], torch.full((3,), 1 / 3))


def test_fusion_without_prior_keeps_prediction():
    gen = torch.Generator().manual_seed(1)
    prior = torch.rand(1, 4, 5, 5, generator=gen).softmax(1)
    prob = torch.rand(1, 4, 5, 5, generator=gen).softmax(1)
    has = torch.rand(1, 5, 5, generator=gen) > 0.5
    fused = fuse_class_probs(prior, prob, has)
    assert torch.equal(fused.permute(0, 2, 3, 1)[~has], prob.permute(0, 2, 3, 1)[~has])
    assert not torch.allclose(fused.permute(0, 2, 3, 1)[has], prob.permute(0, 2, 3, 1)[has])


# ---------------------------------------------------------------- propagation
FX, CXY = 100.0, (15.5, 11.5)
H, W = 24, 32


def _K(B=1):
    return torch.tensor([[FX, 0, CXY[0]], [0, FX, CXY[1]], [0, 0, 1.0]]).expand(B, 3, 3).clone()


def _T(t, B=1):
    T = torch.eye(4).expand(B, 4, 4).clone()
    T[:, :3, 3] = torch.tensor(t)
    return T


def test_propagation_fronto_parallel_pure_translation_lands_on_hand_computed_shift():
    gen = torch.Generator().manual_seed(2)
    B, C = 2, 5
    probs = torch.rand(B, C, H, W, generator=gen).softmax(1)
    mu = torch.full((B, H, W), 0.5)  # plane at 2 m
    inlier = torch.ones(B, H, W)
    # X' = X + (0.1, 0.04, 0): u' = u + fx·0.1·0.5 = u + 5, v' = v + fx·0.04·0.5 = v + 2
    out, has = propagate_class_probs(probs, mu, inlier, _T([0.1, 0.04, 0.0], B), _K(B), min_inlier_prob=0.5)
    assert torch.equal(out[:, :, 2:, 5:], probs[:, :, : H - 2, : W - 5])
    assert has[:, 2:, 5:].all() and not has[:, :2].any() and not has[:, :, :5].any()
    torch.testing.assert_close(out[:, :, :2], torch.full_like(out[:, :, :2], 1 / C))


def test_propagation_z_buffer_nearest_wins_and_inlier_mask():
    B, C = 1, 2
    probs = torch.zeros(B, C, H, W)
    probs[:, 0, :, : W // 2] = 1.0  # class 0 on the near left half
    probs[:, 1, :, W // 2 :] = 1.0  # class 1 on the far right half
    mu = torch.full((B, H, W), 0.2)
    mu[:, :, : W // 2] = 1.0  # left: 1 m, shifts by fx·0.1·1 = 10 px; right: 5 m, shifts by 2 px
    inlier = torch.ones(B, H, W)
    out, has = propagate_class_probs(probs, mu, inlier, _T([0.1, 0.0, 0.0]), _K(), min_inlier_prob=0.5)
    lab = out.argmax(1)
    # targets W/2+2 .. W/2+9 receive a left (near) and a right (far) source: the near one wins
    assert (lab[:, :, W // 2 + 2 : W // 2 + 10] == 0).all()
    assert (lab[:, :, W // 2 + 10 :] == 1).all()
    assert (lab[:, :, 10 : W // 2 + 2] == 0).all()
    assert not has[:, :, :10].any()
    # low inlier probability on the left: those sources do not splat, the far surface shows through
    inlier[:, :, : W // 2] = 0.1
    out2, has2 = propagate_class_probs(probs, mu, inlier, _T([0.1, 0.0, 0.0]), _K(), min_inlier_prob=0.5)
    assert (out2.argmax(1)[:, :, W // 2 + 2 :] == 1).all()
    assert not has2[:, :, : W // 2 + 2].any()


def test_propagation_drops_points_behind_camera_and_nonpositive_depth():
    probs = torch.rand(1, 3, H, W).softmax(1)
    mu = torch.full((1, H, W), 0.5)
    mu[0, 0, 0] = 0.0
    _, has = propagate_class_probs(probs, mu, torch.ones(1, H, W), _T([0.0, 0.0, -3.0]), _K(), 0.5)
    assert not has.any()  # 2 m away, camera moved 3 m forward
    _, has0 = propagate_class_probs(probs, mu, torch.ones(1, H, W), _T([0.0, 0.0, 0.0]), _K(), 0.5)
    assert not has0[0, 0, 0] and has0.sum() == H * W - 1


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        fuse_class_probs(torch.ones(1, 3, 2, 2), torch.ones(1, 2, 2, 2))
    with pytest.raises(ValueError):
        bad_mu = torch.ones(1, 4, 5)
        propagate_class_probs(torch.ones(1, 3, 4, 4), bad_mu, torch.ones(1, 4, 4), _T([0, 0, 0]), _K(), 0.5)


# ---------------------------------------------------------------- propagate, then fuse; labels
def test_propagate_and_fuse_is_the_shifted_prior_times_the_prediction():
    # the hand-computed shift of the pure-translation test above: u' = u + 5, v' = v + 2
    gen = torch.Generator().manual_seed(3)
    C = 4
    last = torch.rand(1, C, H, W, generator=gen).softmax(1)
    new = torch.rand(1, C, H, W, generator=gen).softmax(1)
    fused = propagate_and_fuse(last, torch.full((1, H, W), 0.5), torch.ones(1, H, W), _T([0.1, 0.04, 0.0]), _K(),
                               new, min_inlier_prob=0.5)
    product = last[:, :, : H - 2, : W - 5] * new[:, :, 2:, 5:]  # eq. 10 by hand where a prior landed
    torch.testing.assert_close(fused[:, :, 2:, 5:], product / product.sum(1, keepdim=True))
    assert torch.equal(fused[:, :, :2], new[:, :, :2]) and torch.equal(fused[:, :, :, :5], new[:, :, :, :5])


BACKENDS = [Backend("torch", "test")] + ([Backend("native", "test")] if native.lib() is not None else [])


@pytest.mark.parametrize("backend", BACKENDS, ids=lambda b: b.name)
def test_class_labels_first_class_of_highest_probability(backend):
    probs = torch.tensor([[0.2, 0.5, 0.3],    # -> 1
                          [0.4, 0.2, 0.4],    # tie of 0 and 2 -> 0
                          [0.1, 0.45, 0.45],  # tie of 1 and 2 -> 1
                          [0.0, 0.0, 1.0]]).T.reshape(3, 2, 2)  # -> 2
    labels = class_labels(probs, backend)
    assert labels.dtype == np.uint8
    np.testing.assert_array_equal(labels, np.array([[1, 0], [1, 2]], dtype=np.uint8))
