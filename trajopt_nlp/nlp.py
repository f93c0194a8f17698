"""The goal-conditioned prediction problem as CasADi NLPs.

From Kratzer et al.: an additive δ_k is added to each decoder output and fed back, and

    V(δ) = ‖δ‖² + λ ‖φ_FK(s̃_T(δ)) − p*‖²

is minimised, where φ_FK is the hand (wrist) position and p* the goal. Three formulations, all with
exact first and second derivatives from CasADi:

* ``single`` + ``penalty``: the variables are δ (D x T), the GRU is unrolled inside V;
* ``single`` + ``hard``: min ‖δ‖² subject to φ_FK(s̃_T) = p*;
* ``multiple``: the fed-back states x̃_k and hidden states h_k are variables, the GRU cell is a
  constraint h_k = GRU(x̃_{k-1}, h_{k-1}) per step, and δ_k = x̃_k − x̃_{k-1} − W h_k − b is an
  explicit (linear) function of them. The Lagrangian Hessian is then block sparse.

δ lives in the model's normalised units (see :mod:`trajopt_nlp.model`) and ‖δ‖² is measured in a
selectable metric (:mod:`trajopt_nlp.metric`): δ_k = L_k z_k, and the single-shooting variables are
the white z, so the cost is ‖z‖² + λ‖r‖² for every metric. The parameters of every
problem are ``p = [h0 (L*H), x0 (D), offset (D), goal (3), λ]`` (a network state x is the
normalised state x + offset, see :meth:`MotionGRU.prepare`), so one built NLP serves every prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from trajopt_nlp.kinematics import SymbolicKinematics
from trajopt_nlp.metric import METRICS, DeltaMetric

FORMULATIONS = ("single", "multiple")
CONSTRAINTS = ("penalty", "hard")


@dataclass(frozen=True)
class ProblemSpec:
    horizon: int
    frame: str
    formulation: str = "single"
    constraint: str = "penalty"
    metric: str = "identity"  # the name of the DeltaMetric the problem is built with
    ramp: float = 0.0  # and its time profile γ

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {self.metric!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {self.formulation!r}")
        if self.constraint not in CONSTRAINTS:
            raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {self.constraint!r}")
        if self.horizon < 1:
            raise ValueError("horizon must be at least one step")


class GoalNLP:
    """One symbolic problem: exported decoder + symbolic hand kinematics + goal cost.

    ``step`` is the exported GRU decoder step ``(x_n[D], h[L*H]) -> (x_next_n[D], h_next[L*H])``
    (residual included, δ not); ``mean``/``std`` de-normalise states for the kinematics.
    ``metric`` (default: identity) must carry the name and ramp of ``spec``.
    Everything is built once here; solving only changes the parameter vector.
    """

    def __init__(self, step: ca.Function, kin: SymbolicKinematics, mean: np.ndarray, std: np.ndarray,
                 spec: ProblemSpec, rollout: ca.Function | None = None, metric: DeltaMetric | None = None) -> None:
        self.spec = spec
        self.step = step
        self.kin = kin
        d = step.size1_in(0)
        nh = step.size1_in(1)
        if kin.dim != d:
            raise ValueError(f"kinematics has state dimension {kin.dim}, the model {d}")
        self.d, self.nh, self.T = d, nh, spec.horizon
        metric = DeltaMetric.identity(d) if metric is None else metric
        if (metric.name, metric.ramp, metric.dim) != (spec.metric, spec.ramp, d):
            raise ValueError(f"metric {metric.name!r} (ramp {metric.ramp}, dim {metric.dim}) does not match the "
                             f"spec's {spec.metric!r} (ramp {spec.ramp}, dim {d})")
        self.metric = metric
        self.mean, self.std = ca.DM(np.asarray(mean, float)), ca.DM(np.asarray(std, float))
        self.hand = kin.frame_function(spec.frame)
        self.np = nh + 2 * d + 4
        p = ca.MX.sym("p", self.np)
        self.p = p
        h0, x0, offset = p[:nh], p[nh:nh + d], p[nh + d:nh + 2 * d]
        goal, lam = p[nh + 2 * d:nh + 2 * d + 3], p[nh + 2 * d + 3]
        if spec.formulation == "single":
            self.rollout = rollout if rollout is not None else self._make_rollout()
            w = ca.MX.sym("z", d * self.T)  # white variables: δ = L z per step
            delta = metric.delta_sym(ca.reshape(w, d, self.T))
            s_n = self.rollout(h0, x0, delta)
            cost_delta = ca.sumsqr(w)
        else:
            w = ca.MX.sym("w", (d + nh) * self.T)
            xs = ca.reshape(w[:d * self.T], d, self.T)
            hs = ca.reshape(w[d * self.T:], nh, self.T)
            x_prev = ca.horzcat(x0, xs[:, :-1])
            h_prev = ca.horzcat(h0, hs[:, :-1])
            x_next, h_next = self.step.map(self.T)(x_prev, h_prev)
            delta = xs - x_next
            s_n = xs
            cost_delta = ca.sumsqr(metric.whiten_sym(delta))
            g_dyn = ca.vec(hs - h_next)
        s_raw = (s_n + ca.repmat(offset, 1, self.T)) * ca.repmat(self.std, 1, self.T) + ca.repmat(self.mean, 1,
                                                                                                    self.T)
        s_t = s_raw[:, -1]
        residual = self.hand(s_t)[0] - goal
        if spec.constraint == "penalty":
            f = cost_delta + lam * ca.sumsqr(residual)
            g = [] if spec.formulation == "single" else [g_dyn]
        else:
            f = cost_delta
            g = [residual] if spec.formulation == "single" else [g_dyn, residual]
        self.w = w
        self.ng = sum(int(gi.numel()) for gi in g)
        self.nlp = {"x": w, "p": p, "f": f, "g": ca.vertcat(*g) if g else ca.MX(0, 1)}
        self.f_grad = ca.Function("V_grad", [w, p], [f, ca.gradient(f, w)], ["w", "p"], ["V", "grad"])
        self.f = ca.Function("V", [w, p], [f], ["w", "p"], ["V"])
        self.residual_value = ca.Function("residual_value", [w, p], [residual], ["w", "p"], ["r"])
        self.residual = ca.Function("residual", [w, p], [residual, ca.jacobian(residual, w)], ["w", "p"],
                                    ["r", "J"])
        # second-order part of the goal term: Σ_i y_i ∇²r_i v (exact, forward over reverse), for Newton methods
        y, v = ca.MX.sym("y", 3), ca.MX.sym("v", w.numel())
        self.residual_hess_vec = ca.Function(
            "residual_hess_vec", [w, p, y, v], [ca.jtimes(ca.gradient(ca.dot(y, residual), w), w, v)],
            ["w", "p", "y", "v"], ["Hv"])
        self.trajectory = ca.Function("trajectory", [w, p], [delta, s_raw],
                                      ["w", "p"], ["delta", "states"])

    def _make_rollout(self) -> ca.Function:
        """``(h0, x0, delta[D x T]) -> S_n[D x T]`` by accumulating the step with ``mapaccum``."""
        d, nh = self.d, self.nh
        xh = ca.MX.sym("xh", d + nh)
        dk = ca.MX.sym("dk", d)
        x_next, h_next = self.step(xh[:d], xh[d:])
        acc = ca.Function("acc", [xh, dk], [ca.vertcat(x_next + dk, h_next)])
        roll = acc.mapaccum("roll", self.T)
        h0, x0, delta = ca.MX.sym("h0", nh), ca.MX.sym("x0", d), ca.MX.sym("delta", d, self.T)
        out = roll(ca.vertcat(x0, h0), delta)
        return ca.Function("rollout", [h0, x0, delta], [out[:d, :]], ["h0", "x0", "delta"], ["S"])

    # -- parameters and initial guesses ----------------------------------------------------
    def parameters(self, h0: np.ndarray, x0_n: np.ndarray, goal: np.ndarray, lam: float,
                   offset: np.ndarray | None = None) -> np.ndarray:
        offset = np.zeros(self.d) if offset is None else np.ravel(offset)
        return np.concatenate([np.ravel(h0), np.ravel(x0_n), offset, np.ravel(goal), [float(lam)]])

    def initial_guess(self, p: np.ndarray) -> np.ndarray:
        """δ = 0, i.e. the unconditioned GRU prediction (feasible for the dynamics)."""
        if self.spec.formulation == "single":
            return np.zeros(self.d * self.T)
        h0, x0 = p[:self.nh], p[self.nh:self.nh + self.d]
        xs, hs = [], []
        x, h = ca.DM(x0), ca.DM(h0)
        for _ in range(self.T):
            x, h = self.step(x, h)
            xs.append(np.asarray(x).ravel())
            hs.append(np.asarray(h).ravel())
        return np.concatenate([np.stack(xs, 1).ravel(order="F"), np.stack(hs, 1).ravel(order="F")])

    def bounds_g(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.ng), np.zeros(self.ng)
