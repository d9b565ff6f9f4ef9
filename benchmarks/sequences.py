"""The frames a benchmark times: a dataset folder's sequence (``--data``, ``--sequence``), or a synthetic street
rendered into a temporary folder when no folder is given."""

from __future__ import annotations

import argparse
from pathlib import Path

from frontend_eval.datasets import open_dataset
from frontend_eval.datasets.base import Sequence, image_size


def add_data_arguments(ap: argparse.ArgumentParser) -> None:
    """--data DIR (default: a synthetic street made here) and --sequence NAME (default: the folder's first)."""
    ap.add_argument("--data", default=None, help="a dataset folder (default: a synthetic street made here)")
    ap.add_argument("--sequence", default=None)


def open_sequence(args: argparse.Namespace, tmp: str | Path, frames: int, height: int, width: int,
                  own_size: bool = False) -> Sequence:
    """``args.sequence`` of ``args.data``, or a synthetic street of ``frames`` frames at height x width (seed 9) in
    ``tmp``; at the working resolution, or with ``own_size`` at the images' own size."""
    root = Path(args.data) if args.data else Path(tmp) / "street"
    if args.data is None:
        from frontend_eval.datasets.synthetic import generate

        generate("street", root, frames=frames, seed=9, height=height, width=width)
    ds = open_dataset(root)
    name = args.sequence or ds.sequence_names[0]
    seq = ds.sequence(name)
    if not own_size:
        return seq
    images = getattr(seq, "images", None)
    size = image_size(images[0]) if images else (seq.height, seq.width)
    return open_dataset(root, size=size).sequence(name)
