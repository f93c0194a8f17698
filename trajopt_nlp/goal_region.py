"""Goal regions: the hand ends anywhere in a box (a table top, a shelf board, a bin), at the cheapest point.

The paper's next steps name goal set constraints. A discrete goal set is :mod:`trajopt_nlp.goal_inference`;
this is the continuous one: the person will put the cup somewhere on the table. The prediction solves

    min over p in G of W(p),   W(p) = min over δ of ‖δ‖²_M + λ‖φ(s_T(δ)) − p‖²,

the goal-conditioned problem of :meth:`Predictor.predict` for the best goal point p of the region G. By the
envelope theorem ∂W/∂p = −2λ(φ* − p), read off each point solve, so the outer problem is a projected gradient
descent over G (Armijo on W, the step doubled after a success and halved after a failure), each solve
warm-started from the last one's δ. If the GRU's own hand already ends in G, that end is the goal: W ≈ 0.
The result is a local optimum of W over G; ``tests/test_goal_region.py`` checks it against solves at points
spread over the box.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

#: The outer iteration stops when a projected gradient step of the first step's length moves the goal less than
#: this (m), or after :data:`MAX_OUTER` point solves.
GOAL_STEP_TOL_M = 1e-4
MAX_OUTER = 40
#: The first projected step's length (m).
FIRST_STEP_M = 0.05


@dataclass(frozen=True)
class GoalBox:
    """An axis-aligned box of goal points, world frame (m): ``lo`` and ``hi`` corners."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lo, dtype=float), np.asarray(self.hi, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"a goal box takes two corners of 3 finite numbers (m), got {np.ravel(lo).tolist()}, "
                             f"{np.ravel(hi).tolist()}")
        if np.any(hi < lo):
            raise ValueError(f"goal box corners must be lower than upper on every axis, got {lo.tolist()}, "
                             f"{hi.tolist()}")
        object.__setattr__(self, "lo", tuple(lo.tolist()))
        object.__setattr__(self, "hi", tuple(hi.tolist()))

    @classmethod
    def from_corners(cls, values) -> GoalBox:
        """From six numbers X0 Y0 Z0 X1 Y1 Z1: two opposite corners, in any order per axis (a flat box, a table
        top, has Z0 = Z1)."""
        v = np.asarray(values, dtype=float).ravel()
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise ValueError(f"a goal box takes 6 finite numbers (X0 Y0 Z0 X1 Y1 Z1, two opposite corners in any "
                             f"order), got {v.tolist()}")
        return cls(tuple(np.minimum(v[:3], v[3:])), tuple(np.maximum(v[:3], v[3:])))

    def project(self, p: np.ndarray) -> np.ndarray:
        """The point of the box nearest ``p``."""
        return np.clip(np.asarray(p, dtype=float), self.lo, self.hi)

    def distance(self, p: np.ndarray) -> float:
        """How far ``p`` is outside the box (0 inside)."""
        return float(np.linalg.norm(np.asarray(p, dtype=float) - self.project(p)))

    def to_dict(self) -> dict:
        return {"kind": "box", "lo": list(self.lo), "hi": list(self.hi)}


@dataclass
class RegionPrediction:
    """The prediction for the cheapest goal point of a region, and how it was found."""

    region: GoalBox
    prediction: object  # the Prediction for ``goal``
    goal: np.ndarray  # the chosen point of the region (world, m)
    history: list = field(default_factory=list)  # (goal, V, accepted) of every point solve
    wall_time_s: float = 0.0

    @property
    def solves(self) -> int:
        return len(self.history)

    @property
    def distance_m(self) -> float:
        """How far the predicted hand ends outside the region."""
        p = self.prediction
        return self.region.distance(p.key_joints[p.hand_frame][-1])

    def report(self) -> dict:
        """The JSON's ``goal_region`` (also the prediction's ``extra["goal_region"]``, which the plots draw)."""
        return {**self.region.to_dict(), "goal": self.goal.tolist(), "distance_m": self.distance_m,
                "solves": self.solves, "wall_time_s": self.wall_time_s, "costs": [float(v) for _, v, _ in self.history]}

    def to_dict(self) -> dict:
        return {**self.prediction.to_dict(), "goal_region": self.report()}

    def summary(self) -> str:
        return (f"goal region {self.region.to_dict()}: cheapest point {np.round(self.goal, 3).tolist()} m after "
                f"{self.solves} solves ({self.wall_time_s:.2f} s); the hand ends {100 * self.distance_m:.1f} cm "
                "outside the region")


def predict_goal_region(predictor, observed, region: GoalBox, lam: float | None = None, **predict_kw
                        ) -> RegionPrediction:
    """:meth:`Predictor.predict` for the goal point of ``region`` that the GRU reaches most cheaply (module
    docstring). ``predict_kw``: the other keywords of :meth:`Predictor.predict` (``hand``, ``skeleton``,
    ``horizon_s``, stage terms, ...), the same for every solve; the penalty form only (``constraint="penalty"``)."""
    from trajopt_nlp.kinematics import HAND_FRAMES
    from trajopt_nlp.predictor import DEFAULT_LAMBDA, each_warning_once

    if not isinstance(region, GoalBox):
        raise ValueError(f"region must be a trajopt_nlp.goal_region.GoalBox, got {region!r}")
    if "goal" in predict_kw or "warm_start" in predict_kw:
        raise ValueError("predict_goal_region chooses the goal in the region and warm-starts its own solves")
    if predict_kw.get("constraint", "penalty") != "penalty":
        raise ValueError("a goal region needs the penalty form: its gradient in the goal is -2 lam (hand - goal)")
    lam = DEFAULT_LAMBDA if lam is None else float(lam)
    t0 = time.perf_counter()
    history: list = []
    warm = predictor.takes_warm_start(predict_kw.get("solver"), predict_kw.get("formulation"),
                                      predictor.asks_for_terms(predict_kw))
    frame = predict_kw.get("frame") or HAND_FRAMES.get(predict_kw.get("hand", "right"))
    if frame is None:
        raise ValueError(f"hand must be one of {sorted(HAND_FRAMES)}, got {predict_kw.get('hand')!r}")

    def solve(p: np.ndarray, start):
        return predictor.predict(observed, goal=p, lam=lam, warm_start=start if warm else None, **predict_kw)

    with each_warning_once():
        window_kw = {k: predict_kw[k] for k in ("skeleton", "horizon_s", "fps") if k in predict_kw}
        end0 = predictor.predict(observed, **window_kw).key_joints[frame][-1]  # where the GRU's own hand ends
        p = region.project(end0)
        best = solve(p, None)
        history.append((p.copy(), float(best.cost), True))
        if region.distance(end0) == 0.0:  # the GRU's own hand ends in the region: that is the goal
            return _done(region, best, p, history, t0)

        def gradient(pred) -> np.ndarray:  # ∂W/∂p, world frame (the canonical frame is a rotation about z)
            return -2.0 * lam * (pred.key_joints[pred.hand_frame][-1] - pred.goal)

        g = gradient(best)
        kappa = FIRST_STEP_M / max(float(np.linalg.norm(g)), 1e-12)  # the stationarity measure's fixed step
        alpha = kappa
        while len(history) < MAX_OUTER:
            if np.linalg.norm(region.project(p - kappa * g) - p) < GOAL_STEP_TOL_M:
                break  # stationary on the region: the projected gradient step stays in place
            trial = region.project(p - alpha * g)
            if np.linalg.norm(trial - p) < 1e-3 * GOAL_STEP_TOL_M:
                break  # the step has shrunk to nothing
            cand = solve(trial, best.delta)
            ok = np.isfinite(cand.cost) and cand.cost <= best.cost + 1e-4 * float(g @ (trial - p))
            history.append((trial.copy(), float(cand.cost), bool(ok)))
            if ok:
                p, best, g = trial, cand, gradient(cand)
                alpha *= 2.0
            else:
                alpha *= 0.5
    return _done(region, best, p, history, t0)


def _done(region: GoalBox, best, p: np.ndarray, history: list, t0: float) -> RegionPrediction:
    out = RegionPrediction(region, best, p, history, time.perf_counter() - t0)
    best.extra["goal_region"] = out.report()
    return out
