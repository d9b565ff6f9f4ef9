"""What an installed package holds: every package listed (the CLI inside our namespace, nothing named `cli`), the
presets built in (no configs/ folder needed, and never a silent fall-back to the defaults), a licence consistent
with the dependencies. CI also builds the wheel and uses it from a fresh environment (.ci/wheel_smoke.sh)."""

from __future__ import annotations

import subprocess
import sys

import pytest

import frontend_eval.config as C
from tests.support import REPO

tomllib = pytest.importorskip("tomllib")


def pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def test_every_package_is_listed_and_the_cli_is_inside_our_namespace():
    st = pyproject()["tool"]["setuptools"]
    listed = set(st["packages"])
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "frontend_eval").rglob("__init__.py")}
    expected = on_disk | {"frontend_eval.cli"}
    assert listed == expected, f"pyproject lists {sorted(listed ^ expected)} wrongly"
    assert st["package-dir"]["frontend_eval.cli"] == "cli" and (REPO / "cli" / "__init__.py").is_file()
    assert not any(p == "cli" or p.startswith("cli.") for p in listed)
    assert pyproject()["project"]["scripts"]["frontend-eval"] == "frontend_eval.cli.main:main"
    assert "configs/*.yaml" not in str(st.get("package-data", {}))  # the presets are code, not data files


def test_the_licence_is_gpl_like_evo():
    project = pyproject()["project"]
    assert project["license"] == "GPL-3.0-or-later" and project["license-files"] == ["LICENSE"]
    text = (REPO / "LICENSE").read_text()
    assert "GNU GENERAL PUBLIC LICENSE" in text and "Version 3, 29 June 2007" in text
    assert "GPL-3.0-or-later" in (REPO / "README.md").read_text()


def test_presets_need_no_configs_folder(monkeypatch, tmp_path):
    """An installed package has no repository configs/ beside it: the presets still load, by name, and a dataset
    kind's default is its preset (ScanNet: 30-frame snippets at 240x320), never the bare defaults."""
    monkeypatch.setattr(C, "CONFIG_DIR", tmp_path / "no-such-folder")
    monkeypatch.chdir(tmp_path)
    assert C.load_config("scannet") == C.preset("scannet")
    assert C.load_config("scannet").evaluation.snippet_length == 30
    assert (C.load_config("scannet").dataset.height, C.load_config("scannet").dataset.width) == (240, 320)
    assert C.load_config("synthetic").evaluation.snippet_length == 5
    for kind, name in (("scannet", "scannet"), ("tum", "scannet"), ("kitti_odometry", "kitti"), ("kitti_raw", "kitti")):
        assert C.default_config_for(kind) == C.preset(name)
    assert C.default_config_for("scannet") != C.Config()


def test_a_file_named_like_a_preset_wins(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "kitti").write_text("evaluation:\n  snippet_length: 7\n")
    assert C.load_config("kitti").evaluation.snippet_length == 7


def test_the_preset_files_are_printed_by_the_module():
    out = subprocess.run([sys.executable, "-m", "frontend_eval.config", "--print", "scannet"], capture_output=True,
                         text=True, check=True).stdout
    assert out == (REPO / "configs" / "scannet.yaml").read_text()
