"""Numeric forward kinematics straight from a :class:`Skeleton` (numpy, vectorised over frames).

This is independent of Pinocchio on purpose: it is the oracle the Pinocchio model (the FK the
library reports, evaluates and draws with, :func:`~trajopt_nlp.kinematics.world_positions`) is
tested against, and the reference of the BVH and ASF/AMC loaders' tests.
"""

from __future__ import annotations

import numpy as np

from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.rotations import euler_to_matrix, rotvec_to_matrix


def local_rotations(skeleton: Skeleton, states: np.ndarray) -> dict[str, np.ndarray]:
    """Per bone, its rotation relative to its parent (world-aligned rest frames): [N, 3, 3]."""
    states = np.atleast_2d(np.asarray(states, dtype=float))
    parts = skeleton.layout().unpack(states)
    n = states.shape[0]
    out = {}
    for b in skeleton.bones:
        if not b.dofs:
            out[b.name] = np.broadcast_to(np.eye(3), (n, 3, 3))
            continue
        m = rotvec_to_matrix(parts[b.name]) if len(b.dofs) == 3 else euler_to_matrix(parts[b.name], b.dofs)
        c = np.asarray(b.axis)
        out[b.name] = c @ m @ c.T
    return out


def skeleton_fk(skeleton: Skeleton, states: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """World positions of each bone's joint and tip, ``(joints, tips)``, each ``{bone: [N, 3]}``.

    ``joints['<bone>']`` is where the bone starts (its joint); ``tips['<bone>']`` where it ends
    (``None``-free: bones without an end offset have tip = joint). The base is ``joints['base']``.
    """
    states = np.atleast_2d(np.asarray(states, dtype=float))
    t = states[:, 0:3]
    r_base = rotvec_to_matrix(states[:, 3:6])
    local = local_rotations(skeleton, states)
    glob: dict[str | None, np.ndarray] = {None: r_base}
    joints: dict[str, np.ndarray] = {"base": t}
    tips: dict[str, np.ndarray] = {}
    for b in skeleton.bones:
        r_parent = glob[b.parent]
        p_parent = t if b.parent is None else joints[b.parent]
        joints[b.name] = p_parent + np.einsum("nij,j->ni", r_parent, np.asarray(b.offset))
        glob[b.name] = r_parent @ local[b.name]
        end = np.zeros(3) if b.end_offset is None else np.asarray(b.end_offset)
        tips[b.name] = joints[b.name] + np.einsum("nij,j->ni", glob[b.name], end)
    return joints, tips


def semantic_positions(skeleton: Skeleton, states: np.ndarray, frames: tuple[str, ...] | list[str]) -> np.ndarray:
    """World positions [N, F, 3] of semantic frames (``right_wrist``, ...) of any skeleton.

    The frames are those of :func:`~trajopt_nlp.kinematics.frames.resolve_frames` (the skeleton's
    frame map, then the best naming convention); a missing one raises
    :class:`~trajopt_nlp.kinematics.frames.MissingFrameError`.
    """
    from trajopt_nlp.kinematics.frames import resolve_frames

    res = resolve_frames(skeleton)
    refs = [res.ref(f) for f in frames]
    joints, tips = skeleton_fk(skeleton, states)
    out = [joints["base"] if kind == "joint" else (joints[name] if kind == "bone" else tips[name])
           for kind, name in refs]
    return np.stack(out, axis=1)
