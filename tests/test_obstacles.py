"""Obstacles as stage terms (trajopt_nlp.terms): geometry, derivatives, Hessians, and solves.

Oracles: the numpy signed distances of :class:`Obstacle` (written independently of the CasADi
ones), the exact point–segment distance to a sphere, central finite differences for every
derivative, CasADi's own Hessian of the whole Lagrangian for the stage-assembled one, and the numpy
skeleton FK for the body points of a solved prediction.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from _goal_setup import (
    SHIFT,
    START,
    exported,
    gru_end,
    initial_state,
    kinematics,
    make_model,
    window,
)

from trajopt_nlp import solvers
from trajopt_nlp.canonical import BaseFrame
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.nlp import GoalNLP, ProblemSpec
from trajopt_nlp.solvers import make_solver
from trajopt_nlp.terms import (
    DEFAULT_MARGIN,
    OBSTACLE_KINDS,
    OBSTACLE_PARAMS,
    SHAPES,
    BodyPoints,
    LimitTerm,
    Obstacle,
    ObstacleTerm,
    obstacle_help,
    penalty,
    signed_distance_sym,
)

pytestmark = pytest.mark.data

OBSTACLES = (Obstacle("sphere", (0.3, -0.2, 1.1, 0.15)), Obstacle("box", (0.1, 0.2, 0.5, 0.6, 0.5, 1.4)),
             Obstacle("cylinder", (-0.4, 0.3, 0.2, 0.0, 1.8)),
             Obstacle("capsule", (-0.5, -0.4, 0.6, 0.4, 0.5, 1.3, 0.2)))


def _points(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-1.2, -1.0, -0.2], [1.2, 1.2, 2.2], size=(n, 3))


@pytest.mark.parametrize("obstacle", OBSTACLES, ids=lambda o: o.kind)
def test_symbolic_signed_distance_equals_numpy_in_any_base_frame(obstacle: Obstacle) -> None:
    q = ca.MX.sym("q", 3)
    th = ca.MX.sym("th", OBSTACLE_PARAMS)
    f = ca.Function("sd", [q, th], [signed_distance_sym(obstacle.kind, q, th)])
    pts = _points(400)
    expected = obstacle.signed_distance(pts)
    assert (expected < 0).any() and (expected > 0).any()  # the points straddle the surface
    for base in (None, BaseFrame(0.0, 0.0, 0.0), BaseFrame(0.9, 1.3, -2.1), BaseFrame(-2.5, -0.4, 0.7)):
        theta = obstacle.parameters(base)
        local = pts if base is None else np.stack([base.point_to_canonical(p) for p in pts])
        got = np.array([float(f(p, theta)) for p in local])
        np.testing.assert_allclose(got, expected, atol=2e-6)  # the smoothing changes distances by < 1e-6 m


def _near_kink(obstacle: Obstacle, p: np.ndarray, eps: float = 1e-3) -> bool:
    """Whether world point ``p`` is within ``eps`` of where the exact signed distance is not differentiable:
    inside, where two faces are equally near (or on a box's mid-plane / a cylinder's axis); a sphere's centre."""
    v = np.array(obstacle.values)
    if obstacle.kind == "sphere":
        return bool(np.linalg.norm(p - v[:3]) < eps)
    if obstacle.kind == "capsule":  # on its axis segment, where the nearest point is not unique
        return bool(obstacle.signed_distance(p[None])[0] + v[6] < eps)
    if obstacle.kind == "box":
        local = p - 0.5 * (v[:3] + v[3:])
        d = np.abs(local) - 0.5 * (v[3:] - v[:3])
    else:
        r = np.linalg.norm(p[:2] - v[:2])
        local = np.array([r, p[2] - 0.5 * (v[3] + v[4])])
        d = np.array([r - v[2], abs(local[1]) - 0.5 * (v[4] - v[3])])
    if d.max() > eps:  # outside: the distance to the nearest face, edge or corner is smooth
        return False
    top = np.sort(d)[-2:]
    return bool(top[1] - top[0] < eps or np.abs(local).min() < eps)


@pytest.mark.parametrize("obstacle", OBSTACLES, ids=lambda o: o.kind)
def test_signed_distance_gradient_matches_central_differences(obstacle: Obstacle) -> None:
    base = BaseFrame(0.4, 0.2, -0.3)
    q = ca.MX.sym("q", 3)
    sd = signed_distance_sym(obstacle.kind, q, ca.DM(obstacle.parameters(base)))
    f = ca.Function("sd", [q], [sd, ca.gradient(sd, q)])
    h, checked = 1e-6, 0
    for p in _points(60, seed=1):
        if _near_kink(obstacle, p):
            continue
        local = base.point_to_canonical(p)
        g = np.asarray(f(local)[1]).ravel()
        fd = np.array([(float(f(local + h * e)[0]) - float(f(local - h * e)[0])) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(g, fd, atol=1e-5)
        checked += 1
    assert checked >= 50  # the kinks are a set of measure zero: nearly every point is checked


def test_penalty_is_the_squared_hinge_at_zero_multipliers_and_its_gradient_is_exact() -> None:
    c = ca.MX.sym("c", 5)
    y = ca.MX.sym("y", 5)
    cv = np.array([-0.2, -0.01, 0.0, 0.03, 0.5])
    plain = ca.Function("p", [c], [penalty(c, 7.0)])
    aug = ca.Function("a", [c, y], [penalty(c, 7.0, y), ca.gradient(penalty(c, 7.0, y), c)])
    assert float(plain(cv)) == pytest.approx(7.0 * (0.04 + 0.0001))
    assert float(aug(cv, np.zeros(5))[0]) == pytest.approx(float(plain(cv)))
    yv = np.array([0.5, 0.0, 1.0, 0.1, 2.0])
    g = np.asarray(aug(cv, yv)[1]).ravel()
    h = 1e-7
    fd = np.array([(float(aug(cv + h * e, yv)[0]) - float(aug(cv - h * e, yv)[0])) / (2 * h) for e in np.eye(5)])
    np.testing.assert_allclose(g, fd, atol=1e-6)
    # the multiplier-shifted term is minimised where c ≥ 0 with the multiplier's "push": ∂ψ/∂c = −max(0, y − ρc)
    np.testing.assert_allclose(g, -np.maximum(0.0, yv - 14.0 * cv), atol=1e-12)


def test_obstacle_parsing_and_errors() -> None:
    assert Obstacle.parse(["sphere", "0.4", "0.1", "1.3", "0.15"]) == Obstacle("sphere", (0.4, 0.1, 1.3, 0.15))
    for bad in (["sphere", "1", "2", "3"], ["sphere", "0", "0", "0", "-1"], ["box", "0", "0", "0", "1", "1", "-1"],
                ["cylinder", "0", "0", "0.2", "2", "1"], ["cone", "1"], ["sphere", "a", "b", "c", "d"], [],
                ["capsule", "0", "0", "0", "1", "1", "1", "0"], ["capsule", "0", "0", "0", "1", "1", "1"]):
        with pytest.raises(ValueError):
            Obstacle.parse(bad)
    with pytest.raises(ValueError, match="exact for spheres"):
        OBSTACLES[1].segment_distance(np.zeros((1, 3)), np.ones((1, 3)))


@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_every_shape_is_one_registered_class_whose_outline_lies_on_its_surface(kind: str) -> None:
    """The registry is what the CLI, the problem and the plots read: parsing round-trips its usage, the
    canonical parameters fit the parameter block, and every wireframe point has signed distance 0."""
    obstacle = next(o for o in OBSTACLES if o.kind == kind)
    shape = SHAPES[kind]
    assert obstacle.shape is shape and shape.size() == len(obstacle.values) == OBSTACLE_KINDS[kind]
    assert Obstacle.parse([kind, *map(str, obstacle.values)]) == obstacle
    assert obstacle.parameters(BaseFrame(0.3, -0.2, 0.9)).shape == (OBSTACLE_PARAMS,)
    lines = obstacle.outline(16)
    assert lines.ndim == 3 and lines.shape[1:] == (16, 3)
    np.testing.assert_allclose(obstacle.signed_distance(lines.reshape(-1, 3)), 0.0, atol=1e-9)
    assert kind in obstacle_help()


def test_capsule_distance_is_the_distance_to_its_segment_minus_the_radius() -> None:
    """Oracle: the nearest of 20001 points along the segment (spacing 60 µm)."""
    capsule = OBSTACLES[3]
    v = np.array(capsule.values)
    seg = v[:3] + np.linspace(0, 1, 20001)[:, None] * (v[3:6] - v[:3])
    pts = _points(300, seed=4)
    brute = np.array([np.linalg.norm(seg - p, axis=1).min() for p in pts]) - v[6]
    np.testing.assert_allclose(capsule.signed_distance(pts), brute, atol=1e-6)
    assert (brute < 0).any() and (brute > 0).any()


def test_an_obstacle_the_last_observed_pose_is_inside_is_warned_about() -> None:
    """A sphere on the last observed right knee: the prediction would jump out of it in one step, so the request
    says so (the prediction carries it); one far away does not, nor one the margin reaches only so far that the
    first step gets clear at a hand's speed."""
    from trajopt_nlp.terms import START_SPEED, Obstacles, WindowContext

    km, _ = kinematics()
    last = window(START)[-1]
    knee = km.frame_positions(last, ["right_knee"])[0]
    ctx = WindowContext(None, last, km, fps=24.0)
    on_knee = Obstacles((Obstacle("sphere", (*knee, 0.03)),))
    assert min(on_knee.distances(ctx, last)) == pytest.approx(-0.03, abs=1e-3)
    assert on_knee.start_warning(ctx).startswith(
        "the last observed pose is within the margin of obstacle(s) 0 (sphere, -3.0 cm): the prediction has to move "
        "8.0 cm in its first step (1.9 m/s)")
    # outside the obstacle, 3 cm inside its margin: warned about where clearing that in one step is faster than
    # START_SPEED, not where it is slower; inside the obstacle itself at any rate
    aside = Obstacle("sphere", (*(knee + [0.5, 0.5, 0.0]), 0.03))
    d = min(Obstacles((aside,)).distances(ctx, last))
    assert d > 0.05
    near = Obstacles((aside,), margin=d + 0.03)
    assert near.start_warning(WindowContext(None, last, km, fps=1.01 * START_SPEED / 0.03)) is not None
    assert near.start_warning(WindowContext(None, last, km, fps=0.99 * START_SPEED / 0.03)) is None
    assert Obstacles((Obstacle("sphere", (*knee, 0.03)),), margin=0.0).start_warning(
        WindowContext(None, last, km, fps=1000.0)) is not None
    assert Obstacles((Obstacle("sphere", (*(knee + 5.0), 0.03)),)).start_warning(ctx) is None
    # without the frame rate, any point inside the margin (beyond the tolerance)
    assert on_knee.start_warning(WindowContext(None, last, km)) is not None


# ---------------------------------------------------------------------------- the problem with obstacles
HORIZON = 4


def obstacle_problem(formulation: str, inequality: str, constraint: str = "penalty", kinds=("sphere", "box"),
                     horizon: int = HORIZON):
    model = make_model("damped", horizon=horizon)
    canon = BaseFrame.of_state(window(START)[-1], "yaw_translation").to_canonical(window(START))
    dec = exported(model)
    metric = DeltaMetric.identity(model.cfg.state_dim)
    spec = ProblemSpec(horizon, "right_wrist", formulation, constraint, metric.name, metric.ramp,
                       (ObstacleTerm(kinds),), inequality)
    nlp = GoalNLP(dec.step, kinematics()[1], model.mean.numpy(), model.std.numpy(), spec,
                  rollout=dec.rollout(horizon) if formulation == "single" else None, metric=metric)
    goal = gru_end(model, canon, horizon, "right_wrist") + SHIFT
    st = initial_state(model, canon)
    return nlp, model, canon, goal, st


def _theta(obstacles: np.ndarray, margin: float = DEFAULT_MARGIN) -> dict[str, np.ndarray]:
    """The obstacle term's numbers: each obstacle's parameters, then the margin."""
    return {"obstacles": np.concatenate([np.ravel(obstacles), [margin]])}


def _body(nlp: GoalNLP) -> BodyPoints:
    return BodyPoints.of(nlp.kin.kin)


def _with_obstacles(nlp: GoalNLP, p: np.ndarray, obstacles: np.ndarray, **kw) -> np.ndarray:
    return nlp.pack(nlp.with_term(nlp.unpack(p), "obstacles", _theta(obstacles)["obstacles"]).replace(**kw))


def _obstacles_near_the_arm(nlp: GoalNLP, p0: np.ndarray, w0: np.ndarray) -> np.ndarray:
    """Obstacle parameters that overlap the GRU's own arm (so clearances are violated and curved)."""
    states = np.asarray(nlp.report(w0, p0)[1]).T  # [T, D] canonical
    fk = nlp.kin.fk_function(_body(nlp).frames)
    pts = np.asarray(fk(states[-1])).T
    elbow = pts[list(_body(nlp).frames).index("right_elbow")]
    sphere = np.concatenate([elbow + [0.05, 0.0, 0.0], [0.1, 0, 0, 0]])
    box = np.concatenate([elbow + [0.0, 0.1, -0.1], [0.1, 0.08, 0.12, 0.3]])
    return np.concatenate([sphere, box])


@pytest.mark.parametrize("formulation,inequality", [("multiple", "constraint"), ("multiple", "penalty"),
                                                    ("ocp", "constraint")])
@pytest.mark.parametrize("constraint", ["penalty", "hard"])
def test_stagewise_hessian_with_obstacles_equals_casadi_hessian(formulation, inequality, constraint) -> None:
    nlp, *_, goal, st = obstacle_problem(formulation, inequality, constraint)
    rng = np.random.default_rng(2)
    p0 = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, _theta(np.zeros(2 * OBSTACLE_PARAMS)))
    x = nlp.initial_guess(p0) + 0.02 * rng.standard_normal(nlp.w.numel())
    obst = _obstacles_near_the_arm(nlp, p0, x)
    p = _with_obstacles(nlp, p0, obst, multipliers=rng.uniform(0, 2, nlp.n_clearances))
    c = np.asarray(nlp.clearance(x, p))
    assert (c < 0).any() and (c > 0).any()  # active and inactive clearances
    lam_g = rng.standard_normal(nlp.ng)
    lag = 0.7 * nlp.nlp["f"] + ca.dot(ca.DM(lam_g), nlp.nlp["g"])
    ref = ca.Function("ref", [nlp.w, nlp.p], [ca.triu(ca.hessian(lag, nlp.w)[0])])(x, p).full()
    ours = nlp.hess_lag(x, p, 0.7, lam_g).full()
    np.testing.assert_allclose(ours, ref, atol=1e-8 * np.abs(ref).max())


def test_clearance_and_penalty_gradients_match_central_differences() -> None:
    nlp, *_, goal, st = obstacle_problem("single", "penalty")
    rng = np.random.default_rng(3)
    p0 = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, _theta(np.zeros(2 * OBSTACLE_PARAMS)))
    w = 0.05 * rng.standard_normal(nlp.w.numel())
    p = _with_obstacles(nlp, p0, _obstacles_near_the_arm(nlp, p0, w), multipliers=rng.uniform(0, 1, nlp.n_clearances))
    val, grad = (np.asarray(a).ravel() for a in nlp.extra_cost(w, p))
    assert val[0] != 0
    h = 1e-6
    for i in rng.choice(w.size, 12, replace=False):
        e = np.zeros_like(w)
        e[i] = h
        fd = (float(nlp.extra_cost(w + e, p)[0]) - float(nlp.extra_cost(w - e, p)[0])) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-6)
    v = rng.standard_normal(w.size)
    y = rng.standard_normal(3)  # the curvature of yᵀr (the goal's) plus the penalty's, in one Function
    hv = np.asarray(nlp.curvature_hess_vec(w, p, y, v)).ravel()

    def grad_of(x: np.ndarray) -> np.ndarray:
        return np.asarray(nlp.extra_cost(x, p)[1]).ravel() + np.asarray(nlp.residual(x, p)[1]).T @ y

    fd = grad_of(w + h * v) - grad_of(w - h * v)
    np.testing.assert_allclose(hv, fd / (2 * h), rtol=1e-4, atol=1e-4 * np.abs(hv).max())


def _world_body_points(nlp: GoalNLP, states: np.ndarray) -> np.ndarray:
    """[T, n, 3] body points of canonical states [T, D] by the numpy skeleton FK (not the CasADi FK)."""
    from _goal_setup import frame_position

    fp = np.stack([frame_position(states, f) for f in _body(nlp).frames], axis=1)  # [T, F, 3]
    return _body(nlp).points(fp)


@pytest.mark.parametrize(("solver", "kind"), [("newton", "sphere"), ("ipopt", "sphere"), ("newton", "capsule")])
def test_a_sphere_on_the_free_path_is_avoided_and_the_goal_still_reached(solver: str, kind: str) -> None:
    """A sphere (or a capsule across the path, of the same radius) on the free solution's wrist path."""
    formulation, inequality = ("single", "penalty") if solver == "newton" else ("multiple", "constraint")
    nlp, model, canon, goal, st = obstacle_problem(formulation, inequality, kinds=(kind,), horizon=6)
    far = {"sphere": Obstacle("sphere", (50, 50, 50, 0.1)),
           "capsule": Obstacle("capsule", (50, 50, 50, 51, 50, 50, 0.1))}
    p_free = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, _theta(far[kind].parameters()))
    slv = make_solver(nlp, solver, 1e-6)
    free = slv.solve(p_free)
    assert free.status == "solved" and free.goal_error < 0.01
    # a sphere through the free solution's wrist path, half-way
    wrist = _world_body_points(nlp, free.states)[:, list(_body(nlp).frames).index("right_wrist")]
    sphere = Obstacle("sphere", (*wrist[2], 0.04))
    if kind == "capsule":  # a bar across the path (horizontal, perpendicular to it), through the same point
        across = np.cross(wrist[3] - wrist[1], [0.0, 0.0, 1.0])
        across = 0.1 * across / np.linalg.norm(across)
        sphere = Obstacle("capsule", (*(wrist[2] - across), *(wrist[2] + across), 0.04))
    p = _with_obstacles(nlp, p_free, sphere.parameters())
    assert float(np.min(np.asarray(nlp.clearance(free.w, p)))) < -0.04  # the free path goes through it
    res = slv.solve(p)
    assert res.status == "solved", res.message
    assert res.goal_error < 0.01
    assert res.min_clearance >= -1e-4  # every body point keeps the 5 cm margin (CasADi FK) ...
    pts = _world_body_points(nlp, res.states)
    margin = nlp.term_values(nlp.unpack(p), "obstacles")[-1]
    assert margin == DEFAULT_MARGIN
    assert sphere.signed_distance(pts.reshape(-1, 3)).min() >= margin - 2e-4  # ... and by the numpy FK
    # the bone segments between the points: the exact segment distance keeps the margin up to the sag bound
    frames = list(_body(nlp).frames)
    from trajopt_nlp.terms import SEGMENTS

    for a, b in SEGMENTS if kind == "sphere" else ():
        if a in frames and b in frames:
            d = sphere.segment_distance(pts[:, frames.index(a)], pts[:, frames.index(b)])
            assert d.min() >= margin - 0.005, (a, b, d.min())


def test_multiplier_rounds_running_out_say_so(monkeypatch) -> None:
    """When the augmented Lagrangian's rounds run out, the status is max_iter and the message says why (not the
    last inner solve's "converged")."""
    nlp, model, canon, goal, st = obstacle_problem("single", "penalty", kinds=("sphere",), horizon=6)
    free = make_solver(nlp, "newton", 1e-6).solve(nlp.parameters(
        st.h0, st.x0_n, goal, 1000.0, st.offset_n, _theta(Obstacle("sphere", (50, 50, 50, 0.1)).parameters())))
    wrist = _world_body_points(nlp, free.states)[:, list(_body(nlp).frames).index("right_wrist")]
    p = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n,
                       _theta(Obstacle("sphere", (*wrist[2], 0.04)).parameters()))
    monkeypatch.setattr(solvers, "AL_ROUNDS", 1)
    res = make_solver(nlp, "newton", 1e-6, stop="strict").solve(p)
    assert res.status == "max_iter" and res.termination is solvers.Termination.MAX_ITER
    assert res.message.startswith("max_iter: the multiplier rounds ran out"), res.message


def test_gauss_newton_refuses_obstacles_with_a_clear_error() -> None:
    nlp, *_ = obstacle_problem("single", "penalty", kinds=("sphere",))
    for name in ("gauss-newton", "gauss-newton-adaptive"):
        with pytest.raises(ValueError, match="stage terms .* use"):
            make_solver(nlp, name)
    with pytest.raises(ValueError, match="hard goal with stage terms"):
        make_solver(obstacle_problem("single", "penalty", "hard", kinds=("sphere",))[0], "newton")


# ---------------------------------------------------------------------------- joint limits
def test_joint_limits_come_from_the_asf_where_it_has_them_else_the_training_range() -> None:
    from _goal_setup import clip_states, skeleton

    from trajopt_nlp.data import Motion
    from trajopt_nlp.plausibility import PlausibilityStats
    from trajopt_nlp.terms import LIMIT_SLACK, JointLimits

    sk = skeleton()
    stats = PlausibilityStats.from_motions([Motion(sk, 24.0, clip_states(), "clip")])
    lim = JointLimits.of(sk, stats)
    layout = sk.layout()
    for j, lo, hi, src in zip(lim.dofs, lim.lower, lim.upper, lim.source, strict=True):
        assert j >= 6  # joints only, never the base
        bone = next(b for b in sk.bones
                    if b.dofs and layout.block(b.name).slice.start <= j < layout.block(b.name).slice.stop)
        expect_lo, expect_hi = np.inf, -np.inf
        if "asf" in src:
            assert len(bone.dofs) < 3
            a_lo, a_hi = bone.limits[bone.dofs[j - layout.block(bone.name).slice.start]]
            expect_lo, expect_hi = a_lo, a_hi
        if "training" in src:
            k = list(stats.dofs).index(j)
            width = stats.hi[k] - stats.lo[k]
            expect_lo = min(expect_lo, stats.lo[k] - LIMIT_SLACK * width)  # the union of the two boxes
            expect_hi = max(expect_hi, stats.hi[k] + LIMIT_SLACK * width)
        assert (lo, hi) == pytest.approx((expect_lo, expect_hi))
    assert "asf+training" in lim.source and "training" in lim.source  # HDM05's ASF limits its 1-/2-DOF bones
    # the box is widened to contain an observed pose outside it, and violation measures the excess
    s = clip_states()[0].copy()
    s[list(lim.dofs)] = 0.5 * (lim.lower + lim.upper)  # inside, then one DOF 0.3 beyond its upper limit
    s[lim.dofs[0]] = lim.upper[0] + 0.3
    lo, hi = lim.around(s)
    assert hi[0] == pytest.approx(lim.upper[0] + 0.3) and np.all(lo <= lim.lower)
    assert lim.violation(s[None]) == pytest.approx(0.3) and lim.violation(s[None], lo, hi) == 0.0


@pytest.mark.parametrize("formulation,inequality", [("multiple", "constraint"), ("multiple", "penalty"),
                                                    ("ocp", "constraint")])
def test_stagewise_hessian_with_obstacles_and_limits_equals_casadi_hessian(formulation, inequality) -> None:
    model = make_model("damped", horizon=HORIZON)
    canon = BaseFrame.of_state(window(START)[-1], "yaw_translation").to_canonical(window(START))
    dec = exported(model)
    metric = DeltaMetric.identity(model.cfg.state_dim)
    dofs = (8, 9, 20, 33, 40)
    spec = ProblemSpec(HORIZON, "right_wrist", formulation, "penalty", metric.name, metric.ramp,
                       (ObstacleTerm(("sphere",)), LimitTerm(dofs)), inequality)
    nlp = GoalNLP(dec.step, kinematics()[1], model.mean.numpy(), model.std.numpy(), spec, metric=metric)
    st = initial_state(model, canon)
    rng = np.random.default_rng(5)
    p0 = nlp.parameters(st.h0, st.x0_n, gru_end(model, canon, HORIZON, "right_wrist") + SHIFT, 1000.0, st.offset_n,
                        {**_theta(np.array([0.0, 0.0, 1.0, 0.1, 0, 0, 0])), "joint_limits": np.zeros(10)})
    x = nlp.initial_guess(p0) + 0.02 * rng.standard_normal(nlp.w.numel())
    states = np.asarray(nlp.report(x, p0)[1]).T
    v = states[:, list(dofs)]
    lower, upper = v.mean(0) - 0.3 * v.std(0), v.mean(0) + 0.3 * v.std(0)  # some steps outside, some inside
    p = nlp.pack(nlp.with_term(nlp.unpack(p0), "joint_limits", np.concatenate([lower, upper])).replace(
        multipliers=rng.uniform(0, 2, nlp.n_clearances)))
    c = np.asarray(nlp.clearance(x, p))[nlp.term_rows["joint_limits"]]
    assert c.shape == (2 * len(dofs), HORIZON) and (c < 0).any() and (c > 0).any()
    np.testing.assert_allclose(c[:len(dofs)], (v - lower).T, atol=1e-12)  # the slacks are s − lower, upper − s
    np.testing.assert_allclose(c[len(dofs):], (upper - v).T, atol=1e-12)
    lam_g = rng.standard_normal(nlp.ng)
    lag = 0.7 * nlp.nlp["f"] + ca.dot(ca.DM(lam_g), nlp.nlp["g"])
    ref = ca.Function("ref", [nlp.w, nlp.p], [ca.triu(ca.hessian(lag, nlp.w)[0])])(x, p).full()
    np.testing.assert_allclose(nlp.hess_lag(x, p, 0.7, lam_g).full(), ref, atol=1e-8 * np.abs(ref).max())


def test_predict_with_joint_limits_keeps_every_joint_inside(tmp_path) -> None:
    from _goal_setup import FPS, clip_states, skeleton

    from trajopt_nlp.checkpoint import save_checkpoint
    from trajopt_nlp.data import Motion
    from trajopt_nlp.predictor import Predictor
    from trajopt_nlp.stats import training_statistics

    model = make_model("position", horizon=6)
    noise, stats = training_statistics(model, [Motion(skeleton(), FPS, clip_states(), "clip")], "test clip")
    pred = Predictor.load(save_checkpoint(tmp_path / "m.pt", model, skeleton(), noise=noise, stats=stats),
                          export_variant="mx")
    obs = window()
    unc = pred.predict(obs, horizon_s=6 / FPS)
    goal = unc.key_joints["right_wrist"][-1] + np.array([0.15, 0.1, 0.12])
    lim = pred.joint_limits(skeleton())
    lo, hi = lim.around(obs[-1])
    free = pred.predict(obs, goal=goal, horizon_s=6 / FPS)
    res = pred.predict(obs, goal=goal, horizon_s=6 / FPS, joint_limits=True)
    assert res.solver == "newton" and res.status == "solved", res.message
    assert np.linalg.norm(res.key_joints["right_wrist"][-1] - goal) < 0.01
    assert lim.violation(res.states, lo, hi) <= 1e-4 < lim.violation(free.states, lo, hi) + 1e-4
    assert res.extra["joint_limits"]["max_violation"] == pytest.approx(lim.violation(res.states, lo, hi))


def test_active_row_preconditioner_reaches_the_same_optimum() -> None:
    """The Newton solver's preconditioner with the active inequalities' rows changes the path, not the answer."""
    nlp, model, canon, goal, st = obstacle_problem("single", "penalty", kinds=("sphere",), horizon=6)
    far = np.array([50.0, 50.0, 50.0, 0.1, 0, 0, 0])
    p_free = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n, _theta(far))
    free = make_solver(nlp, "newton", 1e-6).solve(p_free)
    wrist = _world_body_points(nlp, free.states)[:, list(_body(nlp).frames).index("right_wrist")]
    p = _with_obstacles(nlp, p_free, Obstacle("sphere", (*wrist[2], 0.04)).parameters())
    out = {}
    for active in (True, False):
        slv = make_solver(nlp, "newton", 1e-6)
        assert slv.active_rows  # the default for spheres
        slv.active_rows = active
        out[active] = slv.solve(p)
        assert out[active].status == "solved" and out[active].min_clearance >= -1e-4, out[active].message
    assert out[True].cost == pytest.approx(out[False].cost, rel=1e-3)
    np.testing.assert_allclose(out[True].states, out[False].states, atol=2e-3)


def test_multiplier_rounds_tighten_the_inner_tolerance_to_exactly_tol() -> None:
    """With every inequality holding, the rounds only tighten the inner tolerance tenfold from 1e-2: to 1e-6
    that is 5 rounds (in floating point 1e-2 * 0.1**4 > 1e-6, which once cost a sixth)."""
    nlp, model, canon, goal, st = obstacle_problem("single", "penalty", kinds=("sphere",), horizon=6)
    p = nlp.parameters(st.h0, st.x0_n, goal, 1000.0, st.offset_n,
                       _theta(Obstacle("sphere", (50, 50, 50, 0.1)).parameters()))
    res = make_solver(nlp, "newton", 1e-6, stop="strict").solve(p)
    assert res.status == "solved" and res.min_clearance > 1.0
    assert res.message.endswith("(5 multiplier rounds)"), res.message
