"""``frontend-eval info ROOT``: what the reader sees in a dataset folder."""

from __future__ import annotations

import json

import click

from .common import handle_errors, kind_option


@click.command()
@click.argument("root", type=click.Path(file_okay=False, path_type=str))
@kind_option
@click.option("--height", type=int, default=None, help="Working image height (default: 128 KITTI, 240 ScanNet/TUM).")
@click.option("--width", type=int, default=None, help="Working image width (default: 416 KITTI, 320 ScanNet/TUM).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@handle_errors
def info(root: str, kind: str | None, height: int | None, width: int | None, as_json: bool) -> None:
    """Describe the dataset at ROOT: kind, sequences, frame counts, working resolution, intrinsics at that
    resolution, and which ground truth (poses, depth, semantics) is present.

    \b
    Examples:
      frontend-eval info ~/data/kitti_odometry
      frontend-eval info /data/scannet/scans --kind scannet --json
    """
    from frontend_eval.datasets import open_dataset

    size = None
    if (height is None) != (width is None):
        raise click.UsageError("give both --height and --width, or neither")
    if height is not None:
        if height < 8 or width < 8:
            raise click.UsageError("--height and --width must be at least 8 pixels")
        size = (height, width)
    dataset = open_dataset(root, kind=kind, size=size)
    infos = [seq.info().as_dict() for seq in dataset.sequences()]
    if as_json:
        click.echo(json.dumps({"kind": dataset.kind, "root": str(dataset.root), "sequences": infos}, indent=2))
        return
    click.echo(f"{dataset.root}: {dataset.kind}, {len(infos)} sequence(s)")
    header = f"{'sequence':<28} {'frames':>6} {'HxW':>9} {'fx':>9} {'fy':>9} {'cx':>8} {'cy':>8}  ground truth"
    click.echo(header)
    for s in infos:
        gt = [k for k, flag in (("poses", s["has_poses"]), ("depth", s["has_depth"]), ("semantics", s["has_semantics"]))
              if flag]
        click.echo(
            f"{s['name']:<28} {s['frames']:>6} {str(s['height']) + 'x' + str(s['width']):>9} "
            f"{s['fx']:>9.3f} {s['fy']:>9.3f} {s['cx']:>8.3f} {s['cy']:>8.3f}  {', '.join(gt) or 'none'}"
        )
