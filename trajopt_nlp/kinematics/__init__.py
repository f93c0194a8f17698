"""Human kinematics: numeric skeleton FK, Pinocchio models and CasADi symbolic FK built from them."""

from trajopt_nlp.kinematics.frames import (
    FRAME_SCHEMES,
    HAND_FRAMES,
    KEY_FRAMES,
    SEMANTIC_NAMES,
    FrameResolution,
    MissingFrameError,
    load_frame_map,
    resolve_frames,
)
from trajopt_nlp.kinematics.pinocchio_model import (
    JointMap,
    KinematicModel,
    example_robot_data_path,
    so3_right_jacobian,
)
from trajopt_nlp.kinematics.skeleton_fk import local_rotations, skeleton_fk
from trajopt_nlp.kinematics.symbolic import SymbolicKinematics, expmap_so3

__all__ = [
    "FRAME_SCHEMES",
    "FrameResolution",
    "HAND_FRAMES",
    "KEY_FRAMES",
    "SEMANTIC_NAMES",
    "JointMap",
    "KinematicModel",
    "MissingFrameError",
    "SymbolicKinematics",
    "example_robot_data_path",
    "expmap_so3",
    "load_frame_map",
    "local_rotations",
    "resolve_frames",
    "skeleton_fk",
    "so3_right_jacobian",
]
