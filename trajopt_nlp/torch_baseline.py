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
        converged = bool(gmax <= self.tol and np.isfinite(v))
        d = delta().detach()[0].numpy()
        res = SolveResult("torch-lbfgs", "", z.detach()[0].numpy().ravel(), d, states.numpy(), v, err, iters, wall,
                          f"final |grad|_inf {gmax:.2e}", converged=converged, max_iter_hit=iters >= self.max_iter)
        res.status = res.status_at(err)
        return res


class TorchGaussNewton:
    """Gauss–Newton on V in torch autograd: the algorithm of :class:`trajopt_nlp.solvers.GaussNewton`.

    Per iterate: one decoder rollout and FK in torch, and the 3 x (T·D) Jacobian of the hand
    residual from three backward passes. The step solves (I + λJᵀJ) Δ = −(z + λJᵀr) by Woodbury,
    the line search is Armijo's, and the stopping rules are the same (``stop``).
    """

    def __init__(self, model: MotionGRU, skeleton: Skeleton, frame: str, horizon: int, tol: float = 1e-6,
                 max_iter: int = 100, metric: DeltaMetric | None = None, stop: str = "strict") -> None:
        from trajopt_nlp.kinematics import KEY_FRAMES
        from trajopt_nlp.solvers import STOPS

        if stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
        self.model = model.double().eval()
        self.fk = TorchSkeletonFK(skeleton)
        self.frame, self.T, self.tol, self.max_iter, self.stop = frame, horizon, tol, max_iter, stop
        self.key_frames = tuple(KEY_FRAMES)
        metric = DeltaMetric.identity(model.cfg.state_dim) if metric is None else metric
        self.factors = torch.as_tensor(metric.stacked(horizon))

    def solve(self, observed: np.ndarray, goal: np.ndarray, lam: float) -> SolveResult:
        from trajopt_nlp.solvers import GOAL_TOL, KEY_JOINT_TOL

        t0 = time.perf_counter()
        m = self.model
        obs = torch.as_tensor(np.asarray(observed, dtype=float))[None]
        goal_t = torch.as_tensor(np.asarray(goal, dtype=float))
        with torch.no_grad():
            h, x0, offset, x_prev = m.prepare(obs)
        d = m.cfg.state_dim

        def rollout(z: torch.Tensor) -> torch.Tensor:
            delta = torch.einsum("kij,kj->ki", self.factors, z.reshape(self.T, d))
            return m.denormalize(m.decode(h, x0, self.T, delta[None], x_prev) + offset[:, None])[0]

        def evaluate(z: torch.Tensor, jacobian: bool):
            z = z.detach().requires_grad_(jacobian)
            states = rollout(z)
            r = self.fk.position(states[-1], self.frame) - goal_t
            jac = torch.stack([torch.autograd.grad(r[i], z, retain_graph=i < 2)[0] for i in range(3)]) \
                if jacobian else None
            with torch.no_grad():
                kp = self.fk.positions(states, self.key_frames)
            return r.detach(), jac, kp, states.detach()

        z = torch.zeros(self.T * d, dtype=torch.float64)
        r, jac, kp, states = evaluate(z, True)
        converged, msg, it = False, "max_iter reached", 0
        for it in range(1, self.max_iter + 1):  # noqa: B007 (it is reported after the loop)
            g = z + lam * jac.T @ r
            if 2.0 * float(g.abs().max()) <= self.tol:
                converged, msg, it = True, "converged", it - 1
                break
            small = torch.eye(3, dtype=torch.float64) / lam + jac @ jac.T
            step = -(g - jac.T @ torch.linalg.solve(small, jac @ g))
            slope = float(g @ step)
            v0 = float(z @ z + lam * r @ r)
            alpha = 1.0
            while alpha > 1e-8:
                z_try = z + alpha * step
                r_t, jac_t, kp_t, states_t = evaluate(z_try, True)
                v = float(z_try @ z_try + lam * r_t @ r_t)
                if np.isfinite(v) and v <= v0 + 2e-4 * alpha * slope:
                    break
                alpha *= 0.5
            else:
                msg = "line search failed"
                break
            moved = float((kp_t - kp).norm(dim=-1).max())
            z, r, jac, kp, states = z_try, r_t, jac_t, kp_t, states_t
            if self.stop == "practical" and moved < KEY_JOINT_TOL and float(r.norm()) <= GOAL_TOL:
                converged, msg = True, f"converged: key joints moved < {1e3 * KEY_JOINT_TOL:g} mm, goal reached"
                break
        zz = z.reshape(self.T, d)
        delta = torch.einsum("kij,kj->ki", self.factors, zz).numpy()
        v = float(z @ z + lam * r @ r)
        err = float(r.norm())
        res = SolveResult("torch-gauss-newton", "", z.numpy().copy(), delta, states.numpy(), v, err, it,
                          time.perf_counter() - t0, msg, converged=converged, max_iter_hit=msg.startswith("max_iter"))
        res.status = res.status_at(err)
        return res
