"""The Python API: ``Predictor.load().predict(observed, goal=..., hand="right", solver=...)``.

A prediction maps the observed window into the model's canonical base frame, runs the encoder
(torch) to get the hidden state, builds (once, then cached) the CasADi NLP of the exported decoder
and the subject's symbolic hand kinematics, solves it, and maps everything back to the world.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from trajopt_nlp.canonical import LONG_ROTVEC_RAD, BaseFrame, shorter_rotvecs
from trajopt_nlp.checkpoint import Checkpoint, load_checkpoint
from trajopt_nlp.data import Motion, Skeleton, check_fps, continue_states, resample_states
from trajopt_nlp.export import decoder_carry, export_decoder
from trajopt_nlp.kinematics import (
    ANKLE_FRAMES,
    HAND_FRAMES,
    KEY_FRAMES,
    KinematicModel,
    SymbolicKinematics,
    kinematic_model,
)
from trajopt_nlp.metric import DeltaMetric
from trajopt_nlp.nlp import BufferedFunction, GoalNLP, GoalParameters, ProblemSpec
from trajopt_nlp.solvers import (
    ANDERSON_MEMORY,
    CLEARANCE_TOL,
    DEFAULT_TOL,
    GOAL_TOL,
    SOLVERS,
    STOPS,
    Solver,
    SolveResult,
    Termination,
    formulation_for,
    make_solver,
)
from trajopt_nlp.terms import (
    DEFAULT_MARGIN,
    REQUESTS,
    JointLimits,
    Obstacle,
    Obstacles,
    TermRequest,
    WindowContext,
)

log = logging.getLogger(__name__)

#: Default goal weight λ (m⁻²), δ metric and its ramp (trajopt_nlp.metric), chosen on the train actors'
#: reaches by table1.select_goal_config (benchmarks/results/goal_config_selection.json, see README).
DEFAULT_LAMBDA = 1e5
DEFAULT_METRIC = "diagonal"
DEFAULT_RAMP = 1.0
TORCH_SOLVERS = ("torch-lbfgs", "torch-gauss-newton")
ALL_SOLVERS = (*SOLVERS, *TORCH_SOLVERS)
DEFAULT_SOLVER = "gauss-newton-anderson"
#: With obstacles: the Gauss-Newton solvers take the goal term only, so the exact Newton-Krylov solver
#: (obstacles as a penalty) is the default; ipopt and fatrop take them as hard constraints.
DEFAULT_OBSTACLE_SOLVER = "newton"
HARD_INEQUALITY_SOLVERS = ("ipopt", "fatrop", "ipopt-lbfgs", "sqpmethod")
DEFAULT_STOP = "practical"
#: predict_batch's torch solver (no compiled kernel) hands the windows still iterating to the single-window solver
#: below this many: a torch evaluation of n windows costs about 16 + 0.8 n ms (measured: 17 ms for 1, 29 for 16,
#: 68 for 64), one CasADi iterate 2 ms, so below ~16 windows one at a time is cheaper
BATCH_MIN_ACTIVE = 16
#: predict_batch's batched Gauss-Newton accelerates each window like the default solver does
BATCH_ANDERSON = ANDERSON_MEMORY if DEFAULT_SOLVER == "gauss-newton-anderson" else 0
#: The arithmetic a Predictor's problems are built with: "auto" gives the CasADi Gauss-Newton solvers with the
#: practical stop (the default solve of the goal term) float32 weight products (ProblemSpec.precision "single",
#: where the compiled kernel builds: each iterate cheaper, key joints within tens of micrometres of float64's on
#: train-actor reaches), everything else float64; "double": float64 everywhere
PREDICTOR_PRECISIONS = ("auto", "double")
#: The CasADi Gauss-Newton solvers (trajopt_nlp.solvers.GaussNewton)
GAUSS_NEWTON_SOLVERS = ("gauss-newton", "gauss-newton-sr1", "gauss-newton-adaptive", "gauss-newton-anderson")
#: The solvers that take a stopping rule (the others stop at their first-order tolerance).
STOP_RULE_SOLVERS = (*GAUSS_NEWTON_SOLVERS, "torch-gauss-newton", "newton")
#: Plausibility bound for goals: the hand can move its arm span plus this base speed times the horizon.
MAX_BASE_SPEED = 2.0  # m/s
#: :meth:`Predictor.plausible_reach`'s arm (m) for a skeleton without shoulder, elbow and wrist frames.
FALLBACK_ARM_M = 0.6
#: Plausible goal heights: from this far (m) below the floor (the lowest ankle observed or in the GRU's own
#: prediction: a hand on the floor, a step or a shelf below the feet) up to the rest pose's shoulder distance from
#: the ankles plus the arm plus a jump of this much (m) over that floor.
GOAL_BELOW_FLOOR_M = 0.4
MAX_JUMP_M = 0.5
#: A horizon longer than this many times the model's training horizon is warned about.
LONG_HORIZON_FACTOR = 2.0
#: A prediction whose ankles sink more than this (m) below the floor (the lowest ankle observed or predicted by the
#: GRU alone, which lands a jump) gets a warning.
SINK_WARN_M = 0.10
#: :meth:`Predictor.default_goal`: how far in front of the shoulder (fraction of the arm's length) and how
#: high (degrees above the horizontal) the default goal lies. 0.8 keeps it in reach of the arm alone; a
#: goal at full stretch is reached by lifting the whole body instead (the pelvis rose 10-20 cm).
REACH_FRACTION = 0.8
REACH_ELEVATION_DEG = 20.0


#: Inside :func:`each_warning_once`: the kinds of warning this block has logged already.
_WARNED: ContextVar[set[str] | None] = ContextVar("trajopt_nlp_warned", default=None)


@contextmanager
def each_warning_once(warned: set[str] | None = None) -> Iterator[None]:
    """Within the block, the predictor logs each kind of its warnings (too few observed frames, ankles below the
    floor) once, not once per prediction (a goal set solves one window per candidate, an evaluation hundreds,
    a stream one per frame); each prediction still carries them in ``extra["warnings"]``. ``warned``: the set
    to record them in (a stream passes its own, to keep it over its updates)."""
    outer = _WARNED.get()  # inside an evaluation's block, a goal set's block keeps the evaluation's "once"
    token = _WARNED.set(warned if warned is not None else outer if outer is not None else set())
    try:
        yield
    finally:
        _WARNED.reset(token)


def _one_skeleton(skeletons: list[Skeleton | None]) -> None:
    """A batch shares one skeleton: one object, or copies with the same kinematics (e.g. one subject's clips, each
    file read with its own); ``None`` (bare states without one) is the batch's ``skeleton`` argument."""
    first = skeletons[0]
    for i, sk in enumerate(skeletons):
        if sk is not first and (sk is None or first is None or not sk.same_kinematics(first)):
            name = "none" if sk is None else repr(sk.name)
            raise ValueError(f"a batch shares one skeleton: window {i}'s ({name}) differs from window 0's "
                             f"({'none' if first is None else repr(first.name)}) in its bones, lengths, tips or "
                             "frame map; predict those windows in separate calls")


def log_once(kind: str, message: str, logger: logging.Logger | None = None) -> None:
    """Log ``message`` (on ``logger``, default the predictor's), unless :func:`each_warning_once` has seen its
    ``kind`` in this block."""
    warned = _WARNED.get()
    if warned is None or kind not in warned:
        (logger or log).warning("%s", message)
    if warned is not None:
        warned.add(kind)


@dataclass
class Prediction:
    """A predicted trajectory (world frame: the observed clip's, metres, Z up) and how it was obtained.

    ``states`` / ``gru_states`` [T, D]: the goal-conditioned and the unconditioned GRU prediction, one row per
    step of the model's ``fps`` after the last observed frame (``times`` in s); ``key_joints`` /
    ``gru_key_joints``: their key frames (``right_wrist``, ``left_knee``, ...) as [T, 3] positions. ``goal``:
    the goal (m) and ``hand_frame`` the frame that reaches it. ``delta`` [T, D]: the corrections δ, in the
    network's normalised units. ``cost``: V = ‖δ‖²_M + λ‖r‖² at the solution. ``goal_error``: the distance (m)
    of the hand from the goal at the last step. ``iterations``, ``wall_time_s`` (the solver's only;
    ``extra["predict_s"]`` is the whole call), ``solver``. ``status``: ``solved``, ``goal_not_reached``,
    ``constraint_violated``, ``max_iter``, ``solver_failed``, ``goal_unreachable`` or, without a goal,
    ``unconditioned``; ``message`` says why. ``extra``: ``warnings``, ``goal_check`` (the plausibility
    check of the goal), each stage term's report under its name, the solver's history and counts.
    """

    fps: float
    states: np.ndarray  # [T, D] goal-conditioned (or the GRU's, without a goal)
    gru_states: np.ndarray  # [T, D] the unconditioned GRU prediction
    key_joints: dict[str, np.ndarray]  # frame -> [T, 3] positions of ``states``
    gru_key_joints: dict[str, np.ndarray]
    goal: np.ndarray | None = None
    hand_frame: str | None = None
    delta: np.ndarray | None = None  # [T, D], normalised units
    cost: float | None = None
    goal_error: float | None = None  # m, at the last step
    iterations: int = 0
    wall_time_s: float = 0.0  # the solver's; extra["predict_s"] is the whole call's
    status: str = "unconditioned"
    solver: str | None = None
    message: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def times(self) -> np.ndarray:
        """Seconds after the last observed frame of each predicted step: 1/fps, 2/fps, ..."""
        return np.arange(1, len(self.states) + 1) / self.fps

    @property
    def success(self) -> bool:
        """Solved (or an unconditioned prediction, which has nothing to solve)."""
        return self.status in ("solved", "unconditioned")

    def to_dict(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        def arr(x):
            return None if x is None else np.asarray(x).tolist()

        return {"fps": self.fps, "status": self.status, "solver": self.solver, "message": self.message,
                "goal": arr(self.goal), "hand_frame": self.hand_frame, "goal_error_m": self.goal_error,
                "cost": self.cost, "iterations": self.iterations, "wall_time_s": self.wall_time_s,
                "times_s": self.times.tolist(), "states": arr(self.states), "gru_states": arr(self.gru_states),
                "delta": arr(self.delta), "key_joints": {k: arr(v) for k, v in self.key_joints.items()},
                "gru_key_joints": {k: arr(v) for k, v in self.gru_key_joints.items()},
                **{name: self.extra.get(name) for name in REQUESTS},  # each stage term's report (None: not asked for)
                "precision": self.extra.get("precision"),  # of the solve's decoder products (None: no solve)
                "warnings": self.extra.get("warnings", [])}

    def summary(self) -> str:
        lines = [f"status: {self.status}" + (f" ({self.message})" if self.message else "")]
        if self.goal is not None:
            end = self.key_joints[self.hand_frame][-1]
            lines += [f"solver: {self.solver}, {self.iterations} iterations, {1e3 * self.wall_time_s:.1f} ms",
                      f"goal ({self.hand_frame}): {np.round(self.goal, 3).tolist()} m",
                      f"predicted {self.hand_frame} at {self.times[-1]:.2f} s: {np.round(end, 3).tolist()} m",
                      f"goal error: {self.goal_error:.4f} m, V = {self.cost:.4g}, |delta|^2 (unweighted, network "
                      f"units; V weighs it by the δ metric) = {float(np.sum(self.delta ** 2)):.4g}"]
            gru_end = self.gru_key_joints[self.hand_frame][-1]
            lines.append(f"unconditioned GRU {self.hand_frame} error: {np.linalg.norm(gru_end - self.goal):.4f} m")
        return "\n".join(lines)


@dataclass
class _Window:
    """One observed window, ready to solve: canonical frame, encoder output, the GRU's own prediction."""

    states: np.ndarray  # [t, D] world frame, the last observed_frames
    skeleton: Skeleton
    steps: int
    base: BaseFrame
    canon: np.ndarray  # [t, D] canonical frame
    h0: np.ndarray  # decoder carry
    x0: np.ndarray  # decoder start (network units)
    offset: np.ndarray
    gru_states: np.ndarray  # [steps, D] world frame
    gru_key_joints: dict[str, np.ndarray]
    observed_floor: float | None  # the lowest observed ankle (world z), None without ankle frames
    extra: dict = field(default_factory=dict)  # "warnings": what the caller should know (also logged)
    # the caller's last observed state where ``states`` took a joint to its shorter exp-map (canonical.shorter_rotvecs)
    given_last: np.ndarray | None = None


@dataclass(frozen=True)
class _Task:
    """A checked goal-conditioned request: what to solve (spec, solver) and for which goal."""

    goal: np.ndarray  # the user's goal, world frame
    name: str  # the solver's name
    spec: ProblemSpec
    solver: Solver
    goal_canonical: np.ndarray  # the goal the solver gets (made plausible), canonical frame
    check: dict  # the plausibility check of the goal (Predictor._plausible_goal)
    lam: float
    terms: tuple[TermRequest, ...] = ()  # the stage terms beyond the goal, in the spec's order


class PreparedSolve(NamedTuple):
    """A goal-conditioned solve ready to run (:meth:`Predictor.prepare`)."""

    window: _Window
    task: _Task
    parameters: np.ndarray


class Predictor:
    """Goal-conditioned motion prediction with a trained GRU checkpoint."""

    def __init__(self, checkpoint: Checkpoint, export_variant: str | None = None, precision: str = "auto") -> None:
        """``precision``: :data:`PREDICTOR_PRECISIONS` (``"double"`` for float64 in every solve)."""
        if precision not in PREDICTOR_PRECISIONS:
            raise ValueError(f"precision must be one of {PREDICTOR_PRECISIONS}, got {precision!r}")
        self.precision = precision
        self.ck = checkpoint
        self.model = checkpoint.model.double().eval()
        self.decoder = export_decoder(self.model) if export_variant is None else export_decoder(
            self.model, variant=export_variant)
        self._kin: dict[int, tuple[Skeleton, KinematicModel, SymbolicKinematics]] = {}
        self._nlp: dict[tuple, GoalNLP] = {}
        self._solvers: dict[tuple, object] = {}
        self._metrics: dict[tuple[str, float], DeltaMetric] = {}
        self._limits: dict[int, tuple[Skeleton, JointLimits]] = {}
        self._adopted: dict[int, tuple[Skeleton, Skeleton]] = {}  # id(skeleton) -> (it, it with the model's map)
        self._arms: dict[tuple, tuple[Skeleton, float | None]] = {}  # (id(skeleton), hand) -> (it, arm length)
        self._checked: dict[int, Skeleton] = {}  # id(skeleton) -> it, once it passed check_skeleton
        self._warned_mean_skeleton = False  # bare states without a skeleton were warned about once
        # builds each cache entry once: threads sharing this Predictor must share one solver per problem (each
        # solver serialises its own calls; two built under a race would run one problem's solves in parallel)
        self._build = threading.RLock()
        self._gru: dict[int, BufferedFunction] = {}  # steps -> the decoder's rollout, numeric

    @classmethod
    def load(cls, path: str | Path | None = None, **kw) -> Predictor:
        """Load a checkpoint (default: the shipped model in ``models/``)."""
        return cls(load_checkpoint(path), **kw)

    @property
    def fps(self) -> float:
        return self.ck.fps

    @property
    def default_metric(self) -> str:
        """:data:`DEFAULT_METRIC` when the checkpoint has its process-noise estimate, else ``identity``."""
        return DEFAULT_METRIC if self.ck.noise is not None else "identity"

    @property
    def skeleton(self) -> Skeleton:
        return self.ck.skeleton

    # -- cached building blocks ------------------------------------------------------------
    def kinematics(self, skeleton: Skeleton) -> tuple[KinematicModel, SymbolicKinematics]:
        """The (cached) numeric and symbolic kinematics of ``skeleton`` with the model's frame map
        (:meth:`model_skeleton`), after checking it against the checkpoint's."""
        skeleton = self.model_skeleton(skeleton)
        key = id(skeleton)
        with self._build:
            if key not in self._kin:
                self._check_skeleton(skeleton, skeleton.source or f"skeleton {skeleton.name!r}")
                km = kinematic_model(skeleton)  # the one world_positions reports with
                self._kin[key] = (skeleton, km, SymbolicKinematics(km))
            return self._kin[key][1], self._kin[key][2]

    def metric(self, name: str, ramp: float = 0.0) -> DeltaMetric:
        """The δ metric called ``name`` (``identity``, ``diagonal``, ``learned``) for this checkpoint."""
        key = (name, float(ramp))
        if key not in self._metrics:
            self._metrics[key] = DeltaMetric.named(name, self.ck.layout.dim, self.ck.noise, float(ramp))
        return self._metrics[key]

    def problem(self, skeleton: Skeleton, spec: ProblemSpec) -> GoalNLP:
        key = (id(skeleton), spec)
        with self._build:
            if key not in self._nlp:
                _, sym = self.kinematics(skeleton)
                single = spec.formulation == "single"
                # without the compiled kernel (or if its build fails) the first-order rollout is the rollout itself,
                # which GoalNLP takes as none: a float64 problem, labelled so
                self._nlp[key] = GoalNLP(
                    self.decoder.step, sym, self.model.mean.numpy(), self.model.std.numpy(), spec,
                    rollout=self.decoder.rollout(spec.horizon) if single else None,
                    metric=self.metric(spec.metric, spec.ramp),
                    first_order_rollout=self.decoder.first_order_rollout(spec.horizon, spec.precision) if single
                    else None)
            return self._nlp[key]

    def solver(self, skeleton: Skeleton, spec: ProblemSpec, name: str, tol: float, stop: str = "strict"):
        """The (cached) solver ``name``; ``stop`` is the Gauss–Newton stopping rule (others stop strictly)."""
        stop = stop if name in STOP_RULE_SOLVERS else "strict"
        key = (id(skeleton), spec, name, tol, stop)
        with self._build:
            if key in self._solvers:
                return self._solvers[key]
            return self._new_solver(key, skeleton, spec, name, tol, stop)

    def _new_solver(self, key: tuple, skeleton: Skeleton, spec: ProblemSpec, name: str, tol: float, stop: str):
        """Build and cache the solver of :meth:`solver` (under its lock)."""
        if name == "torch-lbfgs":
            from trajopt_nlp.torch_baseline import TorchLBFGS

            self._solvers[key] = TorchLBFGS(self.model, skeleton, spec.frame, spec.horizon, tol,
                                            metric=self.metric(spec.metric, spec.ramp))
        elif name == "torch-gauss-newton":
            from trajopt_nlp.torch_baseline import TorchGaussNewton

            self._solvers[key] = TorchGaussNewton(self.model, skeleton, spec.frame, spec.horizon, tol,
                                                  metric=self.metric(spec.metric, spec.ramp), stop=stop)
        else:
            kw = {"stop": stop} if name in STOP_RULE_SOLVERS else {}
            self._solvers[key] = make_solver(self.problem(skeleton, spec), name, tol, **kw)
        return self._solvers[key]

    def arm_length(self, skeleton: Skeleton, hand: str | None = None) -> float | None:
        """Shoulder–elbow plus elbow–wrist (m) of the ``hand``'s arm (``None``: the longer arm) in the
        rest pose, from the semantic frames (:func:`~trajopt_nlp.kinematics.frames.resolve_frames`, with
        the model's frame map), so for any skeleton; ``None`` when it has no such frames."""
        from trajopt_nlp.kinematics.frames import resolve_frames
        from trajopt_nlp.kinematics.pinocchio_model import world_positions

        skeleton = self.model_skeleton(skeleton)
        key = (id(skeleton), hand)
        if key in self._arms and self._arms[key][0] is skeleton:
            return self._arms[key][1]
        have = resolve_frames(skeleton).frames
        arms = []
        for side in (sorted(HAND_FRAMES) if hand is None else [hand]):
            if side not in HAND_FRAMES:
                raise ValueError(f"hand must be one of {sorted(HAND_FRAMES)}, got {hand!r}")
            chain = (f"{side}_shoulder", f"{side}_elbow", HAND_FRAMES[side])
            if all(f in have for f in chain):
                p = world_positions(skeleton, np.zeros((1, skeleton.layout().dim)), chain)[0]
                arms.append(float(np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[1])))
        self._arms[key] = (skeleton, max(arms) if arms else None)  # cached: a rest-pose FK per call otherwise
        return self._arms[key][1]

    def plausible_reach(self, skeleton: Skeleton, horizon_s: float, hand: str | None = None) -> float:
        """How far (m) a hand can plausibly travel in ``horizon_s``: twice the arm (:meth:`arm_length`, else
        :data:`FALLBACK_ARM_M`) plus walking at :data:`MAX_BASE_SPEED`."""
        arm = self.arm_length(skeleton, hand) or FALLBACK_ARM_M
        return 2.0 * arm + MAX_BASE_SPEED * horizon_s

    def _plausible_goal(self, win: _Window, goal: np.ndarray, frame: str, horizon_s: float) -> tuple[np.ndarray, dict]:
        """The goal the solver is given, and the plausibility check of the user's ``goal``.

        A goal farther from the hand's last observed position than :meth:`plausible_reach` is not solved
        for as given (a penalty solve then walks the body tens of metres in a second): it is projected
        onto that sphere (the nearest plausible point, same direction), so the best effort is a motion
        toward the goal as far as a person plausibly gets. The prediction is flagged ``goal_unreachable``
        and its ``goal_error`` measured to the user's goal.
        """
        km, _ = self.kinematics(win.skeleton)
        hand = km.frame_positions(win.states[-1:], [frame])[0, 0]
        side = next((h for h, f in HAND_FRAMES.items() if f == frame), None)
        reach = self.plausible_reach(win.skeleton, horizon_s, side)
        dist = float(np.linalg.norm(goal - hand))
        check = {"distance_m": dist, "plausible_m": reach, "hand_m": hand.tolist()}
        floor = self._floor(win.observed_floor, win.gru_key_joints)
        heights = None if floor is None else self.plausible_heights(win.skeleton, floor, side)
        solved = np.array(goal, dtype=float)
        if floor is not None:
            check["floor_m"] = floor  # (also for the warning on sinking ankles)
        if heights is not None:
            check["plausible_heights_m"] = list(heights)
            if not heights[0] <= goal[2] <= heights[1]:  # below the floor, or above any standing reach
                solved[2] = min(max(solved[2], heights[0]), heights[1])
        d = float(np.linalg.norm(solved - hand))
        if d > reach:
            solved = hand + (solved - hand) * (reach / d)
        if np.array_equal(solved, goal):
            return goal, check
        check["solved_goal"] = solved.tolist()
        return solved, check

    def floor_height(self, skeleton: Skeleton, states: np.ndarray, predicted: dict[str, np.ndarray] | None = None
                     ) -> float | None:
        """The floor as a window shows it (world z, m): the lowest ankle of the observed ``states`` and of the
        ``predicted`` key joints (the GRU's own prediction, which lands a jump the window is in the air for);
        ``None`` for a skeleton without ankle frames."""
        skeleton = self.model_skeleton(skeleton)
        km, _ = self.kinematics(skeleton)
        if not all(km.has_frame(f) for f in ANKLE_FRAMES):
            return None
        return self._floor(km.lowest(states), predicted)

    @staticmethod
    def _floor(observed: float | None, predicted: dict[str, np.ndarray] | None) -> float | None:
        """:meth:`floor_height` from the lowest observed ankle (None: no ankle frames) and predicted key joints."""
        if observed is None:
            return None
        return min([observed, *(float(predicted[f][:, 2].min()) for f in ANKLE_FRAMES if predicted and f in predicted)])

    def plausible_heights(self, skeleton: Skeleton, floor: float, hand: str | None = None
                          ) -> tuple[float, float] | None:
        """(lowest, highest) plausible height (world z, m) of a hand goal over a ``floor`` (:meth:`floor_height`):
        from :data:`GOAL_BELOW_FLOOR_M` below it up to it plus the rest pose's shoulder distance from the ankles, the
        arm (:meth:`arm_length`) and a jump (:data:`MAX_JUMP_M`). ``None`` for a skeleton without ankle,
        shoulder and wrist frames."""
        reach = self._standing_reach(self.model_skeleton(skeleton), hand)
        if reach is None:
            return None
        return floor - GOAL_BELOW_FLOOR_M, floor + reach + MAX_JUMP_M

    def _standing_reach(self, skeleton: Skeleton, hand: str | None) -> float | None:
        """The rest pose's distance from the ankles to the ``hand``'s shoulder plus the arm (cached per skeleton,
        like :meth:`arm_length`); ``None`` without those frames."""
        from trajopt_nlp.kinematics.frames import resolve_frames
        from trajopt_nlp.kinematics.pinocchio_model import world_positions

        key = ("standing", id(skeleton), hand)
        if key in self._arms and self._arms[key][0] is skeleton:
            return self._arms[key][1]
        shoulder = f"{hand or 'right'}_shoulder"
        arm = self.arm_length(skeleton, hand)
        reach = None
        if arm is not None and all(f in resolve_frames(skeleton).frames for f in (*ANKLE_FRAMES, shoulder)):
            rest = world_positions(skeleton, np.zeros((1, skeleton.layout().dim)), (shoulder, *ANKLE_FRAMES))[0]
            reach = float(np.linalg.norm(rest[0] - rest[1:].mean(axis=0))) + arm  # any rest pose's orientation
        self._arms[key] = (skeleton, reach)
        return reach

    def default_goal(self, observed: Motion | np.ndarray, skeleton: Skeleton | None = None,
                     hand: str = "right") -> np.ndarray:
        """A natural goal when none is given: a hand-over point in front of the ``hand``'s shoulder.

        At the last observed frame: :data:`REACH_FRACTION` of the arm's length (shoulder–elbow plus
        elbow–wrist) from the shoulder, straight ahead, raised :data:`REACH_ELEVATION_DEG` above the
        horizontal. "Ahead" is the body's facing: horizontal and perpendicular to the line between the
        shoulders, so it does not depend on how a skeleton's base frame is oriented. The point is in
        reach of the arm alone, so reaching it needs no step, lean or jump.
        """
        states, skeleton = self._observed(observed, skeleton)
        if hand not in HAND_FRAMES:
            raise ValueError(f"hand must be one of {sorted(HAND_FRAMES)}, got {hand!r}")
        km, _ = self.kinematics(skeleton)
        frames = (f"{hand}_shoulder", f"{hand}_elbow", HAND_FRAMES[hand], "right_shoulder", "left_shoulder")
        missing = [f for f in frames if not km.has_frame(f)]
        if missing:
            raise ValueError(f"no default goal for skeleton {skeleton.name!r}: it lacks the frames {missing}; "
                             "give the goal explicitly")
        shoulder, elbow, wrist, right, left = km.frame_positions(states[-1], frames)
        arm = float(np.linalg.norm(elbow - shoulder) + np.linalg.norm(wrist - elbow))
        forward = np.cross(left - right, [0.0, 0.0, 1.0])  # left x up = forward (right-handed, Z up)
        forward[2] = 0.0
        if np.linalg.norm(forward) < 0.05:  # shoulders on one point, or one above the other: no facing
            raise ValueError(f"no default goal for skeleton {skeleton.name!r}: its right and left shoulder frames "
                             f"are {np.linalg.norm(left - right):.3f} m apart horizontally, so the body's facing is "
                             "unknown (are they mapped to the right bones? see --frame-map); give the goal explicitly")
        forward /= np.linalg.norm(forward)
        e = np.radians(REACH_ELEVATION_DEG)
        return shoulder + REACH_FRACTION * arm * (np.cos(e) * forward + np.array([0.0, 0.0, np.sin(e)]))

    # -- inputs --------------------------------------------------------------------------------
    def _observed(self, observed: Motion | np.ndarray, skeleton: Skeleton | None,
                  fps: float | None = None) -> tuple[np.ndarray, Skeleton]:
        """A window's states at the model's rate and its skeleton: a Motion resampled from its own rate, bare
        states [t, D] from ``fps`` (``None``: taken to be at the model's :attr:`fps`); resampled back from the
        last given frame, which the prediction follows."""
        if fps is not None:
            fps = check_fps(fps)
            if isinstance(observed, Motion):
                if abs(observed.fps - fps) > 1e-9:
                    raise ValueError(f"fps={fps:g} for a Motion at {observed.fps:g} Hz: a Motion carries its own "
                                     "rate; give fps= for bare states only")
            elif abs(fps - self.fps) > 1e-9:
                states = self._check_states(observed)  # before resampling, which would spread a NaN
                self._warn_mean_skeleton(skeleton)
                observed = Motion(skeleton or self.ck.skeleton, fps, states, "the observed states")
        given = None
        if isinstance(observed, Motion):
            self._check_skeleton(observed.skeleton, observed.source or "the observed motion")
            states, skeleton = observed.states, observed.skeleton
            if abs(observed.fps - self.fps) > 1e-9:
                given = f"{len(states)} frames at {observed.fps:g} Hz"
                states = resample_states(observed.layout, states, observed.fps, self.fps, align="end")
        else:
            states = np.asarray(observed, dtype=float)
            self._warn_mean_skeleton(skeleton)
            skeleton = skeleton or self.ck.skeleton
            self._check_skeleton(skeleton)
        skeleton = self.model_skeleton(skeleton)
        states = self._check_states(states)
        if len(states) < 2:
            raise ValueError("need at least 2 observed frames" + (f" at the model's {self.fps:g} Hz ({given} are "
                                                                  f"{len(states)})" if given else ""))
        n = self.model.cfg.observed_frames
        return states[-n:], skeleton

    def _check_states(self, states) -> np.ndarray:
        """``states`` as a finite [t, D] array of the model's layout, else ValueError."""
        states = np.asarray(states, dtype=float)
        if states.ndim != 2 or states.shape[1] != self.ck.layout.dim:
            raise ValueError(f"observed states must be [t, {self.ck.layout.dim}], got {states.shape}")
        if not np.all(np.isfinite(states)):
            raise ValueError("observed states contain NaN or inf")
        return states

    def _warn_mean_skeleton(self, skeleton: Skeleton | None) -> None:
        if skeleton is None and not self._warned_mean_skeleton:
            self._warned_mean_skeleton = True
            log.warning("observed states without a skeleton: the model's mean skeleton is used for the "
                        "kinematics, not the person's own bone lengths; pass skeleton=motion.skeleton (or a "
                        "Motion); said once per Predictor")

    def _check_skeleton(self, skeleton: Skeleton, what: str = "the given skeleton") -> None:
        """The checkpoint's topology check, once per skeleton object (it compares every bone's axes)."""
        if self._checked.get(id(skeleton)) is not skeleton:
            self.ck.check_skeleton(skeleton, what)
            self._checked[id(skeleton)] = skeleton

    def model_skeleton(self, skeleton: Skeleton) -> Skeleton:
        """``skeleton`` with the checkpoint's frame map when it has none, so a model trained with
        ``--frame-map`` predicts, plots and finds goals on files of the same naming without the map
        again. Cached per skeleton object (the kinematics built for it are reused); a skeleton with its
        own map, or a model without one, is returned as is."""
        if skeleton.frame_map is not None or self.ck.skeleton.frame_map is None:
            return skeleton
        key = id(skeleton)
        if key not in self._adopted or self._adopted[key][0] is not skeleton:
            self._adopted[key] = (skeleton, replace(skeleton, frame_map=dict(self.ck.skeleton.frame_map)))
        return self._adopted[key][1]

    def key_joint_positions(self, skeleton: Skeleton, states: np.ndarray) -> dict[str, np.ndarray]:
        """World positions ``{frame: [T, 3]}`` of the key frames ``skeleton`` has (the model's frame map
        applied, :meth:`model_skeleton`) for states [T, D]."""
        km, _ = self.kinematics(skeleton)
        frames = [f for f in KEY_FRAMES if km.has_frame(f)]
        pos = km.frame_positions(states, frames)  # [T, F, 3]
        return {f: pos[:, i] for i, f in enumerate(frames)}

    # -- prediction ----------------------------------------------------------------------------
    def predict(self, observed: Motion | np.ndarray, goal: tuple[float, float, float] | np.ndarray | None = None,
                hand: str = "right", frame: str | None = None, solver: str | None = None,
                lam: float = DEFAULT_LAMBDA, horizon_s: float = 1.0, constraint: str = "penalty",
                formulation: str | None = None, skeleton: Skeleton | None = None, tol: float = DEFAULT_TOL,
                goal_tol: float = GOAL_TOL, metric: str | None = None, ramp: float | None = None,
                stop: str = DEFAULT_STOP, warm_start: np.ndarray | None = None,
                obstacles: list[Obstacle] | tuple[Obstacle, ...] | None = (), margin: float = DEFAULT_MARGIN,
                joint_limits: bool = False, terms: list[TermRequest] | tuple[TermRequest, ...] = (),
                fps: float | None = None) -> Prediction:
        """Predict ``horizon_s`` seconds after ``observed``; with a ``goal``, reach it with the hand.

        ``observed`` is a :class:`Motion` (resampled to the model's fps if needed) or a state array
        [t, D] on ``skeleton`` (default: the checkpoint's mean skeleton, warned once) at ``fps`` frames a
        second (default: the model's :attr:`fps`; another is resampled, as a Motion is). The last
        ``observed_frames`` (at the model's rate) are used. ``goal``: a point (x, y, z) in the observed clip's
        world frame, metres; ``None``: the unconditioned GRU only. ``hand``: ``"right"`` or ``"left"``, whose
        wrist reaches it (``frame``: any other semantic frame instead). ``solver``: one of :data:`ALL_SOLVERS` (default
        :data:`DEFAULT_SOLVER`, or :data:`DEFAULT_OBSTACLE_SOLVER` with stage terms). ``lam``: the goal weight λ
        of V = ‖δ‖²_M + λ‖φ(s_T) − p*‖². ``constraint``: ``"penalty"`` (that V) or ``"hard"`` (min ‖δ‖²_M subject
        to reaching the goal). ``formulation``: ``"single"`` or ``"multiple"`` shooting, or ``"ocp"`` (default:
        the solver's own). ``tol``: the first-order tolerance of strict stops; ``goal_tol`` (m): the distance
        under which the goal counts as reached (the status).
        ``metric`` and ``ramp`` set the δ metric (:mod:`trajopt_nlp.metric`; defaults:
        :attr:`default_metric`, :data:`DEFAULT_RAMP`). ``stop`` is the Gauss–Newton stopping rule
        (:data:`trajopt_nlp.solvers.STOPS`): ``"practical"`` (default) ends when no key joint moves
        more than 0.1 mm and the hand is at the goal, ``"strict"`` at ‖∇V‖∞ ≤ ``tol``.
        ``warm_start``: δ [T, D] (normalised units, e.g. a previous :attr:`Prediction.delta` shifted in
        time) to start the single-shooting solvers from, instead of δ = 0 (the GRU's prediction).
        ``obstacles`` (:class:`~trajopt_nlp.terms.Obstacle`, world frame): every body point keeps
        ``margin`` from each at every step, as hard constraints with ipopt/fatrop and as a penalty with
        the others (default solver then: :data:`DEFAULT_OBSTACLE_SOLVER`). ``joint_limits``: keep every
        joint within :meth:`joint_limits` (the same way). ``terms``: any further stage terms
        (:class:`~trajopt_nlp.terms.TermRequest`, e.g. :class:`~trajopt_nlp.terms.Upright`), the same way;
        each reports under its name in :attr:`Prediction.extra`. Returns a :class:`Prediction`; check its
        ``status``. Bad input (NaN, wrong shapes, another skeleton, an unknown solver) raises ``ValueError``.
        """
        t_start = time.perf_counter()
        if goal is None and (obstacles or joint_limits or terms):
            raise ValueError("obstacles, joint limits and other stage terms shape a goal-conditioned prediction: "
                             "give a goal (the unconditioned GRU has nothing to solve)")
        (win,) = self._windows([observed], skeleton, horizon_s, fps)  # canonical frame, encoder, the GRU's own
        if goal is None:
            return self._as_given(win, Prediction(self.fps, win.gru_states, win.gru_states, win.gru_key_joints,
                                                  win.gru_key_joints, extra=dict(win.extra)))
        (pred,) = self._solve_goals(win, [goal], [warm_start], t_start, hand=hand, frame=frame, solver=solver,
                                    lam=lam, horizon_s=horizon_s, constraint=constraint, formulation=formulation,
                                    tol=tol, goal_tol=goal_tol, metric=metric, ramp=ramp, stop=stop,
                                    obstacles=obstacles, margin=margin, joint_limits=joint_limits, terms=terms)
        return pred

    def predict_goals(self, observed: Motion | np.ndarray, goals: np.ndarray,
                      warm_starts: list[np.ndarray | None] | None = None, skeleton: Skeleton | None = None,
                      horizon_s: float = 1.0, fps: float | None = None, **predict_kw) -> list[Prediction]:
        """:meth:`predict` of one window for each of ``goals`` [K, 3] (world frame), each from its own
        ``warm_starts[k]`` (or δ = 0): the window's encoder, the GRU's own prediction and the checks that depend
        on the window alone are computed once. ``predict_kw``: the other keywords of :meth:`predict`, the same
        for every goal (a goal set, :func:`trajopt_nlp.goal_inference.predict_goal_set`)."""
        from trajopt_nlp.goal_inference import check_goals

        t_start = time.perf_counter()
        if "goal" in predict_kw or "warm_start" in predict_kw:
            raise ValueError("predict_goals solves for each of its goals: give them as goals, not goal=, and their "
                             "starts as warm_starts")
        goals = check_goals(goals)
        warm_starts = [None] * len(goals) if warm_starts is None else list(warm_starts)
        if len(warm_starts) != len(goals):
            raise ValueError(f"{len(warm_starts)} warm starts for {len(goals)} goals")
        (win,) = self._windows([observed], skeleton, horizon_s, fps)
        return self._solve_goals(win, goals, warm_starts, t_start, horizon_s=horizon_s, **predict_kw)

    def _solve_goals(self, win: _Window, goals, warm_starts: list, t_start: float, hand: str = "right",
                     frame: str | None = None, solver: str | None = None, lam: float = DEFAULT_LAMBDA,
                     horizon_s: float = 1.0, constraint: str = "penalty", formulation: str | None = None,
                     tol: float = DEFAULT_TOL, goal_tol: float = GOAL_TOL, metric: str | None = None,
                     ramp: float | None = None, stop: str = DEFAULT_STOP,
                     obstacles: list[Obstacle] | tuple[Obstacle, ...] | None = (), margin: float = DEFAULT_MARGIN,
                     joint_limits: bool = False, terms: list[TermRequest] | tuple[TermRequest, ...] = ()
                     ) -> list[Prediction]:
        """The goal-conditioned predictions of one prepared window, one per goal (see :meth:`predict`); the
        window's share of the time is split among them."""
        shared = (time.perf_counter() - t_start) / max(1, len(goals))
        requests = self._requests(win, obstacles, margin, joint_limits, terms)
        ctx = self._context(win) if requests else None  # the window's, for every goal's terms
        out = []
        for goal, warm_start in zip(goals, warm_starts, strict=True):
            t_goal = time.perf_counter()
            task = self._task(win, goal, hand, frame, solver, lam, horizon_s, constraint, formulation, tol, metric,
                              ramp, stop, requests)
            res = task.solver.solve(self._parameters(win, task, ctx), self._warm_start(task, warm_start))
            pred = self._prediction(win, res, task.goal, task.spec.frame, task.name, horizon_s, goal_tol,
                                    shared + time.perf_counter() - t_goal, task.check)  # world frame, one status rule
            reports = self._term_reports(task, pred, ctx)
            pred.extra.update(reports)
            if reports and pred.status != "solved":  # say how each term ended, in its own words and units
                from trajopt_nlp.terms import term_summaries

                pred.message = "; ".join([*term_summaries(reports), pred.message])
            out.append(self._as_given(win, pred))
        return out

    def prepare(self, observed: Motion | np.ndarray, goal: tuple[float, float, float] | np.ndarray,
                skeleton: Skeleton | None = None, horizon_s: float = 1.0, hand: str = "right",
                solver: str | None = None, lam: float = DEFAULT_LAMBDA, tol: float = DEFAULT_TOL,
                stop: str = DEFAULT_STOP, fps: float | None = None) -> PreparedSolve:
        """What :meth:`predict` would solve for this goal (the goal term alone), without solving it: the
        window, the checked task with its (cached) solver, and the packed parameters. For selections and
        benchmarks that run a solver themselves (``task.solver.solve(parameters)``)."""
        (win,) = self._windows([observed], skeleton, horizon_s, fps)
        task = self._task(win, goal, hand, None, solver, lam, horizon_s, "penalty", None, tol, None, None, stop, ())
        return PreparedSolve(win, task, self._parameters(win, task))

    # -- the stages of a goal-conditioned prediction ---------------------------------------------
    def _requests(self, win: _Window, obstacles, margin: float, joint_limits: bool,
                  terms) -> tuple[TermRequest, ...]:
        """The stage terms asked for: ``obstacles`` with ``margin``, the skeleton's joint limits, then ``terms``."""
        out: list[TermRequest] = []
        obstacles = tuple(obstacles or ())
        if obstacles:
            out.append(Obstacles(obstacles, margin))
        elif not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a non-negative number of metres, got {margin}")
        if joint_limits:
            out.append(self.joint_limits(win.skeleton))
        if isinstance(terms, TermRequest):  # one request for a list of them
            terms = (terms,)
        for t in terms or ():
            if not isinstance(t, TermRequest):
                raise ValueError(f"terms must be trajopt_nlp.terms.TermRequest objects, got {t!r}")
            out.append(t)
        return tuple(out)

    def _task(self, win: _Window, goal, hand: str, frame: str | None, solver: str | None, lam: float,
              horizon_s: float, constraint: str, formulation: str | None, tol: float, metric: str | None,
              ramp: float | None, stop: str, terms: tuple[TermRequest, ...]) -> _Task:
        """The checked request: the problem's spec, its (cached) solver, and the goal it is given."""
        if solver is None:
            solver = DEFAULT_OBSTACLE_SOLVER if terms else DEFAULT_SOLVER
        goal, frame = self._goal_and_frame(goal, hand, frame, win.skeleton, lam, solver, stop)
        km, _ = self.kinematics(win.skeleton)
        terms = tuple(t.for_hand(frame, km) for t in terms)  # e.g. Upright() on the reaching hand
        if solver in TORCH_SOLVERS and (constraint != "penalty" or terms):
            raise ValueError(f"{solver} solves the penalty problem only, without obstacles, joint limits or other "
                             "stage terms")
        formulation = formulation or formulation_for(solver)
        spec = ProblemSpec(win.steps, frame, formulation, constraint,
                           metric or self.default_metric, DEFAULT_RAMP if ramp is None else float(ramp),
                           tuple(t.term for t in terms),
                           "constraint" if solver in HARD_INEQUALITY_SOLVERS else "penalty",
                           self._precision(solver, stop, formulation, constraint, bool(terms)))
        target, check = self._plausible_goal(win, goal, frame, horizon_s)
        return _Task(goal, solver, spec, self.solver(win.skeleton, spec, solver, tol, stop),
                     win.base.point_to_canonical(target), check, lam, terms)

    def _precision(self, solver: str, stop: str, formulation: str, constraint: str, terms: bool) -> str:
        """The problem's :attr:`ProblemSpec.precision` for this solve (see :data:`PREDICTOR_PRECISIONS`)."""
        fast = (self.precision == "auto" and solver in GAUSS_NEWTON_SOLVERS and stop == "practical"
                and formulation == "single" and constraint == "penalty" and not terms
                and self.decoder.has_fused("single"))  # no float32 kernel: the problem is float64, and says so
        return "single" if fast else "double"

    def _context(self, win: _Window) -> WindowContext:
        return WindowContext(win.base, win.states[-1], self.kinematics(win.skeleton)[0], win.observed_floor,
                             self.fps)

    def _parameters(self, win: _Window, task: _Task, ctx: WindowContext | None = None) -> np.ndarray:
        """The packed :class:`GoalParameters` of this window and task (each term's numbers in its canonical frame)."""
        if task.name in TORCH_SOLVERS:  # the goal term only; the parameters without building the CasADi NLP
            return GoalParameters(win.h0, win.x0, win.offset, task.goal_canonical, task.lam).vector()
        if task.terms and ctx is None:
            ctx = self._context(win)
        return self.problem(win.skeleton, task.spec).parameters(
            win.h0, win.x0, task.goal_canonical, task.lam, win.offset, {t.name: t.values(ctx) for t in task.terms})

    @staticmethod
    def asks_for_terms(predict_kw: dict) -> bool:
        """Whether :meth:`predict` keywords ask for stage terms (obstacles, joint limits or other terms)."""
        return bool(predict_kw.get("obstacles") or predict_kw.get("joint_limits") or predict_kw.get("terms"))

    def takes_warm_start(self, solver: str | None = None, formulation: str | None = None, terms: bool = False) -> bool:
        """Whether a solve with ``solver`` (default: the predictor's, for stage ``terms`` or not) and
        ``formulation`` starts from a ``warm_start`` δ: the single-shooting ones do."""
        solver = solver or (DEFAULT_OBSTACLE_SOLVER if terms else DEFAULT_SOLVER)
        return (formulation or formulation_for(solver)) == "single"

    def _warm_start(self, task: _Task, warm_start: np.ndarray | None) -> np.ndarray | None:
        """The solver's start from a δ [T, D] (normalised units), whitened in the task's metric."""
        if warm_start is None:
            return None
        warm_start = np.asarray(warm_start, dtype=float)
        steps, d = task.spec.horizon, self.ck.layout.dim
        if task.spec.formulation != "single" or warm_start.shape != (steps, d) or not np.all(np.isfinite(warm_start)):
            raise ValueError(f"warm_start must be a finite δ of shape ({steps}, {d}) for a "
                             f"single-shooting solver, got {warm_start.shape} with {task.spec.formulation!r}")
        return self.metric(task.spec.metric, task.spec.ramp).whiten(warm_start).ravel()

    def _term_reports(self, task: _Task, pred: Prediction, ctx: WindowContext | None) -> dict:
        """What the JSON says of each term beyond the goal, under its name (e.g. obstacle clearances); a term the
        last observed pose already breaks adds a warning to ``pred`` (logged once per warning block)."""
        if not task.terms:
            return {}
        for t in task.terms:
            why = t.start_warning(ctx)
            if why is not None:
                pred.extra["warnings"] = [*pred.extra.get("warnings", []), why]
                log_once(f"{t.name} at the start", why)
        return {t.name: t.report(ctx, pred.states, pred.gru_states) for t in task.terms}

    def joint_limits(self, skeleton: Skeleton) -> JointLimits:
        """The joint limits of ``skeleton``: its ASF limits lines (1-/2-DOF bones), else the checkpoint's
        training range per DOF (:class:`~trajopt_nlp.terms.JointLimits`)."""
        key = id(skeleton)
        if key not in self._limits:  # the skeleton is kept with its limits, so its id stays its own
            self._limits[key] = (skeleton, JointLimits.of(skeleton, self.ck.stats))
        return self._limits[key][1]

    def predict_batch(self, observed: list[Motion | np.ndarray] | np.ndarray, goals: np.ndarray, hand: str = "right",
                      frame: str | None = None, lam: float = DEFAULT_LAMBDA, horizon_s: float = 1.0,
                      skeleton: Skeleton | None = None, tol: float = DEFAULT_TOL, goal_tol: float = GOAL_TOL,
                      metric: str | None = None, ramp: float | None = None, stop: str = DEFAULT_STOP,
                      max_iter: int = 100, obstacles: list[Obstacle] | tuple[Obstacle, ...] | None = (),
                      margin: float = DEFAULT_MARGIN, joint_limits: bool = False,
                      terms: list[TermRequest] | tuple[TermRequest, ...] = (), fps: float | None = None
                      ) -> list[Prediction]:
        """Goal-conditioned predictions of B windows (or of one window for B goals) in one call.

        ``observed``: B windows ([B, t, D] states on ``skeleton``, or a list of states / Motions of one
        skeleton), or one window (a Motion or [t, D] states) for B goals; ``goals`` [B, 3] (world frame).
        ``fps``: the rate of bare states (default: the model's), as in :meth:`predict`.
        The encoder and the unconditioned decoder run on the
        whole batch (matrix–matrix products). The solves: with the compiled kernel, each window by the
        default solver (measured faster than a batched iteration, see the comment below); without it, the
        default solver's algorithm on the whole batch in torch (:meth:`TorchGaussNewton.solve_batch`).
        Each window keeps its own iterations and stopping test, and gets the same statuses and checks as
        :meth:`predict`. Penalty problem only. With stage terms (``obstacles``, ``joint_limits``, ``terms``, the
        same for every window, world frame) each window is one :meth:`predict` call with them, and one window for
        B goals one :meth:`predict_goals` call (their Newton solves take a second or more, so no batched solve);
        ``max_iter`` then does not apply.
        """
        from trajopt_nlp.torch_baseline import TorchGaussNewton

        t_start = time.perf_counter()
        if isinstance(observed, Motion) or (isinstance(observed, np.ndarray) and observed.ndim == 2):
            observed = [observed]  # one window
        if obstacles or joint_limits or terms:
            _one_skeleton([o.skeleton if isinstance(o, Motion) else skeleton for o in observed])
            goals = np.asarray(goals, dtype=float)
            one = len(observed) == 1 and goals.ndim == 2  # one window for B goals: encoded once
            if goals.shape != ((len(goals) if one else len(observed)), 3):
                raise ValueError(f"goals must be [{len(observed)}, 3] (one per window), or [B, 3] for one window, "
                                 f"got {goals.shape}")
            kw = dict(hand=hand, frame=frame, lam=lam, horizon_s=horizon_s, skeleton=skeleton, tol=tol,
                      goal_tol=goal_tol, metric=metric, ramp=ramp, stop=stop, obstacles=obstacles, margin=margin,
                      joint_limits=joint_limits, terms=terms, fps=fps)
            if one:
                return self.predict_goals(observed[0], goals, **kw)
            return [self.predict(o, goal=g, **kw) for o, g in zip(observed, goals, strict=True)]
        wins = self._windows(list(observed), skeleton, horizon_s, fps)
        goals = np.asarray(goals, dtype=float)
        if len(wins) == 1 and goals.ndim == 2 and goals.shape[1:] == (3,):
            wins = wins * len(goals)  # one window for B goals
        if goals.shape != (len(wins), 3):
            raise ValueError(f"goals must be [{len(wins)}, 3] (one per window), or [B, 3] for one window, "
                             f"got {goals.shape}")
        _one_skeleton([w.skeleton for w in wins])
        checked = [self._goal_and_frame(g, hand, frame, wins[0].skeleton, lam, "torch-gauss-newton", stop)
                   for g in goals]
        frame = checked[0][1]
        spec = ProblemSpec(wins[0].steps, frame, "single", "penalty", metric or self.default_metric,
                           DEFAULT_RAMP if ramp is None else float(ramp),
                           precision=self._precision(DEFAULT_SOLVER, stop, "single", "penalty", False))
        key = ("batch", id(wins[0].skeleton), spec, tol, stop, max_iter)
        nlp = self.problem(wins[0].skeleton, spec)
        # with the compiled kernel, each window by the default solver: its iterate is cheap (the fused step), and a
        # batched C rollout of 2-16 windows, measured, cost as much per window (a window's Jacobian sweep has three
        # seed columns already) and needed more iterates (no last-step trial; docs/experiments.md, "A batched
        # evaluation"); without it, the default solver's algorithm batched in torch (matrix-matrix)
        sequential = self.decoder.fused
        with self._build:
            if key not in self._solvers:
                self._solvers[key] = (make_solver(nlp, DEFAULT_SOLVER, tol, stop=stop, max_iter=max_iter)
                                      if sequential else
                                      TorchGaussNewton(self.model, wins[0].skeleton, frame, spec.horizon, tol,
                                                       max_iter, self.metric(spec.metric, spec.ramp), stop,
                                                       BATCH_ANDERSON))
        plaus = [self._plausible_goal(w, g, frame, horizon_s) for w, (g, _) in zip(wins, checked, strict=True)]
        goals_c = np.stack([w.base.point_to_canonical(t) for w, (t, _) in zip(wins, plaus, strict=True)])
        params = np.stack([GoalParameters(w.h0, w.x0, w.offset, g, lam).vector()
                           for w, g in zip(wins, goals_c, strict=True)])
        if sequential:
            results = [self._solvers[key].solve(q) for q in params]
        else:
            results = self._solvers[key].solve_batch(params, None, BATCH_MIN_ACTIVE)
        # torch: the last few windows are cheaper one at a time: finish them with the single-window solver
        finish = self.solver(wins[0].skeleton, spec, DEFAULT_SOLVER, tol, stop)
        for i, r in enumerate(results):
            if r.termination is Termination.UNFINISHED:
                w = wins[i]
                done = finish.solve(nlp.parameters(w.h0, w.x0, goals_c[i], lam, w.offset), r.w)
                done.iterations += r.iterations
                done.solver = f"{r.solver} + {DEFAULT_SOLVER}"
                results[i] = done
        per = (time.perf_counter() - t_start) / len(wins)
        return [self._as_given(w, self._prediction(w, r, g, frame, r.solver, horizon_s, goal_tol, per, c))
                for w, r, (g, _), (_, c) in zip(wins, results, checked, plaus, strict=True)]

    # -- the stages of a prediction ------------------------------------------------------------
    def _windows(self, observed: list, skeleton: Skeleton | None, horizon_s: float,
                 fps: float | None = None) -> list[_Window]:
        """Validate each observed window, map it to its canonical frame, run the encoder on all of them at
        once, and the GRU's own prediction (the exported decoder at δ = 0) of each."""
        if not np.isfinite(horizon_s):
            raise ValueError(f"horizon_s must be a number of seconds, got {horizon_s}")
        steps = int(round(horizon_s * self.fps))
        if steps < 1:
            raise ValueError(f"horizon_s={horizon_s} is shorter than one frame at {self.fps} Hz")
        if not observed:
            raise ValueError("no observed window")
        checked = [self._observed(o, skeleton, fps) for o in observed]
        if len({len(st) for st, _ in checked}) != 1:
            raise ValueError("the observed windows of a batch must have the same length")
        n_obs, n_model = len(checked[0][0]), self.model.cfg.observed_frames
        warns = []
        if abs(steps - horizon_s * self.fps) > 1e-6 * max(1.0, horizon_s * self.fps):
            warns.append(f"a horizon of {horizon_s:g} s is {horizon_s * self.fps:.2f} frames at the model's "
                         f"{self.fps:g} Hz: predicting {steps} ({steps / self.fps:.3f} s), the goal reached at the "
                         "last")
            log_once("rounded horizon", warns[-1])
        trained = self.model.cfg.predicted_frames
        if steps > LONG_HORIZON_FACTOR * trained:
            warns.append(f"a horizon of {steps / self.fps:.2f} s is more than {LONG_HORIZON_FACTOR:g} times the "
                         f"{trained / self.fps:.2f} s the model was trained to predict: the GRU's own motion drifts "
                         "further from a person's the longer it runs")
            log_once("long horizon", warns[-1])
        if n_obs < n_model:
            warns.append(f"only {n_obs} observed frames ({n_obs / self.fps:.2f} s) where the model was trained on "
                         f"{n_model} ({n_model / self.fps:.2f} s): the prediction may be poor; observe more")
            log_once("short window", warns[-1])
        # the joints' exp-maps as the GRU was trained on them: a joint continued through a half turn is taken to the
        # shorter representative of its last observed rotation (the same rotations; the prediction continues it)
        given = [st for st, _ in checked]
        states, shortened = shorter_rotvecs(np.stack(given), self.ck.layout, -1)
        if shortened:
            log.debug("rotation vectors longer than %.2f rad at the last observed frame taken to their shorter "
                      "representatives: %s", LONG_ROTVEC_RAD, ", ".join(shortened))
        checked = [(st, sk) for st, (_, sk) in zip(states, checked, strict=True)]
        bases = [BaseFrame.of_state(st[-1], self.model.cfg.canonical) for st, _ in checked]
        canon = np.stack([b.to_canonical(st) for b, (st, _) in zip(bases, checked, strict=True)])
        with torch.no_grad():
            h, x0_t, off_t, xp_t = self.model.prepare(torch.as_tensor(canon))
            h0 = decoder_carry(self.model, h, xp_t).numpy()
        # the GRU's own prediction (δ = 0) by the exported decoder: a fraction of torch's per-step cost for one window
        if steps not in self._gru:
            self._gru[steps] = BufferedFunction(self.decoder.first_order_rollout(steps))
        zero = np.zeros((self.model.cfg.state_dim, steps))
        out = []
        for i, ((st, sk), base) in enumerate(zip(checked, bases, strict=True)):
            (s_n,) = self._gru[steps](h0[i], x0_t[i].numpy(), zero)
            gru_c = self.decoder.denormalize(s_n, off_t[i].numpy()).T
            gru_w = base.to_world(np.concatenate([canon[i, -1:], gru_c]))[1:]
            out.append(_Window(st, sk, steps, base, canon[i], h0[i], x0_t[i].numpy(), off_t[i].numpy(), gru_w,
                               self.key_joint_positions(sk, gru_w), self.floor_height(sk, st),
                               {"warnings": warns} if warns else {},
                               given[i][-1] if shortened and not np.array_equal(st, given[i]) else None))
        return out

    def _as_given(self, win: _Window, pred: Prediction) -> Prediction:
        """``pred`` with its states' and the GRU's rotation vectors continuing the caller's window, where the window
        was read with shorter ones (:func:`~trajopt_nlp.canonical.shorter_rotvecs`): the same rotations, no 2π jump
        after the states the caller gave. Term reports are made before, on the states as solved."""
        if win.given_last is not None:
            pred.states = continue_states(self.ck.layout, win.given_last, pred.states)
            pred.gru_states = continue_states(self.ck.layout, win.given_last, pred.gru_states)
        return pred

    def _goal_and_frame(self, goal, hand: str, frame: str | None, skeleton: Skeleton, lam: float, solver: str,
                        stop: str) -> tuple[np.ndarray, str]:
        goal = np.asarray(goal, dtype=float).ravel()
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise ValueError(f"goal must be 3 finite numbers (x, y, z in metres), got {goal}")
        if not (np.isfinite(lam) and lam > 0):
            raise ValueError(f"lam must be a positive number, got {lam}")
        if frame is None:
            if hand not in HAND_FRAMES:
                raise ValueError(f"hand must be one of {sorted(HAND_FRAMES)}, got {hand!r}")
            frame = HAND_FRAMES[hand]
        km, _ = self.kinematics(skeleton)
        if not km.has_frame(frame):
            raise ValueError(f"frame {frame!r} does not exist on skeleton {skeleton.name!r}")
        if solver not in ALL_SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; choose one of {ALL_SOLVERS}")
        if stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
        return goal, frame

    def _prediction(self, win: _Window, res: SolveResult, goal: np.ndarray, frame: str, solver: str,
                    horizon_s: float, goal_tol: float, predict_s: float, check: dict) -> Prediction:
        """The world-frame prediction of a solve, with the one status rule and the plausibility check
        (``check`` of :meth:`_plausible_goal`)."""
        skeleton = win.skeleton
        states_w = win.base.to_world(np.concatenate([win.canon[-1:], res.states]))[1:]
        kj = self.key_joint_positions(skeleton, states_w)
        err = float(np.linalg.norm(kj[frame][-1] - goal)) if frame in kj else res.goal_error
        status = res.status_at(err, goal_tol)
        msg = res.message
        if status == "goal_not_reached":
            msg = f"best effort: the hand ends {err:.3f} m from the goal (tolerance {goal_tol} m); " + msg
        if res.min_clearance is not None and res.min_clearance < -CLEARANCE_TOL:
            msg = (f"a stage term is violated by {-res.min_clearance:.3g} in its scaled unit (m of an obstacle "
                   "margin or of the floor, rad of a joint limit, the upright term's scaled cosine); " + msg)
        if "solved_goal" in check:
            # reaching it needs an implausible motion even if the optimiser "solves" it (hard constraint)
            status = "goal_unreachable"
            lo, hi = check.get("plausible_heights_m", (-np.inf, np.inf))
            why = []
            if not lo <= goal[2] <= hi:
                why.append(f"the goal's height {goal[2]:.2f} m is outside the plausible {lo:.2f} to {hi:.2f} m "
                           f"(from {GOAL_BELOW_FLOOR_M} m below the floor, the lowest ankle observed or predicted by "
                           f"the GRU, to a standing reach plus a "
                           f"{MAX_JUMP_M} m jump)")
            if check["distance_m"] > check["plausible_m"]:
                why.append(f"the goal is {check['distance_m']:.2f} m from the hand, more than a plausible "
                           f"{check['plausible_m']:.2f} m in {horizon_s:g} s (arm span + {MAX_BASE_SPEED} m/s of "
                           "walking)")
            msg = ("; ".join(why) + f"; best effort returned: solved for the nearest plausible point, "
                   f"{np.round(check['solved_goal'], 3).tolist()}; the hand ends {err:.3f} m from the goal; "
                   f"solver: {res.status}, {res.message}")
        extra = {"predict_s": predict_s, "goal_check": check, **win.extra, **res.extra}
        sink = self._below_floor(check, kj)
        if sink is not None:
            extra["warnings"] = [*extra.get("warnings", []), sink]
            log_once("below the floor", sink)
        return Prediction(self.fps, states_w, win.gru_states, kj, win.gru_key_joints, goal, frame, res.delta, res.cost,
                          err, res.iterations, res.wall_time_s, status, solver, msg, extra)

    @staticmethod
    def _below_floor(check: dict, key_joints: dict[str, np.ndarray]) -> str | None:
        """A warning where the predicted ankles sink more than :data:`SINK_WARN_M` below the floor (the lowest
        ankle observed or predicted by the GRU alone, :meth:`floor_height`), else ``None``: the goal pulls the
        body, and nothing in the goal-only problem knows the floor (a stage term would, at a stage term's cost)."""
        floor = check.get("floor_m")
        ankles = [key_joints[f][:, 2].min() for f in ANKLE_FRAMES if f in key_joints]
        if floor is None or not ankles:
            return None
        sink = floor - float(min(ankles))
        if sink <= SINK_WARN_M:
            return None
        return (f"an ankle of the prediction goes {100 * sink:.0f} cm below the floor (the lowest ankle observed or "
                "predicted by the GRU alone): the goal pulls the body down; check the plot")
