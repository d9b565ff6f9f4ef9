"""``frontend-eval synth``: render a synthetic sequence in a real dataset layout."""

from __future__ import annotations

import time

import click

from .common import handle_errors


@click.command()
@click.option("--scene", type=click.Choice(["street", "room"]), required=True,
              help="street: KITTI odometry layout with moving cars; room: ScanNet export layout, hand-held motion.")
@click.option("--frames", type=click.IntRange(min=2), default=60, show_default=True,
              help="Number of frames (at most 100000, where memory becomes the limit; refused up front, too, when "
                   "OUT's disk has less free space than the render would write).")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (same seed, same bytes).")
@click.option("--height", type=click.IntRange(min=16), default=None,
              help="Image height (default 128 street, 240 room).")
@click.option("--width", type=click.IntRange(min=16), default=None, help="Image width (default 416 street, 320 room).")
@click.option("--name", default=None, help="Sequence name (default: <scene>_s<seed>).")
@click.option("--traffic/--no-traffic", default=True, show_default=True,
              help="street: render the moving cars (--no-traffic: the same street with nothing moving).")
@click.argument("out", type=click.Path(file_okay=False, path_type=str))
@handle_errors
def synth(scene: str, frames: int, seed: int, height: int | None, width: int | None, name: str | None, traffic: bool,
          out: str) -> None:
    """Render a synthetic sequence into OUT, with exact ground truth (poses, depth, semantics, moving-object masks),
    in the layout the readers load unchanged.

    \b
    Examples:
      frontend-eval synth --scene street --frames 60 --seed 1 /tmp/s && frontend-eval info /tmp/s
      frontend-eval synth --scene room --frames 90 --seed 2 /tmp/r
      frontend-eval synth --scene street --no-traffic --frames 60 --seed 5 /tmp/static
    """
    from frontend_eval.datasets.synthetic import generate

    if not traffic and scene != "street":
        raise click.UsageError("--no-traffic applies to --scene street only")
    t0 = time.perf_counter()
    folder = generate(scene, out, frames=frames, seed=seed, height=height, width=width, name=name, traffic=traffic)
    click.echo(f"wrote {frames} {scene} frames to {folder} in {time.perf_counter() - t0:.1f} s")
