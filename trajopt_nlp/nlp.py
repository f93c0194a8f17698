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

import threading
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from trajopt_nlp.export import OBJECTIVE_ROUNDING, PRECISIONS
from trajopt_nlp.kinematics import SymbolicKinematics
from trajopt_nlp.metric import METRICS, DeltaMetric
from trajopt_nlp.terms import ACTIVE_ROWS, DEFAULT_PENALTY_WEIGHT, INEQUALITY_FORMS, StageTerm, penalty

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
    #: the stage inequalities beyond the goal (trajopt_nlp.terms: obstacles, joint limits, ...), their structure
    #: only: their numbers are parameters
    terms: tuple[StageTerm, ...] = ()
    inequality: str = "penalty"  # how the stage terms enter: "penalty" or "constraint"
    #: the arithmetic of the decoder's weight products in the Functions a first-order solver evaluates per iterate
    #: (trajopt_nlp.export.PRECISIONS): "single" (float32 products) for the single-shooting goal term alone, where
    #: the fused step serves; second derivatives, and everything else, stay float64
    precision: str = "double"

    def __post_init__(self) -> None:
        object.__setattr__(self, "terms", tuple(self.terms))
        if any(not isinstance(t, StageTerm) for t in self.terms):
            raise ValueError(f"terms must be trajopt_nlp.terms.StageTerm objects, got {self.terms}")
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names):
            raise ValueError(f"one term of each kind per problem, got {names}: give one request per kind "
                             "(Obstacles takes several obstacles)")
        if self.inequality not in INEQUALITY_FORMS:
            raise ValueError(f"inequality must be one of {INEQUALITY_FORMS}, got {self.inequality!r}")
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {self.metric!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}, got {self.formulation!r}")
        if self.constraint not in CONSTRAINTS:
            raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {self.constraint!r}")
        if self.horizon < 1:
            raise ValueError("horizon must be at least one step")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.precision == "single" and (self.formulation != "single" or self.constraint != "penalty" or self.terms):
            raise ValueError("precision='single' serves the single-shooting penalty problem of the goal term alone")


@dataclass(frozen=True)
class GoalParameters:
    """What changes from one prediction to the next: the decoder's start and the goal.

    ``h0``: the decoder carry (:func:`trajopt_nlp.export.decoder_carry`); ``x0``: the last observed
    state in network units; ``offset``: network state = normalised state + offset; ``goal``: the hand
    goal (canonical frame, m); ``lam``: the goal weight λ (m⁻², penalty problems); ``stage``: the numbers
    θ of the spec's stage terms, in their order (:meth:`GoalNLP.term_values` and :meth:`GoalNLP.with_term`
    read and set one term's). The fields are numpy arrays for a numeric problem, or slices of the
    symbolic parameter vector inside the NLP.
    """

    h0: np.ndarray
    x0: np.ndarray
    offset: np.ndarray
    goal: np.ndarray
    lam: float
    stage: np.ndarray = field(default_factory=lambda: np.zeros(0))
    penalty_weight: float = DEFAULT_PENALTY_WEIGHT  # μ of the inequality penalty (ProblemSpec.inequality)
    #: augmented-Lagrangian multipliers of the stage inequalities (vec of their [rows, T] matrix); empty means
    #: zero (the plain penalty)
    multipliers: np.ndarray = field(default_factory=lambda: np.zeros(0))

    FIELDS = ("h0", "x0", "offset", "goal", "lam", "stage", "penalty_weight", "multipliers")
    SCALARS = ("lam", "penalty_weight")

    @staticmethod
    def sizes(nh: int, d: int, n_stage: int = 0, n_clearances: int = 0) -> dict[str, int]:
        return {"h0": nh, "x0": d, "offset": d, "goal": 3, "lam": 1, "stage": n_stage, "penalty_weight": 1,
                "multipliers": n_clearances}

    @classmethod
    def from_vector(cls, p, nh: int, d: int, n_stage: int = 0, n_clearances: int = 0) -> GoalParameters:
        """Split a packed vector (numpy or CasADi) into its named blocks."""
        sizes = cls.sizes(nh, d, n_stage, n_clearances)
        if p.shape[0] != sum(sizes.values()):
            raise ValueError(f"parameter vector has {p.shape[0]} entries, expected {sum(sizes.values())}")
        out, start = {}, 0
        for name, n in sizes.items():
            out[name] = p[start] if name in cls.SCALARS else p[start:start + n]
            start += n
        if isinstance(p, np.ndarray):
            for name in cls.SCALARS:
                out[name] = float(out[name])
        return cls(**out)

    def vector(self) -> np.ndarray:
        return np.concatenate([np.ravel(np.asarray(getattr(self, f), dtype=float)) for f in self.FIELDS])

    def replace(self, **kw) -> GoalParameters:
        from dataclasses import replace

        return replace(self, **kw)


class BufferedFunction:
    """A ``ca.Function`` called on numpy arrays through CasADi's buffer API, outputs densified.

    The plain Python call converts every output DM to numpy element by element (a 3 x 1488
    Jacobian costs more to convert than to compute a step of); here inputs and outputs are
    preallocated float64 arrays bound once, so a call is one C evaluation plus two copies.
    Outputs come back as fresh arrays of the Function's (rows, cols) shape. The buffers are shared, so a
    lock makes each call whole: threads that share a problem (a :class:`~trajopt_nlp.predictor.Predictor`)
    take turns instead of reading each other's results.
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
        self._lock = threading.Lock()

    def __call__(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        with self._lock:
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
                 spec: ProblemSpec, rollout: ca.Function | None = None, metric: DeltaMetric | None = None,
                 first_order_rollout: ca.Function | None = None) -> None:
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
        # stage inequalities: c_k = [each term's rows] >= 0 per step (trajopt_nlp.terms); "clearance" below is
        # their matrix [rows, T], the slack of every stage inequality
        self.term_parameters: dict[str, slice] = {}  # a term's θ in GoalParameters.stage
        self.term_rows: dict[str, slice] = {}  # a term's rows of c_k
        self.clearance_stage: ca.Function | None = None
        self.n_stage = sum(t.parameter_size() for t in spec.terms)
        if spec.terms:
            s_k, th = ca.MX.sym("s", d), ca.MX.sym("theta", self.n_stage)
            rows, a, r = [], 0, 0
            for t in spec.terms:
                n = t.parameter_size()
                rows.append(t.function(kin)(s_k, th[a:a + n]))
                self.term_parameters[t.name] = slice(a, a + n)
                self.term_rows[t.name] = slice(r, r + int(rows[-1].numel()))
                a, r = a + n, r + int(rows[-1].numel())
            # expanded to SX: the kinematics and distances are scalar expressions, cheaper in CasADi's SX virtual
            # machine than as MX calls (and so are their derivatives)
            self.clearance_stage = ca.Function("stage_inequalities", [s_k, th], [ca.vertcat(*rows)], ["s", "theta"],
                                               ["c"]).expand()
        self.n_clearances = 0 if self.clearance_stage is None else self.clearance_stage.size1_out(0) * self.T
        self.np = sum(GoalParameters.sizes(nh, d, self.n_stage, self.n_clearances).values())
        p = ca.MX.sym("p", self.np)
        self.p = p
        prm = self.unpack(p)
        h0, x0, offset, goal, lam = prm.h0, prm.x0, prm.offset, prm.goal, prm.lam
        dyn_blocks: list[ca.MX] = []  # ocp: X_0 = (x0, h0), then X_{k+1} = F(X_k, u_k), one block per stage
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
            dyn_blocks.append(big_x[0] - ca.vertcat(x0, h0))
            for k in range(self.T):
                xn, hn = self.step(big_x[k][:d], big_x[k][d:])
                dyn_blocks.append(big_x[k + 1] - ca.vertcat(xn + delta[:, k], hn))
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
            dyn_blocks.append(ca.vec(hs - h_next))

        def raw(s: ca.MX) -> ca.MX:
            return (s + ca.repmat(offset, 1, self.T)) * ca.repmat(self.std, 1, self.T) + ca.repmat(self.mean, 1, self.T)

        def goal_terms(s_raw: ca.MX, hand: ca.Function) -> tuple[ca.MX, ca.MX]:
            """The hand's residual at the last step, and the cost: ‖z‖² plus the goal penalty (if any)."""
            r = hand(s_raw[:, -1])[0] - goal
            return r, cost_delta + (lam * ca.sumsqr(r) if spec.constraint == "penalty" else 0)

        s_raw = raw(s_n)
        residual, f = goal_terms(s_raw, self.hand)
        clearance = ca.MX(0, self.T)
        if self.clearance_stage is not None:
            clearance = self.clearance_stage.map(self.T)(s_raw, prm.stage)
        hard_ineq = self.clearance_stage is not None and spec.inequality == "constraint"
        self.extra_cost: ca.Function | None = None  # the penalty terms beyond the goal, for the Newton solvers
        extra = 0
        if self.clearance_stage is not None and not hard_ineq:
            extra = penalty(ca.vec(clearance), prm.penalty_weight, prm.multipliers)
            f = f + extra
            self.extra_cost = ca.Function("extra_cost", [w, p], [extra, ca.gradient(extra, w)], ["w", "p"],
                                          ["P", "grad"])
        # the constraints, in stage order: fatrop's structure detection reads ocp's as dyn_k, then stage k's path
        # constraints (X_0's initial value, then the clearances of X_k), then X_T's (clearances, a hard goal)
        g, lbg, ubg = [], [], []
        self.g_index: dict[str, np.ndarray] = {}

        def add(name: str, expr: ca.MX, lower: float, upper: float) -> None:
            start = sum(int(e.numel()) for e in g)
            g.append(expr)
            lbg.append(np.full(int(expr.numel()), lower))
            ubg.append(np.full(int(expr.numel()), upper))
            self.g_index[name] = np.concatenate([self.g_index.get(name, np.zeros(0, int)),
                                                 np.arange(start, start + int(expr.numel()))]).astype(int)

        if spec.formulation == "ocp":
            for k in range(self.T):
                add("dynamics", dyn_blocks[k + 1], 0.0, 0.0)
                if k == 0:
                    add("initial", dyn_blocks[0], 0.0, 0.0)
                elif hard_ineq:
                    add("clearance", clearance[:, k - 1], 0.0, np.inf)
            if hard_ineq:
                add("clearance", clearance[:, self.T - 1], 0.0, np.inf)
        else:
            for blk in dyn_blocks:
                add("dynamics", blk, 0.0, 0.0)
            if hard_ineq:
                add("clearance", ca.vec(clearance), 0.0, np.inf)
        if spec.constraint == "hard":
            add("goal", residual, 0.0, 0.0)
        self.w = w
        self.ng = sum(int(gi.numel()) for gi in g)
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        self.nlp = {"x": w, "p": p, "f": f, "g": ca.vertcat(*g) if g else ca.MX(0, 1)}
        self.clearance = ca.Function("clearance", [w, p], [clearance], ["w", "p"], ["c"])
        if self.clearance_stage is not None and spec.formulation == "single":
            # Jacobian-transpose products of the inequalities (vec order) with ACTIVE_ROWS seeds at once
            seeds = ca.MX.sym("seeds", self.n_clearances, ACTIVE_ROWS)
            self.clearance_vjp = ca.Function("clearance_vjp", [w, p, seeds],
                                             [ca.jtimes(ca.vec(clearance), w, seeds, True)],
                                             ["w", "p", "seeds"], ["JT_seeds"])
        self._hess_lag: ca.Function | None = None
        # the Functions a first-order solver evaluates per iterate may take a faster rollout with first derivatives
        # only (export.CasadiGRU.first_order_rollout); the goal term alone, so that no function mixes two rollouts.
        # A first-order rollout that is the rollout itself (no compiled kernel, or its build failed) is none: the
        # problem is then float64 and says so
        self.first_order_rollout = None
        residual_2nd = residual  # of rollout, which has every derivative
        if (first_order_rollout is not None and spec.formulation == "single" and self.clearance_stage is None
                and first_order_rollout is not self.rollout):
            self.first_order_rollout = first_order_rollout
            # inlined: the reverse sweep then reads the forward values of this graph (a call node's reverse
            # would re-run the rollout)
            s_raw = raw(first_order_rollout.call([h0, x0, delta], True, False)[0])
            residual, f = goal_terms(s_raw, kin.compiled(self.hand, reverse=3))  # reverse: J's 3 rows at once
        #: the arithmetic of the per-iterate Functions (the caller's first-order rollout is of spec.precision), and
        #: the relative level below which a change of V is rounding (the solvers' acceptance tests)
        self.precision = spec.precision if self.first_order_rollout is not None else "double"
        self.v_rounding = OBJECTIVE_ROUNDING[self.precision]
        self.f_grad = ca.Function("V_grad", [w, p], [f, ca.gradient(f, w)], ["w", "p"], ["V", "grad"])
        self.f = ca.Function("V", [w, p], [f], ["w", "p"], ["V"])
        self.residual_value = ca.Function("residual_value", [w, p], [residual], ["w", "p"], ["r"])
        jac = ca.jacobian(residual, w)  # 3 x n: the goal's Gauss-Newton building block, in every Function below
        self.residual = ca.Function("residual", [w, p], [residual, jac], ["w", "p"],
                                    ["r", "J"])
        # the curvature beyond the goal's Gauss-Newton term, (Σ_i y_i ∇²r_i + ∇²P) v, with P the penalty terms
        # (extra_cost; none: 0): exact, forward over reverse, one rollout for both, for Newton methods
        y, v = ca.MX.sym("y", 3), ca.MX.sym("v", w.numel())
        self.curvature_hess_vec = ca.Function(
            "curvature_hess_vec", [w, p, y, v], [ca.jtimes(ca.gradient(ca.dot(y, residual_2nd) + extra, w), w, v)],
            ["w", "p", "y", "v"], ["Hv"])
        # the key joints at every step (canonical frame), for stopping rules on what the user sees
        self.key_frames = tuple(kin.default_frames())
        fk_keys = kin.fk_function(self.key_frames)
        if self.first_order_rollout is not None:
            fk_keys = kin.compiled(fk_keys)
        key_points = ca.reshape(fk_keys.map(self.T)(s_raw), 3, -1)
        # one call per Gauss-Newton iterate (single shooting): residual, its Jacobian, the key joints and
        # the states
        self.iterate = ca.Function("iterate", [w, p], [residual, jac, key_points, s_raw],
                                   ["w", "p"], ["r", "J", "key_points", "states"])
        self.iterate_numeric = BufferedFunction(self.iterate) if spec.formulation == "single" else None
        # the same plus the Gauss-Newton model of V = ‖w‖² + λ‖r‖² at w (single-shooting penalty problem of the
        # goal term): V, g = ∇V/2 = w + λJᵀr and the step −(I + λJᵀJ)⁻¹ g, by Woodbury with the 3 x 3 system
        # I/λ + JJᵀ, all in the one call (in numpy these small products cost as much as a single-precision
        # iterate)
        self.gauss_newton_numeric = None
        if spec.formulation == "single" and spec.constraint == "penalty" and self.clearance_stage is None:
            grad_half = w + lam * ca.mtimes(jac.T, residual)
            small = ca.DM.eye(3) / lam + ca.mtimes(jac, jac.T)
            step = -(grad_half - ca.mtimes(jac.T, ca.solve(small, ca.mtimes(jac, grad_half))))
            self.gauss_newton = ca.Function(
                "gauss_newton", [w, p], [residual, jac, key_points, s_raw, f, grad_half, step],
                ["w", "p"], ["r", "J", "key_points", "states", "V", "g", "step"])
            self.gauss_newton_numeric = BufferedFunction(self.gauss_newton)
        # the same without the Jacobian (one forward sweep): for trial points that may end a solve
        self.value = ca.Function("value", [w, p], [residual, key_points, s_raw], ["w", "p"],
                                 ["r", "key_points", "states"])
        self.value_numeric = BufferedFunction(self.value) if spec.formulation == "single" else None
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
            mus = ca.reshape(lam_g[self.g_index["dynamics"].tolist()], nh, T)
            if T > 1:
                hk = stage.map(T - 1)(xs[:, :-1], hs[:, :-1], xs[:, 1:], mus[:, 1:], lam_f, ca.DM(c[1:]).T)
                for k in range(2, T + 1):  # stage k couples x̃_{k-1}, h_{k-1}, x̃_k
                    idx = np.concatenate([np.arange((k - 2) * d, (k - 1) * d),
                                          d * T + np.arange((k - 2) * nh, (k - 1) * nh), np.arange((k - 1) * d, k * d)])
                    blocks.append((idx, hk[:, (k - 2) * (2 * d + nh):(k - 1) * (2 * d + nh)]))
            # stage 1: x̃_0, h_0 are parameters, so only its δ cost on x̃_1 is curved
            blocks.append((np.arange(0, d), lam_f * c[0] * 2 * ca.mtimes(linv.T, linv)))
            last = np.arange((T - 1) * d, T * d)
            x_t = xs[:, -1]
            state_idx = [np.arange((k - 1) * d, k * d) for k in range(1, T + 1)]  # x̃_k in x
        else:  # ocp: dyn_k = X_{k+1} - F(X_k, u_k), with F linear in u
            ell = -(ca.dot(mu_x, x_next) + ca.dot(mu_h, h_next))
            stage = ca.Function("stage_hess", [xp, hp, mu_x, mu_h],
                                [ca.densify(ca.hessian(ell, ca.vertcat(xp, hp))[0])])
            starts = np.arange(T) * (nx + d)
            xk = ca.horzcat(*[x[b:b + nx] for b in starts])
            mus = ca.reshape(lam_g[self.g_index["dynamics"].tolist()], nx, T)
            hk = stage.map(T)(xk[:d, :], xk[d:, :], mus[:d, :], mus[d:, :])
            for k, b in enumerate(starts):
                blocks.append((np.arange(b, b + nx), hk[:, k * nx:(k + 1) * nx]))
                blocks.append((np.arange(b + nx, b + nx + d), 2 * lam_f * ca.DM.eye(d)))
            last = T * (nx + d) + np.arange(d)
            x_t = x[T * (nx + d):T * (nx + d) + d]
            state_idx = [k * (nx + d) + np.arange(d) for k in range(1, T + 1)]  # x̃_k = X_k[:d] in x
        # the goal term on x̃_T
        s_t = ca.MX.sym("s_t", d)
        prm = self.unpack(pp)
        s_raw_t = (s_t + prm.offset) * self.std + self.mean
        r = self.hand(s_raw_t)[0] - prm.goal
        if self.spec.constraint == "penalty":
            term = lam_f * prm.lam * ca.sumsqr(r)
        else:
            term = ca.dot(lam_g[self.g_index["goal"].tolist()], r)
        blocks.append((last, ca.substitute(ca.hessian(term, s_t)[0], s_t, x_t)))
        # the stage inequalities on every x̃_k: lam_f μ Σ min(c, 0)² (penalty) or μ_kᵀ c (constraints)
        if self.clearance_stage is not None:
            m = self.clearance_stage.size1_out(0)
            c_k = self.clearance_stage(s_raw_t, prm.stage)
            mu_k = ca.MX.sym("mu_k", m)
            if self.spec.inequality == "constraint":
                ell_c = ca.dot(mu_k, c_k)
            else:
                ell_c = lam_f * penalty(c_k, prm.penalty_weight, mu_k)
            stage_c = ca.Function("stage_clearance_hess", [s_t, mu_k, pp, lam_f],
                                  [ca.densify(ca.hessian(ell_c, s_t)[0])])
            xs_all = ca.horzcat(*[x[i.tolist()] for i in state_idx])
            mus_c = ca.reshape(lam_g[self.g_index["clearance"].tolist()] if self.spec.inequality == "constraint"
                               else prm.multipliers, m, T)
            hc = stage_c.map(T)(xs_all, mus_c, pp, lam_f)
            for k, i in enumerate(state_idx):
                blocks.append((i, hc[:, k * d:(k + 1) * d]))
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
        return GoalParameters.from_vector(p, self.nh, self.d, self.n_stage, self.n_clearances)

    def term_values(self, prm: GoalParameters, name: str) -> np.ndarray:
        """The numbers θ of the stage term ``name`` in ``prm``."""
        return prm.stage[self._term_slice(name)]

    def with_term(self, prm: GoalParameters, name: str, theta: np.ndarray) -> GoalParameters:
        """``prm`` with the stage term ``name``'s numbers replaced by ``theta`` (checked by :meth:`pack`)."""
        sl = self._term_slice(name)
        theta = np.ravel(np.asarray(theta, dtype=float))
        if theta.size != sl.stop - sl.start:
            raise ValueError(f"term {name!r} takes {sl.stop - sl.start} numbers, got {theta.size}")
        stage = np.array(prm.stage, dtype=float)
        stage[sl] = theta
        return prm.replace(stage=stage)

    def _term_slice(self, name: str) -> slice:
        if name not in self.term_parameters:
            raise ValueError(f"the problem has no term {name!r}; it has {list(self.term_parameters)}")
        return self.term_parameters[name]

    def pack(self, prm: GoalParameters) -> np.ndarray:
        """The parameter vector of this problem, checked block by block."""
        sizes = GoalParameters.sizes(self.nh, self.d, self.n_stage, self.n_clearances)
        for name in GoalParameters.FIELDS:
            n = np.size(getattr(prm, name))
            if n != sizes[name]:
                raise ValueError(f"parameter {name!r} has {n} entries, the problem expects {sizes[name]}")
        p = prm.vector()
        if not np.all(np.isfinite(p)):
            raise ValueError("parameters contain NaN or inf")
        return p

    def parameters(self, h0: np.ndarray, x0_n: np.ndarray, goal: np.ndarray, lam: float,
                   offset: np.ndarray | None = None, terms: dict[str, np.ndarray] | None = None,
                   penalty_weight: float = DEFAULT_PENALTY_WEIGHT) -> np.ndarray:
        """:meth:`pack` of the given blocks (offset zero when not given); ``terms``: θ of each of the spec's
        stage terms, by name (every one of them)."""
        offset = np.zeros(self.d) if offset is None else offset
        terms = dict(terms or {})
        missing, extra = set(self.term_parameters) - set(terms), set(terms) - set(self.term_parameters)
        if missing or extra:
            raise ValueError(f"the problem's terms are {list(self.term_parameters)}; numbers given for {list(terms)}")
        prm = GoalParameters(np.asarray(h0, float), np.asarray(x0_n, float), np.asarray(offset, float),
                             np.asarray(goal, float), float(lam), np.zeros(self.n_stage), float(penalty_weight),
                             np.zeros(self.n_clearances))
        for name, theta in terms.items():  # each term's numbers in its place, its size checked
            prm = self.with_term(prm, name, theta)
        return self.pack(prm)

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
        """Constraint bounds: equalities (dynamics, a hard goal) at 0, clearances in [0, ∞)."""
        return self._lbg.copy(), self._ubg.copy()
