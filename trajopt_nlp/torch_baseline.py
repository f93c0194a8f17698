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
        return res


class TorchGaussNewton:
    """Gauss–Newton on V in torch autograd: the algorithm of :class:`trajopt_nlp.solvers.GaussNewton`.

    Per iterate: one decoder rollout and FK in torch, and the 3 x (T·D) Jacobian of the hand
    residual from three backward passes. The step solves (I + λJᵀJ) Δ = −(z + λJᵀr) by Woodbury,
    the line search is Armijo's, and the stopping rules are the same (``stop``).

    :meth:`solve_batch` solves B independent windows (or goals) at once: every tensor carries the
    batch, so the GRU's products are matrix–matrix ones, and each window keeps its own step length,
    stopping test and iteration count (a finished window is frozen while the others go on).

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
        from trajopt_nlp.solvers import (
            GOAL_TOL,
            KEY_JOINT_TOL,
            PRACTICAL_CONVERGED,
            AndersonMemory,
            armijo_accepts,
            extrapolation_accepts,
            full_step,
        )

        t0 = time.perf_counter()
        m, T = self.model, self.T
        h, x0, offset, x_prev, goal_t, lam = decoder_start(m, params)
        b, d = x0.shape[0], m.cfg.state_dim

        def evaluate(z: torch.Tensor, idx: torch.Tensor):
            """(r, J, states) of the windows ``idx`` at their variables ``z`` [len(idx), T·D]."""
            z = z.detach().requires_grad_(True)
            delta = torch.einsum("kij,bkj->bki", self.factors, z.view(len(idx), T, d))
            xp = None if x_prev is None else x_prev[idx]
            states = m.denormalize(m.decode(h[:, idx], x0[idx], T, delta, xp) + offset[idx, None])
            r = self.fk.position(states[:, -1], self.frame) - goal_t[idx]
            jac = torch.stack([torch.autograd.grad(r[:, i].sum(), z, retain_graph=i < 2)[0] for i in range(3)], 1)
            return r.detach(), jac, states.detach()

        def key_points(states: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return self.fk.positions(states, self.key_frames)

        z = torch.zeros(b, T * d, dtype=torch.float64) if w0 is None else torch.as_tensor(
            np.asarray(w0, dtype=float).reshape(b, T * d)).clone()
        r, jac, states = evaluate(z, torch.arange(b))
        kp = key_points(states)
        done = torch.zeros(b, dtype=torch.bool)
        iters = torch.zeros(b, dtype=torch.long)
        msgs = ["max_iter reached"] * b
        terms = [Termination.MAX_ITER] * b
        eye = torch.eye(3, dtype=torch.float64)
        alpha = torch.ones(b, dtype=torch.float64)
        # Anderson, per window (the numpy solver's memory), and whether its iterate is new since it last proposed
        memories = [AndersonMemory(self.anderson) for _ in range(b)] if self.anderson else None
        fresh = torch.ones(b, dtype=torch.bool)
        # one batched evaluation per round: a window whose trial fails Armijo keeps its iterate and halves its
        # step for the next round (the same accepted iterates as backtracking inside each iteration, but the
        # trials of all windows share one evaluation)
        while True:
            g = z + lam * torch.einsum("bin,bi->bn", jac, r)
            strict = 2.0 * g.abs().amax(dim=1) <= self.tol
            for i in torch.nonzero(strict & ~done).ravel().tolist():
                msgs[i], terms[i] = "converged", Termination.CONVERGED
            done |= strict | (iters >= self.max_iter)
            if bool(done.all()):
                break
            small = eye / lam + jac @ jac.transpose(1, 2)
            jg = torch.einsum("bin,bn->bi", jac, g)
            step = -(g - torch.einsum("bin,bi->bn", jac, torch.linalg.solve(small, jg)))
            slope = (g * step).sum(1)
            v0 = (z * z).sum(1) + lam * (r * r).sum(1)
            idx = torch.nonzero(~done).ravel()
            z_try = z[idx] + alpha[idx, None] * step[idx]
            accel = torch.zeros(len(idx), dtype=torch.bool)
            if memories is not None:
                for j, i in enumerate(idx.tolist()):
                    if fresh[i]:  # a new iterate (a backtracking window keeps its Gauss-Newton trial)
                        fresh[i] = False
                        w_aa = memories[i].propose(z[i].numpy(), step[i].numpy())
                        if w_aa is not None:
                            z_try[j] = torch.as_tensor(w_aa)
                            accel[j] = True
            r_t, jac_t, st_t = evaluate(z_try, idx)
            v = (z_try * z_try).sum(1) + lam * (r_t * r_t).sum(1)
            ok = torch.isfinite(v) & torch.where(accel, extrapolation_accepts(v, v0[idx], slope[idx]),
                                                 armijo_accepts(v, v0[idx], alpha[idx], slope[idx]))
            for i in idx[accel & ~ok].tolist():  # the extrapolation overshot: its next trial is Gauss-Newton's
                memories[i].reset()
            sel, bad = idx[ok], idx[~ok & ~accel]
            fresh[sel] = True
            z_new, r_new, jac_new, st_new = z.clone(), r.clone(), jac.clone(), states.clone()
            z_new[sel], r_new[sel], jac_new[sel], st_new[sel] = z_try[ok], r_t[ok], jac_t[ok], st_t[ok]
            iters[sel] += 1
            full = torch.zeros(b, dtype=torch.bool)  # what may end the practical stop, as in GaussNewton
            full[sel] = full_step(alpha[idx], accel, (z_try - z[idx]).norm(dim=1), step[idx].norm(dim=1))[ok]
            alpha[sel] = 1.0
            alpha[bad] *= 0.5
            failed = torch.zeros(b, dtype=torch.bool)
            failed[bad] = alpha[bad] <= 1e-8
            for i in torch.nonzero(failed).ravel().tolist():
                msgs[i], terms[i] = "line search failed", Termination.FAILED
            done |= failed
            moved_now = torch.zeros(b, dtype=torch.bool)
            moved_now[sel] = True
            z, r, jac, states = z_new, r_new, jac_new, st_new
            if self.stop == "practical":
                # only the windows that moved to the goal can stop, so only their FK is needed
                near = ~done & moved_now & full & (r.norm(dim=1) <= GOAL_TOL)
                kp_new = kp.clone()
                if bool(near.any()):
                    kp_new[near] = key_points(states[near])
                    moved = (kp_new[near] - kp[near]).norm(dim=-1).amax(dim=(1, 2))
                    stop_now = torch.zeros(b, dtype=torch.bool)
                    stop_now[near] = moved < KEY_JOINT_TOL
                    for i in torch.nonzero(stop_now).ravel().tolist():
                        msgs[i] = PRACTICAL_CONVERGED
                        terms[i] = Termination.CONVERGED
                    done |= stop_now
                # a window away from the goal keeps older key joints: when it gets near, its first comparison
                # spans several iterates (moves more), so it can only stop later, never earlier
                kp = kp_new
            if bool(done.all()):
                break
            if int((~done).sum()) < min_active:
                for i in torch.nonzero(~done).ravel().tolist():
                    msgs[i], terms[i] = "unfinished: handed over below min_active", Termination.UNFINISHED
                break
        wall = (time.perf_counter() - t0) / b
        out = []
        zz = z.view(b, T, d)
        deltas = torch.einsum("kij,bkj->bki", self.factors, zz).numpy()
        for i in range(b):
            v = float(z[i] @ z[i] + lam * r[i] @ r[i])
            err = float(r[i].norm())
            res = SolveResult(self.name, "", z[i].numpy().copy(), deltas[i], states[i].numpy(), v, err,
                              int(iters[i]), wall, msgs[i], termination=terms[i])
            res.status = res.status_at(err)
            out.append(res)
        return out
