"""Tests of frontend_eval.networks: DispNet / PoseNet shapes, ranges, parameter counts, pose_vec_to_mat, gradients,
TorchScript round trip and config round trip, checked against independent computations."""

import json
import math
import warnings

import pytest
import torch

from frontend_eval.networks import DispNet, PoseNet, pose_vec_to_mat, probs, stack_window

SIZES = [(128, 416), (240, 320)]  # KITTI, ScanNet (H, W)

# SfMLearner's layer table (Zhou et al. 2017, Fig. 4 / SfmLearner-Pytorch), written out independently of the module
ENC = (32, 64, 128, 256, 512, 512, 512)
ENC_K = (7, 5, 3, 3, 3, 3, 3)
DEC = (512, 512, 256, 128, 64, 32, 16)
POSE_ENC = (16, 32, 64, 128, 256, 256, 256)


def _conv_params(k, c_in, c_out):
    """Weights + biases of a k x k (transposed) conv."""
    return k * k * c_in * c_out + c_out


def _sw(c, width):
    """Channel count under the width multiplier (at least 4)."""
    return max(4, round(c * width))


def _dispnet_params(width, heads, feedback_channels):
    """DispNet parameter count from the layer table: encoder, upconvs, iconvs (+ skips, + fed-back head), heads."""
    enc = [_sw(c, width) for c in ENC]
    dec = [_sw(c, width) for c in DEC]
    n, c_in = 0, 3
    for c, k in zip(enc, ENC_K):
        n += _conv_params(k, c_in, c) + _conv_params(k, c, c)
        c_in = c
    for c in dec:
        n += _conv_params(3, c_in, c)  # upconv
        c_in = c
    skips = (enc[5], enc[4], enc[3], enc[2], enc[1], enc[0], 0)
    fed = (0, 0, 0, 0, feedback_channels, feedback_channels, feedback_channels)
    n += sum(_conv_params(3, d + s + f, d) for d, s, f in zip(dec, skips, fed))  # iconv
    n += sum(_conv_params(3, d, c) for c in heads.values() for d in dec[3:])  # predict_<head>4..1
    return n


def _n_params(module):
    """Number of scalar parameters of a module."""
    return sum(p.numel() for p in module.parameters())


def _skew(w):
    """[w]x built entry by entry: (..., 3) -> (..., 3, 3)."""
    S = torch.zeros(*w.shape[:-1], 3, 3, dtype=w.dtype)
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return S


@pytest.fixture(scope="module")
def full_net():
    """The full-width depth network (disp + mask), seeded."""
    torch.manual_seed(0)
    return DispNet(1.0)


@pytest.fixture(scope="module")
def tiny_net():
    """A width-0.125 depth network, seeded."""
    torch.manual_seed(0)
    return DispNet(0.125)


# -- DispNet shapes and ranges ------------------------------------------------------------------------------------
def _check_outputs(net, hw, b):
    """Shapes in train / eval mode, disp in (0.01, 10.01), mask in [0, 1], eval == finest training scale."""
    H, W = hw
    torch.manual_seed(1)
    x = torch.rand(b, 3, H, W)
    with torch.inference_mode():
        train = net.train()(x)
        ev = net.eval()(x)
    assert set(train) == set(ev) == {"disp", "mask"}
    for name in ("disp", "mask"):
        assert [tuple(t.shape) for t in train[name]] == [(b, 1, H >> s, W >> s) for s in range(4)]
        assert tuple(ev[name].shape) == (b, 1, H, W)
        assert torch.equal(ev[name], train[name][0])
    for d in train["disp"]:
        assert d.min() > 0.01 and d.max() < 10.01
        assert d.std() > 0  # not a constant map
    for m in train["mask"]:
        assert m.min() >= 0 and m.max() <= 1


@pytest.mark.parametrize("hw", SIZES)
def test_dispnet_full_width_outputs(full_net, hw):
    _check_outputs(full_net, hw, b=1)


@pytest.mark.parametrize("hw", SIZES)
def test_dispnet_tiny_outputs(tiny_net, hw):
    _check_outputs(tiny_net, hw, b=2)


def test_disp_and_mask_activations_against_hand_computation(tiny_net):
    """disp = 10 sigmoid(z) + 0.01 and mask = sigmoid(z) of the finest prediction conv's raw output z."""
    raw = {}
    hooks = [
        getattr(tiny_net, f"predict_{n}1").register_forward_hook(lambda m, i, o, n=n: raw.__setitem__(n, o))
        for n in ("disp", "mask")
    ]
    try:
        with torch.inference_mode():
            out = tiny_net.eval()(torch.rand(1, 3, 32, 48))
    finally:
        for h in hooks:
            h.remove()
    assert torch.allclose(out["disp"], 10.0 / (1 + torch.exp(-raw["disp"])) + 0.01, atol=1e-6)
    assert torch.allclose(out["mask"], 1.0 / (1 + torch.exp(-raw["mask"])), atol=1e-7)


def test_input_normalised_to_minus_one_one(tiny_net):
    """conv1 sees 2x - 1 (SfMLearner's Normalize(0.5, 0.5))."""
    seen = {}
    h = tiny_net.conv1.register_forward_pre_hook(lambda m, args: seen.__setitem__("x", args[0].clone()))
    x = torch.rand(1, 3, 16, 24)
    try:
        with torch.inference_mode():
            tiny_net.eval()(x)
    finally:
        h.remove()
    assert torch.allclose(seen["x"], (x - 0.5) / 0.5)


def test_semantic_logits_head():
    torch.manual_seed(0)
    net = DispNet(0.125, heads={"logits": 20})
    x = torch.rand(2, 3, 64, 96)
    with torch.inference_mode():
        train = net.train()(x)
        ev = net.eval()(x)
    assert list(train) == ["logits"] and list(ev) == ["logits"]
    assert [tuple(t.shape) for t in train["logits"]] == [(2, 20, 64 >> s, 96 >> s) for s in range(4)]
    assert tuple(ev["logits"].shape) == (2, 20, 64, 96)
    assert ev["logits"].min() < 0 < ev["logits"].max()  # raw logits, no squashing
    p = probs(ev["logits"])
    e = torch.exp(ev["logits"] - ev["logits"].amax(1, keepdim=True))
    assert torch.allclose(p, e / e.sum(1, keepdim=True), atol=1e-6)
    assert torch.allclose(p.sum(1), torch.ones(2, 64, 96), atol=1e-6)


@pytest.mark.parametrize("hw", [(100, 416), (128, 420), (4, 8)])
def test_dispnet_rejects_sizes_not_multiple_of_8(tiny_net, hw):
    with pytest.raises(ValueError, match=f"{hw[0]}x{hw[1]}"):
        tiny_net(torch.rand(1, 3, *hw))


def test_dispnet_rejects_wrong_channels_and_bad_heads(tiny_net):
    with pytest.raises(ValueError, match="3, H, W"):
        tiny_net(torch.rand(1, 1, 32, 32))
    with pytest.raises(ValueError):
        DispNet(0.125, heads={"disp": 0})
    with pytest.raises(ValueError):
        DispNet(0.125, heads={"a.b": 1})
    with pytest.raises(ValueError):
        DispNet(0.125, heads={"disp": 1}, feedback="mask")
    with pytest.raises(ValueError):
        DispNet(0.0)


# -- parameter counts -----------------------------------------------------------------------------------------------
def test_dispnet_parameter_count(full_net):
    # by hand (see _dispnet_params): encoder 14,294,560 + upconvs 6,291,440 + iconvs 11,008,736
    # + predict_disp 9 * (128 + 64 + 32 + 16) + 4 = 2,164 -> SfMLearner's DispNetS: 31,596,900
    with torch.device("meta"):
        dispnets = DispNet(1.0, heads={"disp": 1})
    assert _n_params(dispnets) == _dispnet_params(1.0, {"disp": 1}, 1) == 31_596_900
    # the mask head adds predict_mask4..1 only (2,164); the mask is not fed back
    assert _n_params(full_net) == _dispnet_params(1.0, {"disp": 1, "mask": 1}, 1) == 31_596_900 + 2_164


@pytest.mark.parametrize("width", [0.5, 0.25, 0.125])
def test_dispnet_width_multiplier_scales_parameters_by_width_squared(width):
    with torch.device("meta"):
        net = DispNet(width)
    n = _n_params(net)
    assert n == _dispnet_params(width, {"disp": 1, "mask": 1}, 1)
    assert n / 31_599_064 == pytest.approx(width**2, rel=0.05)


def test_semantic_parameter_count_feeds_back_logits():
    with torch.device("meta"):
        net = DispNet(0.25, heads={"logits": 20})
    assert _n_params(net) == _dispnet_params(0.25, {"logits": 20}, 20)


def test_posenet_parameter_count():
    # conv1 7x7 9->16: 7,072; conv2 5x5: 12,832; conv3: 18,496; conv4: 73,856; conv5: 295,168;
    # conv6, conv7: 590,080 each; pose_pred 1x1 256->12: 3,084 -> 1,590,668 (SfMLearner's pose branch)
    assert _n_params(PoseNet(2)) == 1_590_668
    for n_src, width in [(4, 1.0), (2, 0.25)]:
        enc = [_sw(c, width) for c in POSE_ENC]
        expect = sum(_conv_params(k, a, b) for k, a, b in zip(ENC_K, [3 * (1 + n_src), *enc[:-1]], enc))
        expect += _conv_params(1, enc[-1], 6 * n_src)
        assert _n_params(PoseNet(n_src, width=width)) == expect


def test_state_dict_names_match_sfmlearner_pytorch():
    """DispNet(1, {"disp": 1}) / PoseNet(2) use DispNetS / PoseExpNet(output_exp=False)'s parameter names and shapes."""
    keys = set()
    for s in range(1, 8):
        keys |= {f"conv{s}.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")}
        keys |= {f"{m}{s}.0.{p}" for m in ("upconv", "iconv") for p in ("weight", "bias")}
    keys |= {f"predict_disp{k}.0.{p}" for k in range(1, 5) for p in ("weight", "bias")}
    with torch.device("meta"):
        sd = DispNet(1.0, heads={"disp": 1}).state_dict()
        sd_mask = DispNet(1.0).state_dict()
    assert set(sd) == keys
    assert set(sd_mask) - keys == {f"predict_mask{k}.0.{p}" for k in range(1, 5) for p in ("weight", "bias")}
    assert all(sd_mask[k].shape == sd[k].shape for k in keys)  # mask-free depth weights load unchanged
    assert tuple(sd["conv1.0.weight"].shape) == (32, 3, 7, 7)
    assert tuple(sd["upconv7.0.weight"].shape) == (512, 512, 3, 3)  # ConvTranspose2d: (in, out, k, k)
    assert tuple(sd["iconv3.0.weight"].shape) == (64, 64 + 64 + 1, 3, 3)
    assert tuple(sd["iconv1.0.weight"].shape) == (16, 16 + 1, 3, 3)
    assert tuple(sd["predict_disp4.0.weight"].shape) == (1, 128, 3, 3)
    pose_keys = {f"conv{s}.0.{p}" for s in range(1, 8) for p in ("weight", "bias")}
    pose_keys |= {"pose_pred.weight", "pose_pred.bias"}
    psd = PoseNet(2).state_dict()
    assert set(psd) == pose_keys
    assert tuple(psd["conv1.0.weight"].shape) == (16, 9, 7, 7)
    assert tuple(psd["pose_pred.weight"].shape) == (12, 256, 1, 1)


# -- deterministic xavier init --------------------------------------------------------------------------------------
def test_init_is_seeded_xavier_uniform():
    torch.manual_seed(3)
    a = DispNet(0.125)
    torch.manual_seed(3)
    b = DispNet(0.125)
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    for m in a.modules():
        if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
            c_in, c_out = m.in_channels, m.out_channels
            k = m.kernel_size[0] * m.kernel_size[1]
            bound = math.sqrt(6.0 / ((c_in + c_out) * k))
            assert m.weight.abs().max() <= bound
            assert m.weight.abs().max() > 0.8 * bound  # uniform over the whole range, not a narrower init
            assert torch.count_nonzero(m.bias) == 0


# -- PoseNet ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n_src", [2, 4])
def test_posenet_output_is_scaled_mean_of_pose_pred(n_src):
    torch.manual_seed(0)
    net = PoseNet(n_src, width=0.25).eval()
    frames = [torch.rand(3, 3, 64, 96) for _ in range(1 + n_src)]
    x = stack_window(frames[0], frames[1:])
    assert x.shape == (3, 3 * (1 + n_src), 64, 96) and torch.equal(x[:, 3:6], frames[1])
    raw = {}
    h = net.pose_pred.register_forward_hook(lambda m, i, o: raw.__setitem__("z", o))
    try:
        with torch.inference_mode():
            pose = net(x)
    finally:
        h.remove()
    assert pose.shape == (3, n_src, 6)
    z = raw["z"]
    assert z.shape[1] == 6 * n_src
    expect = 0.01 * z.sum(dim=(2, 3)).reshape(3, n_src, 6) / (z.shape[2] * z.shape[3])
    assert torch.allclose(pose, expect, rtol=1e-5, atol=1e-9)
    assert pose.abs().max() > 0


def test_posenet_rejects_wrong_channels():
    with pytest.raises(ValueError, match="9, H, W"):
        PoseNet(2, width=0.25)(torch.rand(1, 6, 32, 32))


def test_pose_vec_to_mat_against_matrix_exponential():
    torch.manual_seed(0)
    vec = torch.randn(4, 3, 6, dtype=torch.float64)
    vec[0, 0, 3:] = 0.0  # identity rotation
    vec[0, 1, 3:] = 1e-7  # tiny rotation (small-angle branch)
    vec[1, 0, 3:] = torch.tensor([0.0, 0.0, 3.1])  # near pi
    T = pose_vec_to_mat(vec)
    assert T.shape == (4, 3, 4, 4)
    R_ref = torch.linalg.matrix_exp(_skew(vec[..., 3:]))
    assert torch.allclose(T[..., :3, :3], R_ref, atol=1e-12)
    assert torch.equal(T[..., :3, 3], vec[..., :3])
    assert torch.equal(T[..., 3, :], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(4, 3, 4))
    R = T[..., :3, :3]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(4, 3, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(4, 3, dtype=torch.float64), atol=1e-12)
    # float32, at the 0.01-scaled magnitudes the pose network emits
    v32 = (0.01 * torch.randn(64, 2, 6)).float()
    R32 = pose_vec_to_mat(v32)[..., :3, :3].double()
    assert torch.allclose(R32, torch.linalg.matrix_exp(_skew(v32[..., 3:].double())), atol=1e-6)


def test_pose_vec_to_mat_gradient_finite_at_zero_rotation():
    vec = torch.zeros(1, 1, 6, dtype=torch.float64, requires_grad=True)
    M = pose_vec_to_mat(vec)
    (M[..., :3, :3] * torch.arange(9.0, dtype=torch.float64).reshape(3, 3)).sum().backward()
    g = vec.grad[0, 0]
    assert torch.isfinite(g).all()
    # d/dw <A, I + [w]x> at w = 0 is vee of the antisymmetric part of A, here A = arange(9).reshape(3, 3)
    A = torch.arange(9.0, dtype=torch.float64).reshape(3, 3)
    expect = torch.stack([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    assert torch.allclose(g[3:], expect, atol=1e-12)


def test_pose_vec_to_mat_rejects_bad_shape():
    with pytest.raises(ValueError):
        pose_vec_to_mat(torch.zeros(2, 5))


# -- gradients ------------------------------------------------------------------------------------------------------
def test_gradient_reaches_every_parameter():
    torch.manual_seed(0)
    depth, pose = DispNet(0.125).train(), PoseNet(2, width=0.125).train()
    x = torch.rand(2, 3, 32, 48)
    out = depth(x)
    loss = sum(t.mean() for ts in out.values() for t in ts)
    loss = loss + pose_vec_to_mat(pose(stack_window(x, [x.flip(-1), x.flip(-2)]))).square().sum()
    loss.backward()
    for net in (depth, pose):
        for name, p in net.named_parameters():
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
            assert p.grad.abs().sum() > 0, name


# -- TorchScript and config round trips ---------------------------------------------------------------------------
def test_torchscript_trace_round_trip(tiny_net, tmp_path):
    net = tiny_net.eval()
    torch.manual_seed(2)
    x = torch.rand(2, 3, 64, 96)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated in favour of torch.export
        traced = torch.jit.trace(net, x, strict=False, check_trace=False)
        torch.jit.save(traced, str(tmp_path / "dispnet.pt"))
        loaded = torch.jit.load(str(tmp_path / "dispnet.pt"))
    with torch.inference_mode():
        ref, got = net(x), loaded(x)
        assert set(got) == {"disp", "mask"}
        assert all(torch.equal(ref[k], got[k]) for k in ref)
        x2 = torch.rand(1, 3, 128, 416)  # the trace keeps sizes symbolic
        ref2, got2 = net(x2), loaded(x2)
        assert all(torch.equal(ref2[k], got2[k]) for k in ref2)


@pytest.mark.parametrize(
    "cls,kwargs,x",
    [
        (DispNet, {"width": 0.125, "heads": {"logits": 5, "mask": 1}}, torch.rand(1, 3, 32, 48)),
        (DispNet, {"width": 0.25, "heads": {"mask": 1, "disp": 1}, "feedback": "disp"}, torch.rand(1, 3, 32, 48)),
        (PoseNet, {"n_sources": 3, "width": 0.25}, torch.rand(1, 12, 32, 48)),
    ],
)
def test_config_round_trip_rebuilds_identical_architecture(cls, kwargs, x):
    torch.manual_seed(0)
    net = cls(**kwargs).eval()
    cfg = json.loads(json.dumps(net.config))  # as stored next to a checkpoint
    assert cfg == net.to_dict()
    torch.manual_seed(123)  # different init: the weights must come from the state_dict
    rebuilt = cls.from_config(cfg).eval()
    assert rebuilt.config == net.config
    rebuilt.load_state_dict(net.state_dict(), strict=True)
    with torch.inference_mode():
        a, b = net(x), rebuilt(x)
    if isinstance(a, dict):
        assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    else:
        assert torch.equal(a, b)
    with pytest.raises(ValueError):
        cls.from_config({**cfg, "bogus": 1})


def test_default_config():
    with torch.device("meta"):
        net = DispNet()
    expect = {"width": 1.0, "heads": {"disp": 1, "mask": 1}, "alpha": 10.0, "beta": 0.01, "feedback": "disp"}
    assert net.config == expect
    assert PoseNet().config == {"n_sources": 2, "width": 1.0, "translation_scale": 0.01, "rotation_scale": 0.01}
