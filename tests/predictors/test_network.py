"""The network predictor (network:CKPT, checkpoints and TorchScript) and ``frontend-eval predict``."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main
from torch import nn

from frontend_eval.datasets import open_dataset
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.networks.checkpoint import (
    build_network,
    load_checkpoint,
    save_checkpoint,
)
from frontend_eval.networks.dispnet import DispNet
from frontend_eval.predictors import (
    NetworkPredictor,
    NetworkPredictorParams,
    make_predictor,
    predictor_params,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit is deprecated in torch 2.x

H, W = 32, 104
FRAMES = 3


# ---------------------------------------------------------------------------------------------------------------
# fixtures and helpers


@pytest.fixture(scope="module", autouse=True)
def _one_thread(one_torch_thread):
    """Small convolutions run fastest on one thread (tests/conftest.py: one_torch_thread)."""


@pytest.fixture(scope="module")
def street_root(tmp_path_factory):
    synthetic = pytest.importorskip("frontend_eval.datasets.synthetic")
    root = tmp_path_factory.mktemp("street")
    synthetic.generate("street", root, frames=FRAMES, seed=3, height=H, width=W)
    return root


@pytest.fixture(scope="module")
def street(street_root):
    return open_dataset(street_root, size=(H, W)).sequences()[0]


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "small.yaml"
    path.write_text(f"dataset:\n  height: {H}\n  width: {W}\n")
    return path


def _depth_net(seed=0, width=0.125):
    torch.manual_seed(seed)
    return DispNet(width=width).eval()


def _semantic_net(n_classes, seed=1):
    torch.manual_seed(seed)
    return DispNet(width=0.125, heads={"logits": n_classes}).eval()


def _save(path, net, model="depth", resolution=(H, W), class_names=None, architecture=None):
    return save_checkpoint(path, {"model": model, "architecture": architecture or net.config,
                                  "state_dict": net.state_dict(), "resolution": list(resolution),
                                  "class_names": class_names, "epoch": 1, "step": 10, "training": {}, "data": {}})


@pytest.fixture(scope="module")
def depth_net():
    return _depth_net()


@pytest.fixture(scope="module")
def depth_ckpt(tmp_path_factory, depth_net):
    return _save(tmp_path_factory.mktemp("ckpt") / "depth.pt", depth_net)


@pytest.fixture(scope="module")
def semantic_ckpt(tmp_path_factory, street):
    net = _semantic_net(len(street.class_names))
    return _save(tmp_path_factory.mktemp("sem") / "semantic.pt", net, model="semantic",
                 class_names=list(street.class_names)), net


def _by_hand(net, color):
    """The net run directly on one (H, W, 3) colour frame, as the contract describes the input."""
    with torch.no_grad():
        return net.eval()(torch.from_numpy(color).permute(2, 0, 1)[None])


def _script(module, path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(module.eval()), str(path))
    return path


def _trace(net, path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(net.eval(), torch.rand(2, 3, H, W), strict=False, check_trace=False)
        torch.jit.save(traced, str(path))
    return path


class TupleDepth(nn.Module):
    """Wraps a DispNet to return the (inv_depth, inlier_prob) tuple form of the contract."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, x):
        out = self.net(x)
        return out["disp"], out["mask"]


class Fixed(nn.Module):
    """A scripted module returning constant maps: inverse depth ``inv``, mask ``mask``, sized by ``scale``."""

    def __init__(self, inv: float, mask: float, div: int = 1, squeeze: bool = False, with_mask: bool = True):
        super().__init__()
        self.inv, self.mask, self.div, self.squeeze, self.with_mask = inv, mask, div, squeeze, with_mask

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        b, h, w = x.shape[0], x.shape[2] // self.div, x.shape[3] // self.div
        inv = torch.full((b, 1, h, w), self.inv) + 0.01 * x[:, :1, : h, : w]
        if self.squeeze:
            inv = inv[:, 0]
        out = {"inv_depth": inv}
        if self.with_mask:
            out["inlier_prob"] = torch.full(inv.shape, self.mask)
        return out


class Logits(nn.Module):
    """A scripted semantic module returning (B, C, H, W) logits as a bare tensor."""

    def __init__(self, c: int):
        super().__init__()
        self.c = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, :1].repeat(1, self.c, 1, 1) * torch.arange(self.c, dtype=x.dtype).view(1, self.c, 1, 1)


# ---------------------------------------------------------------------------------------------------------------
# our checkpoints


def test_checkpoint_matches_the_net_run_by_hand(street, depth_net, depth_ckpt):
    pred = make_predictor(f"network:{depth_ckpt}", street)
    assert isinstance(pred, NetworkPredictor)
    assert pred.name == f"network:{depth_ckpt}" and pred.needs_ground_truth is False
    reloaded = build_network(load_checkpoint(depth_ckpt, model="depth"))
    for i in range(FRAMES):
        color = street[i].color
        ref = _by_hand(depth_net, color)
        again = _by_hand(reloaded, color)
        assert all(torch.equal(ref[k], again[k]) for k in ("disp", "mask"))  # saved + loaded = the same net
        fp = pred.predict_frame(street, i)
        assert fp.inv_depth.dtype == np.float32 and fp.inv_depth.shape == (H, W)
        assert fp.inlier_prob.dtype == np.float32 and fp.inlier_prob.shape == (H, W)
        assert fp.class_probs is None
        np.testing.assert_allclose(fp.inv_depth, ref["disp"][0, 0].numpy(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(fp.inlier_prob, ref["mask"][0, 0].numpy(), rtol=0, atol=1e-6)
        assert (fp.inv_depth > 0).all() and 0 <= fp.inlier_prob.min() and fp.inlier_prob.max() <= 1


def test_training_folder_resolves_to_last_pt(tmp_path, street, depth_net, depth_ckpt):
    _save(tmp_path / "last.pt", depth_net)
    a = make_predictor(f"network:{tmp_path}", street).predict_frame(street, 1)
    b = make_predictor(f"network:{depth_ckpt}", street).predict_frame(street, 1)
    assert np.array_equal(a.inv_depth, b.inv_depth) and np.array_equal(a.inlier_prob, b.inlier_prob)


def test_batched_predict_agrees_with_per_frame(street, depth_ckpt, semantic_ckpt):
    pred = make_predictor(f"network:{depth_ckpt}", street, {"batch_size": 2, "semantic": str(semantic_ckpt[0])})
    indices = [2, 0, 1, 2]  # 2 batches of 2, a repeated frame
    batch = pred.predict(street, indices)
    assert batch.inv_depth.shape == (4, H, W) and batch.class_probs.shape == (4, len(street.class_names), H, W)
    assert batch.inv_depth.dtype == torch.float32 and batch.inv_depth.device.type == "cpu"
    for k, i in enumerate(indices):
        fp = pred.predict_frame(street, i)
        np.testing.assert_allclose(batch.inv_depth[k].numpy(), fp.inv_depth, rtol=0, atol=1e-5)
        np.testing.assert_allclose(batch.inlier_prob[k].numpy(), fp.inlier_prob, rtol=0, atol=1e-5)
        np.testing.assert_allclose(batch.class_probs[k].numpy(), fp.class_probs, rtol=0, atol=1e-5)
    again = pred.predict(street, indices)  # no randomness at inference
    assert torch.equal(again.inv_depth, batch.inv_depth) and torch.equal(again.class_probs, batch.class_probs)
    with pytest.raises(ValueError, match="no frames"):
        pred.predict(street, [])


def test_semantic_checkpoint_gives_softmax_of_its_logits(street, depth_ckpt, semantic_ckpt):
    path, net = semantic_ckpt
    pred = make_predictor(f"network:{depth_ckpt}", street, NetworkPredictorParams(semantic=str(path)))
    fp = pred.predict_frame(street, 0)
    logits = _by_hand(net, street[0].color)["logits"][0]
    ref = torch.softmax(logits, dim=0).numpy()
    assert fp.class_probs.shape == (len(street.class_names), H, W) and fp.class_probs.dtype == np.float32
    np.testing.assert_allclose(fp.class_probs, ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(fp.class_probs.sum(axis=0), 1.0, atol=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# TorchScript


def test_torchscript_round_trip_dict_and_tuple(tmp_path, street, depth_net, depth_ckpt):
    ckpt = make_predictor(f"network:{depth_ckpt}", street).predict(street, [0, 1, 2])
    traced = _trace(depth_net, tmp_path / "dispnet_traced.pt")
    tupled = _trace(TupleDepth(depth_net), tmp_path / "dispnet_tuple.pt")
    for path in (traced, tupled):
        got = make_predictor(f"network:{path}", street, {"batch_size": 3}).predict(street, [0, 1, 2])
        assert got.class_probs is None
        np.testing.assert_allclose(got.inv_depth.numpy(), ckpt.inv_depth.numpy(), rtol=0, atol=1e-6)
        np.testing.assert_allclose(got.inlier_prob.numpy(), ckpt.inlier_prob.numpy(), rtol=0, atol=1e-6)


def test_torchscript_semantic_and_missing_mask(tmp_path, street, semantic_ckpt):
    c = len(street.class_names)
    depth = _script(Fixed(0.5, 0.7, squeeze=True, with_mask=False), tmp_path / "nomask.pt")  # (B, H, W) output
    sem_traced = _trace(semantic_ckpt[1], tmp_path / "sem_traced.pt")  # dict {"logits": ...}
    sem_tensor = _script(Logits(c), tmp_path / "sem_tensor.pt")  # a bare tensor
    with pytest.warns(UserWarning, match="all-ones outlier mask"):
        pred = make_predictor(f"network:{depth}", street, {"semantic": str(sem_traced)})
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # warned once only
        fp = pred.predict_frame(street, 1)
    assert np.array_equal(fp.inlier_prob, np.ones((H, W), np.float32))
    np.testing.assert_allclose(fp.inv_depth, 0.5 + 0.01 * street[1].color[:, :, 0], atol=1e-6)
    with pytest.warns(UserWarning, match="all-ones"):
        ref = make_predictor(f"network:{depth}", street, {"semantic": str(semantic_ckpt[0])}).predict_frame(street, 1)
    np.testing.assert_allclose(fp.class_probs, ref.class_probs, rtol=0, atol=1e-6)
    with pytest.warns(UserWarning):
        fp2 = make_predictor(f"network:{depth}", street, {"semantic": str(sem_tensor)}).predict_frame(street, 2)
    logits = street[2].color[:, :, 0][None] * np.arange(c, dtype=np.float32)[:, None, None]
    np.testing.assert_allclose(fp2.class_probs, torch.softmax(torch.from_numpy(logits), 0).numpy(), atol=1e-6)


# ---------------------------------------------------------------------------------------------------------------
# bad input: a DataError naming the file


def _bad_inputs(tmp_path, street):
    """(name, make(tmp_path) -> (path, params), message fragments) of every malformed network input."""
    c = len(street.class_names)
    return {
        "wrong_architecture": (lambda: (_save(tmp_path / "arch.pt", _depth_net(width=0.25),
                                              architecture=_depth_net().config), None),
                               ["do not fit the architecture"]),
        "wrong_resolution": (lambda: (_save(tmp_path / "res.pt", _depth_net(), resolution=(64, 208)), None),
                             ["64x208", f"{H}x{W}", "dataset.height: 64", "dataset.width: 208"]),
        "semantic_as_depth": (lambda: (_save(tmp_path / "sem.pt", _semantic_net(c), model="semantic",
                                             class_names=list(street.class_names)), None),
                              ["semantic checkpoint", "depth network is needed"]),
        "ts_half_size": (lambda: (_script(Fixed(0.5, 0.5, div=2), tmp_path / "half.pt"), None),
                         ["'inv_depth'", f"(1, 1, {H // 2}, {W // 2})", f"(1, 1, {H}, {W})"]),
        "ts_negative_inv_depth": (lambda: (_script(Fixed(-1.0, 0.5), tmp_path / "neg.pt"), None),
                                  ["'inv_depth'", "> 0"]),
        "ts_mask_above_one": (lambda: (_script(Fixed(0.5, 1.5), tmp_path / "mask.pt"), None),
                              ["'inlier_prob'", "[0, 1]", "1.5"]),
        "text_file": (lambda: ((tmp_path / "notes.txt").write_text("not a network\n") and tmp_path / "notes.txt",
                               None), ["cannot read as a checkpoint"]),
        "missing_file": (lambda: (tmp_path / "nothing.pt", None), ["does not exist"]),
        "semantic_wrong_classes": (lambda: (tmp_path / "good.pt", {"semantic": str(_save(
            tmp_path / "sem5.pt", _semantic_net(5), model="semantic", class_names=[f"c{i}" for i in range(5)]))}),
            ["5 classes", f"has {c}"]),
        "ts_semantic_wrong_classes": (lambda: (tmp_path / "good.pt", {"semantic": str(_script(
            Logits(c + 1), tmp_path / "sem_ts.pt"))}), ["'output'", f"{c + 1} classes", f"(1, {c}, {H}, {W})"]),
        "ts_wrong_type": (lambda: (_script(Logits(2), tmp_path / "tensor_depth.pt"), None), ["Tensor", "dict"]),
    }


BAD = ["wrong_architecture", "wrong_resolution", "semantic_as_depth", "ts_half_size", "ts_negative_inv_depth",
       "ts_mask_above_one", "text_file", "missing_file", "semantic_wrong_classes", "ts_semantic_wrong_classes",
       "ts_wrong_type"]


@pytest.mark.parametrize("case", BAD)
def test_bad_network_input_is_a_data_error_naming_the_file(case, tmp_path, street, depth_net):
    _save(tmp_path / "good.pt", depth_net)
    make, fragments = _bad_inputs(tmp_path, street)[case]
    path, params = make()
    with pytest.raises(DataError) as info:
        make_predictor(f"network:{path}", street, params)
    msg = str(info.value)
    bad_file = Path(params["semantic"]) if params else Path(path)
    assert str(bad_file) in msg and info.value.path == bad_file, msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_spec_and_params_errors(depth_ckpt):
    with pytest.raises(ConfigError, match="needs a checkpoint"):
        make_predictor("network:")
    with pytest.raises(ConfigError, match="unknown network predictor parameter.*colour.*allowed: batch_size"):
        make_predictor(f"network:{depth_ckpt}", params={"colour": 1, "batch_size": 2})
    with pytest.raises(ConfigError, match="batch_size"):
        make_predictor(f"network:{depth_ckpt}", params={"batch_size": 0})
    with pytest.raises(ConfigError, match="device"):
        make_predictor(f"network:{depth_ckpt}", params={"device": "tpu"})
    p = make_predictor(f"network:{depth_ckpt}", params=NetworkPredictorParams(batch_size=3))
    assert p.batch_size == 3 and p.device.type == "cpu"


def test_sweep_plan_checks_a_network_source(tmp_path, street_root, config_file, depth_ckpt, depth_net):
    from frontend_eval.config import load_config
    from frontend_eval.evaluation.protocols import Method, Protocol
    from frontend_eval.frontend.settings import SETTINGS
    from frontend_eval.sweep.plan import Source, plan_units

    cfg = load_config(config_file)
    good = Source(str(street_root), None, cfg, f"network:{depth_ckpt}")
    plan = ([SETTINGS["full"]], [Method.FRONTEND], Protocol.SEQUENCE)
    assert len(plan_units([good], *plan)) == 1
    bad = _save(tmp_path / "res.pt", depth_net, resolution=(64, 208))
    with pytest.raises(DataError, match="64x208"):
        plan_units([Source(str(street_root), None, cfg, f"network:{bad}")], *plan)


def test_predictor_params_from_the_config():
    """The network runs on --device unless the config names one; the CLI's overrides replace config fields."""
    from frontend_eval.config import PredictorConfig

    cfg = PredictorConfig(network=NetworkPredictorParams(batch_size=4))
    p = predictor_params("network:x.pt", cfg, "cuda:1")
    assert (p.device, p.batch_size, p.semantic) == ("cuda:1", 4, None)
    named = PredictorConfig(network=NetworkPredictorParams(device="cpu"))
    assert predictor_params("network:x.pt", named, "cuda").device == "cpu"
    p = predictor_params(" network:x.pt", named, network={"device": "cuda", "semantic": "s.pt", "batch_size": 2})
    assert (p.device, p.semantic, p.batch_size) == ("cuda", "s.pt", 2)
    with pytest.raises(ConfigError, match="batch_size must be a positive integer"):
        predictor_params("network:x.pt", cfg, network={"batch_size": 0})


def test_device_agrees_with_cpu(street, depth_ckpt, semantic_ckpt, device):
    """The networks on ``--device`` (a GPU under ``pytest --device cuda``) give the CPU's predictions."""
    opts = {"semantic": str(semantic_ckpt[0]), "batch_size": 2}
    cpu = make_predictor(f"network:{depth_ckpt}", street, opts).predict(street, [0, 1, 2])
    gpu = make_predictor(f"network:{depth_ckpt}", street, {**opts, "device": str(device)}).predict(street, [0, 1, 2])
    assert gpu.inv_depth.device.type == "cpu"
    for key in ("inv_depth", "inlier_prob", "class_probs"):
        np.testing.assert_allclose(getattr(gpu, key).numpy(), getattr(cpu, key).numpy(), rtol=0, atol=1e-4)


# ---------------------------------------------------------------------------------------------------------------
# frontend-eval predict


def _cli(*args):
    return CliRunner().invoke(main, ["predict", *map(str, args)])


def test_predict_cli_wrong_resolution_exits_2(tmp_path, street_root, config_file, depth_net):
    ckpt = _save(tmp_path / "res.pt", depth_net, resolution=(64, 208))
    res = _cli("--data", street_root, "--config", config_file, "--predictor", f"network:{ckpt}",
               "--out", tmp_path / "out", "--quiet")
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(ckpt) in lines[0], res.stderr
    assert "Traceback" not in res.output


def test_predict_cli_writes_files_layout_and_resumes(tmp_path, street_root, street, config_file, depth_ckpt,
                                                     semantic_ckpt):
    out = tmp_path / "pred"
    args = ["--data", street_root, "--config", config_file, "--predictor", f"network:{depth_ckpt}",
            "--semantic", semantic_ckpt[0], "--batch-size", 2, "--out", out, "--quiet"]
    res = _cli(*args)
    assert res.exit_code == 0, res.output
    folder = out / street.name
    assert f"{street.name}: {FRAMES} frames written, 0 already there" in res.stdout
    c = len(street.class_names)
    for i in range(FRAMES):
        for suffix, shape in (("invdepth", (H, W)), ("mask", (H, W)), ("probs", (c, H, W))):
            a = np.load(folder / f"{i:06d}_{suffix}.npy")
            assert a.dtype == np.float32 and a.shape == shape
    assert not list(folder.glob(".*tmp"))
    meta = json.loads((folder / "prediction.json").read_text())
    assert meta["complete"] and meta["frames"] == FRAMES and meta["resolution"] == [H, W]
    assert meta["predictor"] == f"network:{depth_ckpt}" and meta["class_probs"] is True
    assert meta["source"]["depth"] == {"path": str(Path(depth_ckpt).resolve()), "epoch": 1, "step": 10}
    assert meta["networks"]["depth"]["path"] == str(Path(depth_ckpt).resolve())
    assert meta["networks"]["semantic"]["path"] == str(Path(semantic_ckpt[0]).resolve())
    assert meta["frontend_eval_version"]

    files = make_predictor(f"files:{out}", street).predict(street, list(range(FRAMES)))
    net = make_predictor(f"network:{depth_ckpt}", street, {"semantic": str(semantic_ckpt[0]), "batch_size": 2})
    ref = net.predict(street, list(range(FRAMES)))  # the same batches as the command ran: [0, 1], [2]
    for key in ("inv_depth", "inlier_prob", "class_probs"):
        np.testing.assert_allclose(getattr(files, key).numpy(), getattr(ref, key).numpy(), rtol=0, atol=1e-7)

    # a re-run skips what is there; a missing frame is redone
    stamps = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.npy")}
    (folder / "000001_mask.npy").unlink()
    res = _cli(*args)
    assert res.exit_code == 0, res.output
    assert f"{street.name}: 1 frames written, {FRAMES - 1} already there" in res.stdout
    assert all(p.stat().st_mtime_ns == stamps[p.name] for p in folder.glob("00000[02]_*.npy"))
    assert (folder / "000001_mask.npy").is_file()

    # another predictor into the same folder needs --overwrite
    res = _cli("--data", street_root, "--config", config_file, "--predictor", "simulated", "--out", out, "--quiet")
    assert res.exit_code == 2 and "prediction.json" in res.stderr and "--overwrite" in res.stderr, res.output


def test_predict_cli_simulated_overwrite(tmp_path, street_root, street, config_file, depth_ckpt):
    out = tmp_path / "pred"
    res = _cli("--data", street_root, "--config", config_file, "--predictor", f"network:{depth_ckpt}",
               "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    assert not list((out / street.name).glob("*_probs.npy"))
    res = _cli("--data", street_root, "--config", config_file, "--predictor", "simulated", "--out", out,
               "--overwrite", "--sequences", street.name, "--quiet")
    assert res.exit_code == 0, res.output
    sim = make_predictor("simulated", street)
    files = make_predictor(f"files:{out}", street)
    a, b = files.predict_frame(street, 2), sim.predict_frame(street, 2)
    np.testing.assert_allclose(a.inv_depth, b.inv_depth, rtol=0, atol=1e-7)
    np.testing.assert_allclose(a.class_probs, b.class_probs, rtol=0, atol=1e-6)
    res = _cli("--data", street_root, "--predictor", "simulated", "--semantic", "x.pt", "--out", out)
    assert res.exit_code == 2 and "--semantic" in res.stderr
    res = _cli("--data", street_root, "--predictor", "simulated", "--sequences", "nope", "--out", out)
    assert res.exit_code == 2 and "nope" in res.stderr
