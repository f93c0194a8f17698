"""humoro / MoGaze trajectory files (``*_human_data.hdf5`` on humoro's human URDF).

No MoGaze recording ships with the data, so the files here are written as humoro writes them
(``Trajectory.storeTrajHDF5``: dataset ``data``, attributes ``description``, ``keys_fixed``, ``values_fixed``)
with joint angles drawn at random, on MoGaze's own ``human.urdf``. The oracle is Pinocchio's forward
kinematics of that URDF itself, set joint by joint from the file, as humoro's player sets it.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import h5py
import numpy as np
import pinocchio as pin
import pytest
from _data import require_data

import trajopt_nlp as tn
from trajopt_nlp.data import MotionFileError
from trajopt_nlp.kinematics import KEY_FRAMES, kinematic_model

#: Bone lengths (m) of one MoGaze participant (keys_fixed / values_fixed; the numbers as published with the
#: GazeMotion preprocessing of MoGaze): Z up, left +x, forward -y.
LENGTHS = {"pelvisTransZ": 0.074, "torsoTransZ": 0.201, "neckTransZ": 0.234, "headTransY": -0.018,
           "headTransZ": 0.140, "linnerShoulderTransX": 0.036, "linnerShoulderTransZ": 0.183,
           "lShoulderTransX": 0.153, "lElbowTransX": 0.243, "lWristTransX": 0.267, "lWristTransY": -0.002,
           "rinnerShoulderTransX": -0.036, "rinnerShoulderTransZ": 0.183, "rShoulderTransX": -0.153,
           "rElbowTransX": -0.243, "rWristTransX": -0.267, "rWristTransY": -0.002, "lHipTransX": 0.090,
           "lKneeTransZ": -0.383, "lAnkleTransZ": -0.354, "lToeTransY": -0.135, "lToeTransZ": -0.059,
           "rHipTransX": -0.090, "rKneeTransZ": -0.383, "rAnkleTransZ": -0.354, "rToeTransY": -0.135,
           "rToeTransZ": -0.059}
#: The URDF joint at each key frame (the ``urdf_mogaze`` convention: the chain's last rotation).
URDF_FRAMES = {"base": "baseRotZ", "right_wrist": "rWristRotZ", "left_wrist": "lWristRotZ",
               "right_elbow": "rElbowRotZ", "left_elbow": "lElbowRotZ", "right_knee": "rKneeRotZ",
               "left_knee": "lKneeRotZ", "right_ankle": "rAnkleRotZ", "left_ankle": "lAnkleRotZ"}


@pytest.fixture(scope="module")
def urdf() -> Path:
    return require_data("mogaze/human.urdf")


def write_trajectory(path: Path, urdf: Path, n: int = 240, seed: int = 0, drop: tuple[str, ...] = (),
                     amplitude: float = 0.4, lengths: dict | None = None) -> tuple[np.ndarray, list[str], dict]:
    """A humoro trajectory at 120 Hz: the base walking forward (-y) at 0.3 m/s, every rotation a random sine (minus
    ``drop``), the bone lengths fixed; written as humoro's ``storeTrajHDF5`` writes it."""
    model = pin.buildModelFromUrdf(str(urdf))
    rng = np.random.default_rng(seed)
    rot = [model.names[j] for j in range(1, model.njoints) if "Rot" in model.names[j] and model.names[j] not in drop]
    desc = ["baseTransX", "baseTransY", "baseTransZ", *rot]
    t = np.arange(n) / 120.0
    data = np.zeros((n, len(desc)))
    data[:, 0], data[:, 1], data[:, 2] = 0.1 * np.sin(t), -0.3 * t, 0.85
    for i in range(3, len(desc)):
        data[:, i] = amplitude * rng.uniform(0.2, 1) * np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * t
                                                              + rng.uniform(0, 2 * np.pi))
    fixed = dict(LENGTHS if lengths is None else lengths)
    with h5py.File(path, "w") as f:
        d = f.create_dataset("data", data=data)
        d.attrs["description"] = desc
        d.attrs["startframe"] = 0
        d.attrs["keys_fixed"] = list(fixed)
        d.attrs["values_fixed"] = list(fixed.values())
    return data, desc, fixed


def urdf_positions(urdf: Path, data: np.ndarray, desc: list[str], fixed: dict) -> dict[str, np.ndarray]:
    """Pinocchio FK of the URDF itself, each joint set by name (fixed values, then the frame's columns)."""
    model = pin.buildModelFromUrdf(str(urdf))
    d = model.createData()
    out = {f: np.zeros((len(data), 3)) for f in URDF_FRAMES}
    for i, row in enumerate(data):
        q = np.zeros(model.nq)
        for name, v in [*fixed.items(), *zip(desc, row, strict=True)]:
            q[model.idx_qs[model.getJointId(name)]] = v
        pin.forwardKinematics(model, d, q)
        for f, joint in URDF_FRAMES.items():
            out[f][i] = d.oMi[model.getJointId(joint)].translation
    return out


@pytest.mark.data
def test_a_humoro_trajectory_has_the_forward_kinematics_of_its_urdf(urdf: Path, tmp_path: Path, caplog) -> None:
    """Loaded by ``load_motion`` (the URDF found beside the file), every key frame is where Pinocchio puts the
    URDF's joint, at every frame; a rotation the file leaves out stays at zero (the URDF's rest); the rate is
    MoGaze's 120 Hz, said, unless given; the frames resolve by name (``rWrist`` starts at the wrist)."""
    shutil.copy(urdf, tmp_path / "human.urdf")
    f = tmp_path / "p1_1_human_data.hdf5"
    data, desc, fixed = write_trajectory(f, urdf, drop=("lToeRotY",))
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.humoro"):
        m = tn.load_motion(f)
    assert "carry no frame rate: read at 120 Hz" in caplog.text and m.fps == 120.0 and m.states.shape[0] == len(data)
    assert tn.load_motion(f, fps=100).fps == 100.0
    km = kinematic_model(m.skeleton)
    assert all(km.has_frame(k) for k in KEY_FRAMES) and not km.has_frame("right_hand")
    pos = km.frame_positions(m.states, list(URDF_FRAMES))
    want = urdf_positions(urdf, data, desc, fixed)
    for i, frame in enumerate(URDF_FRAMES):
        np.testing.assert_allclose(pos[:, i], want[frame], atol=1e-9, err_msg=frame)
    assert m.skeleton.bone("lElbow").parent == "lShoulder" and m.skeleton.bone("pelvis").parent is None
    np.testing.assert_allclose(m.skeleton.bone("lElbow").offset, [0.243, 0, 0])
    np.testing.assert_allclose(m.skeleton.bone("lShoulder").end_offset, [0.243, 0, 0])  # its one child's joint


@pytest.mark.data
def test_bad_humoro_files_get_clear_errors(urdf: Path, tmp_path: Path) -> None:
    """No URDF found, another HDF5 of a MoGaze recording, shapes that disagree, NaN, a bone length that
    changes, a file that is not HDF5, and a URDF of another body: each a clear error naming the file."""
    f = tmp_path / "p1_1_human_data.hdf5"
    write_trajectory(f, urdf, n=30)
    with pytest.raises(FileNotFoundError, match="needs its human URDF"):
        tn.load_motion(f)
    m = tn.load_motion(f, urdf=urdf, fps=120)  # or given
    assert len(m) == 30
    objects = tmp_path / "p1_1_object_data.hdf5"
    with h5py.File(objects, "w") as h:
        h.create_group("bodies").create_dataset("cup_red", data=np.zeros((3, 7)))
    with pytest.raises(MotionFileError, match="no dataset 'data'.*_human_data.hdf5"):
        tn.load_motion(objects, urdf=urdf)
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as h:
        d = h.create_dataset("data", data=np.zeros((5, 4)))
        d.attrs["description"] = ["baseTransX", "baseTransY", "baseTransZ"]
    with pytest.raises(MotionFileError, match=r"'data' is \(5, 4\) for 3 named columns"):
        tn.load_motion(bad, urdf=urdf)
    data, desc, fixed = write_trajectory(bad, urdf, n=10)
    with h5py.File(bad, "a") as h:
        h["data"][3, 5] = np.nan
    with pytest.raises(MotionFileError, match="NaN"):
        tn.load_motion(bad, urdf=urdf)
    with h5py.File(bad, "w") as h:  # a bone length given per frame, changing by 5 cm
        cols = np.concatenate([data, np.linspace(-0.383, -0.433, 10)[:, None]], axis=1)
        d = h.create_dataset("data", data=cols)
        d.attrs["description"] = [*desc, "lKneeTransZ"]
        others = {k: v for k, v in fixed.items() if k != "lKneeTransZ"}
        d.attrs["keys_fixed"], d.attrs["values_fixed"] = list(others), list(others.values())
    with pytest.raises(MotionFileError, match="bone-length joint 'lKneeTransZ' varies by 0.050 m"):
        tn.load_motion(bad, urdf=urdf, fps=120)
    with h5py.File(bad, "w") as h:  # no bone lengths at all (humoro writes no keys_fixed then): a collapsed body
        d = h.create_dataset("data", data=data)
        d.attrs["description"] = desc
    with pytest.raises(MotionFileError, match="no bone length for segment 'lHip'"):
        tn.load_motion(bad, urdf=urdf, fps=120)
    with h5py.File(bad, "w") as h:  # one joint named twice
        d = h.create_dataset("data", data=np.concatenate([data, data[:, 5:6]], axis=1))
        d.attrs["description"] = [*desc, desc[5]]
    with pytest.raises(MotionFileError, match=f"columns named twice in 'description': \\['{desc[5]}'\\]"):
        tn.load_motion(bad, urdf=urdf, fps=120)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not an hdf5 file at all" * 10)
    with pytest.raises(MotionFileError, match="not a readable HDF5 file"):
        tn.load_motion(junk, urdf=urdf)
    from trajopt_nlp.kinematics.pinocchio_model import example_robot_data_path

    with pytest.raises(MotionFileError, match="is not a humoro body joint"):
        tn.load_motion(f, urdf=example_robot_data_path("human_description/robots/human.urdf"), fps=120)


@pytest.mark.data
def test_a_model_trains_evaluates_and_predicts_on_humoro_files(urdf: Path, tmp_path: Path, capsys) -> None:
    """The own-data pipeline on a folder of humoro files with the URDF elsewhere (``--urdf``, kept in the
    checkpoint's config): ``show``, ``train``, ``evaluate`` and a goal-conditioned ``predict`` that reaches."""
    import json

    from trajopt_nlp.cli import main
    from trajopt_nlp.predictor import Predictor

    data = tmp_path / "mogaze"
    (data / "train").mkdir(parents=True)
    (data / "test").mkdir()
    for k in range(3):
        write_trajectory(data / "train" / f"p{k + 1}_1_human_data.hdf5", urdf, n=600, seed=k, amplitude=0.3)
    write_trajectory(data / "test" / "p9_1_human_data.hdf5", urdf, n=600, seed=9, amplitude=0.3)
    common = ["--urdf", str(urdf), "--file-fps", "120"]
    assert main(["show", str(data / "test" / "p9_1_human_data.hdf5"), "--out", str(tmp_path / "s.png"), *common]) == 0
    assert "right_wrist [" in capsys.readouterr().out
    model = tmp_path / "m.pt"
    assert main(["train", "--data", str(data), "--train-files", "train/*_human_data.hdf5", "--out", str(model),
                 "--hidden-size", "16", "--max-minutes", "0.1", "--no-progress", *common]) == 0
    # evaluate and predict read the test files on the URDF the model was trained with (not given again)
    assert main(["evaluate", "--set", "all", "--data", str(data), "--test-files", "test/*.hdf5", "--model",
                 str(model), "--json", str(tmp_path / "all.json"), "--file-fps", "120"]) == 0
    assert json.loads((tmp_path / "all.json").read_text())["n_windows"] >= 5
    pred = Predictor.load(model)
    m = tn.load_motion(data / "test" / "p9_1_human_data.hdf5", urdf=urdf, fps=120)
    obs = m.resample(pred.fps).window(0, pred.model.cfg.observed_frames)
    goal = pred.predict(obs).key_joints["right_wrist"][-1] + [0.1, 0.05, 0.05]
    res = pred.predict(obs, goal=goal)
    assert res.status == "solved" and res.goal_error < 0.01
    out = tmp_path / "p.json"
    assert main(["predict", str(data / "test" / "p9_1_human_data.hdf5"), "--model", str(model), "--goal",
                 *map(str, goal), "--json", str(out), "--out", str(tmp_path / "p.png"), "--file-fps", "120"]) == 0
    got = json.loads(out.read_text())
    assert got["status"] == "solved" and got["goal_error_m"] < 0.01
