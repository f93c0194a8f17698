"""Human kinematics: Pinocchio models (the FK every report uses: :func:`world_positions`), the CasADi
symbolic FK built from them, and an independent numpy skeleton FK (the test oracle)."""

from trajopt_nlp.kinematics.frames import (
    ANKLE_FRAMES,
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
    bone_positions,
    example_robot_data_path,
    kinematic_model,
    so3_right_jacobian,
    world_positions,
)
from trajopt_nlp.kinematics.skeleton_fk import local_rotations, skeleton_fk
from trajopt_nlp.kinematics.symbolic import SymbolicKinematics, expmap_so3

__all__ = [
    "ANKLE_FRAMES",
    "FRAME_SCHEMES",
    "FrameResolution",
    "HAND_FRAMES",
    "KEY_FRAMES",
    "SEMANTIC_NAMES",
    "JointMap",
    "bone_positions",
    "kinematic_model",
    "world_positions",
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
