"""Evaluation tables: the paired GRU-versus-baseline margin."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt_nlp.evaluate import markdown_table, paired_margin
from trajopt_nlp.kinematics.frames import KEY_FRAMES


def test_paired_margin_picks_the_better_baseline_per_horizon_and_pairs_windows() -> None:
    rng = np.random.default_rng(0)
    w, steps, k = 30, 4, len(KEY_FRAMES)
    difficulty = rng.uniform(0.5, 2.0, size=(w, 1, 1))  # shared by all rows: cancels in the pairing
    zv = difficulty * np.array([2.0, 2.0, 1.0, 1.0])[None, :, None] * np.ones((w, steps, k))
    cv = difficulty * np.array([1.0, 1.5, 2.0, 3.0])[None, :, None] * np.ones((w, steps, k))
    gru = 0.9 * np.minimum(zv, cv) + rng.normal(scale=1e-3, size=(w, steps, k))
    errors = {"zerovel": list(zv), "constvel": list(cv), "gru": list(gru)}
    m = paired_margin(errors, [1, 2, 3, 4])
    assert m["body"]["against"] == ["constvel", "constvel", "zerovel", "zerovel"]
    best = np.minimum(zv, cv)
    np.testing.assert_allclose(m["body"]["mean"], (gru - best).mean(axis=2).mean(axis=0), atol=1e-12)
    wk = KEY_FRAMES.index("right_wrist")
    np.testing.assert_allclose(m["wrist"]["mean"], (gru - best)[:, :, wk].mean(axis=0), atol=1e-12)
    assert all(v < 0 for v in m["body"]["mean"])
    d = (gru - best).mean(axis=2)[:, 0]
    assert m["body"]["sem"][0] == pytest.approx(d.std(ddof=1) / np.sqrt(w))
    res = {"horizons_ms": [125, 250, 375, 500], "n_windows": w, "key_joints": list(KEY_FRAMES),
           "body": {}, "body_sum": {}, "wrist": {}, "gru_minus_best_baseline": m}
    md = markdown_table(res, "t")
    assert "paired over windows" in md and "(zerovel)" in md and "(constvel)" in md


def test_one_window_has_no_standard_error_rather_than_zero() -> None:
    """Found by a new user evaluating one file: "± 0.000" everywhere read as certainty."""
    from trajopt_nlp.evaluate import markdown_table, paired_margin, summarise

    rng = np.random.default_rng(0)
    k = len(KEY_FRAMES)
    errors = {name: [rng.uniform(0.01, 0.2, size=(4, k))] for name in ("zerovel", "constvel", "gru")}
    res = {"horizons_ms": [125, 250, 375, 500], "n_windows": 1, "key_joints": list(KEY_FRAMES),
           **summarise(errors, [1, 2, 3, 4]), "gru_minus_best_baseline": paired_margin(errors, [1, 2, 3, 4])}
    assert res["body_sem"]["gru"] == [None] * 4 and res["gru_minus_best_baseline"]["body"]["sem"] == [None] * 4
    md = markdown_table(res, "one window")
    assert "± 0.000" not in md and "(n = 1)" in md
    assert f"| gru | {res['body_sum']['gru'][0]:.3f} |" in md  # the sum has no standard error column
