"""ESPNet as the network predictor's semantic network (``semantic: espnet-cityscapes`` / ``espnet:PATH``): the shipped
weights and their checksum, class probabilities at the working resolution for each label set, the movable-class
inlier prior (``predictors.semantic_prior``) and its parameters, and labels on a real colour KITTI city frame."""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from frontend_eval.config import config_from_dict
from frontend_eval.datasets.base import Frame, Sequence
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.labels import CITYSCAPES19, SCANNET20
from frontend_eval.models import ESPNET_CITYSCAPES as SHIPPED
from frontend_eval.networks.checkpoint import save_checkpoint
from frontend_eval.networks.dispnet import DispNet
from frontend_eval.networks.espnet import CITYSCAPES_CLASSES, ESPNET_CITYSCAPES_SHA256
from frontend_eval.predictors import NetworkPredictor, NetworkPredictorParams
from frontend_eval.predictors.network import semantic_source
from frontend_eval.predictors.semantic_prior import (
    MOVABLE_CLASSES,
    movable_indices,
    movable_inlier_prior,
    movable_probability,
)
from tests.support import REPO, SHARED, needs

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit is deprecated in torch 2.x

H, W = 64, 208  # the sequence's working resolution
SEM = {"semantic": "espnet-cityscapes", "semantic_height": 96, "semantic_width": 320}  # small ESPNet input: fast
MOVABLE = [CITYSCAPES_CLASSES.index(c) for c in MOVABLE_CLASSES]
CITY_ROOT = SHARED / "data" / "kitti_unlabelled_city"


@pytest.fixture(scope="module", autouse=True)
def _one_thread(one_torch_thread):
    """Small convolutions run fastest on one thread (tests/conftest.py: one_torch_thread)."""


class MemorySequence(Sequence):
    """A few smooth random colour frames held in memory, with the label set ``class_names``."""

    def __init__(self, class_names, frames=3, hw=(H, W), seed=0):
        rng = np.random.default_rng(seed)
        coarse = rng.random((frames, 3, 4, 13), dtype=np.float32)
        up = torch.nn.functional.interpolate(torch.from_numpy(coarse), size=hw, mode="bilinear", align_corners=False)
        self.colors = up.permute(0, 2, 3, 1).clamp(0, 1).numpy()
        self.name, self.kind, self.root = "memory", "kitti_odometry", Path("memory")
        self.height, self.width = hw
        self.K = np.array([[100.0, 0, hw[1] / 2], [0, 100.0, hw[0] / 2], [0, 0, 1]])
        self.timestamps = np.arange(frames) * 0.1
        self.poses, self.valid = None, np.ones(frames, bool)
        self.class_names = None if class_names is None else list(class_names)

    def _load(self, i):
        c = self.colors[i]
        return Frame(index=i, timestamp=float(self.timestamps[i]), color=c, gray=c.mean(2), K=self.K)


class NoMask(nn.Module):
    """A depth module returning constant inverse depth and no mask (the predictor then uses an all-ones mask)."""

    def forward(self, x):
        return {"inv_depth": torch.full_like(x[:, :1], 0.1)}


@pytest.fixture(scope="module")
def no_mask_depth(tmp_path_factory):
    path = tmp_path_factory.mktemp("depth") / "no_mask.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(NoMask()), str(path))
    return path


@pytest.fixture(scope="module")
def mask_depth(tmp_path_factory):
    """A (random-weight) DispNet depth checkpoint with a mask head, at the working resolution."""
    torch.manual_seed(0)
    net = DispNet(width=0.125).eval()
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "depth.pt",
                           {"model": "depth", "architecture": net.config, "state_dict": net.state_dict(),
                            "resolution": [H, W], "class_names": None, "epoch": 1, "step": 1, "training": {},
                            "data": {}})


def _predict(depth, params, seq, indices=(0, 1)):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the all-ones mask of NoMask
        return NetworkPredictor(depth, params).predict(seq, list(indices))


# ---------------------------------------------------------------------------------------------------------------
# the shipped weights


def test_shipped_weights_checksum_and_licence():
    assert SHIPPED == REPO / "frontend_eval" / "models" / "espnet_cityscapes.pth" and SHIPPED.is_file()
    assert hashlib.sha256(SHIPPED.read_bytes()).hexdigest() == ESPNET_CITYSCAPES_SHA256
    licence = SHIPPED.with_name("LICENSE.espnet").read_text()
    assert licence.startswith("MIT License") and "Sachin Mehta" in licence
    tomllib = pytest.importorskip("tomllib")
    st = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "frontend_eval.models" in st["packages"]
    assert {"*.pth", "*.pt", "*.md", "LICENSE.*"} <= set(st["package-data"]["frontend_eval.models"])


@needs(SHARED / "models" / "espnet_cityscapes", "ESPNet Cityscapes weights")
def test_shipped_files_are_the_shared_ones_verbatim():
    shared = SHARED / "models" / "espnet_cityscapes"
    assert SHIPPED.read_bytes() == (shared / "espnet_p_2_q_8.pth").read_bytes()
    assert SHIPPED.with_name("LICENSE.espnet").read_bytes() == (shared / "LICENSE").read_bytes()


def test_semantic_values():
    assert semantic_source("espnet-cityscapes") == ("espnet", SHIPPED)
    assert semantic_source("espnet:/x/y.pth") == ("espnet", Path("/x/y.pth"))
    assert semantic_source("sem.pt") == ("file", Path("sem.pt"))
    with pytest.raises(ConfigError, match="espnet:PATH"):
        NetworkPredictorParams(semantic="espnet:")


# ---------------------------------------------------------------------------------------------------------------
# class probabilities


def test_espnet_probabilities_per_label_set(mask_depth):
    """No label set (KITTI): the 20 probabilities; Cityscapes' 19: the same with 'none' dropped and renormalised."""
    p20 = _predict(mask_depth, {**SEM, "batch_size": 2}, MemorySequence(None)).class_probs
    p19 = _predict(mask_depth, {**SEM, "batch_size": 2}, MemorySequence(CITYSCAPES19)).class_probs
    assert p20.shape == (2, 20, H, W) and p19.shape == (2, 19, H, W)
    for p in (p20, p19):
        assert p.dtype == torch.float32 and torch.isfinite(p).all() and p.min() >= 0
        assert torch.allclose(p.sum(1), torch.ones(2, H, W), atol=1e-5)
    assert torch.allclose(p19, p20[:, :19] / p20[:, :19].sum(1, keepdim=True), atol=1e-5)


def test_espnet_at_the_working_resolution_is_the_network_itself(no_mask_depth):
    """semantic_height/width = the working size: no resizing, the softmax of ESPNet's own logits."""
    from frontend_eval.networks.espnet import espnet_normalise, load_espnet_cityscapes

    seq = MemorySequence(None)
    probs = _predict(no_mask_depth, {"semantic": f"espnet:{SHIPPED}", "semantic_height": H, "semantic_width": W},
                     seq, [1]).class_probs
    x = torch.from_numpy(seq[1].color).permute(2, 0, 1)[None]
    with torch.no_grad():
        ref = torch.softmax(load_espnet_cityscapes(SHIPPED)(espnet_normalise(x)), 1)
    assert torch.allclose(probs, ref, atol=1e-6)


def test_other_label_set_is_a_data_error(no_mask_depth):
    pred = NetworkPredictor(no_mask_depth, SEM)
    for names, what in ((SCANNET20, "20 classes"), (CITYSCAPES19[::-1], "class 0 is 'road' here")):
        with pytest.raises(DataError, match=f"ESPNet.*{what}") as err:
            pred.check(MemorySequence(names))
        assert err.value.path == SHIPPED


def test_provenance_records_the_semantic_network(no_mask_depth):
    prov = NetworkPredictor(no_mask_depth, {**SEM, "movable_inlier_prob": 0.3}).provenance()
    sem = prov["semantic"]
    assert (sem["format"], sem["model"], sem["sha256"]) == ("espnet", "espnet-cityscapes", ESPNET_CITYSCAPES_SHA256)
    assert sem["path"] == str(SHIPPED.resolve()) and sem["input_resolution"] == [96, 320]
    assert sem["class_names"] == CITYSCAPES_CLASSES
    assert prov["movable_prior"] == {"inlier_prob": 0.3, "classes": list(MOVABLE_CLASSES)}
    assert NetworkPredictor(no_mask_depth).provenance()["movable_prior"] is None


# ---------------------------------------------------------------------------------------------------------------
# the movable-class prior


def test_movable_prior_hand_computed():
    mask = torch.tensor([[0.9, 0.5], [1.0, 0.0]])
    p_movable = torch.tensor([[0.2, 1.0], [0.0, 0.7]])
    # w (1 - P (1 - q)) with q = 0.25: 0.9 * 0.85, 0.5 * 0.25, 1 * 1, 0 * 0.475
    expect = torch.tensor([[0.765, 0.125], [1.0, 0.0]])
    assert torch.allclose(movable_inlier_prior(mask, p_movable, 0.25), expect, atol=1e-7)
    assert torch.allclose(movable_inlier_prior(mask, p_movable, 0.0), mask * (1 - p_movable), atol=1e-7)
    probs = torch.tensor([0.1, 0.2, 0.3, 0.4]).view(1, 4, 1, 1)
    assert movable_probability(probs, [1, 3]).item() == pytest.approx(0.6)
    assert movable_indices(CITYSCAPES_CLASSES, ["car", "person"]) == [13, 11]
    with pytest.raises(KeyError, match="'tram'"):
        movable_indices(CITYSCAPES_CLASSES, ["car", "tram"])


def test_q_one_gives_the_mask_back(mask_depth):
    mask = torch.rand(2, 5, 7, generator=torch.Generator().manual_seed(0))
    assert torch.equal(movable_inlier_prior(mask, torch.rand(2, 5, 7), 1.0), mask)
    seq = MemorySequence(None)
    off = _predict(mask_depth, SEM, seq)
    on = _predict(mask_depth, {**SEM, "movable_inlier_prob": 1.0}, seq)
    assert torch.equal(on.inlier_prob, off.inlier_prob) and torch.equal(on.class_probs, off.class_probs)


def test_predictor_applies_the_prior_to_its_mask(mask_depth, no_mask_depth):
    """w' = w (1 - P_movable (1 - q)), P_movable from ESPNet's 20-class softmax; no mask from the depth net: w = 1."""
    seq = MemorySequence(None)
    q = 0.25
    base = _predict(mask_depth, SEM, seq)
    got = _predict(mask_depth, {**SEM, "movable_inlier_prob": q}, seq)
    p_mov = base.class_probs[:, MOVABLE].sum(1)
    assert p_mov.max() > 0.01  # the check sees the prior at work
    assert torch.allclose(got.inlier_prob, base.inlier_prob * (1 - p_mov * (1 - q)), atol=1e-6)
    alone = _predict(no_mask_depth, {**SEM, "movable_inlier_prob": q, "movable_classes": ["person", "car"]}, seq)
    p2 = base.class_probs[:, [11, 13]].sum(1)
    assert torch.allclose(alone.inlier_prob, 1 - p2 * (1 - q), atol=1e-6)
    assert alone.inlier_prob.min() >= 0 and alone.inlier_prob.max() <= 1
    # on a Cityscapes-labelled sequence the prior still uses the 20-class P_movable: the same inlier probabilities
    cs = _predict(mask_depth, {**SEM, "movable_inlier_prob": q}, MemorySequence(CITYSCAPES19))
    assert torch.allclose(cs.inlier_prob, got.inlier_prob, atol=1e-6)


def test_prior_with_a_semantic_checkpoint(tmp_path, mask_depth):
    """Another semantic network: P_movable from its own class names; a movable class it lacks is a DataError."""
    torch.manual_seed(2)
    net = DispNet(width=0.125, heads={"logits": 3}).eval()
    names = ["road", "car", "sky"]
    sem = save_checkpoint(tmp_path / "sem.pt", {"model": "semantic", "architecture": net.config,
                                                "state_dict": net.state_dict(), "resolution": [H, W],
                                                "class_names": names, "epoch": 1, "step": 1, "training": {},
                                                "data": {}})
    seq = MemorySequence(names)
    base = _predict(mask_depth, {"semantic": str(sem)}, seq)
    got = _predict(mask_depth, {"semantic": str(sem), "movable_inlier_prob": 0.5, "movable_classes": ["car"]}, seq)
    assert torch.allclose(got.inlier_prob, base.inlier_prob * (1 - base.class_probs[:, 1] * 0.5), atol=1e-6)
    with pytest.raises(DataError, match="'person'.*not among the semantic network's classes") as err:
        NetworkPredictor(mask_depth, {"semantic": str(sem), "movable_inlier_prob": 0.5})
    assert err.value.path == sem


def test_espnet_on_device_agrees_with_cpu(mask_depth, device):
    """ESPNet and the prior on ``--device`` (a GPU under ``pytest --device cuda``) give the CPU's predictions."""
    seq = MemorySequence(None)
    opts = {**SEM, "movable_inlier_prob": 0.2, "batch_size": 2}
    cpu = _predict(mask_depth, opts, seq)
    dev = _predict(mask_depth, {**opts, "device": str(device)}, seq)
    for key in ("inv_depth", "inlier_prob", "class_probs"):
        np.testing.assert_allclose(getattr(dev, key).numpy(), getattr(cpu, key).numpy(), rtol=0, atol=1e-4)


@pytest.mark.parametrize("params,match", [
    ({"movable_classes": ["person", "pedestrian"]}, r"'pedestrian'.*known: road, sidewalk, .*bicycle"),
    ({"movable_classes": []}, "non-empty"),
    ({"movable_classes": ["car", "car"]}, "'car' more than once"),
    ({"movable_inlier_prob": 1.5}, r"in \[0, 1\]"),
    ({"movable_inlier_prob": -0.1}, r"in \[0, 1\]"),
    ({"movable_inlier_prob": True}, r"in \[0, 1\]"),
    ({"semantic_height": 100}, "multiple of 8"),
    ({"semantic_width": 0}, "multiple of 8"),
])
def test_bad_parameters_are_config_errors(params, match):
    with pytest.raises(ConfigError, match=match):
        NetworkPredictorParams.from_any({**SEM, **params})


def test_parameters_from_the_config(no_mask_depth):
    cfg = config_from_dict({"predictor": {"network": {"semantic": "espnet-cityscapes", "movable_inlier_prob": 0,
                                                      "movable_classes": ["car", "bus"]}}})
    p = cfg.predictor.network
    assert (p.movable_inlier_prob, p.movable_classes, p.semantic_height, p.semantic_width) == (0.0, ("car", "bus"),
                                                                                              312, 1024)
    with pytest.raises(ConfigError, match="pedestrian"):
        config_from_dict({"predictor": {"network": {"movable_classes": ["pedestrian"]}}})
    with pytest.raises(ConfigError, match="needs a semantic network"):
        NetworkPredictor(no_mask_depth, {"movable_inlier_prob": 0.5})


# ---------------------------------------------------------------------------------------------------------------
# a real KITTI city frame


@pytest.fixture(scope="module")
def city():
    """The colour KITTI city sequence at the KITTI preset's working resolution, 128x416 (no label set)."""
    from frontend_eval.datasets import open_dataset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # no times.txt: 10 Hz assumed
        return open_dataset(CITY_ROOT, size=(128, 416)).sequences()[0]


# Measured (bottom-centre mean probabilities at 128x416, ESPNet at 312x1024): frame 22 road 0.51 (next: none 0.29),
# frame 100 road 0.73 (building 0.12); top eighth building 0.59 / 0.81. At this working resolution the upsampled image
# is blurred and other frames are less clear (bottom-centre 'none' or 'building' on frames 10, 66, 120).
@needs(CITY_ROOT, "KITTI colour city frames")
@pytest.mark.parametrize("frame", [22, 100])
def test_labels_on_a_real_kitti_city_frame(city, no_mask_depth, frame):
    fp = _predict(no_mask_depth, {"semantic": "espnet-cityscapes", "batch_size": 1}, city, [frame])
    probs = fp.class_probs[0]
    assert probs.shape == (20, 128, 416)
    h, w = probs.shape[1:]
    road = probs[:, -h // 4:, w // 3: 2 * w // 3].mean((1, 2)).argmax().item()
    top = probs[:, : h // 8].mean((1, 2)).argmax().item()
    assert CITYSCAPES_CLASSES[road] == "road", CITYSCAPES_CLASSES[road]
    assert CITYSCAPES_CLASSES[top] in ("sky", "building", "vegetation"), CITYSCAPES_CLASSES[top]
