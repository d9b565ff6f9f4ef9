"""Which implementation of the front-end's steps runs: chosen once per run, and able to say why.

Two implementations of every step exist, with distinct jobs: the torch code in ``frontend/`` is the readable
reference and the GPU path; the C kernels (``frontend_eval.native``) are the CPU fast path, each mirroring named
torch functions and tested against them. A :class:`Backend` is chosen once (by :func:`select_backend`) and handed
to every step, so no step decides on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import native

__all__ = ["Backend", "select_backend"]


@dataclass(frozen=True)
class Backend:
    """The path the front-end's steps take: ``"native"`` (C kernels, CPU float32) or ``"torch"``, and why."""

    name: str  # "native" or "torch"
    reason: str  # one line: why this path (kernels loaded with flags / disabled / no compiler / CUDA device ...)

    @property
    def native(self) -> bool:
        """True when the C kernels run the steps."""
        return self.name == "native"

    def kernels_apply(self, *tensors: torch.Tensor) -> bool:
        """The kernels run on these inputs: the native backend and every tensor a float32 CPU tensor."""
        return self.native and all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)

    def __str__(self) -> str:
        return f"{self.name} ({self.reason})"


def select_backend(device: torch.device | str = "cpu", accumulate_float64: bool = False) -> Backend:
    """The backend for a run on ``device``: native where the kernels load and apply (CPU, float32 sums), else torch."""
    dev = torch.device(device)
    if dev.type != "cpu":
        return Backend("torch", f"{dev.type} device: the torch path runs on it")
    if accumulate_float64:
        return Backend("torch", "accumulate_float64: the kernels sum in float32 rows")
    if native.lib() is None:
        return Backend("torch", f"C kernels {native.status()}")
    return Backend("native", f"C kernels {native.status()}")
