"""Canonical base frame of a window: translation and heading relative to its last observed frame.

The GRU sees each window in this frame (base at the origin in x-y, heading along +x at the last
observed frame), which makes it invariant to where and which way the person stands by
construction. Predictions are mapped back to the world frame afterwards, and a goal is mapped
into the canonical frame before optimising, so the NLP never needs a symbolic log map.

A rotation θ·n is also (θ − 2π)·n. Loaders keep a clip's exp-maps continuous, so a joint that turns
through a half turn keeps the long representative; the GRU, fed either, predicts differently.
:func:`shorter_rotvecs` takes a window whose joint is longer than :data:`LONG_ROTVEC_RAD` at its
reference frame to the shorter one, the representatives the model is trained on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from trajopt_nlp.rotations import make_rotvec_continuous

if TYPE_CHECKING:
    from trajopt_nlp.data.skeleton import StateLayout

#: rad: a joint's rotation vector longer than this at a window's reference frame (its last observed one) is
#: re-expressed by its shorter representative. Well past π, where the training data has joints: in the HDM05 train
#: actors' clips at 24 Hz one joint frame in 90360 is longer (3.82 rad at most), 20 longer than π; so a window
#: beyond it is outside what the GRU was trained on. A joint that crosses it in a stream changes representative
#: there, and the prediction with it once (a review's stream: the knee 11 cm against 5 cm between the updates of
#: the same rotations written short); one that stays beyond keeps the shorter one.
LONG_ROTVEC_RAD = np.pi + 0.5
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


def canonicalize_windows(windows: np.ndarray, ref_index: int, mode: str,
                         layout: StateLayout | None = None) -> np.ndarray:
    """Each window [N, T, D] expressed in the base frame of its own frame ``ref_index`` (vectorised); with the
    state ``layout``, its joints' exp-maps also taken to :func:`shorter_rotvecs` at that frame, as the predictor
    takes a window (training and its statistics pass it)."""
    if mode not in MODES:
        raise ValueError(f"canonical mode must be one of {MODES}, got {mode!r}")
    w = np.array(windows, dtype=float, copy=True) if layout is None else shorter_rotvecs(windows, layout, ref_index)[0]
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


def shorter_rotvecs(windows: np.ndarray, layout: StateLayout, ref_index: int) -> tuple[np.ndarray, list[str]]:
    """Windows [N, T, D] or [T, D] whose joints' rotation vectors at frame ``ref_index`` are at most
    :data:`LONG_ROTVEC_RAD` long, with the same rotations.

    A joint's vector longer than that at ``ref_index`` is replaced there by the shorter representative of
    the same rotation (at most π), and the window's other frames of that joint continue from it, backward
    and forward (:func:`make_rotvec_continuous`), so the window stays continuous in time. The base rotation
    is left alone (the canonical frame handles it). Returns the new windows (a copy; the input is not
    changed) and the names of the joints changed in any window.
    """
    w = np.array(windows, dtype=float, copy=True)
    one = w.ndim == 2
    if one:
        w = w[None]
    if w.ndim != 3 or w.shape[-1] != layout.dim:
        raise ValueError(f"windows must be [N, T, {layout.dim}] or [T, {layout.dim}], got {np.shape(windows)}")
    t = w.shape[1]
    if t == 0:
        raise ValueError("windows have no frames")
    ref = ref_index % t
    names, cols = _joint_rotvecs(layout)
    changed = []
    if not names:
        return (w[0] if one else w), changed
    too_long = np.linalg.norm(w[:, ref, cols], axis=-1) > LONG_ROTVEC_RAD  # [N, joints], one pass for all
    for j in np.flatnonzero(too_long.any(axis=0)):
        b = layout.block(names[j])
        long = np.flatnonzero(too_long[:, j])
        changed.append(b.name)
        rv = np.swapaxes(w[long][:, :, b.slice], 0, 1)  # [T, k, 3]
        start = Rotation.from_rotvec(rv[ref]).as_rotvec()[None]  # norm <= π
        out = np.empty_like(rv)
        out[ref:] = make_rotvec_continuous(np.concatenate([start, rv[ref + 1:]]))
        out[:ref + 1] = make_rotvec_continuous(np.concatenate([start, rv[:ref][::-1]]))[::-1]
        w[long[:, None], np.arange(t)[None, :], b.slice.start:b.slice.stop] = np.swapaxes(out, 0, 1)
    return (w[0] if one else w), changed


@cache
def _joint_rotvecs(layout: StateLayout) -> tuple[tuple[str, ...], np.ndarray]:
    """The names of the layout's joint (non-base) rotation-vector blocks and their columns [joints, 3]."""
    blocks = [b for b in layout.blocks if b.kind == "rotvec" and not b.name.startswith("base")]
    return tuple(b.name for b in blocks), np.array([[b.start, b.start + 1, b.start + 2] for b in blocks], dtype=int)
