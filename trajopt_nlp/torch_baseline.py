"""The reference baselines, written as the paper's authors would have: PyTorch autograd.

* ``torch-lbfgs``: ``torch.optim.LBFGS``, the paper's way;
* ``torch-gauss-newton``: the same Gauss–Newton algorithm as :class:`trajopt_nlp.solvers.GaussNewton`
  (Woodbury step, Armijo line search, the same stopping rules) with the Jacobian from torch
  autograd, so that the benchmark's per-iteration ratio (CasADi against torch) stands apart from
  the algorithmic one (Gauss–Newton against L-BFGS).


It minimises the same V = ‖z‖² + λ‖φ_FK(s̃_T(δ)) − p*‖², δ_k = L_k z_k (the δ metric of
:mod:`trajopt_nlp.metric`; L = I is the paper's ‖δ‖²), on the same model (float64), with the
torch forward kinematics of :mod:`trajopt_nlp.kinematics.torch_fk`. Used for cross-checks and as
the speed baseline of the solver benchmark.

Both implement the one solver protocol of :class:`trajopt_nlp.solvers.Solver`: ``solve(p, w0)`` on
the parameter vector of the single-shooting :class:`~trajopt_nlp.nlp.GoalNLP` (decoder carry, start,
offset, goal, λ: :class:`~trajopt_nlp.nlp.GoalParameters`) and the white variables ``w0``, so they
start from exactly the CasADi solvers' point.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.model import MotionGRU
from trajopt_nlp.solvers import SolveResult, Termination


def decoder_start(model: MotionGRU, params: np.ndarray) -> tuple[torch.Tensor, ...]:
    """(h [L, B, H], x0 [B, D], offset [B, D], x_prev [B, D] | None, goals [B, 3], λ) of parameter
    vectors [B, np] (:class:`~trajopt_nlp.nlp.GoalParameters`, the goal term only)."""
    from trajopt_nlp.export import split_carry
    from trajopt_nlp.nlp import GoalParameters

    params = np.atleast_2d(np.asarray(params, dtype=float))
    d = model.cfg.state_dim
    nh = model.cfg.num_layers * model.cfg.hidden_size + (d if getattr(model.cfg, "residual", "position")
                                                           != "position" else 0)
    try:
        prm = [GoalParameters.from_vector(p, nh, d) for p in params]
    except ValueError as e:
        raise ValueError(f"the torch solvers take the goal term only (no obstacles or limits): {e}") from None
    lams = {q.lam for q in prm}
    if len(lams) != 1:
        raise ValueError(f"a batch shares one goal weight λ, got {sorted(lams)}")

    def t(name: str) -> torch.Tensor:
        return torch.as_tensor(np.stack([np.asarray(getattr(q, name), dtype=float) for q in prm]))

    h, x_prev = split_carry(model, t("h0"))
    return h, t("x0"), t("offset"), x_prev, t("goal"), lams.pop()


class TorchLBFGS:
    """``torch.optim.LBFGS`` (strong-Wolfe line search) on V; converged when ‖∇V‖∞ ≤ ``tol`` at its end.

    torch stops on its own test (the max |gradient| of its last iterate ≤ ``tol``, or no progress);
    the result counts as converged only if the gradient recomputed at the returned point passes
    the same test as every other solver's.
    """

    def __init__(self, model: MotionGRU, skeleton: Skeleton, frame: str, horizon: int, tol: float = 1e-6,
                 max_iter: int = 1000, metric: DeltaMetric | None = None) -> None:
        self.model = model.double().eval()
        metric = DeltaMetric.identity(model.cfg.state_dim) if metric is None else metric
        self.factors = torch.as_tensor(metric.stacked(horizon))
        self.fk = TorchSkeletonFK(skeleton)
        self.frame, self.T, self.tol, self.max_iter = frame, horizon, tol, max_iter

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        t0 = time.perf_counter()
        m = self.model
        h, x0, offset, x_prev, goal_t, lam = decoder_start(m, p)
        goal_t = goal_t[0]
        z0 = np.zeros(self.T * m.cfg.state_dim) if w0 is None else np.asarray(w0, dtype=float)
        z = torch.as_tensor(z0.reshape(1, self.T, m.cfg.state_dim)).clone().requires_grad_(True)

        def delta() -> torch.Tensor:
            return torch.einsum("kij,bkj->bki", self.factors, z)

        opt = torch.optim.LBFGS([z], lr=1.0, max_iter=self.max_iter, tolerance_grad=self.tol,
                                tolerance_change=1e-15, history_size=20, line_search_fn="strong_wolfe")

        def cost() -> torch.Tensor:
            s_n = m.decode(h, x0, self.T, delta(), x_prev) + offset[:, None]
            s_t = m.denormalize(s_n[0, -1])
            r = self.fk.position(s_t, self.frame) - goal_t
            return (z ** 2).sum() + lam * (r ** 2).sum()

        def closure() -> torch.Tensor:
            opt.zero_grad()
            v = cost()
            v.backward()
            return v

        opt.step(closure)
        state = opt.state[opt._params[0]]
        iters = int(state.get("n_iter", 0))
        with torch.no_grad():
            s_n = m.decode(h, x0, self.T, delta(), x_prev) + offset[:, None]
            states = m.denormalize(s_n)[0]
            r = self.fk.position(states[-1], self.frame) - goal_t
            v = float((z ** 2).sum() + lam * (r ** 2).sum())
        grad = torch.autograd.grad(cost(), z)[0]
        gmax = float(grad.abs().max())
        wall = time.perf_counter() - t0
        err = float(r.norm())
        converged = bool(gmax <= self.tol and np.isfinite(v))
        d = delta().detach()[0].numpy()
        res = SolveResult("torch-lbfgs", "", z.detach()[0].numpy().ravel(), d, states.numpy(), v, err, iters, wall,
                          f"final |grad|_inf {gmax:.2e}",
                          termination=Termination.CONVERGED if converged else Termination.MAX_ITER
                          if iters >= self.max_iter else Termination.FAILED)
        res.status = res.status_at(err)
        res.extra["precision"] = "double"  # torch float64 throughout
        return res


class TorchGaussNewton:
    """Gauss–Newton on V in torch autograd: the algorithm of :class:`trajopt_nlp.solvers.GaussNewton`.

    Per iterate: one decoder rollout and FK in torch, and the 3 x (T·D) Jacobian of the hand
    residual from three backward passes. The step solves (I + λJᵀJ) Δ = −(z + λJᵀr) by Woodbury,
    the line search is Armijo's, and the stopping rules are the same (``stop``).

    :meth:`solve_batch` solves B independent windows (or goals) at once: the batched iteration of
    :func:`~trajopt_nlp.solvers.solve_batch_gauss_newton` with torch evaluations, where every tensor
    carries the batch, so the GRU's products are matrix–matrix ones; each window keeps its own step
    length, stopping test and iteration count (a finished window is frozen while the others go on).

    ``anderson > 0``: each window's iterates are Anderson-accelerated as in
    :class:`~trajopt_nlp.solvers.GaussNewton` (``gauss-newton-anderson``; the extrapolated point is kept
    if it lowers V, else that window's memory is cleared and its next trial is the Gauss–Newton step).

    With ``stop="strict"`` the iterates are those of :class:`~trajopt_nlp.solvers.GaussNewton`
    (tested). With ``"practical"`` one thing differs: :class:`~trajopt_nlp.solvers.GaussNewton` tries
    a step expected to be the last as the plain Gauss–Newton step, by a forward sweep first
    (:func:`~trajopt_nlp.solvers.expect_last`), which saves the Jacobian of a single window; here each
    iterate is one batched evaluation of every active window, so the extrapolation is tried as
    always. Both end by the same rule, so the predictions agree to the practical tolerance (tested to
    1 mm), not to rounding.
    """

    def __init__(self, model: MotionGRU, skeleton: Skeleton, frame: str, horizon: int, tol: float = 1e-6,
                 max_iter: int = 100, metric: DeltaMetric | None = None, stop: str = "strict",
                 anderson: int = 0) -> None:
        from trajopt_nlp.kinematics import KEY_FRAMES
        from trajopt_nlp.solvers import STOPS

        if stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
        self.model = model.double().eval()
        self.fk = TorchSkeletonFK(skeleton)
        self.frame, self.T, self.tol, self.max_iter, self.stop = frame, horizon, tol, max_iter, stop
        if anderson < 0:
            raise ValueError(f"anderson must be >= 0, got {anderson}")
        self.anderson = int(anderson)
        self.name = "torch-gauss-newton-anderson" if self.anderson else "torch-gauss-newton"
        self.key_frames = tuple(KEY_FRAMES)
        metric = DeltaMetric.identity(model.cfg.state_dim) if metric is None else metric
        self.factors = torch.as_tensor(metric.stacked(horizon))

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        return self.solve_batch(np.asarray(p, dtype=float)[None], None if w0 is None else np.asarray(w0)[None])[0]

    def solve_batch(self, params: np.ndarray, w0: np.ndarray | None = None,
                    min_active: int = 0) -> list[SolveResult]:
        """B problems at once: parameter vectors ``params`` [B, np] (one λ) and start points ``w0``
        [B, T·D] (default 0); one result per window.

        With ``min_active`` > 0 the batch stops once fewer windows than that are still iterating (a
        batch of a few costs as much as a batch of many); those come back with ``termination``
        :attr:`Termination.UNFINISHED` and their last iterate, for a single-window solver to finish.
        """
        from trajopt_nlp.solvers import BatchEvaluation, solve_batch_gauss_newton

        t0 = time.perf_counter()
        m, T = self.model, self.T
        h, x0, offset, x_prev, goal_t, lam = decoder_start(m, params)
        b, d = x0.shape[0], m.cfg.state_dim

        def evaluate(z: np.ndarray, idx: np.ndarray) -> BatchEvaluation:
            """(r, J, states) of the windows ``idx`` at their variables ``z`` [len(idx), T·D], by torch autograd."""
            ix = torch.as_tensor(idx)
            zt = torch.as_tensor(z).requires_grad_(True)
            delta = torch.einsum("kij,bkj->bki", self.factors, zt.view(len(idx), T, d))
            xp = None if x_prev is None else x_prev[ix]
            states = m.denormalize(m.decode(h[:, ix], x0[ix], T, delta, xp) + offset[ix, None])
            r = self.fk.position(states[:, -1], self.frame) - goal_t[ix]
            jac = torch.stack([torch.autograd.grad(r[:, i].sum(), zt, retain_graph=i < 2)[0] for i in range(3)], 1)
            return BatchEvaluation(r.detach().numpy(), jac.numpy(), states.detach().numpy())

        def key_points(states: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return self.fk.positions(torch.as_tensor(states), self.key_frames).numpy()

        z0 = np.zeros((b, T * d)) if w0 is None else np.asarray(w0, dtype=float).reshape(b, T * d)
        z, ev, iters, terms, msgs = solve_batch_gauss_newton(evaluate, key_points, z0, lam, self.tol, self.max_iter,
                                                             self.stop, self.anderson, min_active)
        r, states = ev.r, ev.states
        wall = (time.perf_counter() - t0) / b
        out = []
        deltas = np.einsum("kij,bkj->bki", self.factors.numpy(), z.reshape(b, T, d))
        for i in range(b):
            v = float(z[i] @ z[i] + lam * r[i] @ r[i])
            err = float(np.linalg.norm(r[i]))
            res = SolveResult(self.name, "", z[i].copy(), deltas[i], states[i].copy(), v, err,
                              int(iters[i]), wall, msgs[i], termination=terms[i])
            res.status = res.status_at(err)
            res.extra["precision"] = "double"
            out.append(res)
        return out
