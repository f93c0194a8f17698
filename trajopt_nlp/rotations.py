"""Numeric rotation helpers (numpy/scipy): Euler chains, world conventions, continuous exp-maps.

The symbolic (CasADi) exp-map lives in :mod:`trajopt_nlp.kinematics.symbolic`; this module is
for data processing, where scipy's ``Rotation`` is the well-kept implementation we build on.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Rotation taking a Y-up source frame (ASF, BVH) into the project's Z-up world frame.
Y_UP_TO_Z_UP = Rotation.from_euler("x", 90.0, degrees=True).as_matrix()


def elementary(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about ``axis`` ('x', 'y' or 'z') for an array of angles (radians): [..., 3, 3]."""
    return Rotation.from_euler(axis, np.ravel(angle)).as_matrix().reshape(np.shape(angle) + (3, 3))


def euler_to_matrix(angles: np.ndarray, order: tuple[str, ...] | str) -> np.ndarray:
    """Extrinsic Euler chain: ``R = R(order[-1]) @ ... @ R(order[0])``, angles [..., k] in radians.

    This is the Acclaim convention (``dof rx ry rz`` gives ``Rz Ry Rx``) and scipy's lowercase one.
    """
    order = "".join(order)
    angles = np.asarray(angles, dtype=float)
    if len(order) == 0:
        return np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    if angles.shape[-1] != len(order):
        raise ValueError(f"{angles.shape[-1]} angles for Euler order {order!r}")
    flat = angles.reshape(-1, len(order))
    mats = Rotation.from_euler(order, flat).as_matrix()
    return mats.reshape(angles.shape[:-1] + (3, 3))


def matrix_to_rotvec(mats: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] to rotation vectors [..., 3] with angle in [0, pi]."""
    mats = np.asarray(mats, dtype=float)
    return Rotation.from_matrix(mats.reshape(-1, 3, 3)).as_rotvec().reshape(mats.shape[:-2] + (3,))


def rotvec_to_matrix(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] to matrices [..., 3, 3]."""
    rotvecs = np.asarray(rotvecs, dtype=float)
    return Rotation.from_rotvec(rotvecs.reshape(-1, 3)).as_matrix().reshape(rotvecs.shape[:-1] + (3, 3))


def make_rotvec_continuous(rotvecs: np.ndarray) -> np.ndarray:
    """Remove 2π jumps from a sequence of rotation vectors along axis 0.

    ``rotvecs`` is [N, ..., 3]. A rotation vector ``θ n`` describes the same rotation as
    ``(θ + 2πk) n`` for every integer k; per frame we pick the representative closest to the
    previous frame, so the sequence is continuous (angles may leave [0, π]).
    """
    rv = np.array(rotvecs, dtype=float, copy=True)
    if rv.shape[0] < 2:
        return rv
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    axis = np.where(theta > 1e-12, rv / np.maximum(theta, 1e-300), 0.0)
    ks = np.arange(-2, 3, dtype=float)
    for i in range(1, rv.shape[0]):
        # candidates [..., 5, 3]
        cand = axis[i][..., None, :] * (theta[i][..., None, :] + 2.0 * np.pi * ks[:, None])
        dist = np.linalg.norm(cand - rv[i - 1][..., None, :], axis=-1)
        best = np.argmin(dist, axis=-1)
        rv[i] = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return rv


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Wrap angles to (-π, π]."""
    return np.arctan2(np.sin(x), np.cos(x))
