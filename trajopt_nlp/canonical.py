"""Canonical base frame of a window: translation and heading relative to its last observed frame.

The GRU sees each window in this frame (base at the origin in x-y, heading along +x at the last
observed frame), which makes it invariant to where and which way the person stands by
construction. Predictions are mapped back to the world frame afterwards, and a goal is mapped
into the canonical frame before optimising, so the NLP never needs a symbolic log map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from trajopt_nlp.rotations import make_rotvec_continuous

MODES = ("none", "translation", "yaw_translation")
_FORWARD = np.array([1.0, 0.0, 0.0])  # a base-frame axis that is never vertical in a standing pose


def heading(rotvec: np.ndarray) -> np.ndarray:
    """Yaw (rad) of the base: the angle of its rotated x axis in the horizontal plane."""
    v = Rotation.from_rotvec(np.reshape(rotvec, (-1, 3))).apply(_FORWARD)
    return np.arctan2(v[:, 1], v[:, 0]).reshape(np.shape(rotvec)[:-1])


@dataclass(frozen=True)
class BaseFrame:
    """A rigid horizontal transform world → canonical: p_c = Rz(-yaw) (p - [tx, ty, 0])."""

    yaw: float
    tx: float
    ty: float

    @classmethod
    def of_state(cls, state: np.ndarray, mode: str) -> BaseFrame:
        if mode not in MODES:
            raise ValueError(f"canonical mode must be one of {MODES}, got {mode!r}")
        if mode == "none":
            return cls(0.0, 0.0, 0.0)
        yaw = float(heading(state[3:6])) if mode == "yaw_translation" else 0.0
        return cls(yaw, float(state[0]), float(state[1]))

    def _apply(self, states: np.ndarray, yaw: float, shift_before: np.ndarray, shift_after: np.ndarray) -> np.ndarray:
        out = np.array(states, dtype=float, copy=True)
        rz = Rotation.from_euler("z", yaw)
        flat = out.reshape(-1, out.shape[-1])
        flat[:, 0:3] = rz.apply(flat[:, 0:3] + shift_before) + shift_after
        if yaw != 0.0:
            rv = (rz * Rotation.from_rotvec(flat[:, 3:6])).as_rotvec().reshape(out.shape[:-1] + (3,))
            if rv.ndim == 2:  # a sequence: keep the exp-map continuous in time
                rv = make_rotvec_continuous(rv)
            flat[:, 3:6] = rv.reshape(-1, 3)
        return flat.reshape(out.shape)

    def to_canonical(self, states: np.ndarray) -> np.ndarray:
        """States [..., D] (world) → canonical frame."""
        return self._apply(states, -self.yaw, np.array([-self.tx, -self.ty, 0.0]), np.zeros(3))

    def to_world(self, states: np.ndarray) -> np.ndarray:
        """States [..., D] (canonical) → world frame."""
        return self._apply(states, self.yaw, np.zeros(3), np.array([self.tx, self.ty, 0.0]))

    def point_to_canonical(self, p: np.ndarray) -> np.ndarray:
        q = np.asarray(p, dtype=float) - np.array([self.tx, self.ty, 0.0])
        return Rotation.from_euler("z", -self.yaw).apply(q)

    def point_to_world(self, p: np.ndarray) -> np.ndarray:
        return Rotation.from_euler("z", self.yaw).apply(np.asarray(p, dtype=float)) + np.array([self.tx, self.ty, 0.0])


def canonicalize_windows(windows: np.ndarray, ref_index: int, mode: str) -> np.ndarray:
    """Each window [N, T, D] expressed in the base frame of its own frame ``ref_index`` (vectorised)."""
    if mode not in MODES:
        raise ValueError(f"canonical mode must be one of {MODES}, got {mode!r}")
    w = np.array(windows, dtype=float, copy=True)
    if mode == "none":
        return w
    n, t, _ = w.shape
    w[:, :, 0:2] -= w[:, ref_index:ref_index + 1, 0:2]
    if mode == "yaw_translation":
        yaw = heading(w[:, ref_index, 3:6])
        rz = Rotation.from_euler("z", np.repeat(-yaw, t)[:, None])
        w[:, :, 0:3] = rz.apply(w[:, :, 0:3].reshape(-1, 3)).reshape(n, t, 3)
        rv = (rz * Rotation.from_rotvec(w[:, :, 3:6].reshape(-1, 3))).as_rotvec().reshape(n, t, 3)
        w[:, :, 3:6] = np.swapaxes(make_rotvec_continuous(np.swapaxes(rv, 0, 1)), 0, 1)
    return w
