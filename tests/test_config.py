"""Configuration: presets load, every key is documented, unknown keys are rejected by their dotted name."""

from __future__ import annotations

import re
from dataclasses import dataclass

import pytest
import yaml

from frontend_eval.config import (
    CONFIG_DIR,
    PRESET_OVERRIDES,
    config_from_dict,
    load_config,
    preset,
    preset_yaml,
)
from frontend_eval.configio import annotated_yaml, dump_yaml, from_dict
from frontend_eval.errors import ConfigError
from frontend_eval.validation import Choice


@pytest.mark.parametrize("name", list(PRESET_OVERRIDES))
def test_preset_files_are_current_and_load(name):
    path = CONFIG_DIR / f"{name}.yaml"
    assert path.read_text() == preset_yaml(name), f"{path} is stale: run python -m frontend_eval.config"
    assert load_config(path) == preset(name) == load_config(name)


@pytest.mark.parametrize("name", list(PRESET_OVERRIDES))
def test_every_key_has_a_comment(name):
    for line in (CONFIG_DIR / f"{name}.yaml").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        assert re.search(r"#\s*\S", line), f"undocumented key in {name}.yaml: {line!r}"


def test_preset_values_differ_where_the_paper_says():
    assert preset("kitti").frontend.constant_motion is True
    assert preset("scannet").frontend.constant_motion is False  # the paper found it hurts on ScanNet
    assert (preset("scannet").dataset.height, preset("scannet").dataset.width) == (240, 320)
    assert preset("scannet").evaluation.snippet_length == 30
    assert preset("kitti").evaluation.snippet_length == 5


def test_unknown_key_is_named_with_its_path(tmp_path):
    with pytest.raises(ConfigError, match=r"'frontend\.tracking\.huber_dlta'"):
        config_from_dict({"frontend": {"tracking": {"huber_dlta": 0.1}}})
    bad = tmp_path / "bad.yaml"
    bad.write_text("frontend:\n  keyframe:\n    sigma_0: 0.1\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*'frontend\.keyframe\.sigma_0'"):
        load_config(bad)


def test_values_are_type_checked_and_validated():
    with pytest.raises(ConfigError, match="must be a number"):
        config_from_dict({"frontend": {"keyframe": {"sigma0_ratio": "ten"}}})
    with pytest.raises(ConfigError, match="must be an integer"):
        config_from_dict({"frontend": {"keyframe": {"max_frames": 2.5}}})
    with pytest.raises(ConfigError, match="solver"):
        config_from_dict({"frontend": {"tracking": {"solver": "newton"}}})
    with pytest.raises(ConfigError, match="sigma0_ratio must be > 0"):
        config_from_dict({"frontend": {"keyframe": {"sigma0_ratio": 0}}})


def test_partial_override_keeps_other_defaults():
    cfg = config_from_dict({"frontend": {"tracking": {"iterations": [5, 5, 5, 5]}}})
    assert cfg.frontend.tracking.iterations == (5, 5, 5, 5)
    assert cfg.frontend.tracking.huber_delta == pytest.approx(9 / 255)
    assert cfg.frontend.keyframe == preset("kitti").frontend.keyframe


def test_malformed_yaml_names_file_and_line(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("frontend:\n  keyframe: [1, 2\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml:\d+: not valid YAML"):
        load_config(bad)




class Colour(Choice):
    RED = "red"
    DARK_BLUE = "dark_blue"


@dataclass(frozen=True)
class Paint:
    colour: Colour = Colour.RED  # the colour, -
    spare: Colour | None = None  # a second one, -

    def __post_init__(self):
        object.__setattr__(self, "colour", Colour.parse(self.colour, "colour"))
        if self.spare is not None:
            object.__setattr__(self, "spare", Colour.parse(self.spare, "spare"))


def test_a_closed_set_is_read_by_name_and_written_back_as_it():
    """A Choice field takes its name from YAML (a ConfigError naming the file, section, key and every allowed name
    otherwise), is the plain string everywhere, and goes back out as that string."""
    p = from_dict(Paint, {"colour": "dark_blue", "spare": "red"})
    assert p.colour is Colour.DARK_BLUE and p.spare is Colour.RED
    assert p.colour == "dark_blue" and f"{p.colour}" == "dark_blue" and {"dark_blue": 1}[p.colour] == 1
    assert yaml.safe_load(dump_yaml(p)) == {"colour": "dark_blue", "spare": "red"}
    assert "colour: dark_blue  # the colour, -" in annotated_yaml(p)
    with pytest.raises(ConfigError, match=r"^paint\.yaml: paint: colour must be 'red' or 'dark_blue', got 'green'$"):
        from_dict(Paint, {"colour": "green"}, source="paint.yaml", prefix="paint.")
    with pytest.raises(ConfigError, match=r"^x: frontend: invalid_prediction must be 'error' or 'mask', got 'drop'$"):
        config_from_dict({"frontend": {"invalid_prediction": "drop"}}, source="x")
