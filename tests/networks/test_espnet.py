"""ESPNet (frontend_eval.networks.espnet): architecture and parameter count from the paper's layer table (no shared
files needed), then the authors' Cityscapes weights from ../shared: strict load, determinism, and labels on real
colour KITTI city frames (sky/building/vegetation on top, road at the bottom centre)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend_eval.errors import DataError
from frontend_eval.labels import CITYSCAPES19
from frontend_eval.networks.espnet import (
    CITYSCAPES_CLASSES,
    ESPNET_CITYSCAPES,
    ESPNet,
    espnet_input,
    load_espnet_cityscapes,
)
from tests.support import SHARED, needs

WEIGHTS_DIR = SHARED / "models" / "espnet_cityscapes"
WEIGHTS = SHARED / ESPNET_CITYSCAPES
CITY = SHARED / "data" / "kitti_unlabelled_city" / "sequences" / "city_133" / "image_2"
N_TENSORS, N_STATE = 189, 368_341  # the README's counts: tensors and elements in the state dict (running stats too)


def _cbr(c_in, c_out, k):
    """k x k conv without bias + batch norm (weight, bias) + per-channel PReLU."""
    return k * k * c_in * c_out + 3 * c_out


def _esp(c_in, c_out, k_reduce):
    """ESP module: reduce to d = c_out // 5, branch 1 widens to c_out - 4 d, four d -> d branches, BN + PReLU."""
    d = c_out // 5
    d1 = c_out - 4 * d
    return k_reduce * k_reduce * c_in * d + 9 * d * d1 + 4 * 9 * d * d + 3 * c_out


def _espnet_params(p, q, classes):
    """(learnable parameters, batch-norm channels) of ESPNet, from the paper's Fig. 4 written out independently."""
    c2, c3 = 64 + 64 + 3, 128 + 128
    n = _cbr(3, 16, 3) + 3 * 19 + _esp(19, 64, 3) + p * _esp(64, 64, 1) + 3 * c2
    n += _esp(c2, 128, 3) + q * _esp(128, 128, 1) + 3 * c3 + c3 * classes
    n += c2 * classes + 2 * classes  # level3_C, br
    n += _cbr(16 + classes, classes, 3) + 4 * classes * classes  # conv, up_l3
    n += 3 * 2 * classes + _esp(2 * classes, classes, 1) + 4 * classes * classes + 3 * classes  # combine, up_l2
    n += 4 * classes * classes  # classifier deconv
    bn = 16 + 19 + 64 + 64 * p + c2 + 128 + 128 * q + c3 + classes + classes + 2 * classes + classes + classes
    return n, bn


def test_class_names():
    assert CITYSCAPES_CLASSES[:19] == CITYSCAPES19 and CITYSCAPES_CLASSES[19] == "none"
    assert len(CITYSCAPES_CLASSES) == 20
    assert CITYSCAPES_CLASSES[0] == "road" and CITYSCAPES_CLASSES[10] == "sky"


@pytest.mark.parametrize("p,q", [(2, 8), (1, 3)])
def test_parameter_count_fresh(p, q):
    model = ESPNet(p=p, q=q)
    n_params, bn_channels = _espnet_params(p, q, 20)
    assert sum(t.numel() for t in model.parameters()) == n_params
    state = {k: v for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}
    assert sum(v.numel() for v in state.values()) == n_params + 2 * bn_channels
    if (p, q) == (2, 8):
        assert n_params == 364_569 and len(state) == N_TENSORS and n_params + 2 * bn_channels == N_STATE


@pytest.mark.parametrize("hw", [(64, 128), (128, 256), (40, 104)])
def test_shapes_random_init(hw):
    torch.manual_seed(0)
    model = ESPNet(p=2, q=8).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, *hw) * 0.004)
    assert out.shape == (2, 20, *hw) and out.dtype == torch.float32 and torch.isfinite(out).all()


def test_rejects_bad_input():
    model = ESPNet(p=1, q=1).eval()
    with pytest.raises(ValueError, match="divisible by 8"):
        model(torch.zeros(1, 3, 60, 128))
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        model(torch.zeros(1, 1, 64, 128))
    with pytest.raises(ValueError):
        ESPNet(p=0, q=8)


def test_input_normalisation_hand_computed():
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[1, 2] = (200, 100, 50)  # R, G, B
    x = espnet_input(rgb)
    assert x.shape == (1, 3, 2, 3) and x.dtype == torch.float32
    # BGR order: channel 0 = B = 50, 1 = G = 100, 2 = R = 200
    expect = [(50 - 72.3923111) / 45.3192215 / 255, (100 - 82.90893555) / 46.15289307 / 255,
              (200 - 73.15840149) / 44.91483307 / 255]
    assert x[0, :, 1, 2].tolist() == pytest.approx(expect, rel=1e-6)
    assert x[0, 0, 0, 0].item() == pytest.approx(-72.3923111 / 45.3192215 / 255, rel=1e-6)
    # float RGB in [0, 1] is the same image / 255; a tensor works as an array does
    y = espnet_input(torch.from_numpy(rgb.astype(np.float32) / 255.0))
    assert torch.allclose(x, y, rtol=1e-5, atol=1e-9)
    with pytest.raises(ValueError):
        espnet_input(np.zeros((4, 4), np.uint8))


def test_missing_weights_names_path(tmp_path):
    missing = tmp_path / "nope" / "espnet_p_2_q_8.pth"
    with pytest.raises(DataError, match="nope"):
        load_espnet_cityscapes(missing)


@pytest.fixture(scope="module")
def cityscapes_model():
    return load_espnet_cityscapes(WEIGHTS)


@needs(WEIGHTS_DIR, "ESPNet Cityscapes weights")
def test_strict_load_all_tensors(cityscapes_model):
    state = torch.load(WEIGHTS, map_location="cpu", weights_only=True)
    assert len(state) == N_TENSORS and sum(v.numel() for v in state.values()) == N_STATE
    fresh = ESPNet(p=2, q=8)
    result = fresh.load_state_dict(state, strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    mine = cityscapes_model.state_dict()
    assert all(torch.equal(mine[k], v) for k, v in state.items())
    assert not cityscapes_model.training


@needs(WEIGHTS_DIR, "ESPNet Cityscapes weights")
def test_output_and_determinism(cityscapes_model):
    gen = torch.Generator().manual_seed(1)
    x = espnet_input(torch.rand(128, 256, 3, generator=gen))
    with torch.no_grad():
        a = cityscapes_model(x)
        b = cityscapes_model(x.clone())
    assert a.shape == (1, 20, 128, 256) and torch.isfinite(a).all()
    assert a.abs().max() < 1e3 and a.std() > 0
    assert torch.equal(a, b)


def _fraction(labels: torch.Tensor, classes: list[str]) -> float:
    ids = torch.tensor([CITYSCAPES_CLASSES.index(c) for c in classes])
    return torch.isin(labels, ids).float().mean().item()


# Measured at 1024x312 (bilinear from the 800x240 PNGs): top quarter sky/building/vegetation 0.877 and 0.905, bottom
# centre (last quarter of rows, middle third of columns) road 0.854 and 0.763. Bounds leave ~0.1 slack.
@needs(CITY, "KITTI colour city frames")
@needs(WEIGHTS_DIR, "ESPNet Cityscapes weights")
@pytest.mark.parametrize("frame,top_min,road_min", [("000022.png", 0.75, 0.7), ("000044.png", 0.75, 0.6)])
def test_labels_on_real_city_frame(cityscapes_model, frame, top_min, road_min):
    cv2 = pytest.importorskip("cv2")
    bgr = cv2.imread(str(CITY / frame))
    assert bgr is not None, CITY / frame
    rgb = cv2.resize(np.ascontiguousarray(bgr[:, :, ::-1]), (1024, 312), interpolation=cv2.INTER_LINEAR)
    with torch.no_grad():
        labels = cityscapes_model(espnet_input(rgb)).argmax(1)[0]
    h, w = labels.shape
    top = _fraction(labels[: h // 4], ["sky", "building", "vegetation"])
    road = _fraction(labels[-h // 4:, w // 3: 2 * w // 3], ["road"])
    assert top >= top_min, f"top quarter sky/building/vegetation fraction {top:.3f}"
    assert road >= road_min, f"bottom-centre road fraction {road:.3f}"
