"""The harder synthetic sequences (``generate(..., hardness=Hardness(...))`` and ``frontend-eval synth``'s flags):
each option's measured effect on the written files against an independent computation (files parsed with
cv2/numpy here, angles from R1^T R2), the options' independence from the rest of the sequence, and their refusals.
Small renders: 64x208 street, 96x128 room."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets.synthetic import Hardness, HardnessError, generate
from frontend_eval.datasets.synthetic.camera import Exposure, stream
from frontend_eval.datasets.synthetic.hardness import ExposureJumps
from frontend_eval.labels import CITYSCAPES_ID, NYU40_ID

SH, SW = 64, 208   # street
RH, RW = 96, 128   # room


# ---------------------------------------------------------------------------------------------------------------
# Reading the files back


def _street(seq: Path) -> dict:
    """A KITTI-layout sequence folder read back: poses (4x4), K, gray images, depth, labels, masks, exposure."""
    root, name = seq.parents[1], seq.name
    rows = np.loadtxt(root / "poses" / f"{name}.txt").reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows
    P2 = next(line for line in (seq / "calib.txt").read_text().splitlines() if line.startswith("P2:"))
    n = len(rows)
    read = lambda sub, i: cv2.imread(str(seq / sub / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)  # noqa: E731
    return {"T": T, "K": np.array([float(v) for v in P2.split()[1:]]).reshape(3, 4)[:, :3], "n": n,
            "gray": [read("image_0", i).astype(np.float64) for i in range(n)],
            "depth": [read("depth_gt", i) / 256.0 for i in range(n)],
            "sem": [read("semantic_gt", i) for i in range(n)],
            "dyn": [read("dynamic_gt", i) > 0 for i in range(n)],
            "exp": np.loadtxt(seq / "exposure_gt.txt").reshape(-1, 2),
            "meta": json.loads((seq / "synthetic.json").read_text()),
            "objects": json.loads((seq / "dynamic_objects_gt.json").read_text())}


def _room(seq: Path) -> dict:
    """A ScanNet-layout sequence folder read back: poses (4x4), K, gray images, depth (m), labels, exposure."""
    n = len(list((seq / "color").glob("*.jpg")))
    return {"T": np.stack([np.loadtxt(seq / "pose" / f"{i}.txt") for i in range(n)]), "n": n,
            "K": np.loadtxt(seq / "intrinsic" / "intrinsic_color.txt")[:3, :3],
            "gray": [cv2.imread(str(seq / "color" / f"{i}.jpg"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
                     for i in range(n)],
            "depth": [cv2.imread(str(seq / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED) / 1000.0 for i in range(n)],
            "label": [cv2.imread(str(seq / "label-filt" / f"{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)],
            "exp": np.loadtxt(seq / "exposure_gt.txt").reshape(-1, 2),
            "meta": json.loads((seq / "synthetic.json").read_text())}


def _digest(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _relative_rotations(T: np.ndarray) -> np.ndarray:
    """R_i^T R_{i+1} of consecutive camera-to-world poses, (n-1, 3, 3)."""
    R = T[:, :3, :3]
    return np.einsum("nji,njk->nik", R[:-1], R[1:])


def _angles_deg(M: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) of rotation matrices, from the trace."""
    return np.degrees(np.arccos(np.clip((np.trace(M, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))


def _axis_angle(M: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis times angle, radians) of rotation matrices with angles well below pi."""
    v = 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], 1)
    s = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.maximum(s, 1e-12) * np.arcsin(np.minimum(s, 1.0))


def _gradient_energy(img: np.ndarray) -> float:
    """Mean squared forward difference of an image in both directions."""
    return float((np.diff(img, axis=0) ** 2).mean() + (np.diff(img, axis=1) ** 2).mean())


def _local_std(img: np.ndarray, mask: np.ndarray, k: int = 9) -> float:
    """Std of the image minus its k x k local mean, over the mask eroded by k (edges and other surfaces out)."""
    hp = img - cv2.blur(img, (k, k))
    inner = cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    assert inner.sum() > 150, inner.sum()
    return float(hp[inner].std())


# ---------------------------------------------------------------------------------------------------------------
# Fast hand-held rotation


def test_rotation_room_median_max_axes_and_depth(tmp_path):
    deg = 8.0
    d = _room(generate("room", tmp_path, frames=25, seed=0, height=RH, width=RW, hardness=Hardness(rotation=deg)))
    rel = _relative_rotations(d["T"])
    ang = _angles_deg(rel)
    assert abs(np.median(ang) - deg) <= 0.15 * deg, np.median(ang)
    assert ang.max() <= 15.0 and ang.min() > 0.5 * deg, ang
    assert np.abs(np.diff(ang)).max() < 0.4 * deg, ang  # smooth from frame to frame
    # Yaw dominant, all three axes used: the world-frame rotation axis is mostly vertical (z up in ScanNet).
    w_world = _axis_angle(np.einsum("nij,njk,nlk->nil", d["T"][:-1, :3, :3], rel, d["T"][:-1, :3, :3]))
    share = np.abs(w_world).sum(0) / np.abs(w_world).sum()
    assert share[2] > 0.5 and share[0] > 0.03 and share[1] > 0.03, share
    w_cam = np.abs(_axis_angle(rel)).sum(0)
    assert np.all(w_cam / w_cam.sum() > 0.05), w_cam
    # Hand-held translation, inside the room's free middle; every pixel hits geometry.
    steps = np.linalg.norm(np.diff(d["T"][:, :3, 3], axis=0), axis=1)
    assert 0.01 < np.median(steps) < 0.10 and steps.max() < 0.25, steps
    W, D, H = d["meta"]["room_size_m"]
    c = d["T"][:, :3, 3]
    assert np.all((c[:, 0] > 1.0) & (c[:, 0] < W - 1.0) & (c[:, 1] > 1.0) & (c[:, 1] < D - 1.0)), c
    assert all(dep.min() > 0.3 for dep in d["depth"])
    assert d["meta"]["hardness"]["rotation"] == deg


def test_rotation_street(tmp_path):
    seq = generate("street", tmp_path, frames=12, seed=2, height=SH, width=SW, name="x",
                   hardness=Hardness(rotation=4.0))
    T = _street(seq)["T"]
    ang = _angles_deg(_relative_rotations(T))
    assert abs(np.median(ang) - 4.0) <= 0.6 and ang.max() <= 15.0, ang
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.75) & (steps < 1.25)), steps  # the car's path is unchanged
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-12)


# ---------------------------------------------------------------------------------------------------------------
# Exposure jumps


def test_exposure_jumps_in_the_files_and_the_images(tmp_path):
    kw = dict(frames=25, seed=3, height=RH, width=RW)
    d = _room(generate("room", tmp_path / "j", hardness=Hardness(exposure_jumps=True), **kw))
    plain = _room(generate("room", tmp_path / "p", **kw))
    a, b = d["exp"][:, 0], d["exp"][:, 1]
    ratio = a[1:] / a[:-1]
    jumps = [i + 1 for i in np.nonzero(np.abs(np.log(ratio)) > math.log(1.15))[0]]
    assert jumps == d["meta"]["hardness"]["exposure_jump_frames"] and len(jumps) >= 1, (jumps, ratio)
    assert 8 <= jumps[0] <= 20 and all(8 <= g <= 20 for g in np.diff(jumps)), jumps
    for j in jumps:  # a jump's factor times the smooth drift's (within 4 % a frame)
        r = a[j] / a[j - 1]
        assert 0.6 * 0.96 <= r <= 0.8 * 1.04 or 1.25 * 0.96 <= r <= 1.6 * 1.04, r
        assert abs(abs(b[j] - b[j - 1]) - 0.03) < 0.005, b
    smooth = np.delete(ratio, np.array(jumps) - 1)
    assert np.all(np.abs(smooth - 1) < 0.04), smooth
    # Image means follow: the raw mean jumps with a_i, the exposure-corrected mean does not.
    m = np.array([g.mean() / 255 for g in d["gray"]])
    corrected = (m - b) / a
    for j in jumps:  # (the offset's step may make up for part of the gain's)
        assert abs(m[j] / m[j - 1] - 1) > 0.08, m
        assert abs(corrected[j] / corrected[j - 1] - 1) < 0.03, corrected
    # The same radiance as without jumps (exposure aside), the same poses and depth.
    m_plain = np.array([g.mean() / 255 for g in plain["gray"]])
    np.testing.assert_allclose(corrected, (m_plain - plain["exp"][:, 1]) / plain["exp"][:, 0], rtol=0.02)
    np.testing.assert_array_equal(d["T"], plain["T"])
    assert all(np.array_equal(x, y) for x, y in zip(d["depth"], plain["depth"]))


def test_exposure_jump_schedule_over_long_sequences():
    factors = []
    for seed in range(20):
        model = ExposureJumps(stream(seed, "exposure-jumps"), Exposure(stream(seed, "exposure")))
        ab = np.array([model(i) for i in range(600)])
        assert np.all((ab[:, 0] >= 0.45) & (ab[:, 0] <= 2.0)) and np.all(np.abs(ab[:, 1]) <= 0.11)
        frames = model.jump_frames(600)
        assert all(8 <= g <= 20 for g in np.diff([0] + frames)), frames
        gain = np.array(model.gain)
        factors += list(gain[1:] / gain[:-1])
    f = np.array(factors)
    assert np.all(((f >= 0.6) & (f <= 0.8)) | ((f >= 1.25) & (f <= 1.6))), f
    assert 0.3 < (f > 1).mean() < 0.7


# ---------------------------------------------------------------------------------------------------------------
# Motion blur


@pytest.mark.parametrize("scene, options", [("street", {}), ("room", {"rotation": 4.0})])
def test_motion_blur_lowers_gradient_energy_and_keeps_the_ground_truth(tmp_path, scene, options):
    hw = dict(height=SH, width=SW) if scene == "street" else dict(height=RH, width=RW)
    kw = dict(frames=6, seed=1, name="x", **hw)
    sharp = generate(scene, tmp_path / "a", hardness=Hardness(**options), **kw)
    blurred = generate(scene, tmp_path / "b", hardness=Hardness(motion_blur=0.6, **options), **kw)
    read = _street if scene == "street" else _room
    a, b = read(sharp), read(blurred)
    for i in range(6):
        assert _gradient_energy(b["gray"][i]) < 0.85 * _gradient_energy(a["gray"][i]), i
        assert abs(b["gray"][i].mean() - a["gray"][i].mean()) < 0.02 * 255  # blur moves light, never adds it
    np.testing.assert_array_equal(a["T"], b["T"])
    np.testing.assert_array_equal(a["exp"], b["exp"])
    assert all(np.array_equal(x, y) for x, y in zip(a["depth"], b["depth"]))
    if scene == "street":
        assert all(np.array_equal(x, y) for x, y in zip(a["dyn"], b["dyn"]))
        assert all(np.array_equal(x, y) for x, y in zip(a["sem"], b["sem"]))
        assert a["objects"] == b["objects"]
    sub = b["meta"]["hardness"]["motion_blur_subframes"]
    assert len(sub) == 6 and all(3 <= n <= 8 for n in sub), sub


# ---------------------------------------------------------------------------------------------------------------
# A lead car at the camera's speed


def test_lead_car_is_large_central_and_nearly_still(tmp_path):
    d = _street(generate("street", tmp_path, frames=12, seed=0, height=SH, width=SW, name="x",
                         hardness=Hardness(lead_car=True)))
    lead_id = d["meta"]["hardness"]["lead_car_id"]
    window = (slice(int(0.55 * SH), int(0.75 * SH)), slice(int(0.45 * SW), int(0.55 * SW)))
    central = np.zeros((SH, SW), bool)
    central[SH // 4:, SW // 4:3 * SW // 4] = True
    depth = []
    for i in range(d["n"]):
        dyn = d["dyn"][i]
        assert (dyn & central).sum() >= 0.08 * SH * SW, (i, dyn.mean())
        assert dyn[window].all() and np.all(d["sem"][i][dyn] == CITYSCAPES_ID["car"])
        depth.append(np.median(d["depth"][i][window]))
        # Its pose: ahead in the camera's lane, in dynamic_objects_gt.json like every moving car.
        (T_wo,) = [np.vstack([np.reshape(o["T_w_o"], (3, 4)), [0, 0, 0, 1]]) for o in d["objects"]["frames"][i]
                   if o["id"] == lead_id]
        x, _, z = (np.linalg.inv(d["T"][i]) @ T_wo)[:3, 3]
        assert 8.0 < z < 14.0 and abs(x) < 1.0, (x, z)
    depth = np.array(depth)
    steps = np.linalg.norm(np.diff(d["T"][:, :3, 3], axis=0), axis=1)
    assert np.all(steps > 0.5), steps
    assert np.all(np.abs(np.diff(depth)) < 0.1 * depth[:-1]), depth


def test_lead_car_without_traffic_is_the_one_moving_object(tmp_path):
    d = _street(generate("street", tmp_path, frames=3, seed=0, height=SH, width=SW, name="x", traffic=False,
                         hardness=Hardness(lead_car=True)))
    assert [o["id"] for o in d["objects"]["objects"]] == [d["meta"]["hardness"]["lead_car_id"]]
    assert all(m.mean() > 0.08 for m in d["dyn"])


# ---------------------------------------------------------------------------------------------------------------
# Low-texture surfaces


def _ego_lane(d: dict, i: int) -> np.ndarray:
    """Road pixels within 0.9 m of the camera's own line and 8 m of it (no lane marking there)."""
    z = d["depth"][i]
    u = np.arange(z.shape[1])[None, :]
    x = (u - d["K"][0, 2]) * z / d["K"][0, 0]
    return (d["sem"][i] == CITYSCAPES_ID["road"]) & ~d["dyn"][i] & (z > 0) & (z < 8.0) & (np.abs(x) < 0.9)


def _texture_share(std: dict[float, float]) -> dict[float, float]:
    """Texture std at each F relative to F = 0, the sensor's noise floor (the std at F = 1) removed in quadrature."""
    floor = std[1.0] ** 2
    base = math.sqrt(std[0.0] ** 2 - floor)
    return {f: math.sqrt(max(s ** 2 - floor, 0.0)) / base for f, s in std.items()}


def test_low_texture_street_road(tmp_path):
    std, runs = {}, {}
    for f in (0.0, 0.5, 1.0):
        runs[f] = d = _street(generate("street", tmp_path / str(f), frames=3, seed=2, name="x",  # 128x416: room for
                                       hardness=Hardness(low_texture=f)))  # a marking-free ego-lane patch
        std[f] = np.mean([_local_std(d["gray"][i], _ego_lane(d, i), k=5) for i in range(3)])
    share = _texture_share(std)
    assert abs(share[0.5] - 0.5) < 0.12 and std[1.0] < 0.5 * std[0.0], (std, share)
    # Nothing else changes: same depth and labels; cars, vegetation and sky keep their pixels' exact values.
    a, b = runs[0.0], runs[1.0]
    for i in range(3):
        assert np.array_equal(a["depth"][i], b["depth"][i]) and np.array_equal(a["sem"][i], b["sem"][i])
        other = np.isin(a["sem"][i], [CITYSCAPES_ID[k] for k in ("car", "vegetation", "sky", "pole")])
        assert other.sum() > 500 and np.array_equal(a["gray"][i][other], b["gray"][i][other])


def test_low_texture_room_walls(tmp_path):
    std = {}
    for f in (0.0, 0.5, 1.0):
        d = _room(generate("room", tmp_path / str(f), frames=3, seed=2, height=RH, width=RW,
                           hardness=Hardness(low_texture=f)))
        std[f] = np.mean([_local_std(d["gray"][i], d["label"][i] == NYU40_ID["wall"]) for i in range(3)])
    share = _texture_share(std)
    assert abs(share[0.5] - 0.5) < 0.12 and std[1.0] < 0.4 * std[0.0], (std, share)


# ---------------------------------------------------------------------------------------------------------------
# Off by default, deterministic, refused when out of range


@pytest.mark.parametrize("scene", ["street", "room"])
def test_defaults_are_byte_identical_to_explicit_off_values(tmp_path, scene):
    kw = dict(frames=2, seed=7, height=32, width=104, name="x")
    off = Hardness(rotation=0.0, exposure_jumps=False, motion_blur=0.0, lead_car=False, low_texture=0.0)
    generate(scene, tmp_path / "a", **kw)
    generate(scene, tmp_path / "b", hardness=off, **kw)
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert a == b and len(a) > 10
    assert "hardness" not in json.loads(next(v for k, v in a.items() if k.endswith("synthetic.json")))


def test_all_options_deterministic_prefix_and_worker_independent(tmp_path):
    hard = Hardness(rotation=6.0, exposure_jumps=True, motion_blur=0.3, lead_car=True, low_texture=0.5)
    kw = dict(seed=5, height=32, width=104, name="x", hardness=hard)
    for folder, frames, workers in (("one", 3, 1), ("two", 3, 2), ("long", 4, 1)):
        generate("street", tmp_path / folder, frames=frames, workers=workers, **kw)
    one, two, longer = (_digest(tmp_path / folder) for folder in ("one", "two", "long"))
    assert one == two and "poses/x.txt" in one
    for k, v in one.items():
        if any(sub in k for sub in ("image_2", "depth_gt", "dynamic_gt")):
            assert longer[k] == v, k
    meta = json.loads(one["sequences/x/synthetic.json"])["hardness"]
    assert {k: meta[k] for k in ("rotation", "exposure_jumps", "motion_blur", "lead_car", "low_texture")} == \
        {"rotation": 6.0, "exposure_jumps": True, "motion_blur": 0.3, "lead_car": True, "low_texture": 0.5}


@pytest.mark.parametrize("options, option", [
    ({"rotation": -1.0}, "rotation"), ({"rotation": 12.5}, "rotation"), ({"rotation": float("nan")}, "rotation"),
    ({"rotation": "8"}, "rotation"), ({"motion_blur": 1.5}, "motion_blur"), ({"motion_blur": -0.1}, "motion_blur"),
    ({"low_texture": 2.0}, "low_texture"), ({"exposure_jumps": "yes"}, "exposure_jumps"),
    ({"lead_car": 1}, "lead_car"),
])
def test_bad_values_name_the_option(options, option):
    with pytest.raises(ValueError, match=f"^{option} ") as info:
        Hardness(**options)
    assert isinstance(info.value, HardnessError) and info.value.option == option
    if option == "rotation":
        assert "at most 12" in str(info.value)


def test_lead_car_is_refused_in_the_room(tmp_path):
    with pytest.raises(ValueError, match="lead_car applies to the street scene only"):
        generate("room", tmp_path / "r", frames=2, seed=0, hardness=Hardness(lead_car=True))
    assert not (tmp_path / "r").exists()


def _synth(*args) -> object:
    return CliRunner().invoke(main, ["synth", *[str(a) for a in args]], catch_exceptions=False)


@pytest.mark.parametrize("args, flag", [
    (["--scene", "room", "--rotation", "13"], "--rotation"), (["--scene", "room", "--rotation", "nan"], "--rotation"),
    (["--scene", "street", "--motion-blur", "1.2"], "--motion-blur"),
    (["--scene", "street", "--low-texture", "-0.5"], "--low-texture"),
    (["--scene", "room", "--lead-car"], "--lead-car"),
])
def test_cli_refuses_bad_values_naming_the_flag(tmp_path, args, flag):
    res = _synth(*args, "--frames", 2, tmp_path / "o")
    assert res.exit_code == 2 and flag in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_cli_flags_reach_the_render(tmp_path):
    res = _synth("--scene", "street", "--frames", 2, "--seed", 1, "--height", 32, "--width", 104, "--rotation", 3,
                 "--exposure-jumps", "--motion-blur", 0.2, "--lead-car", "--low-texture", 0.4, tmp_path / "s")
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "s" / "sequences" / "street_s1" / "synthetic.json").read_text())["hardness"]
    assert (meta["rotation"], meta["exposure_jumps"], meta["motion_blur"], meta["lead_car"], meta["low_texture"]) == \
        (3.0, True, 0.2, True, 0.4)
