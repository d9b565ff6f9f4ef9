"""`frontend-eval train` under torchrun (DistributedDataParallel over 2 gloo processes on the CPU): the same run as
one process with the same config and global batch (weights and losses.csv to float tolerance) for the three tasks,
checkpoints that load and --resume in one process and back, and the global batch that must split evenly."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import torch.distributed
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.errors import ConfigError
from frontend_eval.networks.checkpoint import build_network, build_posenet, load_checkpoint
from frontend_eval.training import TrainingParams, epoch_order, train
from frontend_eval.training import distributed as dist
from frontend_eval.training.labels import make_depth_labels
from tests.support import REPO
from tests.support.data import tiny_street

pytestmark = pytest.mark.skipif(
    not (torch.distributed.is_available() and torch.distributed.is_gloo_available()),
    reason="needs torch.distributed with the gloo backend (multi-process training on the CPU)")

H, W = 64, 208
NPROC = 2
#: the smallest networks, 3 steps of a global batch of 2 windows (1 per process) per epoch
TINY = TrainingParams(width=0.125, batch_size=2, steps_per_epoch=3, epochs=1, learning_rate=1e-3)
CONFIG = ("dataset: {height: 64, width: 208}\n"
          "training: {width: 0.125, batch_size: 2, steps_per_epoch: 3, learning_rate: 0.001}\n")
TIMING = ("seconds", "steps_per_second")  # the losses.csv columns that differ between any two runs
ATOL, RTOL = 1e-5, 1e-4
TORCHRUN_ENV = ("WORLD_SIZE", "RANK", "LOCAL_RANK", "LOCAL_WORLD_SIZE", "GROUP_RANK", "MASTER_ADDR", "MASTER_PORT")


def _torchrun(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """``python -m torch.distributed.run --standalone --nproc_per_node 2 ARGS`` (torchrun), one torch thread each,
    a 60 s collective timeout; torchrun and its workers are killed together after ``timeout`` seconds."""
    env = {k: v for k, v in os.environ.items() if k not in TORCHRUN_ENV}
    env.update(OMP_NUM_THREADS="1", FRONTEND_EVAL_DIST_TIMEOUT="60")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(NPROC), *args]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"torchrun ran past {timeout} s: {err[-4000:]}")
    assert proc.returncode == 0, err[-4000:]
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _weights(out) -> dict[str, torch.Tensor]:
    data = load_checkpoint(out)
    return {**data["state_dict"], **{f"pose.{k}": v for k, v in (data.get("pose_state_dict") or {}).items()}}


def _assert_close_runs(a: Path, b: Path, checkpoint_a: str = "last.pt", epochs: int | None = None) -> None:
    """losses.csv values (all but the timings; the first ``epochs`` rows of ``a``) and the weights of
    ``a/checkpoint_a`` and ``b/last.pt`` equal to float tolerance, under the same names."""
    la, lb = pd.read_csv(a / "losses.csv"), pd.read_csv(b / "losses.csv")
    if epochs is not None:
        la = la[la["epoch"] <= epochs]
    assert list(la.columns) == list(lb.columns) and len(la) == len(lb)
    cols = [c for c in la.columns if c not in TIMING]
    pd.testing.assert_frame_equal(la[cols].reset_index(drop=True), lb[cols], check_exact=False, atol=ATOL, rtol=RTOL)
    wa, wb = _weights(a / checkpoint_a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], atol=ATOL, rtol=RTOL, msg=k)


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 6-frame synthetic street at 64x208 (support.data.tiny_street)."""
    return tiny_street(tmp_path_factory.mktemp("ddp_street"), H, W)


@pytest.fixture(scope="module")
def single(street, tmp_path_factory):
    """The reference: 3 epochs of depth training in this process (epoch_0001.pt .. epoch_0003.pt)."""
    _, seqs = street
    out = tmp_path_factory.mktemp("ddp_single")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train("depth", seqs, dataclasses.replace(TINY, epochs=3), out, progress=False)
    finally:
        torch.set_num_threads(before)
    return out


@pytest.fixture(scope="module")
def two(street, tmp_path_factory):
    """Epoch 1 of the same run by `torchrun --nproc_per_node 2 -m frontend_eval.cli.main train` (CLI, stderr)."""
    root, _ = street
    base = tmp_path_factory.mktemp("ddp_two")
    (base / "c.yaml").write_text(CONFIG)
    res = _torchrun("-m", "frontend_eval.cli.main", "train", "--config", str(base / "c.yaml"), "--data", str(root),
                    "--epochs", "1", "--quiet", "--out", str(base / "o"))
    return base, res.stderr


def test_two_processes_train_as_one(single, two):
    """2 DDP processes, a global batch of 2 (1 each): losses.csv and weights of epoch 1 as in one process; only
    rank 0 printed; the checkpoint holds plain state_dicts (no DDP ``module.`` prefix)."""
    base, stderr = two
    _assert_close_runs(single, base / "o", "epoch_0001.pt", epochs=1)
    assert stderr.count("training the depth network") == 1 and "2 torchrun processes" in stderr
    assert stderr.count("epoch 1/1:") == 1  # rank 0's epoch line only
    saved = load_checkpoint(base / "o")
    assert not any(k.startswith("module.") for k in [*saved["state_dict"], *saved["pose_state_dict"]])
    assert saved["epoch"] == 1 and saved["step"] == 3 and "optimizer" in saved
    assert (base / "o" / "samples" / "epoch_0001.png").is_file() and (base / "o" / "epoch_0001.pt").is_file()


def test_ddp_checkpoint_loads_and_resumes_in_one_process(street, single, two, tmp_path):
    """The DDP run's checkpoints build the networks in one process, and `train --resume` in one process continues
    it for epoch 2 exactly as the single-process run went on."""
    root, _ = street
    base, _ = two
    build_network(load_checkpoint(base / "o" / "epoch_0001.pt"))
    build_posenet(load_checkpoint(base / "o"))
    shutil.copytree(base / "o", tmp_path / "o")
    res = CliRunner().invoke(main, ["train", "--config", str(base / "c.yaml"), "--data", str(root), "--out",
                                    str(tmp_path / "o"), "--quiet", "--epochs", "2", "--resume"])
    assert res.exit_code == 0, res.output
    _assert_close_runs(single, tmp_path / "o", "epoch_0002.pt", epochs=2)


def test_resume_under_torchrun_and_the_other_tasks(street, single, tmp_path):
    """One torchrun world trains: epoch 3 of the run above from a one-process last.pt (--resume, 1 DataLoader
    worker per process), the semantic network (cross-entropy and pixel accuracy over labelled pixels of the whole
    batch), and depth from labels with photometric augmentation (each process's share drawn as in the batch) --
    each as one process trains it."""
    root, seqs = street
    train("depth", seqs, dataclasses.replace(TINY, epochs=2), tmp_path / "depth", progress=False)  # last.pt: epoch 2
    runs = [
        {"model": "depth", "params": dataclasses.asdict(dataclasses.replace(TINY, epochs=3, workers=1)),
         "out": str(tmp_path / "depth"), "resume": True},
        {"model": "semantic", "params": dataclasses.asdict(dataclasses.replace(TINY, batch_size=4, steps_per_epoch=2)),
         "out": str(tmp_path / "semantic")},
        {"model": "depth", "params": dataclasses.asdict(dataclasses.replace(
            TINY, batch_size=4, steps_per_epoch=2, supervision="labels", augment=1.0)),
         "out": str(tmp_path / "labels"), "labels": "ground-truth"},
    ]
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"root": str(root), "height": H, "width": W, "runs": runs}))
    _torchrun(str(REPO / "tests" / "training" / "ddp_worker.py"), str(spec))
    _assert_close_runs(single, tmp_path / "depth", "epoch_0003.pt")
    for r in runs[1:]:
        ref = tmp_path / (Path(r["out"]).name + "_single")
        labels = make_depth_labels(r["labels"]) if r.get("labels") else None
        train(r["model"], seqs, TrainingParams(**r["params"]), ref, progress=False, labels=labels)
        _assert_close_runs(ref, Path(r["out"]))


def test_batch_not_divisible_by_the_processes(street, tmp_path, monkeypatch):
    """batch_size 3 over 2 processes: exit 2 and one error line naming both numbers (rank 0), before any work;
    the other ranks exit 2 silently; train() itself refuses too."""
    root, seqs = street
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG.replace("batch_size: 2", "batch_size: 3"))
    args = ["train", "--config", str(cfg), "--data", str(root), "--out", str(tmp_path / "o"), "--quiet"]
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("RANK", "0")
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == ["error: training.batch_size 3 is not divisible by the 2 torchrun "
                                               "processes (WORLD_SIZE): it is the global batch, split evenly over "
                                               "them"]
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2 and res.output == ""
    with pytest.raises(ConfigError, match="batch_size 3 .* 2 torchrun processes"):
        train("depth", seqs, dataclasses.replace(TINY, batch_size=3), tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def test_world_and_share_helpers():
    """World from torchrun's environment (none: one process); the ranks' contiguous shares of a global batch are
    disjoint and together the single-process batch, in order."""
    assert dist.World.from_env({}) == dist.World() and not dist.World().distributed
    assert dist.World.from_env({"WORLD_SIZE": "1", "RANK": "junk"}) == dist.World()
    w = dist.World.from_env({"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1"})
    assert (w.rank, w.local_rank, w.size, w.distributed, w.is_rank0) == (3, 1, 4, True, False)
    with pytest.raises(ConfigError, match="RANK=4"):
        dist.World.from_env({"WORLD_SIZE": "4", "RANK": "4"})
    order, flips = epoch_order(10, 3, 4, seed=7, epoch=2, flip=True)
    shares = [dist.share_of(order, flips, dist.World(r, r, 2)) for r in range(2)]
    assert all(o.shape == (3, 2) for o, _ in shares)
    np.testing.assert_array_equal(np.concatenate([o for o, _ in shares], axis=1), order)
    np.testing.assert_array_equal(np.concatenate([f for _, f in shares], axis=1), flips)
    dist.check_batch(4, dist.World(0, 0, 2))
    with pytest.raises(ConfigError, match="batch_size 6 is not divisible by the 4"):
        dist.check_batch(6, dist.World(0, 0, 4))
    assert dist.shared_denominator(torch.tensor(0.0), 1.0) == 1.0 and not dist.sharing()
    assert dist.device_for(torch.device("cpu"), w) == torch.device("cpu")
