"""Solvers for :class:`~trajopt_nlp.nlp.GoalNLP` behind one call, returning one result type.

* ``newton``: an exact Newton–Krylov method on the single-shooting problem. Its
  Hessian is 2I + c JᵀJ + Σ yᵢ∇²rᵢ: the first two terms (J is the exact 3 x (D T) Jacobian of the
  hand residual) give a preconditioner that is inverted by Woodbury with a 3 x 3 solve; the last
  (exact Hessian-vector products, CasADi forward-over-reverse) is what Gauss–Newton leaves out.
  Preconditioned CG then needs only a few products per step, and convergence is quadratic. The
  hard constraint is handled by an augmented Lagrangian around the same inner Newton solver.
* ``gauss-newton-anderson`` (the predictor's default): the Gauss–Newton below, Anderson-accelerated.
* ``gauss-newton-adaptive`` and ``gauss-newton-sr1``: the Gauss–Newton below
  with a structured secant estimate of the curvature it drops (see :class:`GaussNewton`).
* ``fatrop``: fatrop on the stage-wise ``ocp`` formulation (its structure detection), exact Hessian.
* ``gauss-newton``: a Gauss–Newton / SQP method on the single-shooting
  problem. It needs only the exact 3 x (D T) Jacobian of the hand residual (CasADi reverse mode,
  3 directions) and solves a 3 x 3 system per step (Woodbury), with an Armijo line search on the
  exact V. Stationarity is checked with the exact gradient, so it converges to the same optimum
  as the others.
* ``ipopt``: IPOPT with the exact Hessian of the Lagrangian (on multiple shooting by default, where
  ``GoalNLP.hess_lag`` assembles it, block sparse, from one stage's).
* ``ipopt-lbfgs``: IPOPT with its limited-memory quasi-Newton Hessian.
* ``scipy-lbfgsb``: SciPy's L-BFGS-B fed with CasADi's exact V and ∇V.
* ``alpaqa``: the PANOC solver that ships in the casadi wheel.
* ``sqpmethod``: CasADi's SQP with the exact Hessian and the qrqp QP solver.

All stop at the same first-order accuracy (``tol`` on ‖∇V‖∞ for the penalty problem, on the KKT
residual for constrained ones), so timings compare like with like; the Gauss–Newton solvers also
have the ``"practical"`` stop (:data:`STOPS`), the predictor's default. A solver that fails, or ends
away from the goal, says so in ``status``; its last iterate is still returned (best effort).
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from trajopt_nlp.export import OBJECTIVE_ROUNDING
from trajopt_nlp.nlp import GoalNLP
from trajopt_nlp.terms import ACTIVE_ROWS, AL_ROUNDS, CLEARANCE_TOL

SOLVERS = ("newton", "gauss-newton", "gauss-newton-sr1", "gauss-newton-adaptive", "gauss-newton-anderson", "ipopt",
           "fatrop", "ipopt-lbfgs", "scipy-lbfgsb", "alpaqa", "sqpmethod")
DEFAULT_TOL = 1e-6
GOAL_TOL = 0.01  # m: the goal counts as reached below this
#: m (rad for joint limits): the augmented-Lagrangian Newton solver stops once every stage inequality holds to this
INEQUALITY_TOL = 1e-4
#: The augmented Lagrangian's penalty weight grows at most to this: beyond it the inner Newton solves lose
#: their conditioning (the multipliers do the rest)
MAX_PENALTY_WEIGHT = 1e7
LINE_SEARCH_FAILED = "line search failed"
#: The practical stop of the multiplier rounds: V changed by less than this fraction over a round
ROUND_COST_RTOL = 1e-4
SR1_MEMORY = 5  # secant pairs of gauss-newton-sr1 and -adaptive
SLOW_RATE = 0.5  # gauss-newton-adaptive turns the secant term on when moves shrink by less than this
#: relative rounding level of V (a few hundred ulps: V sums ~1e3 squares) below which a change is no change, for
#: a float64 problem (a problem's own level is GoalNLP.v_rounding)
V_ROUNDING = OBJECTIVE_ROUNDING["double"]
#: Past iterates gauss-newton-anderson extrapolates from, chosen on the train actors
#: (benchmarks/results/solver_selection.json, python -m trajopt_nlp.solver_selection)
ANDERSON_MEMORY = 2


def formulation_for(solver: str) -> str:
    """The formulation a solver runs on by default: IPOPT's exact Hessian is block sparse only with
    multiple shooting, fatrop reads the stage structure of the ``ocp`` form, and everything else
    (sqpmethod included: on multiple shooting it finds another local minimum, tests/test_nlp.py)
    runs on single shooting."""
    return {"ipopt": "multiple", "fatrop": "ocp"}.get(solver, "single")


class Termination(enum.Enum):
    """Why a solver stopped, as the solver itself reports it (never parsed from its message)."""

    CONVERGED = "converged"  # its convergence test passed (first-order tolerance or the practical stop)
    MAX_ITER = "max_iter"  # it reached its iteration (or time) limit
    FAILED = "failed"  # an error, a failed line search, or non-finite values
    UNFINISHED = "unfinished"  # handed over before its stopping test (a batch's last windows, to finish elsewhere)

    @classmethod
    def of_nlpsol(cls, stats: dict) -> Termination:
        """From CasADi's ``nlpsol`` stats: ``success``, else its ``unified_return_status``."""
        if stats.get("success", False):
            return cls.CONVERGED
        return cls.MAX_ITER if stats.get("unified_return_status") == "SOLVER_RET_LIMITED" else cls.FAILED


@dataclass
class SolveResult:
    """What one solve returns: the optimum (variables and δ), its cost and how it was found."""

    solver: str
    status: str  # "solved", "goal_not_reached", "constraint_violated", "max_iter", "solver_failed" (solve_status)
    w: np.ndarray
    delta: np.ndarray  # [T, D], normalised units
    states: np.ndarray  # [T, D], raw units
    cost: float
    goal_error: float  # m
    iterations: int
    wall_time_s: float
    message: str = ""
    extra: dict = field(default_factory=dict)
    termination: Termination = Termination.FAILED
    #: the smallest stage-inequality slack: obstacle distance minus the margin (m), joint-limit slack (rad)
    min_clearance: float | None = None

    @property
    def converged(self) -> bool:
        """The solver's own convergence test passed."""
        return self.termination is Termination.CONVERGED

    @property
    def max_iter_hit(self) -> bool:
        return self.termination is Termination.MAX_ITER

    def status_at(self, goal_error: float, goal_tol: float = GOAL_TOL) -> str:
        """The status this result has for a hand ``goal_error`` m from the goal, at tolerance ``goal_tol``."""
        finite = bool(np.all(np.isfinite(self.w)) and np.isfinite(self.cost))
        violation = 0.0 if self.min_clearance is None else max(0.0, -self.min_clearance)
        return solve_status(finite, self.converged, self.max_iter_hit, goal_error, goal_tol, violation)

    @property
    def success(self) -> bool:
        return self.status == "solved"


@runtime_checkable
class Solver(Protocol):
    """The one protocol every solver implements (the CasADi-based ones here and the torch baselines):
    ``solve(p, w0)`` on a problem's packed :class:`~trajopt_nlp.nlp.GoalParameters` ``p`` from the
    variables ``w0`` (default: the problem's initial guess, δ = 0), returning a :class:`SolveResult`
    whose status follows :func:`solve_status`."""

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult: ...


def solve_status(finite: bool, converged: bool, max_iter_hit: bool, goal_error: float,
                 goal_tol: float = GOAL_TOL, clearance_violation: float = 0.0) -> str:
    """One status rule for every solver: failure, then the goal, then the stage inequalities (obstacles,
    joint limits), then convergence."""
    if not finite:
        return "solver_failed"
    if goal_error > goal_tol:
        # best effort: the solver may have converged to, or stopped at, a point away from the goal
        return "goal_not_reached"
    if clearance_violation > CLEARANCE_TOL:
        return "constraint_violated"
    if not converged:
        return "max_iter" if max_iter_hit else "solver_failed"
    return "solved"


def _finish(nlp: GoalNLP, solver: str, w: np.ndarray, p: np.ndarray, termination: Termination, iters: int,
            t0: float, message: str, evaluated: tuple[np.ndarray, np.ndarray, float] | None = None) -> SolveResult:
    """The result at ``w``; ``evaluated`` = (states [D, T], r, V) of ``w`` if the solver has them already."""
    w = np.asarray(w, dtype=float).ravel()
    if evaluated is None:
        delta, states, cost, r = (np.asarray(a) for a in nlp.report(w, p))
    else:
        states, r, cost = evaluated  # from the single-shooting Gauss-Newton iterates (penalty problems)
        delta = nlp.delta_of(w).T
    wall = time.perf_counter() - t0
    cost, goal_err = float(np.reshape(cost, -1)[0]), float(np.linalg.norm(np.asarray(r)))
    clearance = None
    if nlp.n_clearances:
        clearance = float(np.min(np.asarray(nlp.clearance(w, p)))) if np.all(np.isfinite(w)) else -np.inf
    res = SolveResult(solver, "", w, np.asarray(delta).T, np.asarray(states).T, cost, goal_err, iters, wall,
                      message, termination=termination, min_clearance=clearance)
    res.status = res.status_at(goal_err)
    res.extra["precision"] = nlp.precision  # the arithmetic of the Functions it iterated on
    return res


STOPS = ("strict", "practical")
#: The practical stopping rule: the key joints moved less than this between two iterates (m) ...
KEY_JOINT_TOL = 1e-4
# ... and the hand is within GOAL_TOL of the goal.
PRACTICAL_CONVERGED = f"converged: a full step moved the key joints < {1e3 * KEY_JOINT_TOL:g} mm, goal reached"


def expect_last(history: list[dict]) -> bool:
    """Whether the next Gauss-Newton step is expected to end the practical stop: the last step moved the key
    joints less than :data:`KEY_JOINT_TOL` (it did not end it, being shortened or with the hand still away), or
    the moves shrink so that the next one, at the last rate, would. The Gauss-Newton solvers then try the full
    Gauss-Newton step (not an extrapolation) with one forward sweep first: a guess that only decides the cost."""
    if not history:
        return False
    m = [h["key_joint_move_m"] for h in history[-2:]]
    if m[-1] < KEY_JOINT_TOL:
        return True
    return len(m) == 2 and 0 < m[1] < m[0] and m[1] ** 2 / m[0] < KEY_JOINT_TOL


#: Anderson's least-squares fit drops directions below this fraction of the largest singular value
LSTSQ_RCOND = 1e-10


def _small_lstsq(cols: list[np.ndarray], b: np.ndarray) -> np.ndarray | None:
    """argmin ‖[cols] γ − b‖ for one or two columns by Gram–Schmidt QR (the cost of a few dot products,
    against ~25 µs for LAPACK's least squares); None where the columns are degenerate to
    :data:`LSTSQ_RCOND`, for ``np.linalg.lstsq`` to truncate."""
    r11 = math.sqrt(float(cols[0] @ cols[0]))
    if not r11 > 0:
        return None
    q1 = cols[0] / r11
    if len(cols) == 1:
        return np.array([float(q1 @ b) / r11])
    r12 = float(q1 @ cols[1])
    v = cols[1] - r12 * q1
    r22 = math.sqrt(float(v @ v))
    if not r22 > LSTSQ_RCOND * max(r11, math.hypot(r12, r22)):
        return None
    g2 = float(v @ b) / (r22 * r22)
    return np.array([(float(q1 @ b) - r12 * g2) / r11, g2])


def largest_move(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance between corresponding points of two [3, N] arrays (a key-joint move)."""
    d = a - b
    d *= d
    return math.sqrt(float((d[0] + d[1] + d[2]).max()))


class AndersonMemory:
    """Type-II Anderson acceleration (Walker & Ni 2011) of the fixed-point map w ↦ w + Δ(w), Δ the
    Gauss–Newton step: from the last ``size`` differences of iterates ΔW and of steps ΔF, the
    extrapolated iterate is w + Δ − (ΔW + ΔF) γ with γ = argmin ‖Δ − ΔF γ‖. One per window (the numpy
    :class:`GaussNewton` and the torch batch solver share it)."""

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._dw: list[np.ndarray] = []
        self._df: list[np.ndarray] = []
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def propose(self, w: np.ndarray, step: np.ndarray) -> np.ndarray | None:
        """Record the new iterate ``w`` and its step; the extrapolated point, or None with no history."""
        if self._last is not None:
            self._dw.append(w - self._last[0])
            self._df.append(step - self._last[1])
            if len(self._dw) > self.size:
                del self._dw[0], self._df[0]
        self._last = (np.array(w, dtype=float), np.array(step, dtype=float))
        if not self._dw:
            return None
        gamma = _small_lstsq(self._df, step) if len(self._df) <= 2 else None
        if gamma is None:
            gamma = np.linalg.lstsq(np.stack(self._df, 1), step, rcond=LSTSQ_RCOND)[0]
        out = w + step
        for g, dw, df in zip(gamma, self._dw, self._df, strict=True):
            out -= g * (dw + df)
        return out

    def reset(self) -> None:
        """Forget the differences (an extrapolation overshot); the last iterate stays the reference."""
        self._dw.clear()
        self._df.clear()


# The acceptance tests of the Gauss-Newton solvers, on floats or (batched) numpy arrays alike. A change of V
# below its rounding error (V_ROUNDING relative) counts as no change: near the optimum the predicted decrease
# g·Δ drops below it, and the Armijo test alone would refuse the (contracting) full step.
def rounding_noise(v0, rel: float = V_ROUNDING):
    """The rounding level of V at ``v0`` (a float or an array of them), ``rel`` relative."""
    return rel * np.maximum(np.abs(v0), 1.0)


def armijo_accepts(v, v0, alpha, slope, rel: float = V_ROUNDING):
    """A (damped) Gauss-Newton trial: the Armijo decrease, or no change beyond rounding where none is predicted."""
    noise = rounding_noise(v0, rel)
    return (v <= v0 + 2e-4 * alpha * slope) | ((-slope <= noise) & (v <= v0 + noise))


def extrapolation_accepts(v, v0, slope, rel: float = V_ROUNDING):
    """An extrapolated trial: V must drop (to rounding, where the Gauss-Newton step predicts no decrease)."""
    noise = rounding_noise(v0, rel)
    return v < v0 + noise * (-slope <= noise)


def full_step(alpha, accelerated, length, step_length):
    """Whether an accepted trial may end the practical stop: a full step only (a backtracked step moves little
    far from the optimum too: a batch window once stopped 23 mm from it after a halved step), and an
    extrapolation only if it is at least as long as the Gauss-Newton step (with memory 1 after a full step
    it is that step scaled by 1 − γ). ``accelerated``: a bool, or a bool array with the other arguments."""
    if isinstance(accelerated, bool):
        return alpha == 1.0 and (not accelerated or length >= step_length)
    return (alpha == 1.0) & (~accelerated | (length >= step_length))


class BatchEvaluation(NamedTuple):
    """One batched evaluation of some windows: residuals [b, 3], Jacobians [b, 3, n] and states [b, T, D]."""

    r: np.ndarray
    jac: np.ndarray
    states: np.ndarray


def solve_batch_gauss_newton(evaluate: Callable[[np.ndarray, np.ndarray], BatchEvaluation],
                             key_points: Callable[[np.ndarray], np.ndarray], z0: np.ndarray, lam: float,
                             tol: float, max_iter: int, stop: str, anderson: int = 0,
                             min_active: int = 0) -> tuple[np.ndarray, BatchEvaluation, np.ndarray, list, list]:
    """The Gauss–Newton iteration of :class:`GaussNewton` on B windows at once, whatever evaluates them.

    ``evaluate(z, idx)``: the windows ``idx`` at their variables ``z`` [len(idx), n]; ``key_points(states)``
    [b, T, D] -> [b, ..., 3] (the key joints' positions, last axis x, y, z). Each round evaluates every
    window still iterating once (their trial points):
    a window whose trial fails Armijo keeps its iterate and halves its step for the next round (the same
    accepted iterates as backtracking inside each iteration, but the trials of all windows share one
    evaluation), each window has its own Anderson memory (the extrapolated point kept if it lowers V, else
    the memory is cleared and the next trial is Gauss–Newton's), its own stopping test and iteration count;
    a finished window is frozen while the others go on. With ``stop="strict"`` the iterates are those of
    :class:`GaussNewton`; with ``"practical"`` the last step is not tried by a forward sweep first (every
    round is one batched evaluation), so the predictions agree to the practical tolerance, not to rounding.
    With ``min_active`` > 0 the rounds end once fewer windows than that still iterate; those come back
    :attr:`Termination.UNFINISHED` with their last iterate. Returns (z, evaluation at z, iterations,
    terminations, messages), one entry per window.
    """
    z = np.array(z0, dtype=float)
    b = z.shape[0]
    ev = evaluate(z, np.arange(b))
    r, jac, states = ev.r.copy(), ev.jac.copy(), ev.states.copy()
    kp = key_points(states)
    done = np.zeros(b, dtype=bool)
    iters = np.zeros(b, dtype=int)
    msgs = ["max_iter reached"] * b
    terms = [Termination.MAX_ITER] * b
    eye = np.eye(3)
    alpha = np.ones(b)
    memories = [AndersonMemory(anderson) for _ in range(b)] if anderson else None
    fresh = np.ones(b, dtype=bool)  # whether a window's iterate is new since it last proposed an extrapolation
    while True:
        finite = np.isfinite(r).all(axis=1) & np.isfinite(jac).all(axis=(1, 2))
        for i in np.flatnonzero(~finite & ~done):  # as GaussNewton: no step from a non-finite point
            msgs[i], terms[i] = "non-finite residual or Jacobian", Termination.FAILED
        done |= ~finite
        g = z + lam * np.einsum("bin,bi->bn", jac, r)
        strict = 2.0 * np.abs(g).max(axis=1) <= tol
        for i in np.flatnonzero(strict & ~done):
            msgs[i], terms[i] = "converged", Termination.CONVERGED
        done |= strict | (iters >= max_iter)
        if done.all():
            break
        idx = np.flatnonzero(~done)
        jd, gd = jac[idx], g[idx]
        small = eye / lam + jd @ jd.transpose(0, 2, 1)
        jg = np.einsum("bin,bn->bi", jd, gd)
        step = -(gd - np.einsum("bin,bi->bn", jd, np.linalg.solve(small, jg[..., None])[..., 0]))
        slope = (gd * step).sum(1)
        v0 = (z[idx] ** 2).sum(1) + lam * (r[idx] ** 2).sum(1)
        z_try = z[idx] + alpha[idx, None] * step
        accel = np.zeros(len(idx), dtype=bool)
        if memories is not None:
            for j, i in enumerate(idx):
                if fresh[i]:  # a new iterate (a backtracking window keeps its Gauss-Newton trial)
                    fresh[i] = False
                    w_aa = memories[i].propose(z[i], step[j])
                    if w_aa is not None:
                        z_try[j] = w_aa
                        accel[j] = True
        ev_t = evaluate(z_try, idx)
        v = (z_try ** 2).sum(1) + lam * (ev_t.r ** 2).sum(1)
        ok = np.isfinite(v) & np.where(accel, extrapolation_accepts(v, v0, slope),
                                       armijo_accepts(v, v0, alpha[idx], slope))
        for i in idx[accel & ~ok]:  # the extrapolation overshot: its next trial is Gauss-Newton's
            memories[i].reset()
        sel, bad = idx[ok], idx[~ok & ~accel]
        fresh[sel] = True
        full = np.zeros(b, dtype=bool)  # what may end the practical stop, as in GaussNewton
        full[sel] = full_step(alpha[idx], accel, np.linalg.norm(z_try - z[idx], axis=1),
                              np.linalg.norm(step, axis=1))[ok]
        z[sel], r[sel], jac[sel], states[sel] = z_try[ok], ev_t.r[ok], ev_t.jac[ok], ev_t.states[ok]
        iters[sel] += 1
        alpha[sel] = 1.0
        alpha[bad] *= 0.5
        for i in bad[alpha[bad] <= 1e-8]:
            msgs[i], terms[i] = LINE_SEARCH_FAILED, Termination.FAILED
            done[i] = True
        if stop == "practical":
            # only the windows that moved to the goal can stop, so only their key joints are needed; a window
            # away from the goal keeps older key joints: when it gets near, its first comparison spans several
            # iterates (moves more), so it can only stop later, never earlier
            moved_now = np.zeros(b, dtype=bool)
            moved_now[sel] = True
            near = np.flatnonzero(~done & moved_now & full & (np.linalg.norm(r, axis=1) <= GOAL_TOL))
            if len(near):
                kp_near = key_points(states[near])
                moved = np.linalg.norm(kp_near - kp[near], axis=-1).reshape(len(near), -1).max(axis=1)
                kp[near] = kp_near
                for i in near[moved < KEY_JOINT_TOL]:
                    msgs[i], terms[i] = PRACTICAL_CONVERGED, Termination.CONVERGED
                    done[i] = True
        if done.all():
            break
        if int((~done).sum()) < min_active:
            for i in np.flatnonzero(~done):
                msgs[i], terms[i] = "unfinished: handed over below min_active", Termination.UNFINISHED
            break
    return z, BatchEvaluation(r, jac, states), iters, terms, msgs


class GaussNewton:
    """Gauss–Newton (penalty) / Gauss–Newton SQP (hard constraint) on the single-shooting NLP.

    With ``memory > 0`` (solver ``gauss-newton-sr1``) the curvature that Gauss–Newton drops,
    S = λ Σᵢ rᵢ∇²rᵢ, is estimated from the Jacobians it computes anyway, by the structured secant
    condition of NL2SOL (Dennis, Gay & Welsch 1981): S⁺ s = λ (J⁺ − J)ᵀ r⁺ for the last step s. The
    estimate is a limited-memory SR1 matrix in compact form (Byrd, Nocedal & Schnabel 1994), S = Y N⁻¹ Yᵀ
    with ``memory`` pairs, so the step solves (I + λJᵀJ + Y N⁻¹ Yᵀ) Δ = −(w + λJᵀr) by Woodbury with a
    (3 + m) x (3 + m) system. A pair that would make the update unstable is skipped, and a direction
    that is not a descent direction falls back to the Gauss–Newton one. With ``adaptive``
    (solver ``gauss-newton-adaptive``, the predictor's default) the pairs are collected from the start
    but used only once the key joints' moves shrink by less than :data:`SLOW_RATE` twice in a row:
    plain Gauss–Newton is cheaper while it converges fast, the secant term rescues it when it does not.

    With ``anderson > 0`` (solver ``gauss-newton-anderson``) the iteration w ↦ w + Δ_GN(w), a fixed-point
    map that converges linearly at the rate of the dropped curvature, is Anderson-accelerated (type II,
    Walker & Ni 2011): from the last ``anderson`` differences of iterates ΔW and of GN steps ΔF, the next
    iterate is w + Δ − (ΔW + ΔF) γ with γ = argmin ‖Δ − ΔF γ‖. It needs no derivative beyond the
    Jacobian each iterate has already; the extrapolated point is kept only if it lowers V (one
    evaluation, which is then the next iterate), else the memory is cleared and the Gauss–Newton step
    with its line search is taken.

    ``stop``: ``"strict"`` stops at ‖∇V‖∞ ≤ ``tol`` (like every other solver); ``"practical"`` also stops
    as soon as a full (not backtracked) step moved no key joint more than :data:`KEY_JOINT_TOL` and the
    hand is within :data:`GOAL_TOL` of the goal (what a user of the prediction can see).
    Each iterate costs one call of ``nlp.iterate`` (residual, Jacobian and key joints in one forward
    sweep), which the line search reuses: an accepted trial point is the next iterate. With the
    practical stop and ``last_step_trial`` (default), a step :func:`expect_last` expects to be the last
    is the full Gauss–Newton step, tried by ``nlp.value`` (no Jacobian) first: if it ends the solve,
    that Jacobian is never computed; if Armijo refuses it, the extrapolation and the line search go on
    as without the trial, and the next iterate makes none.
    """

    def __init__(self, nlp: GoalNLP, tol: float = DEFAULT_TOL, max_iter: int = 100, memory: int = 0,
                 stop: str = "strict", adaptive: bool = False, anderson: int = 0, last_step_trial: bool = True) -> None:
        if nlp.spec.formulation != "single":
            raise ValueError("gauss-newton works on the single-shooting formulation")
        if nlp.extra_cost is not None or nlp.ng > (3 if nlp.spec.constraint == "hard" else 0):
            raise ValueError("the Gauss-Newton solvers take the goal term only; for stage terms (obstacles, joint "
                             "limits, upright, ...) use newton (exact Newton-Krylov, augmented Lagrangian), ipopt or "
                             "fatrop (hard constraints), or scipy-lbfgsb (penalty)")
        if stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
        if nlp.precision != "double" and stop != "practical":
            raise ValueError(f"a {nlp.precision}-precision problem takes the practical stop: its gradient is exact to "
                             "about 1e-6 relative, which a first-order tolerance would chase")
        self.nlp, self.tol, self.max_iter, self.memory, self.stop = nlp, tol, max_iter, int(memory), stop
        self.adaptive = bool(adaptive) and self.memory > 0
        self.anderson = int(anderson)
        self.last_step_trial = bool(last_step_trial)
        if self.anderson < 0 or (self.anderson and self.memory):
            raise ValueError("anderson takes a non-negative memory, and not together with the secant memory")
        self.name = ("gauss-newton-adaptive" if self.adaptive else "gauss-newton-sr1" if self.memory
                     else "gauss-newton-anderson" if self.anderson else "gauss-newton")
        # the hard constraint: an augmented Lagrangian whose inner step is one preconditioned CG
        # iteration, i.e. the Gauss-Newton direction with its length from the exact curvature (one
        # Hessian-vector product per step); plain Gauss-Newton SQP zig-zags without converging here
        self._al = NewtonKrylov(nlp, tol, max_iter, cg_iter=1) if nlp.spec.constraint == "hard" else None

    @staticmethod
    def _sr1_middle(ss: list, ys: list) -> tuple[np.ndarray, np.ndarray]:
        """(Y, N) of the compact SR1 matrix S = Y N⁻¹ Yᵀ (base 0): N = D + L + Lᵀ of SᵀY = L + D + U."""
        y, sm = np.stack(ys, 1), np.stack(ss, 1)
        sty = sm.T @ y
        return y, np.tril(sty, -1) + np.tril(sty, -1).T + np.diag(np.diag(sty))

    def _secant_direction(self, g: np.ndarray, jac: np.ndarray, lam: float, ys: list, ss: list) -> np.ndarray | None:
        """−(I + λJᵀJ + Y N⁻¹ Yᵀ)⁻¹ g by Woodbury with a (3 + m) x (3 + m) system; None (the memory dropped) where
        the secant model is singular or not a descent direction: the caller takes the Gauss-Newton step then."""
        y, n_mat = self._sr1_middle(ss, ys)
        wm = np.concatenate([jac.T, y], axis=1)
        cinv = np.zeros((wm.shape[1], wm.shape[1]))
        cinv[:3, :3] = np.eye(3) / lam
        cinv[3:, 3:] = n_mat
        try:
            step = -(g - wm @ np.linalg.solve(cinv + wm.T @ wm, wm.T @ g))
        except np.linalg.LinAlgError:
            step = None
        if step is None or float(g @ step) >= 0:
            ys.clear()
            ss.clear()
            return None
        return step

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        if self._al is not None:
            res = self._al.solve(p, w0)
            res.solver = self.name
            return res
        nlp = self.nlp
        t0 = time.perf_counter()
        lam = self.nlp.unpack(p).lam
        w = np.zeros(nlp.w.numel()) if w0 is None else np.array(w0, dtype=float)
        ys: list[np.ndarray] = []
        ss: list[np.ndarray] = []
        history: list[dict] = []

        evaluations = forward_only = 0

        def evaluate(w: np.ndarray):
            """One iterate (nlp.gauss_newton: the penalty problem of the goal term alone, as checked at
            construction): residual, Jacobian, key joints, states, V, g = ∇V/2 and the Gauss-Newton step."""
            nonlocal evaluations
            evaluations += 1
            r, jac, kp, states, v, g, step = nlp.gauss_newton_numeric(w, p)
            return r.ravel(), jac, kp, states, float(v[0, 0]), g.ravel(), step.ravel()

        def value(w: np.ndarray):
            nonlocal forward_only
            forward_only += 1
            r, kp, states = nlp.value_numeric(w, p)
            return r.ravel(), kp, states

        def record(grad_inf, alpha, accelerated, full, confirm, refused, moved, r_t) -> None:
            history.append({"grad_inf": grad_inf, "step": alpha,
                            "accelerated": accelerated, "full": full, "confirm": confirm, "refused": refused,
                            "key_joint_move_m": moved, "goal_error_m": math.sqrt(float(r_t @ r_t))})

        def settle(history: list[dict]) -> bool:
            """Whether to take the Gauss-Newton step instead of an extrapolation: the practical stop counts full
            steps only, and once an extrapolation moved the key joints below the tolerance the extrapolations
            are accepted as no change of V beyond rounding without ever being full ones (with float32 products
            the gradient never reaches a first-order tolerance to stop them either)."""
            return (self.stop == "practical" and bool(history) and history[-1]["accelerated"]
                    and history[-1]["key_joint_move_m"] < KEY_JOINT_TOL)

        r, jac, kp, states, v_w, g, gn_step = evaluate(w)
        term, msg, it = Termination.MAX_ITER, "max_iter reached", 0
        anderson = AndersonMemory(self.anderson) if self.anderson else None
        use_secant = self.memory > 0 and not self.adaptive
        confirm = False  # the next trial is expected to end the practical stop
        for it in range(1, self.max_iter + 1):  # noqa: B007 (it is reported after the loop)
            if not np.isfinite(r.sum() + jac.sum()):  # (a sum is finite only if every entry is)
                term, msg = Termination.FAILED, "non-finite residual or Jacobian"
                break
            grad_inf = 2.0 * float(np.max(np.abs(g)))  # g = ∇V / 2
            if grad_inf <= self.tol:
                term, msg, it = Termination.CONVERGED, "converged", it - 1
                break
            if self.adaptive and not use_secant and len(history) >= 3:
                # Gauss-Newton converges linearly at a rate set by the curvature it drops: once the key
                # joints' moves shrink by less than SLOW_RATE twice in a row, use the secant estimate of it
                m = [h["key_joint_move_m"] for h in history[-3:]]
                use_secant = m[1] > SLOW_RATE * m[0] and m[2] > SLOW_RATE * m[1]
            step = self._secant_direction(g, jac, lam, ys, ss) if use_secant and ys else None
            if step is None:  # the Gauss-Newton step
                step = gn_step
            slope = float(g @ step)
            v0 = v_w
            accepted = accelerated = refused = False
            w_aa = anderson.propose(w, step) if anderson is not None else None
            if settle(history):
                w_aa = None  # the plain step, which alone may end the practical stop (see settle)
            alpha = 1.0
            if confirm:
                # the full Gauss-Newton step, the one the practical stop counts, first by one forward sweep:
                # if it ends the solve, its Jacobian is never needed
                w_try = w + step
                r_t, kp_t, states_t = value(w_try)
                v = float(w_try @ w_try + lam * r_t @ r_t)
                if np.isfinite(v) and armijo_accepts(v, v0, 1.0, slope, nlp.v_rounding):
                    moved = largest_move(kp_t, kp)
                    if moved < KEY_JOINT_TOL and float(r_t @ r_t) <= GOAL_TOL ** 2:
                        record(grad_inf, 1.0, False, True, True, False, moved, r_t)
                        w, r, states, v_w = w_try, r_t, states_t, v
                        term, msg = Termination.CONVERGED, PRACTICAL_CONVERGED
                        break
                    r_t, jac_t, kp_t, states_t, v, g_t, step_t = evaluate(w_try)  # not the last: go on from it
                    accepted = True
                else:  # refused: the extrapolation, else backtracking from half the step, as without the trial
                    alpha, refused = 0.5, True
            if not accepted and w_aa is not None:
                w_try = w_aa
                r_t, jac_t, kp_t, states_t, v, g_t, step_t = evaluate(w_try)
                accepted = accelerated = bool(np.isfinite(v) and extrapolation_accepts(v, v0, slope, nlp.v_rounding))
                if not accelerated:  # the extrapolation overshot: restart from the Gauss-Newton step
                    anderson.reset()
            while not accepted and alpha > 1e-8:
                w_try = w + alpha * step
                r_t, jac_t, kp_t, states_t, v, g_t, step_t = evaluate(w_try)
                accepted = bool(np.isfinite(v) and armijo_accepts(v, v0, alpha, slope, nlp.v_rounding))
                if not accepted:
                    alpha *= 0.5
            if not accepted:
                term, msg = Termination.FAILED, "line search failed"
                break
            if self.memory:
                self._update(ss, ys, w_try - w, lam * (jac_t - jac).T @ r_t)
            moved = largest_move(kp_t, kp)
            full = full_step(alpha, accelerated, float(np.linalg.norm(w_try - w)) if accelerated else 0.0,
                             float(np.linalg.norm(step)) if accelerated else 0.0)
            record(grad_inf, alpha, accelerated, bool(full), confirm, refused, moved, r_t)
            w, r, jac, kp, states, v_w, g, gn_step = w_try, r_t, jac_t, kp_t, states_t, v, g_t, step_t
            if self.stop == "practical":
                if full and moved < KEY_JOINT_TOL and float(r @ r) <= GOAL_TOL ** 2:
                    term, msg = Termination.CONVERGED, PRACTICAL_CONVERGED
                    break
                # not again right after a refused trial: near the optimum a full step can keep failing Armijo
                # while half steps move little, and repeated trials would waste a sweep each
                confirm = self.last_step_trial and expect_last(history) and not refused
        res = _finish(nlp, self.name, w, p, term, it, t0, msg, evaluated=(states, r, v_w))
        res.extra["history"] = history
        res.extra["evaluations"] = evaluations  # of nlp.iterate: the cost, machine-independent
        res.extra["forward_evaluations"] = forward_only  # of nlp.value (no Jacobian: a fraction of an iterate)
        return res

    def _update(self, ss: list, ys: list, s: np.ndarray, y: np.ndarray) -> None:
        """Add the pair (s, y) to the SR1 memory unless it is unstable (|sᵀ(y − S s)| too small)."""
        if ys:
            ym, n_mat = self._sr1_middle(ss, ys)
            try:
                bs = ym @ np.linalg.solve(n_mat, ym.T @ s)
            except np.linalg.LinAlgError:
                ss.clear()
                ys.clear()
                bs = np.zeros_like(s)
        else:
            bs = np.zeros_like(s)
        u = y - bs
        if abs(float(s @ u)) <= 1e-8 * np.linalg.norm(s) * np.linalg.norm(u):
            return
        ss.append(s)
        ys.append(y)
        if len(ys) > self.memory:
            del ss[0], ys[0]


class NewtonKrylov:
    """Exact Newton with preconditioned CG (penalty), or an augmented Lagrangian around it (hard goal, or
    obstacles). ``stop="practical"`` ends the obstacles' multiplier rounds once every clearance holds,
    the hand is at the goal and no key joint moved more than :data:`KEY_JOINT_TOL` over a round (the
    Gauss–Newton solvers' practical rule, applied per round); otherwise every solve is strict."""

    def __init__(self, nlp: GoalNLP, tol: float = DEFAULT_TOL, max_iter: int = 50, cg_iter: int = 20,
                 stop: str = "strict") -> None:
        if stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
        self.stop = stop
        if nlp.spec.formulation != "single":
            raise ValueError("newton works on the single-shooting formulation")
        if nlp.n_clearances and (nlp.spec.constraint == "hard" or nlp.spec.inequality != "penalty"):
            raise ValueError("newton takes stage terms (obstacles, joint limits, upright, ...) with the penalty goal "
                             "(an augmented Lagrangian); for a hard goal with stage terms use ipopt")
        self.nlp, self.tol, self.max_iter, self.cg_iter = nlp, tol, max_iter, cg_iter
        # precondition with the most active inequalities' rows (_active_rows): measured on the demo, a sphere
        # solved in 57 iterations and 3.6 s against 381 and 23 s; with a box and a cylinder, whose distances
        # have edges where the active rows keep changing, it was 2x slower, so not there
        self.active_rows = all(t.smooth for t in nlp.spec.terms)
        self.hard = nlp.spec.constraint == "hard"

    def _inner(self, w: np.ndarray, p: np.ndarray, nu: np.ndarray, mu: float, tol: float,
               budget: int, active: bool = False) -> tuple[np.ndarray, Termination, int, str]:
        """Minimise ‖w‖² + νᵀr + (μ/2)‖r‖² + P(w) (the penalty problem is ν = 0, μ = 2λ; P the penalty terms
        beyond the goal, :attr:`GoalNLP.extra_cost`, e.g. obstacles) to ‖∇‖∞ ≤ tol."""
        nlp = self.nlp
        extra = nlp.extra_cost

        def extra_value(w: np.ndarray) -> tuple[float, np.ndarray]:
            if extra is None:
                return 0.0, 0.0
            val, grad = extra(w, p)
            return float(val), np.asarray(grad).ravel()

        it = 0
        for it in range(1, budget + 1):
            r, jac = nlp.residual(w, p)
            r, jac = np.asarray(r).ravel(), np.asarray(jac)
            pen, pen_grad = extra_value(w)
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(jac)) and np.all(np.isfinite(pen_grad))):
                return w, Termination.FAILED, it, "non-finite residual or Jacobian"
            y = nu + mu * r
            grad = 2.0 * w + jac.T @ y + pen_grad
            if np.linalg.norm(grad, np.inf) <= tol:
                return w, Termination.CONVERGED, it - 1, "converged"
            # the preconditioner 2I + UᵀDU, U = [J; A]: the goal's Gauss-Newton term and, with inequalities,
            # that of their most active rows A (ρ AᵀA, the dominant curvature of the AL term)
            u_rows, d_diag = jac, np.full(len(r), mu)
            if extra is not None and active:
                act = self._active_rows(w, p)
                if act is not None:
                    u_rows, d_diag = np.vstack([jac, act[0]]), np.concatenate([d_diag, act[1]])
            small = np.linalg.inv(np.diag(2.0 / d_diag) + u_rows @ u_rows.T)

            def prec(v: np.ndarray, u: np.ndarray = u_rows, small: np.ndarray = small) -> np.ndarray:
                # (2I + UᵀDU)⁻¹ v by Woodbury
                return 0.5 * (v - u.T @ (small @ (u @ v)))

            def hess(v: np.ndarray, jac: np.ndarray = jac, w: np.ndarray = w, y: np.ndarray = y) -> np.ndarray:
                return 2.0 * v + mu * jac.T @ (jac @ v) + np.asarray(nlp.curvature_hess_vec(w, p, y, v)).ravel()

            step = np.zeros_like(w)
            res = -grad
            z = prec(res)
            d = z.copy()
            rz = float(res @ z)
            g_norm = np.linalg.norm(grad)
            eta = min(0.5, np.sqrt(g_norm))
            for k in range(self.cg_iter):
                hd = hess(d)
                curv = float(d @ hd)
                if curv <= 0:
                    if k == 0:
                        step = z  # negative curvature at once: fall back to the Gauss-Newton direction
                    break
                alpha = rz / curv
                step += alpha * d
                res -= alpha * hd
                if np.linalg.norm(res) <= eta * g_norm:
                    break
                z = prec(res)
                rz_new = float(res @ z)
                d = z + (rz_new / rz) * d
                rz = rz_new
            v0 = float(w @ w + nu @ r + 0.5 * mu * r @ r) + pen
            slope = float(grad @ step)
            if slope >= 0:  # not a descent direction (should not happen): take the preconditioned gradient
                step = -prec(grad)
                slope = float(grad @ step)
            alpha = 1.0
            while alpha > 1e-10:
                w_try = w + alpha * step
                r_try = np.asarray(nlp.residual_value(w_try, p)).ravel()
                v = float(w_try @ w_try + nu @ r_try + 0.5 * mu * r_try @ r_try) + extra_value(w_try)[0]
                if np.isfinite(v) and v <= v0 + 1e-4 * alpha * slope:
                    break
                alpha *= 0.5
            else:
                return w, Termination.FAILED, it, LINE_SEARCH_FAILED
            w = w_try
        return w, Termination.MAX_ITER, it, "max_iter reached"

    def _active_rows(self, w: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The Jacobian rows [k, n] of the (at most :data:`ACTIVE_ROWS`) most active stage inequalities
        (largest y − ρ c > 0) and their curvature weights ρ, or ``None`` when none is active. Computed at
        every iterate: rows reused from an earlier iterate of the same active set (measured) stalled a
        capsule's first rounds."""
        nlp = self.nlp
        prm = nlp.unpack(p)
        rho = 2.0 * prm.penalty_weight
        c = np.asarray(nlp.clearance(w, p)).ravel(order="F")
        y = np.asarray(prm.multipliers) if np.size(prm.multipliers) else np.zeros_like(c)
        push = y - rho * c
        idx = np.argsort(-push)[:ACTIVE_ROWS]
        idx = idx[push[idx] > 0]
        if not len(idx):
            return None
        seeds = np.zeros((c.size, ACTIVE_ROWS))
        seeds[idx, np.arange(len(idx))] = 1.0
        rows = np.asarray(nlp.clearance_vjp(w, p, seeds)).T[:len(idx)]
        return rows, np.full(len(idx), rho)

    def _solve_inequalities(self, p: np.ndarray, w: np.ndarray, t0: float) -> SolveResult:
        """Stage inequalities (obstacles, joint limits) by an augmented Lagrangian around the inner Newton
        solver (:func:`trajopt_nlp.terms.penalty`). After each inner solve, y ← max(0, y − ρ c); after one
        that converged, ρ also grows tenfold (up to :data:`MAX_PENALTY_WEIGHT`) while the largest violation is
        above :data:`INEQUALITY_TOL` and did not shrink fourfold (not after one that ran out of iterations:
        a larger ρ makes its next inner problem harder). The inner tolerance starts loose (‖∇‖∞ ≤ 1e-2)
        and tightens tenfold after each inner solve that reached it, down to ``tol``. Converged: every
        inequality holds to :data:`INEQUALITY_TOL` and the last inner solve reached ``tol``; with
        ``stop="practical"`` also once they hold, the hand is at the goal and V changed by less than
        :data:`ROUND_COST_RTOL` (relative) or no key joint moved more than :data:`KEY_JOINT_TOL` over a round.
        Each round has ``max_iter`` iterations."""
        nlp = self.nlp
        prm = nlp.unpack(p)
        weight = prm.penalty_weight
        y = np.zeros(nlp.n_clearances)
        total, term, msg, rounds, worst_prev = 0, Termination.MAX_ITER, "max_iter reached", 0, np.inf
        key_prev, cost_prev, omega, use_active = None, np.inf, max(self.tol, 1e-2), self.active_rows
        for rounds in range(1, AL_ROUNDS + 1):  # noqa: B007 (reported after the loop)
            p_y = nlp.pack(prm.replace(multipliers=y, penalty_weight=weight))
            w_start = w
            w, inner, it, msg = self._inner(w, p_y, np.zeros(3), 2.0 * prm.lam, omega, self.max_iter,
                                            active=use_active)
            total += it
            if inner is Termination.FAILED and msg == LINE_SEARCH_FAILED and use_active:
                # the active-row preconditioner can give poor directions where the active set keeps changing
                # (box and cylinder edges): redo the round, and the rest, with the goal-only preconditioner
                use_active = False
                w, inner, it, msg = self._inner(w_start, p_y, np.zeros(3), 2.0 * prm.lam, omega,
                                                self.max_iter, active=False)
                total += it
            c = np.asarray(nlp.clearance(w, p)).ravel(order="F")
            worst = max(0.0, -float(c.min()))
            if inner is Termination.FAILED:
                r = np.asarray(nlp.residual_value(w, p)).ravel()
                if (self.stop == "practical" and msg == LINE_SEARCH_FAILED and worst <= INEQUALITY_TOL
                        and np.linalg.norm(r) <= GOAL_TOL):
                    # no further descent at a point where every inequality holds and the hand is at the goal
                    term, msg = Termination.CONVERGED, (f"converged: inequalities hold to {INEQUALITY_TOL:g}, goal "
                                                        "reached, no further descent (line search)")
                else:
                    term = inner
                break
            if inner is Termination.CONVERGED and worst <= INEQUALITY_TOL and omega <= self.tol:
                term, msg = Termination.CONVERGED, f"converged: inequalities hold to {INEQUALITY_TOL:g}"
                break
            if self.stop == "practical":
                r, key, _ = nlp.value_numeric(w, p)
                cost = float(w @ w + prm.lam * np.sum(r ** 2))
                moved = np.inf if key_prev is None else float(np.max(np.linalg.norm(key - key_prev, axis=0)))
                settled = moved < KEY_JOINT_TOL or abs(cost - cost_prev) <= ROUND_COST_RTOL * max(cost, 1e-12)
                key_prev, cost_prev = key, cost
                if worst <= INEQUALITY_TOL and np.linalg.norm(r) <= GOAL_TOL and settled:
                    term = Termination.CONVERGED
                    msg = (f"converged: inequalities hold to {INEQUALITY_TOL:g}, goal reached, V and the key "
                           f"joints settled over a round")
                    break
            # the multipliers move after every round, also one whose inner solve ran out of iterations: near
            # an approximate minimiser y - ρc is still the better estimate, and without it a stalled inner
            # solve repeats itself round after round (measured: 5 identical rounds at the largest ρ)
            y = np.maximum(0.0, y - 2.0 * weight * c)
            if inner is Termination.CONVERGED:
                if worst > INEQUALITY_TOL and worst > 0.25 * worst_prev:
                    weight = min(10.0 * weight, MAX_PENALTY_WEIGHT)
                worst_prev = worst
                # tenfold, and exactly tol at the end: in floating point 1e-2 * 0.1**4 > 1e-6, which had cost a round
                omega = self.tol if 0.1 * omega <= 1.01 * self.tol else 0.1 * omega
        else:  # the rounds ran out: the message says so, not the last inner solve's "converged"
            msg = (f"max_iter: the multiplier rounds ran out with the largest inequality violation {worst:.2g} "
                   f"(tolerance {INEQUALITY_TOL:g}); the last inner solve: {msg}")
        res = _finish(nlp, "newton", w, p, term, total, t0, msg + f" ({rounds} multiplier rounds)")
        res.extra.update(multipliers=y, penalty_weight=weight)
        return res

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        nlp = self.nlp
        t0 = time.perf_counter()
        w = np.zeros(nlp.w.numel()) if w0 is None else np.array(w0, dtype=float)
        if nlp.n_clearances and not self.hard:
            return self._solve_inequalities(p, w, t0)
        if not self.hard:
            w, term, it, msg = self._inner(w, p, np.zeros(3), 2.0 * self.nlp.unpack(p).lam, self.tol, self.max_iter)
            return _finish(nlp, "newton", w, p, term, it, t0, msg)
        nu, mu, total, term, msg = np.zeros(3), 1e3, 0, Termination.MAX_ITER, "max_iter reached"
        r_prev = np.inf
        for _ in range(20):
            w, inner, it, msg = self._inner(w, p, nu, mu, self.tol, self.max_iter - total)
            total += it
            r = np.asarray(nlp.residual_value(w, p)).ravel()
            nu = nu + mu * r
            rn = np.linalg.norm(r, np.inf)
            if inner is Termination.CONVERGED and rn <= self.tol:
                term, msg = Termination.CONVERGED, "converged"
                break
            if rn > 0.25 * r_prev:
                mu *= 10.0
            r_prev = rn
            if total >= self.max_iter:
                msg = "max_iter reached"
                break
        return _finish(nlp, "newton", w, p, term, total, t0, msg)


class NlpsolSolver:
    """A CasADi ``nlpsol`` plugin (ipopt, ipopt-lbfgs, alpaqa, sqpmethod), built once per problem. One solve at a
    time: threads sharing it (through a Predictor's cache) take turns, since concurrent calls of one ``nlpsol``
    corrupted its workspaces (crashes in a review's test), and a solve's stats are read under the same lock."""

    def __init__(self, nlp: GoalNLP, name: str, tol: float = DEFAULT_TOL, max_iter: int = 500,
                 verbose: bool = False, max_time: float | None = None) -> None:
        self.nlp, self.name = nlp, name
        if name in ("ipopt", "ipopt-lbfgs"):
            opts = {"ipopt.tol": tol, "ipopt.dual_inf_tol": tol, "ipopt.constr_viol_tol": tol,
                    "ipopt.compl_inf_tol": tol, "ipopt.max_iter": max_iter,
                    "ipopt.print_level": 5 if verbose else 0, "print_time": verbose,
                    "ipopt.sb": "yes", "ipopt.mu_strategy": "adaptive"}
            if name == "ipopt-lbfgs":
                opts["ipopt.hessian_approximation"] = "limited-memory"
            plugin = "ipopt"
        elif name == "fatrop":
            if nlp.spec.formulation != "ocp":
                raise ValueError("fatrop needs the stage-wise 'ocp' formulation")
            lbg, ubg = nlp.bounds_g()
            opts = {"structure_detection": "auto", "equality": [bool(e) for e in lbg == ubg], "print_time": verbose,
                    "fatrop": {"tol": tol, "max_iter": max_iter, "print_level": 10 if verbose else 0}}
            plugin = "fatrop"
        elif name == "alpaqa":
            opts = {"alpaqa.alm.tolerance": tol, "alpaqa.alm.dual_tolerance": tol, "alpaqa.alm.max_iter": max_iter,
                    "print_time": verbose}
            if max_time is not None:
                opts["alpaqa.alm.max_time"] = float(max_time)
            plugin = "alpaqa"
        elif name == "sqpmethod":
            opts = {"qpsol": "qrqp", "max_iter": max_iter, "max_iter_ls": 20, "tol_du": tol, "tol_pr": tol,
                    "print_time": verbose,
                    "print_header": verbose, "print_iteration": verbose, "print_status": verbose,
                    "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
                    "error_on_fail": False}
            plugin = "sqpmethod"
        else:
            raise ValueError(f"unknown nlpsol solver {name!r}")
        if nlp.spec.formulation != "single" and name == "ipopt":
            opts["hess_lag"] = nlp.hess_lag  # block-sparse, from one stage (CasADi's own takes minutes)
        self.solver = ca.nlpsol(f"goal_{name.replace('-', '_')}", plugin, nlp.nlp, opts)
        self._lock = threading.Lock()

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        nlp = self.nlp
        t0 = time.perf_counter()
        w0 = nlp.initial_guess(p) if w0 is None else w0
        lbg, ubg = nlp.bounds_g()
        try:
            with self._lock:
                sol = self.solver(x0=w0, p=p, lbg=lbg, ubg=ubg)
                stats = self.solver.stats()
            w = np.asarray(sol["x"]).ravel()
        except RuntimeError as e:  # a plugin error is reported, not raised
            return _finish(nlp, self.name, w0, p, Termination.FAILED, 0, t0, f"solver error: {e}")
        iters = int(stats.get("iter_count", stats.get("iterations", {}).get("iter", [0])[-1]
                              if isinstance(stats.get("iterations"), dict) else 0))
        msg = str(stats.get("return_status", stats.get("unified_return_status", "")))
        return _finish(nlp, self.name, w, p, Termination.of_nlpsol(stats), iters, t0, msg)


class ScipyLBFGSB:
    """SciPy's L-BFGS-B on V with CasADi's exact gradient."""

    def __init__(self, nlp: GoalNLP, tol: float = DEFAULT_TOL, max_iter: int = 1000) -> None:
        if nlp.spec.constraint != "penalty" or nlp.ng:
            raise ValueError("scipy-lbfgsb solves the unconstrained (single-shooting penalty) problem")
        self.nlp, self.tol, self.max_iter = nlp, tol, max_iter

    def solve(self, p: np.ndarray, w0: np.ndarray | None = None) -> SolveResult:
        from scipy.optimize import minimize

        nlp = self.nlp
        t0 = time.perf_counter()

        def fg(w: np.ndarray) -> tuple[float, np.ndarray]:
            v, g = nlp.f_grad(w, p)
            return float(v), np.asarray(g).ravel()

        w0 = nlp.initial_guess(p) if w0 is None else w0
        res = minimize(fg, w0, jac=True, method="L-BFGS-B",
                       options={"gtol": self.tol, "ftol": 1e-15, "maxiter": self.max_iter, "maxcor": 20})
        term = (Termination.CONVERGED if res.success else Termination.MAX_ITER if res.status == 1
                else Termination.FAILED)  # scipy: status 1 = iteration or evaluation limit
        return _finish(nlp, "scipy-lbfgsb", res.x, p, term, int(res.nit), t0, str(res.message))


def make_solver(nlp: GoalNLP, name: str, tol: float = DEFAULT_TOL, **kw):
    """Build a solver object with ``.solve(p, w0=None) -> SolveResult`` for an NLP."""
    if nlp.precision != "double" and not name.startswith("gauss-newton"):
        raise ValueError(f"{name} needs a float64 problem (ProblemSpec.precision='double'): a {nlp.precision}-"
                         "precision one serves the Gauss-Newton solvers with the practical stop")
    if name == "newton":
        return NewtonKrylov(nlp, tol, **kw)
    if name == "gauss-newton":
        return GaussNewton(nlp, tol, **kw)
    if name == "gauss-newton-sr1":
        return GaussNewton(nlp, tol, **{"memory": SR1_MEMORY, **kw})
    if name == "gauss-newton-adaptive":
        return GaussNewton(nlp, tol, **{"memory": SR1_MEMORY, "adaptive": True, **kw})
    if name == "gauss-newton-anderson":
        return GaussNewton(nlp, tol, **{"anderson": ANDERSON_MEMORY, **kw})
    if name == "scipy-lbfgsb":
        return ScipyLBFGSB(nlp, tol, **kw)
    if name in ("ipopt", "ipopt-lbfgs", "fatrop", "alpaqa", "sqpmethod"):
        return NlpsolSolver(nlp, name, tol, **kw)
    raise ValueError(f"unknown solver {name!r}; choose one of {SOLVERS} or 'torch-lbfgs'")
