"""Online prediction: frames arrive one at a time, and each model frame re-predicts.

``OnlinePredictor(pred, goal=...)`` keeps the last ``observed_frames`` frames at the model's fps. :meth:`update`
adds one frame and solves the goal-conditioned problem again, warm-started from the previous solution
shifted by the model frames that passed: δ_k of the new window is δ_{k+n} of the previous one (the same
instant), and the new last steps repeat the old last one. The GRU's encoder state is recomputed from the
new window, so the warm start is a guess, and the solver still stops by its own rule.

:class:`OnlineGoalSet` does the same for several candidate goals at once, each warm-started from its own
previous solution, and re-infers which one the person is reaching for on every model frame.

A sensor need not run at the model's rate: with ``fps`` (the stream's rate) the frames are resampled to the
model's as they arrive (rotation-correct, :func:`trajopt_nlp.data.sample_states`; an integer multiple takes
every n-th frame), and a frame re-predicts only when it completes at least one model frame.
"""

from __future__ import annotations

import inspect
from collections import deque

import numpy as np

from trajopt_nlp.data import Skeleton, check_fps, continue_states, sample_states
from trajopt_nlp.predictor import Prediction, Predictor, each_warning_once

#: The keywords of :meth:`Predictor.predict` the stream sets itself.
_STREAM_KW = ("observed", "goal", "skeleton", "warm_start")


def shift_delta(delta: np.ndarray, steps: int = 1) -> np.ndarray:
    """δ [T, D] ``steps`` steps later: rows ``steps``..T-1 move up, the last row is repeated."""
    delta = np.asarray(delta, dtype=float)
    steps = min(int(steps), len(delta) - 1)
    return np.concatenate([delta[steps:], np.repeat(delta[-1:], steps, axis=0)])


def _goal(goal, predict_kw: dict) -> np.ndarray | None:
    """One goal (world metres) checked as a goal set's candidates are, or None (the GRU alone: refused with stage
    terms, which shape a goal-conditioned prediction)."""
    from trajopt_nlp.goal_inference import check_goals

    if goal is None:
        if Predictor.asks_for_terms(predict_kw):
            raise ValueError("obstacles, joint limits and other stage terms shape a goal-conditioned prediction: give "
                             "a goal")
        return None
    if isinstance(goal, str) or np.size(goal) != 3:
        raise ValueError(f"goal must be 3 finite numbers (x, y, z in metres, world frame) or None, got {goal!r}")
    return check_goals(np.reshape(goal, (1, 3)))[0]


class _Stream:
    """The frames of a stream at the model's fps (resampled from the stream's ``fps``), and when to predict."""

    def __init__(self, predictor: Predictor, skeleton: Skeleton | None, warm: bool, fps: float | None,
                 predict_kw: dict) -> None:
        known = set(inspect.signature(Predictor.predict).parameters) - {"self", *_STREAM_KW}
        taken = sorted(set(predict_kw) & set(_STREAM_KW))
        if taken:
            raise ValueError(f"the online predictor sets {', '.join(taken)} itself")
        unknown = sorted(set(predict_kw) - known)
        if unknown:
            raise ValueError(f"unknown keyword(s) {', '.join(unknown)}: Predictor.predict takes "
                             f"{', '.join(sorted(known))}; the stream's own rate is fps=")
        # without a skeleton the predictor uses the model's mean one, and says so (once per Predictor)
        self.pred, self.skeleton = predictor, skeleton
        self.fps = predictor.fps if fps is None else check_fps(fps)
        self.predict_kw = predict_kw
        self.frames: deque[np.ndarray] = deque(maxlen=predictor.model.cfg.observed_frames)
        self._warned: set[str] = set()  # the kinds of the predictor's warnings this stream has logged
        self._received = 0  # stream frames so far
        self._previous: np.ndarray | None = None  # the last stream frame (for resampling)
        self._passed = 0  # model frames added since the last prediction
        self._cold = True  # the next prediction starts cold (the first one, or one for a new goal)
        self._restarted = False  # a new goal was set: the next frame predicts, model frame or not
        # a warm start is a δ of the single-shooting solvers; the others start from their own guess
        self._warm = warm and predictor.takes_warm_start(predict_kw.get("solver"), predict_kw.get("formulation"),
                                                         predictor.asks_for_terms(predict_kw))

    def _model_frames(self, frame: np.ndarray) -> list[np.ndarray]:
        """The model-rate frames that ``frame`` (the stream's next) completes."""
        n = self._received
        self._received += 1
        prev, self._previous = self._previous, frame
        ratio = self.fps / self.pred.fps
        if abs(ratio - round(ratio)) < 1e-9:  # the model's rate, or an integer multiple: every n-th frame
            return [frame] if n % int(round(ratio)) == 0 else []
        # model frames at times k / model fps in (t_{n-1}, t_n], interpolated between the last two stream frames
        t_prev, t = (n - 1) / self.fps, n / self.fps
        first = 0 if prev is None else int(np.floor(t_prev * self.pred.fps + 1e-9)) + 1
        times = np.arange(first, int(np.floor(t * self.pred.fps + 1e-9)) + 1) / self.pred.fps
        if prev is None or times.size == 0:
            return [frame] * int(times.size)
        new = sample_states(self.pred.ck.layout, np.stack([prev, frame]), np.array([t_prev, t]), times)
        # each exp-map continues the last model frame's branch, as Motion.resample continues its own output (after
        # a real 180° turn between two stream frames the stream's branch and the resampled one had parted)
        return list(continue_states(self.pred.ck.layout, self.frames[-1], new) if self.frames else new)

    def _add(self, frame: np.ndarray) -> int | None:
        """Add one stream frame; the model frames passed since the last prediction when it is time to predict
        again, else None."""
        frame = np.asarray(frame, dtype=float)
        if frame.shape != (self.pred.ck.layout.dim,):
            raise ValueError(f"a frame must be one state of dimension {self.pred.ck.layout.dim}, got {frame.shape}")
        if not np.all(np.isfinite(frame)):
            raise ValueError("a frame has NaN or inf entries: refused, not kept (the next frame follows the one before "
                             "it)")
        new = self._model_frames(frame)
        self.frames.extend(new)
        self._passed += len(new)
        if (not new and not self._restarted) or len(self.frames) < 2:
            return None
        passed, self._passed, self._restarted = self._passed, 0, False
        return passed

    def _starts(self, last_deltas: list, passed: int) -> list | None:
        """The warm starts of the next prediction: the last solutions shifted by the ``passed`` model frames
        (None: cold)."""
        if not self._warm or self._cold:
            return None
        return [None if d is None else shift_delta(d, passed) for d in last_deltas]

    def _restart(self) -> None:
        """A new goal: the next frame predicts for it (cold), whether or not it completes a model frame."""
        self._cold, self._restarted = True, True


class OnlinePredictor(_Stream):
    """Re-predict on every new model frame, with warm starts; see the module docstring.

    Frames are world-frame states [D] (the model's state layout), e.g. the rows of ``motion.states``. ``fps``:
    the stream's frame rate (default: the model's, ``pred.fps``; any other is resampled). ``skeleton``: the
    person's (``motion.skeleton``), for the kinematics and the goal; without it the model's mean skeleton is
    used (warned). ``warm``: start each update from the previous solution shifted in time (default), else cold.
    ``goal``, ``hand``, ``horizon_s`` and every other keyword of :meth:`Predictor.predict` apply to each update
    (an unknown one is refused here); :meth:`set_goal` changes the goal (the next update starts cold). The
    predictor's warnings (too few observed frames until the window is full, ankles below the floor) are logged
    once per stream; each prediction carries them.
    """

    def __init__(self, predictor: Predictor, goal: np.ndarray | tuple[float, float, float] | None = None,
                 skeleton: Skeleton | None = None, warm: bool = True, fps: float | None = None,
                 **predict_kw) -> None:
        super().__init__(predictor, skeleton, warm, fps, predict_kw)
        self.goal = _goal(goal, predict_kw)
        self.last: Prediction | None = None

    def set_goal(self, goal: np.ndarray | tuple[float, float, float] | None) -> None:
        """A new goal (world metres; ``None``: the unconditioned GRU only): the next update predicts for it, cold."""
        self.goal = _goal(goal, self.predict_kw)
        self._restart()

    def update(self, frame: np.ndarray) -> Prediction | None:
        """Add one state [D] (world frame) of the stream. Returns the prediction from the latest model frame: a
        new one when this frame completes a model frame (every frame at the model's rate), else the previous one
        again; None before 2 model frames. A frame with NaN or inf is refused and not kept: the next frame follows
        the one before it."""
        passed = self._add(frame)
        if passed is None:
            return self.last
        warm = None
        if self.goal is not None and self.last is not None:
            (warm,) = self._starts([self.last.delta], passed) or [None]
        with each_warning_once(self._warned):  # once per stream, not per frame
            self.last = self.pred.predict(np.stack(self.frames), goal=self.goal, skeleton=self.skeleton,
                                          warm_start=warm, **self.predict_kw)
        self._cold = False
        return self.last


class OnlineGoalSet(_Stream):
    """Which of several candidate goals is the person reaching for, re-inferred on every new model frame.

    The stream of :class:`OnlinePredictor` (``fps``, ``skeleton``, ``warm`` and the keywords of
    :meth:`Predictor.predict`, the same for every goal), solved for each of ``goals`` [K, 3] (world metres)
    like :func:`~trajopt_nlp.goal_inference.predict_goal_set`, each goal's solve warm-started from its own
    previous solution. :meth:`update` returns a
    :class:`~trajopt_nlp.goal_inference.GoalSetPrediction` (the posterior, with temperature ``tau``, and a
    prediction per goal); :meth:`set_goals` changes the candidates (the next update starts cold).
    """

    def __init__(self, predictor: Predictor, goals, tau: float | None = None, skeleton: Skeleton | None = None,
                 warm: bool = True, fps: float | None = None, **predict_kw) -> None:
        from trajopt_nlp.goal_inference import DEFAULT_TAU, check_goals

        super().__init__(predictor, skeleton, warm, fps, predict_kw)
        self.goals = check_goals(goals)
        self.tau = DEFAULT_TAU if tau is None else float(tau)
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"tau must be a positive number, got {tau}")
        self.last = None

    def set_goals(self, goals) -> None:
        """New candidates [K, 3] (world metres): the next update predicts for them, cold."""
        from trajopt_nlp.goal_inference import check_goals

        self.goals = check_goals(goals)
        self._restart()

    def update(self, frame: np.ndarray):
        """Add one state [D] (world frame) of the stream; returns the goal set's prediction from the latest model
        frame (as :meth:`OnlinePredictor.update` does)."""
        from trajopt_nlp.goal_inference import predict_goal_set

        passed = self._add(frame)
        if passed is None:
            return self.last
        warm = None if self.last is None else self._starts([p.delta for p in self.last.predictions], passed)
        with each_warning_once(self._warned):  # once per stream, not per frame
            self.last = predict_goal_set(self.pred, np.stack(self.frames), self.goals, self.tau, warm_starts=warm,
                                         skeleton=self.skeleton, **self.predict_kw)
        self._cold = False
        return self.last
