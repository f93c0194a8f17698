"""The goal NLPs: exact derivatives (vs finite differences and torch autograd), IPOPT's own
derivative checker, and every solver / formulation reaching the same optimum.

Small random-weight GRUs (H=16) on the real 62-DOF HDM05 skeleton and a real observed window; see
``_goal_setup``. The torch oracle (``model.decode`` + ``TorchSkeletonFK``) shares no code with the
CasADi export or the Pinocchio-derived symbolic kinematics; the finite differences only use V.
"""

from __future__ import annotations

import re
from functools import cache

import casadi as ca
import numpy as np
import pytest
import torch
from _goal_setup import (
    Problem,
    frame_position,
    make_model,
    make_problem,
    skeleton,
    torch_cost,
    torch_residual,
    torch_rollout,
)

from trajopt_nlp import solvers
from trajopt_nlp.nlp import ProblemSpec
from trajopt_nlp.solvers import SOLVERS, make_solver
from trajopt_nlp.torch_baseline import TorchGaussNewton, TorchLBFGS

pytestmark = pytest.mark.data

T_GRAD = 6  # horizon of the derivative tests
T_SOLVE = 4  # horizon of the solver tests (the exact-Hessian nlpsol builds grow fast with T)


def random_delta(n: int, seed: int = 0, scale: float = 0.2) -> np.ndarray:
    return scale * np.random.default_rng(seed).standard_normal(n)


def central_fd_grad(f, w: np.ndarray, h: float) -> np.ndarray:
    g = np.empty_like(w)
    for i in range(len(w)):
        e = np.zeros_like(w)
        e[i] = h
        g[i] = (f(w + e) - f(w - e)) / (2 * h)
    return g


def central_fd_jac(f, w: np.ndarray, h: float) -> np.ndarray:
    cols = []
    for i in range(len(w)):
        e = np.zeros_like(w)
        e[i] = h
        cols.append((f(w + e) - f(w - e)) / (2 * h))
    return np.stack(cols, axis=1)


def _f(pr: Problem):
    return lambda w: float(pr.nlp.f(w, pr.p))


def _grad(pr: Problem):
    return lambda w: np.asarray(pr.nlp.f_grad(w, pr.p)[1]).ravel()


# ============================================================================ 1. gradients
@pytest.mark.parametrize("residual", ["position", "velocity", "damped"])
def test_gradient_matches_finite_differences_and_torch(residual: str) -> None:
    model = make_model(residual, horizon=T_GRAD)
    pr = make_problem(model, T_GRAD)
    w = random_delta(pr.nlp.w.numel())  # δ away from 0: every step of the rollout is nonlinear
    v, g = pr.nlp.f_grad(w, pr.p)
    v, g = float(v), np.asarray(g).ravel()

    # torch autograd of the same V, written independently (δ rows = steps: CasADi's vec order)
    d = torch.tensor(w.reshape(T_GRAD, -1), dtype=torch.float64, requires_grad=True)
    v_t = torch_cost(model, pr.canon, pr.goal, pr.lam, pr.frame, d)
    (g_t,) = torch.autograd.grad(v_t, d)
    g_t = g_t.numpy().ravel()
    assert v == pytest.approx(v_t.item(), rel=1e-12)
    scale = np.abs(g_t).max()
    assert scale > 1.0  # a non-trivial gradient (the goal term dominates at λ = 1000)
    err_torch = np.abs(g - g_t).max() / scale
    assert err_torch < 1e-10, f"CasADi vs torch gradient: {err_torch:.2e}"

    # central differences of V (CasADi's value; the torch check above ties it to the model)
    g_fd = central_fd_grad(_f(pr), w, 1e-6)
    err_fd = np.abs(g - g_fd).max() / scale
    assert err_fd < 1e-7, f"CasADi gradient vs central differences: {err_fd:.2e}"


def test_gradient_multiple_shooting_matches_finite_differences() -> None:
    """The multiple-shooting objective depends on x̃ and h through δ = x̃ − GRU(x̃, h): check ∇ w.r.t. both."""
    model = make_model("velocity", horizon=3)
    pr = make_problem(model, 3, "multiple")
    w = pr.nlp.initial_guess(pr.p) + random_delta(pr.nlp.w.numel(), seed=1, scale=0.05)
    g = _grad(pr)(w)
    g_fd = central_fd_grad(_f(pr), w, 1e-6)
    assert np.abs(g).max() > 1.0
    assert np.abs(g - g_fd).max() / np.abs(g).max() < 1e-7


@pytest.mark.parametrize("first_order", [False, True])
@pytest.mark.parametrize("residual", ["position", "velocity", "damped"])
def test_residual_jacobian_and_hessian_vector_product(residual: str, first_order: bool) -> None:
    """The Gauss-Newton / Newton building blocks: J of the hand residual and Σ yᵢ∇²rᵢ v. With
    ``first_order`` the first-order Functions take the fused C rollout (the predictor's problems) and the
    Hessian-vector product still the rollout with every derivative."""
    model = make_model(residual, horizon=T_GRAD)
    pr = make_problem(model, T_GRAD, variant="kernel" if first_order else "mx", first_order=first_order)
    nlp, p = pr.nlp, pr.p
    assert (nlp.first_order_rollout is not None) == first_order
    w = random_delta(nlp.w.numel(), seed=2)
    r, jac = nlp.residual(w, p)
    r, jac = np.asarray(r).ravel(), np.asarray(jac)

    def r_torch(dflat: torch.Tensor) -> torch.Tensor:
        return torch_residual(model, pr.canon, pr.goal, pr.frame, dflat.view(T_GRAD, -1))

    wt = torch.tensor(w, dtype=torch.float64)
    np.testing.assert_allclose(r, r_torch(wt).detach().numpy(), atol=1e-12)
    jac_t = torch.autograd.functional.jacobian(r_torch, wt).numpy()
    assert np.abs(jac - jac_t).max() < 1e-10 * np.abs(jac_t).max()
    # and the end position itself against the numpy skeleton FK of the rollout
    np.testing.assert_allclose(r + pr.goal, frame_position(torch_rollout(model, pr.canon, w.reshape(T_GRAD, -1),
                                                                         T_GRAD)[-1], pr.frame)[0], atol=1e-10)

    rng = np.random.default_rng(3)
    y, v = rng.standard_normal(3), rng.standard_normal(nlp.w.numel())
    hv = np.asarray(nlp.curvature_hess_vec(w, p, y, v)).ravel()  # no terms beyond the goal
    h = 1e-5  # d/dε Jᵀy at w + ε v, central
    jp = np.asarray(nlp.residual(w + h * v, p)[1])
    jm = np.asarray(nlp.residual(w - h * v, p)[1])
    hv_fd = (jp - jm).T @ y / (2 * h)
    assert np.abs(hv - hv_fd).max() < 1e-6 * np.abs(hv_fd).max()
    if first_order:  # every per-iterate Function against the same problem without the fused rollout
        plain = make_problem(model, T_GRAD, variant="kernel").nlp
        pairs = [(nlp.iterate_numeric(w, p), plain.iterate_numeric(w, p)),
                 (nlp.value_numeric(w, p), plain.value_numeric(w, p)),
                 (nlp.f_grad(w, p), plain.f_grad(w, p)), (nlp.report(w, p), plain.report(w, p))]
        for got, want in pairs:
            for a, b in zip(got, want, strict=True):
                a, b = np.asarray(a), np.asarray(b)
                assert np.abs(a - b).max() <= 1e-11 * max(1.0, np.abs(b).max())


# ============================================================================ 2. Hessians
@pytest.mark.parametrize("residual", ["position", "velocity"])
def test_hessian_matches_finite_differences_of_gradient(residual: str) -> None:
    model = make_model(residual, horizon=T_SOLVE)
    pr = make_problem(model, T_SOLVE)
    nlp = pr.nlp
    hess = ca.Function("H", [nlp.w, nlp.p], [ca.hessian(nlp.nlp["f"], nlp.w)[0]])
    w = random_delta(nlp.w.numel(), seed=4)
    hm = np.asarray(hess(w, pr.p).full())
    np.testing.assert_allclose(hm, hm.T, atol=1e-10 * np.abs(hm).max())
    h_fd = central_fd_jac(_grad(pr), w, 1e-5)
    err = np.abs(hm - h_fd).max() / np.abs(hm).max()
    assert err < 1e-6, f"Hessian vs FD of the gradient: {err:.2e}"
    # not just the 2I of ‖δ‖²: the goal term's curvature is there
    assert np.abs(hm - 2 * np.eye(len(w))).max() > 1.0


def test_lagrangian_hessian_vector_product_multiple_shooting() -> None:
    """Hard constraint, multiple shooting: ∇²(f + yᵀg) v by ca.jtimes vs FD of ∇(f + yᵀg)."""
    model = make_model("position", horizon=T_SOLVE)
    pr = make_problem(model, T_SOLVE, "multiple", "hard")
    nlp = pr.nlp
    y = ca.MX.sym("y", nlp.ng)
    v = ca.MX.sym("v", nlp.w.numel())
    lag = nlp.nlp["f"] + ca.dot(y, nlp.nlp["g"])
    grad_l = ca.gradient(lag, nlp.w)
    hv = ca.Function("Hv", [nlp.w, nlp.p, y, v], [ca.jtimes(grad_l, nlp.w, v)])
    gl = ca.Function("gL", [nlp.w, nlp.p, y], [grad_l])
    rng = np.random.default_rng(5)
    w = nlp.initial_guess(pr.p) + 0.05 * rng.standard_normal(nlp.w.numel())
    yv, vv = rng.standard_normal(nlp.ng), rng.standard_normal(nlp.w.numel())
    got = np.asarray(hv(w, pr.p, yv, vv)).ravel()
    h = 1e-5
    fd = (np.asarray(gl(w + h * vv, pr.p, yv)) - np.asarray(gl(w - h * vv, pr.p, yv))).ravel() / (2 * h)
    assert np.abs(got - fd).max() < 1e-6 * np.abs(fd).max()


# ============================================================================ 3. IPOPT's derivative checker
DERIV_OPTS = {
    "ipopt.derivative_test": "second-order",
    "ipopt.derivative_test_print_all": "no",
    # IPOPT compares with one-sided differences, rel. error |approx - exact| / max(|approx|, tol). At
    # λ = 1000 their bias (~ step x third derivative) plus rounding reaches ~2e-4 at the best step, so
    # the threshold is 1e-3, not the default 1e-4 (the central differences above check to 1e-7, and
    # the control below shows a 1 % error is still flagged)
    "ipopt.derivative_test_tol": 1e-3,
    "ipopt.derivative_test_perturbation": 1e-6,
    "ipopt.point_perturbation_radius": 0.0,  # test at our point, not a random one up to 10 away
    "ipopt.max_iter": 0,
    "ipopt.print_level": 4,
    "ipopt.sb": "yes",
    "print_time": False,
}


def run_derivative_checker(nlp_dict: dict, x0: np.ndarray, capfd, **kw) -> tuple[list[str], str]:
    """Run IPOPT's checker; return the flagged lines (IPOPT marks each mismatch with a leading '*')."""
    solver = ca.nlpsol("deriv_check", "ipopt", nlp_dict, DERIV_OPTS)
    capfd.readouterr()
    solver(x0=x0, **kw)
    out = capfd.readouterr()
    text = out.out + out.err
    assert "Starting derivative checker for first derivatives" in text, text[-2000:]
    assert "Starting derivative checker for second derivatives" in text, text[-2000:]
    return [ln for ln in text.splitlines() if ln.lstrip().startswith("*")], text


class _WrongGradient(ca.Callback):
    """f(x) = ‖x‖² with a gradient that is 1 % too large: the checker must flag it."""

    def __init__(self) -> None:
        ca.Callback.__init__(self)
        self.construct("wrong_gradient", {"enable_fd": False})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(3, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        return [ca.sumsqr(arg[0])]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        x, o = ca.MX.sym("x", 3), ca.MX.sym("o", 1)
        return ca.Function(name, [x, o], [2.02 * x.T], inames, onames, opts)


def test_derivative_checker_detects_a_wrong_gradient(capfd) -> None:
    """Control for the parsing below: a 1 % gradient error gives '*' lines and an error count."""
    cb = _WrongGradient()
    x = ca.MX.sym("x", 3)
    flagged, text = run_derivative_checker({"x": x, "f": cb(x) + ca.sum1(ca.sin(x))}, np.array([1.0, -2.0, 0.5]),
                                           capfd)
    assert len(flagged) == 3 and all("grad_f" in ln for ln in flagged)
    assert re.search(r"Derivative checker detected 3 error", text)


@pytest.mark.parametrize(("formulation", "constraint", "horizon"),
                         [("single", "penalty", 3), ("single", "hard", 3), ("multiple", "hard", 1)])
def test_ipopt_second_order_derivative_check(formulation: str, constraint: str, horizon: int, capfd) -> None:
    """grad_f, jac_g and the Lagrangian Hessian (objective and each constraint) pass IPOPT's checker.

    (Multiple shooting checks each of its L*H + 3 constraint Hessians separately, so it runs at T=1.)
    """
    model = make_model("velocity", horizon=horizon)
    pr = make_problem(model, horizon, formulation, constraint)
    nlp = pr.nlp
    rng = np.random.default_rng(6)
    z = rng.standard_normal(nlp.w.numel())
    # bounded away from 0, so that tiny entries of grad ‖δ‖² do not turn the FD bias into a large relative error
    x0 = nlp.initial_guess(pr.p) + 0.05 * np.sign(z) * (1 + np.abs(z))
    lbg, ubg = nlp.bounds_g()
    flagged, text = run_derivative_checker(nlp.nlp, x0, capfd, p=pr.p, lbg=lbg, ubg=ubg,
                                           lam_g0=rng.standard_normal(nlp.ng))
    assert not flagged, "\n".join(flagged[:20])
    assert "No errors detected by derivative checker" in text


# ============================================================================ 4. solvers agree
@cache
def solve_problem(formulation: str, constraint: str) -> Problem:
    return make_problem(make_model("position", horizon=T_SOLVE), T_SOLVE, formulation, constraint)


@cache
def built_solver(formulation: str, constraint: str, name: str, tol: float = solvers.DEFAULT_TOL):
    return make_solver(solve_problem(formulation, constraint).nlp, name, tol)


@cache
def solved(formulation: str, constraint: str, name: str) -> solvers.SolveResult:
    """Each solver's default-settings solve of the shared problem, computed once per session."""
    return built_solver(formulation, constraint, name).solve(solve_problem(formulation, constraint).p)


@cache
def reference(constraint: str) -> tuple[solvers.SolveResult, np.ndarray]:
    """A tight IPOPT solve of the single-shooting problem, checked to be a KKT point here.

    Returns the result and, for the hard constraint, the multiplier ν of ``w = Jᵀν`` (else zeros).
    """
    pr = solve_problem("single", constraint)
    res = make_solver(pr.nlp, "ipopt", 1e-10).solve(pr.p)
    assert res.status == "solved", res
    r, jac = pr.nlp.residual(res.w, pr.p)
    r, jac = np.asarray(r).ravel(), np.asarray(jac)
    if constraint == "penalty":
        assert np.abs(_grad(pr)(res.w)).max() < 1e-9
        return res, np.zeros(3)
    nu = np.linalg.lstsq(jac.T, res.w, rcond=None)[0]  # stationarity of ‖w‖² + νᵀr: w ∈ range(Jᵀ)
    assert np.abs(r).max() < 1e-10
    assert np.abs(res.w - jac.T @ nu).max() < 1e-10
    return res, nu


def _natural_formulation(name: str) -> str:
    return solvers.formulation_for(name)  # as Predictor picks


def _check_same_optimum(res: solvers.SolveResult, constraint: str, what: str) -> None:
    """Same optimum as :func:`reference`: cost within 1e-5 relative, δ within 1e-4.

    With the hard constraint a solver stops when ‖r‖∞ ≤ tol, and V moves to first order by 2νᵀr (the
    multiplier term), so that allowance (x 1.5) is added: at tol = 1e-6 it is ~1e-5 of V here.
    """
    ref, nu = reference(constraint)
    assert res.status == "solved", f"{what}: {res.status} ({res.message})"
    allowance = 1e-5 * ref.cost + 1.5 * 2 * np.linalg.norm(nu) * res.goal_error
    assert abs(res.cost - ref.cost) <= allowance, f"{what}: V = {res.cost!r}, reference {ref.cost!r}"
    err = np.abs(res.delta - ref.delta).max()
    assert err < 1e-4, f"{what}: |δ - δ_ref|_inf = {err:.2e}"
    np.testing.assert_allclose(res.states, ref.states, atol=1e-5, err_msg=what)


@pytest.mark.parametrize("name", [*SOLVERS, "torch-lbfgs", "torch-gauss-newton"])
def test_every_solver_reaches_the_same_optimum(name: str) -> None:
    ref = reference("penalty")[0]
    assert 0 < ref.goal_error < 0.01  # a reachable goal at λ = 1000
    if name in ("torch-lbfgs", "torch-gauss-newton"):
        pr = solve_problem("single", "penalty")
        cls = TorchLBFGS if name == "torch-lbfgs" else TorchGaussNewton
        res = cls(pr.model, skeleton(), pr.frame, T_SOLVE).solve(pr.p)  # the same parameters as CasADi's
    else:
        res = solved(_natural_formulation(name), "penalty", name)
    _check_same_optimum(res, "penalty", name)
    assert res.delta.shape == (T_SOLVE, 62) and res.states.shape == (T_SOLVE, 62)
    assert abs(res.goal_error - ref.goal_error) < 1e-6


@pytest.mark.parametrize("name", ["ipopt", "sqpmethod"])
@pytest.mark.parametrize("constraint", ["penalty", "hard"])
def test_single_and_multiple_shooting_give_the_same_optimum(name: str, constraint: str) -> None:
    if name == "sqpmethod" and constraint == "penalty":
        # sqpmethod on the multiple-shooting penalty problem may converge to another local minimum
        # (measured: V 13.7 vs 0.029) or stop at its iteration limit, depending on the CPU's floating
        # point (AVX-512 vs AVX2); the predictor runs sqpmethod on single shooting. What must hold
        # either way: the status follows the one status rule, and a "solved" point is a feasible
        # local optimum no better than the global one.
        res = solved("multiple", constraint, name)
        ref, _ = reference(constraint)
        assert res.status == solvers.solve_status(True, res.converged, res.max_iter_hit, res.goal_error), res
        assert res.status in ("solved", "max_iter", "goal_not_reached", "solver_failed")
        if res.status == "solved":
            pr = solve_problem("multiple", constraint)
            g = np.asarray(ca.Function("g", [pr.nlp.w, pr.nlp.p], [pr.nlp.nlp["g"]])(res.w, pr.p)).ravel()
            assert np.abs(g).max() < 1e-6, "a solved point satisfies the dynamics"
            assert res.cost >= ref.cost * (1 - 1e-6), "no point is below the global optimum"
        single = solved("single", constraint, name)
        _check_same_optimum(single, constraint, f"{name} single {constraint}")
        return
    for form in ("single", "multiple"):
        res = solved(form, constraint, name)
        _check_same_optimum(res, constraint, f"{name} {form} {constraint}")
        if constraint == "hard":
            assert res.goal_error < 1e-6


@pytest.mark.parametrize("name", [n for n in SOLVERS if n != "scipy-lbfgsb"])  # scipy: unconstrained only
def test_hard_constraint_solvers_agree(name: str) -> None:
    res = solved(_natural_formulation(name), "hard", name)
    _check_same_optimum(res, "hard", f"{name} hard")
    assert res.goal_error < 1e-5


def test_penalty_approaches_the_hard_constraint_as_lambda_grows() -> None:
    """‖δ_λ − δ_hard‖ = O(1/λ), and λ ‖r_λ‖ → ‖ν‖ (the hard problem's multiplier, w = Jᵀν)."""
    hard, nu = reference("hard")
    pr = solve_problem("single", "penalty")
    solver = built_solver("single", "penalty", "gauss-newton", 1e-8)
    lams = (1e2, 1e4, 1e6)
    dists, errs, costs = [], [], []
    for lam in lams:
        res = solver.solve(pr.nlp.pack(pr.nlp.unpack(pr.p).replace(lam=lam)))
        assert res.status in ("solved", "goal_not_reached"), res.message  # λ = 100 misses by > 1 cm
        dists.append(np.abs(res.delta - hard.delta).max())
        errs.append(res.goal_error)
        costs.append(res.cost)
    assert dists[0] > 30 * dists[1] > 900 * dists[2]
    assert dists[2] * lams[2] == pytest.approx(dists[1] * lams[1], rel=0.05)  # the 1/λ regime
    assert dists[2] < 1e-4 * np.abs(hard.delta).max()
    assert errs[2] * lams[2] == pytest.approx(np.linalg.norm(nu), rel=1e-3)
    assert errs[1] * lams[1] == pytest.approx(np.linalg.norm(nu), rel=1e-2)
    # V_λ increases to the hard optimum ‖δ*‖² from below
    assert costs[0] < costs[1] < costs[2] < hard.cost
    assert costs[2] == pytest.approx(hard.cost, rel=1e-4)


# ============================================================================ 6. failures are reported
@pytest.mark.parametrize("name", ["newton", "gauss-newton", "ipopt-lbfgs", "scipy-lbfgsb", "ipopt"])
def test_iteration_limit_is_reported_not_solved(name: str) -> None:
    assert name in SOLVERS
    form = _natural_formulation(name)
    pr = solve_problem(form, "penalty")
    res = make_solver(pr.nlp, name, max_iter=1).solve(pr.p)
    assert res.status != "solved", f"{name} claims 'solved' after one iteration ({res.message})"
    assert res.status in ("max_iter", "solver_failed", "goal_not_reached")
    assert not res.success
    assert np.isfinite(res.cost) and res.goal_error > reference("penalty")[0].goal_error


@pytest.mark.parametrize("name", [*SOLVERS])
def test_non_finite_parameters_give_solver_failed(name: str) -> None:
    """A NaN in the problem data (here the encoder state) is a failure, never an exception or 'solved'."""
    form = _natural_formulation(name)
    pr = solve_problem(form, "penalty")
    p = pr.p.copy()
    p[0] = np.nan
    res = built_solver(form, "penalty", name).solve(p)
    assert res.status == "solver_failed", f"{name}: {res.status} ({res.message})"
    assert not res.success


def test_unknown_solver_and_bad_spec_raise() -> None:
    pr = solve_problem("single", "penalty")
    with pytest.raises(ValueError, match="unknown solver"):
        make_solver(pr.nlp, "snopt")
    with pytest.raises(ValueError, match="formulation"):
        ProblemSpec(4, "right_wrist", "collocation")
    with pytest.raises(ValueError, match="constraint"):
        ProblemSpec(4, "right_wrist", constraint="soft")
    with pytest.raises(ValueError, match="horizon"):
        ProblemSpec(0, "right_wrist")
    with pytest.raises(ValueError):
        make_solver(solve_problem("single", "hard").nlp, "scipy-lbfgsb")  # unconstrained only


# ============================================================================ structure-exploiting pieces
@pytest.mark.parametrize("formulation", ["multiple", "ocp"])
@pytest.mark.parametrize("constraint", ["penalty", "hard"])
def test_stagewise_lagrangian_hessian_equals_casadi_hessian(constraint: str, formulation: str) -> None:
    """The hess_lag assembled from one stage equals CasADi's Hessian of the whole Lagrangian (a learned
    metric with a ramp, so every cost block is non-trivial)."""
    from trajopt_nlp.metric import DeltaMetric, ProcessNoise

    rng = np.random.default_rng(0)
    a = rng.standard_normal((62, 62))
    metric = DeltaMetric.learned(ProcessNoise(a @ a.T / 62 + 1e-2 * np.eye(62), 0.0, 1, 1), 0.5)
    pr = make_problem(make_model("damped", horizon=4), 4, formulation, constraint, metric=metric)
    nlp = pr.nlp
    x = nlp.initial_guess(pr.p) + 0.05 * rng.standard_normal(nlp.w.numel())
    lam_g = rng.standard_normal(nlp.ng)
    lag = 0.7 * nlp.nlp["f"] + ca.dot(ca.DM(lam_g), nlp.nlp["g"])
    ref = ca.Function("ref", [nlp.w, nlp.p], [ca.triu(ca.hessian(lag, nlp.w)[0])])(x, pr.p).full()
    ours = nlp.hess_lag(x, pr.p, 0.7, lam_g).full()
    assert np.abs(ref).max() > 1.0
    np.testing.assert_allclose(ours, ref, atol=1e-9 * np.abs(ref).max())
    with pytest.raises(ValueError, match="multiple-shooting and ocp"):
        _ = make_problem(make_model("damped", horizon=4), 4).nlp.hess_lag


def test_buffered_function_equals_the_plain_call() -> None:
    pr = make_problem(make_model("damped", horizon=T_GRAD), T_GRAD)
    w = random_delta(pr.nlp.w.numel(), seed=3)
    plain = [np.asarray(o) for o in pr.nlp.iterate(w, pr.p)]
    fast = pr.nlp.iterate_numeric(w, pr.p)
    assert len(plain) == len(fast) == 4
    for a, b in zip(plain, fast, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    w2 = random_delta(pr.nlp.w.numel(), seed=4)  # a second call overwrites nothing already returned
    again = pr.nlp.iterate_numeric(w2, pr.p)
    np.testing.assert_array_equal(fast[1], plain[1])
    assert np.abs(again[1] - fast[1]).max() > 0
    r, kp, states = pr.nlp.value_numeric(w, pr.p)  # the forward sweep alone: the same values
    for a, b in zip((r, kp, states), (fast[0], fast[2], fast[3]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_practical_stop_ends_early_close_to_the_strict_optimum() -> None:
    """Stopping when the key joints move < 0.1 mm: fewer iterations, the same prediction to < 1 mm."""
    pr = make_problem(make_model("damped", horizon=T_GRAD), T_GRAD)
    strict = make_solver(pr.nlp, "gauss-newton", 1e-9).solve(pr.p)
    practical = make_solver(pr.nlp, "gauss-newton", 1e-9, stop="practical").solve(pr.p)
    assert strict.status == practical.status == "solved", (strict.message, practical.message)
    assert practical.iterations < strict.iterations
    last = practical.extra["history"][-1]
    assert last["key_joint_move_m"] < solvers.KEY_JOINT_TOL and last["goal_error_m"] <= solvers.GOAL_TOL
    assert last["step"] == 1.0  # only a full step ends it: a backtracked one moves little far from the optimum too
    kp = [np.asarray(pr.nlp.iterate_numeric(r.w, pr.p)[2]) for r in (strict, practical)]
    assert np.max(np.linalg.norm(kp[0] - kp[1], axis=0)) < 1e-3
    with pytest.raises(ValueError, match="stop must be one of"):
        make_solver(pr.nlp, "gauss-newton", stop="soon")


@pytest.mark.parametrize("solver", ["gauss-newton", "gauss-newton-anderson"])
def test_practical_stop_checks_the_expected_last_step_by_a_forward_sweep(solver: str) -> None:
    """When the next step is expected to end the practical stop, the full Gauss-Newton step is tried with a
    forward sweep (no Jacobian) first; a solve that ends there returns that point's own states and V, and
    still ends near the strict optimum."""
    pr = make_problem(make_model("damped", horizon=T_GRAD), T_GRAD)
    ref = make_solver(pr.nlp, "newton", 1e-10).solve(pr.p)
    res = make_solver(pr.nlp, solver, 1e-9, stop="practical").solve(pr.p)
    assert res.status == "solved", res.message
    hist = res.extra["history"]
    assert res.extra["forward_evaluations"] >= 1 and hist[-1]["confirm"] and hist[-1]["full"]
    assert hist[-1]["key_joint_move_m"] < solvers.KEY_JOINT_TOL
    # the states and V of the point returned, not of the point before it
    _, states, cost, r = (np.asarray(a) for a in pr.nlp.report(res.w, pr.p))
    np.testing.assert_allclose(res.states, states.T, rtol=1e-12, atol=1e-12)
    assert res.cost == pytest.approx(float(cost.ravel()[0]), rel=1e-12)
    assert res.goal_error == pytest.approx(float(np.linalg.norm(r)), rel=1e-9, abs=1e-15)
    kp = [np.asarray(pr.nlp.iterate_numeric(x.w, pr.p)[2]) for x in (ref, res)]
    assert np.max(np.linalg.norm(kp[0] - kp[1], axis=0)) < 1e-3
    # every trial is one evaluation: the Jacobian-free ones that ended or continued, and the full ones
    assert res.extra["evaluations"] + res.extra["forward_evaluations"] >= len(hist) + 1


def test_a_refused_last_step_trial_is_not_repeated_and_keeps_the_extrapolation() -> None:
    """A far goal (found in review): near the optimum the full Gauss-Newton step can fail Armijo while half
    steps move the key joints < 0.1 mm. The trial must then give way to the Anderson extrapolation and not
    run again at once; before, it repeated on every iterate, on plain half steps, until max_iter."""
    pr = make_problem(make_model("damped", horizon=6), 6, shift=np.array([1.5, 0.5, 0.8]))
    res = solvers.GaussNewton(pr.nlp, 1e-6, max_iter=100, stop="practical", anderson=2).solve(pr.p)
    assert res.status == "solved", res.message
    hist = res.extra["history"]
    refused = [i for i, h in enumerate(hist) if h["refused"]]
    assert refused and all(hist[i]["confirm"] and not hist[i]["full"] for i in refused)
    assert all(not hist[i + 1]["confirm"] for i in refused if i + 1 < len(hist))
    assert any(hist[i]["accelerated"] for i in refused)  # a refused trial, then the extrapolation taken
    ref = make_solver(pr.nlp, "newton", 1e-10).solve(pr.p)
    kp = [np.asarray(pr.nlp.iterate_numeric(x.w, pr.p)[2]) for x in (ref, res)]
    assert np.max(np.linalg.norm(kp[0] - kp[1], axis=0)) < 1e-3


def test_expect_last_reads_the_moves_of_the_last_steps() -> None:
    tol = solvers.KEY_JOINT_TOL

    def h(*moves: float) -> list[dict]:
        return [{"key_joint_move_m": m} for m in moves]

    assert not solvers.expect_last([])
    assert solvers.expect_last(h(0.5 * tol))  # a small step that did not end it (shortened, or goal away)
    assert not solvers.expect_last(h(10 * tol))
    assert solvers.expect_last(h(10 * tol, 2 * tol))  # next, at the same rate: 0.4 tol
    assert not solvers.expect_last(h(3 * tol, 2 * tol))  # next: 1.3 tol
    assert not solvers.expect_last(h(2 * tol, 3 * tol))  # growing


def test_anderson_acceleration_keeps_v_decreasing_and_reaches_the_optimum(monkeypatch) -> None:
    """gauss-newton-anderson: every iterate lowers V, it ends at the strict optimum, and an extrapolation that
    does not lower V is dropped for the plain Gauss-Newton step (forced here by a wild γ)."""
    pr = make_problem(make_model("damped", horizon=T_GRAD), T_GRAD)
    ref = make_solver(pr.nlp, "newton", 1e-10).solve(pr.p)
    lam = pr.nlp.unpack(pr.p).lam

    def values(res) -> list[float]:
        return [float(h["goal_error_m"]) for h in res.extra["history"]]

    aa = make_solver(pr.nlp, "gauss-newton-anderson", 1e-8).solve(pr.p)
    assert aa.status == "solved", aa.message
    assert any(h["accelerated"] for h in aa.extra["history"])
    np.testing.assert_allclose(aa.w, ref.w, atol=1e-6)
    assert aa.cost == pytest.approx(ref.cost, rel=1e-9)
    practical = make_solver(pr.nlp, "gauss-newton-anderson", 1e-9, stop="practical").solve(pr.p)
    kp = [np.asarray(pr.nlp.iterate_numeric(r.w, pr.p)[2]) for r in (ref, practical)]
    assert np.max(np.linalg.norm(kp[0] - kp[1], axis=0)) < 1e-3
    assert values(practical)[-1] <= solvers.GOAL_TOL
    assert practical.extra["history"][-1]["full"]  # a shortened extrapolation never ends it
    # the V of each iterate, recomputed: strictly decreasing
    trace = []
    orig = pr.nlp.gauss_newton_numeric

    def record(w, p):
        out = orig(w, p)
        trace.append(float(w @ w + lam * out[0].ravel() @ out[0].ravel()))
        assert trace[-1] == pytest.approx(float(out[4][0, 0]), rel=1e-12)  # the V it returns
        return out

    monkeypatch.setattr(pr.nlp, "gauss_newton_numeric", record)
    solver = make_solver(pr.nlp, "gauss-newton-anderson", 1e-8)
    res = solver.solve(pr.p)
    accepted = [trace[0]]
    for v in trace[1:]:
        if v <= accepted[-1] * (1 + solvers.V_ROUNDING):
            accepted.append(v)
    assert len(accepted) - 1 >= res.iterations  # each iteration ends at a lower V (to its rounding error)
    # a wild extrapolation is refused: the solve falls back to Gauss-Newton steps and still converges
    trace.clear()
    monkeypatch.setattr(np.linalg, "lstsq", lambda a, b, rcond=None: (np.full(a.shape[1], 1e3), None, None, None))
    monkeypatch.setattr(solvers, "_small_lstsq", lambda cols, b: np.full(len(cols), 1e3))
    wild = solver.solve(pr.p)
    assert wild.status == "solved", wild.message
    assert not any(h["accelerated"] for h in wild.extra["history"])
    np.testing.assert_allclose(wild.w, ref.w, atol=1e-6)
    with pytest.raises(ValueError, match="anderson"):
        solvers.GaussNewton(pr.nlp, anderson=2, memory=3)


@pytest.mark.parametrize("anderson", [0, 1, 3])
def test_torch_gauss_newton_takes_the_casadi_gauss_newton_steps(anderson: int) -> None:
    """The same algorithm in torch autograd: the same iterates, so the benchmark's time ratio is per iteration
    (and predict_batch's Anderson-accelerated torch solver is the default's algorithm)."""
    pr = solve_problem("single", "penalty")
    ours = solvers.GaussNewton(pr.nlp, 1e-6, anderson=anderson).solve(pr.p)
    theirs = TorchGaussNewton(pr.model, skeleton(), pr.frame, T_SOLVE, 1e-6, anderson=anderson).solve(pr.p)
    assert ours.status == theirs.status == "solved"
    assert ours.iterations == theirs.iterations
    np.testing.assert_allclose(theirs.w, ours.w, atol=1e-8)


@pytest.mark.parametrize("name", ["ipopt", "fatrop"])
def test_ocp_formulation_gives_the_single_shooting_optimum(name: str) -> None:
    """The stage-wise ocp form (fatrop's structure; IPOPT with the stage-assembled Hessian) has the
    single-shooting optimum, penalty and hard."""
    for constraint in ("penalty", "hard"):
        pr = solve_problem("ocp", constraint)
        res = make_solver(pr.nlp, name, 1e-8).solve(pr.p)
        _check_same_optimum(res, constraint, f"{name} ocp {constraint}")
    with pytest.raises(ValueError, match="ocp"):
        make_solver(solve_problem("single", "penalty").nlp, "fatrop")


def test_termination_of_nlpsol_comes_from_its_stats_not_its_message() -> None:
    """A solver's stop reason is read from CasADi's unified status, never parsed from message text."""
    x = ca.MX.sym("x", 2)
    rosen = {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2}
    quiet = {"print_time": 0, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    for max_iter, expected in ((2, solvers.Termination.MAX_ITER), (200, solvers.Termination.CONVERGED)):
        s = ca.nlpsol("rosen", "ipopt", rosen, {**quiet, "ipopt.max_iter": max_iter})
        s(x0=[-1.2, 1.0])
        assert solvers.Termination.of_nlpsol(s.stats()) is expected
    assert solvers.Termination.of_nlpsol({"success": False, "unified_return_status": "SOLVER_RET_NAN",
                                          "return_status": "Maximum_Iterations_Exceeded"}) is solvers.Termination.FAILED


def test_parameters_are_named_blocks_packed_in_one_place() -> None:
    pr = solve_problem("single", "penalty")
    nlp = pr.nlp
    prm = nlp.unpack(pr.p)
    assert prm.h0.shape == (nlp.nh,) and prm.x0.shape == (nlp.d,) and prm.offset.shape == (nlp.d,)
    assert prm.goal.shape == (3,) and isinstance(prm.lam, float) and prm.lam == pr.lam
    np.testing.assert_array_equal(nlp.pack(prm), pr.p)
    np.testing.assert_allclose(prm.goal, pr.goal)
    moved = nlp.unpack(nlp.pack(prm.replace(goal=prm.goal + 1.0, lam=7.0)))
    np.testing.assert_allclose(moved.goal, prm.goal + 1.0)
    assert moved.lam == 7.0 and np.array_equal(moved.h0, prm.h0)
    with pytest.raises(ValueError, match="goal"):
        nlp.pack(prm.replace(goal=np.zeros(2)))
    with pytest.raises(ValueError, match="NaN"):
        nlp.pack(prm.replace(lam=float("nan")))
    with pytest.raises(ValueError, match="entries"):
        nlp.unpack(pr.p[:-1])


@pytest.mark.parametrize("residual", ["position", "damped"])
def test_every_solver_implements_the_one_protocol_and_torch_reads_the_same_parameters(residual: str) -> None:
    """Every solver is a ``solvers.Solver``; the torch baselines start from the decoder carry packed in p
    (split_carry inverts decoder_carry) and match the encoder's own start on the same window."""
    from trajopt_nlp.export import decoder_carry, split_carry
    from trajopt_nlp.torch_baseline import decoder_start

    model = make_model(residual, horizon=4)
    pr = make_problem(model, 4)
    for name in ("gauss-newton", "gauss-newton-adaptive", "newton", "scipy-lbfgsb", "ipopt-lbfgs"):
        assert isinstance(make_solver(pr.nlp, name), solvers.Solver), name
    for cls in (TorchLBFGS, TorchGaussNewton):
        assert isinstance(cls(model, skeleton(), pr.frame, 4), solvers.Solver)
    with torch.no_grad():
        h, x0, off, xp = model.prepare(torch.as_tensor(pr.canon)[None])
    h2, x0_2, off2, xp2, goal, lam = decoder_start(model, pr.p)
    torch.testing.assert_close(h2, h.double(), atol=1e-12, rtol=0)
    torch.testing.assert_close(x0_2, x0.double(), atol=1e-12, rtol=0)
    torch.testing.assert_close(off2, off.double(), atol=1e-12, rtol=0)
    assert (xp2 is None) == (residual == "position")  # a position residual's step carries no x_prev
    if xp2 is not None:
        torch.testing.assert_close(xp2, xp.double(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(goal[0].numpy(), pr.goal)
    assert lam == pr.lam
    hh, _ = split_carry(model, decoder_carry(model, h, xp))
    torch.testing.assert_close(hh, h)
    with pytest.raises(ValueError, match="one goal weight"):
        decoder_start(model, np.stack([pr.p, pr.nlp.pack(pr.nlp.unpack(pr.p).replace(lam=2 * pr.lam))]))


def test_batch_loop_stops_a_non_finite_window_at_once_and_solves_the_others() -> None:
    """solve_batch_gauss_newton on a linear residual r = A z - b (one Gauss-Newton step solves it exactly), one
    window returning NaN: that one fails at once (as GaussNewton), the others converge at the same optimum."""
    rng = np.random.default_rng(0)
    n, lam = 12, 50.0
    A, b = rng.standard_normal((3, n)), rng.standard_normal((4, 3))
    calls = []

    def evaluate(z, idx):
        calls.append(list(idx))
        r = z @ A.T - b[idx]
        r[idx == 2] = np.nan
        return solvers.BatchEvaluation(r, np.repeat(A[None], len(idx), 0), np.zeros((len(idx), 2, 3)))

    z, ev, iters, terms, msgs = solvers.solve_batch_gauss_newton(
        evaluate, lambda s: s.reshape(len(s), -1, 3), np.zeros((4, n)), lam, 1e-9, 20, "strict")
    assert terms[2] is solvers.Termination.FAILED and msgs[2] == "non-finite residual or Jacobian"
    assert all(2 not in c for c in calls[1:])  # never evaluated again
    z_star = np.linalg.solve(np.eye(n) + lam * A.T @ A, lam * A.T @ b.T).T  # min |z|^2 + lam |A z - b|^2
    for i in (0, 1, 3):
        assert terms[i] is solvers.Termination.CONVERGED and iters[i] <= 2
        np.testing.assert_allclose(z[i], z_star[i], atol=1e-9)


@pytest.mark.parametrize("m", [1, 2])
def test_anderson_small_least_squares_is_lapacks(m: int) -> None:
    """The closed-form fit of one or two columns equals np.linalg.lstsq, and hands degenerate columns to it."""
    rng = np.random.default_rng(m)
    for scale in (1.0, 1e-6):
        F = rng.standard_normal((500, m))
        if m == 2:
            F[:, 1] = F[:, 0] + scale * rng.standard_normal(500)
        b = rng.standard_normal(500)
        got, want = solvers._small_lstsq(list(F.T), b), np.linalg.lstsq(F, b, rcond=solvers.LSTSQ_RCOND)[0]
        np.testing.assert_allclose(got, want, rtol=1e-12 if scale == 1.0 else 1e-8)  # near-parallel: cond ~1e6
    assert solvers._small_lstsq([np.zeros(5)], np.ones(5)) is None
    assert solvers._small_lstsq([np.ones(5), 2 * np.ones(5)], np.ones(5)) is None
