"""Plots of a sweep: ATE distributions, top-down trajectories, the outlier mask (paper Fig. 2) and point clouds.

Headless by construction: figures are ``matplotlib.figure.Figure`` objects rendered by the Agg canvas, never
pyplot, so no GUI backend is touched, the caller's pyplot backend is left as it is and no figure stays registered.
Every function writes its PNG atomically (``atomic.atomic_write``) and returns its Path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..atomic import atomic_write
from .tables import _failed_as_nan, _normalise, _unscored, ordered_rows, row_label

# ----------------------------------------------------------------------------------------------------------------
# Saving


def _new_figure(figsize) -> Figure:
    fig = Figure(figsize=figsize, dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out_png: str | Path, dpi: int = 100) -> Path:
    """Write the figure as a PNG atomically, then clear it."""
    try:
        return atomic_write(out_png, lambda f: fig.savefig(f, format="png", dpi=dpi))
    finally:
        fig.clear()


# ----------------------------------------------------------------------------------------------------------------
# ATE distribution


def plot_ate_distribution(df: pd.DataFrame, out_png: str | Path, protocol: str = "kitti_snippets",
                          metric: str = "zhou_ate", log: bool = False) -> Path:
    """Box plots of ``metric`` per row (the tables' order), one panel per sequence; failed snippets left out.

    A tick label reads "label / n=.. failed=.." (and "no GT=.." for snippets without ground truth, which are tracked
    but not scored; a panel with nothing else says so). ValueError when the results have no rows for ``protocol``.
    """
    d = _normalise(df)
    d = d[d["protocol"] == protocol] if len(d) else d
    if not len(d):
        raise ValueError(f"no rows with protocol {protocol!r} to plot")
    if metric not in d.columns:
        raise ValueError(f"the results have no column {metric!r}")
    rows = ordered_rows(d)
    seqs = sorted(d["sequence"].unique())
    vals = _failed_as_nan(d, metric)
    unscored = _unscored(d)
    groups = d.groupby(["method", "setting", "sequence"], sort=False).indices
    fig = _new_figure((max(4.0, 1.2 * len(rows)) * len(seqs), 4.8))
    axes = fig.subplots(1, len(seqs), sharey=True, squeeze=False)[0]
    for ax, q in zip(axes, seqs):
        data, ticks = [], []
        for m, s in rows:
            idx = groups.get((m, s, q))
            idx = np.empty(0, dtype=np.int64) if idx is None else idx
            no_gt = int(unscored[idx].sum())
            v = vals[idx[~unscored[idx]]]
            ok = v[np.isfinite(v)]
            data.append(ok)
            ticks.append(f"{row_label(m, s)}\nn={ok.size} failed={v.size - ok.size}"
                         + (f" no GT={no_gt}" if no_gt else ""))
        pos = np.arange(1, len(rows) + 1)
        have = [k for k, a in enumerate(data) if a.size]
        if have:
            ax.boxplot([data[k] for k in have], positions=pos[have], widths=0.6)
        elif unscored[d["sequence"].to_numpy() == q].any():
            ax.text(0.5, 0.5, "no ground-truth poses:\ntracked, not scored", transform=ax.transAxes, ha="center",
                    va="center", fontsize=9, color="0.4")
        ax.set_xticks(pos)
        ax.set_xticklabels(ticks, rotation=45, ha="right", fontsize=7)
        ax.set_xlim(0.4, len(rows) + 0.6)
        ax.set_title(str(q))
        ax.grid(True, axis="y", alpha=0.3)
        if log and any(data[k].size and (data[k] > 0).all() for k in have):
            ax.set_yscale("log")
    axes[0].set_ylabel(metric)
    title = f"{metric} ({protocol}; failed snippets excluded)"
    width_pt = fig.get_figwidth() * 72
    fig.suptitle(title, fontsize=min(12.0, 0.9 * width_pt / (0.55 * len(title))))  # fits the figure's width
    fig.tight_layout()
    return _save(fig, out_png)


# ----------------------------------------------------------------------------------------------------------------
# Trajectories


def _positions(T) -> np.ndarray:
    a = np.asarray(T, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must be (N, 4, 4) camera-to-world, got shape {a.shape}")
    p = a[:, :3, 3].copy()
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    p[bad] = np.nan  # a NaN row breaks the line there
    return p


def plot_trajectories(gt: np.ndarray | None, estimates: dict[str, np.ndarray], out_png: str | Path,
                      title: str = "") -> Path:
    """Top-down x-z view (camera y down, so z forward is up in the plot) of (N, 4, 4) camera-to-world poses.

    Ground truth (may be None) in black; each estimate in its own colour; poses with any non-finite entry are
    skipped (the line breaks there). Start points are marked with a circle.
    """
    fig = _new_figure((6.4, 6.4))
    ax = fig.add_subplot(1, 1, 1)
    curves = []
    if gt is not None:
        curves.append(("ground truth", _positions(gt), "k"))
    for k, (name, T) in enumerate(estimates.items()):
        curves.append((str(name), _positions(T), f"C{k}"))
    for name, p, colour in curves:
        ok = np.isfinite(p).all(axis=1)
        ax.plot(p[:, 0], p[:, 2], "-", color=colour, lw=1.5 if colour == "k" else 1.0, label=name)
        if ok.any():
            first = np.flatnonzero(ok)[0]
            ax.plot(p[first, 0], p[first, 2], "o", color=colour, ms=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if curves:
        ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, out_png)


# ----------------------------------------------------------------------------------------------------------------
# Outlier mask (Fig. 2)


def _image_for_display(image: np.ndarray) -> tuple[np.ndarray, str | None]:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ValueError(f"image must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype.kind in "ui":
        a = a.astype(np.float64) / (255.0 if a.max(initial=0) <= 255 else float(a.max()))
    else:
        a = a.astype(np.float64)
        hi = np.nanmax(a) if a.size else 1.0
        if hi > 1.0:
            a = a / hi
    a = np.clip(np.nan_to_num(a), 0.0, 1.0)
    return a, ("gray" if a.ndim == 2 else None)


def plot_outlier_mask(image: np.ndarray, prior_mask: np.ndarray, inlier_prob: np.ndarray, out_png: str | Path,
                      title: str = "") -> Path:
    """Three stacked panels as in the paper's Fig. 2: the image, the CNN's prior outlier mask, and the inlier
    probability alpha/(alpha+beta) after the posterior updates; one colour bar over [0, 1]."""
    img, cmap = _image_for_display(image)
    prior = np.asarray(prior_mask, dtype=np.float64)
    prob = np.asarray(inlier_prob, dtype=np.float64)
    h, w = img.shape[:2]
    for name, a in (("prior_mask", prior), ("inlier_prob", prob)):
        if a.shape != (h, w):
            raise ValueError(f"{name} has shape {a.shape}, the image is {(h, w)}")
    panel_w = 8.0
    panel_h = max(panel_w * h / max(w, 1), 0.8)
    fig = _new_figure((panel_w + 1.2, 3 * panel_h + 0.8 + (0.3 if title else 0.0)))
    axes = fig.subplots(3, 1, squeeze=True)
    axes[0].imshow(img, cmap=cmap, vmin=0.0, vmax=1.0, interpolation="nearest")
    axes[0].set_title("image", fontsize=9)
    axes[1].imshow(prior, cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
    axes[1].set_title("prior mask (CNN)", fontsize=9)
    im = axes[2].imshow(prob, cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
    axes[2].set_title("inlier probability α/(α+β) after the updates", fontsize=9)
    for ax in axes:
        ax.set_axis_off()
    fig.colorbar(im, ax=list(axes), fraction=0.04, pad=0.02)
    if title:
        fig.suptitle(title)
    return _save(fig, out_png)


# ----------------------------------------------------------------------------------------------------------------
# Point cloud


def _colors01(colors: np.ndarray, n: int) -> np.ndarray:
    c = np.asarray(colors)
    if c.shape != (n, 3):
        raise ValueError(f"colors must be (N, 3) matching the {n} points, got {c.shape}")
    if c.dtype.kind in "ui":
        return np.clip(c.astype(np.float64) / 255.0, 0.0, 1.0)
    c = c.astype(np.float64)
    if c.size and np.nanmax(c) > 1.0 + 1e-6:
        raise ValueError("float colors must lie in [0, 1] (pass uint8 for 0..255)")
    return np.clip(np.nan_to_num(c), 0.0, 1.0)


def render_point_cloud(points: np.ndarray, colors: np.ndarray, out_png: str | Path, max_points: int = 200000,
                       title: str = "") -> Path:
    """A top-down x-z scatter and a perspective view side by side of points in a camera-like frame (x right,
    y down, z forward). Colours (N, 3) in [0, 1] or uint8. Non-finite points are dropped; beyond ``max_points`` an
    evenly spaced subset is drawn (deterministic)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    c = _colors01(colors, len(p))
    ok = np.isfinite(p).all(axis=1)
    p, c = p[ok], c[ok]
    if max_points > 0 and len(p) > max_points:
        idx = np.linspace(0, len(p) - 1, int(max_points)).round().astype(np.int64)
        p, c = p[idx], c[idx]
    fig = _new_figure((12.8, 5.6))
    ax_top, ax_persp = fig.subplots(1, 2, squeeze=True)
    size = float(np.clip(20000.0 / max(len(p), 1), 0.05, 4.0))
    ax_top.set_title("top-down (x-z)", fontsize=9)
    ax_persp.set_title("perspective", fontsize=9)
    if len(p):
        order = np.argsort(p[:, 1])[::-1]  # draw the lowest points (largest y) first, the highest on top
        ax_top.scatter(p[order, 0], p[order, 2], c=c[order], s=size, marker=".", linewidths=0, rasterized=True)
        ax_top.set_aspect("equal", adjustable="datalim")
        uv, depth, keep = _perspective(p)
        if len(uv):
            far_first = np.argsort(depth)[::-1]  # painter's order: near points drawn last
            ax_persp.scatter(uv[far_first, 0], uv[far_first, 1], c=c[keep][far_first], s=size, marker=".",
                             linewidths=0, rasterized=True)
            ax_persp.set_aspect("equal", adjustable="datalim")
            ax_persp.invert_yaxis()  # image rows grow downwards
    else:
        for ax in (ax_top, ax_persp):
            ax.text(0.5, 0.5, "no finite points", ha="center", va="center", transform=ax.transAxes)
    ax_top.set_xlabel("x [m]")
    ax_top.set_ylabel("z [m]")
    ax_persp.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out_png)


def _perspective(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole projection from a virtual camera behind and above the cloud, pitched down towards its centre.

    Returns (uv of the points in front of it, their depth, the (N,) bool mask of those points)."""
    lo, hi = np.percentile(p, 2, axis=0), np.percentile(p, 98, axis=0)
    centre = 0.5 * (lo + hi)
    extent = float(np.max(hi - lo)) or 1.0
    # camera placed back along -z and up along -y (y is down), looking at the centre
    eye = centre + np.array([0.0, -0.6 * extent, -1.2 * extent])
    fwd = centre - eye
    fwd /= np.linalg.norm(fwd)
    down = np.array([0.0, 1.0, 0.0])
    right = np.cross(down, fwd)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])  # rows: camera axes in the cloud's frame
    q = (p - eye) @ R.T
    keep = q[:, 2] > 1e-3 * extent
    q = q[keep]
    uv = q[:, :2] / q[:, 2:3]
    return uv, q[:, 2], keep


# ----------------------------------------------------------------------------------------------------------------
# Training samples


def plot_training_sample(panels: list[tuple[str, np.ndarray, str | None]], out_png: str | Path,
                         title: str = "") -> Path:
    """Panels stacked top to bottom, one per (title, array, colormap): RGB (H, W, 3) images drawn as they are,
    (H, W) maps with the colormap over their own [min, max] (a colour bar each); the per-epoch PNG of training."""
    if not panels:
        raise ValueError("plot_training_sample: no panels")
    h, w = np.asarray(panels[0][1]).shape[:2]
    panel_w = 8.0
    panel_h = max(panel_w * h / max(w, 1), 0.8)
    fig = _new_figure((panel_w + 1.2, len(panels) * (panel_h + 0.3) + 0.5 + (0.3 if title else 0.0)))
    axes = np.atleast_1d(fig.subplots(len(panels), 1, squeeze=True))
    for ax, (name, a, cmap) in zip(axes, panels):
        a = np.asarray(a)
        if a.ndim == 3:
            ax.imshow(np.clip(a.astype(np.float64) / (255.0 if a.dtype.kind in "ui" else 1.0), 0, 1),
                      interpolation="nearest")
        else:
            lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
            im = ax.imshow(a, cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1e-6, interpolation="nearest")
            fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02)
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return _save(fig, out_png)
