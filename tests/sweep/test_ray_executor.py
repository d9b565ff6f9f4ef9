"""``run --executor ray`` on a local Ray instance (2 CPUs here): the same rows as the local executor, a worker killed
mid-unit retried without a half part, a Ray run stopped and resumed under the local executor, and bad input
(unknown executor, Ray missing, --workers with Ray, an address that cannot be reached, a dataset a worker cannot
see) as one line and exit status 2 with nothing in the RUN folder a resume would trust."""

from __future__ import annotations

import csv
import io
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from frontend_eval.cli.main import main
from frontend_eval.datasets.synthetic import generate
from frontend_eval.sweep import manifest as M
from frontend_eval.sweep.layout import RunLayout

ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[ray]"): the Ray executor is untested')

SETTINGS = "full,none"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    root = tmp_path_factory.mktemp("ray_street")
    generate("street", root, frames=14, seed=4)  # 10 five-frame snippets
    return root


@pytest.fixture(scope="module")
def batch4(tmp_path_factory):
    """The KITTI preset in batches of 4 snippets: 3 units per setting."""
    cfg = tmp_path_factory.mktemp("cfg") / "batch4.yaml"
    cfg.write_text("dataset: {height: 64, width: 208}\nevaluation: {snippet_length: 5, batch_size: 4}\n"
                   "frontend: {tracking: {pyramid_levels: 2, iterations: [10, 15]}}\n")
    return cfg


def sweep_args(street, cfg, out):
    return ["run", "--data", street, "--config", cfg, "--methods", "frontend", "--settings", SETTINGS, "--quiet",
            "--out", out]


@pytest.fixture(scope="module")
def local_run(street, batch4, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "local"
    res = invoke(*sweep_args(street, batch4, out))
    assert res.exit_code == 0, res.output
    return out


def rows_without_timing(path: Path) -> list[list[str]]:
    """snippets.csv as text rows, the ``seconds`` column left out (everything else compared byte for byte)."""
    table = list(csv.reader(io.StringIO(path.read_text())))
    drop = table[0].index("seconds")
    return [[v for i, v in enumerate(row) if i != drop] for row in table]


def done_parts(out: Path) -> list[str]:
    lay = RunLayout(out)
    return [k for k in lay.part_keys() if M.check_part(lay, k).ok]


def cli(*args) -> list[str]:
    return [sys.executable, "-c", "from frontend_eval.cli.main import main; main()", *map(str, args)]


def ray_tasks_running() -> list[int]:
    """PIDs of this machine's Ray worker processes running a unit now (their process title is ray::_run_task)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if (proc / "cmdline").read_bytes().startswith(b"ray::_run_task"):
                    pids.append(int(proc.name))
            except OSError:
                pass
    return pids


def test_ray_gives_the_local_executors_rows_byte_for_byte(street, batch4, local_run, tmp_path):
    out = tmp_path / "ray"
    res = invoke(*sweep_args(street, batch4, out), "--executor", "ray")
    assert res.exit_code == 0, res.output
    assert rows_without_timing(out / "snippets.csv") == rows_without_timing(local_run / "snippets.csv")
    assert len(done_parts(out)) == 6  # 3 batches x 2 settings, each a verified part
    assert '"executor": "ray"' in (out / "versions.json").read_text()


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the Ray worker by its process title in /proc")
def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(shutil.which("ray") is None, reason="the ray command (ray start) is not on PATH")
def test_a_running_cluster_is_joined_by_its_address(street, batch4, local_run, tmp_path):
    """`ray start --head` as a cluster would run it, then --address HOST:PORT: the driver joins it (and leaves it
    running), with the local executor's rows."""
    port = free_port()
    head = subprocess.Popen(["ray", "start", "--head", "--port", str(port), "--num-cpus", "2", "--include-dashboard",
                             "false", "--disable-usage-stats", "--block"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out = tmp_path / "joined"
        deadline = time.monotonic() + 60
        while True:  # the head takes a few seconds to listen
            res = invoke(*sweep_args(street, batch4, out), "--executor", "ray", "--address", f"127.0.0.1:{port}")
            if res.exit_code == 0 or time.monotonic() > deadline or "cannot reach" not in res.output:
                break
            time.sleep(1)
        assert res.exit_code == 0, res.output
        assert rows_without_timing(out / "snippets.csv") == rows_without_timing(local_run / "snippets.csv")
        assert head.poll() is None  # the cluster outlives the run that joined it
    finally:
        os.killpg(head.pid, signal.SIGKILL)  # the head and every process it started (its own session)
        head.wait(timeout=60)


def test_a_worker_killed_mid_unit_is_retried_and_leaves_no_half_part(street, batch4, local_run, tmp_path):
    out = tmp_path / "killed_worker"
    proc = subprocess.Popen(cli(*sweep_args(street, batch4, out), "--executor", "ray"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    killed, parts_then = None, None
    deadline = time.monotonic() + 90
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        pids = ray_tasks_running()
        if pids:
            parts_then = len(done_parts(out))
            os.kill(pids[0], signal.SIGKILL)
            killed = pids[0]
        time.sleep(0.05)
    output, _ = proc.communicate(timeout=120)
    assert killed is not None, f"no Ray worker was seen running a unit:\n{output}"
    assert parts_then < 6  # it was killed while units were still to do
    assert proc.returncode == 0, output
    assert len(done_parts(out)) == 6 and not list(RunLayout(out).parts.glob(".*.tmp"))
    assert rows_without_timing(out / "snippets.csv") == rows_without_timing(local_run / "snippets.csv")


def test_a_ray_run_stopped_mid_run_is_finished_by_the_local_executor(street, batch4, local_run, tmp_path):
    out = tmp_path / "stopped"
    proc = subprocess.Popen(cli(*sweep_args(street, batch4, out), "--executor", "ray"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    while not done_parts(out) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 143, output  # 128 + SIGTERM: stopped, the finished units kept
    assert "--resume" in output
    kept = len(done_parts(out))
    assert 1 <= kept < 6, output
    res = invoke(*sweep_args(street, batch4, out), "--resume")
    assert res.exit_code == 0, res.output
    assert f"{6 - kept} batches run now" in res.output
    assert rows_without_timing(out / "snippets.csv") == rows_without_timing(local_run / "snippets.csv")
    for name in ("table1.md", "table2.md"):
        assert (out / "tables" / name).read_text() == (local_run / "tables" / name).read_text()


def test_a_whole_sequence_units_files_come_back_from_the_worker(street, batch4, tmp_path):
    local, remote = tmp_path / "seq_local", tmp_path / "seq_ray"
    args = ["run", "--data", street, "--config", batch4, "--protocol", "sequence", "--settings", "full", "--quiet"]
    assert invoke(*args, "--out", local).exit_code == 0
    res = invoke(*args, "--out", remote, "--executor", "ray")
    assert res.exit_code == 0, res.output
    files = sorted(p.relative_to(local) for p in (local / "sequences").rglob("*") if p.is_file())
    assert files and files == sorted(p.relative_to(remote) for p in (remote / "sequences").rglob("*") if p.is_file())
    for rel in files:
        if rel.suffix != ".json":  # summary.json holds the wall time
            assert (remote / rel).read_bytes() == (local / rel).read_bytes(), rel


def test_a_dataset_a_worker_cannot_see_names_the_path_and_the_node(street, tmp_path):
    import dataclasses

    from frontend_eval.config import load_config
    from frontend_eval.errors import DataError
    from frontend_eval.sweep.plan import Source
    from frontend_eval.sweep.ray_executor import RayExecutor

    missing = tmp_path / "only_on_the_driver"
    src = dataclasses.replace(Source(str(street), "kitti_odometry", load_config("kitti"), "simulated"),
                              root=str(missing))
    ex = RayExecutor()
    try:
        with pytest.raises(DataError) as err:
            ex.open([src], "cpu")
    finally:
        ex.close()
    msg = str(err.value)
    assert str(missing) in msg and "not found on Ray node" in msg and "every node mounts" in msg


def one_error_line(res) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def nothing_to_trust(out: Path) -> bool:
    lay = RunLayout(out)
    return not (lay.config.exists() or lay.manifest.exists() or lay.part_keys() or lay.snippets.exists())


@pytest.mark.parametrize("extra, expect", [
    (["--executor", "slurm"], "unknown executor 'slurm' (valid: local, ray)"),
    (["--executor", "ray", "--workers", "2"], "Ray wins"),
    (["--address", "auto"], "needs --executor ray"),
    (["--executor", "ray", "--address", "nohost"], "expected auto, HOST:PORT or ray://HOST:PORT"),
    (["--executor", "ray", "--address", "ray://127.0.0.1:1"], "cannot reach 127.0.0.1:1 within 30 s"),
])
def test_bad_executor_input_is_one_line_and_leaves_nothing_to_resume(street, batch4, tmp_path, extra, expect):
    out = tmp_path / "bad"
    line = one_error_line(invoke(*sweep_args(street, batch4, out), *extra))
    assert expect in line
    assert nothing_to_trust(out)


def test_ray_not_installed_says_how_to_install_it(street, batch4, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    out = tmp_path / "no_ray"
    line = one_error_line(invoke(*sweep_args(street, batch4, out), "--executor", "ray"))
    assert 'pip install -e ".[ray]"' in line
    assert nothing_to_trust(out)


def test_bad_input_in_a_ray_task_is_the_tools_own_error_not_a_ray_traceback(street, batch4, tmp_path):
    """A prediction with NaN at frame 4 (read by the second batch's task) fails that unit: the driver reports the
    file as the local executor does (one line, exit 2), keeps the units that finished and marks the run failed."""
    import json

    from frontend_eval.datasets import open_dataset
    from tests.support.data import predictions_with_nan

    predictions_with_nan(open_dataset(street, size=(64, 208)).sequence("street_s4"), tmp_path / "pred", bad_frame=4)
    out = tmp_path / "run"
    res = invoke(*sweep_args(street, batch4, out), "--settings", "full", "--predictor", f"files:{tmp_path / 'pred'}",
                 "--executor", "ray")
    assert res.exit_code == 2, res.output
    last = res.output.strip().splitlines()[-1]
    assert last.startswith("error: ") and "000004_invdepth.npy" in last
    assert "RayTaskError" not in res.output and "Traceback" not in res.output
    doc = json.loads((out / "manifest.json").read_text())
    assert doc["status"] == "failed" and "000004_invdepth.npy" in doc["error"]
