"""The GPU-ready training loop: batches built by DataLoader worker processes give the same run as batches built in
the training process, AMP changes nothing on the CPU (and trains on CUDA in 16 bits, skipped without a GPU), the
task interface (make_batch / loss_on), and the new settings' errors."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pandas as pd
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.config import config_from_dict
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.networks.checkpoint import load_checkpoint
from frontend_eval.training import TrainingParams, TrainingWindows, train
from frontend_eval.training.depth import DepthTask
from frontend_eval.training.precision import Precision, precision_for
from frontend_eval.training.semantic import SemanticTask
from frontend_eval.training.windows import LabelledFrames
from tests.support.data import tiny_street

H, W = 64, 208
#: 1 epoch of 3 steps of the tiny networks
TINY = TrainingParams(width=0.125, batch_size=2, steps_per_epoch=3, epochs=1, learning_rate=1e-3)
TIMING = ("seconds", "steps_per_second")  # the only losses.csv columns that may differ between two runs


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """A 6-frame synthetic street at 64x208 (support.data.tiny_street)."""
    return tiny_street(tmp_path_factory.mktemp("workers_street"), H, W)


def _weights(out) -> dict[str, torch.Tensor]:
    data = load_checkpoint(out)
    return {**data["state_dict"], **{f"pose.{k}": v for k, v in (data.get("pose_state_dict") or {}).items()}}


def _assert_same_run(a, b) -> None:
    """The same losses.csv (every column but the timings, exactly) and the same weights (bit for bit)."""
    la, lb = pd.read_csv(a / "losses.csv"), pd.read_csv(b / "losses.csv")
    assert list(la.columns) == list(lb.columns)
    cols = [c for c in la.columns if c not in TIMING]
    pd.testing.assert_frame_equal(la[cols], lb[cols], check_exact=True)
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


@pytest.mark.parametrize("model", ["depth", "semantic"])
def test_workers_give_the_same_run_as_the_main_process(street, tmp_path, model):
    """workers=2 (a DataLoader over the epoch's batches, forked workers) == workers=0: losses.csv values and weights
    exactly; losses.csv logs the epoch's steps/s."""
    _, seqs = street
    train(model, seqs, TINY, tmp_path / "w0", progress=False)
    train(model, seqs, dataclasses.replace(TINY, workers=2), tmp_path / "w2", progress=False)
    _assert_same_run(tmp_path / "w0", tmp_path / "w2")
    log = pd.read_csv(tmp_path / "w2" / "losses.csv")
    assert "steps_per_second" in log.columns
    sps = float(log["steps_per_second"].iloc[0])
    assert sps > 0 and sps == pytest.approx(3 / float(log["seconds"].iloc[0]), rel=1e-2)
    assert load_checkpoint(tmp_path / "w2")["training"]["workers"] == 2


def test_amp_on_the_cpu_changes_nothing(street, tmp_path):
    """amp=True on the CPU is float32 (no autocast, no GradScaler): the same numbers as amp=False, bit for bit."""
    _, seqs = street
    assert precision_for(torch.device("cpu"), True) == Precision()
    train("depth", seqs, dataclasses.replace(TINY, amp=True), tmp_path / "amp", progress=False)
    train("depth", seqs, dataclasses.replace(TINY, amp=False), tmp_path / "fp32", progress=False)
    _assert_same_run(tmp_path / "amp", tmp_path / "fp32")
    saved = load_checkpoint(tmp_path / "amp")
    assert saved["precision"] == "float32" and "scaler" not in saved


def test_resume_may_change_workers_and_amp(street, tmp_path):
    """workers and amp do not change a CPU run, so --resume accepts other values of them."""
    _, seqs = street
    train("depth", seqs, dataclasses.replace(TINY, steps_per_epoch=1), tmp_path, progress=False)
    res = train("depth", seqs, dataclasses.replace(TINY, steps_per_epoch=1, epochs=2, workers=1, amp=False), tmp_path,
                progress=False, resume=True)
    assert res.epochs == 2 and list(res.log["epoch"]) == [1, 2]


def test_worker_data_error_reaches_the_caller_as_itself(street, tmp_path, monkeypatch):
    """A DataError raised while a worker builds a batch is raised by train() as that DataError (the CLI's one-line
    error, exit 2), not as DataLoader's RuntimeError; the workers are shut down."""
    _, seqs = street

    def broken(self, indices, flips=None):
        raise DataError(self.sequences[0].root, "frame unreadable (test)")

    monkeypatch.setattr(TrainingWindows, "batch", broken)  # the forked workers inherit it
    with pytest.raises(DataError, match="frame unreadable") as e:
        train("depth", seqs, dataclasses.replace(TINY, workers=2), tmp_path, progress=False)
    assert str(seqs[0].root) in str(e.value)


def test_task_interface_make_batch_and_loss_on(street):
    """make_batch: a tuple of CPU tensors, a pure function of (indices, flips), built the same from a pickled copy of
    task.data; loss(indices, flips, step) == loss_on(make_batch(indices, flips), step)."""
    _, seqs = street
    dev = torch.device("cpu")
    for task in (DepthTask(TrainingWindows(seqs), TINY, dev), SemanticTask(LabelledFrames(seqs), TINY, dev)):
        idx, flips = np.array([1, 0]), np.array([True, False])
        batch = task.make_batch(idx, flips)
        assert isinstance(batch, tuple) and all(isinstance(t, torch.Tensor) and t.device == dev for t in batch)
        again = task.make_batch(idx, flips)
        copy = pickle.loads(pickle.dumps(task.data))
        task.data, original = copy, task.data
        from_copy = task.make_batch(idx, flips)
        task.data = original
        for a, b, c in zip(batch, again, from_copy):
            assert torch.equal(a, b) and torch.equal(a, c)
        torch.manual_seed(0)
        loss, parts = task.loss(idx, flips, step=5)
        loss_on, parts_on = task.loss_on(batch, 5)
        assert torch.equal(loss, loss_on) and parts == parts_on
        assert loss.dtype == torch.float32 and set(task.log_columns) >= set(parts)


def test_new_settings_are_validated():
    """workers: an integer >= 0; amp: a boolean; both named in the error, from Python, YAML and the CLI."""
    with pytest.raises(ValueError, match=r"training.workers must be an integer >= 0, got -1"):
        TrainingParams(workers=-1)
    with pytest.raises(ValueError, match=r"training.workers must be an integer >= 0, got 1.5"):
        TrainingParams(workers=1.5)
    with pytest.raises(ValueError, match=r"training.workers must be an integer >= 0, got True"):
        TrainingParams(workers=True)
    with pytest.raises(ValueError, match=r"training.amp must be true or false, got 'yes'"):
        TrainingParams(amp="yes")
    with pytest.raises(ConfigError, match="workers"):
        config_from_dict({"training": {"workers": -2}})
    with pytest.raises(ConfigError, match="amp"):
        config_from_dict({"training": {"amp": "sometimes"}})
    assert config_from_dict({"training": {"workers": 3, "amp": False}}).training.workers == 3
    res = CliRunner().invoke(main, ["train", "--data", ".", "--out", "o", "--workers", "-1"])
    assert res.exit_code == 2 and "--workers" in res.output


def test_cli_workers_and_no_amp(street, tmp_path):
    """`train --workers 2 --no-amp` overrides training.workers and training.amp (recorded in the checkpoint)."""
    root, _ = street
    cfg = tmp_path / "c.yaml"
    cfg.write_text("dataset: {height: 64, width: 208}\n"
                   "training: {width: 0.125, batch_size: 2, steps_per_epoch: 2, epochs: 1, workers: 0}\n")
    res = CliRunner().invoke(main, ["train", "--config", str(cfg), "--data", str(root), "--out", str(tmp_path / "o"),
                                    "--quiet", "--workers", "2", "--no-amp"])
    assert res.exit_code == 0, res.output
    saved = load_checkpoint(tmp_path / "o")
    assert saved["training"]["workers"] == 2 and saved["training"]["amp"] is False


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU: AMP (autocast + GradScaler) only runs "
                                                          "on CUDA; on the CPU amp is ignored (tested above)")
@pytest.mark.parametrize("model", ["depth", "semantic"])
def test_cuda_amp_trains_in_16_bits(street, tmp_path, model):
    """On CUDA with amp (and pinned batches from 2 workers): the networks run in bfloat16 (float16 + GradScaler on
    GPUs before compute capability 8), the loss stays float32, the run's losses are finite and near the float32
    run's, and the checkpoint records the precision."""
    _, seqs = street
    dev = torch.device("cuda")
    prec = precision_for(dev, True)
    assert prec.dtype in (torch.bfloat16, torch.float16) and prec.scaled == (prec.dtype == torch.float16)
    task = (DepthTask(TrainingWindows(seqs), TINY, dev) if model == "depth"
            else SemanticTask(LabelledFrames(seqs), TINY, dev))
    with prec.autocast():
        loss, _ = task.loss([0, 1], [False, True])
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    p = dataclasses.replace(TINY, workers=2)
    amp = train(model, seqs, p, tmp_path / "amp", device="cuda", progress=False).log
    fp32 = train(model, seqs, dataclasses.replace(p, amp=False), tmp_path / "fp32", device="cuda",
                 progress=False).log
    assert np.isfinite(amp["total"]).all()
    assert float(amp["total"].iloc[0]) == pytest.approx(float(fp32["total"].iloc[0]), rel=0.1)
    saved = load_checkpoint(tmp_path / "amp")
    assert saved["precision"] == prec.name and ("scaler" in saved) == prec.scaled
    assert load_checkpoint(tmp_path / "fp32")["precision"] == "float32"
