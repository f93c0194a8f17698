"""The reference baseline, written as the paper's authors would have: PyTorch autograd + L-BFGS.

It minimises the same V = ‖z‖² + λ‖φ_FK(s̃_T(δ)) − p*‖², δ_k = L_k z_k (the δ metric of
:mod:`trajopt_nlp.metric`; L = I is the paper's ‖δ‖²), on the same model (float64), with the
torch forward kinematics of :mod:`trajopt_nlp.kinematics.torch_fk`. Used for cross-checks and as
the speed baseline of the solver benchmark.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.torch_fk import TorchSkeletonFK
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.model import MotionGRU
from trajopt_nlp.solvers import SolveResult


class TorchLBFGS:
    """``torch.optim.LBFGS`` (strong-Wolfe line search) on V, stopped at ‖∇V‖∞ ≤ ``tol``."""

    def __init__(self, model: MotionGRU, skeleton: Skeleton, frame: str, horizon: int, tol: float = 1e-6,
                 max_iter: int = 1000, metric: DeltaMetric | None = None) -> None:
        self.model = model.double().eval()
        metric = DeltaMetric.identity(model.cfg.state_dim) if metric is None else metric
        self.factors = torch.as_tensor(metric.stacked(horizon))
        self.fk = TorchSkeletonFK(skeleton)
        self.frame, self.T, self.tol, self.max_iter = frame, horizon, tol, max_iter

    def solve(self, observed: np.ndarray, goal: np.ndarray, lam: float) -> SolveResult:
        t0 = time.perf_counter()
        m = self.model
        obs = torch.as_tensor(np.asarray(observed, dtype=float))[None]
        goal_t = torch.as_tensor(np.asarray(goal, dtype=float))
        with torch.no_grad():
            h, x0, offset, x_prev = m.prepare(obs)
        z = torch.zeros(1, self.T, m.cfg.state_dim, dtype=torch.float64, requires_grad=True)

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
        converged = bool(gmax <= self.tol * 10 and np.isfinite(v))
        d = delta().detach()[0].numpy()
        res = SolveResult("torch-lbfgs", "", z.detach()[0].numpy().ravel(), d, states.numpy(), v, err, iters, wall,
                          f"final |grad|_inf {gmax:.2e}", converged=converged, max_iter_hit=iters >= self.max_iter)
        res.status = res.status_at(err)
        return res
