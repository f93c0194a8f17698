"""Single-precision weight products in the default solve (ProblemSpec.precision, Predictor(precision=...)), on the
shipped model and the demo window: where they are used, how noisy the objective is, and that the prediction is
the float64 one to the practical tolerance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trajopt_nlp.demo import demo_motion
from trajopt_nlp.export import OBJECTIVE_ROUNDING
from trajopt_nlp.nlp import ProblemSpec
from trajopt_nlp.predictor import Predictor
from trajopt_nlp.solvers import KEY_JOINT_TOL, GaussNewton, largest_move, make_solver
from trajopt_nlp.terms import LimitTerm


@pytest.fixture(scope="module")
def demo():
    pred = Predictor.load()
    assert pred.decoder.fused  # the compiled kernel: what the single precision lives in
    m = demo_motion().resample(pred.fps)
    obs = m.states[-24:]
    return pred, m.skeleton, obs, pred.default_goal(obs, m.skeleton)


def _problems(pred: Predictor, sk, obs, goal):
    """The default solve's problem in both precisions, with its parameters."""
    win, task, prm = pred.prepare(obs, goal, sk)
    return {prec: pred.problem(win.skeleton, dataclasses.replace(task.spec, precision=prec))
            for prec in ("double", "single")}, prm, task


def test_the_default_solve_is_single_precision_and_everything_else_double(demo) -> None:
    pred, sk, obs, goal = demo
    assert pred.prepare(obs, goal, sk).task.spec.precision == "single"
    assert pred.prepare(obs, goal, sk, solver="gauss-newton").task.spec.precision == "single"
    assert pred.prepare(obs, goal, sk, stop="strict").task.spec.precision == "double"
    assert pred.prepare(obs, goal, sk, solver="newton").task.spec.precision == "double"
    assert pred.prepare(obs, goal, sk, solver="ipopt").task.spec.precision == "double"
    problems, _, task = _problems(pred, sk, obs, goal)
    assert problems["single"].precision == "single" and problems["double"].precision == "double"
    assert problems["single"].v_rounding == OBJECTIVE_ROUNDING["single"] > problems["double"].v_rounding
    exact = Predictor(pred.ck, precision="double")
    assert exact.prepare(obs, goal, sk).task.spec.precision == "double"
    with pytest.raises(ValueError, match="precision"):
        Predictor(pred.ck, precision="half")


def test_the_objective_scatters_below_its_rounding_level(demo) -> None:
    """V(w + dw) − V(w) − ∇V·dw for perturbations far below a step (the second-order term is ~1e-18): pure
    rounding, which the solvers' acceptance tests must not mistake for a change. Near the optimum, where it
    matters. The single-precision scatter is above the float64 level (the level it needs is its own)."""
    pred, sk, obs, goal = demo
    problems, prm, task = _problems(pred, sk, obs, goal)
    w = task.solver.solve(prm).w
    rng = np.random.default_rng(0)
    scatter = {}
    for prec, nlp in problems.items():
        out = nlp.gauss_newton_numeric(w, prm)
        v, g = float(out[4][0, 0]), out[5].ravel()
        dev = []
        for _ in range(30):
            dw = rng.standard_normal(w.size) * 1e-9
            dev.append(abs(float(nlp.gauss_newton_numeric(w + dw, prm)[4][0, 0]) - v - 2 * g @ dw))
        scatter[prec] = max(dev) / max(abs(v), 1.0)
        assert scatter[prec] <= nlp.v_rounding, prec
    assert scatter["single"] > OBJECTIVE_ROUNDING["double"]


def test_the_gauss_newton_function_is_the_gauss_newton_step(demo) -> None:
    """GoalNLP.gauss_newton: V = ‖w‖² + λ‖r‖², g = w + λJᵀr, and the step solves (I + λJᵀJ) Δ = −g, from the
    residual and Jacobian of the same call; J the same as the iterate Function's."""
    pred, sk, obs, goal = demo
    problems, prm, _ = _problems(pred, sk, obs, goal)
    lam = problems["double"].unpack(prm).lam
    w = np.random.default_rng(1).standard_normal(problems["double"].w.numel()) * 0.05
    for prec, nlp in problems.items():
        r, jac, kp, states, v, g, step = nlp.gauss_newton_numeric(w, prm)
        r, g, step = r.ravel(), g.ravel(), step.ravel()
        it = nlp.iterate_numeric(w, prm)
        np.testing.assert_allclose(jac, it[1], rtol=0, atol=1e-12 * np.abs(jac).max())
        np.testing.assert_allclose(kp, it[2], atol=1e-12)
        assert float(v[0, 0]) == pytest.approx(w @ w + lam * r @ r, rel=1e-12)
        np.testing.assert_allclose(g, w + lam * jac.T @ r, atol=1e-10 * np.abs(g).max())
        lhs = step + lam * jac.T @ (jac @ step)
        assert np.abs(lhs + g).max() <= 1e-9 * np.abs(g).max(), prec
        assert g @ step < 0  # a descent direction


def test_single_precision_predictions_are_the_double_ones_to_the_practical_tolerance(demo) -> None:
    """The same demo reach, default solve, in float32 products and in float64: both solved, the key joints the
    same to well under the practical stop's 1 mm contract, and the float32 one found in as many iterates."""
    pred, sk, obs, goal = demo
    exact = Predictor(pred.ck, precision="double")
    fast, ref = pred.predict(obs, goal=goal, skeleton=sk), exact.predict(obs, goal=goal, skeleton=sk)
    assert fast.status == ref.status == "solved"
    assert (fast.to_dict()["precision"], ref.to_dict()["precision"]) == ("single", "double")  # said in the JSON
    assert fast.extra["evaluations"] <= ref.extra["evaluations"] + 1
    for name in ref.key_joints:
        assert np.linalg.norm(fast.key_joints[name] - ref.key_joints[name], axis=-1).max() < 1e-3, name
    # the GRU's own prediction, reported beside it, stays float64: bit-equal
    np.testing.assert_array_equal(fast.gru_states, ref.gru_states)
    # and both stopped where a full step moves no key joint by more than the tolerance
    problems, prm, _ = _problems(pred, sk, obs, goal)
    for res, nlp in ((fast, problems["single"]), (ref, problems["double"])):
        w = nlp.metric.whiten(np.asarray(res.delta)).ravel()
        out = nlp.gauss_newton_numeric(w, prm)
        moved = largest_move(nlp.value_numeric(w + out[6].ravel(), prm)[1], out[2])
        assert moved < 10 * KEY_JOINT_TOL


def test_single_precision_serves_the_practical_gauss_newton_only(demo) -> None:
    pred, sk, obs, goal = demo
    problems, _, _ = _problems(pred, sk, obs, goal)
    single = problems["single"]
    with pytest.raises(ValueError, match="practical stop"):
        GaussNewton(single, stop="strict")
    for name in ("newton", "ipopt", "scipy-lbfgsb"):
        with pytest.raises(ValueError, match="float64"):
            make_solver(single, name)
    make_solver(single, "gauss-newton-anderson", stop="practical")
    with pytest.raises(ValueError, match="precision"):
        ProblemSpec(4, "right_wrist", precision="half")
    for bad in ({"formulation": "multiple"}, {"constraint": "hard"},
                {"terms": (LimitTerm((0,)),)}):
        with pytest.raises(ValueError, match="single-shooting penalty problem"):
            ProblemSpec(4, "right_wrist", precision="single", **bad)


def test_the_cli_says_and_takes_the_precision(tmp_path) -> None:
    """``trajopt-nlp predict --precision double``: float64 in the JSON; the default's JSON says single."""
    import json

    from trajopt_nlp.cli import main
    from trajopt_nlp.demo import DEMO_AMC

    for flag, want in ((["--precision", "double"], "double"), ([], "single")):
        js = tmp_path / f"{want}.json"
        assert main(["predict", str(DEMO_AMC), "--json", str(js), *flag]) == 0
        out = json.loads(js.read_text())
        assert (out["precision"], out["status"]) == (want, "solved")


@pytest.mark.parametrize("trial", [True, False])
def test_the_practical_stop_ends_below_the_gradient_noise(demo, trial: bool) -> None:
    """With float32 products the gradient stalls at its rounding floor (~1e-4 here), above any first-order
    tolerance, while Anderson's extrapolations keep being accepted as 'no change beyond rounding' without being
    full steps: the solve must still end by the practical stop (a plain step after an extrapolation that moved
    the key joints below the tolerance), with or without the last-step trial."""
    pred, sk, obs, goal = demo
    problems, prm, _ = _problems(pred, sk, obs, goal)
    res = make_solver(problems["single"], "gauss-newton-anderson", stop="practical", last_step_trial=trial,
                      max_iter=40).solve(prm)
    assert res.status == "solved" and res.message.startswith("converged: a full step"), res.message
    assert res.extra["evaluations"] <= 15


def test_a_float32_rollout_that_fails_to_build_leaves_a_float64_problem_labelled_so(demo, monkeypatch) -> None:
    """The rollout's library compiles per horizon on first use: if that build fails, the problem is the float64 one,
    says so, and the next spec asks for float64 (no 'single' label on a float64 rollout)."""
    from trajopt_nlp import export

    pred, sk, obs, goal = demo
    orig = export._FusedStep.rollout

    def fail_single(self, steps):
        if self.precision == "single":
            raise RuntimeError("simulated: the float32 rollout did not compile")
        return orig(self, steps)

    monkeypatch.setattr(export._FusedStep, "rollout", fail_single)
    fresh = Predictor(pred.ck)
    with pytest.warns(RuntimeWarning, match="single-precision step unavailable"):
        res = fresh.predict(obs, goal=goal, skeleton=sk)
    assert res.status == "solved" and res.to_dict()["precision"] == "double"
    assert fresh.decoder.fused and not fresh.decoder.has_fused("single")
    task = fresh.prepare(obs, goal, sk).task
    assert task.spec.precision == "double"
    nlp = fresh.problem(sk, task.spec)
    assert nlp.precision == "double" and nlp.first_order_rollout is not None  # the float64 fused rollout
    assert fresh.predict(obs, goal=goal, skeleton=sk).to_dict()["precision"] == "double"
