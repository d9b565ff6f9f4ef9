"""Bad inputs that used to pass silently: a stationary estimate in `evaluate`, out-of-range front-end parameters,
files that are not checkpoints behind `network:`, `synth` asked for more frames than memory or disk allow, and a
setting named twice. Each is checked in the library and through the CLI (one line, exit status 2, no traceback)."""

from __future__ import annotations

import collections
import json
import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.errors import ConfigError, DataError


def invoke(*args):
    """The CLI on ``args`` (exceptions caught, as a user sees them)."""
    return CliRunner().invoke(main, [str(a) for a in args])


def error_lines(res) -> list[str]:
    """The non-empty lines the command printed (stdout and stderr)."""
    return [ln for ln in res.output.splitlines() if ln.strip()]


def assert_one_error_line(res, *needles: str, after_banner: str | None = None) -> str:
    """Exit status 2, exactly one printed line (after a command's opening ``after_banner`` line, where it prints
    one), starting 'error:' and holding every needle; no traceback."""
    assert res.exit_code == 2, res.output
    lines = error_lines(res)
    if after_banner is not None:
        assert lines and lines[0].startswith(after_banner), res.output
        lines = lines[1:]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: "), res.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "Traceback" not in res.output
    return lines[0]


# ----------------------------------------------------------------------------------------------------------------
# 1. evaluate: a stationary estimate


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def turning_gt(n: int = 20) -> np.ndarray:
    """A camera driving forward and turning: rotations make inv(T0) @ Ti carry ~1e-16 round-off."""
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = rot_y(0.05 * i + 0.01 * i ** 1.3)
        T[i, :3, 3] = [0.1 * i ** 1.5, 0.0, 1.0 * i]
    return T


def kitti_write(path: Path, T: np.ndarray) -> None:
    np.savetxt(path, T[:, :3, :].reshape(len(T), 12), fmt="%.12e")


def kitti_read(path: Path) -> np.ndarray:
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows
    return T


def sfmlearner_window_ate(gt: np.ndarray, est: np.ndarray) -> float:
    """SfMLearner's compute_ate on one window, written out independently: positions relative to frame 0 by the
    matrix inverse, offset to the first position, least-squares scale, sqrt(sum |e|^2) / N."""
    g = np.stack([(np.linalg.inv(gt[0]) @ T)[:3, 3] for T in gt])
    p = np.stack([(np.linalg.inv(est[0]) @ T)[:3, 3] for T in est])
    p = p + (g[0] - p[0])[None]
    s = np.sum(g * p) / np.sum(p ** 2)
    return float(np.sqrt(np.sum((s * p - g) ** 2)) / len(g))


def stationary_at(t, n: int = 20) -> np.ndarray:
    """n copies of one pose, rotated and at position t."""
    T = np.eye(4)
    T[:3, :3] = rot_y(0.3)
    T[:3, 3] = t
    return np.tile(T, (n, 1, 1))


def test_is_stationary_is_relative_to_the_positions_magnitude():
    from frontend_eval.evaluation.ate import STATIONARY_RTOL, is_stationary

    far = np.tile([1e3, 2e3, 3.3e3], (5, 1))
    assert is_stationary(far)
    assert is_stationary(np.zeros((5, 3)))  # exactly at the origin: 0 <= rtol * 0
    # spread relative to magnitude decides, whatever the units (metres, km, micrometres)
    moving = far.copy()
    moving[3, 0] += 1e-3  # 1 mm over ~4 km: relative spread 2.6e-7, far above 1e-10
    for unit in (1.0, 1e-3, 1e6):
        assert not is_stationary(moving * unit)
        assert is_stationary(far * unit)
    # jitter of 1e-12 of the magnitude (rounding-sized) still counts as stationary
    jitter = far.copy()
    jitter[2] *= 1 + 1e-12
    assert is_stationary(jitter) and 1e-12 < STATIONARY_RTOL
    # a tiny trajectory near the origin is not stationary: its spread is its whole magnitude
    assert not is_stationary(np.array([[0.0, 0, 0], [1e-20, 0, 0], [2e-20, 0, 0]]))


@pytest.mark.parametrize("where", ["far", "origin"])
def test_zhou_snippets_of_a_stationary_estimate_are_degenerate(where):
    from frontend_eval.evaluation.ate import zhou_ate_snippets

    gt = turning_gt()
    est = stationary_at([1e3, 2e3, 3.3e3] if where == "far" else [0.0, 0.0, 0.0])
    if where == "origin":
        est[:, :3, :3] = np.eye(3)  # the identity pose in every row
    df = zhou_ate_snippets(gt, est, length=5)
    assert len(df) == 16
    assert df["zhou_ate"].isna().all() and df["zhou_ate_rmse"].isna().all()
    assert (df["status"] == "degenerate").all()
    assert df["reason"].str.contains("stationary").all()


def test_zhou_snippets_keep_every_moving_window_exact():
    from frontend_eval.evaluation.ate import zhou_ate_snippets

    gt = turning_gt()
    est = stationary_at([1e3, 2e3, 3.3e3])
    est[:10, :3, 3] += np.arange(10)[:, None] * np.array([0.5, 0.0, 1.0])  # moves over frames 0..9, then stops
    df = zhou_ate_snippets(gt, est, length=5)
    # window k covers frames k..k+4: stationary exactly when k >= 10 (frames 10..19 share one pose)
    assert list(df.loc[df["status"] == "degenerate", "start"]) == list(range(10, 16))
    assert (df.loc[df["status"] == "ok", "reason"] == "").all()
    ok = df[df["status"] == "ok"]
    expected = [sfmlearner_window_ate(gt[k:k + 5], est[k:k + 5]) for k in range(10)]
    np.testing.assert_allclose(ok["zhou_ate"], expected, rtol=1e-12, atol=0)
    assert df.loc[df["start"] >= 10, "zhou_ate"].isna().all()


def test_evaluate_cli_reports_degenerate_windows(tmp_path):
    gt = turning_gt()
    kitti_write(tmp_path / "gt.txt", gt)
    kitti_write(tmp_path / "still.txt", stationary_at([1e3, 2e3, 3.3e3]))
    kitti_write(tmp_path / "origin.txt", np.tile(np.eye(4), (20, 1, 1)))
    half = stationary_at([1e3, 2e3, 3.3e3])
    half[:10, :3, 3] += np.arange(10)[:, None] * np.array([0.5, 0.0, 1.0])
    kitti_write(tmp_path / "half.txt", half)

    for name in ("still.txt", "origin.txt"):
        res = invoke("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / name, "--json")
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout)
        assert out["n_snippets"] == 16 and out["n_degenerate_snippets"] == 16, (name, out)
        assert out["zhou_status"] == "degenerate" and "stationary" in out["zhou_reason"]
        assert out["zhou_ate_mean"] is None and out["zhou_ate_std"] is None

    res = invoke("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "half.txt", "--json")
    out = json.loads(res.stdout)
    assert out["n_degenerate_snippets"] == 6 and out["zhou_status"] == "partial"
    assert "6 of 16" in out["zhou_reason"] and "stationary" in out["zhou_reason"]
    g, e = kitti_read(tmp_path / "gt.txt"), kitti_read(tmp_path / "half.txt")  # what the tool reads back
    ates = [sfmlearner_window_ate(g[k:k + 5], e[k:k + 5]) for k in range(10)]
    assert out["zhou_ate_mean"] == pytest.approx(np.mean(ates), rel=1e-12)
    assert out["zhou_ate_std"] == pytest.approx(np.std(ates), rel=1e-9)

    text = invoke("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "still.txt").output
    assert "Zhou ATE degenerate: 16 of 16 windows degenerate" in text and "stationary" in text
    res = invoke("evaluate", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "gt.txt", "--json")
    out = json.loads(res.stdout)
    assert (out["zhou_status"], out["n_degenerate_snippets"], out["zhou_reason"]) == ("ok", 0, "")


# ----------------------------------------------------------------------------------------------------------------
# 2. front-end parameter ranges


BAD_PARAMS = [
    ("tracking", "iterations", [20, 20, -15, 10], "iterations"),
    ("tracking", "iterations", [0, 0, 0, 0], "iterations"),
    ("tracking", "iterations", [20, 20, "x", 10], "'frontend.tracking.iterations[2]' must be an integer"),
    ("tracking", "iterations", [20, 20, 1.5, 10], "'frontend.tracking.iterations[2]' must be an integer"),
    ("tracking", "min_valid_ratio", 1.5, "min_valid_ratio must be in [0, 1] (a finite number)"),
    ("tracking", "step_tol", 0.0, "step_tol must be > 0 (a finite number)"),
    ("tracking", "rel_cost_tol", -1e-4, "rel_cost_tol must be > 0 (a finite number)"),
    ("tracking", "min_z", 0.0, "min_z must be > 0 (a finite number)"),
    ("tracking", "lm_lambda0", -1.0, "lm_lambda0 must be > 0 (a finite number)"),
    ("tracking", "max_rotation_jump_deg", -5.0, "max_rotation_jump_deg must be > 0 (a number)"),
    ("tracking", "max_cost_increase", -0.5, "max_cost_increase must be >= 0 (a number)"),
    ("tracking", "multistart_levels", -1, "multistart_levels must be >= 0 (an integer)"),
    ("tracking", "cpu_chunk_pixels", -1, "cpu_chunk_pixels must be >= 0 (an integer)"),
    ("tracking", "min_affine_gain", 5.0, "min_affine_gain (5) must be below max_affine_gain (4)"),
    ("tracking", "huber_delta", float("inf"), "huber_delta must be > 0 (a finite number), got inf"),
    ("tracking", "w_affine", float("nan"), "w_affine must be >= 0 (a finite number), got nan"),
    ("tracking", "min_image_std", -0.1, "min_image_std must be >= 0 (a finite number)"),
    ("depth_search", "n_sigma", 0.0, "n_sigma must be > 0 (a finite number)"),
    ("depth_search", "ncc_threshold", 1.5, "ncc_threshold must be in [-1, 1] (a finite number)"),
    ("depth_search", "min_patch_std", -0.01, "min_patch_std must be >= 0 (a finite number)"),
    ("depth_search", "min_inv_depth", 0.0, "min_inv_depth must be > 0 (a finite number)"),
    ("depth_search", "tau_lambda_px", 0.0, "tau_lambda_px must be > 0 (a finite number)"),
    ("keyframe", "mask_eps", 0.6, "mask_eps must be in (0, 0.5) (a finite number)"),
    ("posterior", "min_sigma2", 0.0, "min_sigma2 must be > 0 (a finite number)"),
    ("semantics", "min_inlier_prob", 2.0, "min_inlier_prob must be in [0, 1] (a finite number)"),
    (None, "initial_forward_guesses", [0.02, -0.1], "initial_forward_guesses[1] must be > 0 (a finite number)"),
]


def _frontend_dict(section, key, value) -> dict:
    """{"frontend": {section: {key: value}}}, or {"frontend": {key: value}} for a top-level frontend key."""
    return {"frontend": {key: value} if section is None else {section: {key: value}}}


@pytest.mark.parametrize("section,key,value,needle", BAD_PARAMS, ids=[f"{s}.{k}={v}" for s, k, v, _ in BAD_PARAMS])
def test_out_of_range_frontend_parameters_are_config_errors(section, key, value, needle):
    from frontend_eval.config import config_from_dict

    with pytest.raises(ConfigError) as info:
        config_from_dict(_frontend_dict(section, key, value), source="bad.yaml")
    msg = str(info.value)
    assert msg.startswith("bad.yaml: ") and needle in msg, msg
    where = "frontend" if section is None else f"frontend.{section}"
    assert where in msg, msg


def test_negative_iterations_message_names_the_key_and_value():
    from frontend_eval.config import config_from_dict

    with pytest.raises(ConfigError) as info:
        config_from_dict({"frontend": {"tracking": {"iterations": [20, 20, -15, 10]}}}, source="bad.yaml")
    assert str(info.value) == ("bad.yaml: frontend.tracking: iterations must be integers >= 0 (max iterations per "
                               "level, coarse -> fine), got (20, 20, -15, 10): -15 is not")


def test_valid_parameters_still_load_and_iterations_are_ints():
    from frontend_eval.config import config_from_dict, load_config
    from frontend_eval.frontend.tracking import TrackingParams

    # the 128x416 presets align on 3 levels (results/real: a 16x52 fourth level biases the translation), ScanNet on 4
    for name, iterations in (("kitti", (20, 20, 30)), ("scannet", (20, 20, 15, 10)), ("synthetic", (20, 20, 30))):
        tracking = load_config(name).frontend.tracking
        assert tracking.iterations == iterations and tracking.pyramid_levels == len(iterations)
        assert all(type(v) is int for v in tracking.iterations)
    cfg = config_from_dict({"frontend": {"tracking": {"iterations": [5, 0, 3.0, 1],
                                                      "max_translation_jump": float("inf")},
                                         "depth_search": {"ncc_threshold": -1.0}}})
    its = cfg.frontend.tracking.iterations
    assert its == (5, 0, 3, 1) and all(type(v) is int for v in its)
    assert cfg.frontend.depth_search.ncc_threshold == -1.0
    assert cfg.frontend.tracking.max_translation_jump == math.inf  # inf turns a 'fail if above' bound off
    assert TrackingParams(iterations=[1, 2, 3, 4]).iterations == (1, 2, 3, 4)  # a list becomes the tuple


def test_bad_iterations_in_a_config_file_through_the_cli(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("frontend:\n  tracking:\n    iterations: [20, 20, -15, 10]\n")
    res = invoke("run", "--config", cfg, "--data", tmp_path / "nowhere", "--out", tmp_path / "run")
    assert_one_error_line(res, "bad.yaml", "frontend.tracking", "iterations", "-15")


# ----------------------------------------------------------------------------------------------------------------
# 3. network: files that are not checkpoints


class NotAWeight:
    """An arbitrary class: torch.save pickles it by reference, which the weights-only loader must refuse."""


def bad_files(folder: Path) -> dict[str, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    text = folder / "t.pt"
    text.write_text("hello\n")
    rnd = folder / "r.bin"
    rnd.write_bytes(np.random.default_rng(0).integers(0, 256, 500, dtype=np.uint8).tobytes())
    obj = folder / "obj.pt"
    torch.save({"format": "frontend-eval/checkpoint", "thing": NotAWeight()}, obj)
    legacy = folder / "legacy_obj.pt"
    torch.save({"thing": NotAWeight()}, legacy, _use_new_zipfile_serialization=False)
    return {"text": text, "random": rnd, "objects": obj, "legacy_objects": legacy}


@pytest.mark.filterwarnings("ignore:`torch.jit:DeprecationWarning")
def test_file_format_by_magic_bytes(tmp_path):
    from frontend_eval.networks.checkpoint import file_format

    files = bad_files(tmp_path)
    assert files["random"].read_bytes()[:4] != b"PK\x03\x04" and files["random"].read_bytes()[0] != 0x80
    for key in ("text", "random"):
        with pytest.raises(DataError, match="not a checkpoint or TorchScript file"):
            file_format(files[key])
    assert file_format(files["objects"]) == "torch_zip"
    assert file_format(files["legacy_objects"]) == "torch_legacy"
    # torch.save's legacy format starts with its magic number pickled with protocol 2: 0x80 0x02 then LONG1 of 10 bytes
    assert files["legacy_objects"].read_bytes()[:4] == b"\x80\x02\x8a\x0a"
    ts = tmp_path / "ts.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(ts))
    assert file_format(ts) == "torchscript"
    zipped = tmp_path / "plain.zip"
    import zipfile

    with zipfile.ZipFile(zipped, "w") as z:
        z.writestr("readme.txt", "not torch")
    with pytest.raises(DataError, match="not a checkpoint or TorchScript file: a zip archive without"):
        file_format(zipped)
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(ts.read_bytes()[:200])
    with pytest.raises(DataError, match="not a checkpoint or TorchScript file: a damaged zip archive"):
        file_format(truncated)


def test_load_checkpoint_refuses_non_checkpoints_without_unsafe_advice(tmp_path):
    from frontend_eval.networks.checkpoint import load_checkpoint

    files = bad_files(tmp_path)
    for key in ("text", "random"):
        with pytest.raises(DataError) as info:
            load_checkpoint(files[key])
        msg = str(info.value)
        assert msg.startswith(f"{files[key]}: not a checkpoint or TorchScript file"), msg
        assert "KeyError" not in msg and "weights_only" not in msg
    for key in ("objects", "legacy_objects"):
        with pytest.raises(DataError) as info:
            load_checkpoint(files[key])
        msg = str(info.value)
        assert msg.startswith(f"{files[key]}: ") and "only weights-only checkpoints are loaded" in msg, msg
        assert "NotAWeight" in msg  # names what it refused
        assert "weights_only" not in msg and "trust" not in msg and "\n" not in msg


def test_legacy_pickle_magic_with_garbage_after_it(tmp_path):
    from frontend_eval.networks.checkpoint import load_checkpoint

    bad = tmp_path / "garbage.pt"
    bad.write_bytes(pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=2) + b"\xf9" * 64)
    with pytest.raises(DataError) as info:
        load_checkpoint(bad)
    msg = str(info.value)
    assert msg.startswith(f"{bad}: cannot read as a weights-only checkpoint") and "weights_only" not in msg, msg


@pytest.fixture(scope="module")
def tiny_street(tmp_path_factory) -> Path:
    from frontend_eval.datasets.synthetic import generate

    out = tmp_path_factory.mktemp("street")
    generate("street", out, frames=6, seed=1, height=32, width=104)
    return out


@pytest.mark.parametrize("key", ["text", "random", "objects"])
def test_network_predictor_on_bad_files_through_the_cli(tmp_path, tiny_street, key):
    f = bad_files(tmp_path / "files")[key]
    res = invoke("run", "--data", tiny_street, "--methods", "frontend", "--settings", "full", "--quiet",
                 "--predictor", f"network:{f}", "--out", tmp_path / "run")
    needle = "not a checkpoint or TorchScript file" if key != "objects" else "only weights-only checkpoints"
    line = assert_one_error_line(res, str(f), needle)
    assert "weights_only" not in line and "KeyError" not in line


@pytest.mark.parametrize("key", ["random", "objects"])
def test_train_init_on_bad_files_through_the_cli(tmp_path, tiny_street, key):
    f = bad_files(tmp_path / "files")[key]
    cfg = tmp_path / "small.yaml"
    cfg.write_text("dataset:\n  height: 32\n  width: 104\ntraining:\n  width: 0.25\n  batch_size: 1\n")
    res = invoke("train", "--data", tiny_street, "--config", cfg, "--epochs", 1, "--steps-per-epoch", 1, "--quiet",
                 "--init", f, "--out", tmp_path / "ckpt")
    needle = "not a checkpoint or TorchScript file" if key == "random" else "only weights-only checkpoints"
    assert_one_error_line(res, str(f), needle, after_banner="training the depth network")
    assert "weights_only" not in res.output


# ----------------------------------------------------------------------------------------------------------------
# 4. synth: more frames than memory or disk allow


@pytest.fixture
def no_render(monkeypatch):
    """Make any start of rendering fail loudly: the checks must refuse before a scene is built."""
    import frontend_eval.datasets.synthetic as synthetic

    def refuse(*args, **kwargs):
        raise AssertionError("rendering started: the request should have been refused up front")

    monkeypatch.setattr(synthetic, "_Job", refuse)


def test_synth_refuses_a_billion_frames(tmp_path, no_render):
    from frontend_eval.datasets.synthetic import MAX_FRAMES

    out = tmp_path / "big"
    res = invoke("synth", "--scene", "street", "--frames", 1_000_000_000, out)
    line = assert_one_error_line(res, "--frames 1000000000", f"maximum of {MAX_FRAMES}", "memory")
    assert MAX_FRAMES == 100_000
    # 1e9 frames x 17 KB held per street frame = 17,000 GB
    assert "17,000 GB for 1000000000 frames" in line, line
    assert not out.exists()


def test_synth_refuses_when_the_disk_is_too_small(tmp_path, monkeypatch, no_render):
    calls = []
    Usage = collections.namedtuple("Usage", "total used free")

    def fake_disk_usage(path):
        calls.append(Path(path))
        return Usage(10 ** 12, 10 ** 12 - 10 ** 9, 10 ** 9)  # 1 GB free

    monkeypatch.setattr(shutil, "disk_usage", fake_disk_usage)
    out = tmp_path / "new" / "deeper" / "out"
    res = invoke("synth", "--scene", "street", "--frames", 10_000, out)
    # by hand: 10000 frames x (31400 B + 3.0 B/px x 128 x 416 px) = 10000 x 191144 B = 1.91144e9 B
    line = assert_one_error_line(res, "would need about 1.91 GB for 10000 frames at 128x416; 1 GB free on ")
    assert calls == [tmp_path], calls  # the nearest existing parent folder of OUT
    # room at 480x640: 5000 x (19600 + 0.86 x 307200) = 5000 x 283792 B = 1.41896e9 B
    res = invoke("synth", "--scene", "room", "--frames", 5000, "--height", 480, "--width", 640, tmp_path / "r")
    assert_one_error_line(res, "would need about 1.42 GB for 5000 frames at 480x640; 1 GB free on ")
    assert not (tmp_path / "new").exists()
    assert line.startswith(f"error: {out}: ")


def test_disk_estimate_matches_a_real_render(tmp_path):
    from frontend_eval.datasets.synthetic import estimated_disk_bytes, generate

    out = generate("street", tmp_path / "s", frames=4, seed=3, height=64, width=208)
    root = out.parents[1]  # OUT (sequences/NAME is the sequence folder)
    written = sum(f.stat().st_blocks * 512 for f in root.rglob("*") if f.is_file())
    est = estimated_disk_bytes("street", 4, 64, 208)
    assert est == 4 * (31_400 + 3.0 * 64 * 208)
    assert 0.7 * written <= est <= 1.3 * written, (est, written)


def test_generate_under_the_limits_is_not_refused(tmp_path, monkeypatch):
    from frontend_eval.datasets.synthetic import check_disk_space, check_frames

    check_frames("street", 100_000, 128, 416)  # at the cap: allowed
    assert "at most 100000" in " ".join(invoke("synth", "--help").output.split())  # the help names the cap
    with pytest.raises(ConfigError, match="over the maximum of 100000"):
        check_frames("room", 100_001, 240, 320)
    Usage = collections.namedtuple("Usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10 ** 12, 0, 2 * 10 ** 9))
    check_disk_space("street", tmp_path / "x", 10_000, 128, 416)  # 1.91 GB of 2 GB: fits


# ----------------------------------------------------------------------------------------------------------------
# 5. a setting named twice


def test_parse_settings_warns_about_a_repeated_setting():
    from frontend_eval.frontend.settings import parse_settings

    with pytest.warns(UserWarning, match="setting 'full' is given 2 times"):
        out = parse_settings("full,none,full")
    assert [s.name for s in out] == ["full", "none"]


def test_run_prints_a_warning_for_a_repeated_setting(tmp_path):
    res = invoke("run", "--settings", "full,full", "--methods", "frontend", "--data", tmp_path / "nowhere",
                 "--out", tmp_path / "run")
    lines = error_lines(res)
    assert any(ln.startswith("warning: ") and "'full'" in ln and "2 times" in ln for ln in lines), res.output
    assert res.exit_code == 2 and "nowhere" in lines[-1]  # then the missing folder stops it, as before


# ----------------------------------------------------------------------------------------------------------------
# 6. closed sets of names


def test_parse_methods_gives_members_and_names_an_unknown_one():
    from frontend_eval.evaluation.protocols import Method
    from frontend_eval.sweep.plan import parse_methods

    assert parse_methods(" orb_short,frontend ") == [Method.ORB_SHORT, Method.FRONTEND] == ["orb_short", "frontend"]
    with pytest.raises(ConfigError, match=r"^unknown method 'orbslam' \(valid: frontend, orb_short\)$"):
        parse_methods("frontend,orbslam")
    with pytest.raises(ConfigError, match=r"^no method given \(valid: frontend, orb_short\)$"):
        parse_methods(" , ")


def test_a_closed_set_names_the_field_and_every_allowed_value():
    from frontend_eval.evaluation.protocols import Scoring
    from frontend_eval.predictors import InvalidPrediction

    assert InvalidPrediction.parse("mask", "invalid_prediction") is InvalidPrediction.MASK
    with pytest.raises(ValueError, match=r"^invalid_prediction must be 'error' or 'mask', got 'drop'$"):
        InvalidPrediction.parse("drop", "invalid_prediction")
    with pytest.raises(ValueError, match=r"^p must be 'kitti_snippets', 'scannet_snippets' or 'sequence', got 5$"):
        Scoring.parse(5, "p")
