"""CasADi export of the GRU decoder vs torch float64: values, Jacobians, HVPs, causality, FD."""

from __future__ import annotations

import os
import warnings
from functools import cache

import casadi as ca
import numpy as np
import pytest
import torch

from trajopt_nlp import export
from trajopt_nlp.export import (
    DEFAULT_VARIANT,
    PRECISIONS,
    VARIANTS,
    CasadiGRU,
    GRUWeights,
    export_decoder,
    initial_state,
)
from trajopt_nlp.model import GRUConfig, MotionGRU

D, H, T = 6, 10, 5
LAM = 3.0


@pytest.fixture(scope="module", autouse=True)
def _kernel_cache(tmp_path_factory: pytest.TempPathFactory):
    """Compiled kernels go to a per-run folder, not ~/.cache."""
    old = os.environ.get("TRAJOPT_NLP_CACHE")
    os.environ["TRAJOPT_NLP_CACHE"] = str(tmp_path_factory.mktemp("kernels"))
    yield
    if old is None:
        os.environ.pop("TRAJOPT_NLP_CACHE", None)
    else:
        os.environ["TRAJOPT_NLP_CACHE"] = old


@cache
def make_model(num_layers: int) -> MotionGRU:
    """Small float64 model with all parameters (incl. the zero-initialised output bias) random."""
    torch.manual_seed(num_layers)
    rng = np.random.default_rng(num_layers)
    m = MotionGRU(GRUConfig(D, H, num_layers), mean=rng.standard_normal(D), std=rng.uniform(0.5, 2.0, D))
    with torch.no_grad():
        m.out.weight.normal_(0.0, 0.3)
        m.out.bias.normal_(0.0, 0.3)
        for c in m.cells:
            c.bias_hh.normal_(0.0, 0.5)
        if hasattr(m, "out_scale"):  # per-DOF output scale c of x + c ⊙ (W h + b)
            m.out_scale.uniform_(0.2, 2.0)
    return m.double().eval()


@cache
def exported(variant: str, num_layers: int) -> CasadiGRU:
    return export_decoder(make_model(num_layers), variant)


def point(num_layers: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(100 + seed)
    return rng.standard_normal(num_layers * H) * 0.5, rng.standard_normal(D), rng.standard_normal((D, T)) * 0.3


def torch_rollout(m: MotionGRU, h0: torch.Tensor, x0: torch.Tensor, delta_td: torch.Tensor) -> torch.Tensor:
    """S [T, D] from torch; δ as [T, D] (row k = δ_k), so S.reshape(-1) == casadi vec(S_n)."""
    L = m.cfg.num_layers
    return m.decode(h0.view(L, 1, H), x0.view(1, D), T, delta_td.view(1, T, D))[0]


def goal_terms(num_layers: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    return rng.standard_normal((3, D)), rng.standard_normal(3)


def V_casadi(g: CasadiGRU, h0: np.ndarray, x0: np.ndarray, A: np.ndarray, p: np.ndarray):
    De = ca.MX.sym("De", D, T)
    S = g.rollout(T)(h0, x0, De)
    V = ca.sumsqr(De) + LAM * ca.sumsqr(ca.mtimes(A, S[:, -1]) - p)
    return De, S, V


ALL = [(v, nl) for v in VARIANTS for nl in (1, 2)]


# -- values --------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant,num_layers", ALL)
def test_rollout_matches_torch(variant: str, num_layers: int) -> None:
    m, g = make_model(num_layers), exported(variant, num_layers)
    h0, x0, dl = point(num_layers)
    S = np.array(g.rollout(T)(h0, x0, dl))
    with torch.no_grad():
        St = torch_rollout(m, torch.tensor(h0), torch.tensor(x0), torch.tensor(dl.T.copy())).numpy().T
    assert S.shape == (D, T)
    assert np.abs(S - St).max() <= 1e-9
    # the step alone, and δ entering only outside it
    xn, hn = g.step(x0, h0)
    with torch.no_grad():
        hs = list(torch.tensor(h0).view(num_layers, 1, H).unbind(0))
        inp = torch.tensor(x0).view(1, D)
        for i, cell in enumerate(m.cells):
            hs[i] = cell(inp, hs[i])
            inp = hs[i]
        scale = m.out_scale if hasattr(m, "out_scale") else 1.0
        xt = torch.tensor(x0) + (scale * m.out(inp))[0]
    assert np.abs(np.array(xn).ravel() - xt.numpy()).max() <= 1e-12
    assert np.abs(np.array(hn).ravel() - torch.cat(hs, 1)[0].numpy()).max() <= 1e-12
    assert np.abs(S[:, 0] - (np.array(xn).ravel() + dl[:, 0])).max() <= 1e-12


def test_reference_detects_b_hn_placement() -> None:
    """The torch comparison is sharp: b_hn outside the reset product (a classic bug) is far off."""
    m, (h0, x0, _) = make_model(1), point(1)
    c = m.cells[0]
    Wi, Wh = c.weight_ih.detach().numpy(), c.weight_hh.detach().numpy()
    bi, bh = c.bias_ih.detach().numpy(), c.bias_hh.detach().numpy()
    gi, gh = Wi @ x0 + bi, Wh @ h0 + bh
    r = 1 / (1 + np.exp(-(gi[:H] + gh[:H])))
    z = 1 / (1 + np.exp(-(gi[H:2 * H] + gh[H:2 * H])))
    n_bad = np.tanh(gi[2 * H:] + bh[2 * H:] + r * (Wh @ h0)[2 * H:])
    h_bad = (1 - z) * n_bad + z * h0
    _, hn = exported("mx", 1).step(x0, h0)
    assert np.abs(np.array(hn).ravel() - h_bad).max() > 1e-3


def test_initial_state_and_denormalize_match_forward() -> None:
    m = make_model(2)
    rng = np.random.default_rng(3)
    obs = rng.standard_normal((7, D)) * m.std.numpy() + m.mean.numpy()
    dl = rng.standard_normal((D, T)) * 0.2
    h0, x0, off = initial_state(m, obs)
    assert h0.shape == (2 * H,) and x0.shape == (D,) and off.shape == (D,)
    g = exported("kernel", 2)
    S = g.denormalize(np.array(g.rollout(T)(h0, x0, dl)), off)
    S_ca = np.array(g.denormalize(g.rollout(T)(h0, x0, ca.DM(dl)), off))
    with torch.no_grad():
        ref = m(torch.tensor(obs)[None], T, torch.tensor(dl.T.copy())[None])[0].numpy().T
    assert np.abs(S - ref).max() <= 1e-9
    assert np.abs(S_ca - ref).max() <= 1e-9
    assert np.allclose(g.normalize(g.denormalize(dl, off), off), dl)
    assert np.allclose(g.normalize(obs[-1], off), x0)  # the decoder starts at the last observed state


# -- first derivatives ---------------------------------------------------------------------------
@cache
def jacobian_S(variant: str, num_layers: int) -> tuple[np.ndarray, np.ndarray]:
    """(sparsity pattern, values) of d vec(S_n) / d vec(δ) at ``point(num_layers, 1)``."""
    h0, x0, dl = point(num_layers, 1)
    De = ca.MX.sym("De", D, T)
    S = exported(variant, num_layers).rollout(T)(h0, x0, De)
    Jexpr = ca.jacobian(ca.vec(S), ca.vec(De))
    return np.array(ca.DM(Jexpr.sparsity(), 1)), np.array(ca.Function("J", [De], [Jexpr])(dl))


@pytest.mark.parametrize("variant,num_layers", ALL)
def test_jacobian_matches_torch(variant: str, num_layers: int) -> None:
    m = make_model(num_layers)
    h0, x0, dl = point(num_layers, 1)
    _, J = jacobian_S(variant, num_layers)
    h0t, x0t = torch.tensor(h0), torch.tensor(x0)
    Jt = torch.autograd.functional.jacobian(
        lambda d: torch_rollout(m, h0t, x0t, d.view(T, D)).reshape(-1), torch.tensor(dl.T.reshape(-1).copy()))
    assert np.abs(J - Jt.numpy()).max() <= 1e-8 * max(1.0, np.abs(J).max())


@pytest.mark.parametrize("variant", VARIANTS)
def test_gauss_newton_jacobian_and_gradient(variant: str) -> None:
    """J = d(A s_T)/dδ (3 reverse directions: the cached mat-mat path) and ∇V vs torch."""
    m, g = make_model(2), exported(variant, 2)
    h0, x0, dl = point(2, 2)
    A, p = goal_terms(2)
    De, S, V = V_casadi(g, h0, x0, A, p)
    f = ca.Function("f", [De], [ca.jacobian(ca.mtimes(A, S[:, -1]), ca.vec(De)), ca.gradient(V, De)])
    J, G = (np.array(o) for o in f(dl))
    d = torch.tensor(dl.T.copy(), requires_grad=True)
    At, pt = torch.tensor(A), torch.tensor(p)
    St = torch_rollout(m, torch.tensor(h0), torch.tensor(x0), d)
    Vt = (d ** 2).sum() + LAM * ((At @ St[-1] - pt) ** 2).sum()
    (Gt,) = torch.autograd.grad(Vt, d)
    Jt = torch.autograd.functional.jacobian(
        lambda dd: At @ torch_rollout(m, torch.tensor(h0), torch.tensor(x0), dd.view(T, D))[-1],
        torch.tensor(dl.T.reshape(-1).copy()))
    assert np.abs(J - Jt.numpy()).max() <= 1e-8
    assert np.abs(G - Gt.numpy().T).max() <= 1e-8


@pytest.mark.parametrize("variant", VARIANTS)
def test_gradient_central_differences(variant: str) -> None:
    g = exported(variant, 1)
    h0, x0, dl = point(1, 3)
    A, p = goal_terms(1)
    De, _, V = V_casadi(g, h0, x0, A, p)
    fV = ca.Function("V", [De], [V])
    G = np.array(ca.Function("G", [De], [ca.gradient(V, De)])(dl))
    rng = np.random.default_rng(4)
    eps = 1e-5
    for _ in range(3):
        u = rng.standard_normal((D, T))
        fd = (float(fV(dl + eps * u)) - float(fV(dl - eps * u))) / (2 * eps)
        an = float(np.sum(G * u))
        assert abs(fd - an) <= 1e-6 * max(1.0, abs(an))
    for (i, k) in ((0, 0), (D - 1, T - 1), (2, 1)):
        e = np.zeros((D, T))
        e[i, k] = eps
        fd = (float(fV(dl + e)) - float(fV(dl - e))) / (2 * eps)
        assert abs(fd - G[i, k]) <= 1e-6 * max(1.0, abs(G[i, k]))


# -- causality -------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
def test_delta_affects_only_current_and_later_steps(variant: str) -> None:
    sp, J = jacobian_S(variant, 2)
    for j in range(T):  # output step j
        for k in range(T):  # input δ_k
            blk_sp = sp[j * D:(j + 1) * D, k * D:(k + 1) * D]
            blk = J[j * D:(j + 1) * D, k * D:(k + 1) * D]
            if j < k:
                assert not blk_sp.any(), f"s_{j} structurally depends on δ_{k}"
                assert not blk.any()
            elif j == k:
                assert np.array_equal(blk, np.eye(D))  # s̃_k = x_next + δ_k
            else:
                assert np.abs(blk).max() > 1e-6  # reaches later steps through the feedback


# -- second (and third) derivatives -------------------------------------------------------------
@pytest.mark.parametrize("variant", VARIANTS)
def test_hessian_vector_product_matches_torch_func(variant: str) -> None:
    m, g = make_model(2), exported(variant, 2)
    h0, x0, dl = point(2, 6)
    A, p = goal_terms(2)
    rng = np.random.default_rng(8)
    v = rng.standard_normal((D, T))
    De, S, _ = V_casadi(g, h0, x0, A, p)
    f = ca.sumsqr(ca.mtimes(A, S[:, -1])) + 0.1 * ca.sumsqr(S)
    Vv = ca.MX.sym("v", D, T)
    hv = np.array(ca.Function("hv", [De, Vv], [ca.jtimes(ca.gradient(f, De), De, Vv)])(dl, v))
    At, h0t, x0t = torch.tensor(A), torch.tensor(h0), torch.tensor(x0)

    def ft(d: torch.Tensor) -> torch.Tensor:
        St = torch_rollout(m, h0t, x0t, d)
        return ((At @ St[-1]) ** 2).sum() + 0.1 * (St ** 2).sum()

    _, hvt = torch.func.jvp(torch.func.grad(ft), (torch.tensor(dl.T.copy()),), (torch.tensor(v.T.copy()),))
    assert np.abs(hv - hvt.detach().numpy().T).max() <= 1e-8 * max(1.0, np.abs(hv).max())


@pytest.mark.parametrize("variant", ["blas", "kernel"])
def test_uncached_derivatives_stay_exact(variant: str) -> None:
    """Many reverse directions and third derivatives leave the cached path: still equal to "mx"."""
    h0, x0, dl = point(1, 9)
    out = []
    for var in (variant, "mx"):
        g = exported(var, 1)
        De = ca.MX.sym("De", D, T)
        S = g.rollout(T)(h0, x0, De)
        c = ca.sumsqr(S[:, -1]) ** 2
        hv = ca.jtimes(ca.gradient(c, De), De, ca.DM.ones(D, T))
        third = ca.jacobian(ca.dot(hv, ca.DM.ones(D, T)), ca.vec(De))  # d/dδ (vᵀ ∇²c v)
        adj = ca.jtimes(ca.vec(S), ca.vec(De), ca.DM.ones(D * T, 12), True)  # 12 > 8 adjoints
        out.append([np.array(o) for o in ca.Function("f", [De], [third, adj])(dl)])
    for a, b in zip(*out, strict=True):
        assert np.abs(a - b).max() <= 1e-8 * max(1.0, np.abs(b).max())


# -- API -------------------------------------------------------------------------------------------
def test_api_and_default() -> None:
    g = exported(DEFAULT_VARIANT, 2)
    assert DEFAULT_VARIANT == "kernel" and g.variant == "kernel"
    assert (g.state_dim, g.hidden_size, g.num_layers) == (D, H, 2)
    assert g.step.size_in(0) == (D, 1) and g.step.size_in(1) == (2 * H, 1)
    R = g.rollout(T)
    assert R.name_in() == ["h0", "x0_n", "delta_n"] and R.size_out(0) == (D, T)
    assert g.rollout(T) is R
    assert VARIANTS == ("mx", "blas", "kernel")  # "sx" and "jit" never won (benchmarks/results/export.md)
    for gone in ("nope", "sx", "jit"):
        with pytest.raises(ValueError, match="variant must be one of"):
            export_decoder(make_model(1), gone)
    with pytest.raises(ValueError, match="unroll must be"):
        exported("mx", 1).rollout(T, "unrolled")
    mx_inline = np.array(exported("mx", 1).rollout(T, "inline")(*point(1)))
    assert np.abs(mx_inline - np.array(exported("mx", 1).rollout(T)(*point(1)))).max() <= 1e-12


def test_kernel_falls_back_to_blas_without_compiler(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(export._C, "compiler", staticmethod(lambda: None))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        g = CasadiGRU(GRUWeights.from_model(make_model(1)), "kernel")
    assert g.variant == "blas"
    assert any(issubclass(w.category, RuntimeWarning) for w in rec)


def test_kernel_literal_and_binary_weights_agree() -> None:
    """The .incbin build and its C-literal fallback (for non-ELF toolchains) compute the same."""
    w = GRUWeights.from_model(make_model(1))
    maps = export._LinearMaps.__new__(export._LinearMaps)
    maps.tag = "lit"
    libs = [export._C.build(*maps._c_source(w.matrices(), binary=b)) for b in (True, False)]
    assert libs[0] != libs[1]
    x = np.random.default_rng(0).standard_normal((D, 3))
    ys = [np.array(ca.external("lit_ih0_w3", str(lib))(x)) for lib in libs]
    assert np.array_equal(ys[0], ys[1])
    assert np.abs(ys[0] - w.w_ih[0] @ x).max() <= 1e-13


# -- velocity residual ---------------------------------------------------------------------------
@cache
def velocity_model(residual: str = "velocity") -> MotionGRU:
    torch.manual_seed(11)
    rng = np.random.default_rng(11)
    m = MotionGRU(GRUConfig(D, H, 1, residual=residual), mean=rng.standard_normal(D),
                  std=rng.uniform(0.5, 2.0, D))
    with torch.no_grad():
        m.out.weight.normal_(0.0, 0.3)
        m.out.bias.normal_(0.0, 0.3)
        m.out_scale.uniform_(0.2, 2.0)
        if residual == "damped":
            m.damping_logit.normal_(1.0, 1.0)
    return m.double().eval()


@pytest.mark.parametrize("residual", ["velocity", "damped"])
@pytest.mark.parametrize("variant", ["mx", DEFAULT_VARIANT])
def test_velocity_residual_rollout_and_jacobian_match_torch(variant: str, residual: str) -> None:
    """The carry holds [h; x_prev]: rollout and ∂S/∂δ equal torch's decode with x_prev (α = 1 or learned)."""
    m = velocity_model(residual)
    g = export_decoder(m, variant)
    assert g.weights.velocity and g.weights.carry_size == H + D
    alpha = m.damping().detach().numpy()
    assert np.array_equal(g.weights.damping, alpha)
    if residual == "damped":
        assert alpha.min() < 0.6 and alpha.max() < 1.0 and alpha.max() - alpha.min() > 0.3
    rng = np.random.default_rng(5)
    obs = rng.standard_normal((7, D)) * m.std.numpy() + m.mean.numpy()
    start = initial_state(m, obs)
    assert start.h0.shape == (H + D,)
    dl = rng.standard_normal((D, T)) * 0.3
    S = np.array(g.rollout(T)(start.h0, start.x0_n, dl))
    with torch.no_grad():
        h, x0, off, xp = m.prepare(torch.tensor(obs)[None])
        St = m.decode(h, x0, T, torch.tensor(dl.T.copy())[None], xp)[0].numpy().T
        # and through forward(): raw states
        raw = m(torch.tensor(obs)[None], T, torch.tensor(dl.T.copy())[None])[0].numpy().T
    assert np.abs(S - St).max() <= 1e-9
    assert np.abs(g.denormalize(S, start.offset_n) - raw).max() <= 1e-9
    De = ca.MX.sym("De", D, T)
    jac = ca.Function("j", [De], [ca.jacobian(ca.vec(g.rollout(T)(start.h0, start.x0_n, De)), ca.vec(De))])
    J = np.array(jac(dl))

    def f(d_flat: torch.Tensor) -> torch.Tensor:
        return m.decode(h, x0, T, d_flat.view(1, T, D), xp)[0].reshape(-1)

    Jt = torch.autograd.functional.jacobian(f, torch.tensor(dl.T.copy()).reshape(-1)).numpy()
    # casadi vec is column-major over [D x T] = row-major over [T x D]: the same ordering
    assert np.abs(J - Jt).max() <= 1e-8


# -- the fused first-order rollout ------------------------------------------------------------------
FUSED_MODELS = [("position", 1), ("position", 2), ("velocity", 1), ("damped", 1)]


def fused_model(residual: str, num_layers: int) -> MotionGRU:
    return make_model(num_layers) if residual == "position" else velocity_model(residual)


def reverse_sweeps(rollouts, point: tuple, seeds: np.ndarray) -> list[np.ndarray]:
    """Each rollout's reverse derivative (h0, x0, δ) of vec(S) with the seeds' columns, by CasADi at ``point``."""
    h0, x0, dl = point
    H0, X0, DL = ca.MX.sym("h0", len(h0)), ca.MX.sym("x0", len(x0)), ca.MX.sym("dl", *dl.shape)
    arg = ca.vertcat(H0, X0, ca.vec(DL))
    return [np.array(ca.Function("a", [H0, X0, DL], [ca.jtimes(ca.vec(F(H0, X0, DL)), arg, ca.DM(seeds), True)])(
        h0, x0, dl)) for F in rollouts]


@pytest.mark.parametrize("residual,num_layers", FUSED_MODELS)
def test_fused_rollout_values_and_reverse_derivatives(residual: str, num_layers: int) -> None:
    """The fused C step (forward, and its hand-written adjoint for 1..8 directions) against the MX graph's
    values and CasADi AD, and one directional derivative against central differences."""
    m = fused_model(residual, num_layers)
    ref, fused = export_decoder(m, "mx"), export_decoder(m, "kernel")
    C = ref.weights.carry_size
    rng = np.random.default_rng(num_layers + 7)
    h0, x0, dl = rng.standard_normal(C) * 0.7, rng.standard_normal(D), rng.standard_normal((D, T)) * 0.3
    R, F = ref.rollout(T), fused.first_order_rollout(T)
    assert "fused" in F.name()
    S_ref = np.array(R(h0, x0, dl))
    assert np.abs(np.array(F(h0, x0, dl)) - S_ref).max() <= 1e-12 * max(1.0, np.abs(S_ref).max())
    for k in (1, 3, 8):
        adj = reverse_sweeps((R, F), (h0, x0, dl), rng.standard_normal((D * T, k)))
        assert np.abs(adj[1] - adj[0]).max() <= 1e-10 * np.abs(adj[0]).max(), k
    H0, X0, DL = ca.MX.sym("h0", C), ca.MX.sym("x0", D), ca.MX.sym("dl", D, T)
    arg = ca.vertcat(H0, X0, ca.vec(DL))
    # central differences of u·S along a random direction, against the fused reverse sweep
    u, v = rng.standard_normal(D * T), rng.standard_normal(C + D + D * T)
    grad = np.array(ca.Function("g", [H0, X0, DL], [ca.gradient(ca.dot(ca.DM(u), ca.vec(F(H0, X0, DL))), arg)])(
        h0, x0, dl)).ravel()

    def obj(z: np.ndarray) -> float:
        return float(u @ np.array(F(z[:C], z[C:C + D], z[C + D:].reshape((D, T), order="F"))).ravel(order="F"))

    z0, eps = np.concatenate([h0, x0, dl.ravel(order="F")]), 1e-6
    fd = (obj(z0 + eps * v) - obj(z0 - eps * v)) / (2 * eps)
    assert abs(fd - grad @ v) <= 1e-6 * max(1.0, abs(fd))


@pytest.mark.parametrize("residual,num_layers", FUSED_MODELS)
def test_single_precision_rollout_is_the_double_one_to_float_rounding(residual: str, num_layers: int) -> None:
    """precision="single" (float32 weight products): values and reverse derivatives for 1..8 seeds within
    float rounding of the MX graph's (CasADi's own product and AD), and not bit-equal to them (the products really
    are float32)."""
    m = fused_model(residual, num_layers)
    dec = export_decoder(m, "kernel")
    C = dec.weights.carry_size
    rng = np.random.default_rng(num_layers + 17)
    h0, x0, dl = rng.standard_normal(C) * 0.7, rng.standard_normal(D), rng.standard_normal((D, T)) * 0.3
    R, F32 = export_decoder(m, "mx").rollout(T), dec.first_order_rollout(T, "single")
    assert F32 is not dec.first_order_rollout(T) and dec.first_order_rollout(T, "single") is F32
    S_ref, S32 = np.array(R(h0, x0, dl)), np.array(F32(h0, x0, dl))
    scale = max(1.0, np.abs(S_ref).max())
    assert 1e-12 * scale < np.abs(S32 - S_ref).max() <= 2e-6 * scale
    for k in (1, 3, 8):
        adj = reverse_sweeps((R, F32), (h0, x0, dl), rng.standard_normal((D * T, k)))
        assert 1e-12 < np.abs(adj[1] - adj[0]).max() <= 2e-6 * np.abs(adj[0]).max(), k
    with pytest.raises(ValueError, match="precision"):
        dec.first_order_rollout(T, "half")


@pytest.mark.parametrize("precision", PRECISIONS)
def test_padded_products_write_only_the_real_rows(precision: str) -> None:
    """Sizes that fill no whole row block of the kernel (3H = 63 rows padded to 64, H = 21 and D = 6 to 32 or 16):
    values and three-seed reverse derivatives of both precisions against the MX graph, so no padding row leaks
    into a result and every real row is computed."""
    torch.manual_seed(3)
    m = MotionGRU(GRUConfig(D, 21, 2), mean=np.zeros(D), std=np.ones(D))
    dec, ref = export_decoder(m, "kernel"), export_decoder(m, "mx")
    C = dec.weights.carry_size
    rng = np.random.default_rng(5)
    h0, x0, dl = rng.standard_normal(C) * 0.7, rng.standard_normal(D), rng.standard_normal((D, T)) * 0.3
    R, F = ref.rollout(T), dec.first_order_rollout(T, precision)
    assert "fused" in F.name()
    tol = 1e-12 if precision == "double" else 2e-6
    S_ref, S = np.array(R(h0, x0, dl)), np.array(F(h0, x0, dl))
    assert np.abs(S - S_ref).max() <= tol * max(1.0, np.abs(S_ref).max())
    adj = reverse_sweeps((R, F), (h0, x0, dl), rng.standard_normal((D * T, 3)))
    assert np.abs(adj[1] - adj[0]).max() <= 10 * tol * np.abs(adj[0]).max()


def test_first_order_rollout_falls_back_without_kernel() -> None:
    """Without the compiled kernel (variants "mx", "blas") the first-order rollout is the rollout itself."""
    g = exported("mx", 1)
    assert g.first_order_rollout(T) is g.rollout(T)
    assert g.first_order_rollout(T, "single") is g.rollout(T)  # float64: nothing compiled to round


def test_fused_rollout_keeps_non_finite_inputs_non_finite() -> None:
    """NaN or inf in (its branch-free tanh must not clamp them away): non-finite out, so solvers report failure."""
    m = make_model(1)
    F = export_decoder(m, "kernel").first_order_rollout(T)
    h0, x0, dl = point(1)
    for bad in (np.nan, np.inf, -np.inf):
        x = np.array(x0, dtype=float)
        x[0] = bad
        S = np.array(F(h0, x, dl))
        assert not np.isfinite(S[:, -1]).all(), bad
    big = np.array(F(h0 * 1e6, x0, dl))  # saturated gates stay finite, as with libm's tanh
    assert np.isfinite(big).all()
