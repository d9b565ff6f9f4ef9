"""The embedded default of ``frontend-eval run``: a small synthetic street set (KITTI odometry layout, moving cars:
the KITTI-style protocol) and a synthetic room set (ScanNet layout, semantics: the ScanNet-style protocol),
rendered once with fixed seeds into the user's cache folder and reused."""

from __future__ import annotations

import logging
from pathlib import Path

from ..atomic import atomic_folder
from ..runtime import cache_root

log = logging.getLogger(__name__)

#: Bump when the sets below change (a new folder is rendered; old ones are left for the user to delete).
VERSION = 2
#: (scene, seed, frames, (height, width) or None for the scene's default) per set. The streets are rendered at twice
#: the front-end's 128x416, as KITTI's images are larger than the CNN's input: the front-end reads them at 128x416
#: and orb_short at their own size (ORB at 128x416 loses most of its features).
STREET = (("street", 1, 60, (256, 832)), ("street", 2, 60, (256, 832)))
ROOM = (("room", 1, 90, None), ("room", 2, 90, None))


def embedded_root() -> Path:
    return cache_root() / "embedded" / f"v{VERSION}"


def ensure_embedded() -> dict[str, Path]:
    """The street and room dataset folders, rendered first where missing (into a temporary folder, then renamed,
    so an interrupted or concurrent render never leaves a half-written set): -> {"street": path, "room": path}."""
    from ..datasets.synthetic import generate

    root = embedded_root()
    out = {}
    for name, specs in (("street", STREET), ("room", ROOM)):
        target = root / name
        if not (target / ".complete").is_file():  # missing, or an incomplete earlier attempt (replaced)
            log.info("rendering the embedded %s set (%s sequences) into %s (once)", name, len(specs), target)
            with atomic_folder(target) as tmp:
                for scene, seed, frames, size in specs:
                    h, w = size or (None, None)
                    generate(scene, tmp, frames=frames, seed=seed, height=h, width=w)
                (tmp / ".complete").write_text("ok\n")
        out[name] = target
    return out
