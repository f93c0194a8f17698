"""Pinocchio kinematic models of a human, and the map from project states to Pinocchio configurations.

:class:`KinematicModel` wraps a ``pin.Model`` (built from a :class:`Skeleton` or loaded from a URDF)
with the project's state layout (see :mod:`trajopt_nlp.data.skeleton`), the per-joint state mapping
(:class:`JointMap`) and named frames. It is the numeric oracle side: FK and Jacobians here come
from ``pin.forwardKinematics`` / ``pin.computeFrameJacobian``; :mod:`.symbolic` rebuilds the same
chain in CasADi by walking this ``pin.Model``.

Skeleton models. Each bone's Pinocchio frame is its world-aligned rest frame rotated by the bone's
axis frame ``C`` (so the joint motion is the Acclaim ``M`` in that frame): joint placement rotation
``C_parent^T C_bone``, translation ``C_parent^T offset``. Then the bone's global rotation is
``W_bone C_bone^T`` with ``W_bone`` the Pinocchio joint rotation, matching
:func:`~trajopt_nlp.kinematics.skeleton_fk.skeleton_fk`. 3-DOF bones are spherical joints
(``<bone>_ball``), 1-/2-DOF bones chains of aligned revolute joints (``<bone>_r<axis>``, the one
nearest the parent is ``dofs[-1]`` since ``M = R(dofs[-1]) ... R(dofs[0])``), 0-DOF bones are folded
into their children's placements. Named frames (``OP_FRAME``), oriented like the bone's global
rotation (identity at rest): ``<bone>`` at its joint, ``<bone>_end`` at its tip, plus the semantic
frames of :mod:`.frames`. Where a bone is named like a semantic frame (HDM05 ``head``), the
semantic frame keeps the name and the bone frame is ``<bone>_joint``; use :meth:`bone_frame`.

URDF models get a free-flyer root (``root_joint``) and the state layout
``[base translation (3), base rotvec (3), one entry per 1-DOF joint]`` (``angles`` for revolute,
``prismatic`` for prismatic joints, each block named after its joint). URDF frames named like a
semantic frame are renamed ``<name>_link`` (example-robot-data's ``right_hand`` link sits at the
wrist, not at a hand tip), so a semantic name never means a different point.
"""

from __future__ import annotations

import importlib.metadata
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from trajopt_nlp.data.skeleton import BASE_BLOCKS, Skeleton, StateBlock, StateLayout
from trajopt_nlp.kinematics.frames import (
    ANKLE_FRAMES,
    HAND_FRAMES,
    KEY_FRAMES,
    ROOT_JOINT,
    SEMANTIC_NAMES,
    FrameResolution,
    MissingFrameError,
    resolve_frames,
    resolve_refs,
)

_REVOLUTE = {"JointModelRX": "x", "JointModelRY": "y", "JointModelRZ": "z", "JointModelRevoluteUnaligned": ""}
_PRISMATIC = {
    "JointModelPX": "x",
    "JointModelPY": "y",
    "JointModelPZ": "z",
    "JointModelPrismaticUnaligned": "",
}
_PIN_REVOLUTE = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}


@dataclass(frozen=True)
class JointMap:
    """Which state entries drive one Pinocchio joint.

    ``kind``: ``freeflyer`` (state = translation(3) + rotvec(3)), ``spherical`` (rotvec(3)),
    ``revolute`` (one angle) or ``prismatic`` (one length). ``state_idx`` lists the state indices in
    that order; ``idx_q``/``idx_v`` are Pinocchio's configuration / velocity offsets.
    """

    joint_id: int
    name: str
    kind: str
    state_idx: tuple[int, ...]
    idx_q: int
    idx_v: int


def example_robot_data_path(relpath: str) -> Path:
    """Absolute path of a file shipped by the ``example-robot-data`` wheel, by the end of its path.

    E.g. ``example_robot_data_path("human_description/robots/human.urdf")``.
    """
    files = importlib.metadata.files("example-robot-data") or []
    rel = relpath.strip("/")
    for f in files:
        if str(f).replace("\\", "/").endswith("/" + rel):
            return Path(f.locate()).resolve()
    raise FileNotFoundError(f"example-robot-data ships no file ending in {relpath!r}")


def so3_right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3) at rotation vector ``w``: ``exp(w + dw) ~ exp(w) exp(J_r(w) dw)``.

    Maps a rotation-vector rate to the body (local) angular velocity.
    """
    w = np.asarray(w, dtype=float)
    t2 = float(w @ w)
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if t2 < 1e-8:
        a = 0.5 - t2 / 24.0  # (1 - cos t) / t^2
        b = 1.0 / 6.0 - t2 / 120.0  # (t - sin t) / t^3
    else:
        t = np.sqrt(t2)
        a = (1.0 - np.cos(t)) / t2
        b = (t - np.sin(t)) / (t2 * t)
    return np.eye(3) - a * k + b * (k @ k)


def _rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    """Rotation vector to Pinocchio's quaternion order (x, y, z, w)."""
    return Rotation.from_rotvec(rv).as_quat()


class KinematicModel:
    """A ``pin.Model`` of a human plus its state layout, state -> configuration map and named frames."""

    def __init__(
        self,
        model: pin.Model,
        layout: StateLayout,
        joint_maps: tuple[JointMap, ...],
        name: str = "",
        skeleton: Skeleton | None = None,
        bone_frames: dict[str, str] | None = None,
        tip_frames: dict[str, str] | None = None,
        semantic: dict[str, tuple[str, str]] | None = None,
        frame_scheme: str = "",
        resolution: FrameResolution | None = None,
    ) -> None:
        self.model = model
        self.layout = layout
        self.joint_maps = joint_maps
        self.name = name
        self.skeleton = skeleton
        self._bone_frames = dict(bone_frames or {})
        self._tip_frames = dict(tip_frames or {})
        self.semantic = dict(semantic or {})  # semantic name -> its reference, e.g. ("bone", "rwrist")
        self.frame_scheme = frame_scheme  # the FRAME_SCHEMES entry the semantic frames come from
        self.resolution = resolution  # how the semantic frames were resolved (for error messages)
        self._per_thread = threading.local()  # one pin.Data per thread: Pinocchio writes the FK into it
        self._frame_ids: dict[str, int] = {}
        for i, f in enumerate(model.frames):
            self._frame_ids.setdefault(f.name, i)  # first frame of a name, like pin.getFrameId
        covered = sorted(i for jm in joint_maps for i in jm.state_idx)
        if covered != list(range(layout.dim)):
            raise ValueError(f"{name}: joint maps cover state indices {covered}, layout has {layout.dim}")
        # index arrays for the vectorised state -> q map: copied entries, and rotvec -> quaternion
        lin_s, lin_q, rot_s, rot_q = [], [], [], []
        for jm in joint_maps:
            if jm.kind in ("freeflyer", "spherical"):
                rv = jm.state_idx[3:] if jm.kind == "freeflyer" else jm.state_idx
                off = 3 if jm.kind == "freeflyer" else 0
                lin_s += list(jm.state_idx[:off])
                lin_q += list(range(jm.idx_q, jm.idx_q + off))
                rot_s.append(list(rv))
                rot_q.append(list(range(jm.idx_q + off, jm.idx_q + off + 4)))
            else:
                lin_s.append(jm.state_idx[0])
                lin_q.append(jm.idx_q)
        self._lin_s, self._lin_q = np.asarray(lin_s, dtype=int), np.asarray(lin_q, dtype=int)
        self._rot_s = np.asarray(rot_s, dtype=int).reshape(-1, 3)
        self._rot_q = np.asarray(rot_q, dtype=int).reshape(-1, 4)

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_skeleton(cls, skeleton: Skeleton) -> KinematicModel:
        """Build the Pinocchio model of a :class:`Skeleton` (see the module docstring)."""
        layout = skeleton.layout()
        model = pin.Model()
        model.name = skeleton.name
        root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), ROOT_JOINT)
        maps = [
            JointMap(root, ROOT_JOINT, "freeflyer", tuple(range(6)), model.idx_qs[root], model.idx_vs[root])
        ]
        # anchor[bone] = (pin joint carrying the bone frame, bone frame relative to that joint)
        anchor: dict[str | None, tuple[int, pin.SE3]] = {None: (root, pin.SE3.Identity())}
        axis: dict[str | None, np.ndarray] = {None: np.eye(3)}
        pending: list[tuple[str, str, int, pin.SE3]] = []
        for b in skeleton.bones:
            c = np.asarray(b.axis, dtype=float)
            c_par = axis[b.parent]
            j_par, x_par = anchor[b.parent]
            x = x_par * pin.SE3(c_par.T @ c, c_par.T @ np.asarray(b.offset, dtype=float))
            axis[b.name] = c
            if not b.dofs:
                anchor[b.name] = (j_par, x)
            elif len(b.dofs) == 3:
                blk = layout.block(b.name)
                j = model.addJoint(j_par, pin.JointModelSpherical(), x, f"{b.name}_ball")
                maps.append(
                    JointMap(
                        j,
                        f"{b.name}_ball",
                        "spherical",
                        tuple(range(blk.start, blk.start + 3)),
                        model.idx_qs[j],
                        model.idx_vs[j],
                    )
                )
                anchor[b.name] = (j, pin.SE3.Identity())
            else:
                blk = layout.block(b.name)
                j, place = j_par, x
                for k in reversed(range(len(b.dofs))):  # nearest the parent: dofs[-1]
                    jname = f"{b.name}_r{b.dofs[k]}"
                    j = model.addJoint(j, _PIN_REVOLUTE[b.dofs[k]](), place, jname)
                    maps.append(
                        JointMap(j, jname, "revolute", (blk.start + k,), model.idx_qs[j], model.idx_vs[j])
                    )
                    place = pin.SE3.Identity()
                anchor[b.name] = (j, pin.SE3.Identity())
            j_b, x_b = anchor[b.name]
            to_global = pin.SE3(c.T, np.zeros(3))  # frame rotation = bone's global rotation
            end = np.zeros(3) if b.end_offset is None else np.asarray(b.end_offset, dtype=float)
            pending.append(("bone", b.name, j_b, x_b * to_global))
            pending.append(("tip", b.name, j_b, x_b * pin.SE3(c.T, c.T @ end)))
        bone_frames: dict[str, str] = {}
        tip_frames: dict[str, str] = {}
        placed: dict[tuple[str, str], tuple[int, pin.SE3]] = {
            ("joint", ROOT_JOINT): (root, pin.SE3.Identity())
        }
        taken = {f.name for f in model.frames} | set(SEMANTIC_NAMES)  # "universe", and the semantic frames
        for kind, bone, j, x in pending:
            placed[(kind, bone)] = (j, x)
            fname = f"{bone}_end" if kind == "tip" else bone
            if fname in SEMANTIC_NAMES:  # the semantic frame keeps the name (HDM05 "head")
                fname = f"{fname}_joint" if kind == "bone" else f"{fname}_tip"
            base, n = fname, 1
            while fname in taken:  # a bone named like another's tip ("Spine_end"), or "universe": one frame a name
                n += 1
                fname = f"{base}_{n}"
            taken.add(fname)
            model.addFrame(pin.Frame(fname, j, x, pin.FrameType.OP_FRAME))
            (tip_frames if kind == "tip" else bone_frames)[bone] = fname
        res = resolve_frames(skeleton)
        semantic = _add_semantic_frames(model, placed, res)
        return cls(
            model, layout, tuple(maps), skeleton.name, skeleton, bone_frames, tip_frames, semantic, res.scheme, res
        )

    @classmethod
    def from_urdf(cls, path: str | Path, name: str | None = None) -> KinematicModel:
        """Load a URDF human on a free-flyer root; 1-DOF revolute/prismatic joints become state entries."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        if model.names[1] != ROOT_JOINT or model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ValueError(f"{path}: expected the free-flyer {ROOT_JOINT!r} as joint 1")
        blocks = list(BASE_BLOCKS)
        maps = [JointMap(1, ROOT_JOINT, "freeflyer", tuple(range(6)), model.idx_qs[1], model.idx_vs[1])]
        pos = 6
        for j in range(2, model.njoints):
            jn, short = model.names[j], model.joints[j].shortname()
            if short in _REVOLUTE:
                axis = _REVOLUTE[short]
                blocks.append(StateBlock(jn, "angles", pos, 1, (axis,) if axis else ()))
                kind = "revolute"
            elif short in _PRISMATIC:
                blocks.append(StateBlock(jn, "prismatic", pos, 1))
                kind = "prismatic"
            else:
                raise ValueError(
                    f"{path}: joint {jn!r} is a {short}; only 1-DOF revolute/prismatic joints "
                    "(besides the free-flyer root) are supported for URDF humans"
                )
            maps.append(JointMap(j, jn, kind, (pos,), model.idx_qs[j], model.idx_vs[j]))
            pos += 1
        for i, f in enumerate(model.frames):  # semantic names mean the same point on every model
            if f.name in SEMANTIC_NAMES:
                f.name += {pin.FrameType.BODY: "_link", pin.FrameType.JOINT: "_joint"}.get(f.type, "_frame")
                model.frames[i] = f
        placed = {("joint", model.names[j]): (j, pin.SE3.Identity()) for j in range(1, model.njoints)}
        res = resolve_refs(placed, names=list(model.names)[1:], model=f"URDF {path.name}")
        semantic = _add_semantic_frames(model, placed, res)
        return cls(
            model,
            StateLayout(tuple(blocks)),
            tuple(maps),
            name or path.stem,
            None,
            semantic=semantic,
            frame_scheme=res.scheme,
            resolution=res,
        )

    @classmethod
    def example_human(cls) -> KinematicModel:
        """The human of ``example-robot-data`` (``human_description/robots/human.urdf``; Y up, Z lateral)."""
        return cls.from_urdf(example_robot_data_path("human_description/robots/human.urdf"), "erd_human")

    # ----------------------------------------------------------------- names
    @property
    def dim(self) -> int:
        """State dimension D."""
        return self.layout.dim

    @property
    def frame_names(self) -> list[str]:
        return list(self._frame_ids)

    def has_frame(self, name: str) -> bool:
        return name in self._frame_ids

    def frame_id(self, name: str) -> int:
        try:
            return self._frame_ids[name]
        except KeyError:
            if name in SEMANTIC_NAMES and self.resolution is not None:
                raise MissingFrameError(self.resolution.missing_message(name)) from None
            raise KeyError(f"model {self.name!r} has no frame {name!r}") from None

    def bone_frame(self, bone: str) -> str:
        """Name of the frame at a skeleton bone's joint."""
        return self._bone_frames[bone]

    def tip_frame(self, bone: str) -> str:
        """Name of the frame at a skeleton bone's tip."""
        return self._tip_frames[bone]

    def key_frames(self) -> list[str]:
        """The :data:`KEY_FRAMES` this model has, hand (wrist) frames first."""
        order = [HAND_FRAMES["right"], HAND_FRAMES["left"]] + [
            f for f in KEY_FRAMES if f not in HAND_FRAMES.values()
        ]
        return [f for f in order if self.has_frame(f)]

    # ----------------------------------------------------------------- state <-> configuration
    def state_to_q(self, s: np.ndarray) -> np.ndarray:
        """Project state [D] to the Pinocchio configuration [nq] (rotation vectors -> quaternions)."""
        s = np.asarray(s, dtype=float)
        if s.shape != (self.dim,):
            raise ValueError(f"state must have shape ({self.dim},), got {s.shape}")
        return self.states_to_q(s)

    def states_to_q(self, states: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`state_to_q`: states [..., D] to configurations [..., nq]."""
        states = np.asarray(states, dtype=float)
        if states.shape[-1] != self.dim:
            raise ValueError(f"states must have last dimension {self.dim}, got {states.shape}")
        q = np.zeros(states.shape[:-1] + (self.model.nq,))
        q[..., self._lin_q] = states[..., self._lin_s]
        rv = states[..., self._rot_s]  # [..., K, 3]
        q[..., self._rot_q] = _rotvec_to_quat(rv.reshape(-1, 3)).reshape(rv.shape[:-1] + (4,))
        return q

    def velocity_map(self, s: np.ndarray) -> np.ndarray:
        """``T(s)`` [nv, D] with ``v = T(s) ds``: Pinocchio's velocity from a state rate.

        Free-flyer: local linear velocity ``R_base^T dt`` and local angular velocity
        ``J_r(r_base) dr``; spherical: ``J_r(r) dr``; 1-DOF joints: identity. So a state Jacobian is
        ``J_pin(q) @ T(s)``.
        """
        s = np.asarray(s, dtype=float)
        t = np.zeros((self.model.nv, self.dim))
        for jm in self.joint_maps:
            idx, v0 = list(jm.state_idx), jm.idx_v
            if jm.kind == "freeflyer":
                t[v0 : v0 + 3, idx[:3]] = Rotation.from_rotvec(s[idx[3:]]).as_matrix().T
                t[v0 + 3 : v0 + 6, idx[3:]] = so3_right_jacobian(s[idx[3:]])
            elif jm.kind == "spherical":
                t[v0 : v0 + 3, idx] = so3_right_jacobian(s[idx])
            else:
                t[v0, idx[0]] = 1.0
        return t

    # ----------------------------------------------------------------- numeric kinematics (oracle)
    def create_data(self) -> pin.Data:
        """A fresh ``pin.Data``."""
        return self.model.createData()

    @property
    def _data(self) -> pin.Data:
        """This thread's ``pin.Data`` for the methods below (threads sharing a model, e.g. through a shared
        :class:`~trajopt_nlp.predictor.Predictor`, would otherwise read each other's half-written FK)."""
        data = getattr(self._per_thread, "data", None)
        if data is None:
            data = self._per_thread.data = self.model.createData()
        return data

    def frame_placements(
        self, s: np.ndarray, frames: list[str] | tuple[str, ...], data: pin.Data | None = None
    ) -> list[pin.SE3]:
        """World placements of ``frames`` at state ``s`` [D], via pin.forwardKinematics."""
        data = self._data if data is None else data
        pin.forwardKinematics(self.model, data, self.state_to_q(s))
        pin.updateFramePlacements(self.model, data)
        return [data.oMf[self.frame_id(f)].copy() for f in frames]

    def frame_positions(self, states: np.ndarray, frames: list[str] | tuple[str, ...]) -> np.ndarray:
        """World positions of ``frames``: [F, 3] for a state [D], [N, F, 3] for states [N, D]."""
        states = np.asarray(states, dtype=float)
        single = states.ndim == 1
        batch = np.atleast_2d(states)
        ids = [self.frame_id(f) for f in frames]
        out = np.empty((batch.shape[0], len(ids), 3))
        for n, q in enumerate(self.states_to_q(batch)):
            pin.forwardKinematics(self.model, self._data, q)
            for k, i in enumerate(ids):
                out[n, k] = pin.updateFramePlacement(self.model, self._data, i).translation
        return out[0] if single else out

    def lowest(self, states: np.ndarray, frames: tuple[str, ...] = ANKLE_FRAMES) -> float:
        """The lowest world height (z, m) of ``frames`` (default: the ankles) over a state [D] or states [N, D]:
        the floor a motion shows."""
        return float(self.frame_positions(np.atleast_2d(states), list(frames))[..., 2].min())

    def frame_jacobian(self, s: np.ndarray, frame: str) -> np.ndarray:
        """d(world position of ``frame``)/d(state) [3, D]: pin's LOCAL_WORLD_ALIGNED Jacobian @ T(s)."""
        jac = pin.computeFrameJacobian(
            self.model,
            self._data,
            self.state_to_q(s),
            self.frame_id(frame),
            pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
        )
        return jac[:3] @ self.velocity_map(s)

    def random_state(self, rng: np.random.Generator, angle: float = 1.0, length: float = 0.3) -> np.ndarray:
        """A random state: angular entries U(-angle, angle), translations and lengths U(-length, length)."""
        s = np.empty(self.dim)
        for b in self.layout.blocks:
            scale = angle if b.is_angular else length
            s[b.slice] = rng.uniform(-scale, scale, b.size)
        return s

    def __repr__(self) -> str:
        return (
            f"KinematicModel({self.name!r}, nq={self.model.nq}, nv={self.model.nv}, state dim={self.dim}, "
            f"semantic frames from {self.frame_scheme!r})"
        )


def _add_semantic_frames(
    model: pin.Model,
    placed: dict[tuple[str, str], tuple[int, pin.SE3]],
    resolution: FrameResolution,
) -> dict[str, tuple[str, str]]:
    """Add an ``OP_FRAME`` per resolved semantic frame (see :mod:`.frames`); returns {name: ref}."""
    out: dict[str, tuple[str, str]] = {}
    for sem, ref in resolution.frames.items():
        j, x = placed[ref]
        model.addFrame(pin.Frame(sem, j, x, pin.FrameType.OP_FRAME))
        out[sem] = ref
    return out


# ------------------------------------------------------------------------- the reporting FK
#: Pinocchio models of the skeletons seen last (by object), newest last
_MODELS: OrderedDict[int, tuple[Skeleton, KinematicModel]] = OrderedDict()
_MODELS_KEPT = 64


def kinematic_model(skeleton: Skeleton) -> KinematicModel:
    """The Pinocchio model of ``skeleton`` (built once per skeleton object, the last 64 kept)."""
    hit = _MODELS.get(id(skeleton))
    if hit is None or hit[0] is not skeleton:
        hit = (skeleton, KinematicModel.from_skeleton(skeleton))
        _MODELS[id(skeleton)] = hit
        while len(_MODELS) > _MODELS_KEPT:
            _MODELS.popitem(last=False)
    _MODELS.move_to_end(id(skeleton))
    return hit[1]


def world_positions(skeleton: Skeleton, states: np.ndarray, frames: list[str] | tuple[str, ...]) -> np.ndarray:
    """World positions [N, F, 3] of named frames (semantic ones such as ``right_wrist``, or the model's own)
    at states [N, D]: the one FK the library reports, evaluates and draws with (Pinocchio). A missing
    semantic frame raises :class:`~trajopt_nlp.kinematics.frames.MissingFrameError`."""
    return kinematic_model(skeleton).frame_positions(np.atleast_2d(np.asarray(states, dtype=float)), frames)


def bone_positions(skeleton: Skeleton, states: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """World positions of each bone's joint and tip, ``(joints, tips)``, each ``{bone: [N, 3]}``, plus
    ``joints['base']``; by :func:`world_positions` (bones without an end offset have tip = joint)."""
    km = kinematic_model(skeleton)
    states = np.atleast_2d(np.asarray(states, dtype=float))
    names = [b.name for b in skeleton.bones]
    pos = world_positions(skeleton, states, [km.bone_frame(n) for n in names] + [km.tip_frame(n) for n in names])
    joints = {"base": states[:, 0:3].copy(), **{n: pos[:, i] for i, n in enumerate(names)}}
    tips = {n: pos[:, len(names) + i] for i, n in enumerate(names)}
    return joints, tips
