"""A motion clip: states over time on a skeleton, plus rotation-correct resampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from trajopt_nlp.data.skeleton import Skeleton, StateLayout
from trajopt_nlp.rotations import make_rotvec_continuous


def check_fps(fps: float, what: str = "fps") -> float:
    """A frame rate: a finite, positive number of frames per second (``what`` names it in the error)."""
    if not (isinstance(fps, (int, float, np.integer, np.floating)) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"{what} must be a positive number of frames per second, got {fps!r}")
    return float(fps)


@dataclass
class Motion:
    """``states`` [N, D] on ``skeleton`` sampled at ``fps``; layout is ``skeleton.layout()``."""

    skeleton: Skeleton
    fps: float
    states: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=float)
        d = self.layout.dim
        if self.states.ndim != 2 or self.states.shape[1] != d:
            raise ValueError(f"Motion {self.source!r}: states must be [N, {d}], got {self.states.shape}")
        if not np.all(np.isfinite(self.states)):
            raise ValueError(f"Motion {self.source!r}: states contain NaN or inf")
        check_fps(self.fps, f"Motion {self.source!r}: fps")

    @property
    def layout(self) -> StateLayout:
        return self.skeleton.layout()

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def duration(self) -> float:
        return (len(self) - 1) / self.fps

    @property
    def base_translation(self) -> np.ndarray:
        return self.states[:, 0:3]

    @property
    def base_rotation(self) -> np.ndarray:
        """Base orientation as rotation vectors [N, 3] (world frame)."""
        return self.states[:, 3:6]

    @property
    def joint_rotations(self) -> dict[str, np.ndarray]:
        """Per moving bone: exp-map [N, 3] (3-DOF) or Euler angles [N, k] (1-/2-DOF)."""
        parts = self.layout.unpack(self.states)
        return {k: v for k, v in parts.items() if not k.startswith("base.")}

    def window(self, start: int, stop: int) -> Motion:
        if not 0 <= start < stop <= len(self):
            raise IndexError(f"window [{start}, {stop}) outside a motion of {len(self)} frames")
        return Motion(self.skeleton, self.fps, self.states[start:stop].copy(), self.source)

    def resample(self, fps: float) -> Motion:
        """Resample to ``fps``: slerp for rotation vectors, linear for translations and angles.

        Integer decimation (e.g. 120 → 24 Hz) hits original frames exactly.
        """
        fps = check_fps(fps)
        return Motion(self.skeleton, fps, resample_states(self.layout, self.states, self.fps, fps), self.source)


def resample_states(layout: StateLayout, states: np.ndarray, fps_in: float, fps_out: float,
                    align: str = "start") -> np.ndarray:
    """Rotation-correct resampling of a state sequence [N, D] from ``fps_in`` to ``fps_out``: samples every
    1 / ``fps_out`` s from the first frame (``align="start"``), or back from the last (``"end"``: an observed
    window, whose prediction starts after its last frame)."""
    if align not in ("start", "end"):
        raise ValueError(f"align must be 'start' or 'end', got {align!r}")
    if align == "end":
        return resample_states(layout, states[::-1], fps_in, fps_out)[::-1].copy()
    n = states.shape[0]
    t_in = np.arange(n) / fps_in
    n_out = int(np.floor(t_in[-1] * fps_out + 1e-9)) + 1
    ratio = fps_in / fps_out
    if abs(ratio - round(ratio)) < 1e-9:
        return states[:: int(round(ratio))][:n_out].copy()
    return sample_states(layout, states, t_in, np.arange(n_out) / fps_out)


def continue_states(layout: StateLayout, previous: np.ndarray, states: np.ndarray) -> np.ndarray:
    """``states`` [N, D] with their rotation vectors continuing ``previous`` [D] (the representatives nearest
    the frame before, as a resampled sequence has them): the same rotations, no 2π jump at the seam."""
    out = np.array(states, dtype=float, copy=True)
    for b in layout.blocks:
        if b.kind == "rotvec":
            out[:, b.slice] = make_rotvec_continuous(np.concatenate([previous[None, b.slice], out[:, b.slice]]))[1:]
    return out


def sample_states(layout: StateLayout, states: np.ndarray, t_in: np.ndarray, t_out: np.ndarray) -> np.ndarray:
    """States [N, D] at increasing times ``t_in`` (s) sampled at times ``t_out`` (clipped to their span): slerp
    for rotation vectors, linear for translations and angles; the result's rotation vectors continue the
    input's first (the same 2π representatives)."""
    states, t_in, t_out = np.asarray(states, dtype=float), np.asarray(t_in, dtype=float), np.asarray(t_out, dtype=float)
    n = states.shape[0]
    out = np.empty((t_out.size, states.shape[1]))
    for b in layout.blocks:
        x = states[:, b.slice]
        if b.kind == "rotvec" and n > 1:
            slerp = Slerp(t_in, Rotation.from_rotvec(x))
            rv = slerp(np.clip(t_out, t_in[0], t_in[-1])).as_rotvec()
            # start from the input's first representative, so both sequences agree on 2π offsets
            out[:, b.slice] = make_rotvec_continuous(np.concatenate([x[:1], rv]))[1:]
        else:
            out[:, b.slice] = np.stack([np.interp(t_out, t_in, x[:, j]) for j in range(b.size)], axis=1)
    return out


def motion_from_euler(skeleton: Skeleton, fps: float, base_translation: np.ndarray, base_rotation: np.ndarray,
                      euler: dict[str, np.ndarray], source: str = "") -> Motion:
    """The one place loader output becomes states.

    ``base_translation`` [N, 3] (world, m), ``base_rotation`` [N, 3, 3] (world), ``euler[bone]``
    [N, k] radians in ``Bone.dofs`` (extrinsic) order. 3-DOF bones become exp-maps, 1-/2-DOF bones
    keep their angles (first frame wrapped, then unwrapped); all exp-maps are made continuous in
    one vectorised pass.
    """
    from trajopt_nlp.rotations import continuous_angles, euler_to_matrix, matrix_to_rotvec

    parts = {"base.translation": np.asarray(base_translation, dtype=float)}
    names3 = ["base.rotation"]
    rv = [matrix_to_rotvec(base_rotation)]
    for b in skeleton.bones:
        if not b.dofs:
            continue
        vals = euler[b.name]
        if len(b.dofs) == 3:
            names3.append(b.name)
            rv.append(matrix_to_rotvec(euler_to_matrix(vals, b.dofs)))
        else:
            parts[b.name] = continuous_angles(vals)
    rv_all = make_rotvec_continuous(np.stack(rv, axis=1))
    for k, name in enumerate(names3):
        parts[name] = rv_all[:, k]
    return Motion(skeleton, fps, skeleton.layout().pack(parts), source)
