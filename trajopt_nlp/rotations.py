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
    theta = np.linalg.norm(rv, axis=-1)
    axis = np.where(theta[..., None] > 1e-12, rv / np.maximum(theta, 1e-300)[..., None], 0.0)
    two_pi = 2.0 * np.pi
    # The candidates a (θ + 2πk) lie on a line; the one closest to the previous vector p has
    # θ + 2πk closest to a·p, so k = round((a·p - θ) / 2π): O(1) numpy calls per frame.
    # A (near-)identity has no axis; continue along the previous vector's (multiples of 2π).
    small = theta <= 1e-12
    any_small = bool(small[1:].any())
    prev = rv[0]
    for i in range(1, rv.shape[0]):
        a, th = axis[i], theta[i]
        if any_small and small[i].any():
            pn = np.linalg.norm(prev, axis=-1, keepdims=True)
            a = np.where(small[i][..., None], prev / np.maximum(pn, 1e-300), a)
        k = np.round(((a * prev).sum(axis=-1) - th) / two_pi)
        prev = a * (th + two_pi * k)[..., None]
        rv[i] = prev
    return rv


def continuous_angles(angles: np.ndarray) -> np.ndarray:
    """Euler-angle sequences [N, ...]: first frame wrapped to (-π, π], then 2π jumps removed.

    Same rotations, but clips agree on the 2π offset (e.g. 268° and -92° both start at -92°).
    """
    a = np.array(angles, dtype=float, copy=True)
    if a.shape[0] == 0:
        return a
    first = wrap_angle(a[:1])
    return np.unwrap(np.concatenate([first, a[1:]], axis=0), axis=0)


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Wrap angles to (-π, π]."""
    return np.arctan2(np.sin(x), np.cos(x))
