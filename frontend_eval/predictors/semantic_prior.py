"""The movable-class inlier prior: the learned outlier mask combined with semantics (an extension, not in Zhang &
Leonard 2021, whose prior is the mask alone; close to the "remove what is of a movable class" of DynaSLAM, Bescos et
al. 2018, but soft).

A pixel of a movable class (person, car, ...) is an inlier with probability q whatever the mask says, any other pixel
with the mask's probability w; with P_movable the semantic network's probability of a movable class there, the
expected inlier probability is

    w' = w · ((1 − P_movable) + P_movable · q) = w · (1 − P_movable · (1 − q)).

q = 1 gives the mask back, q = 0 zeroes every pixel that is surely movable.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor

from ..errors import ConfigError
from ..labels import CITYSCAPES19

__all__ = ["MOVABLE_CLASSES", "check_movable_classes", "movable_indices", "movable_inlier_prior",
           "movable_probability"]

#: Cityscapes' classes of things that move (its "human" and "vehicle" categories, caravan / trailer not among the 19).
MOVABLE_CLASSES = ("person", "rider", "car", "truck", "bus", "train", "motorcycle", "bicycle")
KNOWN_CLASSES = tuple(CITYSCAPES19)


def check_movable_classes(names: Sequence[str]) -> tuple[str, ...]:
    """The movable class names as a tuple; ConfigError unless a non-empty list of distinct Cityscapes class names."""
    if isinstance(names, str) or not isinstance(names, (list, tuple)) or not names:
        raise ConfigError(f"network predictor movable_classes must be a non-empty list of class names, got {names!r} "
                          f"(known: {', '.join(KNOWN_CLASSES)})")
    unknown = [n for n in names if not isinstance(n, str) or n not in KNOWN_CLASSES]
    if unknown:
        raise ConfigError(f"network predictor movable_classes: unknown class name(s) "
                          f"{', '.join(map(repr, unknown))} (known: {', '.join(KNOWN_CLASSES)})")
    repeated = sorted({n for n in names if list(names).count(n) > 1})
    if repeated:
        raise ConfigError(f"network predictor movable_classes lists {', '.join(map(repr, repeated))} more than once")
    return tuple(names)


def movable_indices(class_names: Sequence[str], movable: Sequence[str]) -> list[int]:
    """Channel index of each movable class in ``class_names``; KeyError naming the ones that are missing."""
    names = list(class_names)
    missing = [m for m in movable if m not in names]
    if missing:
        raise KeyError(", ".join(map(repr, missing)))
    return [names.index(m) for m in movable]


def movable_probability(probs: Tensor, indices: Sequence[int]) -> Tensor:
    """P_movable = Σ_{c movable} P(c): the (B, H, W) sum of the movable classes' channels of (B, C, H, W) probs."""
    if probs.dim() != 4:
        raise ValueError(f"movable_probability: probs must be (B, C, H, W), got {tuple(probs.shape)}")
    return probs[:, list(indices)].sum(dim=1)


def movable_inlier_prior(mask: Tensor, p_movable: Tensor, q: float) -> Tensor:
    """Movable-class inlier prior w' = w · (1 − P_movable · (1 − q)) (mask w, P_movable clamped to [0, 1])."""
    if not 0.0 <= float(q) <= 1.0:
        raise ValueError(f"movable_inlier_prior: q must be in [0, 1], got {q!r}")
    if mask.shape != p_movable.shape:
        raise ValueError(f"movable_inlier_prior: mask {tuple(mask.shape)} and p_movable {tuple(p_movable.shape)} "
                         f"must have the same shape")
    return mask * (1.0 - p_movable.clamp(0.0, 1.0) * (1.0 - float(q)))
