"""Your own mocap: clip patterns, one skeleton topology, the general arrival rule, train/evaluate on a folder.

The folder tests cut the two CMU BVH clips of ``../shared/data/cmu`` into train, validation and
test files (disjoint frame ranges) in ``tmp_path``, train a tiny model through the CLI, evaluate it
through the CLI and solve a goal-conditioned reach with :class:`trajopt_nlp.predictor.Predictor`.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _data import require_data

from trajopt_nlp.checkpoint import load_checkpoint
from trajopt_nlp.cli import main
from trajopt_nlp.data import Skeleton, load_motion
from trajopt_nlp.dataset import (
    ClipInfo,
    TopologyError,
    check_disjoint,
    check_topology,
    folder_clips,
    hdm05_clips,
    training_clips,
)
from trajopt_nlp.evaluate import evaluate_all
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions
from trajopt_nlp.reaching import (
    STOP_SPEED,
    detect_reaches,
    minjerk_profile,
    minjerk_velocity,
    reaches,
    speed_reaches,
)
from trajopt_nlp.training import resolve_device

# ----------------------------------------------------------------------------- BVH files for the tests


def bvh_slice(src: Path, dst: Path, start: int, stop: int, drop_joint: str | None = None) -> Path:
    """Write frames ``start:stop`` of a BVH file to ``dst``; optionally without the leaf joint ``drop_joint``
    (its hierarchy block and its channel columns), i.e. a skeleton with one bone less."""
    lines = src.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.strip().startswith("Frame Time"))
    head, frames = lines[:k - 1], lines[k + 1:][start:stop]
    if drop_joint is not None:
        col, skip, out, depth, cut = 0, None, [], 0, None
        for line in head:
            tok = line.split()
            if tok[:2] == ["JOINT", drop_joint]:
                skip, depth, cut = 0, 0, col
            if skip is not None:
                depth += line.count("{") - line.count("}")
                if tok and tok[0] == "CHANNELS":
                    n_cut = int(tok[1])
                if "}" in line and depth == 0:
                    skip = None
                continue
            if tok and tok[0] == "CHANNELS":
                col += int(tok[1])
            out.append(line)
        head = out
        frames = [" ".join(r.split()[:cut] + r.split()[cut + n_cut:]) for r in frames]
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text("\n".join(head + [f"Frames: {len(frames)}", lines[k]] + frames) + "\n")
    return dst


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """train/{a,c}.bvh + train/sub/d.bvh, val/b.bvh, test/e.bvh: disjoint frame ranges of the CMU clips."""
    cmu = require_data("cmu")
    root = tmp_path_factory.mktemp("mocap")
    bvh_slice(cmu / "131_01.bvh", root / "train" / "a.bvh", 0, 350)
    bvh_slice(cmu / "131_01.bvh", root / "val" / "b.bvh", 350, 700)
    bvh_slice(cmu / "131_01.bvh", root / "train" / "c.bvh", 700, 994)
    bvh_slice(cmu / "131_02.bvh", root / "train" / "sub" / "d.bvh", 0, 600)
    bvh_slice(cmu / "131_02.bvh", root / "test" / "e.bvh", 600, 1247)
    return root


@pytest.fixture(scope="module")
def trained(folder: Path, tmp_path_factory) -> Path:
    """A tiny model trained through the CLI on the train files until its 0.25 min budget ends (~25 s)."""
    out = tmp_path_factory.mktemp("model") / "tiny.pt"
    rc = main(["train", "--data", str(folder), "--train-files", "train/**/*.bvh", "--val-files", "val/*.bvh",
               "--out", str(out), "--max-minutes", "0.25", "--hidden-size", "16", "--eval-every", "50",
               "--speeds", "1", "--device", "cpu", "--no-progress"])
    assert rc == 0
    return out


# ----------------------------------------------------------------------------- clip selection


def test_folder_clips_expand_patterns_recursively_once_each(tmp_path: Path) -> None:
    for rel in ("s1/walk.bvh", "s1/deep/er/reach.BVH", "s2/HDM_bd_grabHighR_001_120.amc", "s2/HDM_bd.asf",
                "notes/readme.txt"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("")
    got = folder_clips(tmp_path, ["s1/walk.bvh", "**/*"])
    rel = [c.path.relative_to(tmp_path).as_posix() for c in got]
    # pattern order, sorted within a pattern, each file once, only motion files (.bvh any case, .amc)
    assert rel == ["s1/walk.bvh", "s1/deep/er/reach.BVH", "s2/HDM_bd_grabHighR_001_120.amc"]
    assert got[2] == ClipInfo(got[2].path, "bd", "grabHighR", 1) and got[0].actor == ""
    assert [c.path.name for c in folder_clips(tmp_path, "s1/**/*.bvh")] == ["walk.bvh"]  # glob is case-sensitive
    with pytest.raises(FileNotFoundError, match=r"--test-files: pattern 'notes/\*' matches no .*readme.txt"):
        folder_clips(tmp_path, ["s1/*.bvh", "notes/*"], "--test-files")
    with pytest.raises(FileNotFoundError, match="'nothing/\\*.bvh' matches no"):
        folder_clips(tmp_path, ["nothing/*.bvh"])
    with pytest.raises(ValueError, match="relative to the data folder"):
        folder_clips(tmp_path, ["../*.bvh"])
    with pytest.raises(FileNotFoundError, match="data folder not found"):
        folder_clips(tmp_path / "missing", ["*.bvh"])


def test_train_val_test_overlap_and_the_test_actor_guard(tmp_path: Path) -> None:
    for rel in ("a.bvh", "b.bvh", "c.bvh", "HDM_mm_grabHighR_003_120.amc"):
        (tmp_path / rel).write_text("")
    (tmp_path / "link.bvh").symlink_to(tmp_path / "a.bvh")
    train, val = training_clips(tmp_path, ["[abc].bvh"], seed=0)  # no --val-files: split_clips
    assert len(train) == 2 and len(val) == 1 and not {c.path for c in train} & {c.path for c in val}
    with pytest.raises(ValueError, match="both training and validation files, e.g. a.bvh"):
        training_clips(tmp_path, ["a.bvh", "b.bvh"], ["link.bvh"])  # the same file through a link
    with pytest.raises(ValueError, match=r"refusing to use HDM05 test actors \['mm'\]"):
        training_clips(tmp_path, ["*.bvh", "*.amc"])
    with pytest.raises(ValueError, match="needs --train-files"):
        training_clips(tmp_path, None, ["a.bvh"])
    test = folder_clips(tmp_path, ["c.bvh", "link.bvh"])
    with pytest.raises(ValueError, match=r"2 test files are also training files: .*c.bvh, .*link.bvh"):
        check_disjoint(test, train + val)
    check_disjoint(test[:1], [str(tmp_path / "b.bvh")])  # c.bvh was not used: no error


def test_topology_difference_names_bones_parents_and_dofs() -> None:
    motion = load_motion(require_data("cmu/131_01.bvh"))
    sk = motion.skeleton
    assert sk.topology_difference(sk) is None
    longer = Skeleton("longer", tuple(replace(b, offset=1.1 * np.asarray(b.offset)) for b in sk.bones))
    assert sk.topology_difference(longer) is None and not sk.same_structure(longer)  # lengths may differ
    fewer = Skeleton("fewer", tuple(b for b in sk.bones if b.name != "RThumb"))
    assert sk.topology_difference(fewer) == "missing bones: RThumb"
    assert fewer.topology_difference(sk) == "extra bones: RThumb"
    i = sk.bone_names.index("RightElbow")
    other = list(sk.bones)
    other[i] = replace(other[i], dofs=("x",))
    other[i + 1] = replace(other[i + 1], parent="RightShoulder")
    diff = sk.topology_difference(Skeleton("other", tuple(other)))
    assert diff == ("other parents: RightWrist (parent RightShoulder, expected RightElbow); "
                    "other DOF: RightElbow (x, expected yxz)")


def test_training_refuses_a_clip_of_another_topology(folder: Path, tmp_path: Path, capsys) -> None:
    """A BVH with one bone less among the training files: the error names the file and the missing bone."""
    root = tmp_path / "data"
    bvh_slice(folder / "train" / "a.bvh", root / "ok" / "a.bvh", 0, 350)
    bvh_slice(folder / "train" / "c.bvh", root / "ok" / "c.bvh", 0, 294)
    bad = bvh_slice(folder / "train" / "c.bvh", root / "bad" / "thumbless.bvh", 0, 294, drop_joint="RThumb")
    m_bad = load_motion(bad)
    assert m_bad.states.shape[1] == load_motion(root / "ok" / "c.bvh").states.shape[1] - 3
    with pytest.raises(TopologyError, match=r"thumbless.bvh has another skeleton topology .*missing bones: RThumb"):
        check_topology([load_motion(root / "ok" / "a.bvh"), m_bad])
    rc = main(["train", "--data", str(root), "--train-files", "ok/*.bvh", "bad/*.bvh", "--out",
               str(tmp_path / "never.pt"), "--max-iters", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "thumbless.bvh has another skeleton topology" in err and "missing bones: RThumb" in err
    assert not (tmp_path / "never.pt").exists()
    # mixing HDM05's ASF/AMC with the CMU BVH: another skeleton altogether
    asf_amc = root / "hdm05"
    asf_amc.mkdir()
    amc = hdm05_clips(require_data("hdm05"), ("bd",), ("grabHighR",))[0].path
    for p in (amc, amc.parent / "HDM_bd.asf"):
        (asf_amc / p.name).symlink_to(p)
    rc = main(["train", "--data", str(root), "--train-files", "ok/*.bvh", "hdm05/*.amc", "--out",
               str(tmp_path / "never.pt"), "--max-iters", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and amc.name in err and "missing bones: LHipJoint" in err and "extra bones: " in err


def test_device_choice(monkeypatch) -> None:
    import torch

    assert resolve_device("cpu").type == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto").type == "cpu"
    with pytest.raises(ValueError, match="torch sees no CUDA GPU"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto").type == "cuda" and resolve_device("cuda").type == "cuda"
    with pytest.raises(ValueError, match="device must be one of"):
        resolve_device("tpu")


# ----------------------------------------------------------------------------- the general arrival rule


def _synthetic_wrist(fps: float) -> tuple[np.ndarray, list[tuple[float, float, float, float]]]:
    """Rest, a 0.4 m min-jerk reach in 0.6 s, rest, a 0.1 m adjustment in 0.5 s (peak 0.375 m/s: no reach),
    rest, a 0.5 m reach back in 0.8 s, rest. Returns the trajectory and (start s, duration s, distance m,
    expected arrival s) of the two reaches; the arrival is where the min-jerk speed falls below STOP_SPEED."""
    segs = [(0.5, 0.0), (0.6, 0.4), (0.5, 0.0), (0.5, 0.1), (0.4, 0.0), (0.8, -0.5), (0.6, 0.0)]
    direction = np.array([0.6, 0.0, 0.8])
    t_all = np.arange(int(round(sum(d for d, _ in segs) * fps))) / fps
    x = np.zeros(len(t_all))
    t0, pos, out = 0.0, 0.0, []
    for dur, dist in segs:
        inside = (t_all >= t0) & (t_all < t0 + dur)
        x[inside] = pos + dist * minjerk_profile((t_all[inside] - t0) / dur)
        x[t_all >= t0 + dur] = pos + dist
        if abs(dist) >= 0.3:
            tau = np.linspace(0.5, 1.0, 200001)
            slow = tau[np.argmax(abs(dist) / dur * minjerk_velocity(tau) < STOP_SPEED)]
            out.append((t0, dur, abs(dist), t0 + slow * dur))
        t0, pos = t0 + dur, pos + dist
    return np.array([0.1, 0.2, 1.0]) + x[:, None] * direction, out


@pytest.mark.parametrize("fps", [120.0, 30.0])
def test_general_arrival_rule_on_a_synthetic_wrist(fps: float) -> None:
    wrist, truth = _synthetic_wrist(fps)
    found = detect_reaches(wrist, fps)
    assert len(found) == 2  # the slow adjustment is not a reach
    for a, (t0, dur, dist, arrival) in zip(found, truth, strict=True):
        assert a.rule == "speed" and a.fps == fps
        assert abs(a.arrival_s - arrival) <= 1.5 / fps + 1e-9
        assert abs(a.band_s - (t0 + dur / 2)) <= 1.5 / fps + 1e-9  # the speed peak, mid-movement
        assert a.speed_at_band == pytest.approx(1.875 * dist / dur, rel=0.03)
        assert a.speed_at_arrival < STOP_SPEED
    assert found[0].hold_s >= 0.5 and not found[0].hold_to_clip_end  # still until the adjustment moves it
    assert found[1].hold_to_clip_end
    # a reach whose stop is cut off by the clip's end (shorter than the 0.05 s hold) is not a reach
    cut = int(round(truth[1][3] * fps)) + 1
    assert len(detect_reaches(wrist[:cut], fps)) == 1
    assert detect_reaches(wrist, fps, peak_speed=0.3)[1].speed_at_band == pytest.approx(0.375, rel=0.05)
    with pytest.raises(ValueError, match="wrist trajectory"):
        detect_reaches(wrist[:, :2], fps)


def test_general_rule_finds_the_hdm05_rules_arrival_on_train_actor_reaches() -> None:
    """On actor bd's 10 reach clips (a train actor; never mm/tr) the nearest general-rule reach is the
    HDM05 rule's arrival frame on 8 clips and within 0.1 s on 9. The tenth (depositFloorR_002) puts
    the object down at 0.96 s (28 cm high), then lowers it to 22 cm at a peak of 0.77 m/s, below the
    0.8 m/s of a reach; the HDM05 rule takes that lower stop, 0.92 s later. (All 34 train-actor clips:
    27 exact, 29 within 0.1 s, at most 0.92 s; see the reaching module's docstring.)"""
    hdm = reaches(require_data("hdm05"), ("bd",))
    general = speed_reaches([r.clip for r in hdm])
    assert len(hdm) == 10 and {r.frame for r in general} == {"right_wrist"}
    dt = []
    for r in hdm:
        mine = [g.arrival for g in general if g.clip == r.clip]
        assert mine, f"no reach found in {r.clip.path.name}"
        dt.append(min(abs(a.arrival_s - r.arrival.arrival_s) for a in mine))
    dt = np.array(dt)
    assert (dt == 0).sum() >= 8 and (dt <= 0.1).sum() >= 9 and dt.max() < 1.0, dt


# ----------------------------------------------------------------------------- train, evaluate, predict


def _finite_numbers(x) -> list[float]:
    if isinstance(x, dict):
        return [v for k in x for v in _finite_numbers(x[k])]
    if isinstance(x, list):
        return [v for item in x for v in _finite_numbers(item)]
    return [float(x)] if isinstance(x, (int, float)) and not isinstance(x, bool) else []


def test_train_on_a_folder_stores_skeleton_config_and_statistics(folder: Path, trained: Path) -> None:
    ck = load_checkpoint(trained)
    data_sk = load_motion(folder / "test" / "e.bvh").skeleton
    assert ck.skeleton.topology_difference(data_sk) is None and ck.skeleton.name == "train_mean"
    ck.check_skeleton(data_sk)
    assert ck.fps == 24.0 and ck.model.cfg.hidden_size == 16
    assert ck.noise is not None and ck.stats is not None and ck.noise.dim == ck.layout.dim == 96
    info = ck.info
    assert info["clip_selection"] == "files" and info["device"] == "cpu" and "data_licence" not in info
    assert sorted(Path(p).name for p in info["train_files"]) == ["a.bvh", "c.bvh", "d.bvh"]
    assert [Path(p).name for p in info["val_files"]] == ["b.bvh"]
    assert info["train_config"]["train_files"] == ["train/**/*.bvh"]
    hist = info["history"]
    assert info["stop_reason"] == "time_budget" and 0.25 <= hist["minutes"][-1] < 0.3  # stops at the budget
    assert len(hist["iter"]) >= 2 and hist["iter"][0] == 50 and math.isfinite(info["best_val"])
    assert hist["train"][-1] < hist["train"][0] and info["best_val"] == min(hist["val"])  # it learned; best kept
    assert trained.with_suffix(".loss.png").is_file()


def test_evaluate_all_on_test_files(folder: Path, trained: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "all.json"
    assert main(["evaluate", "--set", "all", "--data", str(folder), "--test-files", "test/*.bvh", "--model",
                 str(trained), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    hdm05_keys = {"horizons_ms", "n_windows", "units", "set", "actors", "fps", "observed_s", "predicted_s",
                  "stride_s", "key_joints", "body", "body_sum", "wrist", "body_sem", "wrist_sem",
                  "gru_minus_best_baseline"}
    assert hdm05_keys <= set(res) and res["clips"] == ["test/e.bvh"]
    n = len(load_motion(folder / "test" / "e.bvh").resample(24.0))  # windows of 48 frames every 12 frames
    assert res["n_windows"] == (n - 48) // 12 + 1
    for key in ("body", "wrist"):
        assert set(res[key]) == {"zerovel", "constvel", "gru"}
        assert all(len(v) == 8 for v in res[key].values())
    nums = _finite_numbers({k: res[k] for k in ("body", "body_sum", "wrist", "body_sem", "wrist_sem")})
    assert len(nums) == 5 * 3 * 8 and all(math.isfinite(v) and v >= 0 for v in nums)
    assert res["body"]["zerovel"][0] < res["body"]["zerovel"][-1]  # errors grow with the horizon
    assert f"on {res['n_windows']} windows of 1 test files in" in capsys.readouterr().out
    # a training or validation file as a test file is refused
    assert main(["evaluate", "--data", str(folder), "--test-files", "val/*.bvh", "--model", str(trained)]) == 2
    assert "also training or validation files" in capsys.readouterr().err
    # a clip too short for one window is left out, and the header counts the files used (it counted it too)
    from trajopt_nlp.data import Motion
    from trajopt_nlp.data.bvh import write_bvh

    other = tmp_path / "other"
    (other / "test").mkdir(parents=True)
    e = load_motion(folder / "test" / "e.bvh")
    write_bvh(other / "test" / "e.bvh", e)
    write_bvh(other / "test" / "short.bvh", Motion(e.skeleton, e.fps, e.states[:int(e.fps)]))
    assert main(["evaluate", "--set", "all", "--data", str(other), "--test-files", "test/*.bvh", "--model",
                 str(trained), "--json", str(tmp_path / "all2.json")]) == 0
    assert (f"on {res['n_windows']} windows of 1 test files (1 of 2 left out, shorter than 2 s) in"
            in capsys.readouterr().out)


def test_evaluate_reaching_on_test_files_and_a_goal_conditioned_reach(folder: Path, trained: Path,
                                                                        tmp_path: Path, capsys) -> None:
    out = tmp_path / "reach.json"
    assert main(["evaluate", "--set", "reaching", "--hand", "right", "--data", str(folder), "--test-files",
                 "test/*.bvh", "--model", str(trained), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["set"] == "reaching" and res["hand_frame"] == "right_wrist" and "general arrival rule" in res["protocol"]
    rows = {"zerovel", "constvel", "gru", "ours", "interp", "minjerk", "ours_identity", "ours_hard", "ours_ramp0"}
    assert rows <= set(res["wrist"]) and set(res["body"]) == set(res["wrist"]) - {"interp", "minjerk"}
    assert res["n_windows"] == len(res["windows"]) >= 1 and res["ours"]["failures"] == 0
    assert all(r["goal_error_m"] < 0.01 for r in res["ours"]["per_window"])
    assert all(math.isfinite(v) for v in _finite_numbers({k: res[k] for k in ("body", "wrist", "plausibility")}))
    # the prediction's last step is the goal: ours' wrist error at the window's end is (about) zero
    full = [i for i, n in enumerate(res["n_per_horizon"]) if n == res["n_windows"]]
    assert res["wrist"]["ours"][full[-1]] < 0.01 < res["wrist"]["zerovel"][full[-1]]
    win = res["windows"][0]
    assert win["clip"] == "e.bvh" and win["reach"] == 0 and win["end_rule"] in ("hold", "arrival")
    motion = load_motion(folder / "test" / "e.bvh")
    end = win["end_s"]
    np.testing.assert_allclose(win["goal"], semantic_positions(motion.skeleton, motion.states[round(end * 120)][None],
                                                               ("right_wrist",))[0, 0], atol=1e-4)
    # left hand: its own wrist's reaches and goals
    out_l = tmp_path / "left.json"
    assert main(["evaluate", "--set", "reaching", "--hand", "left", "--data", str(folder), "--test-files",
                 "test/*.bvh", "--model", str(trained), "--json", str(out_l), "--no-ablations"]) == 0
    left = json.loads(out_l.read_text())
    assert left["hand_frame"] == "left_wrist" and set(left["body"]) == {"zerovel", "constvel", "gru", "ours"}
    assert {w["hand_frame"] for w in left["windows"]} == {"left_wrist"} and left["ours"]["failures"] == 0
    # HDM05's reaching set has no left-hand reaches
    assert main(["evaluate", "--set", "reaching", "--hand", "left", "--model", str(trained)]) == 2
    assert "right-hand reaches" in capsys.readouterr().err

    # the Python API on the trained model: reach the true wrist position 1 s later
    from trajopt_nlp.predictor import Predictor

    pred = Predictor.load(trained)
    m24 = motion.resample(24.0)
    k = 48
    goal = semantic_positions(m24.skeleton, m24.states[k + 23][None], ("right_wrist",))[0, 0]
    r = pred.predict(m24.window(k - 24, k), goal=goal, hand="right")
    assert r.status == "solved" and r.goal_error < 0.01
    assert np.linalg.norm(r.key_joints["right_wrist"][-1] - goal) == pytest.approx(r.goal_error)
    assert np.linalg.norm(r.gru_key_joints["right_wrist"][-1] - goal) > r.goal_error


def test_evaluate_all_refuses_a_test_clip_of_another_topology(folder: Path, trained: Path, tmp_path: Path) -> None:
    root = tmp_path / "d"
    bvh_slice(folder / "test" / "e.bvh", root / "e_thumbless.bvh", 0, 200, drop_joint="RThumb")
    with pytest.raises(ValueError, match=re.escape("missing bones: RThumb")):
        evaluate_all(load_checkpoint(trained), root, test_files=["*.bvh"])


def test_reach_windows_of_a_clip_whose_fps_is_no_multiple_of_the_models(folder: Path, tmp_path: Path) -> None:
    """A 100 Hz clip (the test clip replayed with another frame time) is resampled to 24 Hz, the window end
    put on the nearest 24 Hz frame and the goal taken there."""
    from trajopt_nlp.reaching import reaching_windows

    text = (folder / "test" / "e.bvh").read_text()
    assert "Frame Time: .0083333" in text
    slow = tmp_path / "e100.bvh"
    slow.write_text(text.replace("Frame Time: .0083333", "Frame Time: 0.01"))
    rs = speed_reaches(folder_clips(tmp_path, "*.bvh"))
    assert rs and rs[0].motion.fps == pytest.approx(100.0)
    wins = reaching_windows(tmp_path, 24.0, reach_list=rs, shifted=False)
    assert len(wins) == len(rs)
    m24 = rs[0].motion.resample(24.0)
    for w in wins:
        k = round(w.end_s * 24.0)
        assert w.end_s == pytest.approx(k / 24.0) and abs(w.end_s - w.extra["end_frame_src"] / 100.0) <= 0.5 / 24
        np.testing.assert_allclose(w.truth[-1], m24.states[k])
        np.testing.assert_allclose(w.goal, semantic_positions(m24.skeleton, m24.states[k][None],
                                                              ("right_wrist",))[0, 0])
        assert w.n_pred == 24 and w.n_obs == 24 and w.phase == 0


def _same_statistics(a, b) -> None:
    """Two checkpoints carry the same δ-metric noise and plausibility statistics (up to float64 rounding)."""
    assert (a.noise.n_samples, a.noise.steps, a.stats.n_frames) == (b.noise.n_samples, b.noise.steps, b.stats.n_frames)
    np.testing.assert_allclose(a.noise.cov, b.noise.cov, rtol=1e-9, atol=1e-12)
    assert a.noise.shrinkage == pytest.approx(b.noise.shrinkage, rel=1e-9, abs=1e-12)
    for k in ("dofs", "lo", "hi", "speed"):
        np.testing.assert_allclose(getattr(a.stats, k), getattr(b.stats, k), rtol=1e-12, atol=0)


def test_stats_recomputes_a_folder_models_statistics_from_its_train_files(folder: Path, trained: Path,
                                                                           tmp_path: Path) -> None:
    """``python -m trajopt_nlp.stats`` on a model trained on a folder (BVH files with no HDM05 names) finds
    its clips through ``info["train_files"]`` and reproduces the statistics training stored; after the
    folder moved, ``--data`` finds each file by its path inside it."""
    import shutil

    from trajopt_nlp.checkpoint import save_checkpoint
    from trajopt_nlp.stats import main as stats_main

    ck = load_checkpoint(trained)
    assert stats_main([str(trained), "--out", str(tmp_path / "again.pt")]) == 0
    _same_statistics(load_checkpoint(tmp_path / "again.pt"), ck)

    # the data folder moved: the stored paths point nowhere, the copy holds the same files
    moved = tmp_path / "elsewhere" / "mocap"
    shutil.copytree(folder, moved)
    old_root = str(folder.resolve())
    info = dict(ck.info, train_files=[f.replace(old_root, "/nonexistent/old/mocap") for f in ck.info["train_files"]])
    stale = save_checkpoint(tmp_path / "stale.pt", ck.model, ck.skeleton, info)  # no statistics
    with pytest.raises(SystemExit, match=r"3 of the checkpoint's 3 training files are missing.*pass --data"):
        stats_main([str(stale), "--out", str(tmp_path / "never.pt")])
    assert stats_main([str(stale), "--out", str(tmp_path / "moved.pt"), "--data", str(moved)]) == 0
    _same_statistics(load_checkpoint(tmp_path / "moved.pt"), ck)
    # a folder that lacks one of them is refused, naming the file
    (moved / "train" / "sub" / "d.bvh").unlink()
    with pytest.raises(SystemExit, match=r"1 of the checkpoint's 3 training files are missing \(nor below .*d\.bvh"):
        stats_main([str(stale), "--out", str(tmp_path / "never.pt"), "--data", str(moved)])
    assert not (tmp_path / "never.pt").exists()
