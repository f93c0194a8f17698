"""The floor term (trajopt_nlp.terms.Floor), added as a new kind of stage term: its value against Pinocchio's
ankle heights, its derivatives against central differences, the stage-assembled Hessian against CasADi's,
predictions that keep it (penalty and hard constraint) where the goal alone sinks the feet, and the CLI flag.
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest
from _goal_setup import START, gru_end, kinematics, window
from test_upright import FPS, HORIZON, _problem, predictor  # noqa: F401  (the fixture)

from trajopt_nlp.kinematics import ANKLE_FRAMES
from trajopt_nlp.solvers import CLEARANCE_TOL
from trajopt_nlp.terms import DEFAULT_FLOOR_SLACK, Floor, FloorTerm, LimitTerm, ObstacleTerm, WindowContext

pytestmark = pytest.mark.data


def test_the_term_is_each_ankles_height_over_the_level_by_pinocchio() -> None:
    km, sym = kinematics()
    fn = FloorTerm().function(sym)
    rng = np.random.default_rng(0)
    obs = window(START)[-1]
    theta = np.array([0.07])
    for _ in range(5):
        s = obs + 0.3 * rng.standard_normal(obs.size)
        z = km.frame_positions(s, list(ANKLE_FRAMES))[:, 2]  # Pinocchio, numpy
        np.testing.assert_allclose(np.asarray(fn(s, theta)).ravel(), z - 0.07, atol=1e-12)
        jac = ca.Function("j", [sym.s], [ca.jacobian(fn(sym.s, theta), sym.s)])(s).full()
        h = 1e-6
        fd = np.stack([(np.asarray(fn(s + h * e, theta)) - np.asarray(fn(s - h * e, theta))).ravel() / (2 * h)
                       for e in np.eye(s.size)], axis=1)
        np.testing.assert_allclose(jac, fd, atol=1e-7)
    # a skeleton whose feet are not named as such has no ankle frames: the term says what is missing
    from dataclasses import replace

    from _goal_setup import skeleton

    from trajopt_nlp.kinematics import KinematicModel, SymbolicKinematics

    ren = {"lfoot": "lpes", "rfoot": "rpes"}
    sk = skeleton()
    sk = replace(sk, name="no_ankles", bones=tuple(replace(b, name=ren.get(b.name, b.name),
                                                           parent=ren.get(b.parent, b.parent)) for b in sk.bones))
    bare = KinematicModel.from_skeleton(sk)
    assert not bare.has_frame("left_ankle")
    with pytest.raises(ValueError, match="needs the frames"):
        FloorTerm().function(SymbolicKinematics(bare))


def test_the_level_is_the_windows_floor_or_the_users() -> None:
    km, _ = kinematics()
    obs = window(START)
    last_low = km.lowest(obs[-1])
    ctx = WindowContext(None, obs[-1], km, floor=last_low - 0.01)
    assert Floor().values(ctx) == pytest.approx([last_low - 0.01 - DEFAULT_FLOOR_SLACK])
    assert Floor(ankle_height=last_low - 0.1, slack_m=0.0).values(ctx) == pytest.approx([last_low - 0.1])  # the user's
    # a user's floor above the feet as they stand now: the bound is lowered to contain the last observed pose, so
    # the solve does not lift the body in one step (as the joint limits contain it)
    assert Floor(ankle_height=last_low + 0.1).values(ctx) == pytest.approx([last_low])
    assert "is above the ankles' last observed height" in Floor(ankle_height=last_low + 0.1).start_warning(ctx)
    assert Floor().start_warning(ctx) is None and Floor(ankle_height=last_low).start_warning(ctx) is None
    with pytest.raises(ValueError, match="ankle frames"):
        Floor().values(WindowContext(None, obs[-1], km))  # a window without ankles gives no floor
    for bad in ({"slack_m": -0.01}, {"slack_m": float("nan")}, {"ankle_height": float("inf")}):
        with pytest.raises(ValueError):
            Floor(**bad)
    # the report: sinks measured by Pinocchio from the states (the prediction's and the GRU's apart), positive below
    low, gru_low = km.lowest(obs), km.lowest(obs[-1])
    rep = Floor(ankle_height=low + 0.03).report(ctx, obs, obs[-1:])
    assert rep["sink_m"] == pytest.approx(0.03) and rep["gru_sink_m"] == pytest.approx(low + 0.03 - gru_low)
    assert rep["bound_m"] == pytest.approx(min(low + 0.03 - DEFAULT_FLOOR_SLACK, last_low))
    above = Floor(ankle_height=low - 0.02).report(ctx, obs, obs)
    assert Floor.summary(rep).startswith("floor: the lowest ankle 3.0 cm below the floor's ankle height")
    assert Floor.summary(above) == ("floor: the lowest ankle 2.0 cm above the floor's ankle height (allowed 2.0 cm "
                                    "below; the GRU's 2.0 cm above)")


@pytest.mark.parametrize("formulation,inequality", [("multiple", "constraint"), ("multiple", "penalty")])
def test_stagewise_hessian_with_the_floor_term_equals_casadi_hessian(formulation, inequality) -> None:
    terms = (ObstacleTerm(("sphere",)), FloorTerm(), LimitTerm((8, 9)))
    nlp, model, canon, st = _problem(formulation, inequality, terms)
    km, _ = kinematics()
    rng = np.random.default_rng(5)
    level = km.frame_positions(canon[-1], list(ANKLE_FRAMES))[:, 2].min() - 0.02  # some steps below it
    p0 = nlp.parameters(st.h0, st.x0_n, gru_end(model, canon, HORIZON, "right_wrist"), 1000.0, st.offset_n,
                        {"obstacles": [0, 0, 1.0, 0.1, 0, 0, 0, 0.05], "floor": [level],
                         "joint_limits": [-1, -1, 1, 1]})
    x = nlp.initial_guess(p0) + 0.05 * rng.standard_normal(nlp.w.numel())
    p = nlp.pack(nlp.unpack(p0).replace(multipliers=rng.uniform(0, 2, nlp.n_clearances)))
    c = np.asarray(nlp.clearance(x, p))[nlp.term_rows["floor"]]
    assert c.shape == (len(ANKLE_FRAMES), HORIZON) and (c < 0).any() and (c > 0).any()
    lam_g = rng.standard_normal(nlp.ng)
    lag = 0.7 * nlp.nlp["f"] + ca.dot(ca.DM(lam_g), nlp.nlp["g"])
    ref = ca.Function("ref", [nlp.w, nlp.p], [ca.triu(ca.hessian(lag, nlp.w)[0])])(x, p).full()
    np.testing.assert_allclose(nlp.hess_lag(x, p, 0.7, lam_g).full(), ref, atol=1e-8 * np.abs(ref).max())


@pytest.mark.parametrize("solver", ["newton", "ipopt"])
def test_predict_keeps_the_ankles_up_where_the_goal_alone_sinks_them(predictor, solver) -> None:  # noqa: F811
    from _goal_setup import skeleton

    obs = window()
    kw = {"horizon_s": HORIZON / FPS, "skeleton": skeleton()}
    unc = predictor.predict(obs, **kw)
    goal = unc.key_joints["right_wrist"][-1] + np.array([0.05, 0.05, -0.5])  # down towards the floor
    floor = predictor.floor_height(skeleton(), obs)
    free = predictor.predict(obs, goal=goal, **kw)
    assert free.status == "solved"
    assert floor - min(free.key_joints[f][:, 2].min() for f in ANKLE_FRAMES) > 0.03  # it sinks
    res = predictor.predict(obs, goal=goal, solver=solver, terms=[Floor(slack_m=0.0)], **kw)
    assert res.status == "solved", res.message
    assert res.goal_error < 0.01
    lowest = min(res.key_joints[f][:, 2].min() for f in ANKLE_FRAMES)  # Pinocchio, world frame
    assert floor - lowest <= CLEARANCE_TOL
    rep = res.extra["floor"]
    assert rep["ankle_height_m"] == pytest.approx(floor) and rep["sink_m"] == pytest.approx(floor - lowest)
    gru_lowest = min(res.gru_key_joints[f][:, 2].min() for f in ANKLE_FRAMES)
    assert rep["gru_sink_m"] == pytest.approx(floor - gru_lowest) and rep["gru_sink_m"] > 0.0  # the GRU's own sinks
    assert res.to_dict()["floor"] == rep
    assert not any("floor's ankle height" in w for w in res.extra.get("warnings", []))
    # a floor given above the feet as they stand: solved from the observed pose, and the prediction says so
    high = predictor.predict(obs, goal=goal, solver=solver, terms=[Floor(ankle_height=floor + 0.3)], **kw)
    assert any("is above the ankles' last observed height" in w for w in high.extra["warnings"])


def test_predict_floor_flag(tmp_path, capsys) -> None:
    """--floor on the demo motion with the shipped model, a goal low in front of the hand, which the goal alone
    reaches with the ankles sunk."""
    from trajopt_nlp.cli import main

    goal = ["0.3", "-1.5", "0.35"]
    free, held = tmp_path / "free.json", tmp_path / "held.json"
    assert main(["predict", "--goal", *goal, "--json", str(free)]) == 0
    assert main(["predict", "--goal", *goal, "--floor", "--json", str(held)]) == 0
    out = json.loads(held.read_text())
    assert json.loads(free.read_text())["floor"] is None  # no term, no report
    kj = json.loads(free.read_text())["key_joints"]
    assert out["floor"]["ankle_height_m"] - min(min(p[2] for p in kj[f]) for f in ANKLE_FRAMES) > 0.04  # it sinks
    assert out["floor"]["sink_m"] <= DEFAULT_FLOOR_SLACK + CLEARANCE_TOL and out["solver"] == "newton"
    assert out["status"] == "solved" and out["goal_error_m"] < 0.01
    assert "floor: the lowest ankle" in capsys.readouterr().out
