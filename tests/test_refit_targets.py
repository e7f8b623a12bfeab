"""refit_pooled's fit targets (rldc.analysis.expert.TARGETS), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from rldc.analysis.expert import TARGETS, refit_pooled


def test_shrunk_gains_by_hand() -> None:
    cols = {"g": np.array([[3.0, 1.0, 0.0, -2.0]], np.float32),
            "s": np.array([[1.5, 2.0, 0.0, 0.5]], np.float32), "x": np.zeros((1, 2))}  # fmt: skip
    out = TARGETS["shrunk"](cols)
    # 3 (1 - 2.25/9); |1| < its SE 2: 0; 0 stays 0; -2 (1 - 0.25/4)
    np.testing.assert_allclose(out["g"], [[2.25, 0.0, 0.0, -1.875]], rtol=1e-6)
    assert out["g"].dtype == np.float32 and out["x"] is cols["x"] and cols["g"][0, 0] == 3.0
    assert TARGETS["gain"](cols) is cols


def test_an_unknown_target_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match=r"target='js': must be one of \['gain', 'shrunk'\]"):
        refit_pooled(["unused"], target="js")
