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
* ``ocp``: the optimal-control form that fatrop's structure detection reads. Stage k has the state
  X_k = (x̃_k, h_k) and the control u_k (white, δ_{k+1} = s L u_k); the variables are declared
  stage-wise (X_0, u_0, X_1, …, X_T), the constraints are X_0 = (x̃_0, h_0) and then
  X_{k+1} = F(X_k, u_k) in order (and the hand goal at X_T for the hard constraint).

δ lives in the model's normalised units (see :mod:`trajopt_nlp.model`) and ‖δ‖² is measured in a
selectable metric (:mod:`trajopt_nlp.metric`): δ_k = L_k z_k, and the single-shooting variables are
the white z, so the cost is ‖z‖² + λ‖r‖² for every metric. The parameters of every problem are
one :class:`GoalParameters` (decoder carry h0, start x0, offset, goal, λ; a network state x is the
normalised state x + offset, see :meth:`MotionGRU.prepare`), packed into CasADi's parameter vector
by :meth:`GoalNLP.pack` and read back by :meth:`GoalNLP.unpack`, the only places that know its
order; so one built NLP serves every prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from trajopt_nlp.kinematics import SymbolicKinematics
from trajopt_nlp.metric import METRICS, DeltaMetric

FORMULATIONS = ("single", "multiple", "ocp")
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


@dataclass(frozen=True)
class GoalParameters:
    """What changes from one prediction to the next: the decoder's start and the goal.

    ``h0``: the decoder carry (:func:`trajopt_nlp.export.decoder_carry`); ``x0``: the last observed
    state in network units; ``offset``: network state = normalised state + offset; ``goal``: the hand
    goal (canonical frame, m); ``lam``: the goal weight λ (m⁻², penalty problems). The fields are
    numpy arrays for a numeric problem, or slices of the symbolic parameter vector inside the NLP.
    """

    h0: np.ndarray
    x0: np.ndarray
    offset: np.ndarray
    goal: np.ndarray
    lam: float

    FIELDS = ("h0", "x0", "offset", "goal", "lam")

    @staticmethod
    def sizes(nh: int, d: int) -> dict[str, int]:
        return {"h0": nh, "x0": d, "offset": d, "goal": 3, "lam": 1}

    @classmethod
    def from_vector(cls, p, nh: int, d: int) -> GoalParameters:
        """Split a packed vector (numpy or CasADi) into its named blocks."""
        sizes = cls.sizes(nh, d)
        if p.shape[0] != sum(sizes.values()):
            raise ValueError(f"parameter vector has {p.shape[0]} entries, expected {sum(sizes.values())}")
        out, start = {}, 0
        for name, n in sizes.items():
            out[name] = p[start:start + n] if name != "lam" else p[start]
            start += n
        if isinstance(p, np.ndarray):
            out["lam"] = float(out["lam"])
        return cls(**out)

    def vector(self) -> np.ndarray:
        return np.concatenate([np.ravel(self.h0), np.ravel(self.x0), np.ravel(self.offset), np.ravel(self.goal),
                               [float(self.lam)]]).astype(float)

    def replace(self, **kw) -> GoalParameters:
        from dataclasses import replace

        return replace(self, **kw)


class BufferedFunction:
    """A ``ca.Function`` called on numpy arrays through CasADi's buffer API, outputs densified.

    The plain Python call converts every output DM to numpy element by element (a 3 x 1488
    Jacobian costs more to convert than to compute a step of); here inputs and outputs are
    preallocated float64 arrays bound once, so a call is one C evaluation plus two copies.
    Outputs come back as fresh arrays of the Function's (rows, cols) shape.
    """

    def __init__(self, f: ca.Function) -> None:
        ins = [ca.MX.sym(f.name_in(i), f.size_in(i)) for i in range(f.n_in())]
        dense = ca.Function(f"{f.name()}_dense", ins, [ca.densify(o) for o in f.call(ins)])
        self.f = dense
        self._in = [np.zeros(dense.size_in(i)[0] * dense.size_in(i)[1]) for i in range(dense.n_in())]
        # column-major storage: an [m, n] output is the row-major [n, m] array, transposed
        self._out = [np.zeros(dense.size_out(i)[::-1]) for i in range(dense.n_out())]
        self._buf, self._trigger = dense.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        for a, v in zip(self._in, args, strict=True):
            np.copyto(a, np.ravel(v, order="F"))
        self._trigger()
        return tuple(o.T.copy() for o in self._out)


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
        self.np = sum(GoalParameters.sizes(nh, d).values())
        p = ca.MX.sym("p", self.np)
        self.p = p
        prm = self.unpack(p)
        h0, x0, offset, goal, lam = prm.h0, prm.x0, prm.offset, prm.goal, prm.lam
        if spec.formulation == "single":
            self.rollout = rollout if rollout is not None else self._make_rollout()
            w = ca.MX.sym("z", d * self.T)  # white variables: δ = L z per step
            delta = metric.delta_sym(ca.reshape(w, d, self.T))
            s_n = self.rollout(h0, x0, delta)
            cost_delta = ca.sumsqr(w)
        elif spec.formulation == "ocp":
            nx = d + nh
            w = ca.MX.sym("w", nx * (self.T + 1) + d * self.T)
            stages = [w[k * (nx + d):k * (nx + d) + nx + d] for k in range(self.T)]
            big_x = [st[:nx] for st in stages] + [w[self.T * (nx + d):]]
            us = ca.horzcat(*[st[nx:] for st in stages])
            delta = metric.delta_sym(us)
            g_dyn = [big_x[0] - ca.vertcat(x0, h0)]
            for k in range(self.T):
                xn, hn = self.step(big_x[k][:d], big_x[k][d:])
                g_dyn.append(big_x[k + 1] - ca.vertcat(xn + delta[:, k], hn))
            g_dyn = ca.vertcat(*g_dyn)
            s_n = ca.horzcat(*[bx[:d] for bx in big_x[1:]])
            cost_delta = ca.sumsqr(us)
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
        self._hess_lag: ca.Function | None = None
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
        # the key joints at every step (canonical frame), for stopping rules on what the user sees
        self.key_frames = tuple(kin.default_frames())
        key_points = ca.reshape(kin.fk_function(self.key_frames).map(self.T)(s_raw), 3, -1)
        # one call per Gauss-Newton iterate (single shooting): residual, its Jacobian, the key joints and
        # the states
        self.iterate = ca.Function("iterate", [w, p], [residual, ca.jacobian(residual, w), key_points, s_raw],
                                   ["w", "p"], ["r", "J", "key_points", "states"])
        self.iterate_numeric = BufferedFunction(self.iterate) if spec.formulation == "single" else None
        # everything a result reports, in one call
        self.report = ca.Function("report", [w, p], [delta, s_raw, f, residual], ["w", "p"],
                                  ["delta", "states", "V", "r"])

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

    @property
    def hess_lag(self) -> ca.Function:
        """The exact Lagrangian Hessian of the multiple-shooting or ocp NLP, assembled from one stage's.

        ``(x, p, lam_f, lam_g) -> triu(∇²ₓ(lam_f f + lam_gᵀ g))`` in nlpsol's ``hess_lag`` form. In
        ``multiple``, stage k couples (x̃_{k-1}, h_{k-1}, x̃_k) through lam_f ‖W_k δ_k‖² − μ_kᵀ GRU_h(x̃_{k-1},
        h_{k-1}); in ``ocp``, stage k is −μ_kᵀ F(X_k, u_k) on X_k plus lam_f ‖u_k‖² (the rest of g is
        linear). Each stage's dense Hessian is built once, symbolically, on a single decoder step and
        mapped over the steps; the goal term adds a block on x̃_T. CasADi's own Hessian of the whole
        graph takes minutes to build here; this one is the same matrix, block sparse, in seconds.
        """
        if self.spec.formulation == "single":
            raise ValueError("hess_lag is for the multiple-shooting and ocp formulations")
        if self._hess_lag is None:
            self._hess_lag = self._make_hess_lag()
        return self._hess_lag

    def _make_hess_lag(self) -> ca.Function:
        d, nh, T = self.d, self.nh, self.T
        nx = d + nh
        n = self.w.numel()
        x, pp, lam_f, lam_g = (ca.MX.sym("x", n), ca.MX.sym("p", self.np), ca.MX.sym("lam_f"),
                               ca.MX.sym("lam_g", self.ng))
        xp, hp, mu_x, mu_h = ca.MX.sym("xp", d), ca.MX.sym("hp", nh), ca.MX.sym("mu_x", d), ca.MX.sym("mu_h", nh)
        x_next, h_next = self.step(xp, hp)
        blocks = []
        if self.spec.formulation == "multiple":
            linv = ca.DM(np.linalg.inv(self.metric.factor))
            c = 1.0 / self.metric.scales(T) ** 2  # cost_k = c_k ‖L⁻¹ δ_k‖²
            xk, lf, ck = ca.MX.sym("xk", d), ca.MX.sym("lam_f"), ca.MX.sym("c")
            ell = lf * ck * ca.sumsqr(ca.mtimes(linv, xk - x_next)) - ca.dot(mu_h, h_next)
            v = ca.vertcat(xp, hp, xk)
            stage = ca.Function("stage_hess", [xp, hp, xk, mu_h, lf, ck], [ca.densify(ca.hessian(ell, v)[0])])
            xs = ca.reshape(x[:d * T], d, T)
            hs = ca.reshape(x[d * T:], nh, T)
            mus = ca.reshape(lam_g[:nh * T], nh, T)
            if T > 1:
                hk = stage.map(T - 1)(xs[:, :-1], hs[:, :-1], xs[:, 1:], mus[:, 1:], lam_f, ca.DM(c[1:]).T)
                for k in range(2, T + 1):  # stage k couples x̃_{k-1}, h_{k-1}, x̃_k
                    idx = np.concatenate([np.arange((k - 2) * d, (k - 1) * d),
                                          d * T + np.arange((k - 2) * nh, (k - 1) * nh), np.arange((k - 1) * d, k * d)])
                    blocks.append((idx, hk[:, (k - 2) * (2 * d + nh):(k - 1) * (2 * d + nh)]))
            # stage 1: x̃_0, h_0 are parameters, so only its δ cost on x̃_1 is curved
            blocks.append((np.arange(0, d), lam_f * c[0] * 2 * ca.mtimes(linv.T, linv)))
            last, nu = np.arange((T - 1) * d, T * d), lam_g[nh * T:]
            x_t = xs[:, -1]
        else:  # ocp: dyn_k = X_{k+1} - F(X_k, u_k), with F linear in u
            ell = -(ca.dot(mu_x, x_next) + ca.dot(mu_h, h_next))
            stage = ca.Function("stage_hess", [xp, hp, mu_x, mu_h],
                                [ca.densify(ca.hessian(ell, ca.vertcat(xp, hp))[0])])
            starts = np.arange(T) * (nx + d)
            xk = ca.horzcat(*[x[b:b + nx] for b in starts])
            mus = ca.reshape(lam_g[nx:nx * (T + 1)], nx, T)
            hk = stage.map(T)(xk[:d, :], xk[d:, :], mus[:d, :], mus[d:, :])
            for k, b in enumerate(starts):
                blocks.append((np.arange(b, b + nx), hk[:, k * nx:(k + 1) * nx]))
                blocks.append((np.arange(b + nx, b + nx + d), 2 * lam_f * ca.DM.eye(d)))
            last, nu = T * (nx + d) + np.arange(d), lam_g[nx * (T + 1):]
            x_t = x[T * (nx + d):T * (nx + d) + d]
        # the goal term on x̃_T
        s_t = ca.MX.sym("s_t", d)
        prm = self.unpack(pp)
        r = self.hand((s_t + prm.offset) * self.std + self.mean)[0] - prm.goal
        term = lam_f * prm.lam * ca.sumsqr(r) if self.spec.constraint == "penalty" else ca.dot(nu, r)
        blocks.append((last, ca.substitute(ca.hessian(term, s_t)[0], s_t, x_t)))
        total = ca.MX(n, n)
        for idx, blk in blocks:
            m = len(idx)
            sel = ca.DM(ca.Sparsity.triplet(n, m, idx.tolist(), list(range(m))), 1.0)  # n x m
            total = total + ca.mtimes(ca.mtimes(sel, blk), sel.T)
        return ca.Function("nlp_hess_l", [x, pp, lam_f, lam_g], [ca.triu(total)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def delta_of(self, w: np.ndarray) -> np.ndarray:
        """δ [T, D] of single-shooting variables ``w`` (the white z, in CasADi's vec order)."""
        return self.metric.delta(np.reshape(w, (self.T, self.d)))

    # -- parameters and initial guesses ----------------------------------------------------
    def unpack(self, p) -> GoalParameters:
        """The named blocks of a parameter vector of this problem (numpy or symbolic)."""
        return GoalParameters.from_vector(p, self.nh, self.d)

    def pack(self, prm: GoalParameters) -> np.ndarray:
        """The parameter vector of this problem, checked block by block."""
        sizes = GoalParameters.sizes(self.nh, self.d)
        for name in GoalParameters.FIELDS:
            n = np.size(getattr(prm, name))
            if n != sizes[name]:
                raise ValueError(f"parameter {name!r} has {n} entries, the problem expects {sizes[name]}")
        p = prm.vector()
        if not np.all(np.isfinite(p)):
            raise ValueError("parameters contain NaN or inf")
        return p

    def parameters(self, h0: np.ndarray, x0_n: np.ndarray, goal: np.ndarray, lam: float,
                   offset: np.ndarray | None = None) -> np.ndarray:
        """:meth:`pack` of the given blocks (offset zero when not given)."""
        offset = np.zeros(self.d) if offset is None else offset
        return self.pack(GoalParameters(np.asarray(h0, float), np.asarray(x0_n, float), np.asarray(offset, float),
                                        np.asarray(goal, float), float(lam)))

    def initial_guess(self, p: np.ndarray) -> np.ndarray:
        """δ = 0, i.e. the unconditioned GRU prediction (feasible for the dynamics)."""
        if self.spec.formulation == "single":
            return np.zeros(self.d * self.T)
        prm = self.unpack(p)
        h0, x0 = prm.h0, prm.x0
        xs, hs = [np.asarray(x0, dtype=float)], [np.asarray(h0, dtype=float)]
        x, h = ca.DM(x0), ca.DM(h0)
        for _ in range(self.T):
            x, h = self.step(x, h)
            xs.append(np.asarray(x).ravel())
            hs.append(np.asarray(h).ravel())
        if self.spec.formulation == "ocp":  # X_0, u_0 = 0, X_1, u_1 = 0, ..., X_T
            zero = np.zeros(self.d)
            return np.concatenate([np.concatenate([xs[k], hs[k], zero]) for k in range(self.T)]
                                  + [np.concatenate([xs[-1], hs[-1]])])
        return np.concatenate([np.stack(xs[1:], 1).ravel(order="F"), np.stack(hs[1:], 1).ravel(order="F")])

    def bounds_g(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(self.ng), np.zeros(self.ng)
