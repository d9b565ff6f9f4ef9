"""Where everything of a RUN folder lives: the one place that names its files (the names are those every
frontend-eval run has written, so older run folders read and resume unchanged).

RUN/config.yaml, RUN/inputs.json, RUN/versions.json   the resolved configuration, the inputs' fingerprint, package
                                 versions, git commit, device
RUN/manifest.json                the run's status, units planned and done, checksums of the merged tables
RUN/.lock                        while a process works in the folder
RUN/snippets.csv (+ .parquet), RUN/segmentation.csv   all verified parts, merged
RUN/parts/<unit key>.csv, .seg.csv, .manifest.json    one finished unit: its rows, segmentation counts, manifest
RUN/trajectories/<protocol>/<dataset>/<sequence>/<method[-setting]>/<start>.txt   TUM format, camera-to-first
                                 camera; the snippet's ground truth beside it in .../gt/<start>.txt
RUN/sequences/<dataset>/<sequence>/<setting>/   a whole-sequence run's outputs (``track_sequence``'s folder)
RUN/tables/                      Tables I-IV (``reporting.tables`` names the files)
RUN/figures/                     ATE distributions, the outlier-mask figure (and its maps), trajectories, point clouds
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

#: The trajectory folder of a snippet's ground truth, beside the methods' folders.
GROUND_TRUTH = "gt"
#: The point cloud a whole-sequence run leaves in its folder (written by ``track_sequence``).
POINT_CLOUD = "pointcloud.ply"

_ROWS, _SEGMENTATION, _MANIFEST = ".csv", ".seg.csv", ".manifest.json"


def safe_name(name: str) -> str:
    """``name`` with every character other than letters, digits, '-', '_' and '.' replaced by '_' (a file name)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))


def method_label(method: str, setting: str) -> str:
    """'frontend-full' for the front-end under a setting, the method's name for a baseline (setting '')."""
    return method if not setting else f"{method}-{setting}"


def _entry(name: str, folder: str = "root", doc: str | None = None) -> property:
    """A read-only path property of a RunLayout: ``name`` inside the folder its attribute ``folder`` holds."""

    def path(self) -> Path:
        return getattr(self, folder) / name

    return property(path, doc=doc)


@dataclass(frozen=True)
class RunLayout:
    """The paths of the RUN folder ``root`` (see the module docstring); nothing is created or read here."""

    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    # -- the run as a whole -------------------------------------------------------------------------------------
    config = _entry("config.yaml")
    inputs = _entry("inputs.json")
    versions = _entry("versions.json")
    manifest = _entry("manifest.json")
    lock = _entry(".lock")
    snippets = _entry("snippets.csv")
    snippets_parquet = _entry("snippets.parquet")
    segmentation = _entry("segmentation.csv")
    tables = _entry("tables")
    figures = _entry("figures")

    # -- parts: one finished unit each --------------------------------------------------------------------------
    parts = _entry("parts")

    def part_rows(self, key: str) -> Path:
        return self.parts / f"{key}{_ROWS}"

    def part_segmentation(self, key: str) -> Path:
        return self.parts / f"{key}{_SEGMENTATION}"

    def part_manifest(self, key: str) -> Path:
        return self.parts / f"{key}{_MANIFEST}"

    def part_files(self, key: str) -> tuple[Path, Path, Path]:
        """(manifest, rows, segmentation counts) of a unit: what is removed before it is computed again."""
        return self.part_manifest(key), self.part_rows(key), self.part_segmentation(key)

    def part_keys(self) -> list[str]:
        """Unit keys that have a rows file or a manifest under parts/, sorted."""
        if not self.parts.is_dir():
            return []
        keys = set()
        for p in self.parts.iterdir():
            name = p.name
            if name.endswith(_MANIFEST):
                keys.add(name[: -len(_MANIFEST)])
            elif name.endswith(_ROWS) and not name.endswith(_SEGMENTATION):
                keys.add(name[: -len(_ROWS)])
        return sorted(keys)

    # -- trajectories and whole-sequence outputs ----------------------------------------------------------------
    def trajectory(self, protocol: str, dataset: str, sequence: str, label: str, start: int) -> Path:
        """The TUM file of one snippet (``label``: ``method_label(...)``, or GROUND_TRUTH for its ground truth)."""
        return (self.root / "trajectories" / str(protocol) / safe_name(dataset) / safe_name(sequence) / str(label)
                / f"{int(start):06d}.txt")

    def sequence_output(self, dataset: str, sequence: str, setting: str) -> Path:
        """The folder of a whole-sequence run: poses, keyframe maps and point cloud (``track_sequence``'s files)."""
        return self.root / "sequences" / safe_name(dataset) / str(sequence) / str(setting)

    # -- figures ------------------------------------------------------------------------------------------------
    outlier_mask_maps = _entry("outlier_mask.npz", "figures",
                               "The maps of one keyframe kept for the outlier-mask figure (paper Fig. 2).")
    outlier_mask_figure = _entry("outlier_mask.png", "figures")

    def ate_figure(self, protocol: str) -> Path:
        return self.figures / f"ate_{protocol}.png"

    def trajectory_figure(self, sequence: str) -> Path:
        return self.figures / f"trajectory_{safe_name(sequence)}.png"

    def point_cloud_figure(self, sequence: str, setting: str) -> Path:
        return self.figures / f"pointcloud_{safe_name(sequence)}_{setting}.png"

    def relative(self, path: Path) -> str:
        """``path`` as the manifests name it: relative to the run folder, '/'-separated."""
        return Path(path).relative_to(self.root).as_posix()
