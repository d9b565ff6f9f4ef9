"""Run by tests/training/test_distributed.py under torchrun: ``python ddp_worker.py SPEC.json`` trains, in every
process, the runs the JSON file lists ({"root", "height", "width", "runs": [{"model", "params", "out", "resume",
"labels"}]}) with ``frontend_eval.training.train``, one after the other in the same torchrun world: the process
group is initialised once here and reused by every train() (re-initialising the default group in one torchrun
process is not reliable: its keys in torchrun's store are reused)."""

from __future__ import annotations

import json
import sys

import torch

from frontend_eval.datasets import open_dataset
from frontend_eval.training import TrainingParams, train
from frontend_eval.training import distributed as dist
from frontend_eval.training.labels import make_depth_labels


def run(spec: dict) -> None:
    """Every run of ``spec`` (the test does the same in one process)."""
    ds = open_dataset(spec["root"], size=(spec["height"], spec["width"]))
    seqs = [ds.sequence(n) for n in ds.sequence_names]
    for r in spec["runs"]:
        labels = make_depth_labels(r["labels"]) if r.get("labels") else None
        train(r["model"], seqs, TrainingParams(**r["params"]), r["out"], resume=r.get("resume", False),
              progress=False, labels=labels)


if __name__ == "__main__":
    with open(sys.argv[1]) as f:
        spec = json.load(f)
    created = dist.init(dist.World.from_env(), torch.device("cpu"))
    try:
        run(spec)
    finally:
        dist.teardown(created)
