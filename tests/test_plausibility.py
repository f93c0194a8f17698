"""Plausibility measures (trajopt_nlp.plausibility) and the training statistics in the checkpoint."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from trajopt_nlp.plausibility import PlausibilityStats, pose_dofs, summarise


def motion(states: np.ndarray, fps: float = 10.0) -> SimpleNamespace:
    """What the statistics read of a :class:`~trajopt_nlp.data.Motion`."""
    return SimpleNamespace(states=states, fps=fps)


def synthetic(d: int = 9, n: int = 2001) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    s = np.zeros((n, d))
    s[:, 0:2] = 50.0 * t[:, None]  # base x-y: far, must not count
    s[:, 3:6] = 3.0 * t[:, None]  # base rotation: must not count
    s[:, 2] = 1.0 + 0.1 * t  # base height 1.0 .. 1.1
    s[:, 6] = t  # a joint sweeping 0..1 at 1 unit per second of data (fps 10: 2001 frames = 200 s)
    s[:, 7] = -t
    # DOF 8 never moves in the data
    return s


def test_ranges_speeds_and_measures() -> None:
    st = PlausibilityStats.from_motions([motion(synthetic())])
    assert list(st.dofs) == [2, 6, 7]  # base x-y, rotation and the static DOF 8 are left out
    assert list(pose_dofs(9)) == [2, 6, 7, 8]
    np.testing.assert_allclose(st.lo, [1.0 + 0.1 * 0.005, 0.005, -0.995], atol=1e-6)
    np.testing.assert_allclose(st.hi, [1.0 + 0.1 * 0.995, 0.995, -0.005], atol=1e-6)
    np.testing.assert_allclose(st.speed, [0.1 / 200, 1 / 200, 1 / 200], rtol=1e-3)
    inside = np.tile([0.0, 0.0, 1.05, 0.0, 0.0, 0.0, 0.5, -0.5, 7.0], (4, 1))  # DOF 8 at 7: ignored
    out, ratio = st.measure(inside[0], inside, 10.0)
    assert not out.any() and ratio == 0.0
    moved = inside.copy()
    moved[2, 6] = 1.2  # out of range in frame 2, and a jump of 0.7 per frame = 7 units/s
    out, ratio = st.measure(inside[0], moved, 10.0)
    assert out.tolist() == [False, False, True, False]
    assert ratio == pytest.approx(7.0 / (1 / 200), rel=1e-3)
    summ = summarise(st, [(inside[0], inside, 10.0), (inside[0], moved, 10.0)])
    assert summ["out_of_range_frac"] == pytest.approx(1 / 8)
    assert summ["max_speed_ratio"] == pytest.approx(ratio)


def test_bad_statistics_raise() -> None:
    with pytest.raises(ValueError):
        PlausibilityStats(np.array([2]), np.array([1.0]), np.array([0.0]), np.array([1.0]), 9, 1)
    with pytest.raises(ValueError):
        PlausibilityStats(np.array([12]), np.array([0.0]), np.array([1.0]), np.array([1.0]), 9, 1)
    with pytest.raises(ValueError):
        PlausibilityStats.from_motions([])


def test_stats_main_finds_an_older_checkpoints_hdm05_clips_by_name(tmp_path) -> None:
    """A checkpoint with only HDM05 file names (``train_clips``, no ``train_files``; as the shipped model)
    gets its statistics from those clips in the actor folders: the same as computing them on the clips."""
    from _data import require_data

    from trajopt_nlp.checkpoint import load_checkpoint, save_checkpoint
    from trajopt_nlp.dataset import hdm05_clips, load_resampled
    from trajopt_nlp.stats import main as stats_main
    from trajopt_nlp.stats import training_statistics

    root = require_data("hdm05")
    clips = hdm05_clips(root, ("bk",), ("lieDownFloor",))[:1] + hdm05_clips(root, ("dg",), ("depositFloorR",))[:1]
    assert len(clips) == 2 and clips[0].actor != clips[1].actor
    ck = load_checkpoint()
    info = {k: v for k, v in ck.info.items() if k != "train_files"}
    old = save_checkpoint(tmp_path / "old.pt", ck.model, ck.skeleton,
                          dict(info, train_clips=[c.path.name for c in clips]))
    assert stats_main([str(old), "--out", str(tmp_path / "new.pt"), "--data", str(root)]) == 0
    new = load_checkpoint(tmp_path / "new.pt")
    noise, stats = training_statistics(ck.model, load_resampled(clips, ck.fps, phases=True))
    np.testing.assert_allclose(new.noise.cov, noise.cov, rtol=1e-9, atol=1e-12)
    assert new.noise.n_samples == noise.n_samples and new.stats.n_frames == stats.n_frames
    np.testing.assert_array_equal(new.stats.hi, stats.hi)
    # names that are no HDM05 clips cannot be looked up without train_files
    odd = save_checkpoint(tmp_path / "odd.pt", ck.model, ck.skeleton, dict(info, train_clips=["walk.bvh"]))
    with pytest.raises(SystemExit, match=r"no HDM05 clip names \(e.g. walk.bvh\)"):
        stats_main([str(odd), "--out", str(tmp_path / "never.pt")])
