"""Cache-sized pieces of a batch for the torch path on the CPU (the alignment and the depth search cut their
batches with it; the numbers do not depend on the cut)."""

from __future__ import annotations

import torch

__all__ = ["chunk_size"]


def chunk_size(batch: int, pixels: int, device: torch.device, cap: int) -> int:
    """Batch elements processed at once: all on a GPU or with cap 0, else enough to hold about ``cap`` pixels
    (at least one): eager torch on the CPU streams every intermediate through memory, so a working set that fits
    in the caches is faster per element than one large batch."""
    if device.type != "cpu" or cap <= 0:
        return batch
    return max(1, min(batch, cap // max(pixels, 1)))
