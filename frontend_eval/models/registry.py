"""The depth + outlier-mask networks shipped inside the package, by name (``--predictor network:kitti-small``):
each is a frontend-eval ``depth`` checkpoint (weights in float16, no optimiser state) with a model card beside it.

A name resolves to its file only after the file's SHA-256 matches the one recorded here, so a damaged install is a
one-line error, not a silently different prior.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigError, DataError

__all__ = ["DEFAULT_KITTI", "SHIPPED", "ShippedModel", "is_model_name", "resolve_shipped", "sha256_of"]

HERE = Path(__file__).parent


@dataclass(frozen=True)
class ShippedModel:
    """One shipped network: its file under the package, checksum, working resolution and model card."""

    name: str
    file: str
    sha256: str
    resolution: tuple[int, int]  # H, W the network was trained at (the dataset's working resolution must match)
    card: str  # the model card (Markdown) beside the file
    summary: str

    @property
    def path(self) -> Path:
        return HERE / self.file


#: Every shipped network, by the name ``network:NAME`` takes.
SHIPPED: dict[str, ShippedModel] = {
    "kitti-small": ShippedModel(
        name="kitti-small",
        file="kitti_small.pt",
        sha256="a8315c8523a5e5905588e1c00b03c131ffaa77343a4e8077a1affb64229f9cea",
        resolution=(128, 416),
        card="kitti_small.md",
        summary="DispNet (width 0.5) inverse depth + outlier mask for KITTI street frames at 128x416",
    ),
}
DEFAULT_KITTI = "kitti-small"  # what `run` uses on a KITTI folder when no predictor is named


def sha256_of(path: Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def is_model_name(arg: str) -> bool:
    """Whether a ``network:`` argument reads as a model name rather than a path: no path separator, no suffix,
    and no such file or folder on disk."""
    a = str(arg).strip()
    return bool(a) and "/" not in a and "\\" not in a and Path(a).suffix == "" and not Path(a).exists()


def resolve_shipped(name: str) -> Path:
    """The checked file of the shipped network ``name``: ConfigError listing the names for an unknown one,
    DataError when the installed file is missing or its checksum differs (a damaged install)."""
    model = SHIPPED.get(str(name).strip())
    if model is None:
        raise ConfigError(f"no shipped network named {name!r} (shipped: {', '.join(sorted(SHIPPED))}; or give a "
                          f"checkpoint path: network:PATH)")
    if not model.path.is_file():
        raise DataError(model.path, f"the shipped network {model.name!r} is missing from this install "
                                    f"(reinstall frontend-eval)")
    digest = sha256_of(model.path)
    if digest != model.sha256:
        raise DataError(model.path, f"the shipped network {model.name!r} is damaged: SHA-256 {digest[:12]}... "
                                    f"differs from the recorded {model.sha256[:12]}... (reinstall frontend-eval)")
    return model.path
