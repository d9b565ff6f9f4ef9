"""The synthetic generator: layouts, determinism, and above all exact geometry (warping one frame into another with
the written depth, intrinsics and poses reproduces it on static, unoccluded pixels). Files are read back with
cv2/numpy directly, independent of the dataset readers."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend_eval.datasets.synthetic import generate
from frontend_eval.labels import CITYSCAPES_ID, NYU40_ID

STREET_FRAMES, ROOM_FRAMES = 16, 12


# ---------------------------------------------------------------------------------------------------------------
# Reading the written files back


def _kitti(root: Path, name: str) -> dict:
    seq = root / "sequences" / name
    calib = {}
    for line in (seq / "calib.txt").read_text().splitlines():
        key, vals = line.split(":", 1)
        calib[key] = np.array([float(v) for v in vals.split()])
    poses = np.loadtxt(root / "poses" / f"{name}.txt").reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, :3, :4] = poses
    n = len(poses)
    return {
        "seq": seq, "calib": calib, "K": calib["P2"].reshape(3, 4)[:, :3], "T": T, "n": n,
        "rgb": [cv2.cvtColor(cv2.imread(str(seq / "image_2" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB).astype(np.float64)
                / 255 for i in range(n)],
        "depth": [cv2.imread(str(seq / "depth_gt" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) / 256.0 for i in range(n)],
        "sem": [cv2.imread(str(seq / "semantic_gt" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)],
        "dyn": [cv2.imread(str(seq / "dynamic_gt" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0 for i in range(n)],
        "exp": np.loadtxt(seq / "exposure_gt.txt").reshape(-1, 2),
    }


def _scannet(seq: Path) -> dict:
    n = len(list((seq / "color").glob("*.jpg")))
    return {
        "seq": seq, "n": n, "K": np.loadtxt(seq / "intrinsic" / "intrinsic_color.txt")[:3, :3],
        "T": np.stack([np.loadtxt(seq / "pose" / f"{i}.txt") for i in range(n)]),
        "rgb": [cv2.cvtColor(cv2.imread(str(seq / "color" / f"{i}.jpg")), cv2.COLOR_BGR2RGB).astype(np.float64) / 255
                for i in range(n)],
        "depth": [cv2.imread(str(seq / "depth" / f"{i}.png"), cv2.IMREAD_UNCHANGED) / 1000.0 for i in range(n)],
        "label": [cv2.imread(str(seq / "label-filt" / f"{i}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)],
        "dyn": [np.zeros(1, bool)] * n,
        "exp": np.loadtxt(seq / "exposure_gt.txt").reshape(-1, 2),
    }


@pytest.fixture(scope="module")
def street(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("street")
    folder = generate("street", root, frames=STREET_FRAMES, seed=3, name="07")
    assert folder == root / "sequences" / "07"
    return _kitti(root, "07") | {"root": root}


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("room")
    folder = generate("room", root, frames=ROOM_FRAMES, seed=5, name="scene0000_00")
    assert folder == root / "scene0000_00"
    return _scannet(folder)


# ---------------------------------------------------------------------------------------------------------------
# Warping


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    u1, v1 = np.minimum(u0 + 1, img.shape[1] - 1), np.minimum(v0 + 1, img.shape[0] - 1)
    fu, fv = (u - u0)[:, None], (v - v0)[:, None]
    img = img.reshape(img.shape[0], img.shape[1], -1)
    return ((img[v0, u0] * (1 - fu) + img[v0, u1] * fu) * (1 - fv) + (img[v1, u0] * (1 - fu) + img[v1, u1] * fu) * fv)


def warp(d: dict, i: int, j: int, shift: float = 0.0) -> dict:
    """Warp frame i into frame j with depth_j: per pixel of j that has depth and lands inside i, the residual of the
    exposure-corrected colours, whether frame i's depth agrees (unoccluded) and whether it is static in both."""
    K = d["K"]
    H, W = d["depth"][j].shape
    v, u = np.nonzero(d["depth"][j] > 0)
    z = d["depth"][j][v, u]
    X = (np.stack([u, v, np.ones_like(u)], 1).astype(np.float64) @ np.linalg.inv(K).T) * z[:, None]
    T_wi = d["T"][i].copy()
    T_wi[0, 3] += shift
    T_ij = np.linalg.inv(T_wi) @ d["T"][j]
    Xi = X @ T_ij[:3, :3].T + T_ij[:3, 3]
    zi = Xi[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ui = K[0, 0] * Xi[:, 0] / zi + K[0, 2]
        vi = K[1, 1] * Xi[:, 1] / zi + K[1, 2]
    inside = (zi > 0.1) & (ui >= 0) & (ui <= W - 1.001) & (vi >= 0) & (vi <= H - 1.001)
    u, v, z, ui, vi, zi = u[inside], v[inside], z[inside], ui[inside], vi[inside], zi[inside]
    (ai, bi), (aj, bj) = d["exp"][i], d["exp"][j]
    ci = (_bilinear(d["rgb"][i], ui, vi) - bi) / ai
    cj = (d["rgb"][j][v, u] - bj) / aj
    res = np.abs(ci.mean(1) - cj.mean(1))  # on gray, as direct alignment compares
    # Unoccluded: frame i's depth there agrees within 2% (inverse depth interpolated: it is affine on planes).
    di = d["depth"][i]
    u0, v0 = np.floor(ui).astype(int), np.floor(vi).astype(int)
    has = np.ones(len(u), bool)
    for du in (0, 1):
        for dv in (0, 1):
            has &= di[np.minimum(v0 + dv, H - 1), np.minimum(u0 + du, W - 1)] > 0
    with np.errstate(divide="ignore"):
        inv_i = np.where(di > 0, 1.0 / np.maximum(di, 1e-9), 0.0)
    agree = has & (np.abs(1.0 / np.maximum(_bilinear(inv_i, ui, vi)[:, 0], 1e-9) - zi) < 0.02 * zi)
    dyn_j = d["dyn"][j][v, u] if d["dyn"][j].size > 1 else np.zeros(len(u), bool)
    dyn_i = d["dyn"][i][np.rint(vi).astype(int), np.rint(ui).astype(int)] if d["dyn"][i].size > 1 else dyn_j
    return {"res": res, "agree": agree, "static": ~dyn_j & ~dyn_i, "dyn_j": dyn_j, "pix": (v, u)}


def _static_residuals(d: dict, i: int, j: int) -> tuple[float, float, int]:
    """Median residual on static unoccluded pixels with the true pose, and on the same pixels with a 0.3 m error."""
    good = warp(d, i, j)
    keep = good["static"] & good["agree"]
    bad = warp(d, i, j, shift=0.3)
    pix = set(zip(*[p[keep] for p in good["pix"]]))
    bad_keep = np.array([(a, b) in pix for a, b in zip(*bad["pix"])], bool) & bad["static"]
    return float(np.median(good["res"][keep])), float(np.median(bad["res"][bad_keep])), int(keep.sum())


def _assert_warp_exact_and_informative(d, i, j, min_coverage, max_median):
    """Over ``min_coverage`` of frame j is static and unoccluded, its median residual is below ``max_median`` with
    the true pose and at least 3 times that with a 0.3 m error."""
    med, med_wrong, n = _static_residuals(d, i, j)
    h, w = d["depth"][j].shape
    assert n > min_coverage * h * w, n
    assert med < max_median, med
    assert med_wrong >= 3 * med, (med, med_wrong)


# ---------------------------------------------------------------------------------------------------------------
# Street


@pytest.mark.parametrize("i, j", [(4, 5), (8, 11), (12, 13), (3, 0)])
def test_street_warp_is_exact_and_informative(street, i, j):
    _assert_warp_exact_and_informative(street, i, j, min_coverage=0.25, max_median=0.02)


def test_street_moving_cars_exist_and_break_the_static_warp(street):
    fractions = [float(m.mean()) for m in street["dyn"]]
    assert max(fractions) > 0.05, fractions
    assert sum(f > 0 for f in fractions) >= len(fractions) // 2
    static_ok, dyn_ok, dyn_res, static_res = [], [], [], []
    for j in range(1, street["n"]):
        r = warp(street, j - 1, j)
        ok = r["agree"] & (r["res"] < 0.03)
        static_ok.append(ok[r["static"]])
        dyn_ok.append(ok[r["dyn_j"]])
        dyn_res.append(r["res"][r["dyn_j"]])
        static_res.append(r["res"][r["static"] & r["agree"]])
    static_ok, dyn_ok = np.concatenate(static_ok), np.concatenate(dyn_ok)
    assert dyn_ok.size > 1000
    assert static_ok.mean() > 0.8, static_ok.mean()
    assert dyn_ok.mean() < 0.3, dyn_ok.mean()
    assert np.median(np.concatenate(dyn_res)) > 2 * np.median(np.concatenate(static_res))


def test_street_layout(street):
    seq, n = street["seq"], STREET_FRAMES
    for sub in ("image_0", "image_2", "depth_gt", "semantic_gt", "dynamic_gt"):
        names = sorted(p.name for p in (seq / sub).iterdir())
        assert names == [f"{i:06d}.png" for i in range(n)], sub
    for key in ("P0", "P1", "P2", "P3"):
        assert street["calib"][key].size == 12
    P0, P1 = street["calib"]["P0"].reshape(3, 4), street["calib"]["P1"].reshape(3, 4)
    np.testing.assert_allclose(P0, street["calib"]["P2"].reshape(3, 4))
    assert P0[0, 3] == 0 and P1[0, 3] / P1[0, 0] == pytest.approx(-0.54)
    K = street["K"]
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
                               [718.856 * 416 / 1241, 718.856 * 128 / 376, 607.1928 * 416 / 1241, 185.2157 * 128 / 376])
    assert len((street["root"] / "poses" / "07.txt").read_text().split("\n")) - 1 == n
    np.testing.assert_allclose(street["T"][0], np.eye(4), atol=1e-12)
    times = np.loadtxt(seq / "times.txt")
    np.testing.assert_allclose(times, 0.1 * np.arange(n))
    img = cv2.imread(str(seq / "image_2" / "000000.png"), cv2.IMREAD_UNCHANGED)
    gray = cv2.imread(str(seq / "image_0" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (128, 416, 3) and img.dtype == np.uint8 and gray.shape == (128, 416)
    assert cv2.imread(str(seq / "depth_gt" / "000000.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    a, b = street["exp"][:, 0], street["exp"][:, 1]
    assert street["exp"].shape == (n, 2) and np.all((0.85 <= a) & (a <= 1.15)) and np.all(np.abs(b) <= 0.05)
    objects = json.loads((seq / "dynamic_objects_gt.json").read_text())
    assert len(objects["frames"]) == n and objects["objects"]


def test_street_semantics_and_sky(street):
    classes = set(np.unique(np.concatenate([s.ravel() for s in street["sem"]])).tolist())
    for name in ("road", "sidewalk", "building", "sky", "car", "pole", "vegetation"):
        assert CITYSCAPES_ID[name] in classes, name
    for sem, depth, dyn in zip(street["sem"], street["depth"], street["dyn"]):
        sky = sem == CITYSCAPES_ID["sky"]
        assert sky.any() and np.all(depth[sky] == 0)
        assert depth[depth > 0].min() > 1.0  # nothing is that close in the street (and uint16 never wraps)
        assert np.all(sem[dyn] == CITYSCAPES_ID["car"])


def test_street_road_depth_matches_the_ground_plane(street):
    K, (h, w) = street["K"], street["depth"][0].shape
    for i in range(street["n"]):
        u, v = w // 2, h - 5
        assert street["sem"][i][v, u] == CITYSCAPES_ID["road"]
        T = street["T"][i]
        d = T[:3, :3] @ np.linalg.inv(K) @ np.array([u, v, 1.0])
        z = (1.65 - T[1, 3]) / d[1]  # ground plane y = 1.65 in camera 0's frame; rays have camera z = 1
        assert abs(street["depth"][i][v, u] - z) < 0.01


def test_street_camera_motion(street):
    steps = np.linalg.norm(np.diff(street["T"][:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.75) & (steps < 1.25)), steps
    assert np.allclose(street["T"][:, 1, 3], 0.0, atol=1e-9)  # constant camera height
    forward = street["T"][:, :3, 2]
    assert np.all(forward[:, 2] > 0.9)


# ---------------------------------------------------------------------------------------------------------------
# Room


@pytest.mark.parametrize("i, j", [(2, 3), (5, 8), (9, 10)])
def test_room_warp_is_exact_and_informative(room, i, j):
    _assert_warp_exact_and_informative(room, i, j, min_coverage=0.5, max_median=0.03)


def test_room_layout_and_content(room):
    seq, n = room["seq"], ROOM_FRAMES
    assert sorted(p.name for p in (seq / "color").iterdir()) == sorted(f"{i}.jpg" for i in range(n))
    for sub, ext in (("depth", "png"), ("pose", "txt"), ("label-filt", "png")):
        assert sorted(p.name for p in (seq / sub).iterdir()) == sorted(f"{i}.{ext}" for i in range(n)), sub
    Kc = np.loadtxt(seq / "intrinsic" / "intrinsic_color.txt")
    Kd = np.loadtxt(seq / "intrinsic" / "intrinsic_depth.txt")
    assert Kc.shape == (4, 4) and np.array_equal(Kc, Kd)
    np.testing.assert_allclose(Kc[:3, :3], [[1170 * 320 / 1296, 0, 160], [0, 1170 * 240 / 968, 120], [0, 0, 1]])
    assert room["rgb"][0].shape == (240, 320, 3)
    depth = cv2.imread(str(seq / "depth" / "0.png"), cv2.IMREAD_UNCHANGED)
    label = cv2.imread(str(seq / "label-filt" / "0.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and label.dtype == np.uint16 and depth.min() > 0
    assert all(np.loadtxt(seq / "pose" / f"{i}.txt").shape == (4, 4) for i in range(n))
    assert room["exp"].shape == (n, 2)
    classes = set(np.unique(np.concatenate([lab.ravel() for lab in room["label"]])).tolist())
    assert {NYU40_ID["wall"], NYU40_ID["floor"]} <= classes and len(classes) >= 3
    steps = np.linalg.norm(np.diff(room["T"][:, :3, 3], axis=0), axis=1)
    assert 0.005 < np.median(steps) < 0.04 and steps.max() < 0.06, steps  # hand-held: 1-3 cm a frame
    z = room["T"][:, 2, 3]  # z-up world: camera at hand height
    assert np.all((z > 1.0) & (z < 1.9))


# ---------------------------------------------------------------------------------------------------------------
# Determinism


def _digest(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("scene", ["street", "room"])
def test_deterministic_by_seed(tmp_path, scene):
    a = _digest(generate(scene, tmp_path / "a", frames=3, seed=11, name="x"))
    b = _digest(generate(scene, tmp_path / "b", frames=3, seed=11, name="x"))
    c = _digest(generate(scene, tmp_path / "c", frames=3, seed=12, name="x"))
    assert a == b
    images = [k for k in a if k.endswith((".png", ".jpg")) and ("image_2" in k or "color" in k)]
    assert images and all(a[k] != c[k] for k in images)


def test_short_sequence_is_a_prefix_and_workers_do_not_matter(tmp_path):
    short = _digest(generate("street", tmp_path / "s", frames=2, seed=4, name="x", height=64, width=208))
    long = _digest(generate("street", tmp_path / "l", frames=4, seed=4, name="x", height=64, width=208, workers=2))
    for k, v in short.items():
        if "image_2" in k or "depth_gt" in k or "dynamic_gt" in k:
            assert long[k] == v, k


def test_street_without_traffic_is_the_same_street_with_nothing_moving(tmp_path):
    """traffic=False: no dynamic pixel, no moving object, the same poses, and the same depth and colour wherever
    the street with traffic shows static scenery (no car shadows or reflections reach other pixels)."""
    kw = dict(frames=4, seed=3, name="x", height=64, width=208)
    a = _kitti(generate("street", tmp_path / "a", **kw).parents[1], "x")
    b = _kitti(generate("street", tmp_path / "b", traffic=False, **kw).parents[1], "x")
    assert sum(m.sum() for m in a["dyn"]) > 100
    assert not any(m.any() for m in b["dyn"])
    np.testing.assert_array_equal(a["T"], b["T"])
    for i in range(4):
        static = ~a["dyn"][i]
        np.testing.assert_array_equal(a["depth"][i][static], b["depth"][i][static])
        np.testing.assert_array_equal(a["rgb"][i][static], b["rgb"][i][static])
        assert np.abs(a["depth"][i][~static] - b["depth"][i][~static]).max() > 0  # the cars were in front
    objects = json.loads((b["seq"] / "dynamic_objects_gt.json").read_text())
    assert objects["objects"] == [] and objects["frames"] == [[]] * 4
    assert json.loads((b["seq"] / "synthetic.json").read_text())["traffic"] is False
    with pytest.raises(ValueError, match="street scene only"):
        generate("room", tmp_path / "r", frames=2, seed=0, traffic=False)


def test_rejects_unknown_scene(tmp_path):
    with pytest.raises(ValueError, match="unknown scene"):
        generate("forest", tmp_path, frames=2, seed=0)


# ---------------------------------------------------------------------------------------------------------------
# Through the readers (the layouts are what they load)


def test_readers_load_the_generated_sequences(street, room):
    from frontend_eval.datasets import open_dataset

    seq = open_dataset(street["root"]).sequence("07")
    assert len(seq) == STREET_FRAMES and (seq.height, seq.width) == (128, 416)
    np.testing.assert_allclose(seq.K, street["K"], rtol=1e-9)
    f = seq[3]
    np.testing.assert_allclose(f.T_w_c, street["T"][3], atol=1e-8)
    np.testing.assert_allclose(f.depth, street["depth"][3], atol=1e-6)
    np.testing.assert_array_equal(f.dynamic, street["dyn"][3])
    np.testing.assert_allclose(f.color, street["rgb"][3], atol=1e-6)

    rseq = open_dataset(room["seq"].parent).sequence(room["seq"].name)
    assert len(rseq) == ROOM_FRAMES and (rseq.height, rseq.width) == (240, 320)
    g = rseq[2]
    np.testing.assert_allclose(g.T_w_c, room["T"][2], atol=1e-8)
    np.testing.assert_allclose(g.depth, room["depth"][2], atol=1e-6)
