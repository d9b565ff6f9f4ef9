"""Turn a `frontend-eval train` checkpoint into the shipped network file: weights in float16, no optimiser or
PoseNet state, the training record kept; prints the file's size and SHA-256 for ``frontend_eval/models/registry.py``
and how far float16 moves the predictions on a few frames.

    python scripts/cnn/ship.py CKPT frontend_eval/models/kitti_small.pt [--check-data DIR --check-sequence NAME]
                               [--reference tests/data/kitti_small_reference]

``--reference DIR`` writes DIR/reference.npz: the float32 checkpoint's inverse depth and mask (stored as float16) on
DIR/frame.png (gray, at the network's resolution), which tests/predictors/test_shipped_model.py compares the shipped
float16 weights against.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from frontend_eval.models.registry import sha256_of
from frontend_eval.networks.checkpoint import build_network, load_checkpoint, save_checkpoint

KEEP = ("model", "architecture", "resolution", "class_names", "epoch", "step", "training", "data", "init",
        "frontend_eval_version")


def shipped_content(data: dict) -> dict:
    """The checkpoint's entries worth shipping, with the DispNet weights in float16."""
    out = {k: data[k] for k in KEEP if k in data}
    out["state_dict"] = {k: (v.half() if v.is_floating_point() else v) for k, v in data["state_dict"].items()}
    return out


def float16_drift(full: dict, half_path: Path, data_dir: str, sequence: str, frames=(0, 40, 80)) -> float:
    """Largest |log inv_depth| difference between the float32 and the shipped float16 weights on ``frames``."""
    from frontend_eval.datasets import open_dataset

    seq = open_dataset(data_dir, size=tuple(full["resolution"])).sequence(sequence)
    a, b = build_network(full), build_network(load_checkpoint(half_path))
    worst = 0.0
    with torch.no_grad():
        for i in frames:
            x = torch.from_numpy(np.ascontiguousarray(seq[i].color.transpose(2, 0, 1)))[None].float()
            da, db = a(x)["disp"], b(x)["disp"]
            worst = max(worst, float((da.log() - db.log()).abs().max()))
    return worst


def write_reference(full: dict, folder: Path) -> None:
    """folder/reference.npz: the float32 network's inverse depth and mask on folder/frame.png."""
    import cv2

    gray = cv2.imread(str(folder / "frame.png"), cv2.IMREAD_UNCHANGED)
    x = torch.from_numpy(gray.astype(np.float32) / 255.0)[None, None].expand(1, 3, *gray.shape).contiguous()
    with torch.no_grad():
        out = build_network(full)(x)
    np.savez_compressed(folder / "reference.npz", inv_depth=out["disp"][0, 0].numpy().astype(np.float16),
                        mask=out["mask"][0, 0].numpy().astype(np.float16))
    print(f"wrote {folder / 'reference.npz'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("out")
    ap.add_argument("--check-data", default=None)
    ap.add_argument("--check-sequence", default=None)
    ap.add_argument("--reference", default=None)
    args = ap.parse_args()
    full = load_checkpoint(args.checkpoint, model="depth")
    out = Path(args.out)
    save_checkpoint(out, shipped_content(full))
    print(f"{out}: {out.stat().st_size / 1e6:.2f} MB, sha256 {sha256_of(out)}")
    if args.reference:
        write_reference(full, Path(args.reference))
    if args.check_data:
        drift = float16_drift(full, out, args.check_data, args.check_sequence)
        print(f"float16 vs float32: max |d log inv_depth| = {drift:.2e}")


if __name__ == "__main__":
    main()
