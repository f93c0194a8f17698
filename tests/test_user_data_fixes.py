"""Regressions of a new user's QA run on their own BVH mocap (prompts' QA report, items 1-10).

The motion is a train-actor HDM05 clip (bd, never the test actors) written as BVH with
:func:`write_bvh` under other conventions: another up axis, another Euler order, custom joint names
with a frame map, another length unit. The models are random-weight GRUs saved with
:func:`save_checkpoint` (no training), on the skeleton the files are read with. Oracles: the ASF
skeleton's own bone lengths (arm), the state arrays themselves (same or not), and what each file's
reader gives.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _data import require_data

from trajopt_nlp.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trajopt_nlp.cli import main
from trajopt_nlp.data import Motion, Skeleton, load_motion
from trajopt_nlp.data.bvh import write_bvh
from trajopt_nlp.dataset import TopologyError, check_topology, load_resampled, reader_options, sliding_windows
from trajopt_nlp.kinematics import FRAME_SCHEMES
from trajopt_nlp.model import GRUConfig, MotionGRU
from trajopt_nlp.predictor import Predictor
from trajopt_nlp.training import mean_skeleton

pytestmark = pytest.mark.data

FPS = 24.0
N_OBS = 24


@pytest.fixture(scope="module")
def clip() -> Motion:
    amc = require_data("hdm05/bd/HDM_bd_grabHighR_001_120.amc")
    return load_motion(amc).resample(30)  # 2.1 s


@pytest.fixture(scope="module")
def files(clip: Motion, tmp_path_factory) -> dict[str, Path]:
    """The clip as BVH: HDM05 names Y-up and Z-up, another Euler order, custom names (+ TOML map), feet."""
    d = tmp_path_factory.mktemp("own")
    names = {b.name: f"j{i:02d}" for i, b in enumerate(clip.skeleton.bones)}
    lines = ["[frames]"]
    for sem, (kind, bone) in FRAME_SCHEMES["asf"].items():
        ref = f'"{names[bone]}"' if kind == "bone" else (f'{{ tip = "{names[bone]}" }}' if kind == "tip"
                                                         else f'{{ joint = "{bone}" }}')
        lines.append(f"{sem} = {ref}")
    (d / "custom.frames.toml").write_text("\n".join(lines) + "\n")
    return {
        "y": write_bvh(d / "yup.bvh", clip, up="y"),
        "z": write_bvh(d / "zup.bvh", clip, up="z"),
        "xyz": write_bvh(d / "xyz.bvh", clip, up="y", rotation_order="XYZ"),
        "custom": write_bvh(d / "custom.bvh", clip, names=names, root_name="pelvis"),
        "map": d / "custom.frames.toml",
        "feet": write_bvh(d / "feet.bvh", clip, units=0.3048),
        "mixamo": write_bvh(d / "mixamo.bvh", clip, names={b.name: f"mixamorig:{b.name}" for b in clip.skeleton.bones}),
    }


def tiny_checkpoint(motion: Motion, path: Path) -> Path:
    """A random-weight GRU (H=8, 24 observed frames at 24 Hz) on ``motion``'s skeleton (frame map kept)."""
    m = motion.resample(FPS)
    flat = m.states
    cfg = GRUConfig(m.skeleton.layout().dim, 8, 1, fps=FPS, observed_frames=N_OBS, predicted_frames=24)
    model = MotionGRU(cfg, flat.mean(axis=0), np.maximum(flat.std(axis=0), 1e-2), m.skeleton.layout().angular_mask())
    return save_checkpoint(path, model, m.skeleton, {"note": "random weights"})


# ----------------------------------------------------------------------------- 1. up axis, 5. Euler order
def test_hdm05_actors_share_their_rest_frames() -> None:
    """The five HDM05 ASF files have the same bone axes (agree to 1e-15), so the rest-frame check keeps
    every HDM05 model working; the shipped model accepts each actor's skeleton."""
    from trajopt_nlp.data.asf_amc import read_asf

    sks = [read_asf(require_data(f"hdm05/{a}/HDM_{a}.asf")).skeleton for a in ("bd", "bk", "dg", "mm", "tr")]
    for s in sks[1:]:
        assert sks[0].topology_difference(s) is None
        assert max(np.abs(a.axis - b.axis).max() for a, b in zip(sks[0].bones, s.bones, strict=True)) < 1e-12
    ck = load_checkpoint()
    for s in sks:
        ck.check_skeleton(s)


def test_another_up_axis_is_refused_not_mixed(files: dict[str, Path], tmp_path: Path) -> None:
    """The same motion written Y-up and Z-up has the same names, DOF and offsets but other states (the
    exp-maps live in the file's axes); each check used to accept the mix silently."""
    my, mz = load_motion(files["y"]), load_motion(files["z"])
    assert my.skeleton.layout() == mz.skeleton.layout()
    assert np.abs(my.states[:, 6:] - mz.states[:, 6:]).max() > 0.5  # not the same states
    for b in my.skeleton.bones:  # offsets agree: only the rest frames differ
        np.testing.assert_allclose(b.offset, mz.skeleton.bone(b.name).offset, atol=1e-9)
    diff = my.skeleton.topology_difference(mz.skeleton)
    assert diff is not None and "other rest frames" in diff and "up axis" in diff and "--up" in diff
    assert "and " in diff and "more" in diff  # every bone differs: the list is capped
    assert not my.skeleton.same_structure(mz.skeleton)
    with pytest.raises(TopologyError, match="zup.bvh has another skeleton topology.*rest frames"):
        check_topology([my, mz])
    with pytest.raises(ValueError, match="differ in structure.*rest frames"):
        mean_skeleton([my.skeleton, mz.skeleton], "mean")
    ck = load_checkpoint(tiny_checkpoint(my, tmp_path / "y.pt"))
    ck.check_skeleton(my.skeleton)
    with pytest.raises(CheckpointError, match="rest frames"):
        ck.check_skeleton(mz.skeleton)
    with pytest.raises(CheckpointError, match="rest frames"):
        Predictor(ck).predict(mz.resample(FPS).states[:N_OBS], skeleton=mz.skeleton)
    # a bone axis within the tolerance (print rounding) is the same rest frame, one beyond it is not
    tilt = replace(my.skeleton.bones[3], axis=my.skeleton.bones[3].axis @ _rot_x(1e-8))
    near = Skeleton("near", tuple(tilt if b.name == tilt.name else b for b in my.skeleton.bones))
    assert my.skeleton.topology_difference(near) is None
    far = Skeleton("far", tuple(replace(tilt, axis=my.skeleton.bones[3].axis @ _rot_x(1e-3)) if b.name == tilt.name
                                else b for b in my.skeleton.bones))
    assert tilt.name in my.skeleton.topology_difference(far)


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_another_euler_order_of_3dof_bones_is_the_same_skeleton(files: dict[str, Path], tmp_path: Path) -> None:
    """3-DOF bones are exp-maps: ZXY and XYZ channels give the same states, and are no longer refused;
    the order of a 1- or 2-DOF bone's angles still matters."""
    zxy, xyz = load_motion(files["y"]), load_motion(files["xyz"])
    b = next(b for b in zxy.skeleton.bones if len(b.dofs) == 3)
    assert b.dofs != xyz.skeleton.bone(b.name).dofs  # the files really differ in order
    np.testing.assert_allclose(xyz.states, zxy.states, atol=1e-6)
    assert zxy.skeleton.topology_difference(xyz.skeleton) is None
    check_topology([zxy, xyz])
    ck = load_checkpoint(tiny_checkpoint(zxy, tmp_path / "zxy.pt"))
    ck.check_skeleton(xyz.skeleton)
    p = Predictor(ck).predict(xyz.resample(FPS).states[:N_OBS], skeleton=xyz.skeleton, horizon_s=0.25)
    assert np.all(np.isfinite(p.states))
    two = replace(b, dofs=("x", "z"))
    assert Skeleton("a", (two,)).topology_difference(Skeleton("b", (replace(two, dofs=("z", "x")),))) \
        == f"other DOF: {b.name} (zx, expected xz)"


# ----------------------------------------------------------------------------- 2. frame map, 9., 10.
@pytest.fixture(scope="module")
def custom_model(files: dict[str, Path], tmp_path_factory) -> Path:
    """A checkpoint whose skeleton carries the frame map (as ``train --frame-map`` saves it)."""
    m = load_motion(files["custom"], frame_map=files["map"])
    assert m.skeleton.frame_map is not None
    return tiny_checkpoint(m, tmp_path_factory.mktemp("ck") / "custom.pt")


def test_predict_with_a_frame_map_model_needs_no_map(files, custom_model: Path, tmp_path: Path, capsys) -> None:
    """``predict FILE --model M`` (M trained with --frame-map, FILE without it): was KeyError 'right_wrist'
    (default goal from the truth) and 'no semantic frame' in the plot."""
    out = tmp_path / "c.png"
    rc = main(["predict", str(files["custom"]), "--model", str(custom_model), "--out", str(out),
               "--json", str(tmp_path / "c.json"), "--horizon", "0.5"])
    text = capsys.readouterr()
    assert rc in (0, 1), text.err
    assert out.stat().st_size > 0 and "right_wrist" in text.out
    rc = main(["predict", str(files["custom"]), "--model", str(custom_model), "--out", str(tmp_path / "d.png"),
               "--start", "2.0", "--horizon", "0.5", "--gif", str(tmp_path / "d.gif")])  # no truth: default goal
    assert rc in (0, 1), capsys.readouterr().err
    assert (tmp_path / "d.gif").stat().st_size > 0
    pred = Predictor.load(custom_model)
    raw = load_motion(files["custom"]).skeleton
    adopted = pred.model_skeleton(raw)
    assert raw.frame_map is None and adopted.frame_map == pred.skeleton.frame_map
    assert pred.model_skeleton(raw) is adopted
    assert "right_wrist" in pred.key_joint_positions(raw, load_motion(files["custom"]).states[:2])


def test_few_observed_frames_warn(files, custom_model: Path, tmp_path: Path, capsys, caplog) -> None:
    """Starting 0.5 s in observes 12 of the model's 24 frames: a warning (log, CLI, JSON), none at 1 s."""
    rc = main(["predict", str(files["custom"]), "--model", str(custom_model), "--out", str(tmp_path / "a.png"),
               "--start", "0.5", "--no-goal", "--json", str(tmp_path / "a.json")])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "warning: only 12 observed frames (0.50 s) where the model was trained on 24" in text.err
    assert "only 12 observed frames" in caplog.text
    import json

    assert json.loads((tmp_path / "a.json").read_text())["warnings"]
    assert "0.00-0.46 s (12 frames at the model's 24 Hz, resampled from the file's 30 Hz)" in text.out
    caplog.clear()
    assert main(["predict", str(files["custom"]), "--model", str(custom_model), "--out", str(tmp_path / "b.png"),
                 "--no-goal"]) == 0
    assert "warning" not in capsys.readouterr().err and "observed frames" not in caplog.text


@pytest.mark.parametrize(("args", "message"), [
    (["--horizon", "0"], "--horizon 0 s: predict at least one frame"),
    (["--horizon", "-1"], "--horizon -1 s: predict at least one frame"),
    (["--start", "0"], "--start 0 s is outside the clip: the prediction starts after at least 2 observed frames"),
    (["--start", "9"], "at most at the clip's end (2.12 s)"),
])
def test_predict_argument_messages(files, custom_model: Path, tmp_path: Path, capsys, args, message) -> None:
    rc = main(["predict", str(files["custom"]), "--model", str(custom_model), "--out", str(tmp_path / "x.png"),
               *args])
    assert rc == 2 and message in capsys.readouterr().err


def test_other_skeleton_messages(files, custom_model: Path, tmp_path: Path, capsys) -> None:
    """The shipped (HDM05) model on a BVH of other names: a short list and what to do; a namespace prefix
    alone (Mixamo) is named; a folder is a folder."""
    rc = main(["predict", str(files["custom"]), "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "and 24 more" in err and "trajopt-nlp train --data DIR --train-files" in err
    assert len(err) < 1200, err
    hdm = tiny_checkpoint(load_motion(files["y"]), tmp_path / "hdm.pt")
    rc = main(["predict", str(files["mixamo"]), "--model", str(hdm), "--out", str(tmp_path / "y.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "namespace prefix" in err and "'mixamorig:lhipjoint'" in err
    rc = main(["predict", str(files["custom"].parent), "--out", str(tmp_path / "z.png")])
    assert rc == 2 and "is a directory" in capsys.readouterr().err


# ----------------------------------------------------------------------------- 4. --units / --up, 8.
def test_units_and_up_from_the_cli(files, custom_model: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    """A file in feet cannot be read by 'auto' (the message names --units); --units makes predict, show
    and evaluate read it; train passes --units/--up into its TrainConfig."""
    hdm = tiny_checkpoint(load_motion(files["y"]), tmp_path / "hdm.pt")
    base = ["predict", str(files["feet"]), "--model", str(hdm), "--out", str(tmp_path / "f.png"), "--no-goal"]
    assert main(base) == 2 and "--units" in capsys.readouterr().err
    assert main([*base, "--units", "0.3048"]) == 0, capsys.readouterr().err
    assert main(["show", str(files["z"]), "--out", str(tmp_path / "s.png"), "--up", "y"]) == 0  # forced, wrongly
    ev = ["evaluate", "--data", str(files["feet"].parent), "--test-files", "feet.bvh", "--model", str(hdm),
          "--json", str(tmp_path / "e.json")]
    assert main(ev) == 2 and "--units" in capsys.readouterr().err
    assert main([*ev, "--units", "0.3048"]) == 0, capsys.readouterr().err
    # reader_options is what evaluate wraps its loading in: same states as the explicit units
    from trajopt_nlp.dataset import ClipInfo

    with reader_options(units=0.3048, up="y"):
        got = load_resampled([ClipInfo(files["feet"])], FPS)[0]
    np.testing.assert_allclose(got.states, load_resampled([ClipInfo(files["y"])], FPS)[0].states, atol=1e-6)
    from trajopt_nlp import training

    seen = {}
    monkeypatch.setattr(training, "train", lambda cfg, out, overwrite, progress: seen.update(cfg=cfg) or
                        {"best_val": 0.0, "best_iter": 0, "stop_reason": "test", "minutes": 0.0})
    assert main(["train", "--data", str(tmp_path), "--train-files", "*.bvh", "--out", str(tmp_path / "t.pt"),
                 "--units", "cm", "--up", "z"]) == 0
    assert (seen["cfg"].units, seen["cfg"].up) == ("cm", "z")


def test_predict_bvh_export_reads_back_on_the_model_of_a_z_up_file(files, tmp_path: Path, capsys, caplog) -> None:
    """``predict FILE.bvh --bvh OUT.bvh`` writes in FILE's unit, up axis and root name: the model that read FILE
    reads OUT (it compares rest frames, and Y-up and Z-up exports differ there: OUT in cm Y-up was refused). And
    forcing the other up axis on a clear file is warned about (the person would lie on the floor)."""
    import logging

    from trajopt_nlp.data.bvh import export_convention, parse_bvh

    zmodel = tiny_checkpoint(load_motion(files["z"]), tmp_path / "z.pt")
    out = tmp_path / "pred.bvh"
    assert main(["predict", str(files["z"]), "--model", str(zmodel), "--json", str(tmp_path / "p.json"),
                 "--bvh", str(out), "--horizon", "0.5"]) in (0, 1), capsys.readouterr().err
    assert "Z up like the input" in capsys.readouterr().out
    sk = load_motion(files["z"]).skeleton
    style = export_convention(out, sk.bone_names)
    assert style["up"] == "z" and style["root_name"] == parse_bvh(files["z"]).joints[0].name
    assert main(["predict", str(out), "--model", str(zmodel), "--json", str(tmp_path / "q.json"),
                 "--horizon", "0.5"]) in (0, 1), capsys.readouterr().err
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.bvh"):
        load_motion(files["z"], up="y")
        assert caplog.text.count("the person will lie on the floor") == 1
        assert export_convention(files["z"], sk.bone_names, up="y")["up"] == "y"  # predict --bvh: not warned again
    assert caplog.text.count("the person will lie on the floor") == 1


def test_train_refuses_an_existing_checkpoint_in_one_line(tmp_path: Path, capsys) -> None:
    out = tmp_path / "old.pt"
    out.write_bytes(b"x")
    rc = main(["train", "--data", str(tmp_path), "--train-files", "*.bvh", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "exists; pass --overwrite" in err and "Traceback" not in err


def test_short_training_clips_are_named() -> None:
    sk = Skeleton("s", ())
    motions = [Motion(sk, 24.0, np.zeros((30, 6)), "/d/a.bvh"), Motion(sk, 24.0, np.zeros((10, 6)), "/d/b.bvh#phase0")]
    with pytest.raises(ValueError, match=r"2 of 2 clips are shorter than 2.00 s \(48 frames at 24 Hz.*a.bvh 1.25 s, "
                                         r"b.bvh 0.42 s"):
        sliding_windows(motions, 48)


# ----------------------------------------------------------------------------- 7. plausible goals
def test_arm_from_semantic_frames_and_unreachable_goals(files, custom_model: Path, clip: Motion, caplog) -> None:
    """The arm of any skeleton is shoulder-elbow-wrist of its frames (was: ASF bone names, else 0.6 m):
    for the renamed skeleton it is the ASF humerus + radius. A goal 50 m away is flagged before solving
    and solved for at the plausible distance, so the body does not walk tens of metres."""
    pred = Predictor.load(custom_model)
    sk = clip.skeleton
    arm = sk.bone("rhumerus").length + sk.bone("rradius").length
    raw = load_motion(files["custom"]).skeleton
    assert pred.arm_length(raw, "right") == pytest.approx(arm, abs=1e-6)
    assert pred.arm_length(raw, "left") == pytest.approx(sk.bone("lhumerus").length + sk.bone("lradius").length,
                                                         abs=1e-6)
    assert pred.plausible_reach(raw, 1.0, "right") == pytest.approx(2 * arm + 2.0, abs=1e-6)
    m = load_motion(files["custom"]).resample(FPS)
    obs = m.states[:N_OBS]
    gru = pred.predict(obs, skeleton=m.skeleton, horizon_s=0.5)
    goal = gru.key_joints["right_wrist"][-1] + np.array([50.0, 0.0, 0.0])
    p = pred.predict(obs, goal=goal, skeleton=m.skeleton, horizon_s=0.5)
    assert p.status == "goal_unreachable" and "plausible" in p.message
    check = p.extra["goal_check"]
    hand = np.asarray(check["hand_m"])
    solved = np.asarray(check["solved_goal"])
    assert np.linalg.norm(solved - hand) == pytest.approx(pred.plausible_reach(raw, 0.5, "right"), rel=1e-9)
    assert np.linalg.norm(np.cross(solved - hand, goal - hand)) < 1e-6  # toward the goal
    assert p.goal_error == pytest.approx(np.linalg.norm(p.key_joints["right_wrist"][-1] - goal), rel=1e-9)
    travel = np.linalg.norm(p.states[:, :3] - obs[-1, :3], axis=1).max()
    assert travel < 2 * check["plausible_m"], travel


# ----------------------------------------------------------------------------- 11. limb colours
def test_limb_groups_come_from_the_semantic_frames(files, clip: Motion) -> None:
    """Custom names with a frame map were all 'trunk' (grey): the groups follow the frames, and agree
    with the ASF names' groups on every limb bone below the shoulder and the thigh."""
    from trajopt_nlp.plotting import bone_groups

    asf = bone_groups(clip.skeleton)
    mapped = load_motion(files["custom"], frame_map=files["map"]).skeleton
    names = {b.name: f"j{i:02d}" for i, b in enumerate(clip.skeleton.bones)}
    got = bone_groups(mapped)
    limb = ("humerus", "radius", "wrist", "hand", "fingers", "thumb", "femur", "tibia", "foot", "toes")
    checked = [b for b in asf if b[1:] in limb]
    assert len(checked) == 20
    for b in checked:
        assert got[names[b]] == asf[b], b
    assert set(got.values()) == {"right arm", "left arm", "right leg", "left leg", "trunk"}
