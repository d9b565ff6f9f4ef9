"""``frontend-eval evaluate``: score any trajectory against ground truth (Zhou ATE on snippets, aligned ATE)."""

from __future__ import annotations

import json
import math

import click

from .common import handle_errors


def zhou_status(statuses) -> str:
    """'ok' when every window is defined, 'degenerate' when none is (or there are none), else 'partial'."""
    n_bad = sum(1 for st in statuses if st != "ok")
    if n_bad == 0 and len(statuses):
        return "ok"
    return "degenerate" if n_bad == len(statuses) else "partial"


def zhou_reason(per_snippet) -> str:
    """One line naming how many windows are degenerate and why ('' when none is)."""
    bad = per_snippet[per_snippet["status"] != "ok"]
    if bad.empty:
        return ""
    why = "; ".join(dict.fromkeys(bad["reason"]))
    return (f"{len(bad)} of {len(per_snippet)} windows degenerate, the first at frame {int(bad['start'].iloc[0])} "
            f"({why}); not averaged in")


def _num(x: float | None) -> float | None:
    """JSON-safe number: NaN/inf become null."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@click.command()
@click.option("--gt", "gt_path", type=click.Path(dir_okay=False, path_type=str), required=True,
              help="Ground-truth trajectory file (camera-to-world).")
@click.option("--est", "est_path", type=click.Path(dir_okay=False, path_type=str), required=True,
              help="Estimated trajectory file (camera-to-world), same format as --gt.")
@click.option("--format", "fmt", type=click.Choice(["kitti", "tum"]), default="kitti", show_default=True,
              help="kitti: 12 numbers a row, matched row by row; tum: 't x y z qx qy qz qw', matched by timestamp.")
@click.option("--snippet-length", type=click.IntRange(min=2), default=5, show_default=True,
              help="Length L of the snippets for the Zhou ATE (every window, stride 1: N-L+1 snippets).")
@click.option("--max-diff", type=float, default=0.02, show_default=True,
              help="TUM only: largest timestamp difference (s) when associating the two files (as associate.py).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@handle_errors
def evaluate(gt_path: str, est_path: str, fmt: str, snippet_length: int, max_diff: float, as_json: bool) -> None:
    """Score the trajectory EST against GT.

    \b
    Zhou ATE: SfMLearner's compute_ate on every length-L window (positions relative to the
      window's first frame; first positions made to coincide; scale = sum(g.p)/sum(p^2);
      sqrt(sum |s p - g|^2) / L, the first frame counted). Mean and population std over
      snippets. Not a true RMSE (it is RMSE/sqrt(L)); the true RMSE is shown beside it.
    sim(3) ATE RMSE: evo, Umeyama alignment with scale of the whole trajectory, then the
      RMSE of the translation errors. SE(3) ATE RMSE: the same without scale (TUM evaluate_ate).
    """
    import numpy as np

    from frontend_eval.errors import DataError
    from frontend_eval.evaluation.ate import (
        se3_ate,
        sim3_ate,
        summarise,
        zhou_ate_snippets,
    )
    from frontend_eval.trajectory_io import associate, read_trajectory

    t_gt, gt = read_trajectory(gt_path, fmt)
    t_est, est = read_trajectory(est_path, fmt)
    if fmt == "kitti":
        if len(est) != len(gt):
            raise DataError(est_path, f"has {len(est)} poses but the ground truth {gt_path} has {len(gt)}: "
                                      "KITTI-format files are matched row by row")
    else:
        pairs = associate(t_gt, t_est, max_difference=max_diff)
        if len(pairs) < 2:
            raise DataError(est_path, f"only {len(pairs)} timestamps match {gt_path} within {max_diff} s")
        gi, ei = np.array(pairs).T
        gt, est = gt[gi], est[ei]
    if len(gt) < snippet_length:
        raise DataError(est_path, f"{len(gt)} matched poses are fewer than one snippet of length {snippet_length}")

    per_snippet = zhou_ate_snippets(gt, est, length=snippet_length, stride=1)
    stats = summarise(per_snippet["zhou_ate"].to_numpy())
    stats_rmse = summarise(per_snippet["zhou_ate_rmse"].to_numpy())
    sim3 = sim3_ate(gt, est)
    se3 = se3_ate(gt, est)
    statuses = per_snippet["status"].tolist()
    result = {
        "n_snippets": len(per_snippet),
        "n_failed_snippets": int(stats.n_failed),
        "n_degenerate_snippets": sum(1 for st in statuses if st != "ok"),
        "zhou_status": zhou_status(statuses),
        "zhou_reason": zhou_reason(per_snippet),
        "zhou_ate_mean": _num(stats.mean),
        "zhou_ate_std": _num(stats.std),
        "zhou_ate_rmse_mean": _num(stats_rmse.mean),
        "zhou_ate_rmse_std": _num(stats_rmse.std),
        "sim3_ate_rmse": _num(sim3.rmse),
        "sim3_scale": _num(sim3.scale),
        "sim3_status": sim3.status,
        "se3_ate_rmse": _num(se3.rmse),
        "se3_status": se3.status,
        "n_poses": len(gt),
    }
    if as_json:
        click.echo(json.dumps(result, indent=2))
        return

    def fmt_num(x):
        return "n/a" if x is None else f"{x:.6f}"

    click.echo(f"poses matched: {len(gt)} ({fmt})")
    click.echo(f"snippets of {snippet_length} frames: {result['n_snippets']}"
               + (f" ({result['n_failed_snippets']} undefined, not averaged in)" if result["n_failed_snippets"]
                  else ""))
    if result["zhou_status"] != "ok":
        click.echo(f"Zhou ATE {result['zhou_status']}: {result['zhou_reason']}")
    click.echo(f"Zhou ATE (SfMLearner)   mean {fmt_num(result['zhou_ate_mean'])}  "
               f"std {fmt_num(result['zhou_ate_std'])}")
    click.echo(f"Zhou ATE, true RMSE     mean {fmt_num(result['zhou_ate_rmse_mean'])}  "
               f"std {fmt_num(result['zhou_ate_rmse_std'])}")
    for label, r in (("sim(3)", sim3), ("SE(3) ", se3)):
        if r.status == "ok":
            extra = f"  (scale {r.scale:.6f})" if label == "sim(3)" else ""
            click.echo(f"{label} ATE RMSE         {r.rmse:.6f} m{extra}")
        else:
            click.echo(f"{label} ATE RMSE         n/a: {r.reason}")
