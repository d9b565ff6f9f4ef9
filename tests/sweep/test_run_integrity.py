"""RUN folders that cannot be silently corrupted: per-part checksums (truncated, emptied or garbage parts are named
and computed again), the run manifest behind ``table``, an exclusive lock (a live holder refuses, a dead one's lock
is taken over), a fingerprint of the inputs and the configuration that a resume must match, SIGINT / SIGTERM
(exit 130 / 143, tables marked partial, the resume command printed), bad input found mid-run (the run marked
failed), and the sweep's other refusals (no snippet fits, runs with nothing in common, an output folder that
cannot be written)."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

from frontend_eval.datasets.synthetic import generate
from frontend_eval.reporting.tables import read_snippets

SETTINGS = "full,none"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """12 frames: 8 five-frame snippets (stride 1), run in batches of 4 -> 2 batches x 2 settings = 4 units."""
    root = tmp_path_factory.mktemp("street")
    generate("street", root, frames=12, seed=5)
    return root


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    cfg = tmp_path_factory.mktemp("cfg") / "b4.yaml"
    cfg.write_text("dataset:\n  height: 128\n  width: 416\nevaluation:\n  batch_size: 4\n")
    return cfg


def run_args(street, config, out, settings=SETTINGS):
    return ["run", "--data", street, "--config", config, "--methods", "frontend", "--settings", settings, "--quiet",
            "--out", out]


@pytest.fixture(scope="module")
def reference(street, config, tmp_path_factory):
    """An uninterrupted run: the numbers every resumed run must reproduce."""
    out = tmp_path_factory.mktemp("runs") / "ref"
    res = invoke(*run_args(street, config, out))
    assert res.exit_code == 0, res.output
    return out


def rows(run: Path) -> pd.DataFrame:
    return read_snippets(run / "snippets.csv").drop(columns="seconds")


def manifest(run: Path) -> dict:
    return json.loads((run / "manifest.json").read_text())


def copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_a_complete_run_has_verified_parts_and_manifest(reference):
    doc = manifest(reference)
    assert doc["status"] == "complete" and doc["units_total"] == doc["units_done"] == 4
    assert doc["files"]["snippets.csv"]["rows"] == 16  # 8 snippets x 2 settings
    parts = sorted((reference / "parts").glob("*.manifest.json"))
    assert len(parts) == 4
    import hashlib

    for p in parts:  # every checksum recomputed here with hashlib on the files themselves
        part = json.loads(p.read_text())
        for rel, entry in part["files"].items():
            data = (reference / rel).read_bytes()
            assert hashlib.sha256(data).hexdigest() == entry["sha256"] and len(data) == entry["bytes"]
            if rel.endswith(".csv") and not rel.endswith(".seg.csv"):
                assert entry["rows"] == 4 == len(pd.read_csv(reference / rel))
    text = (reference / "snippets.csv").read_bytes()
    assert hashlib.sha256(text).hexdigest() == doc["files"]["snippets.csv"]["sha256"]
    assert not (reference / ".lock").exists()  # released at the end


def test_the_run_folder_keeps_the_names_runs_have_always_written(reference, street):
    """Every file is where frontend-eval has always put it (so a run folder made by an older version reads and
    resumes): the names spelled out here, and no temporary file left behind."""
    names = {p.relative_to(reference).as_posix() for p in reference.rglob("*") if p.is_file()}
    data = Path(street).name  # the dataset's label: its folder's name
    unit = f"kitti_snippets__{data}__street_s5__frontend-full__000000"
    for rel in ("config.yaml", "inputs.json", "versions.json", "manifest.json", "snippets.csv", "segmentation.csv",
                f"parts/{unit}.csv", f"parts/{unit}.manifest.json", "tables/table1.md", "tables/table1.tex",
                f"trajectories/kitti_snippets/{data}/street_s5/frontend-full/000004.txt",
                f"trajectories/kitti_snippets/{data}/street_s5/gt/000004.txt",
                "figures/ate_kitti_snippets.png", "figures/outlier_mask.npz", "figures/outlier_mask.png"):
        assert rel in names, (rel, sorted(names))
    assert not [n for n in names if n.endswith(".tmp") or ".tmp." in n]


def test_run_layout_names():
    from frontend_eval.sweep.layout import RunLayout, method_label

    lay = RunLayout("/r")
    assert lay.trajectory("kitti_snippets", "my data", "seq/1", method_label("frontend", "om_dw"), 16) == Path(
        "/r/trajectories/kitti_snippets/my_data/seq_1/frontend-om_dw/000016.txt")
    assert lay.trajectory("scannet_snippets", "room", "room_s1", method_label("orb_short", ""), 3) == Path(
        "/r/trajectories/scannet_snippets/room/room_s1/orb_short/000003.txt")
    assert lay.sequence_output("my data", "09", "none") == Path("/r/sequences/my_data/09/none")
    assert lay.part_segmentation("k") == Path("/r/parts/k.seg.csv") and lay.lock == Path("/r/.lock")
    assert lay.point_cloud_figure("a b", "full") == Path("/r/figures/pointcloud_a_b_full.png")
    assert lay.relative(lay.part_manifest("k")) == "parts/k.manifest.json"


def test_part_keys_are_read_from_rows_files_and_manifests(tmp_path):
    from frontend_eval.sweep.layout import RunLayout

    lay = RunLayout(tmp_path)
    assert lay.part_keys() == []
    (tmp_path / "parts").mkdir()
    for name in ("b.csv", "b.seg.csv", "a.manifest.json", "c.seg.csv", ".b.csv.x8k2.tmp"):
        (tmp_path / "parts" / name).write_text("")
    assert lay.part_keys() == ["a", "b"]


def test_an_atomic_write_that_fails_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    from frontend_eval.atomic import atomic_write

    target = tmp_path / "snippets.csv"
    target.write_text("old\n")

    def half(f):
        f.write(b"half a fi")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        atomic_write(target, half)
    assert target.read_text() == "old\n" and os.listdir(tmp_path) == ["snippets.csv"]


def test_trajectory_and_point_cloud_files_are_written_atomically(tmp_path, monkeypatch):
    """Each writer leaves its file whole, with the mode open() gives (0o666 less the umask) and no temporary; a
    write that fails at the rename keeps the file that was there."""
    import frontend_eval.atomic as A
    from frontend_eval.reporting.pointcloud import write_ply
    from frontend_eval.trajectory_io import write_kitti_poses, write_tum_trajectory

    umask = os.umask(0)
    os.umask(umask)
    poses = np.tile(np.eye(4), (3, 1, 1))
    writers = {"t.txt": lambda p: write_tum_trajectory(p, np.arange(3.0), poses),
               "k.txt": lambda p: write_kitti_poses(p, poses),
               "c.ply": lambda p: write_ply(p, np.zeros((2, 3), np.float32), np.zeros((2, 3), np.uint8))}
    for name, write in writers.items():
        write(tmp_path / name)
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask
    assert sorted(os.listdir(tmp_path)) == sorted(writers)
    assert (tmp_path / "k.txt").read_text().splitlines()[0].split()[:4] == ["1.000000000e+00"] + ["0.000000000e+00"] * 3

    def full_disk(*a):
        raise OSError(28, "No space left on device")

    before = {name: (tmp_path / name).read_bytes() for name in writers}
    monkeypatch.setattr(A.os, "replace", full_disk)
    for name, write in writers.items():
        with pytest.raises(OSError):
            write(tmp_path / name)
    monkeypatch.undo()
    assert {name: (tmp_path / name).read_bytes() for name in writers} == before
    assert sorted(os.listdir(tmp_path)) == sorted(writers)


def test_a_folder_written_atomically_appears_whole_or_not_at_all(tmp_path):
    from frontend_eval.atomic import atomic_folder

    target = tmp_path / "street"
    with pytest.raises(RuntimeError):
        with atomic_folder(target) as tmp:
            (tmp / "frame").write_text("1")
            raise RuntimeError("rendering stopped")
    assert os.listdir(tmp_path) == []
    target.mkdir()
    (target / "left_over").write_text("an incomplete attempt")
    with atomic_folder(target) as tmp:
        (tmp / "frame").write_text("2")
    assert os.listdir(tmp_path) == ["street"] and os.listdir(target) == ["frame"]


def test_truncated_empty_and_garbage_parts_are_named_and_recomputed(reference, street, config, tmp_path):
    out = copy_run(reference, tmp_path / "run")
    keys = sorted(p.name[: -len(".manifest.json")] for p in (out / "parts").glob("*.manifest.json"))
    truncated, empty, garbage = (out / "parts" / f"{k}.csv" for k in keys[:3])
    truncated.write_bytes(truncated.read_bytes()[:700])  # a header and about two rows: 4 were recorded
    empty.write_bytes(b"")
    garbage.write_bytes(os.urandom(300))
    res = invoke("table", out)  # never tables from what is left
    assert res.exit_code == 2, res.output
    assert "3 of 4 finished units fail their check" in res.output and "--resume" in res.output
    assert "Traceback" not in res.output
    res = invoke(*run_args(street, config, out), "--resume")
    assert res.exit_code == 0, res.output
    for p in (truncated, empty, garbage):
        assert f"parts/{p.name}: checksum differs from its manifest" in res.output
    assert "(3 batches run now)" in res.output
    pd.testing.assert_frame_equal(rows(out), rows(reference))
    assert manifest(out)["status"] == "complete"


def test_table_rebuilds_a_truncated_snippets_csv_from_the_parts(reference, tmp_path):
    out = copy_run(reference, tmp_path / "run")
    csv = out / "snippets.csv"
    csv.write_text("".join(csv.read_text().splitlines(keepends=True)[:15]))  # 14 of 16 rows left
    res = invoke("table", out)
    assert res.exit_code == 0, res.output
    assert "snippets.csv did not match the verified parts: rebuilt from 4 parts" in res.output
    t1 = pd.read_csv(out / "tables" / "table1.csv")
    assert t1["n"].tolist() == [8, 8]  # every snippet is back, per setting
    pd.testing.assert_frame_equal(rows(out), rows(reference))


def test_without_parts_a_changed_snippets_csv_is_an_error(reference, tmp_path):
    """A results folder keeps snippets.csv and manifest.json but no parts/: an edit cannot be repaired, so it is
    named."""
    import shutil

    out = copy_run(reference, tmp_path / "run")
    shutil.rmtree(out / "parts")
    assert invoke("table", out).exit_code == 0
    csv = out / "snippets.csv"
    csv.write_text("".join(csv.read_text().splitlines(keepends=True)[:15]))
    res = invoke("table", out)
    assert res.exit_code == 2, res.output
    assert "snippets.csv" in res.output and "14 rows, 16 recorded" in res.output


def test_a_live_lock_refuses_a_second_run_and_a_table(reference, street, config, tmp_path):
    from frontend_eval.sweep.lock import RunLock

    out = tmp_path / "locked"
    with RunLock(out):
        res = invoke(*run_args(street, config, out, "full"))
        assert res.exit_code == 2, res.output
        assert f"is in use by pid {os.getpid()}" in res.output
        assert not (out / "config.yaml").exists()  # nothing was written
        copy = copy_run(reference, tmp_path / "copy")
        with RunLock(copy):
            res = invoke("table", copy)
            assert res.exit_code == 2 and "is in use by pid" in res.output
    assert not (out / ".lock").exists()


def test_a_stale_lock_is_taken_over_and_another_hosts_refused(street, config, tmp_path):
    import socket

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "stale"
    out.mkdir()
    (out / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": "then",
                                           "command": "frontend-eval run (killed)"}))
    res = invoke(*run_args(street, config, out, "full"))
    assert res.exit_code == 0, res.output
    assert f"taking over the stale lock of pid {dead.pid}" in res.output
    other = tmp_path / "other"
    other.mkdir()
    (other / ".lock").write_text(json.dumps({"pid": 1, "host": "not-this-host", "started": "then", "command": "x"}))
    res = invoke(*run_args(street, config, other, "full"))
    assert res.exit_code == 2 and "not-this-host" in res.output and "delete the file" in res.output


def _interrupted_run(street, config, out, monkeypatch, after: int = 1):
    """A run stopped by Ctrl-C after ``after`` units (in-process, KeyboardInterrupt from the unit runner)."""
    import frontend_eval.sweep.executors as S

    real = S.run_unit
    calls = {"n": 0}

    def interrupt(ctx, unit, want_figure=False):
        calls["n"] += 1
        if calls["n"] > after:
            raise KeyboardInterrupt
        return real(ctx, unit, want_figure)

    monkeypatch.setattr(S, "run_unit", interrupt)
    res = invoke(*run_args(street, config, out))
    monkeypatch.setattr(S, "run_unit", real)
    return res


def test_resume_refuses_other_inputs_at_the_same_path(config, tmp_path, monkeypatch):
    data = tmp_path / "data"
    generate("street", data, frames=12, seed=5, name="s")
    out = tmp_path / "run"
    res = _interrupted_run(data, config, out, monkeypatch)
    assert res.exit_code == 130, res.output
    import shutil

    shutil.rmtree(data)
    generate("street", data, frames=12, seed=6, name="s")  # re-synthesised with another seed, same folder
    res = invoke(*run_args(data, config, out), "--resume")
    assert res.exit_code == 2, res.output
    assert "inputs changed since the run started" in res.output and "s: ground-truth poses changed" in res.output
    (out / "inputs.json").unlink()  # the parts carry the fingerprint's checksum too
    res = invoke(*run_args(data, config, out), "--resume")
    assert res.exit_code == 2 and "computed from other inputs" in res.output


def test_deleting_config_yaml_does_not_let_another_config_resume(reference, street, config, tmp_path, monkeypatch):
    out = tmp_path / "run"
    assert _interrupted_run(street, config, out, monkeypatch).exit_code == 130
    (out / "config.yaml").unlink()
    res = invoke(*run_args(street, config, out, "full,om_dw"), "--resume")
    assert res.exit_code == 2, res.output
    assert "made with another configuration" in res.output
    res = invoke(*run_args(street, config, out), "--resume")  # the command that started it
    assert res.exit_code == 0, res.output
    pd.testing.assert_frame_equal(rows(out), rows(reference))


def test_ctrl_c_in_process_marks_the_run_partial(reference, street, config, tmp_path, monkeypatch):
    out = tmp_path / "run"
    res = _interrupted_run(street, config, out, monkeypatch, after=1)
    assert res.exit_code == 130
    expected = shlex.join(["frontend-eval", "run", "--config", str(config), "--data", str(street), "--settings",
                           SETTINGS, "--methods", "frontend", "--quiet", "--out", str(out), "--resume"])
    assert f"1 of 4 units of work are saved in {out}" in res.output and expected in res.output
    doc = manifest(out)
    assert (doc["status"], doc["units_done"], doc["units_total"]) == ("partial", 1, 4)
    assert (out / "tables" / "tables.md").read_text().startswith("> **partial: 1 of 4 units (interrupted)**")
    assert (out / "tables" / "table1.tex").read_text().startswith("% partial: 1 of 4 units")
    assert len(read_snippets(out / "snippets.csv")) == 4
    res = invoke("table", out)
    assert res.exit_code == 0 and "partial: 1 of 4 units" in res.output
    res = invoke("compare", reference, out)
    assert res.exit_code == 0 and f"warning: {out}: partial: 1 of 4 units" in res.output
    res = invoke(*shlex.split(expected)[1:])
    assert res.exit_code == 0, res.output
    assert "(3 batches run now)" in res.output and manifest(out)["status"] == "complete"
    assert not (out / "tables" / "tables.md").read_text().startswith("> **partial")
    pd.testing.assert_frame_equal(rows(out), rows(reference))


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_the_process_exits_with_its_status(street, tmp_path, signum, code):
    """A real `frontend-eval run` process, signalled once its first unit is saved (batches of 1 snippet: 16
    units), exits 128 + the signal number with the resume command, and leaves a partial run."""
    cfg = tmp_path / "b1.yaml"
    cfg.write_text("dataset:\n  height: 128\n  width: 416\nevaluation:\n  batch_size: 1\n")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "frontend_eval.cli.main", *map(str, run_args(street, cfg, out))]
    # a shell without job control starts background jobs with SIGINT ignored, and Python then keeps it ignored: give
    # the child SIGINT's default, as a terminal's Ctrl-C finds it, whatever the test runner was started with
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "MPLBACKEND": "Agg"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    while not list((out / "parts").glob("*.manifest.json")) and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert f"interrupted ({signal.Signals(signum).name})" in err and "--resume" in err and "Traceback" not in err
    doc = manifest(out)
    assert doc["status"] == "partial" and 1 <= doc["units_done"] < doc["units_total"] == 16
    assert not (out / ".lock").exists()


def test_bad_input_found_mid_run_marks_the_run_failed(street, config, tmp_path):
    """A prediction with NaN at frame 5 (the keyframe of snippet 5, in the second batch) is read only when that batch
    runs: the units before it are kept, the run is marked failed (manifest, tables), the error names the file."""
    from frontend_eval.datasets import open_dataset
    from tests.support.data import predictions_with_nan

    predictions_with_nan(open_dataset(street).sequence("street_s5"), tmp_path / "pred", bad_frame=5)
    out = tmp_path / "run"
    res = invoke(*run_args(street, config, out, "full"), "--predictor", f"files:{tmp_path / 'pred'}")
    assert res.exit_code == 2, res.output
    assert "000005_invdepth.npy" in res.output and "marked failed" in res.output
    doc = manifest(out)
    assert doc["status"] == "failed" and "000005_invdepth.npy" in doc["error"]
    assert doc["units_done"] < doc["units_total"] == 2
    assert (out / "tables" / "tables.md").read_text().startswith("> **failed:")
    res = invoke("table", out)
    assert res.exit_code == 0 and "failed: " in res.output


def test_no_snippet_fits(street, tmp_path):
    res = invoke("run", "--data", street, "--snippet-length", 50, "--methods", "frontend", "--quiet",
                 "--out", tmp_path / "r")
    assert res.exit_code == 2, res.output
    assert "street_s5 has 12 frames, a snippet 50" in res.output and "shorter --snippet-length" in res.output
    assert not (tmp_path / "r").exists()


def test_compare_runs_with_no_sequence_in_common(reference, config, tmp_path):
    other = tmp_path / "data"
    generate("street", other, frames=6, seed=7)
    out = tmp_path / "other"
    assert invoke("run", "--data", other, "--config", config, "--methods", "frontend", "--settings", "full",
                  "--quiet", "--out", out).exit_code == 0
    res = invoke("compare", reference, out)
    assert res.exit_code == 2, res.output
    assert "no sequence in common" in res.output and "street_s5" in res.output and "street_s7" in res.output


def test_duplicate_names_warn(street, config, tmp_path):
    res = invoke("run", "--data", street, "--config", config, "--settings", "full,full", "--methods",
                 "frontend,frontend", "--sequences", "street_s5,street_s5", "--quiet", "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    for what, name in (("setting", "full"), ("method", "frontend"), ("sequence", "street_s5")):
        assert f"warning: {what} '{name}' is given 2 times in '{name},{name}': it runs once" in res.output
    assert len(read_snippets(tmp_path / "r" / "snippets.csv")) == 8  # each runs once


@pytest.mark.parametrize("where", ["under_a_file", "proc", "read_only"])
@pytest.mark.parametrize("command", ["run", "track"])
def test_an_output_folder_that_cannot_be_written(street, tmp_path, monkeypatch, where, command):
    if where == "under_a_file":
        (tmp_path / "file").write_text("x")
        out, needle = tmp_path / "file" / "run", "is a file, not a folder"
    elif where == "proc":
        out, needle = Path("/proc/frontend-eval-test/run"), "cannot write"
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        out, needle = ro / "run", "Permission denied"
        if os.geteuid() == 0:  # root writes into 0555 folders: make the file system refuse as it would a user
            import tempfile

            real = tempfile.mkstemp

            def refuse(*a, dir=None, **k):
                if dir is not None and str(dir).startswith(str(ro)):
                    raise PermissionError(13, "Permission denied", str(dir))
                return real(*a, dir=dir, **k)

            monkeypatch.setattr(tempfile, "mkstemp", refuse)
    if command == "run":
        res = invoke("run", "--data", street, "--methods", "frontend", "--settings", "full", "--quiet", "--out", out)
    else:
        res = invoke("track", "--data", street, "--setting", "full", "--predictor", "simulated", "--out", out)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(out) in lines[0] and needle in lines[0], res.output
