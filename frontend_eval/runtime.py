"""Where tensors run: CPU by default, CUDA when asked and present."""

from __future__ import annotations

import torch

from .errors import ConfigError


def resolve_device(spec: str) -> torch.device:
    """torch.device for 'cpu', 'cuda' or 'cuda:N'; ConfigError when CUDA is asked for but absent."""
    try:
        dev = torch.device(spec)
    except RuntimeError:
        raise ConfigError(f"unknown device {spec!r} (use cpu or cuda)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {spec!r} asked for but no CUDA device is available (torch {torch.__version__})")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"unsupported device {spec!r} (use cpu or cuda)")
    return dev
