"""Online prediction: frames arrive one at a time at the model's fps, and each one re-predicts.

``OnlinePredictor(pred, goal=...)`` keeps the last ``observed_frames`` frames. :meth:`update` adds
one frame and solves the goal-conditioned problem again, warm-started from the previous solution
shifted by one step: δ_k of the new window is δ_{k+1} of the previous one (the same instant), and the
new last step repeats the old last one. The GRU's encoder state is recomputed from the new window,
so the warm start is a guess, and the solver still stops by its own rule.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from trajopt_nlp.data import Skeleton
from trajopt_nlp.predictor import Prediction, Predictor, each_warning_once


def shift_delta(delta: np.ndarray) -> np.ndarray:
    """δ [T, D] one step later: rows 1..T-1 move up, the last row is repeated."""
    delta = np.asarray(delta, dtype=float)
    return np.concatenate([delta[1:], delta[-1:]])


class OnlinePredictor:
    """Re-predict on every new frame (model fps), with warm starts; see the module docstring.

    Frames are world-frame states [D] (the model's state layout) at the model's fps, e.g. the rows of
    ``motion.resample(pred.fps).states``. ``skeleton``: the person's (``motion.skeleton``), for the kinematics
    and the goal; without it the model's mean skeleton is used (warned). ``warm``: start each update from the
    previous solution shifted by one step (default), else cold. ``goal``, ``hand``, ``horizon_s`` and every
    other keyword of :meth:`Predictor.predict` apply to each update; :meth:`set_goal` changes the goal (the
    next update starts cold). The predictor's warnings (too few observed frames until the window is full,
    ankles below the floor) are logged once per stream; each prediction carries them.
    """

    def __init__(self, predictor: Predictor, goal: np.ndarray | tuple[float, float, float] | None = None,
                 skeleton: Skeleton | None = None, warm: bool = True, **predict_kw) -> None:
        if "warm_start" in predict_kw or "observed" in predict_kw:
            raise ValueError("the online predictor sets observed and warm_start itself")
        # without a skeleton the predictor uses the model's mean one, and says so (once per Predictor)
        self.pred, self.skeleton, self.warm = predictor, skeleton, warm
        self.predict_kw = predict_kw
        self.frames: deque[np.ndarray] = deque(maxlen=predictor.model.cfg.observed_frames)
        self.goal = None if goal is None else np.asarray(goal, dtype=float)
        self.last: Prediction | None = None
        self._warned: set[str] = set()  # the kinds of the predictor's warnings this stream has logged

    def set_goal(self, goal: np.ndarray | tuple[float, float, float] | None) -> None:
        """A new goal (world metres; ``None``: the unconditioned GRU only) from the next update on, solved cold."""
        self.goal = None if goal is None else np.asarray(goal, dtype=float)
        self.last = None

    def update(self, frame: np.ndarray) -> Prediction | None:
        """Add one state [D] (world frame); returns the new prediction, or None before 2 frames."""
        frame = np.asarray(frame, dtype=float)
        if frame.shape != (self.pred.ck.layout.dim,):
            raise ValueError(f"a frame must be one state of dimension {self.pred.ck.layout.dim}, got {frame.shape}")
        self.frames.append(frame)
        if len(self.frames) < 2:
            return None
        warm = None
        if self.warm and self.goal is not None and self.last is not None and self.last.delta is not None:
            warm = shift_delta(self.last.delta)
        with each_warning_once(self._warned):  # once per stream, not per frame
            self.last = self.pred.predict(np.stack(self.frames), goal=self.goal, skeleton=self.skeleton,
                                          warm_start=warm, **self.predict_kw)
        return self.last
