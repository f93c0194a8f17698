"""Reader for humoro trajectory files: MoGaze's ``*_human_data.hdf5`` with its human URDF.

MoGaze (Kratzer et al., RA-L 2020) stores full-body motion as a humoro trajectory: an HDF5 file whose
dataset ``data`` [frames, k] holds joint values of the humoro human URDF (``human.urdf``, in humoro's
``humoro/data/``; MIT), one column per joint named in the attribute ``description``; the bone lengths
(the URDF's prismatic joints) are in the attributes ``keys_fixed`` / ``values_fixed``. MoGaze records
at 120 Hz, in metres and radians, Z up.

The URDF's body is a tree of segments, each a chain ``<segment>Trans{X,Y,Z}`` (prismatic: where the
segment's joint sits, from the parent's) then ``<segment>Rot{X,Y,Z}`` (revolute, about the segment's own
x, y, z axes in that order), with no rotation between joints; ``base`` is the root's. Each segment becomes
a :class:`~trajopt_nlp.data.skeleton.Bone` (joint at its rotations, rest frame the world's), its rotation
``Rx Ry Rz`` the extrinsic chain ``dofs = ("z", "y", "x")``; the base's translation and rotation become the
state's base. The motion is then :func:`~trajopt_nlp.data.motion.motion_from_euler`'s, like every
other reader's, and its forward kinematics is the URDF's (``tests/test_humoro.py`` checks it against
Pinocchio on the URDF itself). Semantic frames: ``rWrist``, ``lElbow``, ``rKnee``, ... name the joint they
start at, as SMPL's ``R_Wrist`` do (:mod:`trajopt_nlp.kinematics.frames`).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from trajopt_nlp.data.errors import MAX_ABS_VALUE, MotionFileError, check_file
from trajopt_nlp.data.motion import Motion, check_fps, motion_from_euler
from trajopt_nlp.data.skeleton import Bone, Skeleton
from trajopt_nlp.rotations import euler_to_matrix

log = logging.getLogger(__name__)

#: MoGaze's capture rate; humoro files carry none.
DEFAULT_FPS = 120.0
#: URDF file names looked for beside a trajectory file (and in the folders above it) when none is given.
URDF_NAMES = ("human.urdf",)
#: A prismatic (bone-length) joint given per frame may vary this much (m) before the file is refused: the
#: skeleton has one length per bone.
LENGTH_TOLERANCE_M = 0.01
_JOINT = re.compile(r"^(?P<segment>.+?)(?P<kind>Trans|Rot)(?P<axis>[XYZ])$")
_BASE = "base"
_WARNED_FPS: set[str] = set()


@dataclass(frozen=True)
class _Segment:
    name: str
    parent: str | None  # None: the URDF's root segment (the base)
    prismatic: tuple[tuple[str, int], ...]  # (joint, axis 0/1/2), in chain order
    revolute: tuple[tuple[str, int], ...]

    @property
    def dofs(self) -> tuple[str, ...]:
        """The rotations as an extrinsic Euler chain: R1 R2 R3 about x, y, z is ``("z", "y", "x")``."""
        return tuple("xyz"[a] for _, a in reversed(self.revolute))

    def angles(self, values, frames: int) -> np.ndarray:
        """[frames, len(dofs)] of the revolute joints, in :attr:`dofs` order (``values(joint)`` gives one)."""
        return np.stack([values(j) for j, _ in reversed(self.revolute)], axis=1) if self.revolute \
            else np.zeros((frames, 0))


def find_urdf(path: Path) -> Path | None:
    """The URDF a trajectory file is read with when none is given: :data:`URDF_NAMES` beside it, or in one of
    the two folders above it (a data set's ``mogaze/`` folder under a project)."""
    for folder in (path.parent, *list(path.parent.parents)[:2]):
        for name in URDF_NAMES:
            if (folder / name).is_file():
                return folder / name
    return None


def _segments(urdf: Path) -> list[_Segment]:
    """The URDF's segments in tree order (parents first), read with Pinocchio."""
    import pinocchio as pin

    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except (RuntimeError, ValueError) as e:
        raise MotionFileError(str(urdf), None, f"not a readable URDF: {e}") from None
    segs: dict[str, dict] = {}
    for j in range(1, model.njoints):
        name, kind = model.names[j], model.joints[j].shortname()
        m = _JOINT.match(name)
        if m is None or kind not in ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelRX", "JointModelRY",
                                     "JointModelRZ"):
            raise MotionFileError(str(urdf), None, f"joint {name!r} ({kind}) is not a humoro body joint: expected "
                                                   "<segment>Trans{X,Y,Z} prismatic or <segment>Rot{X,Y,Z} revolute "
                                                   "joints about the unit axes (humoro's human.urdf)")
        place = model.jointPlacements[j]
        if not (np.allclose(place.rotation, np.eye(3), atol=1e-9) and np.allclose(place.translation, 0, atol=1e-9)):
            raise MotionFileError(str(urdf), None, f"joint {name!r} has a non-zero origin: humoro's bodies place "
                                                   "every joint by its prismatic joints alone")
        seg, axis = m["segment"], "XYZ".index(m["axis"])
        parent_name = model.names[model.parents[j]] if model.parents[j] else None
        parent_seg = _JOINT.match(parent_name)["segment"] if parent_name else None
        if seg not in segs:
            segs[seg] = {"parent": parent_seg, "P": [], "R": []}
        elif parent_seg != seg:
            raise MotionFileError(str(urdf), None, f"segment {seg!r} is not one chain (joint {name!r} hangs from "
                                                   f"{parent_name!r})")
        if kind[-2] == "P":
            if segs[seg]["R"]:
                raise MotionFileError(str(urdf), None, f"segment {seg!r}: prismatic joint {name!r} after its "
                                                       "rotations (humoro chains translate, then rotate)")
            segs[seg]["P"].append((name, axis))
        else:
            segs[seg]["R"].append((name, axis))
    roots = [s for s, v in segs.items() if v["parent"] is None]
    if roots != [_BASE]:
        raise MotionFileError(str(urdf), None, f"the URDF's root segment must be {_BASE!r} (baseTrans*, baseRot*), "
                                               f"got {roots}")
    return [_Segment(s, v["parent"], tuple(v["P"]), tuple(v["R"])) for s, v in segs.items()]


def _attr_strings(value) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in np.atleast_1d(value)]


def read_trajectory(path: str | Path) -> tuple[np.ndarray, list[str], dict[str, float]]:
    """``(data [frames, k], description (k joint names), fixed {joint: value})`` of a humoro HDF5 file."""
    import h5py

    p = check_file(path, "humoro trajectory (HDF5)")
    try:
        with h5py.File(p, "r") as f:
            if "data" not in f or not isinstance(f["data"], h5py.Dataset):
                raise MotionFileError(str(p), None, f"no dataset 'data' (it has {sorted(f.keys())}): not a humoro "
                                                    "trajectory (MoGaze's motion is in *_human_data.hdf5; gaze, "
                                                    "objects and segmentations are other files)")
            dset = f["data"]
            if "description" not in dset.attrs:
                raise MotionFileError(str(p), None, "dataset 'data' has no 'description' (its joint names)")
            try:
                data = np.asarray(dset[()], dtype=float)
                desc = _attr_strings(dset.attrs["description"])
                keys = _attr_strings(dset.attrs["keys_fixed"]) if "keys_fixed" in dset.attrs else []
                vals = np.atleast_1d(np.asarray(dset.attrs["values_fixed"], dtype=float)) if keys else np.zeros(0)
            except (TypeError, ValueError, KeyError, UnicodeDecodeError) as e:
                raise MotionFileError(str(p), None, f"'data' or its attributes are not numbers and names: {e}") \
                    from None
    except OSError as e:
        raise MotionFileError(str(p), None, f"not a readable HDF5 file: {e}") from None
    if data.ndim != 2 or data.shape[1] != len(desc):
        raise MotionFileError(str(p), None, f"'data' is {data.shape} for {len(desc)} named columns")
    if len(keys) != len(vals):
        raise MotionFileError(str(p), None, f"{len(keys)} fixed joints for {len(vals)} values")
    if len(data) == 0:
        raise MotionFileError(str(p), None, "no frames")
    twice = sorted({n for n in desc if desc.count(n) > 1})
    if twice:
        raise MotionFileError(str(p), None, f"columns named twice in 'description': {twice}")
    twice = sorted({n for n in keys if keys.count(n) > 1})
    if twice:
        raise MotionFileError(str(p), None, f"fixed joints named twice in 'keys_fixed': {twice}")
    if not (np.all(np.isfinite(data)) and np.all(np.abs(data) < MAX_ABS_VALUE) and np.all(np.isfinite(vals))):
        raise MotionFileError(str(p), None, "NaN, inf or absurd values in the data")
    return data, desc, dict(zip(keys, vals.tolist(), strict=True))


def read_humoro(path: str | Path, urdf: str | Path | None = None, fps: float | None = None) -> Motion:
    """Read a humoro trajectory (MoGaze's ``*_human_data.hdf5``) on its human URDF into a :class:`Motion`.

    ``urdf``: the humoro human URDF (default: :func:`find_urdf`). ``fps``: the file's rate (default:
    :data:`DEFAULT_FPS`, MoGaze's, with a warning: the files carry none).
    """
    p = Path(path)
    data, desc, fixed = read_trajectory(p)
    urdf_path = Path(urdf) if urdf is not None else find_urdf(p)
    if urdf_path is None:
        raise FileNotFoundError(f"{p}: a humoro trajectory needs its human URDF (humoro's humoro/data/human.urdf, "
                                f"as MoGaze uses): put {URDF_NAMES[0]} beside the file, or pass --urdf (urdf=)")
    check_file(urdf_path, "URDF")
    if fps is None:
        if str(p.resolve()) not in _WARNED_FPS:  # once per file, not at every reload (training reads twice)
            _WARNED_FPS.add(str(p.resolve()))
            log.warning("%s: humoro files carry no frame rate: read at %g Hz (MoGaze's); pass --file-fps (fps=) for "
                        "another", p, DEFAULT_FPS)
        fps = DEFAULT_FPS
    fps = check_fps(fps)
    segments = _segments(urdf_path)
    column = {n: i for i, n in enumerate(desc)}
    joints = {j for s in segments for j, _ in (*s.prismatic, *s.revolute)}
    unknown = [n for n in desc if n not in joints]
    if unknown:
        log.warning("%s: %d columns name no joint of %s and are ignored: %s", p, len(unknown), urdf_path.name,
                    ", ".join(unknown[:8]) + (", ..." if len(unknown) > 8 else ""))

    def values(joint: str) -> np.ndarray:  # [frames]: a column, else its fixed value, else 0 (the URDF's rest)
        if joint in column:
            return data[:, column[joint]]
        return np.full(len(data), float(fixed.get(joint, 0.0)))

    def length(joint: str) -> float:  # one value per bone-length joint
        v = values(joint)
        if np.ptp(v) > LENGTH_TOLERANCE_M:
            raise MotionFileError(str(p), None, f"bone-length joint {joint!r} varies by {np.ptp(v):.3f} m over the "
                                                f"frames (more than {LENGTH_TOLERANCE_M} m): a skeleton has one length "
                                                "per bone")
        return float(np.mean(v))

    base = segments[0]
    translation = np.zeros((len(data), 3))
    for joint, axis in base.prismatic:
        translation[:, axis] += values(joint)
    base_rotation = euler_to_matrix(base.angles(values, len(data)), base.dofs)
    bones, euler = [], {}
    for s in segments[1:]:
        if s.prismatic and not any(j in column or j in fixed for j, _ in s.prismatic):
            raise MotionFileError(str(p), None, f"no bone length for segment {s.name!r}: none of "
                                                f"{[j for j, _ in s.prismatic]} is a column of 'data' or a fixed value "
                                                "(keys_fixed/values_fixed); the bone would have length 0")
        offset = np.zeros(3)
        for joint, axis in s.prismatic:
            offset[axis] += length(joint)
        bones.append(Bone(s.name, None if s.parent == _BASE else s.parent, offset, dofs=s.dofs))
        if s.revolute:
            euler[s.name] = s.angles(values, len(data))
    children: dict[str | None, list[Bone]] = {}
    for b in bones:
        children.setdefault(b.parent, []).append(b)
    # a bone's tip is its only child's joint (as BVH readers take it); leaves (head, toes, wrists) have none
    bones = [replace(b, end_offset=children[b.name][0].offset.copy()) if len(children.get(b.name, ())) == 1 else b
             for b in bones]
    skeleton = Skeleton(f"humoro_{p.stem}", tuple(bones), source=str(p))
    return motion_from_euler(skeleton, fps, translation, base_rotation, euler, source=str(p))

