"""Goal sets and goal inference (trajopt_nlp.goal_inference).

The posterior is checked against its definition written out here, the distractors against plane
geometry, and the goal-set prediction against single predictions of the same predictor: the GRU's
own hand end needs no push (V ≈ 0), so it must be the most probable of goals that need one.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _data import require_data
from _goal_setup import FPS, make_model, skeleton, window

from trajopt_nlp.checkpoint import save_checkpoint
from trajopt_nlp.goal_inference import (
    DEFAULT_TAU,
    POSTERIOR,
    distractor_goals,
    goal_probabilities,
    laplace_log_dets,
    predict_goal_set,
    select_tau,
    summarise,
)

T = 6


def test_posterior_is_the_normalised_exponential() -> None:
    v = np.array([3.0, 0.5, 10.0, 0.5 + 1e-9])
    for tau in (0.1, 1.0, DEFAULT_TAU, 50.0):
        p = goal_probabilities(v, tau)
        expected = np.exp(-v / tau) / np.sum(np.exp(-v / tau))
        np.testing.assert_allclose(p, expected, rtol=1e-12)
        assert abs(p.sum() - 1.0) < 1e-12
        assert np.argmax(p) == 1  # the ranking does not depend on τ
    # huge costs do not underflow to 0/0
    p = goal_probabilities(np.array([1e6, 1e6 + 1.0]), 0.1)
    assert np.all(np.isfinite(p)) and abs(p.sum() - 1) < 1e-12 and p[0] > 0.99


@pytest.mark.parametrize("costs,tau", [([], 1.0), ([1.0, np.nan], 1.0), ([1.0], 0.0), ([1.0], -2.0)])
def test_posterior_rejects_bad_input(costs, tau) -> None:
    with pytest.raises(ValueError):
        goal_probabilities(np.array(costs), tau)


def test_distractors_keep_height_and_distance_from_the_axis() -> None:
    goal, axis = np.array([1.3, -0.4, 1.7]), np.array([0.5, 0.2, 0.9])
    c = distractor_goals(goal, axis)
    assert c.shape == (4, 3)
    np.testing.assert_array_equal(c[0], goal)
    np.testing.assert_allclose(c[:, 2], goal[2])
    r = np.linalg.norm(c[:, :2] - axis[:2], axis=1)
    np.testing.assert_allclose(r, r[0], rtol=1e-12)
    ang = np.degrees(np.arctan2(*(c[:, :2] - axis[:2])[:, ::-1].T))
    rel = (ang - ang[0] + 180) % 360 - 180
    np.testing.assert_allclose(rel[1:], [60.0, -60.0, -180.0], atol=1e-9)


def test_tau_selection_minimises_the_true_goal_nll() -> None:
    # two windows where the true goal (0) is cheapest by a margin, one where it is not
    per = [{"candidates": [[0, 0, 0]] * 3, "costs": c, "gru_hand": [0, 0, 0]}
           for c in ([1.0, 4.0, 5.0], [2.0, 6.0, 3.0], [3.0, 2.0, 9.0])]
    sel = select_tau(per, grid=(0.1, 1.0, 3.0, 10.0, 100.0))
    nll = {t: np.mean([-np.log(goal_probabilities(np.array(r["costs"]), t)[0]) for r in per])
           for t in (0.1, 1.0, 3.0, 10.0, 100.0)}
    assert sel["tau"] == min(nll, key=nll.get)
    res = summarise(per, sel["tau"])
    assert res["top1"] == pytest.approx(2 / 3) and res["chance"] == pytest.approx(1 / 3) and res["n"] == 3


def test_laplace_form_adds_half_the_log_determinant() -> None:
    per = [{"candidates": [[0, 0, 0]] * 3, "costs": c, "gru_hand": [0, 0, 0], "log_dets": d}
           for c, d in (([1.0, 4.0, 5.0], [20.0, 20.0, 20.0]), ([2.0, 6.0, 3.0], [21.0, 18.0, 25.0]))]
    tau = 2.0
    same = summarise(per[:1], tau, "laplace")["per_window"][0]["probabilities"]
    np.testing.assert_allclose(same, summarise(per[:1], tau)["per_window"][0]["probabilities"], rtol=1e-12)
    got = summarise(per[1:], tau, "laplace")["per_window"][0]["probabilities"]
    logit = -np.array(per[1]["costs"]) / tau - 0.5 * np.array(per[1]["log_dets"])
    np.testing.assert_allclose(got, np.exp(logit) / np.exp(logit).sum(), rtol=1e-12)
    with pytest.raises(ValueError, match="posterior"):
        summarise(per, tau, "bayes")
    with pytest.raises(ValueError, match="log_dets"):
        summarise([{k: v for k, v in per[0].items() if k != "log_dets"}], tau, "laplace")


def test_the_posterior_and_tau_are_the_committed_train_selection() -> None:
    from pathlib import Path

    sel = json.loads((Path(__file__).parents[1] / "benchmarks/results/goal_tau_selection.json").read_text())
    assert sel["actors"] == ["bd", "bk", "dg"]
    forms = sel["posteriors"]
    assert sel["posterior"] == POSTERIOR == min(forms, key=lambda f: forms[f]["mean_nll"])
    assert POSTERIOR == "exp(-V/tau)"  # the form goal_probabilities, predict_goal_set and the CLI apply
    assert forms[POSTERIOR]["tau"] == pytest.approx(DEFAULT_TAU, rel=1e-5)


@pytest.fixture(scope="module")
def pred(tmp_path_factory):
    require_data("hdm05")
    from _goal_setup import clip_states

    from trajopt_nlp.data import Motion
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.stats import training_statistics

    model = make_model("position", horizon=T)
    noise, stats = training_statistics(model, [Motion(skeleton(), FPS, clip_states(), "clip")], "test clip")
    path = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", model, skeleton(), noise=noise, stats=stats)
    return Predictor.load(path, export_variant="mx")


@pytest.mark.data
def test_goal_set_prefers_the_goal_the_motion_is_heading_for(pred) -> None:
    obs = window()
    unc = pred.predict(obs, horizon_s=T / FPS)
    own = unc.key_joints["right_wrist"][-1]
    goals = np.stack([own + [0.25, 0.0, 0.1], own + [0.002, 0.0, 0.0], own + [-0.2, 0.2, -0.1]])
    gs = predict_goal_set(pred, obs, goals, horizon_s=T / FPS)
    assert abs(gs.probabilities.sum() - 1) < 1e-12 and np.all(gs.probabilities > 0)
    assert gs.best_index == 1 == int(np.argmin(gs.costs))
    # each candidate's prediction is the single prediction for that goal
    for g, p, v in zip(goals, gs.predictions, gs.costs, strict=True):
        single = pred.predict(obs, goal=g, horizon_s=T / FPS)
        assert p.status == single.status == "solved"
        assert v == pytest.approx(single.cost, rel=1e-6, abs=1e-9)
        assert np.linalg.norm(p.key_joints["right_wrist"][-1] - g) < 0.01
    np.testing.assert_allclose(gs.probabilities, goal_probabilities(gs.costs, DEFAULT_TAU))
    assert gs.extra["warnings"] == []  # every candidate solved
    d = json.loads(json.dumps(gs.to_dict(), allow_nan=False))
    assert d["best_index"] == 1 and len(d["goal_probabilities"]) == 3
    assert d["best"]["goal"] == pytest.approx(goals[1].tolist())
    # the plot's title says which candidate it shows and how probable it is
    from trajopt_nlp.plotting import _status_line

    title = _status_line(gs.best)
    assert f"goal 1 of candidates 0–2 (as printed and in the JSON), P = {gs.probabilities[1]:.2f}" in title


@pytest.mark.data
def test_goal_set_rejects_bad_goals(pred) -> None:
    for bad in (np.zeros((0, 3)), np.zeros((2, 2)), np.array([[0, 0, np.inf]])):
        with pytest.raises(ValueError):
            predict_goal_set(pred, window(), bad, horizon_s=T / FPS)
    with pytest.raises(ValueError, match="not goal="):
        predict_goal_set(pred, window(), np.zeros((1, 3)), goal=np.zeros(3), horizon_s=T / FPS)


@pytest.mark.data
def test_a_posterior_over_unsolved_candidates_says_so(pred, caplog) -> None:
    """Candidates that end other than solved (here every one: a goal tolerance no solve meets) still get the
    posterior of their costs, but the set says, in its summary, JSON and log, that it compares best efforts
    (it gave P = 1.000 without a word)."""
    import logging

    obs = window()
    own = pred.predict(obs, horizon_s=T / FPS).key_joints["right_wrist"][-1]
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.goal_inference"):
        gs = predict_goal_set(pred, obs, np.stack([own + [0.1, 0, 0], own - [0.1, 0, 0]]), horizon_s=T / FPS,
                              goal_tol=1e-12)
    assert [p.status for p in gs.predictions] == ["goal_not_reached"] * 2
    assert abs(gs.probabilities.sum() - 1) < 1e-12
    (w,) = gs.extra["warnings"]
    assert w.startswith("no candidate was solved (goal 0 (goal_not_reached), goal 1 (goal_not_reached))")
    assert gs.to_dict()["warnings"] == [w] and f"warning: {w}" in gs.summary() and w in caplog.text
    # the JSON's top-level warnings also carry the most probable goal's own (a user found them only under best)
    rounded = predict_goal_set(pred, obs, np.stack([own + [0.1, 0, 0], own - [0.1, 0, 0]]), horizon_s=0.1)
    (r,) = [x for x in rounded.best.extra["warnings"] if "a horizon of 0.1 s" in x]
    assert r in rounded.to_dict()["warnings"] and r in rounded.to_dict()["best"]["warnings"]


def test_implausible_candidates_get_no_probability() -> None:
    v = np.array([5.0, 0.1, 3.0])
    p = goal_probabilities(v, 1.0, ["solved", "goal_unreachable", "solved"])
    assert p[1] == 0.0 and abs(p.sum() - 1) < 1e-12
    np.testing.assert_allclose(p[[0, 2]], goal_probabilities(v[[0, 2]], 1.0))
    np.testing.assert_allclose(goal_probabilities(v, 1.0, ["solver_failed"] * 3), np.full(3, 1 / 3))
    with pytest.raises(ValueError, match="statuses"):
        goal_probabilities(v, 1.0, ["solved"])


@pytest.mark.data
def test_laplace_log_dets_are_those_of_the_hand_jacobian_at_the_optimum(pred) -> None:
    """log det(I + λJJᵀ) of each candidate, J by central differences of the residual at the solve's optimum."""
    from types import SimpleNamespace

    from trajopt_nlp.predictor import DEFAULT_LAMBDA

    obs = window()
    own = pred.predict(obs, horizon_s=T / FPS).key_joints["right_wrist"][-1]
    goals = np.stack([own + [0.1, 0.0, 0.05], own + [-0.05, 0.1, 0.0]])
    win = SimpleNamespace(observed=obs, skeleton=pred.skeleton, predicted_s=T / FPS)
    dets = laplace_log_dets(pred, win, goals)
    _, task, p = pred.prepare(obs, goals[0], horizon_s=T / FPS)
    x = task.solver.solve(p).w
    nlp = pred.problem(pred.skeleton, task.spec)
    h = 1e-6
    def r(v: np.ndarray) -> np.ndarray:
        return np.asarray(nlp.residual_value(v, p)).ravel()

    jac = np.stack([(r(x + h * e) - r(x - h * e)) / (2 * h) for e in np.eye(x.size)], axis=1)
    assert len(dets) == 2 and np.all(np.isfinite(dets)) and min(dets) > 0
    assert dets[0] == pytest.approx(np.linalg.slogdet(np.eye(3) + DEFAULT_LAMBDA * jac @ jac.T)[1], rel=1e-5)


def test_a_goal_set_on_a_short_window_warns_once(pred, caplog) -> None:
    """One window, solved for each candidate: the too-few-frames warning is logged once, and every candidate's
    prediction carries it."""
    import logging

    short = window()[-5:]
    own = pred.predict(short, horizon_s=T / FPS).key_joints["right_wrist"][-1]
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.predictor"):
        caplog.clear()
        gs = predict_goal_set(pred, short, np.stack([own, own + 0.05, own - 0.05]), horizon_s=T / FPS)
    assert sum("observed frames" in r.getMessage() for r in caplog.records) == 1
    assert all(any("observed frames" in w for w in p.extra["warnings"]) for p in gs.predictions)


@pytest.mark.data
def test_an_online_goal_set_is_the_goal_set_of_each_window_warm_started(pred) -> None:
    """Each update of OnlineGoalSet is predict_goal_set on the window of the last frames (the same posterior and
    predictions, to the solver's stop), its solves warm-started from the previous frame's: fewer iterations."""
    from _goal_setup import START, clip_states

    from trajopt_nlp.online import OnlineGoalSet

    obs = window()
    own = pred.predict(obs, horizon_s=T / FPS).key_joints["right_wrist"][-1]
    goals = np.stack([own + [0.2, 0.0, 0.05], own + [0.0, 0.2, 0.05], own + [-0.15, -0.1, 0.0]])
    frames = clip_states()[START:START + len(obs) + 5]
    stream = OnlineGoalSet(pred, goals, horizon_s=T / FPS)
    assert stream.update(frames[0]) is None
    warm_it = cold_it = 0
    for k, f in enumerate(frames[1:], start=2):
        gs = stream.update(f)
        ref = predict_goal_set(pred, frames[max(0, k - len(obs)):k], goals, horizon_s=T / FPS)
        assert [p.status for p in gs.predictions] == [p.status for p in ref.predictions] == ["solved"] * 3
        np.testing.assert_allclose(gs.probabilities, ref.probabilities, atol=1e-3)
        for a, b in zip(gs.predictions, ref.predictions, strict=True):
            np.testing.assert_allclose(a.key_joints["right_wrist"], b.key_joints["right_wrist"], atol=1e-3)
        if k > 2:
            warm_it += sum(p.iterations for p in gs.predictions)
            cold_it += sum(p.iterations for p in ref.predictions)
    assert warm_it < cold_it
    with pytest.raises(ValueError, match="goals"):
        stream.set_goals(goals[:, :2])
    with pytest.raises(ValueError, match="tau"):
        OnlineGoalSet(pred, goals, tau=0.0)
    stream.set_goals(goals[:2])
    assert len(stream.update(frames[-1]).probabilities) == 2
