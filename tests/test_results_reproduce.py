"""The committed ``results/embedded`` numbers are reproduced by the code as it is now.

The embedded default renders frame by frame with fixed seeds, so a shortened render (the first 8 frames of
street_s1, the first 31 of room_s1) holds exactly the frames of the committed run's first snippets. This test runs
the quickstart's main job on those shortened sets under two settings and the ORB baseline and compares every
number of each snippet it shares with ``results/embedded/snippets.csv`` (a refactor must leave them unchanged).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from frontend_eval.cli.main import main

COMMITTED = Path(__file__).resolve().parents[1] / "results" / "embedded" / "snippets.csv"
KEY = ["protocol", "sequence", "start", "method", "setting"]
NUMBERS = ["zhou_ate", "zhou_ate_rmse", "sim3_ate", "valid_ratio", "keyframes", "miou_raw", "miou_fused"]


@pytest.fixture(scope="module")
def rerun(tmp_path_factory):
    import frontend_eval.sweep.embedded as E

    tmp = tmp_path_factory.mktemp("reproduce")
    mp = pytest.MonkeyPatch()
    mp.setenv("FRONTEND_EVAL_CACHE", str(tmp / "cache"))
    mp.setattr(E, "STREET", (("street", 1, 8, (256, 832)),))
    mp.setattr(E, "ROOM", (("room", 1, 31, None),))
    try:
        res = CliRunner().invoke(main, ["run", "--quiet", "--settings", "full,none", "--methods", "frontend,orb_short",
                                        "--out", str(tmp / "run")])
    finally:
        mp.undo()
    assert res.exit_code == 0, res.output
    return pd.read_csv(tmp / "run" / "snippets.csv", keep_default_na=False)


def test_embedded_rows_are_reproduced(rerun):
    committed = pd.read_csv(COMMITTED, keep_default_na=False)
    both = rerun.merge(committed, on=KEY, suffixes=("_now", "_committed"), validate="one_to_one")
    # every snippet the shortened sets hold: starts 0-3 of street_s1 (5 frames of 8), start 0 of room_s1 (30 of 31)
    assert len(both) == len(rerun) == 4 * 3 + 1 * 3, both[KEY]
    assert set(both.protocol) == {"kitti_snippets", "scannet_snippets"}
    for col in ["failed", "reason", "snippet_length"]:
        assert (both[f"{col}_now"].astype(str) == both[f"{col}_committed"].astype(str)).all(), col
    for col in NUMBERS:
        now = pd.to_numeric(both[f"{col}_now"], errors="coerce").to_numpy(float)
        then = pd.to_numeric(both[f"{col}_committed"], errors="coerce").to_numpy(float)
        assert np.array_equal(np.isnan(now), np.isnan(then)), col
        ok = ~np.isnan(now)
        np.testing.assert_allclose(now[ok], then[ok], rtol=1e-9, atol=0, err_msg=col)
