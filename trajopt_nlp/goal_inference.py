"""Goal sets and goal inference: which of several candidate objects is the person reaching for?

A robot rarely knows *the* goal; it knows the few objects a person might reach for. For each
candidate goal g_k the goal-conditioned problem is solved (:meth:`Predictor.predict`), and its
optimal value V_k = ‖z‖² + λ‖r‖² is how far the GRU's own dynamics must be pushed, in the white
units of the δ metric, for the hand to arrive at g_k. The posterior over the candidates, given the
observed motion and a uniform prior, is

    P(g_k | observed) ∝ exp(−V_k / τ).

Why this form: with the ``diagonal``/``learned`` metric, z is the decoder's process noise in units
of its own standard deviation, so exp(−V_k / 2) is the density of the cheapest motion that reaches
g_k under the GRU's Gaussian noise model (the penalty term being a Gaussian goal likelihood of
variance 1/(2λ)); τ = 2 is that MAP reading. The noise scale is the long-run covariance of the
GRU's one-step residuals (:mod:`trajopt_nlp.metric`), not a calibrated predictive density, so τ is
chosen on the **train actors'** reaches by the smallest mean negative log-probability of the true
goal (:func:`select_tau`, ``python -m trajopt_nlp.goal_inference``). The ranking, and so the top-1
accuracy, does not depend on τ: the most probable goal is the one with the smallest V_k.

The alternative, a Laplace approximation of the same model's marginal likelihood of g_k, adds
−½ log det(I + λ J Jᵀ) to the log-probability (J: the 3 x (D T) Jacobian of the hand at the optimum,
white units; with prior variance τ/2 and goal variance τ/(2λ) the scale factors are the same for
every goal, so it needs no parameter beyond τ). It is measured in the same selection, each form with
its own τ, and the one with the smaller mean negative log-probability of the true goal on the train
actors is used (:data:`POSTERIORS`, ``benchmarks/results/goal_tau_selection.json``): it was not the
Laplace one.

The evaluation protocol (``trajopt-nlp evaluate --set reaching --goal-inference``): the candidates
of a reach window are its true goal plus 3 distractors at the true goal's height and horizontal
distance from the body's vertical axis, rotated by +60°, −60° and 180° about the vertical axis
through the last observed base (:func:`distractor_goals`). The baseline is the unconditioned GRU
alone: the candidate nearest to its predicted hand at the last step.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import logsumexp

log = logging.getLogger(__name__)

#: Posterior temperature, chosen on the train actors' reaches (benchmarks/results/goal_tau_selection.json).
DEFAULT_TAU = 3.16228
#: The distractor rotations (degrees, about the vertical axis through the last observed base).
DISTRACTOR_ANGLES_DEG = (60.0, -60.0, 180.0)
#: Statuses whose cost says nothing about the goal: beyond a plausible reach (V is for the projected point),
#: or the solve failed.
IMPLAUSIBLE_STATUSES = ("goal_unreachable", "solver_failed")
#: The τ grid :func:`select_tau` searches (log-spaced).
TAU_GRID = tuple(float(t) for t in np.round(np.logspace(-1, 3, 41), 6))
#: The posteriors the train-actor selection compares: P ∝ exp(−V/τ), and its Laplace form, exp(−V/τ) times
#: det(I + λJJᵀ)^(−1/2); POSTERIOR is the one it chose (benchmarks/results/goal_tau_selection.json).
POSTERIORS = ("exp(-V/tau)", "laplace")
POSTERIOR = "exp(-V/tau)"


def goal_probabilities(costs: np.ndarray, tau: float = DEFAULT_TAU, statuses: list[str] | None = None) -> np.ndarray:
    """The posterior ∝ exp(−V_k / τ) over candidates with optimal values ``costs`` (uniform prior).

    With ``statuses``, a candidate in :data:`IMPLAUSIBLE_STATUSES` gets probability 0 (its V is for
    another point, or meaningless); if that leaves none, every candidate gets 1/K.
    """
    costs = np.asarray(costs, dtype=float).ravel()
    if costs.size == 0:
        raise ValueError("no candidate goals")
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number, got {tau}")
    if statuses is not None:
        if len(statuses) != costs.size:
            raise ValueError(f"{len(statuses)} statuses for {costs.size} costs")
        ok = np.array([s not in IMPLAUSIBLE_STATUSES for s in statuses]) & np.isfinite(costs)
        out = np.zeros(costs.size)
        if not ok.any():
            return np.full(costs.size, 1.0 / costs.size)
        out[ok] = goal_probabilities(costs[ok], tau)
        return out
    if not np.all(np.isfinite(costs)):
        raise ValueError(f"every candidate needs a finite cost, got {costs.tolist()}")
    logit = -(costs - costs.min()) / tau  # shifted first: exact for costs far from 0
    p = np.exp(logit - logsumexp(logit))
    return p / p.sum()


def distractor_goals(goal: np.ndarray, axis_point: np.ndarray,
                     angles_deg: tuple[float, ...] = DISTRACTOR_ANGLES_DEG) -> np.ndarray:
    """``[1 + len(angles), 3]``: ``goal`` first, then ``goal`` rotated by each angle about the vertical
    (world z) axis through ``axis_point`` (its height is ignored), so each keeps the goal's height and
    horizontal distance from the axis."""
    goal = np.asarray(goal, dtype=float).ravel()
    c = np.asarray(axis_point, dtype=float).ravel()[:2]
    out = [goal]
    for a in np.deg2rad(np.asarray(angles_deg, dtype=float)):
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        out.append(np.concatenate([c + rot @ (goal[:2] - c), goal[2:]]))
    return np.stack(out)


@dataclass
class GoalSetPrediction:
    """Predictions for every candidate goal and the posterior over them."""

    goals: np.ndarray  # [K, 3] world frame
    costs: np.ndarray  # [K] optimal values V_k
    probabilities: np.ndarray  # [K], sums to 1
    predictions: list  # [K] Prediction, one per goal
    tau: float
    extra: dict = field(default_factory=dict)

    @property
    def best_index(self) -> int:
        return int(np.argmax(self.probabilities))

    @property
    def best(self):
        """The prediction for the most probable goal."""
        return self.predictions[self.best_index]

    def to_dict(self) -> dict:
        return {"goals": self.goals.tolist(), "goal_probabilities": self.probabilities.tolist(),
                "costs": [float(v) if np.isfinite(v) else None for v in self.costs], "tau": self.tau,
                "best_index": self.best_index, "statuses": [p.status for p in self.predictions],
                "excluded": self.extra.get("excluded", []), "warnings": self.warnings, "best": self.best.to_dict()}

    @property
    def warnings(self) -> list[str]:
        """The set's own warnings (unsolved candidates), then those of its most probable goal's prediction."""
        own = list(self.extra.get("warnings", []))
        return own + [w for w in self.best.extra.get("warnings", []) if w not in own]

    def summary(self) -> str:
        lines = [f"goal posterior (tau = {self.tau:g}):"]
        for k, (g, v, p) in enumerate(zip(self.goals, self.costs, self.probabilities, strict=True)):
            mark = "  <- most probable" if k == self.best_index else ""
            lines.append(f"  goal {k}: {np.round(g, 3).tolist()} m  V = {v:.4g}  P = {p:.3f}"
                         f"  ({self.predictions[k].status}){mark}")
        lines += [f"  warning: {w}" for w in self.extra.get("warnings", [])]  # the set's; the best's are logged
        return "\n".join(lines)


def check_goals(goals) -> np.ndarray:
    """``goals`` as a [K >= 1, 3] array of finite numbers (world metres), else ValueError."""
    try:
        goals = np.asarray(goals, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"goals must be [K >= 1, 3] (x, y, z per goal, metres), got {goals!r}") from None
    if goals.ndim != 2 or goals.shape[1] != 3 or len(goals) < 1:
        raise ValueError(f"goals must be [K >= 1, 3] (x, y, z per goal, metres), got {goals.shape}")
    if not np.all(np.isfinite(goals)):
        raise ValueError("goals contain NaN or inf")
    return goals


def predict_goal_set(predictor, observed, goals: np.ndarray, tau: float = DEFAULT_TAU,
                     warm_starts: list[np.ndarray | None] | None = None, **predict_kw) -> GoalSetPrediction:
    """Predict for each candidate goal (``goals`` [K, 3], world frame) and infer which one is reached.

    ``predict_kw`` go to :meth:`Predictor.predict` (``hand``, ``solver``, ``skeleton``, ``horizon_s``, …)
    and are the same for every goal, so the costs are comparable. ``warm_starts``: one δ (or None) per goal,
    the start of its solve (:class:`trajopt_nlp.online.OnlineGoalSet` passes the previous frame's).
    """
    goals = check_goals(goals)
    t0 = time.perf_counter()
    from trajopt_nlp.predictor import each_warning_once, log_once

    with each_warning_once():  # one window (encoded once), solved for every candidate
        preds = predictor.predict_goals(observed, goals, warm_starts, **predict_kw)
    costs = np.array([p.cost for p in preds], dtype=float)
    statuses = [p.status for p in preds]
    excluded = [k for k, s in enumerate(statuses) if s in IMPLAUSIBLE_STATUSES or not np.isfinite(costs[k])]
    extra = {"predict_s": time.perf_counter() - t0, "excluded": excluded, "warnings": []}
    unsolved = [k for k, st in enumerate(statuses) if st != "solved" and k not in excluded]
    kind = None
    if len(excluded) == len(goals):
        kind = "goal set: uniform"
        extra["warnings"].append("no candidate could be solved as a plausible reach: uniform probabilities")
    elif unsolved:  # their V is a best effort's: it counts what they missed (goal, stage terms) as cost
        which = ", ".join(f"goal {k} ({statuses[k]})" for k in unsolved)  # numbered as listed, from 0
        none = len(unsolved) + len(excluded) == len(goals)
        kind = "goal set: none solved" if none else "goal set: some unsolved"
        head = (f"no candidate was solved ({which}): the probabilities compare best efforts" if none else
                f"{which} {'was' if len(unsolved) == 1 else 'were'} not solved (goals counted from 0, as listed): "
                "the probabilities compare their best efforts with solves")
        extra["warnings"].append(head + "; a best effort's V counts what it missed (the goal, a stage term) as "
                                        "cost: check the statuses")
    if kind is not None:  # each kind once per warning block (a stream, an evaluation)
        log_once(kind, f"goal set: {extra['warnings'][-1]}", log)
    probs = goal_probabilities(costs, tau, statuses)
    for k, (p, pk) in enumerate(zip(preds, probs, strict=True)):  # each prediction knows its place in the set
        p.extra["goal_set"] = {"index": k, "probability": float(pk), "candidates": len(goals)}
    return GoalSetPrediction(goals, costs, probs, preds, float(tau), extra)


# ----------------------------------------------------------------------------- evaluation


def window_candidates(window) -> np.ndarray:
    """The candidates of one reach window: its true goal first, then the distractors."""
    return distractor_goals(window.goal, window.observed[-1, 0:3])


def window_costs(predictor, windows: list, hand: str = "right", **predict_kw) -> list[dict]:
    """Per window: the candidates, their optimal values V_k, statuses, and the unconditioned GRU's
    hand at the last step (for the nearest-goal baseline). The true goal is candidate 0."""
    from trajopt_nlp.kinematics import HAND_FRAMES

    out = []
    for w in windows:
        cands = window_candidates(w)
        gs = predict_goal_set(predictor, w.observed, cands, skeleton=w.skeleton, horizon_s=w.predicted_s,
                              hand=hand, **predict_kw)
        gru_hand = gs.predictions[0].gru_key_joints[HAND_FRAMES[hand]][-1]
        out.append({"window": w.name, "candidates": cands.tolist(), "costs": gs.costs.tolist(),
                    "statuses": [p.status for p in gs.predictions], "gru_hand": gru_hand.tolist()})
    return out


def summarise(per_window: list[dict], tau: float, posterior: str = POSTERIOR) -> dict:
    """Top-1 accuracy and mean negative log-probability of the true goal (candidate 0), and the GRU-only
    nearest-goal baseline. ``posterior`` ``"laplace"`` adds τ/2 log det(I + λJJᵀ) (``log_dets`` of each
    window, :func:`laplace_log_dets`) to the costs: the Laplace form of :data:`POSTERIORS`."""
    if not per_window:
        raise ValueError("no windows")
    if posterior not in POSTERIORS:
        raise ValueError(f"posterior must be one of {POSTERIORS}, got {posterior!r}")
    k = len(per_window[0]["candidates"])

    if posterior == "laplace" and any("log_dets" not in r for r in per_window):
        raise ValueError("the Laplace form needs each window's log_dets (laplace_log_dets)")

    def costs(r: dict) -> np.ndarray:
        v = np.array(r["costs"], dtype=float)
        return v + 0.5 * tau * np.array(r["log_dets"], dtype=float) if posterior == "laplace" else v

    probs = [goal_probabilities(costs(r), tau, r.get("statuses")) for r in per_window]
    top1 = [int(np.argmax(p) == 0) for p in probs]
    nll = [float(-np.log(max(p[0], 1e-300))) for p in probs]
    gru = [int(np.argmin(np.linalg.norm(np.array(r["candidates"]) - np.array(r["gru_hand"]), axis=1)) == 0)
           for r in per_window]
    return {"top1": float(np.mean(top1)), "n": len(per_window), "candidates": k, "chance": 1.0 / k,
            "tau": float(tau), "posterior": posterior, "mean_nll": float(np.mean(nll)),
            "mean_p_true": float(np.mean([p[0] for p in probs])),
            "gru_nearest": {"top1": float(np.mean(gru))},
            "per_window": [{**r, "probabilities": p.tolist(), "top1": t}
                           for r, p, t in zip(per_window, probs, top1, strict=True)]}


def select_tau(per_window: list[dict], grid: tuple[float, ...] = TAU_GRID, posterior: str = POSTERIOR) -> dict:
    """τ with the smallest mean negative log-probability of the true goal over ``per_window``."""
    scores = {t: summarise(per_window, t, posterior)["mean_nll"] for t in grid}
    best = min(scores, key=scores.get)
    return {"tau": best, "mean_nll": scores[best], "grid": {f"{t:g}": v for t, v in scores.items()}}


def laplace_log_dets(predictor, window, candidates: np.ndarray, hand: str = "right") -> list[float]:
    """log det(I + λ J Jᵀ) at each candidate's optimum (J: the hand's Jacobian in white units, one more
    evaluation after the default solve), for the Laplace form of the posterior. With the predictor's
    defaults (solver, λ, practical stop), those of :func:`window_costs` in the selection."""
    from trajopt_nlp.predictor import DEFAULT_LAMBDA

    out = []
    for g in candidates:
        win, task, p = predictor.prepare(window.observed, g, window.skeleton, window.predicted_s, hand)
        res = task.solver.solve(p)
        _, jac = predictor.problem(win.skeleton, task.spec).residual(res.w, p)
        jac = np.asarray(jac)
        out.append(float(np.linalg.slogdet(np.eye(len(jac)) + DEFAULT_LAMBDA * jac @ jac.T)[1]))
    return out


def markdown_goal_inference(res: dict, title: str) -> str:
    """The two rows: goal inference from the goal-conditioned costs, and the GRU-only nearest goal."""
    lines = [f"# {title}", "",
             f"{res['n']} windows, {res['candidates']} candidates each (the true goal and distractors rotated by "
             f"{', '.join(f'{a:+g}°' for a in DISTRACTOR_ANGLES_DEG)} about the vertical axis through the last "
             f"observed base); chance {res['chance']:.2f}.", "",
             "| method | top-1 | mean P(true goal) | mean −log P(true goal) |", "| --- | --- | --- | --- |",
             f"| ours: P ∝ exp(−V/τ), τ = {res['tau']:g} | {res['top1']:.3f} | {res['mean_p_true']:.3f} "
             f"| {res['mean_nll']:.3f} |",
             f"| GRU only: candidate nearest to its predicted hand | {res['gru_nearest']['top1']:.3f} | | |", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m trajopt_nlp.goal_inference``: choose τ on the train actors' reaches."""
    from trajopt_nlp.checkpoint import load_checkpoint
    from trajopt_nlp.dataset import TRAIN_ACTORS, default_data_root
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.reaching import reaches, reaching_windows

    p = argparse.ArgumentParser(prog="python -m trajopt_nlp.goal_inference", description=main.__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--json", type=Path, default=Path("benchmarks/results/goal_tau_selection.json"))
    p.add_argument("--markdown", type=Path, default=Path("benchmarks/results/goal_tau_selection.md"))
    args = p.parse_args(argv)
    data = args.data or default_data_root()
    pred = Predictor(load_checkpoint(args.model))
    wins = reaching_windows(data, pred.fps, shifted=False, reach_list=reaches(data, TRAIN_ACTORS))
    t0 = time.perf_counter()
    per = window_costs(pred, wins)
    for r, w in zip(per, wins, strict=True):
        r["log_dets"] = laplace_log_dets(pred, w, np.array(r["candidates"]))
    forms = {f: select_tau(per, posterior=f) for f in POSTERIORS}
    chosen = min(forms, key=lambda f: forms[f]["mean_nll"])
    sel = forms[chosen]
    res = summarise(per, sel["tau"], chosen)
    out = {"actors": list(TRAIN_ACTORS), "posterior": chosen, "selection": sel, "result": res,
           "posteriors": {f: {"tau": v["tau"], "mean_nll": v["mean_nll"],
                              "top1": summarise(per, v["tau"], f)["top1"]} for f, v in forms.items()},
           "seconds": time.perf_counter() - t0}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    md = markdown_goal_inference(res, f"Goal inference on the train actors' reaches ({', '.join(TRAIN_ACTORS)}): "
                                      f"τ chosen here")
    md += ("\nThe posterior's two forms, each with the τ that minimises its mean −log P(true goal) over the grid "
           + ", ".join(sel["grid"]) + "; the smaller mean −log P is used:\n\n"
           "| posterior | τ | top-1 | mean −log P(true goal) |\n| --- | --- | --- | --- |\n"
           + "".join(f"| {'**' + f + '**' if f == chosen else f} | {v['tau']:g} | {v['top1']:.3f} "
                     f"| {v['mean_nll']:.3f} |\n" for f, v in out["posteriors"].items()))
    args.markdown.write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
