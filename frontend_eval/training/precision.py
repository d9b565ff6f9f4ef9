"""Batches on the training device and mixed precision (``training.amp``) for the tasks and the loop.

On CUDA with ``amp`` the loop runs each ``task.loss_on`` under ``torch.autocast``: the convolutions of the networks'
forward run in 16 bits, and a task computes its loss in float32 inside ``full_precision(device)`` on the outputs
cast by ``as_float32`` (view synthesis projects pixel coordinates through a matrix product: in bfloat16 a coordinate
near u = 400 would be good to 2 pixels; binary cross-entropy refuses to autocast at all). Everywhere else (the CPU,
or ``amp: false``) nothing changes: no autocast, no scaler, float32 throughout, bit for bit as without these helpers.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch

__all__ = ["Precision", "as_float32", "full_precision", "precision_for", "to_device"]


def to_device(batch, device: torch.device) -> tuple[torch.Tensor, ...]:
    """The batch's tensors on ``device``, in order; copies from pinned memory (DataLoader workers on CUDA) do not
    block the host."""
    cuda = torch.device(device).type == "cuda"
    return tuple(t.to(device, non_blocking=cuda and t.is_pinned()) for t in batch)


def full_precision(device: torch.device):
    """A context that leaves autocast (where the loop entered it): what runs inside on float32 tensors is float32."""
    if torch.device(device).type != "cuda":
        return contextlib.nullcontext()
    return torch.autocast("cuda", enabled=False)


def as_float32(x):
    """A network output (a tensor, or a list / tuple of them: the decoder's scales) in float32; float32 tensors are
    returned as they are (no copy)."""
    if isinstance(x, (list, tuple)):
        return type(x)(as_float32(v) for v in x)
    return x.float() if x.is_floating_point() else x


@dataclass(frozen=True)
class Precision:
    """How the loop runs one step: ``dtype`` of the autocast region (None: float32, no autocast) and whether the
    loss is scaled (GradScaler) for the backward pass."""

    dtype: torch.dtype | None = None
    scaled: bool = False

    @property
    def name(self) -> str:
        return "float32" if self.dtype is None else str(self.dtype).removeprefix("torch.") + (
            " + GradScaler" if self.scaled else "")

    def autocast(self):
        """The context of the forward pass (a no-op without AMP)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast("cuda", dtype=self.dtype)

    def scaler(self) -> torch.amp.GradScaler:
        """The GradScaler of the backward pass and the optimiser step (disabled: scale / step / update are plain
        backward / step / nothing)."""
        return torch.amp.GradScaler("cuda", enabled=self.scaled)


def precision_for(device: torch.device, amp: bool) -> Precision:
    """Mixed precision where ``amp`` and the device is a CUDA GPU, else float32 (the CPU: deterministic runs).

    bfloat16 where the GPU computes it natively (compute capability >= 8: A100, H100, RTX 30xx and later): it has
    float32's exponent range, so no loss scaling is needed and no gradient underflows or step is skipped, at the
    speed of float16 on those tensor cores. Older GPUs (no native bfloat16, emulated and slow) get float16, whose
    5-bit exponent makes the small gradients of the photometric loss underflow unless a GradScaler scales the loss
    (and skips the steps whose scaled gradients overflowed)."""
    device = torch.device(device)
    if not amp or device.type != "cuda":
        return Precision()
    if torch.cuda.get_device_capability(device)[0] >= 8:
        return Precision(torch.bfloat16, scaled=False)
    return Precision(torch.float16, scaled=True)
