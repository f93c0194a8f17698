"""Reaching test set (windows, arrival rule, goal), goal-informed wrist baselines, the reaching table and Figure 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _data import require_data
from matplotlib.image import imread

from trajopt_nlp.data import load_motion
from trajopt_nlp.dataset import REACH_CLASSES, TEST_ACTORS, TRAIN_ACTORS
from trajopt_nlp.evaluate import HORIZONS_MS, evaluate_reaching, horizon_frames, markdown_reaching, position_errors
from trajopt_nlp.figures import STYLES, example_from_window, plot_reaching_examples
from trajopt_nlp.reaching import (
    HOLD_RADIUS_M,
    MIN_END_S,
    PREDICTED_S,
    detect_arrival,
    interp_path,
    interp_wrist,
    minjerk_path,
    minjerk_profile,
    minjerk_velocity,
    minjerk_wrist,
    reaches,
    reaching_windows,
    wrist_positions,
)

FPS = 24.0
SRC = 120.0


@pytest.fixture(scope="module")
def reach_list():
    return reaches(require_data("hdm05"))


@pytest.fixture(scope="module")
def windows(reach_list):
    return reaching_windows(require_data("hdm05"), FPS, reach_list=reach_list)


@pytest.fixture(scope="module")
def by_clip(reach_list):
    return {r.clip.path: r for r in reach_list}


# ----------------------------------------------------------------------------- selection


def test_window_count_and_selection(windows, reach_list) -> None:
    assert len(reach_list) == 27
    assert len(windows) == 27  # >= 25, so no shifted windows by default
    assert all(w.shift == "none" for w in windows)
    classes = [w.motion_class for w in windows]
    assert classes.count("grabHighR") == 13 and classes.count("depositFloorR") == 14
    assert len({w.path for w in windows}) == 27
    for w in windows:
        assert w.actor in TEST_ACTORS and w.actor not in TRAIN_ACTORS
        assert w.motion_class in REACH_CLASSES
        assert Path(w.path).name.startswith(f"HDM_{w.actor}_{w.motion_class}_")
        assert Path(w.path).parent.name == w.actor
        assert w.fps == FPS


def test_goal_is_fk_wrist_at_end(windows, by_clip) -> None:
    for w in windows:
        m = by_clip[w.path].motion
        end = w.extra["end_frame_src"]
        assert abs(end / SRC - w.end_s) < 1e-9
        # the end lands on the 24 Hz grid: the truth's last state is the original capture frame
        np.testing.assert_array_equal(w.truth[-1], m.states[end])
        np.testing.assert_allclose(w.goal, wrist_positions(m.skeleton, m.states[end:end + 1])[0], atol=1e-12)
        np.testing.assert_allclose(w.goal, wrist_positions(w.skeleton, w.truth)[-1], atol=1e-12)
        # observed and truth are contiguous 24 Hz frames of the clip
        r = int(SRC / FPS)
        np.testing.assert_array_equal(w.truth[0], m.states[end - r * (w.n_pred - 1)])
        np.testing.assert_array_equal(w.observed[-1], m.states[end - r * w.n_pred])
        np.testing.assert_array_equal(w.observed[0], m.states[end - r * (w.n_pred + w.n_obs - 1)])


def test_windows_end_inside_hold_or_at_arrival(windows, by_clip) -> None:
    rules = {"hold": 0, "arrival": 0}
    for w in windows:
        r = by_clip[w.path]
        a = r.arrival
        assert abs(a.arrival_s - w.arrival_s) < 1e-12
        end = w.extra["end_frame_src"]
        inside = np.linalg.norm(r.wrist[a.frame:end + 1] - r.wrist[a.frame], axis=1) <= HOLD_RADIUS_M
        target = max(a.arrival_s, MIN_END_S)
        rules[w.end_rule] += 1
        if w.end_rule == "hold":
            assert abs(w.end_s - target) < 0.5 / SRC
            assert inside.all(), f"{w.name}: end outside the hold"
            assert w.end_s - w.arrival_s < w.hold_s + 1e-9
            assert abs(w.predicted_s - PREDICTED_S) < 1e-9
        else:
            assert w.end_rule == "arrival"
            assert a.arrival_s < MIN_END_S and end == a.frame
            # max(arrival, 1.25 s) would have been outside the hold
            assert a.arrival_s + a.hold_s <= MIN_END_S + 1e-9
            assert w.n_pred < round(PREDICTED_S * FPS)
        # the arrival is a stop near the extreme height
        z = r.wrist[:, 2]
        ext = z.max() if w.motion_class == "grabHighR" else z.min()
        assert abs(z[a.frame] - ext) < 0.07
        assert a.band_frame <= a.frame <= a.band_frame + int(0.5 * SRC)
    assert rules["hold"] >= 15 and rules["arrival"] >= 1


def test_observed_at_least_quarter_second(windows) -> None:
    for w in windows:
        assert (w.n_obs - 1) / w.fps >= 0.25 - 1e-9
        assert w.n_obs <= 24 and w.n_pred <= 24
        assert w.observed.shape[1] == w.truth.shape[1] == w.skeleton.layout().dim


def test_shifted_windows(reach_list, windows) -> None:
    both = reaching_windows(require_data("hdm05"), FPS, shifted=True, reach_list=reach_list)
    shifted = [w for w in both if w.shift != "none"]
    assert len(both) == len(windows) + len(shifted) and len(shifted) >= 10
    main = {w.path: w for w in windows}
    # a reach gets its shifted window when its main window observes beyond the earliest allowed end
    # (0.25 s observed, i.e. frame 6 at 24 Hz); else both would observe the same frames
    can_shift = {w.path for w in windows if int(np.floor(w.observed_end_s * w.fps + 1e-6)) > 6}
    assert {w.path for w in shifted} == can_shift
    for w in shifted:
        assert abs(main[w.path].end_s - 0.25 - w.end_s) < 1e-9
        assert (w.n_obs - 1) / w.fps >= 0.25 - 1e-9
        np.testing.assert_allclose(w.goal, wrist_positions(w.skeleton, w.truth)[-1], atol=1e-12)
    # auto mode adds them only below the threshold
    assert len(reaching_windows(require_data("hdm05"), FPS, min_windows=28, reach_list=reach_list)) == len(both)


def test_a_shifted_window_that_cannot_shift_is_not_counted_twice() -> None:
    """A reach arriving 0.83 s into a train-actor clip (bd): the main window ends at the arrival (13
    predicted frames after the earliest allowed 0.25 s observed), the window 0.25 s earlier observes the
    same 7 frames. It was added anyway: two rows with the same unconditioned prediction, n counted twice."""
    from trajopt_nlp.dataset import hdm05_clips
    from trajopt_nlp.reaching import Reach

    clip = hdm05_clips(require_data("hdm05"), ["bd"], ["grabHighR"])[0]
    assert clip.path.name == "HDM_bd_grabHighR_001_120.amc"
    m = load_motion(clip.path)
    w = wrist_positions(m.skeleton, m.states)
    early = Reach(clip, m, w, detect_arrival(w, m.fps, clip.motion_class))
    assert early.arrival.arrival_s < MIN_END_S
    got = reaching_windows(require_data("hdm05"), FPS, shifted=True, reach_list=[early])
    assert [x.shift for x in got] == ["none"]
    # the window the rule drops would have observed exactly the main window's frames
    from trajopt_nlp.reaching import SHIFT_S, _window, window_end

    end, rule = window_end(early)
    dropped = _window(early, end - int(round(SHIFT_S * m.fps)), FPS, "-0.25s", "shifted")
    np.testing.assert_array_equal(dropped.observed, got[0].observed)
    assert dropped.n_pred < got[0].n_pred
    # a window that could predict less than the first horizon (125 ms) is no window: it would count at no horizon
    from trajopt_nlp.evaluate import HORIZONS_MS
    from trajopt_nlp.reaching import MIN_OBSERVED_S, MIN_PREDICTED_S

    assert MIN_PREDICTED_S == HORIZONS_MS[0] / 1000
    r = int(round(m.fps / FPS))
    first_obs_end = int(np.ceil(MIN_OBSERVED_S * FPS - 1e-9)) * r  # the earliest last observed frame (source)
    assert _window(early, first_obs_end + 2 * r, FPS, "none", "arrival") is None  # 2 frames: 83 ms
    assert _window(early, first_obs_end + 3 * r, FPS, "none", "arrival").n_pred == 3  # 125 ms
    # a reach late enough to shift keeps both windows, with different observed frames
    late = next(r for r in reaches(require_data("hdm05"), ("bd",)) if r.arrival.arrival_s > MIN_END_S + 0.3)
    pair = reaching_windows(require_data("hdm05"), FPS, shifted=True, reach_list=[late])
    assert [x.shift for x in pair] == ["none", "-0.25s"]
    assert not np.array_equal(pair[0].observed, pair[1].observed)


def test_arrival_ignores_the_return_motion() -> None:
    """Synthetic grab: fast rise, forward approach at the top, hold, return that ends slowly."""
    fps = 120.0
    t = np.arange(0, 3.0, 1 / fps)
    z = 1.0 + 0.6 * minjerk_profile(np.clip(t / 0.8, 0, 1)) - 0.6 * minjerk_profile(np.clip((t - 2.0) / 0.8, 0, 1))
    x = 0.15 * minjerk_profile(np.clip((t - 0.5) / 0.6, 0, 1))  # still moving forward near the top
    wrist = np.stack([x, np.zeros_like(t), z], axis=1)
    a = detect_arrival(wrist, fps, "grabHighR")
    assert 0.9 <= a.arrival_s <= 1.15  # stopped, not the height-band frame (~0.6 s) nor the clip end
    assert a.band_s < a.arrival_s
    assert 0.8 <= a.hold_s <= 1.3
    with pytest.raises(ValueError):
        detect_arrival(wrist, fps, "squat1Reps")


# ----------------------------------------------------------------------------- baselines


def test_interp_and_minjerk_paths() -> None:
    p0, g, n = np.array([0.1, -0.2, 1.0]), np.array([0.5, 0.3, 1.6]), 24
    lin = interp_path(p0, g, n)
    steps = np.diff(np.vstack([p0, lin]), axis=0)
    np.testing.assert_allclose(steps, np.broadcast_to((g - p0) / n, steps.shape), atol=1e-12)  # starts at p0
    assert np.array_equal(lin[-1], g)
    mj = minjerk_path(p0, g, n)
    assert np.array_equal(mj[-1], g)
    assert np.linalg.norm(mj[0] - p0) < 1e-3 * np.linalg.norm(g - p0)  # s(1/24) ~ 7e-4
    assert minjerk_velocity(1.0) == 0.0 and minjerk_velocity(0.0) == 0.0
    assert minjerk_profile(0.0) == 0.0 and minjerk_profile(1.0) == 1.0
    assert np.linalg.norm(mj[-1] - mj[-2]) < 1e-3 * np.linalg.norm(g - p0)  # zero end velocity
    # general quintic: starts with v0, ends at rest
    v0, dur, nn = np.array([0.4, 0.0, -0.3]), 1.0, 2000
    q = minjerk_path(p0, g, nn, v0=v0, duration_s=dur)
    np.testing.assert_allclose((q[0] - p0) * nn / dur, v0, atol=2e-3)
    assert np.linalg.norm(q[-1] - q[-2]) * nn / dur < 1e-5 and np.array_equal(q[-1], g)


def test_window_baselines(windows) -> None:
    for w in windows[:6]:
        p0 = w.last_observed_wrist
        for f in (interp_wrist, minjerk_wrist, lambda w: minjerk_wrist(w, match_velocity=True)):
            path = f(w)
            assert path.shape == (w.n_pred, 3)
            assert np.array_equal(path[-1], w.goal)
            assert np.linalg.norm(path[0] - p0) <= np.linalg.norm(w.goal - p0) / w.n_pred + 0.05
        np.testing.assert_allclose(interp_wrist(w)[0], p0 + (w.goal - p0) / w.n_pred, atol=1e-12)


# ----------------------------------------------------------------------------- evaluation


def test_evaluate_reaching(windows, tmp_path: Path) -> None:
    def zerovel(w):
        return np.repeat(w.observed[-1:], w.n_pred, axis=0)

    rows = {"zerovel": zerovel, "oracle": lambda w: w.truth, "interp": interp_wrist,
            "wrist_oracle": lambda w: wrist_positions(w.skeleton, w.truth),
            "zerovel_list": [zerovel(w) for w in windows]}
    res = evaluate_reaching(windows, rows)
    json.loads(json.dumps(res))
    for key in ("horizons_ms", "n_windows", "units", "body", "body_sum", "body_sem", "wrist", "wrist_sem",
                "n_per_horizon"):
        assert key in res
    assert res["horizons_ms"] == list(HORIZONS_MS) and res["units"] == "m" and res["n_windows"] == len(windows)
    hf = horizon_frames(FPS)
    n = res["n_per_horizon"]
    assert n == [sum(w.n_pred >= f for w in windows) for f in hf]
    assert n[0] == len(windows) and all(a >= b for a, b in zip(n, n[1:], strict=False)) and n[-1] >= 15
    assert n[-1] < n[0]  # some windows are shortened
    assert set(res["body"]) == {"zerovel", "oracle", "zerovel_list"}
    assert set(res["wrist"]) == set(rows) and set(res["wrist_only_rows"]) == {"interp", "wrist_oracle"}
    for key in ("body", "body_sum", "body_sem"):
        assert res[key]["oracle"] == [0.0] * len(hf)
    for row in ("oracle", "wrist_oracle"):
        assert res["wrist"][row] == [0.0] * len(hf) and res["wrist_sem"][row] == [0.0] * len(hf)
    assert res["wrist"]["interp"][-1] == 0.0  # every window counted at 1 s ends exactly at its goal
    assert all(v > 0 for v in res["wrist"]["interp"][:-1])
    assert res["body"]["zerovel"] == res["body"]["zerovel_list"]
    assert all(v > 0.02 for v in res["body"]["zerovel"])
    np.testing.assert_allclose(res["body_sum"]["zerovel"], 9 * np.array(res["body"]["zerovel"]))
    # one number by hand: zero-velocity body error at 500 ms
    k = hf[3]
    e = [position_errors(w.skeleton, zerovel(w), w.truth)[k - 1].mean() for w in windows if w.n_pred >= k]
    assert len(e) == n[3]
    assert abs(res["body"]["zerovel"][3] - np.mean(e)) < 1e-12
    assert abs(res["body_sem"]["zerovel"][3] - np.std(e, ddof=1) / np.sqrt(len(e))) < 1e-12
    md = markdown_reaching(res, "Reaching")
    assert "| n windows | " + " | ".join(map(str, n)) + " |" in md and "depositFloorR" in md
    assert md.count("| interp |") == 1  # wrist table only
    with pytest.raises(ValueError):
        evaluate_reaching(windows, {"bad": lambda w: w.truth[:-1]})
    with pytest.raises(ValueError):
        evaluate_reaching(windows, {"short": [w.truth for w in windows[:-1]]})


# ----------------------------------------------------------------------------- figure


def _has_colour(img: np.ndarray, hex_colour: str, min_pixels: int = 40) -> bool:
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0
    return int((np.abs(img - rgb).max(axis=-1) < 0.08).sum()) >= min_pixels


def test_figure_reaching_examples(windows, tmp_path: Path) -> None:
    picks = [w for w in windows if w.n_pred == 24][:1] + [w for w in windows if w.n_pred < 24][:1]
    ex = []
    for w in picks:
        zero = np.repeat(w.observed[-1:], w.n_pred, axis=0)
        tau = (np.arange(1, w.n_pred + 1) / w.n_pred)[:, None]
        ex.append(example_from_window(w, zero, zero + (w.truth - zero) * tau))
    out = plot_reaching_examples(ex, tmp_path / "fig3.png", labels=[w.name for w in picks])
    assert out.is_file() and out.stat().st_size > 20_000
    img = imread(out)[..., :3]
    assert img.shape[0] > 500 and img.shape[1] > 1200 and img.std() > 0.05
    for name in ("ground truth", "GRU", "ours"):
        assert _has_colour(img, STYLES[name][0]), name
    assert _has_colour(img, "#d62728")  # the goal star
    with pytest.raises(ValueError):
        plot_reaching_examples([], tmp_path / "x.png")
