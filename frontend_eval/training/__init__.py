"""Training the CNNs (Zhang & Leonard 2021, §III-B): self-supervised depth + outlier mask from monocular video
(``depth``), supervised semantics from labelled frames (``semantic``), both from any reader's sequences."""

from .loop import LOG_NAME, TrainingDiverged, TrainResult, epoch_order, train
from .params import TrainingParams
from .windows import LabelledFrames, TrainingWindows, Window

__all__ = ["LOG_NAME", "LabelledFrames", "TrainResult", "TrainingDiverged", "TrainingParams", "TrainingWindows",
           "Window", "epoch_order", "train"]
