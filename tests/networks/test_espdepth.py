"""The ESPNet-encoder depth + mask network (``training.backbone: espnet-cityscapes``): its encoder is the shipped
Cityscapes ESPNet's (weights and features checked against the ESPNet module fed by hand-normalised BGR), its outputs
have DispNet's contract, its encoder's batch norms keep their statistics, its pretrained encoder learns at its own
rate, and a trained checkpoint serves the network predictor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend_eval.datasets import open_dataset, synthetic
from frontend_eval.errors import ConfigError, DataError
from frontend_eval.models import ESPNET_CITYSCAPES
from frontend_eval.networks.checkpoint import build_network, load_checkpoint, network_from_config
from frontend_eval.networks.dispnet import DispNet
from frontend_eval.networks.espdepth import ESPDepthNet
from frontend_eval.networks.espnet import load_espnet_cityscapes
from frontend_eval.predictors.network import NetworkPredictor
from frontend_eval.training import TrainingParams, train
from frontend_eval.training.backbone import depth_network, param_groups
from frontend_eval.training.labels import GroundTruthDepthLabels

H, W = 64, 208
ESP = "espnet-cityscapes"


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return depth_network(TrainingParams(backbone=ESP, supervision="labels"))


def test_the_encoder_holds_the_shipped_cityscapes_weights(net):
    """Every encoder tensor (but the unused class projection) equals the shipped state dict's ``encoder.*`` one."""
    state = torch.load(ESPNET_CITYSCAPES, map_location="cpu", weights_only=True)
    own = net.encoder.state_dict()
    expected = {k[len("encoder."):]: v for k, v in state.items()
                if k.startswith("encoder.") and not k.startswith("encoder.classifier.")}
    assert set(expected) <= set(own)
    assert all(k.endswith("num_batches_tracked") for k in set(own) - set(expected))  # not in the 2018 state dict
    for k, v in expected.items():
        assert torch.equal(own[k], v), k


def test_rgb_input_reaches_the_encoder_as_espnet_normalised_bgr(net):
    """The deepest features equal the reference ESPNet's encoder fed (BGR * 255 - mean) / std by hand (its README)."""
    ref = load_espnet_cityscapes(ESPNET_CITYSCAPES)
    x = torch.rand(1, 3, H, W)
    mean = torch.tensor([72.3923111, 82.90893555, 73.15840149]).view(1, 3, 1, 1)
    std = torch.tensor([45.3192215, 46.15289307, 44.91483307]).view(1, 3, 1, 1)
    bgr = (x[:, [2, 1, 0]] * 255.0 - mean) / std
    captured = {}
    hook = net.encoder.b3.register_forward_hook(lambda m, i, o: captured.setdefault("b3", o))
    net.eval()
    with torch.no_grad():
        net(x)
        want = ref.encoder.features(bgr)[3]
    hook.remove()
    assert torch.allclose(captured["b3"], want, rtol=1e-4, atol=1e-4)


def test_outputs_follow_dispnets_contract(net):
    """Training: 4 scales per head, finest first, at H/2^s; eval: full resolution, disp in (0.01, 10.01), mask in
    [0, 1]; a size that is not a multiple of 8 is refused like DispNet's."""
    x = torch.rand(2, 3, H, W)
    net.train()
    out = net(x)
    assert set(out) == {"disp", "mask"}
    for name in out:
        assert [tuple(t.shape) for t in out[name]] == [(2, 1, H >> s, W >> s) for s in range(4)]
    net.eval()
    with torch.no_grad():
        out = net(x)
    assert out["disp"].shape == (2, 1, H, W) and out["mask"].shape == (2, 1, H, W)
    assert float(out["disp"].min()) > 0.01 and float(out["disp"].max()) < 10.01
    assert 0.0 <= float(out["mask"].min()) and float(out["mask"].max()) <= 1.0
    with pytest.raises(ValueError, match="multiple of 8"):
        net(torch.rand(1, 3, 60, W))


def test_encoder_batch_norms_keep_their_statistics_in_training(net):
    """A training-mode forward pass leaves every encoder running mean / variance as shipped."""
    before = {k: v.clone() for k, v in net.encoder.state_dict().items() if "running" in k}
    net.train()
    net(torch.rand(2, 3, H, W) * 0.3)
    after = net.encoder.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in before.items())
    assert all(not m.training for m in net.encoder.modules() if isinstance(m, torch.nn.BatchNorm2d))


def test_the_pretrained_encoder_learns_at_its_scaled_rate():
    """Two Adam groups: the decoder at the learning rate, the encoder at pretrained_lr_scale x it; scale 0 freezes the
    encoder while the decoder moves."""
    torch.manual_seed(1)
    params = TrainingParams(backbone=ESP, supervision="labels", learning_rate=1e-3, pretrained_lr_scale=0.0)
    n = depth_network(params)
    groups = param_groups([n], params)
    assert [g["lr"] for g in groups] == [1e-3, 0.0]
    assert len(groups[0]["params"]) + len(groups[1]["params"]) == len(list(n.parameters()))
    opt = torch.optim.Adam(groups)
    enc = {k: v.clone() for k, v in n.encoder.state_dict().items()}
    dec = n.predict_disp1.weight.detach().clone()
    n.train()
    n(torch.rand(1, 3, 32, 104))["disp"][0].mean().backward()
    opt.step()
    assert all(torch.equal(v, n.encoder.state_dict()[k]) for k, v in enc.items())
    assert not torch.equal(dec, n.predict_disp1.weight)
    assert [g["lr"] for g in param_groups([DispNet(0.125)], params)] == [1e-3]  # no pretrained part, one group


def test_architecture_entries_select_the_network():
    """``backbone`` in a checkpoint's architecture builds ESPDepthNet, its absence DispNet; unknown keys are refused."""
    assert isinstance(network_from_config(ESPDepthNet().config), ESPDepthNet)
    assert isinstance(network_from_config(DispNet(0.125).config), DispNet)
    with pytest.raises(ValueError, match="unknown keys"):
        network_from_config({"backbone": ESP, "width": 0.5})
    with pytest.raises(ValueError, match="backbone"):
        network_from_config({"backbone": "resnet18"})


def test_bad_backbone_settings_are_named():
    with pytest.raises(ValueError, match="training.backbone"):
        TrainingParams(backbone="resnet")
    with pytest.raises(ValueError, match="training.pretrained_lr_scale"):
        TrainingParams(pretrained_lr_scale=1.5)


def test_load_encoder_names_a_file_that_is_not_espnets(tmp_path):
    bad = tmp_path / "w.pth"
    torch.save({"encoder.level1.conv.weight": torch.zeros(1)}, bad)
    with pytest.raises(DataError, match="w.pth"):
        ESPDepthNet().load_encoder(bad)


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    root = tmp_path_factory.mktemp("esp_street")
    synthetic.generate("street", root, frames=8, seed=7, height=H, width=W)
    ds = open_dataset(root, size=(H, W))
    return ds.sequence(ds.sequence_names[0])


def test_a_trained_checkpoint_serves_the_network_predictor(street, tmp_path):
    """Two label-supervised epochs on a synthetic street: the checkpoint records the backbone, rebuilds as ESPDepthNet
    with the trained weights, and the network predictor reads it (shapes, ranges); a semantic run refuses the
    backbone."""
    params = TrainingParams(backbone=ESP, batch_size=2, epochs=2, steps_per_epoch=3, learning_rate=1e-3,
                            supervision="labels")
    res = train("depth", [street], params, tmp_path / "a", progress=False, labels=GroundTruthDepthLabels())
    assert np.isfinite(res.log.total).all()
    saved = load_checkpoint(tmp_path / "a")
    assert saved["architecture"]["backbone"] == ESP and saved["training"]["backbone"] == ESP
    rebuilt = build_network(saved)
    assert isinstance(rebuilt, ESPDepthNet)
    assert torch.equal(rebuilt.dec0[0].weight, saved["state_dict"]["dec0.0.weight"])
    pred = NetworkPredictor(tmp_path / "a").predict(street, [0, 1])
    assert pred.inv_depth.shape == (2, H, W) and float(pred.inv_depth.min()) > 0
    assert 0.0 <= float(pred.inlier_prob.min()) and float(pred.inlier_prob.max()) <= 1.0
    with pytest.raises(ConfigError, match="semantic"):
        train("semantic", [street], params, tmp_path / "s", progress=False)
