"""Biovision BVH reader and writer: hierarchy and motion <-> the project's :class:`Skeleton` / :class:`Motion`.

Conventions of the file format and how they are mapped (see :mod:`trajopt_nlp.data.skeleton`):

* A joint's ``CHANNELS ... Zrotation Xrotation Yrotation`` mean ``R = Rz @ Rx @ Ry`` (intrinsic, in
  listed order, any order and any subset), i.e. the extrinsic order ``('y', 'x', 'z')``:
  :attr:`Bone.dofs` is the reversed list. ``R`` maps the joint's rest frame (no pre-rotation) into
  its parent's, so every bone gets ``axis = A`` (the file-to-world axis map below) and the state
  holds ``M = R`` (exp-map for 3 channels, Euler angles for 1–2). Position channels may sit anywhere
  in the list; a joint translates, then rotates.
* Up axis: ``up="y"`` (the BVH default; ``A`` = +90° about X, :data:`Y_UP_TO_Z_UP`) or ``"z"``
  (``A`` = identity). ``up="auto"`` compares the rest pose's extents along Y and Z (X is the
  lateral axis in both conventions): a standing body is far taller than it is deep, so the axis at
  least :data:`UP_RATIO` times longer is up. When the rest pose cannot tell (a T-pose facing along
  X, or an all-zero rest pose) the first frame is measured the same way; if that cannot tell either,
  pass ``up``.
* Offsets are file units along the file's axes; they are rotated into the Z-up world and scaled to metres.
* The ``ROOT`` is the base: its position channels are *added* to its ``OFFSET`` (the BVH
  definition), its rotation channels give ``base.rotation``. A root that does not move (constant
  channels or none, e.g. MotionBuilder's ``Reference`` with zero offset) or whose only child
  carries the body's translation (position channels varying beyond ``position_tolerance``), and
  that has that one child and no End Site, is folded into the base: the base is then that child
  (e.g. ``Hips``), its transform the product of both. Repeated while it applies.
* Every other ``JOINT`` becomes a :class:`Bone`; children of the base have ``parent=None``; joints
  without rotation channels become 0-DOF bones.
* Position channels below the base (MotionBuilder and many datasets write 6 channels on every
  joint) hold the joint's translation in its parent's frame, replacing the ``OFFSET``
  components they name. Bones here are rigid, so: values within :data:`SAME_M` (10 µm: far above
  the print rounding of any exporter, far below anything visible) of the ``OFFSET`` are the
  offset; all-zero values with a non-zero ``OFFSET`` are read as offsets plus zero (the other
  convention); values that vary give their per-joint mean as the offset, with a warning naming the
  largest deviation, and a :class:`MotionFileError` when that deviation exceeds
  ``position_tolerance`` (default :data:`POSITION_TOLERANCE_M` = 2 cm). The tolerance is absolute,
  in metres, because a joint's translation error is, unchanged, the position error of every point
  below it (the hand frames), whatever the bone's length; 2 cm is the order of skin-marker
  motion in optical mocap, so deviations below it are capture noise, while above it a bone
  stretches (retargeting, scaling, a translating joint) and using the mean would silently move
  the hands by more than that.
* ``end_offset``: the ``End Site`` offset if there is one, else the translation of the only child
  joint; a joint with several children and no End Site has ``end_offset=None`` (no single tip; the
  children carry the geometry through their own offsets).
* Units: BVH has no unit field. ``units="auto"`` measures the rest pose (largest bounding-box side,
  about the standing height or arm span) and picks the one of :data:`UNIT_SCALES` (metres,
  centimetres, millimetres, inches or CMU units, ``0.0254 / 0.45`` m: the Acclaim ASF unit that
  CMU's BVH conversions kept) that gives a plausible human size, when exactly one does; otherwise
  pass ``units`` explicitly.
* Frame rate: ``1 / Frame Time``, snapped to the integer rate the printed time is the rounding of;
  any rate (30, 60, 120 Hz, 29.97 Hz) is kept as is and :meth:`Motion.resample` converts it.

:func:`write_bvh` writes a :class:`Motion` in these conventions (3 or 6 channels per joint, any
unit, Y or Z up, any rotation order, renamed joints), so a prediction can be exported and read back.
"""

from __future__ import annotations

import logging
import math
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from trajopt_nlp.data.errors import MAX_ABS_VALUE, MotionFileError, check_file, read_lines
from trajopt_nlp.data.motion import Motion, motion_from_euler
from trajopt_nlp.data.skeleton import RESERVED_BONE_NAMES, Bone, Skeleton
from trajopt_nlp.rotations import Y_UP_TO_Z_UP, euler_to_matrix, rotvec_to_matrix

log = logging.getLogger(__name__)

#: Metres per file unit for the named ``units`` of :func:`read_bvh` and :func:`write_bvh`.
UNIT_SCALES: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}
#: Size (m) of the rest pose's largest bounding-box side that ``units="auto"`` accepts as human.
PLAUSIBLE_SIZE_M = (0.9, 2.5)
#: ``up="auto"``: the up axis must be this many times longer than the other candidate (module doc).
UP_RATIO = 1.5
#: File axes -> Z-up world, per ``up``.
UP_AXES: dict[str, np.ndarray] = {"y": Y_UP_TO_Z_UP, "z": np.eye(3)}
#: Position channels within this many metres of their joint's offset are the offset.
SAME_M = 1e-5
#: Default ``position_tolerance`` (m): the largest deviation of a joint's position channels from their mean.
POSITION_TOLERANCE_M = 0.02

_CHANNELS = {f"{a}{kind}": (a.lower(), kind) for a in "XYZ" for kind in ("position", "rotation")}
#: Deepest joint nesting read (a human skeleton is ~20 deep); bounds the recursive-descent parser.
MAX_DEPTH = 128


def _count(text: str) -> int | None:
    """A non-negative count in at most 18 ASCII digits, else ``None``.

    ``str.isdigit`` also accepts superscripts such as ``'\\xb2'``, which ``int`` rejects, and ``int``
    refuses strings of thousands of digits: both raised ``ValueError`` before.
    """
    return int(text) if text.isascii() and text.isdigit() and len(text) <= 18 else None


@dataclass
class BvhJoint:
    """One ``ROOT``/``JOINT`` of the hierarchy, in file units (Y up)."""

    name: str
    parent: int | None
    offset: np.ndarray
    channels: list[str]  # canonical spelling, e.g. 'Zrotation'
    line: int
    channels_line: int = 0  # line of its CHANNELS (0: none)
    children: list[int] = field(default_factory=list)
    end_site: np.ndarray | None = None


@dataclass
class BvhFile:
    """A parsed BVH file: joints (root first, parents before children), frame time, raw values."""

    path: str
    joints: list[BvhJoint]
    frame_time: float
    fps: float
    values: np.ndarray  # [N, total channels], file order, degrees and file units

    def channel_columns(self) -> list[range]:
        """Per joint, the columns of :attr:`values` that hold its channels."""
        cols, pos = [], 0
        for j in self.joints:
            cols.append(range(pos, pos + len(j.channels)))
            pos += len(j.channels)
        return cols


class _Tokens:
    """Whitespace tokens with their line numbers, for the recursive-descent hierarchy parser."""

    def __init__(self, path: str, lines: list[str]) -> None:
        self.path = path
        self.toks: list[tuple[str, int]] = [(t, i + 1) for i, ln in enumerate(lines) for t in ln.split()]
        self.pos = 0
        self.last_line = len(lines)

    def peek(self) -> tuple[str, int] | None:
        return self.toks[self.pos] if self.pos < len(self.toks) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.toks):
            raise MotionFileError(self.path, self.last_line, f"unexpected end of the hierarchy, expected {what}")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while self.pos < len(self.toks) and self.toks[self.pos][1] == line and self.toks[self.pos][0] != "{":
            out.append(self.toks[self.pos][0])
            self.pos += 1
        return out

    def error(self, line: int, msg: str) -> MotionFileError:
        return MotionFileError(self.path, line, msg)


def _numbers(tz: _Tokens, n: int, what: str, line: int) -> np.ndarray:
    vals = []
    for _ in range(n):
        tok, ln = tz.next(f"{n} numbers for {what}")
        try:
            v = float(tok)
        except ValueError as e:
            raise tz.error(ln, f"{what}: expected a number, got {tok!r}") from e
        if not abs(v) <= MAX_ABS_VALUE:
            raise tz.error(ln, f"{what}: non-finite number or beyond +-{MAX_ABS_VALUE:g}: {tok!r}")
        vals.append(v)
    return np.asarray(vals)


def _parse_body(tz: _Tokens, joints: list[BvhJoint], idx: int, open_line: int) -> None:
    """Parse a joint's ``{ ... }`` body (after its opening brace) up to and including ``}``."""
    j = joints[idx]
    have_offset = have_channels = False
    while True:
        nxt = tz.peek()
        if nxt is None:
            raise tz.error(open_line, f"'{{' of joint {j.name!r} is never closed (truncated hierarchy?)")
        tok, ln = tz.next("'}'")
        key = tok.upper()
        if key == "}":
            break
        if key == "OFFSET":
            if have_offset:
                raise tz.error(ln, f"joint {j.name!r} has two OFFSETs")
            j.offset = _numbers(tz, 3, f"OFFSET of {j.name!r}", ln)
            have_offset = True
        elif key == "CHANNELS":
            if have_channels:
                raise tz.error(ln, f"joint {j.name!r} has two CHANNELS lines")
            ctok, cln = tz.next("a channel count")
            n_chans = _count(ctok)
            if n_chans is None or n_chans > len(_CHANNELS):
                raise tz.error(cln, f"CHANNELS of {j.name!r}: expected a count up to {len(_CHANNELS)}, got {ctok!r}")
            chans = []
            for _ in range(n_chans):
                c, cl = tz.next("a channel name")
                canon = c[0].upper() + c[1:].lower()
                if canon not in _CHANNELS:
                    raise tz.error(cl, f"joint {j.name!r}: unknown channel {c!r}")
                if canon in chans:
                    raise tz.error(cl, f"joint {j.name!r}: channel {c!r} twice")
                chans.append(canon)
            j.channels = chans
            j.channels_line = ln
            have_channels = True
        elif key in ("JOINT", "ROOT"):
            if key == "ROOT":
                raise tz.error(ln, "ROOT inside another joint (only one ROOT is supported)")
            _parse_joint(tz, joints, idx, ln)
        elif key == "END":
            site, sl = tz.next("'Site'")
            if site.upper() != "SITE":
                raise tz.error(sl, f"expected 'End Site', got 'End {site}'")
            b, bl = tz.next("'{'")
            if b != "{":
                raise tz.error(bl, f"expected '{{' after End Site, got {b!r}")
            o, ol = tz.next("OFFSET")
            if o.upper() != "OFFSET":
                raise tz.error(ol, f"End Site of {j.name!r}: expected OFFSET, got {o!r}")
            if j.end_site is not None:
                raise tz.error(sl, f"joint {j.name!r} has two End Sites")
            j.end_site = _numbers(tz, 3, f"End Site of {j.name!r}", ol)
            c, cl = tz.next("'}'")
            if c != "}":
                raise tz.error(cl, f"End Site of {j.name!r}: expected '}}', got {c!r}")
        elif key == "{":
            raise tz.error(ln, f"unexpected '{{' in joint {j.name!r}")
        else:
            raise tz.error(ln, f"unexpected {tok!r} in joint {j.name!r}")
    if not have_offset:
        raise tz.error(j.line, f"joint {j.name!r} has no OFFSET")


def _parse_joint(tz: _Tokens, joints: list[BvhJoint], parent: int | None, line: int) -> None:
    """Parse ``NAME { body }`` after a ROOT/JOINT keyword on ``line``."""
    name_toks = tz.rest_of_line(line)
    if not name_toks:
        raise tz.error(line, "joint without a name")
    name = " ".join(name_toks)
    if any(j.name == name for j in joints):
        raise tz.error(line, f"duplicate joint name {name!r}")
    if parent is not None and name in RESERVED_BONE_NAMES:
        raise tz.error(line, f"joint name {name!r} is reserved for the root")
    depth, up = 0, parent
    while up is not None:
        depth, up = depth + 1, joints[up].parent
    if depth >= MAX_DEPTH:
        raise tz.error(line, f"joints nested more than {MAX_DEPTH} deep")
    b, bl = tz.next(f"'{{' after joint {name!r}")
    if b != "{":
        raise tz.error(bl, f"expected '{{' after joint {name!r}, got {b!r}")
    joints.append(BvhJoint(name=name, parent=parent, offset=np.zeros(3), channels=[], line=line))
    idx = len(joints) - 1
    if parent is not None:
        joints[parent].children.append(idx)
    _parse_body(tz, joints, idx, bl)


def _fps_from_frame_time(text: str, frame_time: float) -> float:
    """``1 / frame_time``, snapped to the integer rate that the printed frame time is the rounding of.

    ``Frame Time: .0083333`` is 120 Hz written with 7 decimals, not 120.0005 Hz. No snapping when
    the text is too coarse to single out one integer rate (``0.03`` fits 29 to 40 Hz).
    """
    fps = 1.0 / frame_time
    try:
        exponent = int(Decimal(text).as_tuple().exponent)
    except (InvalidOperation, ValueError):
        return fps
    tol = 0.5 * 10.0 ** exponent * (1 + 1e-9)

    def fits(k: int) -> bool:
        return k > 0 and abs(1.0 / k - frame_time) <= tol

    k = round(fps)
    return float(k) if fits(k) and not fits(k - 1) and not fits(k + 1) else fps


def parse_bvh(path: str | Path) -> BvhFile:
    """Parse a BVH file into raw joints and channel values (no unit or axis conversion)."""
    p = check_file(path, "BVH")
    spath = str(p)
    lines = read_lines(p)
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        raise MotionFileError(spath, len(lines) or None, "no MOTION section (truncated or not a BVH file?)")
    tz = _Tokens(spath, lines[:motion_at])
    tok = tz.peek()
    if tok is None or tok[0].upper() != "HIERARCHY":
        raise MotionFileError(spath, 1 if tok is None else tok[1], "expected HIERARCHY at the start of the file")
    tz.next("HIERARCHY")
    r, rl = tz.next("ROOT")
    if r.upper() != "ROOT":
        raise tz.error(rl, f"expected ROOT, got {r!r}")
    joints: list[BvhJoint] = []
    _parse_joint(tz, joints, None, rl)
    extra = tz.peek()
    if extra is not None:
        msg = ("a second ROOT (only one skeleton per file is supported)" if extra[0].upper() == "ROOT"
               else f"unexpected {extra[0]!r} after the ROOT joint (unbalanced braces?)")
        raise tz.error(extra[1], msg)
    n_channels = sum(len(j.channels) for j in joints)
    if n_channels == 0:
        raise MotionFileError(spath, joints[0].line, "the hierarchy has no channels")

    # MOTION section: "Frames: N", "Frame Time: t", then N lines of n_channels numbers
    body = [(i + 1, ln) for i, ln in enumerate(lines[motion_at + 1:], start=motion_at + 1) if ln.strip()]
    if len(body) < 2:
        raise MotionFileError(spath, len(lines), "MOTION needs 'Frames:' and 'Frame Time:' lines")
    (fl, ftext), (tl, ttext) = body[0], body[1]
    m = re.fullmatch(r"\s*Frames\s*:\s*(\S+)\s*", ftext, flags=re.IGNORECASE)
    n_frames = _count(m.group(1)) if m else None
    if not n_frames:
        raise MotionFileError(spath, fl, f"expected 'Frames: <positive integer>', got {ftext.strip()!r}")
    m = re.fullmatch(r"\s*Frame\s*Time\s*:\s*(\S+)\s*", ttext, flags=re.IGNORECASE)
    try:
        frame_time = float(m.group(1)) if m else float("nan")
    except ValueError:
        frame_time = float("nan")
    if not (math.isfinite(frame_time) and frame_time > 0 and math.isfinite(1.0 / frame_time)):
        raise MotionFileError(spath, tl, f"expected 'Frame Time: <positive seconds>', got {ttext.strip()!r}")
    fps = _fps_from_frame_time(m.group(1), frame_time)

    rows = body[2:]
    if len(rows) > n_frames:
        raise MotionFileError(spath, rows[n_frames][0], f"more frame lines than 'Frames: {n_frames}'")
    split = [ln.split() for _, ln in rows]
    for (ln_no, _), toks in zip(rows, split, strict=True):
        if len(toks) != n_channels:
            raise MotionFileError(spath, ln_no, f"frame line has {len(toks)} values, the hierarchy has "
                                                f"{n_channels} channels")
    if len(rows) < n_frames:
        raise MotionFileError(spath, len(lines), f"truncated: 'Frames: {n_frames}' but only {len(rows)} "
                                                 "frame lines")
    try:
        values = np.asarray(split, dtype=float).reshape(n_frames, n_channels)
    except ValueError:
        for (ln_no, _), toks in zip(rows, split, strict=True):
            try:
                [float(t) for t in toks]
            except ValueError as e:
                raise MotionFileError(spath, ln_no, f"non-numeric value in frame line: {e}") from e
        raise
    bad = ~(np.abs(values) <= MAX_ABS_VALUE).all(axis=1)
    if bad.any():
        raise MotionFileError(spath, rows[int(np.argmax(bad))][0],
                              f"non-finite value or beyond +-{MAX_ABS_VALUE:g} in frame line")
    return BvhFile(spath, joints, frame_time, fps, values)


def _rest_points(bvh: BvhFile) -> np.ndarray:
    """Rest-pose joint and End Site positions [P, 3] (file units and axes) of the body: from the first joint
    with several children (or an End Site) down, so a scene or ``Reference`` root above the hips, however far
    its child's OFFSET puts the body (the actor's place in the capture volume), does not count as its size."""
    pos: list[np.ndarray] = []
    pts = []
    body = 0
    while len(bvh.joints[body].children) == 1 and bvh.joints[body].end_site is None:
        body = bvh.joints[body].children[0]
    for idx, j in enumerate(bvh.joints):
        p = (np.zeros(3) if j.parent is None else pos[j.parent]) + j.offset
        pos.append(p)
        if idx < body:  # (joints are listed depth first: the chain above the body comes first)
            continue
        pts.append(p)
        if j.end_site is not None:
            pts.append(p + j.end_site)
    return np.asarray(pts)


def _rest_size(bvh: BvhFile) -> float:
    """Largest side of the rest pose's bounding box (file units): ~ standing height or arm span."""
    return float(np.ptp(_rest_points(bvh), axis=0).max())


def _frame_points(bvh: BvhFile, frames: slice = slice(0, 1)) -> np.ndarray:
    """Joint and tip positions [N, P, 3] of ``frames``, in file units and axes."""
    from trajopt_nlp.kinematics.skeleton_fk import skeleton_fk

    motion = _to_motion(bvh, 1.0, UP_AXES["z"], frames=frames, probe=True)
    joints, tips = skeleton_fk(motion.skeleton, motion.states)
    return np.stack([*joints.values(), *tips.values()], axis=1)


def unit_scale(units: str | float) -> float:
    """Metres per file unit of a named unit of :data:`UNIT_SCALES` or an explicit positive scale."""
    if isinstance(units, str):
        key = units.lower()
        if key in UNIT_SCALES:
            return UNIT_SCALES[key]
        raise ValueError(f"units must be one of {sorted(UNIT_SCALES)} or a scale in metres per unit"
                         f"{' (or auto, when reading)' if key != 'auto' else ''}, got {units!r}")
    scale = float(units)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"BVH scale must be a positive number of metres per unit, got {units!r}")
    return scale


def resolve_units(bvh: BvhFile, units: str | float = "auto") -> float:
    """Metres per file unit: a named unit, an explicit positive scale, or ``"auto"`` (see module doc)."""
    if not (isinstance(units, str) and units.lower() == "auto"):
        return unit_scale(units)
    size = _rest_size(bvh)
    if size <= 1e-9:  # all-zero rest pose: measure the first frame instead
        size = float(np.ptp(_frame_points(bvh)[0], axis=0).max())
    lo, hi = PLAUSIBLE_SIZE_M
    fits = [k for k, s in UNIT_SCALES.items() if lo <= size * s <= hi]
    if len(fits) != 1:
        raise ValueError(
            f"{bvh.path}: cannot tell the length unit: the rest pose measures {size:.4g} file units, a plausible "
            f"human size ({lo}-{hi} m) in {fits or 'none'} of {', '.join(UNIT_SCALES)} (cmu = "
            f"{UNIT_SCALES['cmu']:.5f} m); pass units= one of them or a scale in metres per unit (CLI: --units "
            "cm, --units 0.3048, ...)")
    log.info("%s: rest pose %.4g units; reading as %s", bvh.path, size, fits[0])
    return UNIT_SCALES[fits[0]]


def _up_from_points(pts: np.ndarray) -> str | None:
    ext = np.ptp(pts, axis=0)
    y, z = float(ext[1]), float(ext[2])
    if y >= UP_RATIO * z and y > 0:
        return "y"
    if z >= UP_RATIO * y and z > 0:
        return "z"
    return None


def resolve_up(bvh: BvhFile, up: str = "auto", warn: bool = True) -> str:
    """``"y"`` or ``"z"``: the given one, or ``"auto"`` decided from the rest pose, then the first frame.
    ``warn``: log a forced ``up`` that the file contradicts (off where the file's read already did)."""
    key = up.lower() if isinstance(up, str) else up
    if key not in UP_AXES and key != "auto":
        raise ValueError(f"up must be 'auto', 'y' or 'z', got {up!r}")
    rest = _rest_points(bvh)
    found = _up_from_points(rest)
    n = bvh.values.shape[0]
    sampled = _frame_points(bvh, slice(0, n, max(1, n // UP_CHECK_FRAMES)))  # a few frames, the first one included
    votes = [v for v in (_up_from_points(p) for p in sampled) if v is not None]
    if key in UP_AXES:
        if warn and found is not None and found != key and votes and all(v == found for v in votes):
            log.warning("%s: read with %s up as asked, but the rest pose and every frame looked at stand along %s: "
                        "the person will lie on the floor (a model trained on other exports compares rest frames; "
                        "re-export in its convention rather than forcing --up)", bvh.path, key.upper(), found.upper())
        return key
    if found is not None and votes and all(v != found for v in votes):  # a person lying down part of the clip
        # votes with the frames where they stand; every frame against the rest pose is an axis conversion in
        # the root's rotation, or a person lying the whole clip: only the user can tell
        raise ValueError(f"{bvh.path}: cannot tell the up axis: the rest pose stands along {found.upper()} but "
                         f"every frame looked at along {votes[0].upper()} (an axis conversion in the root's "
                         "rotation, or a person lying down throughout); pass up='y' or 'z' (CLI: --up y or --up z)")
    found = found or (_up_from_points(sampled[0]) if len(sampled) else None)
    if found is None:
        ext = np.ptp(rest, axis=0)
        raise ValueError(f"{bvh.path}: cannot tell the up axis: the rest pose spans {ext[1]:.4g} along Y and "
                         f"{ext[2]:.4g} along Z (and the first frame does not decide either); pass up='y' or 'z' "
                         "(CLI: --up y or --up z)")
    log.info("%s: reading with %s up", bvh.path, found.upper())
    return found


#: :func:`resolve_up` checks the rest pose's up axis against this many frames spread over the clip (and refuses a
#: file where every one disagrees).
UP_CHECK_FRAMES = 5


def _spread(x: np.ndarray) -> tuple[float, int]:
    """Largest distance [N, 3] -> (max ‖x - mean‖, frame of it)."""
    d = np.linalg.norm(x - x.mean(axis=0), axis=1)
    k = int(np.argmax(d))
    return float(d[k]), k


#: How the root's position channels combine with its OFFSET (``read_bvh(root_position=...)``).
ROOT_POSITIONS = ("auto", "offset+channels", "channels")
#: ``root_position="auto"`` considers the absolute reading (Blender's) only for a root OFFSET raised more than this
#: (m) along the up axis ...
ABSOLUTE_ROOT_MIN_M = 0.2
#: ... and takes it when, added to the OFFSET, the channels float the body's lowest point (over the clip) more than
#: half the OFFSET above the floor, while as absolute positions they put it within this (m) of the floor (z = 0).
FLOOR_BAND_M = 0.15
#: Frames :func:`root_position_rule` looks at, spread over the clip.
ROOT_CHECK_FRAMES = 200


def root_position_rule(bvh: BvhFile, scale: float, axes: np.ndarray, root_position: str = "auto") -> str:
    """``"offset+channels"`` (the BVH definition: the channels move the root from its OFFSET) or ``"channels"``
    (the channels are the root's position, as Blender's exporter and importer treat a root whose OFFSET is the
    rest hip). ``"auto"``: the BVH definition, unless the root's OFFSET is raised and only the absolute reading
    puts the body's lowest point at the floor (capture volumes put it at zero): read the BVH way, a Blender
    export floats by the hip height; read the Blender way, a BVH-definition file sinks by it."""
    if root_position not in ROOT_POSITIONS:
        raise ValueError(f"root_position must be one of {ROOT_POSITIONS}, got {root_position!r}")
    if root_position != "auto":
        return root_position
    root = bvh.joints[0]
    up = int(np.argmax(np.abs(axes[2])))  # the file axis that becomes world z
    sign = float(np.sign(axes[2, up]))
    has_vertical = "xyz"[up].upper() + "position" in root.channels
    off = sign * float(root.offset[up])
    if not has_vertical or off * scale <= ABSOLUTE_ROOT_MIN_M:
        return "offset+channels"
    n = bvh.values.shape[0]
    pts = _frame_points(bvh, slice(0, n, max(1, n // ROOT_CHECK_FRAMES)))  # the BVH reading, file units
    lowest = float((sign * pts[..., up]).min()) * scale  # the world's lowest (sign: which way the file's axis points)
    lowest_absolute = lowest - off * scale
    if lowest > 0.5 * off * scale and abs(lowest_absolute) <= FLOOR_BAND_M:
        log.warning("%s: the root's position channels are read as absolute positions, as Blender writes them: "
                    "added to its OFFSET (%.2f m up) the body would float, its lowest point %.2f m above the floor "
                    "(%.2f m read as absolute); pass root_position='offset+channels' (CLI --root-position) for the "
                    "other reading", bvh.path, off * scale, lowest, lowest_absolute)
        return "channels"
    return "offset+channels"


def _to_motion(bvh: BvhFile, scale: float, axes: np.ndarray, frames: slice = slice(None),
               position_tolerance: float = POSITION_TOLERANCE_M, root_position: str = "offset+channels",
               probe: bool = False) -> Motion:
    """Convert a parsed file to a Z-up, metric :class:`Motion`: ``scale`` m per unit, file -> world ``axes``;
    ``root_position`` as :func:`root_position_rule` decided it. ``probe``: a look at a few frames before the
    units are known (:func:`resolve_up`): varying position channels are averaged without a word."""
    values = bvh.values[frames]
    n = values.shape[0]
    joints = bvh.joints
    names = [j.name for j in joints]
    trans, rots, has_pos, rot_cols = [], [], [], []
    for idx, (j, col) in enumerate(zip(joints, bvh.channel_columns(), strict=True)):
        t = np.broadcast_to(j.offset, (n, 3)).copy()
        rcols, raxes, pcols = [], [], []
        for c, k in zip(j.channels, col, strict=True):
            axis, kind = _CHANNELS[c]
            if kind == "position":
                pcols.append(("xyz".index(axis), k))
            else:
                rcols.append(k)
                raxes.append(axis)
        for a, k in pcols:
            if idx == 0 and root_position == "channels":
                t[:, a] = values[:, k]  # the root's position itself (Blender)
            elif idx == 0:
                t[:, a] += values[:, k]  # the root: added to its OFFSET (the BVH definition)
            else:
                t[:, a] = values[:, k]  # joints: the channel is the translation (MotionBuilder)
        if idx and pcols and np.abs(values[:, [k for _, k in pcols]]).max() * scale <= SAME_M \
                and np.abs(j.offset).max() * scale > SAME_M:
            t[:] = j.offset  # all-zero channels on a real offset: offsets plus zero deltas
        trans.append(t)
        has_pos.append(bool(pcols))
        rot_cols.append(rcols[::-1])  # extrinsic order = reversed listed order
        # R = R(c0) R(c1) ... (intrinsic, listed order) == extrinsic chain over the reversed list
        rots.append(euler_to_matrix(np.deg2rad(values[:, rcols[::-1]]), "".join(raxes[::-1])))

    # fold a static root (or one whose only child translates) into the base, see the module docstring
    base, p_base, r_base = 0, trans[0], rots[0]
    while len(joints[base].children) == 1 and joints[base].end_site is None:
        c = joints[base].children[0]
        if not has_pos[c]:
            break
        static = (np.abs(p_base - p_base[0]).max() * scale <= SAME_M
                  and np.abs(r_base - r_base[0]).max() <= 1e-9)
        if not (static or _spread(trans[c])[0] * scale > position_tolerance):
            break
        log.info("%s: joint %r folded into the base below it (%r)", bvh.path, names[base], names[c])
        p_base = p_base + np.einsum("nij,nj->ni", r_base, trans[c])
        r_base = r_base @ rots[c]
        base = c

    const: dict[int, np.ndarray] = {}
    for idx in range(base + 1, len(joints)):
        j = joints[idx]
        t = trans[idx]
        if not has_pos[idx] or np.abs(t - j.offset).max() * scale <= SAME_M:
            const[idx] = np.asarray(j.offset, dtype=float)
            continue
        dev, k = _spread(t)
        if dev * scale > position_tolerance and not probe:
            raise MotionFileError(
                bvh.path, j.channels_line or j.line,
                f"joint {j.name!r}: its position channels move it by up to {dev * scale * 1000:.1f} mm from their "
                f"mean (frame {k}), more than position_tolerance={position_tolerance:g} m; bones are rigid in this "
                "model, so only a constant translation (or small noise) can be read. Fix the export, or pass a "
                "larger position_tolerance to accept the mean")
        if dev * scale > SAME_M and not probe:
            log.warning("%s: joint %r: position channels vary by up to %.3g mm around their mean (frame %d); "
                        "using the mean as its offset", bvh.path, j.name, dev * scale * 1000, k)
        const[idx] = t.mean(axis=0)

    bones = []
    for idx in range(base + 1, len(joints)):
        j = joints[idx]
        if j.end_site is not None:
            end = j.end_site
        elif len(j.children) == 1:
            end = const[j.children[0]]
        else:
            end = None
        dofs = tuple(_CHANNELS[c][0] for c in reversed(j.channels) if _CHANNELS[c][1] == "rotation")
        bones.append(Bone(
            name=j.name, parent=None if j.parent == base else names[j.parent], offset=axes @ const[idx] * scale,
            axis=axes, dofs=dofs, end_offset=None if end is None else axes @ end * scale,
        ))
    skeleton = Skeleton(name=Path(bvh.path).stem, bones=tuple(bones), source=bvh.path)
    euler = {b.name: np.deg2rad(values[:, rot_cols[idx]])  # in bone.dofs (extrinsic) order
             for idx, b in zip(range(base + 1, len(joints)), bones, strict=True) if b.dofs}
    return motion_from_euler(skeleton, bvh.fps, p_base * scale @ axes.T, axes @ r_base @ axes.T, euler, bvh.path)


def read_bvh(path: str | Path, units: str | float = "auto", *, up: str = "auto",
             position_tolerance: float = POSITION_TOLERANCE_M, root_position: str = "auto") -> Motion:
    """Read a BVH file into a :class:`Motion` (Z up, metres, radians).

    ``units``: ``"auto"`` (guess from the rest-pose size, see the module docstring), a name of
    :data:`UNIT_SCALES` (``"m"``, ``"cm"``, ``"mm"``, ``"inch"``, ``"cmu"``) or a float, metres per
    file unit. ``up``: ``"auto"``, ``"y"`` or ``"z"``. ``position_tolerance`` (m): how far a joint's
    position channels may vary around their mean (module docstring). Raises
    :class:`MotionFileError` (file and line) for corrupt, truncated or non-rigid files and
    ``ValueError`` when ``"auto"`` cannot decide.
    """
    if not (math.isfinite(position_tolerance) and position_tolerance >= 0):
        raise ValueError(f"position_tolerance must be a non-negative number of metres, got {position_tolerance!r}")
    bvh = parse_bvh(path)
    scale, axes = resolve_units(bvh, units), UP_AXES[resolve_up(bvh, up)]
    return _to_motion(bvh, scale, axes, position_tolerance=position_tolerance,
                      root_position=root_position_rule(bvh, scale, axes, root_position))


def export_convention(path: str | Path, bones: Iterable[str], units: str | float = "auto", up: str = "auto") -> dict:
    """:func:`write_bvh`'s ``units``, ``up`` and ``root_name`` that write a motion the way the BVH file ``path``
    is written (its unit and up axis as :func:`read_bvh` reads them; its base joint, the deepest joint above
    the skeleton's ``bones``), so a prediction exported from it reads back on the same skeleton: a model
    compares rest frames, and those depend on the up axis."""
    bvh = parse_bvh(path)
    bones = set(bones)
    root = bvh.joints[0].name
    j = 0
    while bvh.joints[j].name not in bones and len(bvh.joints[j].children) == 1:
        j = bvh.joints[j].children[0]
        if bvh.joints[j].name not in bones:
            root = bvh.joints[j].name
    # the file was read (and any forced up axis warned about) when it was loaded: not warned twice
    return {"units": resolve_units(bvh, units), "up": resolve_up(bvh, up, warn=False),
            "root_name": re.sub(r"\s+", "_", root)}


_BAD_NAME = re.compile(r"[\s{}]")


def write_bvh(path: str | Path, motion: Motion, *, channels: str = "rotation", units: str | float = "cm",
              up: str = "y", names: dict[str, str] | None = None, rotation_order: str = "ZXY",
              root_name: str = "Hips") -> Path:
    """Write ``motion`` as a BVH file that :func:`read_bvh` (and the usual tools) read back.

    The base becomes the ``ROOT`` (``root_name``, zero ``OFFSET``, 6 channels: its position and
    rotation), every bone a ``JOINT`` with 3 rotation channels in ``rotation_order`` (intrinsic, as
    listed: ``"ZXY"`` writes ``Zrotation Xrotation Yrotation``, ``R = Rz Rx Ry``), whatever its DOF
    (0-DOF bones get zero angles). ``channels="position+rotation"`` gives every joint 6 channels,
    its positions constant at its offset (the MotionBuilder layout). ``units``: a name of
    :data:`UNIT_SCALES` or metres per unit; ``up``: ``"y"`` or ``"z"``; ``names``: new names for
    bones, ``{bone: joint name}`` (the others keep theirs, with any white space written as ``_``). A
    bone's tip is written as an ``End Site`` where it is not the start of its only child (also inside a
    joint with children, which :func:`read_bvh` reads). Euler angles are unwrapped over time (continuous
    curves, same rotations). Returns the path.
    """
    from scipy.spatial.transform import Rotation

    from trajopt_nlp.kinematics.skeleton_fk import local_rotations

    if channels not in ("rotation", "position+rotation"):
        raise ValueError(f"channels must be 'rotation' or 'position+rotation', got {channels!r}")
    order = rotation_order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation_order must be a permutation of XYZ, got {rotation_order!r}")
    if up not in UP_AXES:
        raise ValueError(f"up must be 'y' or 'z' when writing, got {up!r}")
    scale, axes = unit_scale(units), UP_AXES[up]
    sk = motion.skeleton
    names = dict(names or {})
    unknown = sorted(set(names) - set(sk.bone_names))
    if unknown:
        raise ValueError(f"names: no bones {unknown} in skeleton {sk.name!r}")
    out_name = {b.name: names.get(b.name, b.name) for b in sk.bones}
    spaced = {b: re.sub(r"\s+", "_", n) for b, n in out_name.items() if b not in names and re.search(r"\s", n)}
    if spaced:  # read from a file that had them (3ds Max Biped's "Bip01 R Hand"); other tools split names there
        log.warning("%s: bone names with spaces written with underscores (%s); pass names= to choose others", path,
                    ", ".join(f"{b!r} -> {n!r}" for b, n in list(spaced.items())[:3]) + (", ..." if len(spaced) > 3
                                                                                         else ""))
        out_name.update(spaced)
    all_names = [root_name, *out_name.values()]
    bad = [x for x in all_names if not x or _BAD_NAME.search(x)]
    if bad or len(set(all_names)) != len(all_names):
        raise ValueError(f"BVH joint names must be unique, non-empty and without spaces or braces; got "
                         f"{bad or sorted({x for x in all_names if all_names.count(x) > 1})}")

    states = motion.states
    rot_names = " ".join(f"{a}rotation" for a in order)

    def euler(mats: np.ndarray) -> np.ndarray:  # world-aligned rotations [N, 3, 3] -> file-frame degrees
        file = axes.T @ mats @ axes
        with warnings.catch_warnings():  # gimbal lock: scipy still returns angles that give the matrix
            warnings.filterwarnings("ignore", message="Gimbal lock", category=UserWarning)
            ang = Rotation.from_matrix(file).as_euler(order)
        return np.rad2deg(np.unwrap(ang, axis=0))

    local = local_rotations(sk, states)
    children: dict[str | None, list] = {}
    for b in sk.bones:
        children.setdefault(b.parent, []).append(b)
    lines = ["HIERARCHY", f"ROOT {root_name}", "{", "\tOFFSET 0 0 0",
             f"\tCHANNELS 6 Xposition Yposition Zposition {rot_names}"]
    cols = [states[:, 0:3] @ axes / scale, euler(rotvec_to_matrix(states[:, 3:6]))]
    fmt = "{:.10g}".format

    def vec(v: np.ndarray) -> str:
        return " ".join(fmt(float(x)) for x in np.asarray(v) @ axes / scale)  # world -> file: A.T v

    def write(b: Bone, depth: int) -> None:
        ind = "\t" * depth
        lines.extend([f"{ind}JOINT {out_name[b.name]}", f"{ind}{{", f"{ind}\tOFFSET {vec(b.offset)}"])
        if channels == "position+rotation":
            lines.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {rot_names}")
            cols.append(np.broadcast_to(np.asarray(b.offset, float) @ axes / scale, (len(states), 3)))
        else:
            lines.append(f"{ind}\tCHANNELS 3 {rot_names}")
        cols.append(euler(local[b.name]))
        kids = children.get(b.name, [])
        for c in kids:
            write(c, depth + 1)
        end = b.end_offset
        implied = len(kids) == 1 and end is not None and np.allclose(kids[0].offset, end, rtol=0, atol=1e-12)
        if (end is not None and not implied) or not kids:
            tip = vec(np.zeros(3) if end is None else end)
            lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {tip}", f"{ind}\t}}"])
        lines.append(f"{ind}}}")

    for b in children.get(None, []):
        write(b, 1)
    lines += ["}", "MOTION", f"Frames: {len(states)}", f"Frame Time: {1.0 / motion.fps:.10g}"]
    data = np.concatenate(cols, axis=1)
    lines += [" ".join(fmt(x) for x in row) for row in data.tolist()]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return p
