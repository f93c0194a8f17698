"""Is a predicted motion within what the training data does? DOF ranges and speeds.

A goal-conditioned prediction can put the hand on the goal with a body no person would take. Two
measures, both against statistics of the training actors' motion (stored in the checkpoint):

* ``out_of_range_frac``: the fraction of predicted frames in which any DOF leaves its training
  range, the 0.5–99.5 percentile per DOF;
* ``max_speed_ratio``: the largest per-DOF speed |ds/dt| of a prediction (the first step counted
  from the last observed frame), divided by that DOF's 99.5-percentile training speed.

The DOF are the base height and every joint DOF that moves in the training data (range over
:data:`MIN_RANGE`; a DOF the capture never moves, e.g. fingers held at zero, has no range to
leave). The base x-y position and rotation are left out: they depend on where the subject stands
and faces, not on the pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

#: Checkpoint key of the statistics.
STATS_KEY = "plausibility"
LOW_PCT, HIGH_PCT, SPEED_PCT = 0.5, 99.5, 99.5
MIN_RANGE = 1e-3  # m or rad: a DOF whose training range is below this does not move in the data


def pose_dofs(dim: int) -> np.ndarray:
    """Indices of the candidate DOF: base height (2) and the joints (6..D-1)."""
    return np.concatenate([[2], np.arange(6, dim)])


@dataclass(frozen=True)
class PlausibilityStats:
    """Per-DOF training range [lo, hi] and speed percentile of the state indices ``dofs``."""

    dofs: np.ndarray  # int indices into the state
    lo: np.ndarray
    hi: np.ndarray
    speed: np.ndarray  # units per second
    dim: int  # state dimension
    n_frames: int

    def __post_init__(self) -> None:
        k = len(self.dofs)
        if not (np.shape(self.lo) == np.shape(self.hi) == np.shape(self.speed) == (k,)) or k == 0:
            raise ValueError("plausibility statistics need one lo, hi and speed per DOF")
        if np.any(np.asarray(self.dofs) >= self.dim) or np.any(np.asarray(self.dofs) < 0):
            raise ValueError(f"plausibility DOF indices must lie in [0, {self.dim})")
        if np.any(np.asarray(self.hi) < np.asarray(self.lo)) or np.any(np.asarray(self.speed) <= 0):
            raise ValueError("plausibility statistics need lo <= hi and positive speeds")

    @classmethod
    def from_motions(cls, motions: list) -> PlausibilityStats:
        """From a list of :class:`~trajopt_nlp.data.Motion`, all frames."""
        if not motions:
            raise ValueError("no motions to take statistics from")
        dim = motions[0].states.shape[1]
        idx = pose_dofs(dim)
        s = np.concatenate([m.states[:, idx] for m in motions])
        lo, hi = np.percentile(s, [LOW_PCT, HIGH_PCT], axis=0)
        moving = (hi - lo) > MIN_RANGE
        idx, lo, hi = idx[moving], lo[moving], hi[moving]
        v = np.concatenate([np.abs(np.diff(m.states[:, idx], axis=0)) * m.fps for m in motions])
        return cls(idx, lo, hi, np.maximum(np.percentile(v, SPEED_PCT, axis=0), 1e-9), dim, len(s))

    def measure(self, last_observed: np.ndarray, predicted: np.ndarray, fps: float) -> tuple[np.ndarray, float]:
        """(per-frame "any DOF out of range" [T] bool, max speed ratio) of one prediction [T, D]."""
        idx = self.dofs
        p = np.asarray(predicted, dtype=float)[:, idx]
        out = np.any((p < self.lo) | (p > self.hi), axis=1)
        seq = np.concatenate([np.asarray(last_observed, dtype=float)[None, idx], p])
        ratio = float(np.max(np.abs(np.diff(seq, axis=0)) * fps / self.speed))
        return out, ratio

    def to_dict(self) -> dict:
        return {"dofs": torch.as_tensor(np.asarray(self.dofs, dtype=np.int64)), "lo": torch.as_tensor(self.lo),
                "hi": torch.as_tensor(self.hi), "speed": torch.as_tensor(self.speed),
                "dim": int(self.dim), "n_frames": int(self.n_frames)}

    @classmethod
    def from_dict(cls, d: dict) -> PlausibilityStats:
        return cls(np.asarray(d["dofs"], dtype=int), np.asarray(d["lo"], dtype=float), np.asarray(d["hi"], dtype=float),
                   np.asarray(d["speed"], dtype=float), int(d["dim"]), int(d["n_frames"]))


def summarise(stats: PlausibilityStats, items: list[tuple[np.ndarray, np.ndarray, float]]) -> dict:
    """Over many predictions ``(last_observed, predicted, fps)``: the pooled out-of-range fraction of frames,
    the largest speed ratio and its median over predictions."""
    flags, ratios = [], []
    for last, pred, fps in items:
        out, r = stats.measure(last, pred, fps)
        flags.append(out)
        ratios.append(r)
    allf = np.concatenate(flags)
    return {"out_of_range_frac": float(allf.mean()), "max_speed_ratio": float(np.max(ratios)),
            "median_max_speed_ratio": float(np.median(ratios))}
