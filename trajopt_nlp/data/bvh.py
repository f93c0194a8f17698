"""Biovision BVH reader: hierarchy and motion into the project's :class:`Skeleton` / :class:`Motion`.

Conventions of the file format and how they are mapped (see :mod:`trajopt_nlp.data.skeleton`):

* A joint's ``CHANNELS ... Zrotation Xrotation Yrotation`` mean ``R = Rz @ Rx @ Ry`` (intrinsic, in
  listed order), i.e. the extrinsic order ``('y', 'x', 'z')``: :attr:`Bone.dofs` is the reversed list.
  ``R`` maps the joint's rest frame (Y up, no pre-rotation) into its parent's, so every bone gets
  ``axis = Y_UP_TO_Z_UP`` and the state holds ``M = R`` (exp-map for 3 channels, Euler angles for 1–2).
* Offsets are Y-up file units; they are rotated into the Z-up world and scaled to metres.
* Every ``JOINT`` becomes a :class:`Bone`; the ``ROOT`` is the base: its position channels
  (any order, added to its ``OFFSET`` as most readers do) give ``base.translation``, its rotation
  channels ``base.rotation``. Children of the root have ``parent=None``. Joints without channels
  become 0-DOF bones.
* ``end_offset``: the ``End Site`` offset if there is one, else the offset of the only child joint;
  a joint with several children and no End Site has ``end_offset=None`` (no single tip; the
  children carry the geometry through their own offsets).
* Units: BVH has no unit field. ``units="auto"`` measures the rest pose (largest bounding-box side,
  about the standing height or arm span) and picks metres, centimetres or CMU units
  (``0.0254 / 0.45`` m: the Acclaim ASF unit that CMU's BVH conversions kept) when exactly one gives
  a plausible human size; otherwise pass ``units`` explicitly.

Only joint rotation channels are supported below the root (position channels on joints raise).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from trajopt_nlp.data.errors import MAX_ABS_VALUE, MotionFileError, read_lines
from trajopt_nlp.data.motion import Motion, motion_from_euler
from trajopt_nlp.data.skeleton import RESERVED_BONE_NAMES, Bone, Skeleton
from trajopt_nlp.rotations import (
    Y_UP_TO_Z_UP,
    euler_to_matrix,
)

log = logging.getLogger(__name__)

#: Metres per file unit for the named ``units`` of :func:`read_bvh`.
UNIT_SCALES: dict[str, float] = {"m": 1.0, "cm": 0.01, "cmu": 0.0254 / 0.45}
#: Size (m) of the rest pose's largest bounding-box side that ``units="auto"`` accepts as human.
PLAUSIBLE_SIZE_M = (0.9, 2.5)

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
            if j.parent is not None and any(_CHANNELS[c][1] == "position" for c in chans):
                raise tz.error(ln, f"joint {j.name!r}: position channels below the root are not supported")
            j.channels = chans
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
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"BVH file not found: {p}")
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


def _rest_size(bvh: BvhFile) -> float:
    """Largest side of the rest pose's bounding box (file units): ~ standing height or arm span."""
    pos: list[np.ndarray] = []
    pts = []
    for j in bvh.joints:
        p = (np.zeros(3) if j.parent is None else pos[j.parent]) + j.offset
        pos.append(p)
        pts.append(p)
        if j.end_site is not None:
            pts.append(p + j.end_site)
    a = np.asarray(pts)
    return float((a.max(axis=0) - a.min(axis=0)).max())


def resolve_units(bvh: BvhFile, units: str | float = "auto") -> float:
    """Metres per file unit: a named unit, an explicit positive scale, or ``"auto"`` (see module doc)."""
    if isinstance(units, str):
        key = units.lower()
        if key in UNIT_SCALES:
            return UNIT_SCALES[key]
        if key != "auto":
            raise ValueError(f"units must be 'auto', one of {sorted(UNIT_SCALES)} or a scale in metres per "
                             f"unit, got {units!r}")
    else:
        scale = float(units)
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"BVH scale must be a positive number of metres per unit, got {units!r}")
        return scale
    size = _rest_size(bvh)
    if size <= 1e-9:  # all-zero rest pose: measure the first frame instead
        size = _first_frame_size(bvh)
    lo, hi = PLAUSIBLE_SIZE_M
    fits = [k for k, s in UNIT_SCALES.items() if lo <= size * s <= hi]
    if len(fits) != 1:
        raise ValueError(
            f"{bvh.path}: cannot tell the length unit: the rest pose measures {size:.4g} file units, a plausible "
            f"human size ({lo}-{hi} m) in {fits or 'none'} of metres, centimetres and CMU units "
            f"({UNIT_SCALES['cmu']:.5f} m); pass units='m', 'cm', 'cmu' or a scale in metres per unit")
    log.info("%s: rest pose %.4g units; reading as %s", bvh.path, size, fits[0])
    return UNIT_SCALES[fits[0]]


def _first_frame_size(bvh: BvhFile) -> float:
    from trajopt_nlp.kinematics.skeleton_fk import skeleton_fk

    motion = _to_motion(bvh, 1.0, frames=slice(0, 1))
    joints, tips = skeleton_fk(motion.skeleton, motion.states)
    a = np.concatenate([*joints.values(), *tips.values()], axis=0)
    return float((a.max(axis=0) - a.min(axis=0)).max())


def _to_motion(bvh: BvhFile, scale: float, frames: slice = slice(None)) -> Motion:
    """Convert a parsed file to a Z-up, metric :class:`Motion` with ``scale`` metres per unit."""
    y = Y_UP_TO_Z_UP
    names = [j.name for j in bvh.joints]
    bones = []
    for j in bvh.joints[1:]:
        if j.end_site is not None:
            end = j.end_site
        elif len(j.children) == 1:
            end = bvh.joints[j.children[0]].offset
        else:
            end = None
        rot = [c for c in j.channels if _CHANNELS[c][1] == "rotation"]
        parent = None if j.parent == 0 else names[j.parent]
        bones.append(Bone(
            name=j.name, parent=parent, offset=y @ j.offset * scale, axis=y,
            dofs=tuple(_CHANNELS[c][0] for c in reversed(rot)),
            end_offset=None if end is None else y @ end * scale,
        ))
    skeleton = Skeleton(name=Path(bvh.path).stem, bones=tuple(bones), source=bvh.path)

    values = bvh.values[frames]
    n = values.shape[0]
    cols = bvh.channel_columns()
    root = bvh.joints[0]
    rc = cols[0]
    trans = np.broadcast_to(root.offset, (n, 3)).copy()
    rot_cols, rot_axes = [], []
    for c, col in zip(root.channels, rc, strict=True):
        axis, kind = _CHANNELS[c]
        if kind == "position":
            trans[:, "xyz".index(axis)] += values[:, col]
        else:
            rot_cols.append(col)
            rot_axes.append(axis)
    # R = R(c0) R(c1) ... (intrinsic, listed order) == extrinsic chain over the reversed list
    m_root = euler_to_matrix(np.deg2rad(values[:, rot_cols[::-1]]), "".join(rot_axes[::-1]))
    euler = {}
    for j, col, bone in zip(bvh.joints[1:], cols[1:], bones, strict=True):
        if bone.dofs:
            rcols = [k for c, k in zip(j.channels, col, strict=True) if _CHANNELS[c][1] == "rotation"][::-1]
            euler[bone.name] = np.deg2rad(values[:, rcols])  # in bone.dofs (extrinsic) order
    return motion_from_euler(skeleton, bvh.fps, trans * scale @ y.T, y @ m_root @ y.T, euler, bvh.path)


def read_bvh(path: str | Path, units: str | float = "auto") -> Motion:
    """Read a BVH file into a :class:`Motion` (Z up, metres, radians).

    ``units``: ``"auto"`` (guess from the rest-pose size, see the module docstring), ``"m"``,
    ``"cm"``, ``"cmu"`` (0.0254/0.45 m, CMU's ASF unit) or a float, metres per file unit.
    Raises :class:`MotionFileError` (file and line) for corrupt or truncated files and
    ``ValueError`` when ``"auto"`` cannot decide.
    """
    bvh = parse_bvh(path)
    return _to_motion(bvh, resolve_units(bvh, units))
