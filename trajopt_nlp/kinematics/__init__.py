"""Human kinematics: numeric skeleton FK, Pinocchio models and CasADi symbolic FK built from them."""

from trajopt_nlp.kinematics.frames import FRAME_SCHEMES, HAND_FRAMES, KEY_FRAMES, SEMANTIC_NAMES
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
    "HAND_FRAMES",
    "KEY_FRAMES",
    "SEMANTIC_NAMES",
    "JointMap",
    "KinematicModel",
    "SymbolicKinematics",
    "example_robot_data_path",
    "expmap_so3",
    "local_rotations",
    "skeleton_fk",
    "so3_right_jacobian",
]
