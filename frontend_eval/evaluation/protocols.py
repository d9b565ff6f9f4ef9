"""What a sweep evaluates and how: the methods, the way a sequence is cut (snippets or end to end) and the scoring
protocol that follows from it (the paper's KITTI snippets of Table I, ScanNet snippets of Tables III-IV, whole
sequences of Table II)."""

from __future__ import annotations

from ..validation import Choice

#: Snippets up to this length are scored as KITTI odometry is (Zhou ATE, Table I); longer as ScanNet (Table III).
KITTI_MAX_LENGTH = 5


class Method(Choice):
    """What runs on a snippet: the front-end under one of its settings, or the measured ORB baseline."""

    FRONTEND = "frontend"
    ORB_SHORT = "orb_short"


class Protocol(Choice):
    """How a sweep runs a sequence: every snippet of it, or the sequence end to end."""

    SNIPPETS = "snippets"
    SEQUENCE = "sequence"


class Scoring(Choice):
    """The scoring protocol of a row of snippets.csv (its ``protocol`` column)."""

    KITTI_SNIPPETS = "kitti_snippets"  # 5-frame snippets, Zhou ATE (SfMLearner), Table I
    SCANNET_SNIPPETS = "scannet_snippets"  # 30-frame snippets, aligned ATE RMSE and mIoU, Tables III-IV
    SEQUENCE = "sequence"  # a whole sequence, sim(3) ATE and KITTI t_rel / r_rel, Table II


def scoring_of(protocol: Protocol, length: int) -> Scoring:
    """The scoring protocol: 'sequence', or 'kitti_snippets' for short snippets, 'scannet_snippets' for long."""
    if protocol == Protocol.SEQUENCE:
        return Scoring.SEQUENCE
    return Scoring.KITTI_SNIPPETS if length <= KITTI_MAX_LENGTH else Scoring.SCANNET_SNIPPETS
