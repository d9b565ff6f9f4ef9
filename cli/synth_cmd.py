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
@click.option("--rotation", type=click.FloatRange(0.0, 12.0), default=0.0, show_default=True, metavar="DEG",
              help="Fast hand-held rotation: median inter-frame rotation of DEG degrees a frame (at most 12; never "
                   "above 15 in any frame), yaw sweeps with pitch, roll and jitter; 0 = the scene's own motion.")
@click.option("--exposure-jumps", is_flag=True, default=False,
              help="Sudden auto-exposure steps every 8-20 frames: gain x0.6-0.8 or x1.25-1.6, offset +-0.03 "
                   "(exposure_gt.txt holds the true gain and offset).")
@click.option("--motion-blur", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True, metavar="S",
              help="Motion blur: the shutter is open for the share S of the frame interval (each image averages 3-8 "
                   "renders between this frame's pose and the next's; depth, labels and pose of the exposure start); "
                   "0 = sharp.")
@click.option("--lead-car", is_flag=True, default=False,
              help="street: a van driving ahead in the camera's lane at the camera's speed (nearly still in the "
                   "image, 10-18 % of its pixels), in dynamic_gt.")
@click.option("--low-texture", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True, metavar="F",
              help="Remove the share F of texture contrast from large surfaces (road, pavement, grass, facades; "
                   "walls, floor, ceiling); 1 = flat-shaded.")
@click.argument("out", type=click.Path(file_okay=False, path_type=str))
@handle_errors
def synth(scene: str, frames: int, seed: int, height: int | None, width: int | None, name: str | None, traffic: bool,
          rotation: float, exposure_jumps: bool, motion_blur: float, lead_car: bool, low_texture: float,
          out: str) -> None:
    """Render a synthetic sequence into OUT, with exact ground truth (poses, depth, semantics, moving-object masks),
    in the layout the readers load unchanged.

    \b
    Examples:
      frontend-eval synth --scene street --frames 60 --seed 1 /tmp/s && frontend-eval info /tmp/s
      frontend-eval synth --scene room --frames 90 --seed 2 /tmp/r
      frontend-eval synth --scene street --no-traffic --frames 60 --seed 5 /tmp/static
      frontend-eval synth --scene room --rotation 8 --motion-blur 0.5 --exposure-jumps --frames 60 /tmp/hard
      frontend-eval synth --scene street --lead-car --low-texture 0.8 --frames 60 /tmp/lead
    """
    from frontend_eval.datasets.synthetic import Hardness, HardnessError, generate

    if not traffic and scene != "street":
        raise click.UsageError("--no-traffic applies to --scene street only")
    if lead_car and scene != "street":
        raise click.UsageError("--lead-car applies to --scene street only")
    try:
        hardness = Hardness(rotation=rotation, exposure_jumps=exposure_jumps, motion_blur=motion_blur,
                            lead_car=lead_car, low_texture=low_texture)
    except HardnessError as exc:
        raise click.BadParameter(str(exc), param_hint="'--" + exc.option.replace("_", "-") + "'") from None
    t0 = time.perf_counter()
    folder = generate(scene, out, frames=frames, seed=seed, height=height, width=width, name=name, traffic=traffic,
                      hardness=hardness)
    click.echo(f"wrote {frames} {scene} frames to {folder} in {time.perf_counter() - t0:.1f} s")
