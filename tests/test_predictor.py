"""The Python API end to end: ``Predictor.load(checkpoint).predict(...)``.

A random-weight GRU (H=16) on the real HDM05 skeleton, saved with ``save_checkpoint`` and loaded
back; the observed window is a real clip (see ``_goal_setup``). Oracles: the in-memory torch model
(``predict_world``, ``decode`` with the returned δ), the numpy skeleton FK (not the Pinocchio /
CasADi kinematics the predictor uses) and a rigid transform written out in ``_goal_setup``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import replace

import numpy as np
import pytest
from _data import require_data
from _goal_setup import (
    CLIP,
    FPS,
    N_OBS,
    START,
    assert_same_states,
    base_frame_of,
    clip_states,
    frame_position,
    make_model,
    rigid,
    rigid_point,
    skeleton,
    torch_rollout,
    window,
)

from trajopt_nlp.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from trajopt_nlp.data import Motion, load_motion
from trajopt_nlp.data.skeleton import Bone, Skeleton
from trajopt_nlp.kinematics import HAND_FRAMES, KEY_FRAMES, skeleton_fk
from trajopt_nlp.model import GRUConfig, MotionGRU
from trajopt_nlp.nlp import ProblemSpec
from trajopt_nlp.predictor import (
    ALL_SOLVERS,
    DEFAULT_LAMBDA,
    DEFAULT_METRIC,
    DEFAULT_RAMP,
    DEFAULT_SOLVER,
    STOP_RULE_SOLVERS,
    Prediction,
    Predictor,
)
from trajopt_nlp.solvers import make_solver
from trajopt_nlp.stats import training_statistics

pytestmark = pytest.mark.data

T = 6  # predicted frames
HORIZON_S = T / FPS
SHIFT_W = np.array([0.08, 0.10, 0.09])  # goal = the GRU's own hand end + this (world frame, ~16 cm)
YAW, MOVE = 0.9, np.array([1.3, -2.1, 0.0])  # the rigid motion of the invariance tests
#: the default solver and the other single-shooting Newton-type ones (cheap to build)
NEWTON_TYPE = tuple(dict.fromkeys(s for s in (DEFAULT_SOLVER, "newton", "gauss-newton") if s in ALL_SOLVERS))


@pytest.fixture(scope="module")
def model() -> MotionGRU:
    return make_model("position", horizon=T)


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory: pytest.TempPathFactory, model: MotionGRU):
    # with its training statistics (from the test clip), so the default δ metric applies
    motions = [Motion(skeleton(), FPS, clip_states(), "clip")]
    noise, stats = training_statistics(model, motions, "test clip")
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny_gru.pt", model, skeleton(),
                           info={"note": "random weights, for tests"}, noise=noise, stats=stats)


@pytest.fixture(scope="module")
def pred(ckpt_path) -> Predictor:
    return Predictor.load(ckpt_path, export_variant="mx")


@pytest.fixture(scope="module")
def obs() -> np.ndarray:
    return window()


@pytest.fixture(scope="module")
def unconditioned(pred: Predictor, obs: np.ndarray):
    return pred.predict(obs, horizon_s=HORIZON_S)


def reachable_goal(unconditioned, frame: str = "right_wrist") -> np.ndarray:
    """The GRU's own end position of ``frame`` moved by :data:`SHIFT_W`."""
    return unconditioned.key_joints[frame][-1] + SHIFT_W


def fk_end(states: np.ndarray, frame: str) -> np.ndarray:
    return frame_position(states[-1:], frame)[0]


# ============================================================================ 7. the Prediction object
def test_checkpoint_round_trip(ckpt_path, model: MotionGRU) -> None:
    ck = load_checkpoint(ckpt_path)
    assert ck.fps == FPS and ck.layout.dim == 62 and ck.info["note"].startswith("random")
    assert ck.skeleton.same_structure(skeleton())
    for k, v in model.state_dict().items():
        np.testing.assert_array_equal(ck.model.state_dict()[k].double().numpy(), v.double().numpy(), err_msg=k)


def test_unconditioned_prediction_is_the_models(unconditioned, model: MotionGRU, obs: np.ndarray) -> None:
    p = unconditioned
    assert p.status == "unconditioned" and p.success and p.goal is None and p.delta is None
    assert p.states.shape == (T, 62) and p.gru_states.shape == (T, 62)
    np.testing.assert_allclose(p.times, np.arange(1, T + 1) / FPS)
    # the in-memory torch model on the same world-frame window (its own canonicalisation)
    expected = model.predict_world(obs[None], T)[0]
    assert_same_states(p.states, expected, atol=1e-10)
    assert_same_states(p.gru_states, expected, atol=1e-10)
    assert not np.allclose(p.states[-1], obs[-1], atol=1e-3)  # it moves
    # key joints: every key frame, [T, 3], at the numpy-FK positions of the states
    assert set(p.key_joints) == set(KEY_FRAMES)
    for f, xyz in p.key_joints.items():
        assert xyz.shape == (T, 3)
        np.testing.assert_allclose(xyz, frame_position(p.states, f), atol=1e-9, err_msg=f)
        np.testing.assert_allclose(p.gru_key_joints[f], xyz, atol=1e-12)


def test_to_dict_is_json(unconditioned, pred: Predictor, obs: np.ndarray) -> None:
    for p in (unconditioned, pred.predict(obs, goal=reachable_goal(unconditioned), horizon_s=HORIZON_S)):
        d = json.loads(json.dumps(p.to_dict(), allow_nan=False))
        assert d["status"] == p.status and d["fps"] == FPS
        np.testing.assert_allclose(np.array(d["states"]), p.states, rtol=0, atol=0)
        np.testing.assert_allclose(np.array(d["times_s"]), p.times)
        assert set(d["key_joints"]) == set(p.key_joints)
        assert np.array(d["key_joints"]["right_wrist"]).shape == (T, 3)
        if p.goal is not None:
            assert d["hand_frame"] == "right_wrist" and d["goal_error_m"] == p.goal_error
            assert np.array(d["delta"]).shape == (T, 62)
        assert isinstance(p.summary(), str)


def test_goal_conditioned_states_are_the_gru_rollout_with_delta(pred: Predictor, unconditioned, model: MotionGRU,
                                                                 obs: np.ndarray) -> None:
    """states = decoder rolled out with the returned δ (torch), gru_states = the same with δ = 0."""
    p = pred.predict(obs, goal=reachable_goal(unconditioned), horizon_s=HORIZON_S)
    assert p.status == "solved", p.message
    assert p.delta.shape == (T, 62) and np.abs(p.delta).max() > 1e-3
    yaw, t = base_frame_of(obs[-1])
    local = obs.copy()
    local[:, 0:3] -= t
    canon = rigid(local, -yaw, np.zeros(3))
    world = rigid(torch_rollout(model, canon, p.delta, T), yaw, t)
    assert_same_states(p.states, world, atol=1e-9)
    assert_same_states(p.gru_states, rigid(torch_rollout(model, canon, None, T), yaw, t), atol=1e-10)
    assert_same_states(p.gru_states, unconditioned.states, atol=1e-12)
    # δ_k acts from step k on (so the first step may differ already): δ cut after step k leaves 1..k as they are
    k = 2
    cut = p.delta.copy()
    cut[k:] = 0.0
    partial = rigid(torch_rollout(model, canon, cut, T), yaw, t)
    assert_same_states(partial[:k], p.states[:k], atol=1e-9)
    assert np.abs(partial[k:] - p.states[k:]).max() > 1e-3
    diff = np.abs(p.states - p.gru_states).max(axis=1)
    assert np.all(diff > 0)
    assert np.linalg.norm(p.key_joints["right_wrist"][-1] - p.gru_key_joints["right_wrist"][-1]) > 0.1


# ============================================================================ 5. reaching the goal
@pytest.mark.parametrize(("constraint", "solver"), [(c, s) for s in NEWTON_TYPE for c in ("hard", "penalty")]
                         + [("penalty", "scipy-lbfgsb"), ("penalty", "torch-lbfgs")])
def test_reachable_goal_is_reached_within_1cm(pred: Predictor, unconditioned, obs: np.ndarray, constraint: str,
                                              solver: str) -> None:
    goal = reachable_goal(unconditioned)
    assert np.linalg.norm(goal - unconditioned.key_joints["right_wrist"][-1]) > 0.1
    # torch's L-BFGS ends on its own tests (no progress) a little above 1e-6 at λ = 1e5; it counts as
    # converged only when the gradient at its end passes the tolerance, so give it one it can meet
    tol = 1e-5 if solver == "torch-lbfgs" else 1e-6
    p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, constraint=constraint, solver=solver, tol=tol)
    assert p.status == "solved", p.message
    assert p.success and p.solver == solver and p.hand_frame == "right_wrist"
    end = fk_end(p.states, "right_wrist")  # numpy FK of the returned states
    err = np.linalg.norm(end - goal)
    assert err <= 0.01
    assert p.goal_error == pytest.approx(err, abs=1e-9)
    np.testing.assert_allclose(p.key_joints["right_wrist"][-1], end, atol=1e-9)
    if constraint == "hard":
        assert err < 1e-4
    else:  # the default λ
        assert err > 1e-6  # a penalty: close, not exact
    metric = pred.metric(pred.default_metric, DEFAULT_RAMP)  # V = ‖δ‖² in the default metric + λ‖r‖²
    assert pred.default_metric == DEFAULT_METRIC != "identity"
    assert p.cost == pytest.approx(metric.cost(p.delta) + (DEFAULT_LAMBDA * err ** 2 if constraint == "penalty"
                                                           else 0.0), rel=1e-6)


def test_goal_tolerance_decides_the_goal_status_both_ways(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    """A tolerance above the achieved error reports solved, one below it goal_not_reached (not just one way)."""
    goal = reachable_goal(unconditioned)
    p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, lam=1.0)  # a weak goal weight: a visible miss
    assert 1e-3 < p.goal_error
    loose = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, lam=1.0, goal_tol=2 * p.goal_error)
    tight = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, lam=1.0, goal_tol=0.5 * p.goal_error)
    assert loose.status == "solved", loose.message
    assert tight.status == "goal_not_reached" and f"tolerance {0.5 * p.goal_error}" in tight.message
    np.testing.assert_array_equal(loose.states, tight.states)


def test_solve_status_rule() -> None:
    from trajopt_nlp.solvers import solve_status

    assert solve_status(False, True, False, 0.0) == "solver_failed"
    assert solve_status(True, True, False, 0.02) == "goal_not_reached"
    assert solve_status(True, False, True, 0.02) == "goal_not_reached"  # the goal is reported first
    assert solve_status(True, False, True, 0.001) == "max_iter"
    assert solve_status(True, False, False, 0.001) == "solver_failed"
    assert solve_status(True, True, False, 0.001) == "solved"
    assert solve_status(True, True, False, 0.02, goal_tol=0.05) == "solved"


def test_solvers_agree_through_the_predictor(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    goal = reachable_goal(unconditioned)
    ps = {s: pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver=s, tol=1e-5 if s == "torch-lbfgs" else 1e-6)
          for s in (*NEWTON_TYPE, "scipy-lbfgsb", "ipopt-lbfgs", "torch-lbfgs", "torch-gauss-newton")}
    ref = ps[DEFAULT_SOLVER]
    for s, p in ps.items():
        assert p.status == "solved", (s, p.message)
        assert p.cost == pytest.approx(ref.cost, rel=1e-5), s
        assert np.abs(p.delta - ref.delta).max() < 1e-4, s


def test_left_hand_and_other_frames(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    goal = reachable_goal(unconditioned, "left_wrist")
    p = pred.predict(obs, goal=goal, hand="left", horizon_s=HORIZON_S, constraint="hard")
    assert p.status == "solved" and p.hand_frame == HAND_FRAMES["left"] == "left_wrist"
    assert np.linalg.norm(fk_end(p.states, "left_wrist") - goal) < 1e-4
    # the right hand was not the target: it is not at the goal
    assert np.linalg.norm(fk_end(p.states, "right_wrist") - goal) > 0.1

    # any semantic frame of the model, also one outside the key joints (the right hand tip)
    tip = fk_end(unconditioned.states, "right_hand") + SHIFT_W
    p2 = pred.predict(obs, goal=tip, frame="right_hand", horizon_s=HORIZON_S, constraint="hard")
    assert p2.status == "solved" and p2.hand_frame == "right_hand"
    assert np.linalg.norm(fk_end(p2.states, "right_hand") - tip) < 1e-4
    assert p2.goal_error < 1e-4

    with pytest.raises(ValueError, match="hand"):
        pred.predict(obs, goal=goal, hand="middle", horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="frame"):
        pred.predict(obs, goal=goal, frame="left_antenna", horizon_s=HORIZON_S)


def test_default_export_variant_gives_the_same_prediction(ckpt_path, pred: Predictor, unconditioned,
                                                          obs: np.ndarray, tmp_path, monkeypatch) -> None:
    """The compiled default variant ('kernel', or its 'blas' fallback) vs 'mx', with the default λ."""
    monkeypatch.setenv("TRAJOPT_NLP_CACHE", str(tmp_path))  # compiled kernels go to a per-test folder
    default = Predictor.load(ckpt_path)
    assert default.decoder.variant in ("kernel", "blas")
    goal = reachable_goal(unconditioned)
    a = default.predict(obs, goal=goal, horizon_s=HORIZON_S)
    b = pred.predict(obs, goal=goal, horizon_s=HORIZON_S)
    assert a.status == "solved" and a.goal_error <= 0.01
    np.testing.assert_allclose(a.delta, b.delta, atol=1e-8)
    assert_same_states(a.states, b.states, atol=1e-9)
    assert_same_states(default.predict(obs, horizon_s=HORIZON_S).states, unconditioned.states, atol=1e-12)


# ============================================================================ 8. the canonical frame
def test_unconditioned_prediction_moves_with_the_person(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    moved = pred.predict(rigid(obs, YAW, MOVE), horizon_s=HORIZON_S)
    assert_same_states(moved.states, rigid(unconditioned.states, YAW, MOVE), atol=1e-9)
    for f in KEY_FRAMES:
        np.testing.assert_allclose(moved.key_joints[f], rigid_point(unconditioned.key_joints[f], YAW, MOVE),
                                   atol=1e-9, err_msg=f)


@pytest.mark.parametrize("constraint", ["penalty", "hard"])
def test_goal_conditioned_prediction_moves_with_the_person(pred: Predictor, unconditioned, obs: np.ndarray,
                                                           constraint: str) -> None:
    goal = reachable_goal(unconditioned)
    p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, constraint=constraint)
    q = pred.predict(rigid(obs, YAW, MOVE), goal=rigid_point(goal, YAW, MOVE), horizon_s=HORIZON_S,
                     constraint=constraint)
    assert p.status == q.status == "solved"
    np.testing.assert_allclose(q.delta, p.delta, atol=1e-7)  # δ lives in the canonical frame
    assert_same_states(q.states, rigid(p.states, YAW, MOVE), atol=1e-7)
    np.testing.assert_allclose(q.key_joints["right_wrist"][-1], rigid_point(p.key_joints["right_wrist"][-1], YAW,
                                                                            MOVE), atol=1e-7)
    assert q.goal_error == pytest.approx(p.goal_error, abs=1e-8)
    # and not trivially: the same world goal for the moved person is a different problem
    r = pred.predict(rigid(obs, YAW, MOVE), goal=goal, horizon_s=HORIZON_S, constraint=constraint)
    assert np.abs(r.delta - p.delta).max() > 0.1


# ============================================================================ 6. bad input
@pytest.mark.parametrize("solver", [*NEWTON_TYPE, "scipy-lbfgsb"])
def test_unreachable_goal_is_a_best_effort_not_solved(pred: Predictor, unconditioned, obs: np.ndarray,
                                                      solver: str) -> None:
    goal = unconditioned.key_joints["right_wrist"][-1] + np.array([50.0, 0.0, 0.0])
    p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver=solver)
    assert p.status != "solved" and not p.success
    assert p.status == "goal_unreachable", p.status
    assert "best effort" in p.message and "plausible" in p.message
    assert np.all(np.isfinite(p.states)) and np.isfinite(p.cost)
    err = np.linalg.norm(fk_end(p.states, "right_wrist") - goal)
    assert p.goal_error == pytest.approx(err, rel=1e-9)
    assert err < 50.0  # the hand moved towards it (how far depends on λ; the status flags it either way)
    assert f"{err:.3f}" in p.message
    assert f"goal error: {err:.4f} m" in p.summary()


def test_unreachable_goal_with_the_hard_constraint_is_flagged(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    """The hard constraint can be satisfied by an absurd motion; the plausibility check still says so."""
    goal = unconditioned.key_joints["right_wrist"][-1] + np.array([50.0, 0.0, 0.0])
    p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, constraint="hard", solver="newton")
    assert p.status == "goal_unreachable" and not p.success


@pytest.mark.parametrize("where", ["under the floor", "above any standing reach"])
def test_a_goal_at_an_implausible_height_is_unreachable(pred: Predictor, unconditioned, obs: np.ndarray,
                                                        where: str) -> None:
    """Within the plausible distance of the hand, but 1 m under the plausible lowest (below the floor) or 1 m above
    a standing reach plus a jump: ``goal_unreachable``, solved for the nearest plausible height, the error to the
    real goal."""
    from trajopt_nlp.predictor import GOAL_BELOW_FLOOR_M, MAX_JUMP_M

    sk = pred.skeleton
    gru = pred.predict(obs, horizon_s=1.0).gru_key_joints  # the floor is the lowest ankle observed or predicted
    km = pred.key_joint_positions(sk, obs)
    floor = min(km[f][:, 2].min() for f in ("left_ankle", "right_ankle"))
    assert pred.floor_height(sk, obs) == pytest.approx(floor)
    floor = min(floor, *(gru[f][:, 2].min() for f in ("left_ankle", "right_ankle")))
    assert pred.floor_height(sk, obs, gru) == pytest.approx(floor)
    lo, hi = pred.plausible_heights(sk, floor, "right")
    assert lo == pytest.approx(floor - GOAL_BELOW_FLOOR_M)
    assert hi - floor > pred.arm_length(sk, "right") + MAX_JUMP_M + 1.0  # a shoulder above the ankles, at least 1 m
    hand = unconditioned.key_joints["right_wrist"][-1]  # (1 s: the plausible distance grows with the horizon)
    z = lo - 1.0 if where == "under the floor" else hi + 1.0
    goal = np.array([hand[0], hand[1], z])
    assert np.linalg.norm(goal - hand) < pred.plausible_reach(sk, 1.0, "right")  # near enough: height alone
    p = pred.predict(obs, goal=goal, horizon_s=1.0)
    assert p.status == "goal_unreachable" and "height" in p.message, p.message
    solved = np.asarray(p.extra["goal_check"]["solved_goal"])
    assert solved[2] == pytest.approx(lo if where == "under the floor" else hi)
    np.testing.assert_allclose(solved[:2], goal[:2])
    assert p.goal_error == pytest.approx(np.linalg.norm(fk_end(p.states, "right_wrist") - goal), rel=1e-9)
    inside = np.array([hand[0], hand[1], 0.5 * (lo + hi)])
    assert "solved_goal" not in pred.predict(obs, goal=inside, horizon_s=1.0).extra["goal_check"]


def test_ankles_under_the_observed_floor_are_warned_about() -> None:
    from trajopt_nlp.predictor import SINK_WARN_M

    check = {"floor_m": 0.08}  # the lowest ankle observed (or predicted by the GRU) at 8 cm
    ankles = lambda z: {"left_ankle": np.array([[0, 0, 0.1], [0, 0, z]]), "right_ankle": np.full((2, 3), 0.09)}  # noqa: E731
    assert Predictor._below_floor(check, ankles(0.08 - SINK_WARN_M + 1e-3)) is None
    msg = Predictor._below_floor(check, ankles(0.08 - 0.15))
    assert msg is not None and "15 cm below" in msg
    assert Predictor._below_floor({}, ankles(-1.0)) is None  # no floor known (no ankle frames)


def test_solver_failure_is_reported_not_solved(pred: Predictor, unconditioned, obs: np.ndarray, monkeypatch) -> None:
    """An iteration limit of 1 (forced into the predictor's solver cache) is reported as such."""
    goal = reachable_goal(unconditioned)
    real = pred.solver

    def one_iteration(skeleton, spec, name, tol, stop):
        kw = {"stop": stop} if name in STOP_RULE_SOLVERS else {}
        return make_solver(pred.problem(skeleton, spec), name, tol, max_iter=1, **kw)

    monkeypatch.setattr(pred, "solver", one_iteration)
    for solver in (*NEWTON_TYPE, "ipopt-lbfgs"):
        p = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver=solver)
        assert p.status in ("max_iter", "solver_failed", "goal_not_reached"), (solver, p.status)
        assert p.status != "solved" and not p.success, solver
        assert np.all(np.isfinite(p.states)) and p.goal_error == pytest.approx(
            np.linalg.norm(fk_end(p.states, "right_wrist") - goal), rel=1e-9)
    monkeypatch.setattr(pred, "solver", real)
    assert pred.predict(obs, goal=goal, horizon_s=HORIZON_S).status == "solved"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises(pred: Predictor, unconditioned, obs: np.ndarray, bad: float) -> None:
    o = obs.copy()
    o[3, 17] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        pred.predict(o, horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="NaN or inf"):
        pred.predict(o, goal=reachable_goal(unconditioned), horizon_s=HORIZON_S)
    g = reachable_goal(unconditioned).copy()
    g[1] = bad
    with pytest.raises(ValueError, match="goal"):
        pred.predict(obs, goal=g, horizon_s=HORIZON_S)


def test_bad_shapes_and_options_raise(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    goal = reachable_goal(unconditioned)
    with pytest.raises(ValueError, match="62"):
        pred.predict(obs[:, :61], horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="62"):
        pred.predict(np.concatenate([obs, obs[:, :1]], axis=1), horizon_s=HORIZON_S)
    with pytest.raises(ValueError):
        pred.predict(obs[-1], horizon_s=HORIZON_S)  # one state, not a window
    with pytest.raises(ValueError, match="frames"):
        pred.predict(obs[-1:], horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="goal"):
        pred.predict(obs, goal=goal[:2], horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="unknown solver"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver="snopt")
    with pytest.raises(ValueError, match="lam"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, lam=0.0)
    with pytest.raises(ValueError, match="lam"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, lam=math.nan)
    with pytest.raises(ValueError, match="horizon"):
        pred.predict(obs, horizon_s=0.01)
    with pytest.raises(ValueError, match="constraint"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, constraint="soft")
    with pytest.raises(ValueError, match="penalty"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver="torch-lbfgs", constraint="hard")


def _without_bone(sk: Skeleton, name: str) -> Skeleton:
    bones = tuple(b for b in sk.bones if b.name != name and b.parent != name)
    return Skeleton(sk.name + f"_no_{name}", bones, sk.source)


def test_skeleton_mismatch_raises_checkpoint_error(pred: Predictor, obs: np.ndarray, tmp_path) -> None:
    sk = skeleton()
    leaf = next(b for b in sk.bones if b.dofs and not any(c.parent == b.name for c in sk.bones))
    fewer = _without_bone(sk, leaf.name)  # one bone (and its DOF) less
    assert fewer.layout().dim < 62
    with pytest.raises(CheckpointError):
        pred.predict(obs[:, :fewer.layout().dim], skeleton=fewer, horizon_s=HORIZON_S)
    with pytest.raises(CheckpointError):
        pred.predict(obs, skeleton=fewer, horizon_s=HORIZON_S)
    # same layout (names, DOF, order), different hierarchy: a bone re-parented
    i = next(i for i, b in enumerate(sk.bones) if b.parent is not None and sk.bone(b.parent).parent is not None)
    b = sk.bones[i]
    moved = Skeleton(sk.name + "_reparented", sk.bones[:i] + (replace(b, parent=sk.bone(b.parent).parent),)
                     + sk.bones[i + 1:], sk.source)
    assert moved.layout().to_dict() == sk.layout().to_dict()
    with pytest.raises(CheckpointError, match="hierarchy"):
        pred.predict(obs, skeleton=moved, horizon_s=HORIZON_S)
    # a Motion on the wrong skeleton
    motion = Motion(fewer, FPS, obs[:, :fewer.layout().dim], source="mismatched clip")
    with pytest.raises(CheckpointError):
        pred.predict(motion, horizon_s=HORIZON_S)
    # the checkpoint writer refuses a model / skeleton dimension mismatch
    tiny = Skeleton("tiny", (Bone("hip", None, np.zeros(3), dofs=("x", "y", "z")),))
    m = MotionGRU(GRUConfig(62, 8, 1))
    with pytest.raises(CheckpointError):
        save_checkpoint(tmp_path / "never_written.pt", m, tiny)
    assert not (tmp_path / "never_written.pt").exists()


def test_corrupt_checkpoint_raises(tmp_path) -> None:
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        Predictor.load(bad)
    with pytest.raises(FileNotFoundError):
        Predictor.load(tmp_path / "missing.pt")


def test_other_subject_bone_lengths_and_motion_input(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    """Another subject (same bones, 10 % longer): same GRU states, its own kinematics for key joints and goal."""
    sk = skeleton()
    tall = Skeleton("tall", tuple(replace(b, offset=1.1 * np.asarray(b.offset),
                                          end_offset=None if b.end_offset is None else 1.1 * np.asarray(b.end_offset))
                                  for b in sk.bones), sk.source)
    p = pred.predict(obs, skeleton=tall, horizon_s=HORIZON_S)
    assert_same_states(p.states, unconditioned.states, atol=1e-12)

    def wrist(states: np.ndarray) -> np.ndarray:
        return skeleton_fk(tall, states)[0]["rwrist"]

    np.testing.assert_allclose(p.key_joints["right_wrist"], wrist(p.states), atol=1e-9)
    assert np.abs(p.key_joints["right_wrist"] - unconditioned.key_joints["right_wrist"]).max() > 0.01
    goal = p.key_joints["right_wrist"][-1] + SHIFT_W
    q = pred.predict(obs, goal=goal, skeleton=tall, horizon_s=HORIZON_S, constraint="hard")
    assert q.status == "solved"
    np.testing.assert_allclose(wrist(q.states)[-1], goal, atol=1e-4)


def test_motion_input_is_resampled(pred: Predictor, unconditioned) -> None:
    """A 120 Hz Motion whose 24 Hz frames are the test window gives the same prediction as the state array."""
    raw = load_motion(require_data(CLIP))
    assert raw.fps == 120.0
    r = int(raw.fps / FPS)
    m = raw.window(START * r, (START + N_OBS - 1) * r + 1)  # ends on the window's last frame
    p = pred.predict(m, horizon_s=HORIZON_S)
    assert_same_states(p.states, unconditioned.states, atol=1e-9)
    # and a longer history is cut to the model's observed_frames
    longer = pred.predict(clip_states()[:START + N_OBS], horizon_s=HORIZON_S)
    assert_same_states(longer.states, unconditioned.states, atol=1e-12)


def test_bare_states_at_another_rate_are_resampled_with_fps(pred: Predictor) -> None:
    """States [t, D] at the file's rate, with ``fps=``, give the prediction of the Motion they came from (a user's
    30 fps states were read as 24 Hz, silently, the wrist 13 cm elsewhere); a Motion's own rate is not overridden."""
    from trajopt_nlp.demo import demo_motion

    m = demo_motion()  # 120 Hz
    goal = pred.predict(m).key_joints["right_wrist"][-1] + [0.1, 0.0, 0.05]
    want = pred.predict(m, goal=goal)
    got = pred.predict(m.states, goal=goal, skeleton=m.skeleton, fps=m.fps)
    assert got.status == want.status == "solved"
    np.testing.assert_allclose(got.states, want.states, atol=1e-9)
    (batch,) = pred.predict_batch(m.states[None], goal[None], skeleton=m.skeleton, fps=m.fps)
    np.testing.assert_allclose(batch.key_joints["right_wrist"], want.key_joints["right_wrist"], atol=1e-6)
    (goals,) = pred.predict_goals(m.states, goal[None], skeleton=m.skeleton, fps=m.fps)
    np.testing.assert_allclose(goals.states, want.states, atol=1e-9)
    assert np.linalg.norm(pred.predict(m.states, goal=goal, skeleton=m.skeleton).states - want.states) > 1e-3
    # resampled back from the last frame given, which the prediction follows (from the first, the window had
    # ended up to 4 frames of 120 Hz before it)
    at_24 = pred.predict(Motion(m.skeleton, 24.0, m.states[4::5].copy()), goal=goal)
    np.testing.assert_allclose(at_24.states, want.states, atol=1e-12)
    with pytest.raises(ValueError, match=r"at the model's 24 Hz \(3 frames at 240 Hz are 1\)"):
        pred.predict(m.states[:3], skeleton=m.skeleton, fps=240)
    with pytest.raises(ValueError, match="carries its own rate"):
        pred.predict(m, goal=goal, fps=30)
    with pytest.raises(ValueError, match="fps must be a positive number"):
        pred.predict(m.states, skeleton=m.skeleton, fps=0)


def test_a_rounded_or_a_long_horizon_is_warned_about(pred: Predictor, obs: np.ndarray) -> None:
    """horizon_s is a whole number of model frames: 2.5 frames predicts 2, with a warning (it was silent); a horizon
    beyond twice the one the model was trained on is warned about too; a whole one within it is not."""
    trained = pred.model.cfg.predicted_frames
    short = pred.predict(obs, horizon_s=2.5 / FPS)
    assert len(short.states) == 2
    assert any("is 2.50 frames at the model's" in w for w in short.extra["warnings"])
    long = pred.predict(obs, horizon_s=(2 * trained + 1) / FPS)
    assert any("times the" in w and "the model was trained to predict" in w for w in long.extra["warnings"])
    plain = pred.predict(obs, horizon_s=2 * trained / FPS)
    assert not any("frames at the model's" in w or "trained to predict" in w for w in plain.extra.get("warnings", []))


def _long_representative(pred: Predictor, obs: np.ndarray) -> tuple[np.ndarray, str]:
    """``obs`` with one joint's exp-maps written as their other representatives, (|r| - 2π) r / |r|: the same
    rotations, each vector longer than π + 0.5 rad (as a clip continued through a half turn has them)."""
    b = next(blk for blk in pred.ck.layout.blocks if blk.kind == "rotvec" and not blk.name.startswith("base")
             and 0.3 < np.linalg.norm(obs[:, blk.slice], axis=1).min()
             and np.linalg.norm(obs[:, blk.slice], axis=1).max() < np.pi - 0.6)
    r = obs[:, b.slice]
    longer = obs.copy()
    longer[:, b.slice] = r - 2 * np.pi * r / np.linalg.norm(r, axis=1, keepdims=True)
    return longer, b.name


def test_the_same_rotations_as_long_exp_maps_give_the_same_prediction(pred: Predictor, unconditioned,
                                                                      obs: np.ndarray) -> None:
    """A window whose joint is continued past a half turn is read as the model was trained (the shorter
    representative at the last observed frame, the window continued from it): the prediction, goal-conditioned
    and the GRU's own, is the one of the short exp-maps (before, the key joints moved), with joint-limit reports
    alike; its states continue the window as given, without a 2π jump; the caller's array is not changed."""
    from scipy.spatial.transform import Rotation

    from trajopt_nlp.evaluate import gru_batch, key_joint_positions

    longer, name = _long_representative(pred, obs)
    given = longer.copy()
    goal = reachable_goal(unconditioned)
    sl = pred.ck.layout.block(name).slice
    rest = np.ones(pred.ck.layout.dim, dtype=bool)
    rest[sl] = False

    def same(a: np.ndarray, b: np.ndarray, atol: float) -> None:  # a continues `longer`, b continues `obs`
        np.testing.assert_allclose(a[:, rest], b[:, rest], atol=atol)
        np.testing.assert_allclose(Rotation.from_rotvec(a[:, sl]).as_matrix(),
                                   Rotation.from_rotvec(b[:, sl]).as_matrix(), atol=atol)
        assert np.linalg.norm(a[0, sl] - longer[-1, sl]) < 0.5  # no 2π jump after the window as given
        assert np.linalg.norm(b[0, sl] - obs[-1, sl]) < 0.5

    free_short = pred.predict(obs, horizon_s=HORIZON_S)
    free_long = pred.predict(longer, horizon_s=HORIZON_S)
    same(free_long.states, free_short.states, 1e-9)
    short = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver="newton", joint_limits=True)
    long = pred.predict(longer, goal=goal, horizon_s=HORIZON_S, solver="newton", joint_limits=True)
    np.testing.assert_array_equal(longer, given)
    assert long.status == short.status == "solved"
    for f in KEY_FRAMES:
        np.testing.assert_allclose(long.key_joints[f], short.key_joints[f], atol=1e-6)
        np.testing.assert_allclose(long.gru_key_joints[f], short.gru_key_joints[f], atol=1e-9)
    same(long.states, short.states, 1e-6)
    same(long.gru_states, short.gru_states, 1e-9)
    for k in ("max_violation", "gru_max_violation"):
        assert long.extra["joint_limits"][k] == pytest.approx(short.extra["joint_limits"][k], abs=1e-6)
    assert not any("half turn" in w for w in long.extra.get("warnings", []))
    T = int(round(HORIZON_S * pred.fps))
    (g_long,), (g_short,) = gru_batch(pred.ck, longer[None], T), gru_batch(pred.ck, obs[None], T)
    same(g_long, g_short, 1e-9)
    np.testing.assert_allclose(key_joint_positions(pred.skeleton, g_long), key_joint_positions(pred.skeleton, g_short),
                               atol=1e-9)


def test_shorter_rotvecs_keeps_rotations_and_continuity() -> None:
    """``shorter_rotvecs`` on random continuous windows: the rotations are unchanged, the reference frame's
    joints are at most π + 0.5 rad long, consecutive frames stay as close as in the input, windows already
    short come back unchanged, and the base rotation is never touched."""
    from scipy.spatial.transform import Rotation

    from trajopt_nlp.canonical import LONG_ROTVEC_RAD, shorter_rotvecs
    from trajopt_nlp.data.skeleton import StateBlock, StateLayout
    layout = StateLayout((StateBlock("base.translation", "translation", 0, 3),
                          StateBlock("base.rotation", "rotvec", 3, 3), StateBlock("a", "rotvec", 6, 3),
                          StateBlock("b", "rotvec", 9, 3)))
    rng = np.random.default_rng(0)
    n, t = 40, 30
    # continuous windows of rotation vectors, 0 to 5 rad long: random walks of 0.09 rad a frame from random starts
    start = rng.normal(size=(n, 3, 3))
    start *= rng.uniform(0, 5, size=(n, 3, 1)) / np.linalg.norm(start, axis=-1, keepdims=True)
    rv = start + np.cumsum(rng.normal(scale=0.05, size=(t, n, 3, 3)), axis=0)
    w = np.concatenate([rng.normal(size=(n, t, 3)), np.swapaxes(rv, 0, 1).reshape(n, t, 9)], axis=2)
    for ref in (t - 1, 12, 0):
        out, changed = shorter_rotvecs(w, layout, ref)
        np.testing.assert_array_equal(out[..., :6], w[..., :6])
        for sl in (slice(6, 9), slice(9, 12)):
            np.testing.assert_allclose(Rotation.from_rotvec(out[..., sl].reshape(-1, 3)).as_matrix(),
                                       Rotation.from_rotvec(w[..., sl].reshape(-1, 3)).as_matrix(), atol=1e-9)
            assert np.linalg.norm(out[:, ref, sl], axis=-1).max() <= LONG_ROTVEC_RAD
            long = np.linalg.norm(w[:, ref, sl], axis=-1) > LONG_ROTVEC_RAD
            assert long.any() and not long.all()
            np.testing.assert_array_equal(out[~long][..., sl], w[~long][..., sl])
            steps_in = np.linalg.norm(np.diff(w[long][..., sl], axis=1), axis=-1)
            steps_out = np.linalg.norm(np.diff(out[long][..., sl], axis=1), axis=-1)
            assert steps_out.max() < 1.5 * steps_in.max() < 0.5
        assert changed == ["a", "b"]
    one, _ = shorter_rotvecs(w[0], layout, -1)
    np.testing.assert_array_equal(one, shorter_rotvecs(w[:1], layout, -1)[0][0])
    with pytest.raises(ValueError, match="windows must be"):
        shorter_rotvecs(w[..., :9], layout, -1)


# ============================================================================ online prediction
def test_warm_start_reaches_the_same_prediction(pred: Predictor, unconditioned, obs: np.ndarray) -> None:
    goal = reachable_goal(unconditioned)
    cold = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, stop="strict")
    warm = pred.predict(obs, goal=goal, horizon_s=HORIZON_S, stop="strict", warm_start=cold.delta)
    assert cold.status == warm.status == "solved"
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.states, cold.states, atol=1e-6)
    with pytest.raises(ValueError, match="warm_start"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, warm_start=cold.delta[:-1])
    with pytest.raises(ValueError, match="warm_start"):
        pred.predict(obs, goal=goal, horizon_s=HORIZON_S, solver="ipopt", warm_start=cold.delta)


def test_online_predictor_replays_a_clip_frame_by_frame(pred: Predictor, unconditioned, caplog) -> None:
    from trajopt_nlp.online import OnlinePredictor, shift_delta

    d = np.arange(12.0).reshape(4, 3)
    np.testing.assert_array_equal(shift_delta(d), [[3, 4, 5], [6, 7, 8], [9, 10, 11], [9, 10, 11]])
    goal = reachable_goal(unconditioned)
    frames = clip_states()[START:START + N_OBS + 4]
    online = OnlinePredictor(pred, goal=goal, horizon_s=HORIZON_S)
    cold = OnlinePredictor(pred, goal=goal, horizon_s=HORIZON_S, warm=False)
    assert online.update(frames[0]) is None  # one frame is not enough to predict
    cold.update(frames[0])
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.predictor"):
        for f in frames[1:]:
            a, b = online.update(f), cold.update(f)
            assert a.status == b.status == "solved", (a.message, b.message)
            if len(online.frames) < N_OBS:
                assert any("observed frames" in w for w in a.extra["warnings"])  # every short window says so
            # each update is the prediction of the window of the last frames, warm or cold
            np.testing.assert_allclose(a.key_joints["right_wrist"], b.key_joints["right_wrist"], atol=1e-3)
    # ... but the log says it once per stream (each of the two streams), and a plain prediction still says it
    assert sum("observed frames" in r.getMessage() for r in caplog.records) == 2
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.predictor"):
        caplog.clear()
        pred.predict(frames[:3], goal=goal, horizon_s=HORIZON_S)
        pred.predict(frames[:3], goal=goal, horizon_s=HORIZON_S)
    assert sum("observed frames" in r.getMessage() for r in caplog.records) == 2
    direct = pred.predict(frames[-N_OBS:], goal=goal, horizon_s=HORIZON_S)
    np.testing.assert_allclose(online.last.key_joints["right_wrist"], direct.key_joints["right_wrist"], atol=1e-3)
    with pytest.raises(ValueError, match="one state"):
        online.update(frames[:2])


def test_an_online_stream_at_another_rate_is_resampled_and_bad_input_is_refused_at_once(pred: Predictor,
                                                                                         unconditioned) -> None:
    """A 120 Hz stream (the clip's own frames) re-predicts on every 5th frame from the model-rate window it
    makes, as a 24 Hz stream of the same motion does; a 60 Hz stream (2.5 frames per model frame) is resampled
    like Motion.resample. A NaN frame is refused and not kept (the next good one predicts); a bad goal or an
    unknown keyword is refused where it is given."""
    from trajopt_nlp.online import OnlinePredictor, shift_delta

    np.testing.assert_array_equal(shift_delta(np.arange(12.0).reshape(4, 3), 2),
                                  [[6, 7, 8], [9, 10, 11], [9, 10, 11], [9, 10, 11]])
    goal = reachable_goal(unconditioned)
    raw = load_motion(require_data(CLIP))  # 120 Hz
    assert raw.fps == 120.0
    fast = OnlinePredictor(pred, goal=goal, horizon_s=HORIZON_S, fps=raw.fps)
    n = 5 * (START + N_OBS) - 4  # frames up to the one that completes model frame START + N_OBS - 1
    outs = [fast.update(f) for f in raw.states[:n]]
    assert outs[-1] is not None and outs[-2] is outs[-5]  # only every 5th frame predicts anew
    np.testing.assert_array_equal(np.stack(fast.frames), raw.resample(FPS).states[START:START + N_OBS])
    direct = pred.predict(raw.resample(FPS).states[START:START + N_OBS], goal=goal, horizon_s=HORIZON_S)
    np.testing.assert_allclose(outs[-1].key_joints["right_wrist"], direct.key_joints["right_wrist"], atol=1e-3)
    half = raw.resample(60.0)
    m = int(2.5 * (START + N_OBS))
    mid = OnlinePredictor(pred, goal=None, fps=60.0)
    for f in half.states[:m]:
        mid.update(f)
    ref = Motion(half.skeleton, 60.0, half.states[:m]).resample(FPS).states  # the same frames, resampled at once
    assert len(mid.frames) == N_OBS
    np.testing.assert_allclose(np.stack(mid.frames), ref[-N_OBS:], atol=1e-9)
    # a bone that turns by almost 180° between two stream frames: the stream's exp-maps stay on the branch the
    # resampled sequence takes (they had parted: the same rotations 2π apart, another input to the GRU)
    from scipy.spatial.transform import Rotation

    from trajopt_nlp.rotations import make_rotvec_continuous

    turned = half.states[:m].copy()
    b = [blk for blk in half.layout.blocks if blk.kind == "rotvec"][-1]
    flip = Rotation.from_rotvec([np.radians(179.5), 0.0, 0.0])
    j = 33  # stream frames 32 and 33 (t = 0.533, 0.55 s) have model frame 13 (0.542 s) between them
    turned[j:, b.slice] = (flip * Rotation.from_rotvec(turned[j:, b.slice])).as_rotvec()
    turned[:, b.slice] = make_rotvec_continuous(turned[:, b.slice])  # as a loader keeps them
    flipped = OnlinePredictor(pred, goal=None, fps=60.0)
    for f in turned:
        flipped.update(f)
    ref = Motion(half.skeleton, 60.0, turned).resample(FPS).states
    np.testing.assert_allclose(np.stack(flipped.frames), ref[-N_OBS:], atol=1e-9)
    bad = raw.states[n].copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fast.update(bad)
    assert np.all(np.isfinite(np.stack(fast.frames)))
    for g in ((np.nan, 0.0, 0.0), (0.1, 0.2), "abc"):
        with pytest.raises(ValueError, match="goal must be|NaN"):
            fast.set_goal(g)
        with pytest.raises(ValueError, match="goal must be|NaN"):
            OnlinePredictor(pred, goal=g)
    with pytest.raises(ValueError, match="give a goal"):  # stage terms need one, said where it is given
        OnlinePredictor(pred, goal=None, joint_limits=True)
    with pytest.raises(ValueError, match="give a goal"):
        OnlinePredictor(pred, goal=goal, joint_limits=True).set_goal(None)
    # a new goal mid-stream (120 Hz: most frames complete no model frame) predicts at the next frame, cold
    fast.set_goal(goal + 0.05)
    new = fast.update(raw.states[n + 1])
    assert new is not None and new.goal == pytest.approx(goal + 0.05)
    assert fast.update(raw.states[n + 2]) is new  # then every 5th frame again
    # a solver that takes no warm start (ipopt: multiple shooting) streams cold, every update
    ip = OnlinePredictor(pred, goal=goal, horizon_s=HORIZON_S, solver="ipopt")
    outs = [ip.update(f) for f in raw.resample(FPS).states[START:START + 3]]
    assert outs[0] is None and [o.status for o in outs[1:]] == ["solved", "solved"]
    with pytest.raises(ValueError, match="unknown keyword"):
        OnlinePredictor(pred, goal=goal, fp=120)
    with pytest.raises(ValueError, match="sets warm_start"):
        OnlinePredictor(pred, goal=goal, warm_start=None)


# ============================================================================ batches
@pytest.mark.parametrize("min_active", [0, 100])
def test_predict_batch_equals_one_at_a_time(pred: Predictor, unconditioned, monkeypatch, min_active: int) -> None:
    """B windows in one call (torch, matrix-matrix) give the sequential predictions; with a large
    hand-over threshold every window is finished by the single-window solver instead."""
    import trajopt_nlp.predictor as predictor_module

    monkeypatch.setattr(predictor_module, "BATCH_MIN_ACTIVE", min_active)
    starts = (START, START + 3, START + 6, START + 9)
    obs = np.stack([window(s) for s in starts])
    goals = []
    for o in obs:
        gru = pred.predict(o, horizon_s=HORIZON_S)
        goals.append(gru.key_joints["right_wrist"][-1] + SHIFT_W)
    goals = np.stack(goals)
    batch = pred.predict_batch(obs, goals, horizon_s=HORIZON_S, stop="strict")
    for o, g, b in zip(obs, goals, batch, strict=True):
        one = pred.predict(o, goal=g, horizon_s=HORIZON_S, stop="strict")
        assert b.status == one.status == "solved", (b.message, one.message)
        assert b.cost == pytest.approx(one.cost, rel=1e-5)
        for k in one.key_joints:
            np.testing.assert_allclose(b.key_joints[k], one.key_joints[k], atol=1e-4)
        np.testing.assert_allclose(b.gru_states, one.gru_states, atol=1e-9)
    assert batch[0].solver.endswith(f" + {DEFAULT_SOLVER}") == (min_active > len(obs))  # handed over below min_active
    # the default, practical stop: the same rule, not the same iterates (the batch has no forward-sweep trial)
    for o, g, b in zip(obs, goals, pred.predict_batch(obs, goals, horizon_s=HORIZON_S), strict=True):
        one = pred.predict(o, goal=g, horizon_s=HORIZON_S)
        assert b.status == one.status == "solved", (b.message, one.message)
        for k in one.key_joints:
            np.testing.assert_allclose(b.key_joints[k], one.key_joints[k], atol=1e-3)
    with pytest.raises(ValueError, match="goals must be"):
        pred.predict_batch(obs, goals[:-1], horizon_s=HORIZON_S)


def test_predict_batch_takes_clips_read_with_their_own_copy_of_one_skeleton(pred: Predictor, unconditioned) -> None:
    """Windows of clips whose files each brought their own Skeleton object (as BVH files do) batch together when
    the skeletons are the same kinematics, with each window's prediction the one of its own call; a skeleton with
    another bone length is refused with the window named."""
    sk = skeleton()
    twin = replace(sk, bones=tuple(replace(b) for b in sk.bones))  # equal content, other objects
    assert twin is not sk and twin.same_kinematics(sk)
    wins = [Motion(sk, FPS, window(START), "a"), Motion(twin, FPS, window(START + 3), "b")]
    goals = np.stack([pred.predict(w, horizon_s=HORIZON_S).key_joints["right_wrist"][-1] + SHIFT_W for w in wins])
    for w, g, b in zip(wins, goals, pred.predict_batch(wins, goals, horizon_s=HORIZON_S, stop="strict"), strict=True):
        one = pred.predict(w, goal=g, horizon_s=HORIZON_S, stop="strict")
        assert b.status == one.status == "solved"
        for k in one.key_joints:
            np.testing.assert_allclose(b.key_joints[k], one.key_joints[k], atol=1e-4)

    def scaled(field: str, i: int) -> Skeleton:
        return replace(sk, bones=tuple(replace(b, **{field: 1.1 * getattr(b, field)}) if j == i else b
                                       for j, b in enumerate(sk.bones)))

    tip = next(i for i, b in enumerate(sk.bones) if b.end_offset is not None)
    longer = scaled("offset", 3)
    assert not longer.same_kinematics(sk) and not scaled("end_offset", tip).same_kinematics(sk)
    assert scaled("end_offset", tip).same_structure(sk)  # the tips are what same_kinematics adds
    hand = sk.bones[tip].name
    mapped = replace(sk, frame_map={"right_hand": ("bone", hand)})
    assert not mapped.same_kinematics(sk)  # another frame map: the same names at other places
    assert replace(sk, frame_map={"right_hand": ["bone", hand]}).same_kinematics(mapped)  # as read from JSON
    with pytest.raises(ValueError, match="window 1's .* differs from window 0's"):
        pred.predict_batch([wins[0], Motion(longer, FPS, window(START + 3), "c")], goals, horizon_s=HORIZON_S)
    with pytest.raises(ValueError, match="window 1's .* differs from window 0's"):  # with stage terms too
        pred.predict_batch([wins[0], Motion(longer, FPS, window(START + 3), "c")], goals, horizon_s=HORIZON_S,
                           joint_limits=True)


def test_only_the_kernel_variant_takes_the_fused_first_order_functions(pred: Predictor, ckpt_path) -> None:
    """The "mx" reference keeps CasADi's own graph everywhere (no compiled rollout or kinematics)."""
    spec = ProblemSpec(8, "right_wrist")
    assert pred.decoder.variant == "mx" and not pred.decoder.fused
    assert pred.problem(pred.skeleton, spec).first_order_rollout is None
    fast = Predictor.load(ckpt_path)
    assert fast.decoder.fused and fast.problem(fast.skeleton, spec).first_order_rollout is not None


def test_predict_batch_with_the_kernel_solves_each_window_by_the_default(ckpt_path) -> None:
    """With the compiled kernel (the default export) a batch is the batched encoder and decoder, then each
    window by the default solver: the predictions of one call at a time, to rounding, and max_iter applies."""
    fast = Predictor.load(ckpt_path)
    assert fast.decoder.variant == "kernel"
    obs = np.stack([window(s) for s in (START, START + 4, START + 8)])
    goals = np.stack([fast.predict(o, horizon_s=HORIZON_S).key_joints["right_wrist"][-1] + SHIFT_W for o in obs])
    batch = fast.predict_batch(obs, goals, horizon_s=HORIZON_S)
    for o, g, b in zip(obs, goals, batch, strict=True):
        one = fast.predict(o, goal=g, horizon_s=HORIZON_S)
        assert b.status == one.status == "solved" and b.solver == one.solver == DEFAULT_SOLVER
        assert b.iterations == one.iterations
        np.testing.assert_allclose(b.states, one.states, atol=1e-9)
    one_window = fast.predict_batch(obs[0], goals, horizon_s=HORIZON_S)  # one window for B goals
    for g, b in zip(goals, one_window, strict=True):
        np.testing.assert_allclose(b.states, fast.predict(obs[0], goal=g, horizon_s=HORIZON_S).states, atol=1e-9)
    assert fast.predict(obs[0], goal=goals[0], horizon_s=HORIZON_S, obstacles=None).status == "solved"
    capped = fast.predict_batch(obs, goals, horizon_s=HORIZON_S, max_iter=1)
    assert all(b.iterations <= 1 and b.status in ("max_iter", "goal_not_reached") for b in capped), \
        [(b.iterations, b.status) for b in capped]


def test_bare_states_without_a_skeleton_are_warned_about_once(ckpt_path, caplog) -> None:
    """Frames are bare states: without ``skeleton=`` the model's mean skeleton is used, and the predictor says so
    once (a stream, which passes its frames as states, included)."""
    from trajopt_nlp.online import OnlinePredictor

    fresh = Predictor.load(ckpt_path)
    frames = clip_states()[START:START + 4]
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.predictor"):
        stream = OnlinePredictor(fresh, horizon_s=HORIZON_S)
        for f in frames:
            stream.update(f)
        fresh.predict(frames, horizon_s=HORIZON_S)
        fresh.predict(frames, horizon_s=HORIZON_S, skeleton=fresh.skeleton)
    assert sum("without a skeleton" in r.getMessage() for r in caplog.records) == 1


def test_warnings_once_only_touches_its_own_block(caplog) -> None:
    """A block that already warned (a stream, a goal set), running in another thread, never hides this thread's
    warning; inside the block each kind is logged once."""
    import threading

    from trajopt_nlp.predictor import each_warning_once, log_once

    ready, done = threading.Event(), threading.Event()

    def other() -> None:
        with each_warning_once({"short window"}):
            ready.set()
            done.wait()

    t = threading.Thread(target=other)
    t.start()
    ready.wait()
    with caplog.at_level(logging.WARNING, logger="trajopt_nlp.predictor"):
        try:
            log_once("short window", "only 3 observed frames")  # no block in this thread: logged
        finally:
            done.set()
            t.join()
        with each_warning_once():  # an evaluation's block, and a goal set's inside it per window
            for _ in range(3):
                with each_warning_once():
                    log_once("short window", "only 3 observed frames")
                    log_once("below the floor", "an ankle goes 12 cm below the floor")
    messages = [r.getMessage() for r in caplog.records]
    assert messages.count("only 3 observed frames") == 2 and messages.count("an ankle goes 12 cm below the floor") == 1


@pytest.mark.parametrize("solver", [None, "ipopt"])
def test_threads_sharing_a_predictor_get_their_own_predictions(ckpt_path, solver: str | None) -> None:
    """One Predictor called from several threads at once: each prediction equals the same call made alone
    (the compiled Functions' buffers are shared: without the lock in BufferedFunction a thread read another's
    result, in a scratch run of the shipped model on the demo 17 of 18 predictions; one nlpsol, which the
    predictor caches, crashed when two threads ran it at once)."""
    import sys
    import threading

    fast = Predictor.load(ckpt_path)
    obs = window()
    base = fast.predict(obs, horizon_s=HORIZON_S).key_joints["right_wrist"][-1]
    goals = [base + SHIFT_W * (0.5 + 0.25 * i) for i in range(4)]

    def both(p: Prediction) -> np.ndarray:  # the states and the key joints (the numeric FK, its pin.Data per thread)
        return np.concatenate([p.states.ravel(), *(v.ravel() for v in p.key_joints.values())])

    alone = [both(fast.predict(obs, goal=g, horizon_s=HORIZON_S, solver=solver)) for g in goals]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible, inside a call's copies too
    got: dict[tuple[int, int], np.ndarray] = {}

    def work(i: int) -> None:
        for rep in range(3):
            got[(i, rep)] = both(fast.predict(obs, goal=goals[i], horizon_s=HORIZON_S, solver=solver))

    try:
        threads = [threading.Thread(target=work, args=(i,)) for i in range(len(goals))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        sys.setswitchinterval(interval)
    assert len(got) == 3 * len(goals)
    for (i, _), states in got.items():
        np.testing.assert_allclose(states, alone[i], atol=1e-9 if solver is None else 1e-7)
