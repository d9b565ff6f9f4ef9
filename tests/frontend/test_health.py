"""The health signals of a snippet (frontend.health) against hand-derived values and a second formula."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from frontend_eval.frontend.health import converged_share, posterior_shift, translation_condition


def test_translation_condition_of_a_decoupled_system_is_the_ratio_of_its_translation_diagonal():
    """H diagonal: the Schur complement is H_tt = diag(4, 1, 0.5), condition 4 / 0.5 = 8."""
    H = np.diag([4.0, 1.0, 0.5, 2.0, 3.0, 1.0, 7.0, 9.0])[None]
    assert translation_condition(H)[0] == pytest.approx(8.0, rel=1e-12)


def test_translation_condition_equals_the_inverse_of_the_covariance_block():
    """Second formula: the Schur complement of H_oo is the inverse of the translation block of H⁻¹ (the
    translation's covariance), so its condition number is that block's; on random SPD systems."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 8, 8))
    H = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(8)
    cov_t = np.linalg.inv(H)[:, :3, :3]
    ev = np.linalg.eigvalsh(cov_t)
    np.testing.assert_allclose(translation_condition(H), ev[:, -1] / ev[:, 0], rtol=1e-8)


def test_translation_condition_singular_and_non_finite():
    """A translation direction without information gives inf; a NaN system (failed frame) gives NaN."""
    H = np.diag([1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0])[None]
    assert translation_condition(H)[0] == math.inf
    assert math.isnan(translation_condition(np.full((1, 8, 8), np.nan))[0])


def test_posterior_shift_and_converged_share_by_hand():
    """Four pixels, μ0 = 1, σ0 = 0.1 (σ0² = 0.01): μ = (1, 1.05, 0.8, 1.3) moved (0, 0.5, 2, 3) σ0, median over the
    three with a prior (the last has none: μ0 = NaN) is 0.5; σ² = (0.0025, 0.003, 0.01, 0.001): σ ≤ σ0/2 for the
    first only among the three -> 1/3."""
    mu0 = torch.tensor([[[1.0, 1.0], [1.0, float("nan")]]])
    s0 = torch.full_like(mu0, 0.01)
    mu = torch.tensor([[[1.0, 1.05], [0.8, 1.3]]])
    s2 = torch.tensor([[[0.0025, 0.003], [0.01, 0.001]]])
    assert float(posterior_shift(mu, mu0, s0)[0]) == pytest.approx(0.5, rel=1e-5)
    assert float(converged_share(s2, mu0, s0)[0]) == pytest.approx(1 / 3, rel=1e-6)
    none = torch.full_like(mu0, float("nan"))
    assert math.isnan(float(posterior_shift(mu, none, s0)[0]))
    assert math.isnan(float(converged_share(s2, none, s0)[0]))
