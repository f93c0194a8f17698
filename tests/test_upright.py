"""The upright-hand stage term (trajopt_nlp.terms.Upright), added as a new kind of term touches nothing
but terms.py: its value against Pinocchio's rotation, its derivatives against central differences, the
stage-assembled Hessian against CasADi's, and predictions that keep it (penalty and hard constraint).

Also the generic part of the problem layer that every term goes through: the spec's and the
parameters' checks.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _goal_setup import START, exported, gru_end, initial_state, kinematics, make_model, window

from trajopt_nlp.canonical import BaseFrame
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.nlp import GoalNLP, ProblemSpec
from trajopt_nlp.terms import LimitTerm, ObstacleTerm, Upright, UprightTerm, WindowContext

pytestmark = pytest.mark.data

HORIZON = 6
FPS = 24.0


UPRIGHT = (UprightTerm("right_wrist"),)


def _problem(formulation: str = "single", inequality: str = "penalty", terms=UPRIGHT):
    model = make_model("damped", horizon=HORIZON)
    canon = BaseFrame.of_state(window(START)[-1], "yaw_translation").to_canonical(window(START))
    dec = exported(model)
    metric = DeltaMetric.identity(model.cfg.state_dim)
    spec = ProblemSpec(HORIZON, "right_wrist", formulation, "penalty", metric.name, metric.ramp, terms, inequality)
    nlp = GoalNLP(dec.step, kinematics()[1], model.mean.numpy(), model.std.numpy(), spec,
                  rollout=dec.rollout(HORIZON) if formulation == "single" else None, metric=metric)
    return nlp, model, canon, initial_state(model, canon)


def test_the_term_is_the_tilt_of_the_observed_up_direction_by_pinocchio() -> None:
    km, sym = kinematics()
    fn = UprightTerm("right_wrist").function(sym)
    rng = np.random.default_rng(0)
    obs = window(START)[-1]
    phi = np.radians(25.0)
    req = Upright("right_wrist", 25.0)
    theta = req.values(WindowContext(None, obs, km))
    assert theta[3] == pytest.approx(np.cos(phi) / np.sin(phi))
    # no tilt at the observed frame: c = (1 - cos φ) / sin φ
    assert float(fn(obs, theta)) == pytest.approx((1.0 - np.cos(phi)) / np.sin(phi), abs=1e-12)
    a = req.axis(km, obs)
    for _ in range(5):
        s = obs + 0.3 * rng.standard_normal(obs.size)
        tilt = np.radians(req.tilts_deg(km, s[None], a)[0])  # Pinocchio's rotation, numpy
        assert float(fn(s, theta)) == pytest.approx((np.cos(tilt) - np.cos(phi)) / np.sin(phi), abs=1e-10)
        # near the boundary c reads as an angle, φ − tilt (rad), so tolerances mean the same at any φ
        near = Upright("right_wrist", np.degrees(tilt) + 0.5).values(WindowContext(None, obs, km))
        assert float(fn(s, near)) == pytest.approx(np.radians(0.5), rel=0.02)
        # the derivative of c(s) against central differences
        jac = ca.Function("j", [sym.s], [ca.jacobian(fn(sym.s, theta), sym.s)])(s).full().ravel()
        h = 1e-6
        fd = np.array([(float(fn(s + h * e, theta)) - float(fn(s - h * e, theta))) / (2 * h) for e in np.eye(s.size)])
        np.testing.assert_allclose(jac, fd, atol=1e-7)


def test_the_upright_axis_is_the_same_in_the_world_and_the_canonical_frame() -> None:
    km, _ = kinematics()
    obs = window(START)[-1]
    base = BaseFrame.of_state(obs, "yaw_translation")
    req = Upright("right_wrist")
    world = req.values(WindowContext(None, obs, km))
    canon = req.values(WindowContext(base, base.to_canonical(obs[None])[0], km))
    np.testing.assert_allclose(world, canon, atol=1e-12)  # a yaw keeps the vertical


@pytest.mark.parametrize("formulation,inequality", [("multiple", "constraint"), ("multiple", "penalty"),
                                                    ("ocp", "constraint")])
def test_stagewise_hessian_with_the_upright_term_equals_casadi_hessian(formulation, inequality) -> None:
    terms = (ObstacleTerm(("sphere",)), UprightTerm("right_wrist"), LimitTerm((8, 9)))
    nlp, model, canon, st = _problem(formulation, inequality, terms)
    km, _ = kinematics()
    rng = np.random.default_rng(4)
    theta = Upright("right_wrist", 5.0).values(WindowContext(None, canon[-1], km))
    p0 = nlp.parameters(st.h0, st.x0_n, gru_end(model, canon, HORIZON, "right_wrist"), 1000.0, st.offset_n,
                        {"obstacles": [0, 0, 1.0, 0.1, 0, 0, 0, 0.05], "upright": theta,
                         "joint_limits": [-1, -1, 1, 1]})
    x = nlp.initial_guess(p0) + 0.05 * rng.standard_normal(nlp.w.numel())
    p = nlp.pack(nlp.unpack(p0).replace(multipliers=rng.uniform(0, 2, nlp.n_clearances)))
    c = np.asarray(nlp.clearance(x, p))[nlp.term_rows["upright"]]
    assert c.shape == (1, HORIZON) and (c < 0).any()  # some steps tilt more than 5 degrees
    lam_g = rng.standard_normal(nlp.ng)
    lag = 0.7 * nlp.nlp["f"] + ca.dot(ca.DM(lam_g), nlp.nlp["g"])
    ref = ca.Function("ref", [nlp.w, nlp.p], [ca.triu(ca.hessian(lag, nlp.w)[0])])(x, p).full()
    np.testing.assert_allclose(nlp.hess_lag(x, p, 0.7, lam_g).full(), ref, atol=1e-8 * np.abs(ref).max())


@pytest.fixture(scope="module")
def predictor(tmp_path_factory):
    from _goal_setup import clip_states, skeleton

    from trajopt_nlp.checkpoint import save_checkpoint
    from trajopt_nlp.data import Motion
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.stats import training_statistics

    model = make_model("position", horizon=HORIZON)
    noise, stats = training_statistics(model, [Motion(skeleton(), FPS, clip_states(), "clip")], "test clip")
    path = save_checkpoint(tmp_path_factory.mktemp("m") / "m.pt", model, skeleton(), noise=noise, stats=stats)
    return Predictor.load(path, export_variant="mx")


@pytest.mark.parametrize("solver", ["newton", "ipopt"])
def test_predict_keeps_the_hand_upright_and_still_reaches_the_goal(predictor, solver) -> None:
    obs = window()
    unc = predictor.predict(obs, horizon_s=HORIZON / FPS)
    goal = unc.key_joints["right_wrist"][-1] + np.array([0.15, 0.1, 0.12])
    free = predictor.predict(obs, goal=goal, horizon_s=HORIZON / FPS, terms=[Upright(max_tilt_deg=90.0)])
    tilt = free.extra["upright"]["max_tilt_deg"]
    assert tilt > 10.0  # the free reach turns the hand
    limit = 0.5 * tilt
    res = predictor.predict(obs, goal=goal, horizon_s=HORIZON / FPS, solver=solver,
                            terms=[Upright(max_tilt_deg=limit)])
    assert res.status == "solved", res.message
    assert res.goal_error < 0.01
    rep = res.extra["upright"]
    assert rep["limit_deg"] == limit and rep["max_tilt_deg"] <= limit + 0.05  # by Pinocchio, not the solver
    assert rep["gru_max_tilt_deg"] == pytest.approx(free.extra["upright"]["gru_max_tilt_deg"])


def test_terms_combine_with_obstacles_and_limits_in_one_prediction(predictor) -> None:
    from trajopt_nlp.terms import Obstacle

    obs = window()
    goal = predictor.predict(obs, horizon_s=HORIZON / FPS).key_joints["right_wrist"][-1] + np.array([0.15, 0.1, 0.12])
    res = predictor.predict(obs, goal=goal, horizon_s=HORIZON / FPS, joint_limits=True,
                            obstacles=[Obstacle("sphere", (50.0, 50.0, 50.0, 0.1))], terms=[Upright(max_tilt_deg=60)])
    assert res.status == "solved", res.message
    assert {"obstacles", "joint_limits", "upright"} <= set(res.extra)
    assert res.extra["upright"]["max_tilt_deg"] <= 60.05
    assert res.to_dict()["upright"] == res.extra["upright"]  # every term's report is in the JSON
    with pytest.raises(ValueError, match="give a goal"):  # terms are never silently dropped
        predictor.predict(obs, horizon_s=HORIZON / FPS, terms=[Upright()])
    left = predictor.predict(obs, goal=goal - np.array([0.4, 0.0, 0.0]), hand="left", horizon_s=HORIZON / FPS,
                             terms=[Upright(max_tilt_deg=60)])
    assert left.extra["upright"]["frame"] == "left_hand"  # the palm of the reaching hand


def test_predict_batch_takes_stage_terms_like_predict(predictor) -> None:
    """predict_batch with stage terms: each window (here one window for two goals) is the predict() with them,
    report included; bad goal shapes are still refused."""
    obs = window()
    hand = predictor.predict(obs, horizon_s=HORIZON / FPS).key_joints["right_wrist"][-1]
    goals = hand + np.array([[0.15, 0.1, 0.12], [0.1, -0.1, 0.05]])
    kw = {"horizon_s": HORIZON / FPS, "joint_limits": True, "terms": [Upright(max_tilt_deg=60)]}
    batch = predictor.predict_batch(obs, goals, **kw)
    assert len(batch) == 2
    for g, b in zip(goals, batch, strict=True):
        one = predictor.predict(obs, goal=g, **kw)
        assert b.status == one.status == "solved"
        np.testing.assert_allclose(b.states, one.states, atol=1e-9)
        assert b.extra["upright"] == one.extra["upright"] and "joint_limits" in b.extra
    with pytest.raises(ValueError, match="goals must be"):
        predictor.predict_batch([obs, obs], goals[:1], **kw)


def test_the_problem_layer_checks_its_terms() -> None:
    with pytest.raises(ValueError, match="one term of each kind"):
        ProblemSpec(4, "right_wrist", terms=(UprightTerm("right_wrist"), UprightTerm("left_wrist")))
    with pytest.raises(ValueError, match="StageTerm"):
        ProblemSpec(4, "right_wrist", terms=("sphere",))
    with pytest.raises(ValueError, match="obstacle kinds"):
        ObstacleTerm(("cone",))
    with pytest.raises(ValueError, match="max_tilt_deg"):
        Upright(max_tilt_deg=0.0)
    km, _ = kinematics()
    assert Upright().for_hand("left_wrist", km) == Upright("left_hand")  # the reaching hand's palm, unless given
    assert Upright("head").for_hand("left_wrist", km) == Upright("head")
    with pytest.raises(ValueError, match="without a frame"):
        _ = Upright().term
    nlp, model, canon, st = _problem()
    goal = gru_end(model, canon, HORIZON, "right_wrist")
    with pytest.raises(ValueError, match="numbers given for"):
        nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n)  # the term's numbers are missing
    with pytest.raises(ValueError, match="takes 4 numbers"):
        nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, {"upright": [0, 0, 1]})
    p = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, {"upright": [0, 0, 1, 0.5]})
    assert list(nlp.term_values(nlp.unpack(p), "upright")) == [0, 0, 1, 0.5]
    with pytest.raises(ValueError, match="no term 'obstacles'"):
        nlp.with_term(nlp.unpack(p), "obstacles", [0.0])
    with pytest.raises(ValueError, match="no frame|does not exist"):
        _problem(terms=(UprightTerm("no_such_frame"),))
