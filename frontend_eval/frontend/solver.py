"""Minimisation of eq. (5) on the pyramid: damped Gauss-Newton / Levenberg-Marquardt (DSO's λ schedule) in the
8 parameters (v, ω, a, b), IRLS for the Huber norm, the pose increment composed on SE(3) as T ← exp(δ)·T (DSO).

The Python controller here is the reference of the C controller (native.align, which runs the same iterations on
the CPU) and the path on every other device. Its state lives on the host in float64 numpy (T (B,4,4), ab (B,2),
per-element λ and convergence): as torch calls on (B,8)-sized tensors the solves and exponentials would cost more
than the pixel work of a coarse level (geometry.se3_exp takes the numpy arrays as they are). The pixel work
(photometric.py) runs in torch on the level's device.

A step is kept only if it lowers the cost; a rejected step ends the level under GN and raises λ (×4) under LM
(λ halves on success). A level also ends when ||δ|| < step_tol or the relative decrease < rel_cost_tol.
"""

from __future__ import annotations

import numpy as np
import torch

from .. import geometry as G
from .chunking import chunk_size
from .params import Solver, TrackingParams
from .photometric import normal_equations, normaliser, photometric_objective, residual_sums, warp_residuals
from .pyramid import Level

__all__ = ["align_level", "align_pyramid", "damped_step"]


def damped_step(H: np.ndarray, g: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The damped Gauss-Newton / Levenberg-Marquardt step δ = −(H + λ diag(H))⁻¹ g (λ = 0: Gauss-Newton; a 1e-12
    relative ridge keeps H invertible; 0 where it is singular or the step not finite): H (B,8,8), g (B,8), λ (B,)
    -> δ (B,8), float64 numpy."""
    d = np.diagonal(H, axis1=-2, axis2=-1)
    eps = 1e-12 * np.maximum(np.abs(d).max(-1, keepdims=True), 1e-30)
    Hd = H + (d * lam[:, None] + eps)[:, :, None] * np.eye(8)
    try:
        sol = -np.linalg.solve(Hd, g[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # some element singular: solve one by one, 0 for those
        sol = np.zeros_like(g)
        for i in range(H.shape[0]):
            try:
                sol[i] = -np.linalg.solve(Hd[i], g[i])
            except np.linalg.LinAlgError:
                pass
    sol[~np.isfinite(sol).all(-1)] = 0.0
    return sol


def _select(mask: np.ndarray, new, old):
    """Per batch element new where mask else old (shortcut when all or none): mask (B,) bool numpy -> like new.
    Works on tensors, numpy arrays and tuples of them."""
    if mask.all():
        return new
    if not mask.any():
        return old
    if isinstance(new, tuple):
        return type(new)(*(_select(mask, a, b) for a, b in zip(new, old)))
    if isinstance(new, np.ndarray):
        return np.where(mask.reshape(-1, *([1] * (new.ndim - 1))), new, old)
    m = torch.from_numpy(mask).to(new.device).view(-1, *([1] * (new.dim() - 1)))
    return torch.where(m, new, old)


def _evaluate(lv: Level, T: np.ndarray, ab: np.ndarray, params: TrackingParams):
    """The warp, residual_sums and eq. (5) at T (B,4,4), ab (B,2) float64 numpy -> (Warp, sums (B,4), cost (B,))."""
    dt, dev = lv.I_kf.dtype, lv.I_kf.device
    w = warp_residuals(lv, torch.from_numpy(T).to(dev, dt), torch.from_numpy(ab).to(dev, dt), params.min_z)
    sums = residual_sums(w, lv, params.huber_delta)
    return w, sums, photometric_objective(sums, ab, params.w_affine, params.huber_delta, params.normalisation)


def _normal(lv: Level, w, sums: np.ndarray, ab: np.ndarray, params: TrackingParams):
    """normal_equations with the tracking parameters -> (H (B,8,8), g (B,8))."""
    return normal_equations(lv, w, normaliser(sums, params.normalisation), ab, params.huber_delta, params.w_affine,
                            params.accumulate_float64)


def align_level(lv: Level, T: np.ndarray, ab: np.ndarray, active: np.ndarray, n_iter: int, params: TrackingParams,
                iters_used: np.ndarray):
    """Inner loop at one level: IRLS GN/LM with per-element convergence from T (B,4,4), ab (B,2), active (B,) bool
    (float64 / bool numpy) -> (T, ab, cost (B,)); adds the iterations used to iters_used (B,) int64 in place.
    Converged elements are dropped from the batch once half of it has converged."""
    lm = params.solver == Solver.LM
    B = T.shape[0]
    dev = lv.I_kf.device
    lam = np.full(B, params.lm_lambda0 if lm else 0.0)
    w, sums, cost = _evaluate(lv, T, ab, params)
    running = active & (sums[:, 0] > 0)
    if not running.any() or n_iter == 0:
        return T, ab, cost
    H, g = _normal(lv, w, sums, ab, params)
    out_T, out_ab, out_cost = T.copy(), ab.copy(), cost.copy()
    idx = np.arange(B)  # positions of the elements still iterated (the batch shrinks as they converge)
    for _ in range(n_iter):
        delta = damped_step(H, g, lam)
        delta[~running] = 0.0
        T_new = G.se3_exp(delta[:, :6]) @ T
        ab_new = ab + delta[:, 6:]
        w_n, sums_n, cost_n = _evaluate(lv, T_new, ab_new, params)
        with np.errstate(invalid="ignore"):
            accept = running & (cost_n <= cost) & (sums_n[:, 0] > 0) & np.isfinite(cost_n)
            rel_dec = (cost - cost_n) / np.maximum(cost, 1e-30)
        iters_used[idx] += running
        step_small = np.linalg.norm(delta, axis=-1) < params.step_tol
        T, ab, cost = _select(accept, T_new, T), _select(accept, ab_new, ab), _select(accept, cost_n, cost)
        w, sums = _select(accept, w_n, w), _select(accept, sums_n, sums)
        with np.errstate(invalid="ignore"):
            if lm:
                lam = np.where(accept, lam * 0.5, np.where(running, lam * 4.0, lam))
                done = step_small | (accept & (rel_dec < params.rel_cost_tol)) | (lam > 1e8)
            else:
                done = step_small | ~accept | (rel_dec < params.rel_cost_tol)
        running = running & ~done
        if not running.any():
            break
        if accept.any():
            H_n, g_n = _normal(lv, w, sums, ab, params)
            H, g = _select(accept, H_n, H), _select(accept, g_n, g)
        if 2 * int(running.sum()) <= len(running):  # drop the converged elements
            out_T[idx], out_ab[idx], out_cost[idx] = T, ab, cost
            keep = np.flatnonzero(running)
            keep_t = torch.from_numpy(keep).to(dev)
            lv = lv.take(keep_t)
            w = type(w)(*(x.index_select(0, keep_t) for x in w))
            idx, T, ab, cost, sums = idx[keep], T[keep], ab[keep], cost[keep], sums[keep]
            H, g, lam, running = H[keep], g[keep], lam[keep], running[keep]
    out_T[idx], out_ab[idx], out_cost[idx] = T, ab, cost
    return out_T, out_ab, out_cost


def _align_chunked(lv: Level, T, ab, active, n_iter, params: TrackingParams, iters_used):
    """align_level over cache-sized chunks of the batch (see chunk_size); the same numbers as one call."""
    B, H, W = lv.shape
    c = chunk_size(B, H * W, lv.I_kf.device, params.cpu_chunk_pixels)
    if c >= B:
        return align_level(lv, T, ab, active, n_iter, params, iters_used)
    parts = [align_level(lv.narrow(s, min(c, B - s)), T[s : s + c], ab[s : s + c], active[s : s + c], n_iter, params,
                         iters_used[s : s + c]) for s in range(0, B, c)]
    return tuple(np.concatenate(x) for x in zip(*parts))


def _checked_start(lv: Level, T: np.ndarray, ab: np.ndarray, T_in: np.ndarray, params: TrackingParams):
    """The start of a finer level: the coarser levels' pose T, or where this level's eq. (5) is lower at the
    pyramid's start pose T_in (with the a, b estimated so far, ab), that pose (TrackingParams.check_coarse_levels)
    -> (T, ab)."""
    if not params.check_coarse_levels:
        return T, ab
    cost_new = _chunked_cost(lv, T, ab, params)
    cost_in = _chunked_cost(lv, T_in, ab, params)  # the start's pose with the affine a, b estimated so far
    with np.errstate(invalid="ignore"):
        back = cost_in < cost_new
    return _select(back, T_in, T), ab


def _chunked_cost(lv: Level, T: np.ndarray, ab: np.ndarray, params: TrackingParams) -> np.ndarray:
    """Eq. (5) at one level for T (B,4,4), ab (B,2), over cache-sized chunks of the batch -> (B,)."""
    B, H, W = lv.shape
    c = chunk_size(B, H * W, lv.I_kf.device, params.cpu_chunk_pixels)
    return np.concatenate([_evaluate(lv.narrow(s, min(c, B - s)), T[s : s + c], ab[s : s + c], params)[2]
                           for s in range(0, B, c)])


def align_pyramid(levels: list[Level], Ts, abs_, act, n_multi: int, params: TrackingParams):
    """Coarse to fine by align_level: C starts per element (Ts (C,B,4,4), abs_ (C,B,2), act (C,B), float64 / bool
    numpy) on the coarsest n_multi levels, then the start of lowest cost there on the finer levels; each finer
    level starts from the coarser levels' result unless its own cost is lower at the pyramid's start (a coarse
    level's minimum can be biased away from the fine levels' one: _checked_start)
    -> (T (B,4,4), ab (B,2), iterations (B,) int64, chosen start (B,) int64)."""
    C, B = Ts.shape[:2]
    Ts, abs_, act = Ts.reshape(C * B, 4, 4), abs_.reshape(C * B, 2), act.reshape(C * B)
    iters = np.zeros(C * B, dtype=np.int64)
    lvl_order = list(reversed(range(params.pyramid_levels)))
    T_in = Ts
    for k, lvl in enumerate(lvl_order[:n_multi]):
        n_iter = params.iterations[params.pyramid_levels - 1 - lvl]
        lv = levels[lvl].repeat(C)
        if k > 0:
            Ts, abs_ = _checked_start(lv, Ts, abs_, T_in, params)
        Ts, abs_, cost_c = _align_chunked(lv, Ts, abs_, act, n_iter, params, iters)
    sel = np.zeros(B, dtype=np.int64)
    if C > 1:
        sel = np.where(act, cost_c, np.inf).reshape(C, B).argmin(0)
        pick = sel * B + np.arange(B)
        Ts, abs_, act = Ts[pick], abs_[pick], act[pick]
        T_in = T_in[pick]
        iters = iters.reshape(C, B).sum(0)
    for lvl in lvl_order[n_multi:]:
        n_iter = params.iterations[params.pyramid_levels - 1 - lvl]
        if lvl != lvl_order[0]:
            Ts, abs_ = _checked_start(levels[lvl], Ts, abs_, T_in, params)
        Ts, abs_, _ = _align_chunked(levels[lvl], Ts, abs_, act, n_iter, params, iters)
    return Ts, abs_, iters, sel
