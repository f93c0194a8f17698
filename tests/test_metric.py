"""The δ metric (trajopt_nlp.metric): its algebra, its estimate, and the NLP built with it.

Oracles: scikit-learn's Ledoit–Wolf for the shrinkage, ``model.decode`` for the teacher-forced
residuals, torch autograd and central differences for every derivative of the metric's NLP, and
a second solver / formulation for its optimum.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch
from _goal_setup import clip_states, make_model, make_problem, torch_cost

from trajopt_nlp.canonical import canonicalize_windows
from trajopt_nlp.metric import DeltaMetric, ProcessNoise, estimate_process_noise, ledoit_wolf
from trajopt_nlp.solvers import make_solver

D = 62


def random_spd(d: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((d, d)) * rng.uniform(0.05, 1.0, size=d)
    return a @ a.T / d + 1e-3 * np.eye(d)


def learned(seed: int = 0, ramp: float = 0.5, d: int = D) -> DeltaMetric:
    return DeltaMetric.learned(ProcessNoise(random_spd(d, seed), 0.0, 100, 4), ramp)


# ============================================================================ algebra
@pytest.mark.parametrize("ramp", [0.0, 0.5, 1.0])
def test_reparametrisation_is_the_metric(ramp: float) -> None:
    """δ_k = s_k L z_k: whiten inverts it, ‖z‖² = Σ s_k⁻² δᵀΣ⁻¹δ, and the CasADi versions agree."""
    sigma = random_spd(8, seed=3)
    m = DeltaMetric.learned(ProcessNoise(sigma, 0.0, 10, 5), ramp)
    rng = np.random.default_rng(1)
    z = rng.standard_normal((5, 8))
    delta = m.delta(z)
    np.testing.assert_allclose(m.whiten(delta), z, atol=1e-12)
    s = (np.arange(1, 6) / 5) ** ramp
    direct = sum(d @ np.linalg.solve(sigma, d) / s[k] ** 2 for k, d in enumerate(delta))
    assert m.cost(delta) == pytest.approx(direct, rel=1e-10)
    assert float(np.sum(z ** 2)) == pytest.approx(direct, rel=1e-10)
    zs = ca.MX.sym("z", 8, 5)
    f = ca.Function("f", [zs], [m.delta_sym(zs), m.whiten_sym(m.delta_sym(zs))])
    d_sym, z_back = f(z.T)
    np.testing.assert_allclose(np.asarray(d_sym).T, delta, atol=1e-12)
    np.testing.assert_allclose(np.asarray(z_back).T, z, atol=1e-10)


def test_diagonal_and_identity() -> None:
    w = np.linspace(0.5, 4.0, 6)
    m = DeltaMetric.diagonal(w)
    delta = np.random.default_rng(0).standard_normal((3, 6))
    assert m.cost(delta) == pytest.approx(float(np.sum(w * delta ** 2)), rel=1e-12)
    assert DeltaMetric.identity(6).is_identity and not DeltaMetric.identity(6, ramp=0.5).is_identity
    noise = ProcessNoise(random_spd(6), 0.0, 10, 3)
    diag = DeltaMetric.named("diagonal", 6, noise)
    assert diag.cost(delta) == pytest.approx(float(np.sum(delta ** 2 / np.diag(noise.cov))), rel=1e-12)


def test_bad_metric_inputs_raise() -> None:
    with pytest.raises(ValueError, match="metric must be one of"):
        DeltaMetric.named("mahalanobis", 6, None)
    with pytest.raises(ValueError, match="process-noise estimate"):
        DeltaMetric.named("learned", 6, None)
    with pytest.raises(ValueError, match="positive"):
        DeltaMetric.diagonal(np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="invertible"):
        DeltaMetric("learned", np.zeros((3, 3)))
    with pytest.raises(ValueError, match="ramp"):
        DeltaMetric.identity(3, ramp=-1.0)
    with pytest.raises(ValueError, match="positive definite"):
        ProcessNoise(-np.eye(3), 0.0, 1, 1)
    with pytest.raises(ValueError, match="dimension"):
        DeltaMetric.named("learned", 5, ProcessNoise(np.eye(6), 0.0, 1, 1))


# ============================================================================ estimate
def test_ledoit_wolf_matches_scikit_learn() -> None:
    """Our shrinkage of the correlations equals scikit-learn's Ledoit–Wolf on the standardised samples."""
    from sklearn.covariance import ledoit_wolf as sk_lw

    rng = np.random.default_rng(0)
    x = rng.standard_normal((60, 10)) @ rng.standard_normal((10, 10)) * np.linspace(0.1, 3.0, 10)
    cov, rho = ledoit_wolf(x)
    sig = np.sqrt((x ** 2).mean(axis=0))
    sk_cov, sk_rho = sk_lw(x / sig, assume_centered=True)
    assert 0.0 < rho < 1.0
    assert rho == pytest.approx(sk_rho, rel=1e-10)
    np.testing.assert_allclose(cov, sk_cov * np.outer(sig, sig), rtol=1e-10, atol=1e-14)
    # many samples of a correlated Gaussian: little shrinkage, the true covariance; independent DOF:
    # the true correlation is the target, so it shrinks all the way
    true = random_spd(4, seed=9)
    y = rng.multivariate_normal(np.zeros(4), true, size=200000)
    cov_y, rho_y = ledoit_wolf(y)
    assert rho_y < 0.01
    np.testing.assert_allclose(cov_y, true, atol=0.02 * np.abs(true).max())
    _, rho_ind = ledoit_wolf(rng.standard_normal((200000, 4)) * np.array([1.0, 2.0, 0.5, 0.1]))
    assert rho_ind > 0.5


@pytest.mark.data
@pytest.mark.parametrize("residual", ["position", "damped"])
def test_process_residuals_make_the_decoder_reproduce_the_data(residual: str) -> None:
    """Fed back as δ, the teacher-forced residuals reproduce the target frames exactly (``model.decode``)."""
    model = make_model(residual, horizon=6)
    n_obs, steps = model.cfg.observed_frames, 6
    s = clip_states()
    wins = canonicalize_windows(np.stack([s[i:i + n_obs + steps] for i in range(0, 40, 5)]), n_obs - 1,
                                model.cfg.canonical)
    w = torch.as_tensor(wins)
    with torch.no_grad():
        h, x0, off, xp = model.prepare(w[:, :n_obs])
        targets = model.normalize(w[:, n_obs:]) - off[:, None]
        delta = model.process_residuals(h, x0, targets, xp)
        replay = model.decode(h, x0, steps, delta, xp)
    np.testing.assert_allclose(replay.numpy(), targets.numpy(), atol=1e-10)
    assert delta.abs().max() > 1e-3  # the untrained model does not predict the data by itself
    # the estimate is the shrunk second moment of the residual sums / sqrt(K)
    noise = estimate_process_noise(model, wins)
    sums = delta.sum(dim=1).numpy() / np.sqrt(steps)
    np.testing.assert_allclose(noise.cov, ledoit_wolf(sums)[0], rtol=1e-10, atol=1e-14)
    assert (noise.n_samples, noise.steps) == (len(wins), steps)
    assert next(model.parameters()).dtype == torch.float64  # the model itself is left as it was


# ============================================================================ the NLP with a metric
@pytest.mark.data
@pytest.mark.parametrize("name", ["learned", "diagonal"])
def test_gradient_with_a_metric_matches_torch_and_finite_differences(name: str) -> None:
    model = make_model("damped", horizon=5)
    noise = ProcessNoise(random_spd(D, seed=2), 0.0, 100, 5)
    metric = DeltaMetric.named(name, D, noise, ramp=0.5)
    pr = make_problem(model, 5, metric=metric)
    z = 0.2 * np.random.default_rng(4).standard_normal(pr.nlp.w.numel())
    v, g = pr.nlp.f_grad(z, pr.p)
    v, g = float(v), np.asarray(g).ravel()
    zt = torch.tensor(z.reshape(5, -1), dtype=torch.float64, requires_grad=True)
    v_t = torch_cost(model, pr.canon, pr.goal, pr.lam, pr.frame, zt, metric.stacked(5))
    (g_t,) = torch.autograd.grad(v_t, zt)
    assert v == pytest.approx(v_t.item(), rel=1e-12)
    scale = np.abs(g).max()
    assert scale > 1.0
    assert np.abs(g - g_t.numpy().ravel()).max() / scale < 1e-10
    e = np.eye(len(z))
    g_fd = np.array([(float(pr.nlp.f(z + 1e-6 * e[i], pr.p)) - float(pr.nlp.f(z - 1e-6 * e[i], pr.p))) / 2e-6
                     for i in range(len(z))])
    assert np.abs(g - g_fd).max() / scale < 1e-7
    # the trajectory's δ is L z per step (normalised units), the cost its metric
    delta = pr.nlp.report(z, pr.p)[0]
    np.testing.assert_allclose(np.asarray(delta).T, metric.delta(z.reshape(5, -1)), atol=1e-12)


@pytest.mark.data
def test_every_formulation_and_solver_finds_the_same_metric_optimum() -> None:
    """Gauss–Newton (white z), Newton, IPOPT on single shooting and IPOPT on multiple shooting (the metric
    applied to δ = x̃ − GRU(·) by whitening) reach one optimum: same δ, same cost."""
    model = make_model("position", horizon=4)
    metric = learned(seed=5, ramp=0.5)
    single = make_problem(model, 4, metric=metric)
    ref = make_solver(single.nlp, "ipopt", 1e-10).solve(single.p)
    assert ref.status == "solved", ref.message
    assert ref.cost == pytest.approx(metric.cost(ref.delta) + single.lam * ref.goal_error ** 2, rel=1e-9)
    for name in ("gauss-newton", "newton"):
        res = make_solver(single.nlp, name, 1e-8).solve(single.p)
        assert res.status == "solved", (name, res.message)
        assert res.cost == pytest.approx(ref.cost, rel=1e-6), name
        np.testing.assert_allclose(res.delta, ref.delta, atol=1e-5, err_msg=name)
    multi = make_problem(model, 4, "multiple", metric=metric)
    res = make_solver(multi.nlp, "ipopt", 1e-10).solve(multi.p)
    assert res.status == "solved", res.message
    assert res.cost == pytest.approx(ref.cost, rel=1e-6)
    np.testing.assert_allclose(res.delta, ref.delta, atol=1e-5)
    # a different metric gives a different optimum (the test can tell metrics apart)
    plain = make_solver(make_problem(model, 4).nlp, "ipopt", 1e-10).solve(single.p)
    assert np.abs(plain.delta - ref.delta).max() > 1e-3


@pytest.mark.data
def test_torch_baseline_uses_the_metric() -> None:
    from _goal_setup import skeleton

    from trajopt_nlp.torch_baseline import TorchLBFGS

    model = make_model("position", horizon=4)
    metric = learned(seed=6, ramp=0.25)
    pr = make_problem(model, 4, metric=metric)
    ref = make_solver(pr.nlp, "ipopt", 1e-10).solve(pr.p)
    res = TorchLBFGS(model, skeleton(), pr.frame, 4, 1e-7, metric=metric).solve(pr.p)
    assert res.cost == pytest.approx(ref.cost, rel=1e-5)
    np.testing.assert_allclose(res.delta, ref.delta, atol=1e-4)


def test_spec_and_metric_must_agree() -> None:
    from trajopt_nlp.nlp import ProblemSpec

    with pytest.raises(ValueError, match="metric must be one of"):
        ProblemSpec(4, "right_wrist", metric="other")
