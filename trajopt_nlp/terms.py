"""Stage terms of the goal-conditioned problem beyond the goal: obstacles, joint limits, an upright hand, the floor.

A stage term is an inequality ``c(s_k; θ) ≥ 0`` on the predicted state of every step k. It comes in two
parts, both in this module:

* its **structure**, a :class:`StageTerm` (frozen, part of the :class:`~trajopt_nlp.nlp.ProblemSpec`,
  so one built problem serves every prediction): how many numbers θ it takes and the CasADi function
  ``(s[D], θ) -> c``;
* the **request**, a :class:`TermRequest`, what the user asks for in the world frame: its structure,
  its numbers θ for one observed window (in that window's canonical frame), and what the JSON reports.

:class:`~trajopt_nlp.nlp.GoalNLP` stacks the terms of its spec into one stage function and turns it into

* hard constraints ``c ≥ 0`` (``ProblemSpec.inequality = "constraint"``: IPOPT, fatrop), or
* a penalty ``μ Σ min(c, 0)²`` in the cost (``"penalty"``: the Newton and gradient solvers),

and the predictor takes any list of requests (``Predictor.predict(terms=...)``). So a new kind of
term is a :class:`StageTerm` and a :class:`TermRequest` here, with its tests; the problem, the
solvers and the predictor read it through these two classes (:class:`Upright` was added that way).

Obstacles
---------
Spheres, axis-aligned boxes, vertical cylinders and capsules, given in the **world** frame as on the CLI:

* ``sphere X Y Z R``; ``box X0 Y0 Z0 X1 Y1 Z1`` (opposite corners); ``cylinder X Y R Z0 Z1``;
  ``capsule X0 Y0 Z0 X1 Y1 Z1 R`` (the points within R of a segment).

Each shape is one :class:`Shape` subclass in :data:`SHAPES` (its numbers, checks, canonical
parameters, signed distances and wireframe); everything else reads the registry.

The problem lives in the canonical frame of the observed window (a yaw and a horizontal shift,
:class:`~trajopt_nlp.canonical.BaseFrame`), where an axis-aligned box is turned by the base's yaw:
so every obstacle is passed as :data:`OBSTACLE_PARAMS` numbers in that frame (:meth:`Obstacle.parameters`),
the box with its yaw. Its clearance is the exact signed distance (negative inside) minus the margin
(default :data:`DEFAULT_MARGIN`, 5 cm), of every body point: the key joints (and shoulders, hands and
head where the skeleton has them) and points along the bone segments between them
(:data:`SEGMENTS`), at most :data:`SEGMENT_SPACING` apart (from the segment's rest length). A
signed distance is 1-Lipschitz, so every point of a segment is then at least margin − spacing / 2
(2.5 cm by default) from every obstacle, of any shape; the tests check the exact point–segment
distance to spheres.

The norms are smoothed (:data:`SMOOTH_EPS`, 1e-6 m) so that the derivatives exist everywhere (at a
box face and at a sphere's centre); this changes distances by less than 1e-6 m.

Joint limits
------------
``lower ≤ s_k[j] ≤ upper`` for the limited state entries j (:class:`JointLimits`): the skeleton's own
ASF ``limits`` lines where a bone has them and its state is those Euler angles (1- and 2-DOF bones),
else the training range of the DOF stored in the checkpoint (:mod:`trajopt_nlp.plausibility`, the
0.5–99.5 percentile) widened by :data:`LIMIT_SLACK` of its width on each side. A 3-DOF bone's state is
an exp-map, so its ASF Euler limits do not apply to it; a box on its rotation vector from the
training range does. Each prediction widens the box to contain the last observed state, so the start
is always feasible (another person's observed pose may lie outside the training actors' range).

An upright hand
---------------
The paper's "orientation of a held object": the direction of the hand's frame that points up at the
last observed frame (a cup held upright, a tray) stays within ``max_tilt_deg`` of the vertical at every
step, ``(R_k a) · e_z ≥ cos(max_tilt)`` with ``a = R_obsᵀ e_z`` (:class:`Upright`). It holds at the
start, and it is invariant to the canonical frame's yaw, so θ = (a, cos max_tilt).

The floor
---------
The goal alone knows no floor: a hand pulled down to the floor takes the pelvis with it, and the feet
sink (``benchmarks/results/floor_sink.md``). :class:`Floor` keeps every ankle at most ``slack_m`` below
the height the ankles stand at, ``z_ankle(s_k) − (h − slack) ≥ 0``: by default ``h`` is the lowest
ankle observed in the window (not the GRU's prediction, which the predictor's sinking-ankle warning also
takes: the GRU sinks by itself, and that would let its sink through). Like the joint limits, the bound is
lowered to contain the last observed pose, so the start is feasible whatever ``h`` a user gives. The
canonical frame keeps the world's z, so θ is that bound.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import casadi as ca
import numpy as np

from trajopt_nlp.kinematics.frames import ANKLE_FRAMES, KEY_FRAMES

if TYPE_CHECKING:
    from trajopt_nlp.canonical import BaseFrame
    from trajopt_nlp.kinematics import KinematicModel, SymbolicKinematics

#: Numbers per obstacle in the problem's parameters (canonical frame); each shape's own layout
#: (:meth:`Shape.parameters`), zero-padded.
OBSTACLE_PARAMS = 7
DEFAULT_MARGIN = 0.05  # m
#: Penalty weight μ (m⁻²) of ``μ Σ min(c, 0)²`` for the solvers that take inequalities as a penalty: with
#: the goal weight's size, a clearance violated by 1 mm costs as much as a goal missed by 1 mm.
DEFAULT_PENALTY_WEIGHT = 1e5
SMOOTH_EPS = 1e-6  # m
#: Bone segments kept outside obstacles, between semantic frames (those the skeleton has).
SEGMENTS: tuple[tuple[str, str], ...] = (
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("right_wrist", "right_hand"),
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"), ("left_wrist", "left_hand"),
    ("base", "right_knee"), ("right_knee", "right_ankle"), ("base", "left_knee"), ("left_knee", "left_ankle"),
    ("base", "head"),
    # across the chest: the clavicles run from the sternum to the shoulders (no semantic frame has the sternum)
    ("right_shoulder", "left_shoulder"),
)
#: Largest distance (m) between neighbouring body points along a segment (at the rest pose).
SEGMENT_SPACING = 0.05
#: Augmented-Lagrangian rounds of the Newton solver on stage inequalities (multiplier updates).
AL_ROUNDS = 12
#: The Newton solver's preconditioner takes the Jacobian rows of at most this many active inequalities
#: (GoalNLP.clearance_vjp computes that many vector-Jacobian products at once).
ACTIVE_ROWS = 16
INEQUALITY_FORMS = ("penalty", "constraint")
#: Training-range limits are widened by this fraction of the range on each side.
LIMIT_SLACK = 0.1
#: m (rad for joint limits): a stage inequality may be violated by this much (a penalty's O(1/μ) slack): the status
#: rule's tolerance, and where the last observed pose counts as breaking a term
CLEARANCE_TOL = 0.005
#: m/s: an obstacle whose margin the last observed pose is in so deep that getting clear in the first predicted
#: step takes more than this speed is warned about (on top of the motion itself, which a reach already peaks at
#: 1-2 m/s)
START_SPEED = 1.0
UNLIMITED_RAD = 100.0  # an ASF limit of -inf or inf: a bound no joint angle comes near (16 turns)
DEFAULT_MAX_TILT_DEG = 20.0
#: How far (m) an ankle may go below the floor's ankle height with the floor term: a foot rolls onto its toes or
#: heel; the ground truth of the train actors' reaches goes at most 1.1 cm below (benchmarks/results/floor_sink.md).
DEFAULT_FLOOR_SLACK = 0.02


# -- the two halves of a term ------------------------------------------------------------------------
class StageTerm(ABC):
    """The structure of one kind of stage inequality ``c(s_k; θ) ≥ 0``: a frozen dataclass (hashable,
    part of the :class:`~trajopt_nlp.nlp.ProblemSpec`) that knows how many numbers θ it takes and builds
    ``(s[D], θ) -> c[m]``. Its subclasses below; see the module docstring."""

    name: ClassVar[str]  # the key of its parameters, rows and JSON report

    @property
    def smooth(self) -> bool:
        """c has no edges: the Newton solver's active-row preconditioner helps (see :attr:`Shape.smooth`)."""
        return True

    @abstractmethod
    def parameter_size(self) -> int:
        """How many numbers θ the term takes."""

    @abstractmethod
    def function(self, kin: SymbolicKinematics) -> ca.Function:
        """``c(s[D], theta) -> c[m]`` (≥ 0 where the term holds), s in raw units, canonical frame."""


@dataclass(frozen=True)
class WindowContext:
    """What a request needs of one observed window to give its numbers: the window's canonical frame, its
    last observed state (world frame), the skeleton's kinematics (Pinocchio), the floor it shows (the
    lowest observed ankle, world z; ``None`` for a skeleton without ankle frames) and the model's fps."""

    base: BaseFrame | None  # None: the world frame is the problem's frame
    last_state: np.ndarray
    kinematics: KinematicModel
    floor: float | None = None
    fps: float | None = None  # the model's frame rate (the time of the first predicted step)


class TermRequest(ABC):
    """A stage term as the user asks for it (world frame): its :class:`StageTerm`, its numbers θ for one
    window, and what the prediction's JSON says of it (under the term's name)."""

    @property
    @abstractmethod
    def term(self) -> StageTerm:
        """The structure (the same for every window)."""

    @abstractmethod
    def values(self, ctx: WindowContext) -> np.ndarray:
        """θ [term.parameter_size()] for this window, in its canonical frame."""

    @abstractmethod
    def report(self, ctx: WindowContext, states: np.ndarray, gru_states: np.ndarray) -> dict:
        """The JSON's entry: how the prediction and the unconditioned GRU (world-frame states [T, D]) meet
        the term, measured independently of the solver's smoothed function (numpy / Pinocchio)."""

    @staticmethod
    @abstractmethod
    def summary(report: dict) -> str:
        """One line of a :meth:`report` for the CLI and the plot's title."""

    def start_warning(self, ctx: WindowContext) -> str | None:
        """Why the last observed pose already breaks this term (the prediction then has to jump out of it in
        its first step), or None; the prediction carries it as a warning."""
        return None

    def for_hand(self, frame: str, kinematics: KinematicModel) -> TermRequest:
        """This request for a prediction whose goal is reached by ``frame`` (a request that refers to
        "the reaching hand" fills it in; the others are unchanged)."""
        return self

    @property
    def name(self) -> str:
        return self.term.name


def _norm(v: ca.MX) -> ca.MX:
    return ca.sqrt(ca.sumsqr(v) + SMOOTH_EPS ** 2) - SMOOTH_EPS


def _box_like_distance(d) -> ca.MX | np.ndarray:
    """Signed distance from the per-axis excesses d (outside a face: d > 0) of a box-like shape."""
    if isinstance(d, np.ndarray):
        return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
    return _norm(ca.fmax(d, 0)) + ca.fmin(ca.mmax(d), 0)


def _ring(centre: np.ndarray, u: np.ndarray, v: np.ndarray, r: float, n: int) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n)
    return centre + r * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)


class Shape:
    """One obstacle shape, in one place: its CLI numbers and their checks, its parameters in the canonical
    frame, its exact signed distance (numpy, the oracle) and the smoothed symbolic one, and its wireframe.

    A new shape is a subclass here, registered in :data:`SHAPES`, with its tests; nothing else changes
    (the CLI, the problem, the solvers, the JSON and the plots read the registry).
    """

    kind: ClassVar[str]
    usage: ClassVar[str]  # the CLI numbers, e.g. "X Y Z R"
    note: ClassVar[str] = ""  # for the CLI's help
    #: the signed distance has no edges (outside the shape): the Newton solver's active-row preconditioner
    #: helps (measured: a sphere 57 iterations instead of 381; boxes and cylinders were slower with it)
    smooth: ClassVar[bool] = False

    @classmethod
    def size(cls) -> int:
        return len(cls.usage.split())

    @staticmethod
    def check(v: np.ndarray) -> str | None:
        """What is wrong with these numbers, or None."""
        return None

    @staticmethod
    def parameters(v: np.ndarray, point, yaw: float) -> np.ndarray:
        """The canonical parameters (at most :data:`OBSTACLE_PARAMS`); ``point`` maps a world point to the
        canonical frame, ``yaw`` is the world-to-canonical rotation about the vertical."""
        raise NotImplementedError

    @staticmethod
    def signed_distance(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Exact signed distance [N] (m, negative inside) of world points q [N, 3]."""
        raise NotImplementedError

    @staticmethod
    def signed_distance_sym(q: ca.MX, theta: ca.MX) -> ca.MX:
        """Signed distance of point ``q`` (3, canonical frame) for canonical parameters ``theta``."""
        raise NotImplementedError

    @staticmethod
    def outline(v: np.ndarray, n: int) -> list[np.ndarray]:
        """Wireframe polylines, each [P, 3] (world frame)."""
        raise NotImplementedError


class Sphere(Shape):
    kind, usage, smooth = "sphere", "X Y Z R", True

    @staticmethod
    def check(v: np.ndarray) -> str | None:
        return None if v[3] > 0 else f"sphere radius must be positive, got {v[3]}"

    @staticmethod
    def parameters(v: np.ndarray, point, yaw: float) -> np.ndarray:
        return np.concatenate([point(v[:3]), [v[3]]])

    @staticmethod
    def signed_distance(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        return np.linalg.norm(q - v[:3], axis=1) - v[3]

    @staticmethod
    def signed_distance_sym(q: ca.MX, theta: ca.MX) -> ca.MX:
        return _norm(q - theta[0:3]) - theta[3]

    @staticmethod
    def outline(v: np.ndarray, n: int) -> list[np.ndarray]:
        e = np.eye(3)
        rings = [_ring(v[:3], e[i], e[j], v[3], n) for i, j in ((0, 1), (0, 2), (1, 2))]
        return rings + [_ring(v[:3] + [0, 0, h * v[3]], e[0], e[1], np.sqrt(1 - h * h) * v[3], n) for h in (-0.6, 0.6)]


class Box(Shape):
    """Axis-aligned in the world; turned by the base's yaw in the canonical frame."""

    kind, usage, note = "box", "X0 Y0 Z0 X1 Y1 Z1", "axis-aligned corners"

    @staticmethod
    def check(v: np.ndarray) -> str | None:
        ok = all(v[i] < v[i + 3] for i in range(3))
        return None if ok else f"box corners must satisfy X0 < X1, Y0 < Y1, Z0 < Z1, got {[float(x) for x in v]}"

    @staticmethod
    def parameters(v: np.ndarray, point, yaw: float) -> np.ndarray:
        return np.concatenate([point(0.5 * (v[:3] + v[3:])), 0.5 * (v[3:] - v[:3]), [yaw]])

    @staticmethod
    def signed_distance(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        return _box_like_distance(np.abs(q - 0.5 * (v[:3] + v[3:])) - 0.5 * (v[3:] - v[:3]))

    @staticmethod
    def signed_distance_sym(q: ca.MX, theta: ca.MX) -> ca.MX:
        c, s = ca.cos(theta[6]), ca.sin(theta[6])
        rel = q - theta[0:3]
        local = ca.vertcat(c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2])  # Rz(-yaw) rel
        return _box_like_distance(ca.fabs(local) - theta[3:6])

    @staticmethod
    def outline(v: np.ndarray, n: int) -> list[np.ndarray]:
        lo, hi = v[:3], v[3:]
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
        return [np.linspace(corners[i], corners[j], n) for i, j in edges]


class Cylinder(Shape):
    """Vertical."""

    kind, usage, note = "cylinder", "X Y R Z0 Z1", "vertical"

    @staticmethod
    def check(v: np.ndarray) -> str | None:
        return None if v[2] > 0 and v[3] < v[4] else f"cylinder needs R > 0 and Z0 < Z1, got {[float(x) for x in v]}"

    @staticmethod
    def parameters(v: np.ndarray, point, yaw: float) -> np.ndarray:
        c = point(np.array([v[0], v[1], 0.0]))
        return np.array([c[0], c[1], v[2], v[3], v[4]])

    @staticmethod
    def signed_distance(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        return _box_like_distance(np.stack([np.linalg.norm(q[:, :2] - v[:2], axis=1) - v[2],
                                            np.abs(q[:, 2] - 0.5 * (v[3] + v[4])) - 0.5 * (v[4] - v[3])], axis=1))

    @staticmethod
    def signed_distance_sym(q: ca.MX, theta: ca.MX) -> ca.MX:
        return _box_like_distance(ca.vertcat(_norm(q[0:2] - theta[0:2]) - theta[2],
                                             ca.fabs(q[2] - 0.5 * (theta[3] + theta[4])) - 0.5 * (theta[4] - theta[3])))

    @staticmethod
    def outline(v: np.ndarray, n: int) -> list[np.ndarray]:
        x, y, r, za, zb = v
        e = np.eye(3)
        lines = [_ring(np.array([x, y, z]), e[0], e[1], r, n) for z in (za, zb)]
        rims = [np.array([x + r * np.cos(a), y + r * np.sin(a)]) for a in np.arange(4) * np.pi / 2]
        return lines + [np.linspace([*p, za], [*p, zb], n) for p in rims]


class Capsule(Shape):
    """The points within R of the segment between two points (a bar, a pipe, a table's edge, an arm):
    the shape a new term needs no more than this class for."""

    kind, usage, smooth, note = "capsule", "X0 Y0 Z0 X1 Y1 Z1 R", True, "within R of a segment"

    @staticmethod
    def check(v: np.ndarray) -> str | None:
        return None if v[6] > 0 else f"capsule radius must be positive, got {v[6]}"

    @staticmethod
    def parameters(v: np.ndarray, point, yaw: float) -> np.ndarray:
        return np.concatenate([point(v[:3]), point(v[3:6]), [v[6]]])

    @staticmethod
    def signed_distance(v: np.ndarray, q: np.ndarray) -> np.ndarray:
        a, ab = v[:3], v[3:6] - v[:3]
        t = np.clip((q - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        return np.linalg.norm(q - (a + t[:, None] * ab), axis=1) - v[6]

    @staticmethod
    def signed_distance_sym(q: ca.MX, theta: ca.MX) -> ca.MX:
        a, ab = theta[0:3], theta[3:6] - theta[0:3]
        t = ca.fmin(ca.fmax(ca.dot(q - a, ab) / (ca.sumsqr(ab) + SMOOTH_EPS ** 2), 0), 1)
        return _norm(q - a - t * ab) - theta[6]

    @staticmethod
    def outline(v: np.ndarray, n: int) -> list[np.ndarray]:
        a, b, r = v[:3], v[3:6], v[6]
        axis = b - a if np.linalg.norm(b - a) > 0 else np.array([0.0, 0.0, 1.0])
        axis = axis / np.linalg.norm(axis)
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(axis, u)
        lines = [_ring(c, u, w, r, n) for c in (a, b)]
        return lines + [np.linspace(a + r * d, b + r * d, n) for d in (u, -u, w, -w)]


#: Every obstacle shape, by the kind the CLI and the API name it with.
SHAPES: dict[str, type[Shape]] = {c.kind: c for c in (Sphere, Box, Cylinder, Capsule)}
#: Numbers per obstacle on the CLI (world frame).
OBSTACLE_KINDS: dict[str, int] = {k: c.size() for k, c in SHAPES.items()}


@dataclass(frozen=True)
class Obstacle:
    """One obstacle in the world frame, as given on the CLI (see the module docstring and :data:`SHAPES`)."""

    kind: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in SHAPES:
            raise ValueError(f"obstacle kind must be one of {sorted(SHAPES)}, got {self.kind!r}")
        v = tuple(float(x) for x in self.values)
        object.__setattr__(self, "values", v)
        n = self.shape.size()
        if len(v) != n or not all(np.isfinite(v)):
            raise ValueError(f"a {self.kind} takes {n} finite numbers ({self.usage()}), got {list(self.values)}")
        problem = self.shape.check(np.array(v))
        if problem:
            raise ValueError(problem)

    @property
    def shape(self) -> type[Shape]:
        return SHAPES[self.kind]

    def usage(self) -> str:
        return self.shape.usage

    def parameters(self, base=None) -> np.ndarray:
        """The :data:`OBSTACLE_PARAMS` numbers of this obstacle in the canonical frame of ``base``
        (a :class:`~trajopt_nlp.canonical.BaseFrame`; ``None``: the world frame), zero-padded."""

        def point(p: np.ndarray) -> np.ndarray:
            return p if base is None else base.point_to_canonical(p)

        theta = self.shape.parameters(np.array(self.values), point, 0.0 if base is None else -base.yaw)
        return np.concatenate([theta, np.zeros(OBSTACLE_PARAMS - len(theta))])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance [N] (m, negative inside) of world points [N, 3] (the numpy oracle)."""
        return self.shape.signed_distance(np.array(self.values), np.atleast_2d(np.asarray(points, dtype=float)))

    def outline(self, n: int = 24) -> np.ndarray:
        """Wireframe polylines [L, n, 3] (world frame) for the plots."""
        return np.stack(self.shape.outline(np.array(self.values), n))

    def segment_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Exact distance [N] from segments a[N, 3]–b[N, 3] to a sphere's surface (spheres only: the
        test oracle for the sampled segments)."""
        if self.kind != "sphere":
            raise ValueError("segment_distance is exact for spheres only")
        c, r = np.array(self.values[:3]), self.values[3]
        ab = b - a
        t = np.clip(np.einsum("ni,ni->n", c - a, ab) / np.maximum(np.einsum("ni,ni->n", ab, ab), 1e-300), 0, 1)
        return np.linalg.norm(a + t[:, None] * ab - c, axis=1) - r

    @classmethod
    def parse(cls, tokens: Sequence[str]) -> Obstacle:
        """From CLI tokens: a kind, then its numbers (``sphere 0.4 0.1 1.3 0.15``)."""
        if not tokens or tokens[0] not in SHAPES:
            raise ValueError(f"--obstacle takes a kind ({', '.join(SHAPES)}) and its numbers, got {tokens}")
        try:
            values = tuple(float(x) for x in tokens[1:])
        except ValueError:
            raise ValueError(f"--obstacle {tokens[0]}: numbers expected, got {list(tokens[1:])}") from None
        return cls(tokens[0], values)


def obstacle_help() -> str:
    """The CLI's description of the shapes, from the registry."""
    return ", ".join(f"'{k} {c.usage}'" + (f" ({c.note})" if c.note else "") for k, c in SHAPES.items())


def signed_distance_sym(kind: str, q: ca.MX, theta: ca.MX) -> ca.MX:
    """Signed distance of point ``q`` (3) to an obstacle of ``kind`` with canonical parameters ``theta``."""
    if kind not in SHAPES:
        raise ValueError(f"unknown obstacle kind {kind!r}")
    return SHAPES[kind].signed_distance_sym(q, theta)


@dataclass(frozen=True)
class BodyPoints:
    """The body points kept outside obstacles: frames, then points along segments between them."""

    frames: tuple[str, ...]
    segments: tuple[tuple[int, int, float], ...]  # (index of frame a, index of frame b, fraction)

    @classmethod
    def of(cls, kinematics, spacing: float = SEGMENT_SPACING) -> BodyPoints:
        """The points of a :class:`~trajopt_nlp.kinematics.KinematicModel`: its key frames, and each
        segment between two frames it has sampled at most ``spacing`` apart (rest-pose lengths)."""
        has = kinematics.has_frame
        names = [f for f in KEY_FRAMES if has(f)]
        for a, b in SEGMENTS:
            if has(a) and has(b):
                names += [f for f in (a, b) if f not in names]
        rest = kinematics.frame_positions(np.zeros(kinematics.dim), names)  # [F, 3]
        segs = []
        for a, b in SEGMENTS:
            if a in names and b in names:
                ia, ib = names.index(a), names.index(b)
                n = max(1, int(np.ceil(np.linalg.norm(rest[ib] - rest[ia]) / spacing)))
                segs += [(ia, ib, k / n) for k in range(1, n)]
        return cls(tuple(names), tuple(segs))

    @property
    def size(self) -> int:
        return len(self.frames) + len(self.segments)

    def points(self, frame_positions):
        """[3, size] from frame positions [3, F] (CasADi) or [..., F, 3] -> [..., size, 3] (numpy)."""
        if isinstance(frame_positions, np.ndarray):
            fp = frame_positions
            seg = [fp[..., a, :] + t * (fp[..., b, :] - fp[..., a, :]) for a, b, t in self.segments]
            return np.concatenate([fp, np.stack(seg, axis=-2)], axis=-2) if seg else fp
        fp = frame_positions
        seg = [fp[:, a] + t * (fp[:, b] - fp[:, a]) for a, b, t in self.segments]
        return ca.horzcat(fp, *seg)


def penalty(c: ca.MX, weight: ca.MX, multipliers: ca.MX | None = None) -> ca.MX:
    """The augmented-Lagrangian term of ``c ≥ 0`` (Powell–Hestenes–Rockafellar), ρ = 2 ``weight``:

        ψ = Σ [max(0, y − ρ c)² − y²] / (2ρ),

    which is ``weight Σ min(c, 0)²`` at multipliers y = 0 (the plain penalty), C¹ everywhere. With
    the update y ← max(0, y − ρ c) after each solve the iterates approach ``c ≥ 0`` exactly at a
    finite weight (:class:`~trajopt_nlp.solvers.NewtonKrylov`)."""
    if multipliers is None:
        return weight * ca.sumsqr(ca.fmin(c, 0))
    rho = 2 * weight
    return (ca.sumsqr(ca.fmax(0, multipliers - rho * c)) - ca.sumsqr(multipliers)) / (2 * rho)


@dataclass(frozen=True)
class JointLimits(TermRequest):
    """Bounds ``lower ≤ s[dofs] ≤ upper`` on joint state entries (rad; the base is never limited); as a
    request, widened per window to contain its last observed state (:meth:`around`)."""

    dofs: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray
    source: tuple[str, ...]  # per DOF: "asf", "training" or "asf+training" (see of())

    def __post_init__(self) -> None:
        object.__setattr__(self, "dofs", tuple(int(j) for j in self.dofs))  # hashable: part of the problem's key
        n = len(self.dofs)
        if not (np.shape(self.lower) == np.shape(self.upper) == (n,) and len(self.source) == n):
            raise ValueError("joint limits need one lower, upper and source per DOF")
        if np.any(np.asarray(self.upper) < np.asarray(self.lower)):
            raise ValueError("joint limits need lower <= upper")

    @classmethod
    def of(cls, skeleton, stats=None, slack: float = LIMIT_SLACK) -> JointLimits:
        """The limits of ``skeleton``'s joint DOFs: the training range of ``stats`` (a
        :class:`~trajopt_nlp.plausibility.PlausibilityStats`, widened by ``slack`` of its width), and
        on 1-/2-DOF bones the ASF limits; where both exist, their union. The union, because the ASF
        lines are not always what people do: HDM05's ``rwrist ry`` limit [−180°, 0°] is left in
        61–84 % of the train actors' frames, so the ASF box alone would forbid the data's own motion."""
        layout = skeleton.layout()
        bounds: dict[int, tuple[float, float, str]] = {}
        if stats is not None:
            for j, lo, hi in zip(stats.dofs, stats.lo, stats.hi, strict=True):
                if int(j) >= 6:  # joints, not the base
                    width = float(hi - lo)
                    bounds[int(j)] = (float(lo) - slack * width, float(hi) + slack * width, "training")
        for b in skeleton.bones:
            if b.dofs and len(b.dofs) < 3 and b.limits:
                start = layout.block(b.name).slice.start
                for i, dof in enumerate(b.dofs):
                    if dof in b.limits:  # an ASF side of -inf or inf (no limit there) stays far from any angle
                        lo, hi = (float(np.clip(v, -UNLIMITED_RAD, UNLIMITED_RAD)) for v in b.limits[dof])
                        if start + i in bounds:
                            tlo, thi, _ = bounds[start + i]
                            bounds[start + i] = (min(lo, tlo), max(hi, thi), "asf+training")
                        else:
                            bounds[start + i] = (lo, hi, "asf")
        if not bounds:
            raise ValueError(f"skeleton {skeleton.name!r} has no ASF limits and no training statistics were given")
        dofs = tuple(sorted(bounds))
        return cls(dofs, np.array([bounds[j][0] for j in dofs]), np.array([bounds[j][1] for j in dofs]),
                   tuple(bounds[j][2] for j in dofs))

    def around(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) widened to contain ``state`` [D] (the last observed state)."""
        v = np.asarray(state, dtype=float)[list(self.dofs)]
        return np.minimum(self.lower, v), np.maximum(self.upper, v)

    def violation(self, states: np.ndarray, lower: np.ndarray | None = None,
                  upper: np.ndarray | None = None) -> float:
        """The largest amount [rad or m] by which states [T, D] leave the limits (0 inside)."""
        lo = self.lower if lower is None else lower
        hi = self.upper if upper is None else upper
        v = np.asarray(states, dtype=float)[:, list(self.dofs)]
        return float(max(0.0, np.max(lo - v), np.max(v - hi)))

    @property
    def term(self) -> LimitTerm:
        return LimitTerm(self.dofs)

    def values(self, ctx: WindowContext) -> np.ndarray:
        return np.concatenate(self.around(ctx.last_state))

    @staticmethod
    def summary(report: dict) -> str:
        return (f"joint limits ({report['dofs']} DOF: {report['from_asf']} with ASF limits, {report['from_training']} "
                f"with a training range, their union where both): worst {report['max_violation']:.1e} rad beyond "
                f"(the GRU's {report['gru_max_violation']:.1e} rad)")

    def report(self, ctx: WindowContext, states: np.ndarray, gru_states: np.ndarray) -> dict:
        lo, hi = self.around(ctx.last_state)
        return {"max_violation": self.violation(states, lo, hi),
                "gru_max_violation": self.violation(gru_states, lo, hi), "dofs": len(self.dofs),
                "from_asf": sum("asf" in s for s in self.source),
                "from_training": sum("training" in s for s in self.source)}


@dataclass(frozen=True)
class LimitTerm(StageTerm):
    """Joint limits on the state entries ``dofs``: θ = (lower, upper), c = [s[dofs] − lower; upper − s[dofs]]."""

    name: ClassVar[str] = "joint_limits"
    dofs: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "dofs", tuple(int(j) for j in self.dofs))
        if not self.dofs or len(set(self.dofs)) != len(self.dofs) or min(self.dofs) < 0:
            raise ValueError(f"joint limits need distinct non-negative state indices, got {self.dofs}")

    def parameter_size(self) -> int:
        return 2 * len(self.dofs)

    def function(self, kin: SymbolicKinematics) -> ca.Function:
        if max(self.dofs) >= kin.dim:
            raise ValueError(f"limits must be state indices in [0, {kin.dim}), got {self.dofs}")
        s, theta = ca.MX.sym("s", kin.dim), ca.MX.sym("theta", self.parameter_size())
        n, v = len(self.dofs), s[list(self.dofs)]
        return ca.Function("joint_limits", [s, theta], [ca.vertcat(v - theta[:n], theta[n:] - v)], ["s", "theta"],
                           ["c"])


# -- obstacles -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObstacleTerm(StageTerm):
    """Every body point (:class:`BodyPoints`) keeps the margin from each obstacle of these kinds:
    θ = (:data:`OBSTACLE_PARAMS` numbers per obstacle, the margin)."""

    name: ClassVar[str] = "obstacles"
    kinds: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinds", tuple(self.kinds))
        bad = [k for k in self.kinds if k not in SHAPES]
        if not self.kinds or bad:
            raise ValueError(f"obstacle kinds must be in {sorted(SHAPES)} (at least one), got {list(self.kinds)}")

    @property
    def smooth(self) -> bool:
        return all(SHAPES[k].smooth for k in self.kinds)

    def parameter_size(self) -> int:
        return OBSTACLE_PARAMS * len(self.kinds) + 1

    def function(self, kin: SymbolicKinematics) -> ca.Function:
        """Signed distance minus the margin of every body point to every obstacle, obstacle-major."""
        body = BodyPoints.of(kin.kin)
        s, theta = ca.MX.sym("s", kin.dim), ca.MX.sym("theta", self.parameter_size())
        pts = body.points(kin.fk_function(body.frames)(s))
        rows = []
        for j, kind in enumerate(self.kinds):
            th = theta[j * OBSTACLE_PARAMS:(j + 1) * OBSTACLE_PARAMS]
            rows += [signed_distance_sym(kind, pts[:, i], th) - theta[-1] for i in range(body.size)]
        return ca.Function("obstacles", [s, theta], [ca.vertcat(*rows)], ["s", "theta"], ["c"])


@dataclass(frozen=True)
class Obstacles(TermRequest):
    """Obstacles (world frame) that every body point keeps ``margin`` (m) from at every step."""

    obstacles: tuple[Obstacle, ...]
    margin: float = DEFAULT_MARGIN

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if not self.obstacles or any(not isinstance(o, Obstacle) for o in self.obstacles):
            raise ValueError("obstacles must be one or more trajopt_nlp.terms.Obstacle objects")
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be a non-negative number of metres, got {self.margin}")

    @property
    def term(self) -> ObstacleTerm:
        return ObstacleTerm(tuple(o.kind for o in self.obstacles))

    def parameters(self, base: BaseFrame | None = None) -> np.ndarray:
        """θ in the canonical frame of ``base`` (None: the world frame)."""
        return np.concatenate([*(o.parameters(base) for o in self.obstacles), [float(self.margin)]])

    def values(self, ctx: WindowContext) -> np.ndarray:
        return self.parameters(ctx.base)

    def distances(self, ctx: WindowContext, states: np.ndarray) -> list[float]:
        """The smallest exact distance (m, not the solvers' smoothed one) of the body points (Pinocchio FK,
        world frame) of ``states`` [T, D] to each obstacle."""
        km = ctx.kinematics
        body = BodyPoints.of(km)
        pts = body.points(km.frame_positions(np.atleast_2d(states), list(body.frames))).reshape(-1, 3)
        return [float(o.signed_distance(pts).min()) for o in self.obstacles]

    def report(self, ctx: WindowContext, states: np.ndarray, gru_states: np.ndarray) -> dict:
        """The smallest distance of the body points to each obstacle (:meth:`distances`), of the prediction
        and of the GRU."""
        per = self.distances(ctx, states)
        return {"min_distance_m": min(per), "per_obstacle_min_distance_m": per, "margin_m": float(self.margin),
                "obstacles": [{"kind": o.kind, "values": list(o.values)} for o in self.obstacles],
                "body_points": BodyPoints.of(ctx.kinematics).size,
                "gru_min_distance_m": min(self.distances(ctx, gru_states))}

    def start_warning(self, ctx: WindowContext) -> str | None:
        """The last observed pose inside an obstacle, or inside its margin so far that getting clear of it in the
        first step (1 / fps) is faster than :data:`START_SPEED` (with no fps: any point inside the margin)."""
        per = self.distances(ctx, ctx.last_state)
        limit = CLEARANCE_TOL if ctx.fps is None else START_SPEED / ctx.fps
        inside = [k for k, d in enumerate(per) if self.margin - d > limit or d < -CLEARANCE_TOL]  # or in it
        if not inside:
            return None
        need = self.margin - min(per[k] for k in inside)
        speed = "" if ctx.fps is None else f" ({need * ctx.fps:.1f} m/s)"
        return ("the last observed pose is within the margin of obstacle(s) "
                + ", ".join(f"{k} ({self.obstacles[k].kind}, {100 * per[k]:.1f} cm)" for k in inside)
                + f": the prediction has to move {100 * need:.1f} cm in its first step{speed} to get "
                f"{100 * self.margin:g} cm clear (check the obstacle's place, or give a smaller margin)")

    @staticmethod
    def summary(report: dict) -> str:
        return (f"smallest obstacle distance {100 * report['min_distance_m']:.1f} cm (margin "
                f"{100 * report['margin_m']:g} cm; the GRU's {100 * report['gru_min_distance_m']:.1f} cm)")


# -- an upright hand -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class UprightTerm(StageTerm):
    """The direction a (frame ``frame``'s coordinates) stays within an angle φ of the vertical:
    θ = (a / sin φ, cot φ), c = (R_frame(s) θ[:3])_z − θ[3] = (cos tilt − cos φ) / sin φ, which near the
    boundary is φ − tilt in radians (so the solvers' and the status rule's tolerances read as angles)."""

    name: ClassVar[str] = "upright"
    frame: str

    def parameter_size(self) -> int:
        return 4

    def function(self, kin: SymbolicKinematics) -> ca.Function:
        if not kin.kin.has_frame(self.frame):
            raise ValueError(f"frame {self.frame!r} does not exist on skeleton {kin.kin.name!r}")
        s, theta = ca.MX.sym("s", kin.dim), ca.MX.sym("theta", 4)
        rot = kin.frame_function(self.frame)(s)[1]
        c = ca.mtimes(rot[2, :], theta[:3]) - theta[3]
        return ca.Function("upright", [s, theta], [c], ["s", "theta"], ["c"])


@dataclass(frozen=True)
class Upright(TermRequest):
    """Keep what ``frame`` (default: the palm of the hand that reaches for the goal, ``right_hand`` or
    ``left_hand``, else its wrist) holds upright: its direction that points up at the last observed frame
    stays within ``max_tilt_deg`` of the vertical at every step (module docstring)."""

    frame: str | None = None
    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_tilt_deg) and 0 < self.max_tilt_deg < 180):
            raise ValueError(f"max_tilt_deg must be in (0, 180) degrees, got {self.max_tilt_deg}")

    def for_hand(self, frame: str, kinematics: KinematicModel) -> Upright:
        """The reaching hand's palm (``right_hand`` for ``right_wrist``, the hand bone's frame), where the
        skeleton has it, else ``frame`` itself."""
        if self.frame is not None:
            return self
        palm = frame.replace("_wrist", "_hand")
        return Upright(palm if kinematics.has_frame(palm) else frame, self.max_tilt_deg)

    def _frame(self) -> str:
        if self.frame is None:
            raise ValueError("Upright() without a frame takes the reaching hand's: use it in Predictor.predict, "
                             "or give frame=")
        return self.frame

    @property
    def term(self) -> UprightTerm:
        return UprightTerm(self._frame())

    def axis(self, km: KinematicModel, state: np.ndarray) -> np.ndarray:
        """a: the world vertical in ``frame``'s coordinates at ``state`` [D]."""
        return km.frame_placements(state, [self._frame()])[0].rotation[2, :].copy()

    def values(self, ctx: WindowContext) -> np.ndarray:
        phi = np.radians(self.max_tilt_deg)
        return np.concatenate([self.axis(ctx.kinematics, ctx.last_state) / np.sin(phi), [np.cos(phi) / np.sin(phi)]])

    def tilts_deg(self, km: KinematicModel, states: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The angle (degrees) between R_k a and the vertical at each state [T, D] (Pinocchio FK)."""
        z = np.array([km.frame_placements(s, [self._frame()])[0].rotation[2, :] @ a for s in np.atleast_2d(states)])
        return np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))

    def report(self, ctx: WindowContext, states: np.ndarray, gru_states: np.ndarray) -> dict:
        a = self.axis(ctx.kinematics, ctx.last_state)
        return {"frame": self._frame(), "max_tilt_deg": float(self.tilts_deg(ctx.kinematics, states, a).max()),
                "gru_max_tilt_deg": float(self.tilts_deg(ctx.kinematics, gru_states, a).max()),
                "limit_deg": float(self.max_tilt_deg)}

    @staticmethod
    def summary(report: dict) -> str:
        return (f"{report['frame'].replace('_', ' ')} upright: tilts at most {report['max_tilt_deg']:.1f}° (limit "
                f"{report['limit_deg']:g}°; the GRU's {report['gru_max_tilt_deg']:.1f}°)")


# -- the floor ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FloorTerm(StageTerm):
    """The ankles stay above a height: c_f = z_f(s) − θ ≥ 0 for each of :data:`ANKLE_FRAMES` (metres; the
    canonical frame's z is the world's)."""

    name: ClassVar[str] = "floor"

    def parameter_size(self) -> int:
        return 1

    def function(self, kin: SymbolicKinematics) -> ca.Function:
        missing = [f for f in ANKLE_FRAMES if not kin.kin.has_frame(f)]
        if missing:
            raise ValueError(f"the floor term needs the frames {missing}, which skeleton {kin.kin.name!r} does not "
                             "have (a frame map names them)")
        s, theta = ca.MX.sym("s", kin.dim), ca.MX.sym("theta", 1)
        c = ca.vertcat(*[kin.frame_function(f)(s)[0][2] for f in ANKLE_FRAMES]) - theta
        return ca.Function("floor", [s, theta], [c], ["s", "theta"], ["c"])


@dataclass(frozen=True)
class Floor(TermRequest):
    """Keep the feet out of the floor: no ankle goes more than ``slack_m`` below ``ankle_height`` (world z, m:
    the height the ankles stand at on this floor) at any step. ``ankle_height=None`` (default): the lowest
    ankle observed in the window. The bound is lowered to the last observed pose's lowest ankle where that is
    below it (module docstring)."""

    ankle_height: float | None = None
    slack_m: float = DEFAULT_FLOOR_SLACK

    def __post_init__(self) -> None:
        if self.ankle_height is not None and not np.isfinite(self.ankle_height):
            raise ValueError(f"ankle_height must be a finite height in metres or None, got {self.ankle_height}")
        if not (np.isfinite(self.slack_m) and self.slack_m >= 0):
            raise ValueError(f"slack_m must be a non-negative number of metres, got {self.slack_m}")

    @property
    def term(self) -> FloorTerm:
        return FloorTerm()

    def level(self, ctx: WindowContext) -> float:
        """The ankles' floor height h (world z, m) for this window."""
        if self.ankle_height is not None:
            return float(self.ankle_height)
        if ctx.floor is None:
            raise ValueError("the floor term needs the skeleton's ankle frames (a frame map names them)")
        return float(ctx.floor)

    def bound(self, ctx: WindowContext) -> float:
        """θ: h − slack, or the last observed pose's lowest ankle where that is lower (a feasible start)."""
        return min(self.level(ctx) - self.slack_m, ctx.kinematics.lowest(ctx.last_state))

    def values(self, ctx: WindowContext) -> np.ndarray:
        return np.array([self.bound(ctx)])

    def start_warning(self, ctx: WindowContext) -> str | None:
        last = ctx.kinematics.lowest(ctx.last_state)
        if self.level(ctx) - self.slack_m <= last + CLEARANCE_TOL:
            return None
        return (f"the floor's ankle height {self.level(ctx):.3f} m is above the ankles' last observed height "
                f"{last:.3f} m: the bound is lowered to that height (check ankle_height)")

    def report(self, ctx: WindowContext, states: np.ndarray, gru_states: np.ndarray) -> dict:
        h = self.level(ctx)
        return {"ankle_height_m": h, "slack_m": float(self.slack_m), "bound_m": self.bound(ctx),
                "sink_m": h - ctx.kinematics.lowest(states), "gru_sink_m": h - ctx.kinematics.lowest(gru_states)}

    @staticmethod
    def summary(report: dict) -> str:
        def cm(v: float) -> str:
            return f"{100 * v:.1f} cm below" if v > 0 else f"{abs(100 * v):.1f} cm above"

        allowed = report["ankle_height_m"] - report["bound_m"]
        return (f"floor: the lowest ankle {cm(report['sink_m'])} the floor's ankle height (allowed "
                f"{100 * allowed:.1f} cm below; the GRU's {cm(report['gru_sink_m'])})")


#: Every kind of term's request, by the name it reports under (the CLI and the plots read its summaries here).
REQUESTS: dict[str, type[TermRequest]] = {ObstacleTerm.name: Obstacles, LimitTerm.name: JointLimits,
                                          UprightTerm.name: Upright, FloorTerm.name: Floor}


def term_summaries(extra: dict) -> list[str]:
    """The one-line summaries of the term reports in a prediction's ``extra`` (its JSON), in its order."""
    return [REQUESTS[k].summary(v) for k, v in extra.items() if k in REQUESTS and isinstance(v, dict)]
