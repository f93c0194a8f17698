"""Skeleton and state layout: the one home of how a human state vector is packed.

Conventions (the whole project uses them):

* World frame: Z up, metres. Y-up sources (ASF/AMC, BVH) are rotated +90° about X on load.
* A :class:`Bone` rotates about its joint, which sits at ``offset`` from the parent bone's joint
  (in the world-aligned rest frame). Its local rotation is ``C @ M @ C.T`` where ``C`` is the bone's
  ``axis`` frame and ``M`` the motion rotation expressed in that frame.
* State ``s`` = ``[base translation (3, m), base rotation vector (3, world frame), bones...]``.
  A bone with 3 DOF contributes an exponential map (rotation vector, 3 numbers) of ``M``.
  A bone with 1 or 2 DOF contributes its Euler angles (radians) about the axes it has, in
  ``Bone.dofs`` order, with ``M = R(dofs[-1]) @ ... @ R(dofs[0])`` (extrinsic, Acclaim order).
  So neither a state nor an additive δ can move a joint along a DOF the skeleton lacks.
  Bones with 0 DOF take no state entries.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BLOCK_KINDS = ("translation", "rotvec", "angles", "prismatic")
#: Largest elementwise difference of two bones' ``axis`` matrices that is still the same rest frame.
#: HDM05's five actors' ASF files agree to 1e-15 per bone; a file's print rounding (6 decimals of
#: degrees: 2e-8 rad) stays far below, another up axis or rest pose is of order 1.
AXIS_ATOL = 1e-6


@dataclass(frozen=True)
class StateBlock:
    """A contiguous slice of the state vector.

    ``kind`` is one of ``translation`` (metres), ``rotvec`` (exp-map, radians),
    ``angles`` (Euler angles, radians, about ``axes`` in order) or ``prismatic`` (metres).
    """

    name: str
    kind: str
    start: int
    size: int
    axes: tuple[str, ...] = ()

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)

    @property
    def is_angular(self) -> bool:
        return self.kind in ("rotvec", "angles")


@dataclass(frozen=True)
class StateLayout:
    """Ordered blocks of a state vector; packs and unpacks states of shape [..., dim]."""

    blocks: tuple[StateBlock, ...]

    def __post_init__(self) -> None:
        pos = 0
        names = set()
        for b in self.blocks:
            if b.kind not in BLOCK_KINDS:
                raise ValueError(f"unknown state block kind {b.kind!r} for {b.name!r}")
            if b.start != pos:
                raise ValueError(f"state block {b.name!r} starts at {b.start}, expected {pos}")
            if b.name in names:
                raise ValueError(f"duplicate state block {b.name!r}")
            names.add(b.name)
            pos += b.size

    @property
    def dim(self) -> int:
        return sum(b.size for b in self.blocks)

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.blocks]

    def block(self, name: str) -> StateBlock:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"no state block {name!r}; blocks are {self.names}")

    def angular_mask(self) -> np.ndarray:
        """Boolean [dim]: True where the entry is an angle (radians), for the 2π wrap-around loss."""
        mask = np.zeros(self.dim, dtype=bool)
        for b in self.blocks:
            if b.is_angular:
                mask[b.slice] = True
        return mask

    def entry_names(self) -> list[str]:
        """One readable name per state entry, e.g. ``rfoot.rz``."""
        out = []
        for b in self.blocks:
            if b.kind in ("translation", "rotvec"):
                out += [f"{b.name}.{c}" for c in "xyz"]
            else:
                out += [f"{b.name}.{a}" for a in b.axes] if b.axes else [f"{b.name}.{i}" for i in range(b.size)]
        return out

    def pack(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Blocks ``{name: [..., size]}`` to states [..., dim]; every block must be given."""
        missing = [n for n in self.names if n not in parts]
        extra = [n for n in parts if n not in self.names]
        if missing or extra:
            raise ValueError(f"pack: missing blocks {missing}, unknown blocks {extra}")
        arrays = [np.asarray(parts[b.name], dtype=float) for b in self.blocks]
        lead = arrays[0].shape[:-1]
        for b, a in zip(self.blocks, arrays, strict=True):
            if a.shape != lead + (b.size,):
                raise ValueError(f"pack: block {b.name!r} has shape {a.shape}, expected {lead + (b.size,)}")
        return np.concatenate(arrays, axis=-1)

    def unpack(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """States [..., dim] to blocks ``{name: [..., size]}`` (views)."""
        states = np.asarray(states)
        if states.shape[-1] != self.dim:
            raise ValueError(f"unpack: state dimension {states.shape[-1]}, layout has {self.dim}")
        return {b.name: states[..., b.slice] for b in self.blocks}

    def to_dict(self) -> dict:
        return {"blocks": [[b.name, b.kind, b.start, b.size, list(b.axes)] for b in self.blocks]}

    @classmethod
    def from_dict(cls, d: dict) -> StateLayout:
        return cls(tuple(StateBlock(n, k, s, z, tuple(a)) for n, k, s, z, a in d["blocks"]))


BASE_BLOCKS = (
    StateBlock("base.translation", "translation", 0, 3),
    StateBlock("base.rotation", "rotvec", 3, 3),
)
#: Names of the base in states and forward kinematics (``joints["base"]``); no bone may take one.
RESERVED_BONE_NAMES = frozenset({"base", *(b.name for b in BASE_BLOCKS)})


@dataclass(frozen=True)
class Bone:
    """One rotating segment. See the module docstring for the conventions."""

    name: str
    parent: str | None  # None: attached to the base (root)
    offset: np.ndarray  # (3,) joint position relative to the parent's joint, world rest frame, m
    axis: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3) bone axis frame C
    dofs: tuple[str, ...] = ()  # subset of 'x','y','z', extrinsic order
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # radians, per dof
    end_offset: np.ndarray | None = None  # (3,) tip relative to the joint, world rest frame, m

    def __post_init__(self) -> None:
        if any(d not in ("x", "y", "z") for d in self.dofs) or len(set(self.dofs)) != len(self.dofs):
            raise ValueError(f"bone {self.name!r}: bad dofs {self.dofs}")
        a = np.asarray(self.axis, dtype=float)
        if a.shape != (3, 3) or not np.allclose(a @ a.T, np.eye(3), atol=1e-6):
            raise ValueError(f"bone {self.name!r}: axis must be a 3x3 rotation matrix")

    @property
    def state_kind(self) -> str | None:
        n = len(self.dofs)
        return None if n == 0 else ("rotvec" if n == 3 else "angles")

    @property
    def length(self) -> float:
        return 0.0 if self.end_offset is None else float(np.linalg.norm(self.end_offset))


@dataclass(frozen=True)
class Skeleton:
    """A bone hierarchy on a free-flying base, in metres, Z up.

    ``bones`` is in topological order (parents before children). ``frame_map`` (optional): the
    user's semantic frames, ``{semantic name: ("bone" | "tip" | "joint", name)}`` (see
    :mod:`trajopt_nlp.kinematics.frames`, which resolves them); it travels with the skeleton into
    checkpoints.
    """

    name: str
    bones: tuple[Bone, ...]
    source: str = ""
    frame_map: dict[str, tuple[str, str]] | None = None

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for b in self.bones:
            if b.name in seen:
                raise ValueError(f"skeleton {self.name!r}: duplicate bone {b.name!r}")
            if b.name in RESERVED_BONE_NAMES:
                raise ValueError(f"skeleton {self.name!r}: {b.name!r} names the base, not a bone")
            if b.parent is not None and b.parent not in seen:
                raise ValueError(f"skeleton {self.name!r}: bone {b.name!r} comes before its parent {b.parent!r}")
            seen.add(b.name)

    def bone(self, name: str) -> Bone:
        for b in self.bones:
            if b.name == name:
                return b
        raise KeyError(f"skeleton {self.name!r} has no bone {name!r}")

    @property
    def bone_names(self) -> list[str]:
        return [b.name for b in self.bones]

    def layout(self) -> StateLayout:
        """The state layout of this skeleton (base blocks, then one block per moving bone)."""
        blocks = list(BASE_BLOCKS)
        pos = 6
        for b in self.bones:
            kind = b.state_kind
            if kind is None:
                continue
            blocks.append(StateBlock(b.name, kind, pos, len(b.dofs), b.dofs if kind == "angles" else ()))
            pos += len(b.dofs)
        return StateLayout(tuple(blocks))

    def rest_positions(self) -> dict[str, np.ndarray]:
        """World positions of every bone's joint at rest, base at the origin."""
        pos: dict[str, np.ndarray] = {}
        for b in self.bones:
            parent = np.zeros(3) if b.parent is None else pos[b.parent]
            pos[b.name] = parent + np.asarray(b.offset, dtype=float)
        return pos

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "source": self.source,
            "frame_map": None if self.frame_map is None else {k: list(v) for k, v in self.frame_map.items()},
            "bones": [
                {
                    "name": b.name,
                    "parent": b.parent,
                    "offset": np.asarray(b.offset, dtype=float).tolist(),
                    "axis": np.asarray(b.axis, dtype=float).tolist(),
                    "dofs": list(b.dofs),
                    "limits": {k: list(v) for k, v in b.limits.items()},
                    "end_offset": None if b.end_offset is None else np.asarray(b.end_offset, float).tolist(),
                }
                for b in self.bones
            ],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Skeleton:
        bones = tuple(
            Bone(
                name=b["name"],
                parent=b["parent"],
                offset=np.asarray(b["offset"], dtype=float),
                axis=np.asarray(b["axis"], dtype=float),
                dofs=tuple(b["dofs"]),
                limits={k: (float(v[0]), float(v[1])) for k, v in b["limits"].items()},
                end_offset=None if b["end_offset"] is None else np.asarray(b["end_offset"], dtype=float),
            )
            for b in d["bones"]
        )
        fm = d.get("frame_map")
        return cls(d["name"], bones, d.get("source", ""),
                   None if fm is None else {k: (str(v[0]), str(v[1])) for k, v in fm.items()})

    def topology_difference(self, other: Skeleton, limit: int = 6, axis_atol: float = AXIS_ATOL) -> str | None:
        """What makes ``other``'s topology differ from this one, or None when it is the same.

        The topology is what the state layout and a motion model depend on: the bone names and their
        order, each bone's parent, its DOF (:func:`same_dofs`: the order of a 3-DOF bone's Euler
        channels does not matter, its state is an exp-map; a 1- or 2-DOF bone's angles follow its
        order) and its rest frame ``axis`` (the frame a state's rotation is expressed in: the same
        state means another pose under another axis, e.g. a BVH file exported Z-up instead of Y-up),
        equal within ``axis_atol``. Bone offsets (lengths, another subject) may differ. The text names
        missing and extra bones (relative to this skeleton), then re-parented bones, bones with other
        DOF and bones with other rest frames, at most ``limit`` of each.
        """
        def names(xs: list[str]) -> str:
            return ", ".join(xs[:limit]) + (f" and {len(xs) - limit} more" if len(xs) > limit else "")

        theirs = {b.name: b for b in other.bones}
        mine = set(self.bone_names)
        parts = []
        missing = [n for n in self.bone_names if n not in theirs]
        extra = [n for n in other.bone_names if n not in mine]
        if missing:
            parts.append(f"missing bones: {names(missing)}")
        if extra:
            parts.append(f"extra bones: {names(extra)}")
        common = [b for b in self.bones if b.name in theirs]
        parent = [f"{b.name} (parent {theirs[b.name].parent}, expected {b.parent})" for b in common
                  if theirs[b.name].parent != b.parent]
        dofs = [f"{b.name} ({''.join(theirs[b.name].dofs) or 'none'}, expected {''.join(b.dofs) or 'none'})"
                for b in common if not same_dofs(theirs[b.name], b)]
        axes = [b.name for b in common if same_dofs(theirs[b.name], b) and b.dofs
                and not same_axis(theirs[b.name], b, axis_atol)]
        if parent:
            parts.append(f"other parents: {names(parent)}")
        if dofs:
            parts.append(f"other DOF: {names(dofs)}")
        if axes:
            parts.append(f"other rest frames (bone axis, the frame its rotation state is in): {names(axes)}; "
                         "the same state is another pose there: files exported with another up axis (Y-up vs "
                         "Z-up; check the up axis read, up= / --up) or from another rest pose? All clips of one "
                         "model must share the rest frames; re-export them alike")
        if not parts and self.bone_names != other.bone_names:
            parts.append("the same bones in another order")
        return "; ".join(parts) or None

    def same_structure(self, other: Skeleton, atol: float = 1e-6) -> bool:
        """True when both skeletons have the same bones, hierarchy, DOF (:func:`same_dofs`) and geometry."""
        if self.bone_names != other.bone_names:
            return False
        for a, b in zip(self.bones, other.bones, strict=True):
            if a.parent != b.parent or not same_dofs(a, b):
                return False
            if not np.allclose(a.offset, b.offset, atol=atol) or not same_axis(a, b, atol):
                return False
        return True

    def same_kinematics(self, other: Skeleton, atol: float = 1e-6) -> bool:
        """:meth:`same_structure`, and the same bone tips and frame map: every frame (joint, tip or
        semantic name) is at the same place for every state, so one kinematic model serves both."""
        def frames(sk: Skeleton) -> dict | None:  # a map read from JSON has lists where one built in code has tuples
            return None if sk.frame_map is None else {k: tuple(v) for k, v in sk.frame_map.items()}

        if not self.same_structure(other, atol) or frames(self) != frames(other):
            return False
        for a, b in zip(self.bones, other.bones, strict=True):
            if (a.end_offset is None) != (b.end_offset is None):
                return False
            if a.end_offset is not None and not np.allclose(a.end_offset, b.end_offset, atol=atol):
                return False
        return True



def same_dofs(a: Bone, b: Bone) -> bool:
    """Whether two bones give the same state block: a 3-DOF bone is an exp-map whatever the Euler order
    of its file's channels; 1- and 2-DOF bones' angles are in ``dofs`` order, so the order matters."""
    if len(a.dofs) == 3 and len(b.dofs) == 3:
        return True
    return a.dofs == b.dofs


def same_axis(a: Bone, b: Bone, atol: float = AXIS_ATOL) -> bool:
    """Whether two bones have the same rest frame ``axis`` (within ``atol``, elementwise)."""
    return bool(np.allclose(np.asarray(a.axis, dtype=float), np.asarray(b.axis, dtype=float), rtol=0, atol=atol))
