"""Semantic frame names shared by every human model, and the one table that defines them.

A semantic frame (``right_wrist``, ``left_knee``, ...) names the same anatomical point on every
model, so costs and goals can be written once. Each naming scheme of :data:`FRAME_SCHEMES` maps
semantic names to a reference in the model:

* ``("bone", name)``: the joint (start) of skeleton bone ``name`` (ASF/AMC, BVH skeletons);
* ``("tip", name)``: the tip (end) of skeleton bone ``name``;
* ``("joint", name)``: the frame of Pinocchio joint ``name`` (URDF models; ``root_joint`` is the
  free-flyer every model has).

A model uses the scheme that resolves the most entries (the first on ties); entries it cannot
resolve are simply absent (:meth:`KinematicModel.has_frame` is False). A whole scheme is chosen,
not entry by entry, because the sources reuse names for different points (CMU-BVH ``LeftShoulder``
is the clavicle in one naming and the humerus in another; bvh11's ``lhand`` starts at the wrist).

Decisions for the URDF humans (they have no tip links):

* example-robot-data human: the last joint of each anatomical chain (``right_wrist_X``,
  ``right_elbow_Y``, ``right_shoulder_Y``, ``right_knee_Z``, ``right_ankle_X``); ``head`` and
  ``*_hand`` are absent (no head top or hand tip in the URDF).
* MoGaze human: the ``...RotZ`` joint of each chain; it sits after the chain's prismatic
  (bone-length) joints, i.e. at the anatomical joint. ``base`` is ``baseRotZ`` (the pelvis, after
  MoGaze's own base chain), not the free-flyer. ``head`` and ``*_hand`` are absent.
"""

from __future__ import annotations

#: Frames the motion model's costs and plots use, where a model has them.
KEY_FRAMES: tuple[str, ...] = (
    "base",
    "right_wrist",
    "left_wrist",
    "right_elbow",
    "left_elbow",
    "right_knee",
    "left_knee",
    "right_ankle",
    "left_ankle",
)

#: The goal point of a reach, per hand: the wrist (as in the paper).
HAND_FRAMES: dict[str, str] = {"right": "right_wrist", "left": "left_wrist"}

#: Every semantic frame name a model may define.
SEMANTIC_NAMES: tuple[str, ...] = KEY_FRAMES + (
    "right_hand",
    "left_hand",
    "right_shoulder",
    "left_shoulder",
    "head",
)

FrameRef = tuple[str, str]  # ("bone" | "tip" | "joint", name)

#: scheme name -> {semantic name: reference}. The one place semantic frames are defined.
FRAME_SCHEMES: dict[str, dict[str, FrameRef]] = {
    # Acclaim ASF (HDM05, CMU): a bone starts at its joint; wrist = end of the radius.
    "asf": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "head"),
        "right_wrist": ("bone", "rwrist"),
        "left_wrist": ("bone", "lwrist"),
        "right_hand": ("tip", "rhand"),
        "left_hand": ("tip", "lhand"),
        "right_elbow": ("bone", "rradius"),
        "left_elbow": ("bone", "lradius"),
        "right_shoulder": ("bone", "rhumerus"),
        "left_shoulder": ("bone", "lhumerus"),
        "right_knee": ("bone", "rtibia"),
        "left_knee": ("bone", "ltibia"),
        "right_ankle": ("bone", "rfoot"),
        "left_ankle": ("bone", "lfoot"),
    },
    # CMU BVH, Hahne's conversion: RightArm = humerus, RightHand = wrist bone, RightFingerBase = hand.
    "bvh_cmu": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "RightHand"),
        "left_wrist": ("bone", "LeftHand"),
        "right_hand": ("tip", "RightFingerBase"),
        "left_hand": ("tip", "LeftFingerBase"),
        "right_elbow": ("bone", "RightForeArm"),
        "left_elbow": ("bone", "LeftForeArm"),
        "right_shoulder": ("bone", "RightArm"),
        "left_shoulder": ("bone", "LeftArm"),
        "right_knee": ("bone", "RightLeg"),
        "left_knee": ("bone", "LeftLeg"),
        "right_ankle": ("bone", "RightFoot"),
        "left_ankle": ("bone", "LeftFoot"),
    },
    # CMU BVH as released by bvh11 (shared/data/cmu): joints named after anatomical joints.
    "bvh_bvh11": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "RightWrist"),
        "left_wrist": ("bone", "LeftWrist"),
        "right_hand": ("tip", "RFingers"),
        "left_hand": ("tip", "LFingers"),
        "right_elbow": ("bone", "RightElbow"),
        "left_elbow": ("bone", "LeftElbow"),
        "right_shoulder": ("bone", "RightShoulder"),
        "left_shoulder": ("bone", "LeftShoulder"),
        "right_knee": ("bone", "RightKnee"),
        "left_knee": ("bone", "LeftKnee"),
        "right_ankle": ("bone", "RightAnkle"),
        "left_ankle": ("bone", "LeftAnkle"),
    },
    # example-robot-data human_description/robots/human.urdf (Y up in its own frame).
    "urdf_example_robot_data": {
        "base": ("joint", "root_joint"),
        "right_wrist": ("joint", "right_wrist_X"),
        "left_wrist": ("joint", "left_wrist_X"),
        "right_elbow": ("joint", "right_elbow_Y"),
        "left_elbow": ("joint", "left_elbow_Y"),
        "right_shoulder": ("joint", "right_shoulder_Y"),
        "left_shoulder": ("joint", "left_shoulder_Y"),
        "right_knee": ("joint", "right_knee_Z"),
        "left_knee": ("joint", "left_knee_Z"),
        "right_ankle": ("joint", "right_ankle_X"),
        "left_ankle": ("joint", "left_ankle_X"),
    },
    # MoGaze human.urdf (humoro): revolute X/Y/Z chains after prismatic bone-length joints.
    "urdf_mogaze": {
        "base": ("joint", "baseRotZ"),
        "right_wrist": ("joint", "rWristRotZ"),
        "left_wrist": ("joint", "lWristRotZ"),
        "right_elbow": ("joint", "rElbowRotZ"),
        "left_elbow": ("joint", "lElbowRotZ"),
        "right_shoulder": ("joint", "rShoulderRotZ"),
        "left_shoulder": ("joint", "lShoulderRotZ"),
        "right_knee": ("joint", "rKneeRotZ"),
        "left_knee": ("joint", "lKneeRotZ"),
        "right_ankle": ("joint", "rAnkleRotZ"),
        "left_ankle": ("joint", "lAnkleRotZ"),
    },
}


def _check_schemes() -> None:
    for scheme, table in FRAME_SCHEMES.items():
        for sem, (kind, _) in table.items():
            if sem not in SEMANTIC_NAMES or kind not in ("bone", "tip", "joint"):
                raise AssertionError(f"frame scheme {scheme!r}: bad entry {sem!r} -> {kind!r}")


_check_schemes()
