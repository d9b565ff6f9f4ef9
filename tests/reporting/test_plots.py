"""The plots write decodable PNGs headlessly, and cope with failed rows, NaN poses and uint8 colours."""

from __future__ import annotations

import math

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from frontend_eval.reporting.plots import (
    plot_ate_distribution,
    plot_outlier_mask,
    plot_trajectories,
    render_point_cloud,
)


def decoded(path):
    img = mpimg.imread(str(path))
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert float(img[..., :3].std()) > 0  # not a blank canvas
    return img


def results_df():
    rng = np.random.default_rng(0)
    recs = []
    for method, setting in [("orb_short", ""), ("frontend", "full"), ("frontend", "none"), ("frontend", "om_dw")]:
        for seq in ("09", "10"):
            for k in range(6):
                failed = (k == 0 and setting == "none")
                v = float(rng.uniform(0.01, 0.2))
                recs.append(dict(protocol="kitti_snippets", dataset="kitti_odometry", sequence=seq, start=k,
                                 method=method, setting=setting, zhou_ate=math.nan if k == 1 else v,
                                 sim3_ate=v, failed=failed))
    # a row whose snippets all failed
    for seq in ("09", "10"):
        recs.append(dict(protocol="kitti_snippets", dataset="kitti_odometry", sequence=seq, start=0,
                         method="frontend", setting="pu_dw", zhou_ate=math.nan, sim3_ate=math.nan, failed=True))
    return pd.DataFrame.from_records(recs)


def test_ate_distribution(tmp_path):
    out = plot_ate_distribution(results_df(), tmp_path / "sub" / "ate.png")
    assert out == tmp_path / "sub" / "ate.png"
    decoded(out)
    assert [p.name for p in out.parent.iterdir()] == ["ate.png"]  # no temp file left
    with pytest.raises(ValueError, match="scannet_snippets"):
        plot_ate_distribution(results_df(), tmp_path / "x.png", protocol="scannet_snippets")


def test_ate_distribution_of_a_sequence_without_ground_truth(tmp_path, monkeypatch):
    """Snippets with ground_truth False are neither plotted nor counted as failed: the ticks count them apart
    ("no GT=N") and their panel says it was not scored."""
    from frontend_eval.reporting import plots

    df = results_df()
    df["ground_truth"] = df["sequence"] == "09"
    df.loc[df["sequence"] == "10", ["zhou_ate", "sim3_ate"]] = math.nan
    seen = {}

    def keep(fig, out_png, dpi=100):
        seen["ticks"] = [[t.get_text() for t in ax.get_xticklabels()] for ax in fig.axes]
        seen["texts"] = [[t.get_text() for t in ax.texts] for ax in fig.axes]
        return out_png

    monkeypatch.setattr(plots, "_save", keep)
    plot_ate_distribution(df, tmp_path / "ate.png")
    ticks_09, ticks_10 = seen["ticks"]
    assert ticks_10[0] == "ORB (short, measured)\nn=0 failed=0 no GT=6"
    assert any(t.endswith("n=0 failed=1 no GT=5") for t in ticks_10)  # None: one tracking failure
    assert not any("no GT" in t for t in ticks_09)
    assert seen["texts"] == [[], ["no ground-truth poses:\ntracked, not scored"]]


def test_trajectories_with_nan_rows(tmp_path):
    n = 40
    t = np.linspace(0, 2 * np.pi, n)
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, 0, 3] = 10 * np.sin(t)
    gt[:, 2, 3] = 10 * (1 - np.cos(t))
    est = gt.copy()
    est[:, 0, 3] *= 1.1
    est[5:9] = np.nan
    est[0] = np.nan  # the start itself missing
    lost = np.full_like(gt, np.nan)
    out = plot_trajectories(gt, {"full": est, "lost": lost}, tmp_path / "traj.png", title="seq 09")
    decoded(out)
    decoded(plot_trajectories(None, {"full": est}, tmp_path / "traj2.png"))
    with pytest.raises(ValueError):
        plot_trajectories(gt[:, :3, 3], {}, tmp_path / "bad.png")


def test_outlier_mask(tmp_path):
    h, w = 48, 160
    yy, xx = np.mgrid[0:h, 0:w]
    image = (np.stack([xx, yy, xx + yy], axis=-1) % 256).astype(np.uint8)
    prior = (xx / w).astype(np.float32)
    prob = np.clip(prior + 0.2 * (yy / h), 0, 1)
    img = decoded(plot_outlier_mask(image, prior, prob, tmp_path / "mask.png", title="frame 12"))
    assert img.shape[0] > img.shape[1] * 0.5  # three panels stacked: taller than a single wide panel
    decoded(plot_outlier_mask(image[..., 0], prior, prob, tmp_path / "mask_gray.png"))
    with pytest.raises(ValueError):
        plot_outlier_mask(image, prior[:10], prob, tmp_path / "bad.png")


def test_point_cloud_uint8_float_and_subsampling(tmp_path):
    rng = np.random.default_rng(1)
    n = 5000
    pts = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-1, 1.5, n), rng.uniform(2, 30, n)])
    pts[:10] = np.nan
    cols_u8 = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    decoded(render_point_cloud(pts, cols_u8, tmp_path / "pc_u8.png"))
    decoded(render_point_cloud(pts, cols_u8 / 255.0, tmp_path / "pc_f.png", max_points=500))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        render_point_cloud(pts, cols_u8.astype(np.float64), tmp_path / "bad.png")
    empty = render_point_cloud(np.full((3, 3), np.nan), np.zeros((3, 3)), tmp_path / "pc_empty.png")
    assert mpimg.imread(str(empty)).shape[0] > 0
