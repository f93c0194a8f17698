"""BVH as exported in the wild, and semantic frames from common naming conventions.

The source motion is a real HDM05 clip (ASF/AMC, 120 Hz) decimated to 30 Hz and written with
:func:`write_bvh` under the joint names of each convention, with 3 and with 6 channels per joint.
The oracle is the ASF motion itself: its semantic frames (the ``asf`` convention, read by the ASF
loader, which shares no code with the BVH reader) must be where every FK (numpy, torch, Pinocchio)
puts the renamed skeleton's frames.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from _data import require_data

from trajopt_nlp.cli import build_parser, main
from trajopt_nlp.data import Motion, MotionFileError, Skeleton, load_motion
from trajopt_nlp.data.bvh import UP_AXES, parse_bvh, read_bvh, write_bvh
from trajopt_nlp.kinematics import KEY_FRAMES, KinematicModel, MissingFrameError, load_frame_map, resolve_frames
from trajopt_nlp.kinematics.frames import FRAME_SCHEMES, SEMANTIC_NAMES, canonical_name
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions, skeleton_fk
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK

TOL = 1e-6  # m


@pytest.fixture(scope="module")
def clip120() -> Motion:
    amc = sorted(require_data("hdm05/bd").glob("HDM_bd_grabHighR_*_120.amc"))[0]
    return load_motion(amc)


@pytest.fixture(scope="module")
def clip(clip120: Motion) -> Motion:
    return clip120.resample(30)  # integer decimation: original frames


# ---------------------------------------------------------------- naming conventions of the ASF bones
_SIDE = {"l": ("Left", "L"), "r": ("Right", "R")}
_LIMB = ("hipjoint", "femur", "tibia", "foot", "toes", "clavicle", "humerus", "radius", "wrist", "hand",
         "fingers", "thumb")
_SPINE = ("lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head")


def _names(limb, spine: tuple[str, ...], prefix: str = "") -> dict[str, str]:
    out = {}
    for s, (side, letter) in _SIDE.items():
        for bone, fmt in zip(_LIMB, limb, strict=True):
            out[s + bone] = prefix + fmt.format(side=side, s=letter)
    out.update({b: prefix + n for b, n in zip(_SPINE, spine, strict=True)})
    return out


_HUMANIK = ("{side}HipJoint", "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase", "{side}Shoulder",
            "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}HandPalm", "{side}HandMiddle1", "{side}HandThumb1")
_HUMANIK_SPINE = ("Spine", "Spine1", "Spine2", "Neck", "Neck1", "Head")
CONVENTIONS = {
    # name: (bone names, root name, expected scheme)
    "cmu_hahne": (_names(("{s}HipJoint", "{side}UpLeg", "{side}Leg", "{side}Foot", "{side}ToeBase",
                          "{side}Shoulder", "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}FingerBase",
                          "{side}HandIndex1", "{s}Thumb"),
                         ("LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head")), "Hips", "bvh_cmu"),
    "motionbuilder": (_names(_HUMANIK, _HUMANIK_SPINE), "Hips", "bvh_humanik"),
    "mixamo": (_names(_HUMANIK, _HUMANIK_SPINE, "mixamorig:"), "mixamorig:Hips", "bvh_humanik"),
    "unity": (_names(("HipJoint_{s}", "UpperLeg_{s}", "LowerLeg_{s}", "Foot_{s}", "Toes_{s}", "Shoulder_{s}",
                      "UpperArm_{s}", "LowerArm_{s}", "Hand_{s}", "Palm_{s}", "Fingers_{s}", "Thumb_{s}"),
                     ("Spine", "Chest", "UpperChest", "Neck", "UpperNeck", "Head")), "Hips", "unity"),
    # the conventions below are matched after a prefix all bones share, without case or separators
    "optitrack": (_names(("{s}Hip0", "{s}Thigh", "{s}Shin", "{s}Foot", "{s}Toe", "{s}Shoulder", "{s}UArm",
                          "{s}FArm", "{s}Hand", "{s}Palm", "{s}Fingers", "{s}Thumb"),
                         ("Ab", "Chest", "Chest2", "Neck", "Neck2", "Head"), "Skeleton1_"),
                  "Skeleton1_Hip", "optitrack"),
    # names with spaces, written with underscores (write_bvh warns)
    "biped": (_names(("{s} Hip", "{s} Thigh", "{s} Calf", "{s} Foot", "{s} Toe0", "{s} Clavicle", "{s} UpperArm",
                      "{s} Forearm", "{s} Hand", "{s} Palm", "{s} Finger2", "{s} Finger0"),
                     ("Spine", "Spine1", "Spine2", "Neck", "Neck1", "Head"), "Bip01 "), "Bip01", "biped"),
    "xsens": (_names(("{side}Hip0", "{side}UpperLeg", "{side}LowerLeg", "{side}Foot", "{side}Toe", "{side}Shoulder",
                      "{side}UpperArm", "{side}ForeArm", "{side}Hand", "{side}Palm", "{side}Fingers", "{side}Thumb"),
                     ("L5", "L3", "T12", "T8", "Neck", "Head")), "Pelvis", "xsens"),
    "rokoko": (_names(("{side}Hip0", "{side}Thigh", "{side}Shin", "{side}Foot", "{side}Toe", "{side}Shoulder",
                       "{side}Arm", "{side}ForeArm", "{side}Hand", "{side}Palm", "{side}Fingers", "{side}Thumb"),
                      ("Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head")), "Hips", "rokoko"),
    "kinect": (_names(("HipJoint{side}", "Hip{side}", "Knee{side}", "Ankle{side}", "Foot{side}", "Clavicle{side}",
                       "Shoulder{side}", "Elbow{side}", "Wrist{side}", "Hand{side}", "HandTip{side}", "Thumb{side}"),
                      ("SpineMid", "SpineChest", "SpineShoulder", "Neck", "Neck2", "Head")), "SpineBase", "kinect"),
    "smpl": (_names(("{s}_HipJoint", "{s}_Hip", "{s}_Knee", "{s}_Ankle", "{s}_Foot", "{s}_Collar", "{s}_Shoulder",
                     "{s}_Elbow", "{s}_Wrist", "{s}_Hand", "{s}_Fingers", "{s}_Thumb"),
                    ("Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head")), "Pelvis", "smpl"),
    "rigify": (_names(("pelvis.{s}", "thigh.{s}", "shin.{s}", "foot.{s}", "toe.{s}", "shoulder.{s}", "upper_arm.{s}",
                       "forearm.{s}", "hand.{s}", "palm.{s}", "f_middle.{s}", "thumb.{s}"),
                      ("spine.001", "spine.002", "spine.003", "spine.004", "spine.005", "head"), "DEF-"),
               "DEF-spine", "rigify"),
    "camel_case": ({b: n[0].lower() + n[1:] for b, n in _names(_HUMANIK, _HUMANIK_SPINE).items()}, "hips",
                   "bvh_humanik"),
}
#: Conventions whose hand point is another one than the ASF's (the tip of the wrist bone, or the hand bone's
#: start, not the ASF hand bone's tip): their hand frames are not compared.
OTHER_HAND = {"optitrack", "xsens", "rokoko", "kinect", "smpl", "rigify"}


def _custom(skeleton: Skeleton, tmp_path: Path) -> tuple[dict[str, str], Path]:
    """Arbitrary joint names and a TOML map of every ASF semantic frame onto them."""
    names = {b.name: f"jnt_{i:02d}" for i, b in enumerate(skeleton.bones)}
    lines = ["# frames of the custom skeleton", "[frames]"]
    for sem, (kind, bone) in FRAME_SCHEMES["asf"].items():
        if kind == "bone":
            lines.append(f'{sem} = "{names[bone]}"')
        elif kind == "tip":
            lines.append(f'{sem} = {{ tip = "{names[bone]}" }}')
        else:
            lines.append(f'{sem} = {{ joint = "{bone}" }}')
    path = tmp_path / "custom.frames.toml"
    path.write_text("\n".join(lines) + "\n")
    return names, path


def _three_fks(motion: Motion, frames: tuple[str, ...]) -> dict[str, np.ndarray]:
    km = KinematicModel.from_skeleton(motion.skeleton)
    return {
        "numpy": semantic_positions(motion.skeleton, motion.states, frames),
        "torch": TorchSkeletonFK(motion.skeleton).positions(torch.as_tensor(motion.states), frames).numpy(),
        "pinocchio": km.frame_positions(motion.states, frames),
    }


@pytest.mark.parametrize("convention", [*CONVENTIONS, "custom_toml"])
def test_conventions_six_channels_cm_30hz_match_the_asf_motion(clip: Motion, tmp_path: Path, convention: str,
                                                              caplog):
    if convention == "custom_toml":
        names, frame_map = _custom(clip.skeleton, tmp_path)
        root, scheme = "pelvis", "frame_map"
    else:
        (names, root, scheme), frame_map = CONVENTIONS[convention], None
    spaced = any(" " in n for n in names.values())  # 3ds Max Biped: written with "_", then given their spaces
    files = {ch: write_bvh(tmp_path / f"{convention}_{ch}.bvh", clip, channels=ch, units="cm", up="y",
                           names={b: n.replace(" ", "_") for b, n in names.items()}, root_name=root)
             for ch in ("rotation", "position+rotation")}
    if spaced:
        for path in files.values():
            path.write_text(re.sub(r"(?m)^(\s*JOINT) (\S+)$", lambda m: f"{m[1]} {m[2].replace('_', ' ')}",
                                   path.read_text()))
    six = files["position+rotation"].read_text()
    assert six.count("CHANNELS 6") == len(clip.skeleton.bones) + 1 and "CHANNELS 3" not in six
    assert "Frame Time: 0.03333333333" in six and f"ROOT {root}" in six
    oracle_frames = resolve_frames(clip.skeleton)
    assert oracle_frames.scheme == "asf"
    results = {}
    for ch, path in files.items():
        m = load_motion(path, frame_map=frame_map)
        assert m.fps == 30.0 and len(m) == len(clip)
        assert set(names.values()) <= set(m.skeleton.bone_names)
        res = resolve_frames(m.skeleton)
        assert res.scheme == scheme, res.tried
        assert set(KEY_FRAMES) <= set(res.frames)
        frames = tuple(f for f in res.frames if not (convention in OTHER_HAND and f.endswith("_hand")))
        expected = semantic_positions(clip.skeleton, clip.states, frames)
        for fk, got in _three_fks(m, frames).items():
            err = np.abs(got - expected).max()
            assert err < TOL, (ch, fk, err)
        results[ch] = semantic_positions(m.skeleton, m.states, frames)
    np.testing.assert_allclose(results["position+rotation"], results["rotation"], atol=TOL, rtol=0)
    if spaced:  # written back (predict --bvh): white space becomes "_", with a warning, and reads the same
        with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.bvh"):
            back = read_bvh(write_bvh(tmp_path / "back.bvh", m))
        assert "names with spaces written with underscores" in caplog.text
        assert list(back.skeleton.bone_names) == [n.replace(" ", "_") for n in m.skeleton.bone_names]
        np.testing.assert_allclose(semantic_positions(back.skeleton, back.states, frames), results["rotation"],
                                   atol=1e-4)
    # conventions without a hand tip (unity) lack exactly those frames
    missing = set(oracle_frames.frames) - set(res.frames)
    assert missing == ({"right_hand", "left_hand"} if convention in ("unity", "biped") else set())


# ---------------------------------------------------------------- position channels that vary
def _rewrite(path: Path, out: Path, edit) -> Path:
    """Copy a BVH with its frame values [N, C] changed by ``edit(values, parsed)``."""
    bvh = parse_bvh(path)
    head = re.split(r"(?m)^Frame Time:.*$", path.read_text())[0]
    values = edit(bvh.values.copy(), bvh)
    rows = "\n".join(" ".join(f"{x:.10g}" for x in row) for row in values)
    out.write_text(f"{head}Frame Time: {bvh.frame_time:.10g}\n{rows}\n")
    return out


def _position_cols(bvh, joint: str) -> list[int]:
    k = next(i for i, j in enumerate(bvh.joints) if j.name == joint)
    cols = bvh.channel_columns()[k]
    return [c for c, name in zip(cols, bvh.joints[k].channels, strict=True) if name.endswith("position")]


def test_varying_position_channels_warn_below_and_raise_above_the_tolerance(clip, tmp_path, caplog):
    names = CONVENTIONS["motionbuilder"][0]
    src = write_bvh(tmp_path / "six.bvh", clip, channels="position+rotation", units="cm", names=names)
    rng = np.random.default_rng(3)
    noise = rng.uniform(-0.3, 0.3, (len(clip), 3))  # cm: up to 0.52 cm from the offset

    def jitter(scale):
        def edit(values, bvh):
            values[:, _position_cols(bvh, "RightForeArm")] += scale * noise
            return values
        return edit

    small = _rewrite(src, tmp_path / "small.bvh", jitter(1.0))
    ref = read_bvh(src)
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.bvh"):
        m = read_bvh(small)
    dev_mm = np.linalg.norm(noise - noise.mean(axis=0), axis=1).max() * 10
    (msg,) = [r.getMessage() for r in caplog.records if "RightForeArm" in r.getMessage()]
    assert f"{dev_mm:.3g} mm" in msg and "mean" in msg
    # the mean translation is the bone's offset (cm -> m, Y up -> Z up)
    mean_file = np.asarray(ref.skeleton.bone("RightForeArm").offset) @ UP_AXES["y"] / 0.01 + noise.mean(axis=0)
    np.testing.assert_allclose(m.skeleton.bone("RightForeArm").offset, UP_AXES["y"] @ mean_file * 0.01, atol=1e-9)
    np.testing.assert_array_equal(m.states, ref.states)  # rotations untouched
    # 10x the noise: up to ~5 cm > 2 cm: an error at the joint's CHANNELS line, unless the tolerance is raised
    big = _rewrite(src, tmp_path / "big.bvh", jitter(10.0))
    with pytest.raises(MotionFileError, match="RightForeArm.*position_tolerance") as e:
        read_bvh(big)
    line = big.read_text().splitlines()[e.value.line - 1]
    assert "CHANNELS 6" in line and "RightForeArm" in big.read_text().splitlines()[e.value.line - 4]
    assert read_bvh(big, position_tolerance=0.1).skeleton.bone_names == ref.skeleton.bone_names
    # constant all-zero position channels on real offsets: offsets plus zero deltas
    zeros = _rewrite(src, tmp_path / "zeros.bvh",
                     lambda v, bvh: (v.__setitem__((slice(None), _position_cols(bvh, "RightForeArm")), 0.0), v)[1])
    np.testing.assert_allclose(read_bvh(zeros).skeleton.bone("RightForeArm").offset,
                               ref.skeleton.bone("RightForeArm").offset, atol=1e-12)


# ---------------------------------------------------------------- axes, units, a Reference root
@pytest.mark.parametrize("up, units", [("y", "cm"), ("z", "m"), ("y", "inch"), ("z", "mm"), ("z", "cm")])
def test_up_axis_and_units_give_the_same_world(clip, tmp_path, up, units):
    p = write_bvh(tmp_path / "x.bvh", clip, channels="position+rotation", units=units, up=up)
    m = read_bvh(p)  # auto units, auto up
    j0, t0 = skeleton_fk(clip.skeleton, clip.states)
    j1, t1 = skeleton_fk(m.skeleton, m.states)
    for b in clip.skeleton.bone_names:
        np.testing.assert_allclose(j1[b], j0[b], atol=TOL, rtol=0)
        np.testing.assert_allclose(t1[b], t0[b], atol=TOL, rtol=0)
    np.testing.assert_allclose(j1["base"], j0["base"], atol=TOL, rtol=0)
    # the explicit values agree with auto; the other up axis does not
    np.testing.assert_array_equal(read_bvh(p, units=units, up=up).states, m.states)
    wrong = read_bvh(p, units=units, up="z" if up == "y" else "y")
    assert np.abs(skeleton_fk(wrong.skeleton, wrong.states)[0]["head"] - j0["head"]).max() > 0.5


def _under_reference(text: str, ref_row: str) -> str:
    """The same motion below a ``Reference`` root with zero offset and its own 6 channels."""
    text = text.replace("ROOT Hips\n{", "ROOT Reference\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition "
                        "Zposition Zrotation Xrotation Yrotation\n\tJOINT Hips\n\t{", 1)
    text = text.replace("\nMOTION\n", "\n}\nMOTION\n", 1)
    head, rows = re.split(r"(?m)(?<=^Frame Time: )", text, maxsplit=1)
    lines = rows.splitlines()
    return head + "\n".join([lines[0]] + [f"{ref_row} {r}" for r in lines[1:]]) + "\n"


def test_zero_offset_reference_root_above_the_hips(clip, tmp_path):
    names = CONVENTIONS["motionbuilder"][0]
    plain = write_bvh(tmp_path / "plain.bvh", clip, channels="position+rotation", units="cm", names=names)
    m0 = read_bvh(plain)
    frames = tuple(resolve_frames(m0.skeleton).frames)
    p0 = semantic_positions(m0.skeleton, m0.states, frames)
    # a static Reference at the origin, and one moved 10 cm along X, -20 cm along Z and turned 30 deg about Y
    for row, rot_y, shift in (("0 0 0 0 0 0", 0.0, np.zeros(3)), ("10 0 -20 0 0 30", 30.0, np.array([10, 0, -20]))):
        p = tmp_path / "ref.bvh"
        p.write_text(_under_reference(plain.read_text(), row))
        assert "ROOT Reference" in p.read_text() and "JOINT Hips" in p.read_text()
        m = read_bvh(p)
        assert m.skeleton.bone_names == m0.skeleton.bone_names  # Reference folded into the base at the hips
        assert resolve_frames(m.skeleton).scheme == "bvh_humanik"
        c, s = np.cos(np.deg2rad(rot_y)), np.sin(np.deg2rad(rot_y))
        r_file = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        a = UP_AXES["y"]
        expected = p0 @ (a @ r_file @ a.T).T + a @ shift * 0.01
        for fk, got in _three_fks(m, frames).items():
            assert np.abs(got - expected).max() < TOL, fk


def test_root_channels_absolute_as_blender_writes_them_or_added_to_the_offset(clip, tmp_path, caplog):
    """Blender's exporter writes the root's OFFSET at the rest hip and its channels as absolute positions; the
    BVH definition adds the channels to the OFFSET. ``root_position="auto"`` reads both files as the same motion
    (and says which it chose); an explicit rule reads the channels as told."""
    names = CONVENTIONS["motionbuilder"][0]
    plain = write_bvh(tmp_path / "plain.bvh", clip, units="cm", up="y", names=names)
    m0 = read_bvh(plain)
    frames = tuple(resolve_frames(m0.skeleton).frames)
    p0 = semantic_positions(m0.skeleton, m0.states, frames)
    text = plain.read_text()
    hip = float(np.median(parse_bvh(plain).values[:, 1]))  # the root's Yposition (cm): about the hip height
    assert 80 < hip < 110
    raised = re.sub(r"(ROOT Hips\s*\{\s*OFFSET) \S+ \S+ \S+", rf"\1 0 {hip:.6f} 0", text, count=1)
    assert raised != text
    blender = tmp_path / "blender.bvh"
    blender.write_text(raised)
    delta = _rewrite(blender, tmp_path / "delta.bvh", lambda v, b: v - np.eye(v.shape[1])[1] * hip)
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.data.bvh"):
        mb = read_bvh(blender)
    assert "read as absolute positions" in caplog.text
    caplog.clear()
    md = read_bvh(delta)
    assert "absolute" not in caplog.text
    for m in (mb, md):
        assert np.abs(semantic_positions(m.skeleton, m.states, frames) - p0).max() < TOL
    forced = read_bvh(blender, root_position="offset+channels")
    shifted = semantic_positions(forced.skeleton, forced.states, frames) - p0
    np.testing.assert_allclose(shifted, np.broadcast_to([0, 0, hip / 100], shifted.shape), atol=TOL)
    assert np.abs(semantic_positions(*(lambda m: (m.skeleton, m.states))(read_bvh(delta, root_position="channels")),
                                     frames) - p0).max() > 0.5
    with pytest.raises(ValueError, match="root_position"):
        read_bvh(blender, root_position="absolute")


def test_utf8_joint_names_without_a_byte_order_mark(clip, tmp_path):
    names = {**CONVENTIONS["motionbuilder"][0], "rwrist": "右手首", "lwrist": "Poignet_gauche_à"}
    path = write_bvh(tmp_path / "utf8.bvh", clip, names=names)
    assert not path.read_bytes().startswith(b"\xef\xbb\xbf")
    m = read_bvh(path)
    assert "右手首" in m.skeleton.bone_names and "Poignet_gauche_à" in m.skeleton.bone_names
    latin = tmp_path / "latin1.bvh"  # not valid UTF-8: still read, as Latin-1
    latin.write_bytes(write_bvh(tmp_path / "l.bvh", clip, names={**CONVENTIONS["motionbuilder"][0],
                                                                  "lwrist": "Gauche"}).read_bytes()
                      .replace(b"Gauche", "Gauche_é".encode("latin-1")))
    assert "Gauche_é" in read_bvh(latin).skeleton.bone_names


def test_a_body_far_from_its_reference_root_and_a_root_that_turns_the_axes(clip, tmp_path):
    """A ``Reference`` root whose child's OFFSET puts the rest body 2.8 m away (the actor's place in the capture
    volume) is not a 3 m person: units and up come from the body (the rest pose measured 3 m: units refused). A
    root rotation that turns a Z-up rest pose into Y-up motion is refused with the reason, not read lying down."""
    names = CONVENTIONS["motionbuilder"][0]
    plain = write_bvh(tmp_path / "plain.bvh", clip, units="cm", names=names)
    m0 = read_bvh(plain)
    frames = tuple(resolve_frames(m0.skeleton).frames)
    p0 = semantic_positions(m0.skeleton, m0.states, frames)
    far = _under_reference(plain.read_text(), "0 0 0 0 0 0")
    far = re.sub(r"(JOINT Hips\s*\{\s*OFFSET) \S+ \S+ \S+", r"\1 0 0 -282", far, count=1)
    path = tmp_path / "far.bvh"
    path.write_text(far)
    m = read_bvh(path)  # units="auto", up="auto"
    # (the Hips' position channels hold its translation, so the body moves as in the file without the offset)
    np.testing.assert_allclose(semantic_positions(m.skeleton, m.states, frames), p0, atol=TOL)
    turned = _under_reference(write_bvh(tmp_path / "z.bvh", clip, units="cm", up="z", names=names).read_text(),
                              "0 0 0 0 -90 0")  # Zrotation Xrotation Yrotation: -90 deg about X, Z up -> Y up
    path = tmp_path / "turned.bvh"
    path.write_text(turned)
    with pytest.raises(ValueError, match="rest pose stands along Z but every frame looked at along Y"):
        read_bvh(path)
    m = read_bvh(path, up="y")
    np.testing.assert_allclose(semantic_positions(m.skeleton, m.states, frames), p0, atol=1e-5)


def test_60hz_and_non_integer_rates_resample_to_the_model_fps(clip120, tmp_path):
    model_fps = 24.0
    truth = clip120.resample(model_fps)  # 120 -> 24: every 5th original frame
    wrist = lambda m: semantic_positions(m.skeleton, m.states, ("right_wrist",))[:, 0]  # noqa: E731
    m60 = read_bvh(write_bvh(tmp_path / "c60.bvh", clip120.resample(60), channels="position+rotation"))
    assert m60.fps == 60.0
    r = m60.resample(model_fps)  # 60 -> 24: every other output frame lies between two input frames
    assert r.fps == model_fps and len(r) == len(truth)
    w, w_true = wrist(r), wrist(truth)
    np.testing.assert_allclose(w[::2], w_true[::2], atol=TOL, rtol=0)  # on original frames
    assert np.abs(w - w_true).max() < 0.01  # interpolated: within a centimetre of the true 120 Hz frame
    # 59.94 Hz (NTSC): the frame time is not a whole number of Hz and stays so
    ntsc = Motion(clip120.skeleton, 59.94, clip120.resample(60).states)
    m = read_bvh(write_bvh(tmp_path / "ntsc.bvh", ntsc, units="mm", up="z"))
    assert m.fps == pytest.approx(59.94, rel=1e-9)
    r = m.resample(model_fps)
    assert len(r) == int(np.floor((len(m) - 1) / 59.94 * model_fps + 1e-9)) + 1
    np.testing.assert_allclose(wrist(r)[0], wrist(m)[0], atol=TOL)


# ---------------------------------------------------------------- frame maps and missing frames
def test_missing_frame_lists_bones_and_conventions(clip, tmp_path):
    names, frame_map = _custom(clip.skeleton, tmp_path)
    m = read_bvh(write_bvh(tmp_path / "custom.bvh", clip, names=names, root_name="pelvis"))
    res = resolve_frames(m.skeleton)
    assert set(res.frames) == {"base"}
    fk = TorchSkeletonFK(m.skeleton)
    km = KinematicModel.from_skeleton(m.skeleton)
    assert not km.has_frame("right_wrist")
    for call in (lambda: semantic_positions(m.skeleton, m.states, ("right_wrist",)),
                 lambda: fk.position(torch.as_tensor(m.states), "right_wrist"),
                 lambda: km.frame_positions(m.states, ["right_wrist"])):
        with pytest.raises(MissingFrameError) as e:
            call()
        msg = str(e.value)
        assert "'right_wrist'" in msg and "jnt_00" in msg and "jnt_29" in msg
        assert all(s in msg for s in FRAME_SCHEMES) and "[frames]" in msg and "frame_map" in msg
        assert isinstance(e.value, KeyError) and isinstance(e.value, ValueError)
    # the map fixes it, travels with the skeleton and through its dict (checkpoints)
    mapped = load_motion(tmp_path / "custom.bvh", frame_map=frame_map)
    assert mapped.skeleton.frame_map == load_frame_map(frame_map)
    again = Skeleton.from_dict(mapped.skeleton.to_dict())
    assert again.frame_map == mapped.skeleton.frame_map and resolve_frames(again).scheme == "frame_map"
    assert Skeleton.from_dict(clip.skeleton.to_dict()).frame_map is None
    # a dict works like the file; a map naming a bone the skeleton lacks fails with the bones found
    m2 = load_motion(tmp_path / "custom.bvh", frame_map={"right_wrist": names["rwrist"]})
    assert resolve_frames(m2.skeleton).frames["right_wrist"] == ("bone", names["rwrist"])
    with pytest.raises(ValueError, match="no such bone.*jnt_00"):
        load_motion(tmp_path / "custom.bvh", frame_map={"right_wrist": "RightHand"})


def test_frame_map_file_format(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[frames]\nright_wrist = "RWrist"\nhead = { tip = "HeadTop" }\nbase = { bone = "Pelvis" }\n')
    assert load_frame_map(p) == {"right_wrist": ("bone", "RWrist"), "head": ("tip", "HeadTop"),
                                 "base": ("bone", "Pelvis")}
    for text, match in (('[frames]\nright_thumb = "X"\n', "unknown semantic frame"),
                        ('[frames]\nhead = { tip = "A", bone = "B" }\n', "exactly one"),
                        ('[frames]\nhead = { end = "A" }\n', "kind"),
                        ('right_wrist = "X"\n', r"\[frames\]"),
                        ('[frames\nright_wrist = "X"\n', "TOML")):
        p.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_frame_map(p)
    with pytest.raises(FileNotFoundError):
        load_frame_map(tmp_path / "none.toml")
    assert canonical_name("mixamorig:RightHand") == "RightHand"
    assert canonical_name("a:b:Hips") == "Hips" and canonical_name("UpperArm.R") == "UpperArm_R"
    assert set(SEMANTIC_NAMES) >= set(FRAME_SCHEMES["bvh_humanik"]) | set(FRAME_SCHEMES["unity"])


def test_cli_show_takes_a_frame_map(clip, tmp_path, capsys):
    names, frame_map = _custom(clip.skeleton, tmp_path)
    bvh = write_bvh(tmp_path / "custom.bvh", clip, names=names, root_name="pelvis")
    assert main(["show", str(bvh), "--out", str(tmp_path / "a.png"), "--frames", "0,-1",
                 "--frame-map", str(frame_map)]) == 0
    assert (tmp_path / "a.png").stat().st_size > 0
    bad = tmp_path / "bad.toml"
    bad.write_text('[frames]\nright_wrist = "NoSuchBone"\n')
    assert main(["show", str(bvh), "--out", str(tmp_path / "b.png"), "--frame-map", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "NoSuchBone" in err and "jnt_00" in err
    args = build_parser().parse_args(["predict", str(bvh), "--frame-map", str(frame_map)])
    assert args.frame_map == frame_map


def test_a_frame_map_may_spell_the_shared_prefix_any_way(clip, tmp_path):
    names = {b: n for b, n in CONVENTIONS["optitrack"][0].items()}
    path = write_bvh(tmp_path / "motive.bvh", clip, names=names, root_name="Skeleton1_Hip")
    for spelling in ("Skeleton1_RHand", "RHand", "rhand", "skeleton1_rhand", "Skeleton1-RHand", "SKELETON1_RHAND"):
        m = load_motion(path, frame_map={"frames": {"right_wrist": spelling}})
        assert resolve_frames(m.skeleton).frames["right_wrist"] == ("bone", "Skeleton1_RHand"), spelling
    with pytest.raises(ValueError, match="no such bone"):
        load_motion(path, frame_map={"frames": {"right_wrist": "Skeleton2_RHand"}})
