"""A fingerprint of a sweep's inputs, so that ``--resume`` never mixes results computed from different data.

Per sequence: the frame count, the working and source image sizes, SHA-256 of the intrinsics, the ground-truth
poses and the timestamps as read, and of the bytes of a sample of frames (the first, the last and evenly spaced
ones between). Per predictor that reads files: the listing of a ``files:DIR`` folder with the bytes of the same
sample of frames' predictions, or the bytes of a ``network:`` checkpoint. Cheap (a few files read per sequence)
and sensitive to what a user would do by mistake: re-synthesise a folder with another seed, copy another drive
over it, retrain a checkpoint.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

#: Frames whose bytes are hashed per sequence (evenly spaced, first and last included).
SAMPLE_FRAMES = 8


def _sha_array(a) -> str | None:
    """SHA-256 of an array's float64 bytes (C order), None for None."""
    if a is None:
        return None
    return hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes()).hexdigest()


def _sha_file(path: Path) -> str:
    """SHA-256 of a file's bytes (``models.registry.sha256_of``, which checks the shipped networks the same way)."""
    from ..models.registry import sha256_of

    return sha256_of(path)


def sample_indices(n: int, k: int = SAMPLE_FRAMES) -> list[int]:
    """Up to ``k`` frame indices evenly spread over 0..n-1, first and last included."""
    if n <= 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(k, n))})


def _rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def sequence_fingerprint(seq) -> dict:
    """What identifies one opened sequence's data (see the module docstring)."""
    n = len(seq)
    fp = {"frames": int(n), "working_size": [int(seq.height), int(seq.width)],
          "source_size": [int(v) for v in getattr(seq, "src_hw", ())] or None,
          "intrinsics": _sha_array(seq.K), "poses": _sha_array(seq.poses),
          "timestamps": _sha_array(seq.timestamps), "sampled_frames": {}}
    images = getattr(seq, "images", None)
    for i in sample_indices(n):
        if images is not None and Path(images[i]).is_file():
            fp["sampled_frames"][_rel(images[i], Path(seq.root))] = _sha_file(Path(images[i]))
    return fp


def predictor_fingerprint(spec: str, seq, network_params=None) -> dict | None:
    """What identifies the files a predictor reads for ``seq`` (None for predictors computed from the dataset)."""
    kind, _, arg = spec.strip().partition(":")
    if kind == "multiview":  # its own options are in the config; the inner predictor's files identify it
        inner = network_params.get("inner") if isinstance(network_params, dict) else None
        return {"multiview": predictor_fingerprint(arg, seq, inner)}
    if kind == "files":
        root = Path(arg)
        folder = root / seq.name if (root / seq.name).is_dir() else root
        if not folder.is_dir():
            return {"folder": str(folder), "missing": True}
        listing = sorted((p.name, p.stat().st_size) for p in folder.iterdir() if p.is_file())
        wanted = {f"{i:06d}_" for i in sample_indices(len(seq))}
        return {"folder": str(folder.resolve()),
                "listing": hashlib.sha256(json.dumps(listing).encode()).hexdigest(),
                "sampled": {name: _sha_file(folder / name) for name, _ in listing if name[:7] in wanted}}
    if kind == "network":
        from ..models.registry import is_model_name, resolve_shipped
        from ..networks.checkpoint import resolve_checkpoint
        from ..predictors.network import semantic_source

        arg = arg.strip()
        out = {"checkpoint": _sha_file(resolve_shipped(arg) if is_model_name(arg) else resolve_checkpoint(arg))}
        semantic = getattr(network_params, "semantic", None)
        if semantic:
            what, path = semantic_source(semantic)
            out["semantic"] = _sha_file(path if what == "espnet" else resolve_checkpoint(path))
            for key in ("semantic_height", "semantic_width", "movable_inlier_prob", "movable_classes"):
                value = getattr(network_params, key, None)
                out[key] = list(value) if isinstance(value, tuple) else value
        return out
    return None


def sweep_fingerprint(sources, units) -> dict:
    """{source label: {sequence: {data..., "predictor": ...}}} over the sequences the planned units use."""
    from ..datasets import open_dataset
    from ..predictors import predictor_params

    used: dict[int, list[str]] = {}
    for u in units:
        names = used.setdefault(u.source, [])
        if u.sequence not in names:
            names.append(u.sequence)
    out: dict = {}
    for si, names in sorted(used.items()):
        src = sources[si]
        ds = open_dataset(src.root, kind=src.kind, size=src.size)
        per = {}
        needs_predictor = any(u.method == "frontend" for u in units if u.source == si)
        for name in names:
            seq = ds.sequence(name)
            per[name] = sequence_fingerprint(seq)
            if needs_predictor:
                params = predictor_params(src.predictor, src.config.predictor)
                per[name]["predictor"] = predictor_fingerprint(src.predictor, seq, params)
        out[f"{si}:{src.label or src.root}"] = per
    return out


def fingerprint_sha256(fp: dict) -> str:
    """SHA-256 of the fingerprint's canonical JSON."""
    return hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()


_WHAT = {"frames": "frame count", "working_size": "working image size", "source_size": "image size",
         "intrinsics": "intrinsics (calibration)", "poses": "ground-truth poses", "timestamps": "timestamps",
         "predictor": "predictions"}


def describe_changes(old: dict, new: dict, limit: int = 6) -> list[str]:
    """What differs between two fingerprints, one phrase per change (at most ``limit``)."""
    out = []
    for src in sorted(set(old) | set(new)):
        a, b = old.get(src), new.get(src)
        label = src.split(":", 1)[-1]
        if a is None or b is None:
            out.append(f"source {label} {'added' if a is None else 'removed'}")
            continue
        for seq in sorted(set(a) | set(b)):
            x, y = a.get(seq), b.get(seq)
            if x is None or y is None:
                out.append(f"sequence {seq} of {label} {'added' if x is None else 'removed'}")
                continue
            for key, what in _WHAT.items():
                if x.get(key) != y.get(key):
                    if key in ("frames", "working_size", "source_size"):
                        out.append(f"{seq}: {what} {x.get(key)} -> {y.get(key)}")
                    else:
                        out.append(f"{seq}: {what} changed")
            fx, fy = x.get("sampled_frames", {}), y.get("sampled_frames", {})
            changed = sorted(k for k in set(fx) | set(fy) if fx.get(k) != fy.get(k))
            if changed:
                out.append(f"{seq}: frame file(s) {', '.join(changed[:3])}{' ...' if len(changed) > 3 else ''} changed")
    return out[:limit] + ([f"... and {len(out) - limit} more"] if len(out) > limit else [])
