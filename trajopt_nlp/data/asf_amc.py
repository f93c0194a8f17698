"""Acclaim ASF (skeleton) and AMC (motion) reader, as used by HDM05 and CMU.

No maintained parser exists on PyPI, so this is a small one. It follows the file's own
declarations: ``:units length`` (the Acclaim convention: inches / length, so metres =
value * 0.0254 / length), ``angle deg|rad``, each bone's ``axis`` pre-rotation with its Euler
order, and ``dof`` order. Files are read as Latin-1 (HDM05 headers are not UTF-8).
"""

from __future__ import annotations

import logging
import math
import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from trajopt_nlp.data.errors import MAX_ABS_VALUE, MotionFileError, check_file, decode_lines, read_lines
from trajopt_nlp.data.motion import Motion, check_fps, motion_from_euler
from trajopt_nlp.data.skeleton import RESERVED_BONE_NAMES, Bone, Skeleton
from trajopt_nlp.rotations import (
    Y_UP_TO_Z_UP,
    euler_to_matrix,
)

INCH = 0.0254
_ROT_DOFS = {"rx": "x", "ry": "y", "rz": "z"}
_ASF_SECTIONS = (":version", ":name", ":units", ":documentation", ":root", ":bonedata", ":hierarchy", ":skin")
#: The rate of an AMC that does not say (no ``:SAMPLES-PER-SECOND``, no HDM05 name, no ``fps=``): Acclaim's and
#: CMU's capture rate.
DEFAULT_AMC_FPS = 120.0


class AsfSkeleton:
    """An ASF file parsed: the project :class:`Skeleton` plus what AMC decoding needs."""

    def __init__(self, skeleton: Skeleton, root_order: list[str], root_axis: np.ndarray,
                 dof_names: dict[str, list[str]], to_metres: float, to_radians: float) -> None:
        self.skeleton = skeleton
        self.root_order = root_order  # e.g. ['tx','ty','tz','rx','ry','rz']
        self.root_axis = root_axis  # C of the root, source frame
        self.dof_names = dof_names  # bone -> ['rx','rz'] as listed in the file
        self.to_metres = to_metres
        self.to_radians = to_radians


def _floats(tokens: list[str], path: Path, line: int, n: int | None = None) -> list[float]:
    try:
        vals = [float(t) for t in tokens]
    except ValueError as e:
        raise MotionFileError(str(path), line, f"expected numbers, got {' '.join(tokens)!r}") from e
    if n is not None and len(vals) != n:
        raise MotionFileError(str(path), line, f"expected {n} numbers, got {len(vals)}")
    if not all(abs(v) <= MAX_ABS_VALUE for v in vals):
        raise MotionFileError(str(path), line, f"non-finite number or beyond +-{MAX_ABS_VALUE:g}")
    return vals


def _check_bone_name(name: str, path: Path, line: int) -> None:
    """A bone name the AMC lines and the state layout can tell apart from the root."""
    if name == "root" or name in RESERVED_BONE_NAMES:
        raise MotionFileError(str(path), line, f"bone name {name!r} is reserved for the root")


def _axis_matrix(angles: list[float], order: str, to_rad: float, path: Path, line: int | None) -> np.ndarray:
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise MotionFileError(str(path), line, f"bad axis order {order!r}")
    return euler_to_matrix(np.asarray(angles) * to_rad, order)


@lru_cache(maxsize=64)
def _read_asf_cached(path: str, data: bytes) -> AsfSkeleton:
    return _parse_asf(Path(path), decode_lines(data, path))


def read_asf(path: str | Path) -> AsfSkeleton:
    """Parse an ASF skeleton file (cached per path and content).

    Keyed on the content, not the modification time: a file rewritten within the file system's
    timestamp resolution, or replaced by a copy that kept its timestamp, must not return the old
    skeleton.
    """
    p = Path(path)
    check_file(p, "ASF")
    return _read_asf_cached(str(p.resolve()), p.read_bytes())


def _parse_asf(path: Path, lines: list[str]) -> AsfSkeleton:
    length_unit, angle_unit = 1.0, "deg"
    root_order: list[str] = []
    root_axis_order, root_orient, root_axis_line = "xyz", [0.0, 0.0, 0.0], None
    raw_bones: dict[str, dict] = {}
    hierarchy: dict[str, list[str]] = {}
    hierarchy_line: dict[str, int] = {}
    section = None
    cur: dict | None = None
    i = 0
    while i < len(lines):
        ln = i + 1
        toks = lines[i].split("#", 1)[0].split()  # a comment runs from '#' to the end of its line
        i += 1
        if not toks:
            continue
        key = toks[0].lower()
        if key.startswith(":"):
            if key not in _ASF_SECTIONS:
                if section == ":documentation":  # free text, which may start with ':'
                    continue
                raise MotionFileError(str(path), ln, f"unknown ASF section {toks[0]!r}")
            section = key
            continue
        if section == ":units":
            if key == "length":
                length_unit = _floats(toks[1:2], path, ln, 1)[0]
                if not 1.0 / MAX_ABS_VALUE <= length_unit:  # metres = value * 0.0254 / length_unit
                    raise MotionFileError(str(path), ln, f"length unit must be at least {1.0 / MAX_ABS_VALUE:g}")
            elif key == "angle":
                if len(toks) < 2 or toks[1].lower() not in ("deg", "rad"):
                    raise MotionFileError(str(path), ln, "angle unit must be deg or rad")
                angle_unit = toks[1].lower()
        elif section == ":root":
            if key == "order":
                root_order = [t.lower() for t in toks[1:]]
                bad = [t for t in root_order if t not in ("tx", "ty", "tz", "rx", "ry", "rz")]
                if bad or len(set(root_order)) != len(root_order):
                    raise MotionFileError(str(path), ln, f"bad root order {toks[1:]}")
            elif key == "axis":
                if len(toks) != 2:
                    raise MotionFileError(str(path), ln, "root axis needs one Euler order, e.g. XYZ")
                root_axis_order, root_axis_line = toks[1].lower(), ln
            elif key == "orientation":
                root_orient = _floats(toks[1:], path, ln, 3)
                root_axis_line = root_axis_line or ln
        elif section == ":bonedata":
            if key == "begin":
                cur = {"line": ln, "dof": [], "limits": []}
            elif key == "end":
                if cur is None or "name" not in cur:
                    raise MotionFileError(str(path), ln, "bone block without a name")
                for need in ("direction", "length", "axis"):
                    if need not in cur:
                        raise MotionFileError(str(path), cur["line"], f"bone {cur['name']!r} has no {need}")
                raw_bones[cur["name"]] = cur
                cur = None
            elif cur is None:
                raise MotionFileError(str(path), ln, f"{toks[0]!r} outside a begin/end bone block")
            elif key == "name":
                if len(toks) != 2:
                    raise MotionFileError(str(path), ln, "a bone name is one word")
                _check_bone_name(toks[1], path, ln)
                if toks[1] in raw_bones:
                    raise MotionFileError(str(path), ln, f"bone {toks[1]!r} defined twice")
                cur["name"] = toks[1]
            elif key == "direction":
                cur["direction"] = _floats(toks[1:], path, ln, 3)
            elif key == "length":
                cur["length"] = _floats(toks[1:2], path, ln, 1)[0]
            elif key == "axis":
                if len(toks) != 5:
                    raise MotionFileError(str(path), ln, "axis needs three angles and an order")
                cur["axis"] = (_floats(toks[1:4], path, ln, 3), toks[4], ln)
            elif key == "dof":
                dofs = [t.lower() for t in toks[1:]]
                bad = [d for d in dofs if d not in _ROT_DOFS]
                if bad:
                    raise MotionFileError(str(path), ln, f"unsupported bone DOF {bad} (only rx, ry, rz)")
                if len(set(dofs)) != len(dofs):
                    raise MotionFileError(str(path), ln, f"a DOF listed twice: {toks[1:]}")
                cur["dof"] = dofs
            elif key == "limits":
                text = " ".join(toks[1:])
                # continuation lines hold only "(lo hi)" pairs; never swallow the next keyword
                while text.count("(") < len(cur["dof"]) and i < len(lines) and lines[i].lstrip().startswith("("):
                    text += " " + lines[i]
                    i += 1
                pairs = re.findall(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)", text)
                if len(pairs) != len(cur["dof"]):
                    raise MotionFileError(str(path), ln, f"{len(pairs)} limits for {len(cur['dof'])} DOF")
                try:
                    limits = [(float(a), float(b)) for a, b in pairs]
                except ValueError as e:
                    raise MotionFileError(str(path), ln, f"bad limits {text!r}") from e
                # (-inf inf) is the Acclaim spelling of "no limit" (its spec's example; 3ds Max writes it)
                if any(math.isnan(v) or (math.isfinite(v) and abs(v) > MAX_ABS_VALUE) for pair in limits for v in pair):
                    raise MotionFileError(str(path), ln, f"NaN limits or beyond +-{MAX_ABS_VALUE:g}: {text!r}")
                if any(lo > hi for lo, hi in limits):
                    raise MotionFileError(str(path), ln, f"a lower limit above its upper limit: {text!r}")
                cur["limits"] = limits
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                continue
            hierarchy.setdefault(toks[0], []).extend(toks[1:])
            hierarchy_line.setdefault(toks[0], ln)
    if not raw_bones:
        raise MotionFileError(str(path), None, "no :bonedata found (not an ASF file?)")
    if not root_order:
        raise MotionFileError(str(path), None, "no root order found")
    if not hierarchy:
        raise MotionFileError(str(path), None, "no :hierarchy found")

    to_m = INCH / length_unit
    to_rad = np.pi / 180.0 if angle_unit == "deg" else 1.0
    parent_of: dict[str, str | None] = {}
    for parent, children in hierarchy.items():
        hl = hierarchy_line[parent]
        if parent != "root" and parent not in raw_bones:
            raise MotionFileError(str(path), hl, f"hierarchy names unknown bone {parent!r}")
        for c in children:
            if c not in raw_bones:
                raise MotionFileError(str(path), hl, f"hierarchy names unknown bone {c!r}")
            if c in parent_of:
                raise MotionFileError(str(path), hl, f"bone {c!r} has two parents in the hierarchy")
            parent_of[c] = None if parent == "root" else parent
    # topological order: walk from the root in hierarchy order; one parent per bone makes it a
    # tree, so this ends, and bones on a cycle are never reached (reported as not in the hierarchy)
    order: list[str] = []
    stack = list(reversed(hierarchy.get("root", [])))
    while stack:
        b = stack.pop()
        order.append(b)
        stack.extend(reversed(hierarchy.get(b, [])))
    unattached = sorted(set(raw_bones) - set(order))
    if unattached:
        raise MotionFileError(str(path), None, f"bones not in the hierarchy: {unattached}")

    bones = []
    for name in order:
        rb = raw_bones[name]
        d = np.asarray(rb["direction"], dtype=float)
        nd = np.linalg.norm(d)
        if nd < 1e-9:
            raise MotionFileError(str(path), rb["line"], f"bone {name!r} has a zero direction")
        end_src = rb["length"] * to_m * d / nd
        parent = parent_of[name]
        if parent is None:
            offset_src = np.zeros(3)
        else:
            pb = raw_bones[parent]
            pd = np.asarray(pb["direction"], dtype=float)
            offset_src = pb["length"] * to_m * pd / np.linalg.norm(pd)
        ang, ax_order, ax_line = rb["axis"]
        c_src = _axis_matrix(ang, ax_order, to_rad, path, ax_line)
        dofs = tuple(_ROT_DOFS[x] for x in rb["dof"])
        limits = {_ROT_DOFS[x]: (lo * to_rad, hi * to_rad) for x, (lo, hi) in zip(rb["dof"], rb["limits"],
                                                                                     strict=False)
                  if math.isfinite(lo) or math.isfinite(hi)}  # (-inf inf): that DOF has no limit
        bones.append(Bone(
            name=name, parent=parent,
            offset=Y_UP_TO_Z_UP @ offset_src,
            axis=Y_UP_TO_Z_UP @ c_src,
            dofs=dofs, limits=limits,
            end_offset=Y_UP_TO_Z_UP @ end_src,
        ))
    skel = Skeleton(name=path.stem, bones=tuple(bones), source=str(path))
    root_axis = _axis_matrix(root_orient, root_axis_order, to_rad, path, root_axis_line)
    dof_names = {n: raw_bones[n]["dof"] for n in order}
    return AsfSkeleton(skel, root_order, root_axis, dof_names, to_m, to_rad)


def find_asf(amc_path: Path) -> Path:
    """The ASF beside an AMC: ``HDM_bd_xxx.amc`` → ``HDM_bd.asf``, else the only ASF in the folder."""
    m = re.match(r"^(HDM_[A-Za-z]+)_", amc_path.name)
    if m and (amc_path.parent / f"{m.group(1)}.asf").is_file():
        return amc_path.parent / f"{m.group(1)}.asf"
    prefix = amc_path.name.split("_")[0]
    cands = sorted(amc_path.parent.glob("*.asf"))
    same = [c for c in cands if c.stem == prefix]
    if same:
        return same[0]
    if len(cands) == 1:
        return cands[0]
    raise FileNotFoundError(
        f"no ASF skeleton found for {amc_path} ({len(cands)} candidates); pass asf=... explicitly "
        "(CLI: --asf FILE.asf)")


_HDM05_NAME = re.compile(r"^HDM_[A-Za-z]+_.+_(\d+)\.amc$", flags=re.IGNORECASE)
log = logging.getLogger(__name__)
_WARNED_RATE: set[Path] = set()  # folders whose AMC files were read at the default rate (warned once each)


def _fps_from_name(path: Path) -> float | None:
    """The rate in an HDM05 name (``HDM_dg_grabHighR_012_120.amc``); other names say nothing (CMU's
    ``07_12.amc`` is subject 7, trial 12)."""
    m = _HDM05_NAME.match(path.name)
    return float(m.group(1)) if m and 10 <= int(m.group(1)) <= 1000 else None


class AmcHeader:
    """What an AMC says about itself before its first frame: ``:SAMPLES-PER-SECOND n`` and
    ``:DEGREES`` / ``:RADIANS`` (its angles' unit, which then wins over the ASF's ``angle``)."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.fps: float | None = None
        self.angle: str | None = None
        self.angle_line: int | None = None
        for ln, raw in enumerate(lines, 1):
            toks = raw.split()
            if not toks or toks[0].startswith("#"):
                continue
            if not toks[0].startswith(":"):
                break  # the first frame
            key = toks[0].lower()
            if key in (":degrees", ":radians"):
                self.angle, self.angle_line = key[1:4], ln
            elif key == ":samples-per-second":
                fps = _floats(toks[1:2], path, ln, 1)[0]
                if not 0 < fps <= 100000:
                    raise MotionFileError(str(path), ln, f"samples per second must be in (0, 100000], got {fps:g}")
                self.fps = fps


def _amc_fps(path: Path, fps: float | None, header: AmcHeader) -> float:
    """``fps`` if given, else the file's ``:SAMPLES-PER-SECOND``, an HDM05 name's, or 120 Hz with a warning."""
    if fps is not None:
        fps = check_fps(fps)
        said = header.fps if header.fps is not None else _fps_from_name(path)
        if said is not None and abs(fps - said) > 1e-6 * said:
            log.warning("%s: read at the %g Hz given, not the %g Hz its %s says", path, fps, said,
                        ":SAMPLES-PER-SECOND line" if header.fps is not None else "name")
        return fps
    if header.fps is not None:
        return header.fps
    named = _fps_from_name(path)
    if named is not None:
        return named
    if path.parent not in _WARNED_RATE:  # once per folder: a CMU subject has dozens of such files
        _WARNED_RATE.add(path.parent)
        log.warning("%s: an AMC file does not carry its frame rate; read at %g Hz, Acclaim's and CMU's rate, as "
                    "is every such file of its folder (give the rate with fps=..., CLI --file-fps, or a "
                    ":SAMPLES-PER-SECOND line)", path, DEFAULT_AMC_FPS)
    return DEFAULT_AMC_FPS


def read_amc(path: str | Path, asf: str | Path | None = None, fps: float | None = None) -> Motion:
    """Read an AMC motion with its ASF skeleton into a :class:`Motion` (Z up, metres, radians).

    ``fps``: the AMC's frame rate; by default its ``:SAMPLES-PER-SECOND`` line, else the ``_120`` suffix
    of HDM05 names, else 120 Hz (the Acclaim and CMU rate) with a warning. Angles are in the unit of the
    AMC's ``:DEGREES`` / ``:RADIANS`` line where it has one, else the ASF's ``angle``. Frame numbers may
    start anywhere (a clip cut from a longer take) but must then count up by one.
    """
    path = Path(path)
    check_file(path, "AMC")
    asf_path = Path(asf) if asf is not None else find_asf(path)
    sk = read_asf(asf_path)
    lines = read_lines(path)
    header = AmcHeader(path, lines)
    fps = _amc_fps(path, fps, header)
    if header.angle is not None:
        to_rad = np.pi / 180.0 if header.angle == "deg" else 1.0
        if to_rad != sk.to_radians:
            log.warning("%s: angles read in %s (the AMC's line %d), not in the ASF's %s", path,
                        "degrees" if header.angle == "deg" else "radians", header.angle_line,
                        "degrees" if sk.to_radians != 1.0 else "radians")
            sk = AsfSkeleton(sk.skeleton, sk.root_order, sk.root_axis, sk.dof_names, sk.to_metres, to_rad)
    bones_with_dof = [b for b in sk.skeleton.bones if b.dofs]
    needed = {"root": len(sk.root_order), **{b.name: len(b.dofs) for b in bones_with_dof}}
    known = {"root"} | set(sk.skeleton.bone_names)

    fast = _parse_amc_fast(lines, needed, known)
    if fast is not None:
        return _frames_to_motion(sk, fast, fps, str(path))

    # careful line-by-line pass: accepts any valid layout and names the line of any error
    frames: list[dict[str, list[float]]] = []
    cur: dict[str, list[float]] | None = None
    cur_line = 0
    needed_keys = needed.keys()
    spath = str(path)

    def close(frame: dict | None, line: int) -> None:
        if frame is None:
            return
        if not needed_keys <= frame.keys():
            missing = [k for k in needed if k not in frame]
            raise MotionFileError(spath, line, f"frame {len(frames) + 1} is missing {missing} (truncated?)")
        frames.append(frame)

    # hot loop (HDM05: ~70k frames, 2M lines): plain Python, no numpy call per line
    big = MAX_ABS_VALUE
    first: int | None = None  # the first frame's number
    for ln, raw in enumerate(lines, 1):
        toks = raw.split()
        if not toks:
            continue
        name = toks[0]
        if name[0] in "#:":
            continue
        if len(toks) == 1 and name.isdigit():
            close(cur, cur_line)
            if first is None:  # any start (a clip cut from a longer take), then one more each frame
                if not (name.isascii() and len(name) <= 12):  # no int() of '\xb2' (isdigit) or of 5000 digits
                    raise MotionFileError(spath, ln, f"bad frame number {name!r}")
                first = int(name)
            expected = str(first + len(frames))
            if (name.lstrip("0") or "0") != expected:
                raise MotionFileError(spath, ln, f"frame number {name}, expected {expected}")
            cur, cur_line = {}, ln
            continue
        if cur is None:
            raise MotionFileError(spath, ln, f"data before the first frame number: {raw.strip()!r}")
        n = needed.get(name)
        if n is None:
            if name not in known:
                raise MotionFileError(spath, ln, f"unknown bone {name!r} for skeleton {asf_path.name}")
            n = 0
        if name in cur:
            raise MotionFileError(spath, ln, f"bone {name!r} given twice in frame {len(frames) + 1}")
        if len(toks) - 1 != n:
            raise MotionFileError(spath, ln, f"bone {name!r}: expected {n} numbers, got {len(toks) - 1}")
        try:
            vals = [float(t) for t in toks[1:]]
        except ValueError as e:
            raise MotionFileError(spath, ln, f"expected numbers, got {' '.join(toks[1:])!r}") from e
        if not all(-big <= v <= big for v in vals):  # False for nan and inf too
            raise MotionFileError(spath, ln, f"non-finite number or beyond +-{big:g} in {raw.strip()!r}")
        cur[name] = vals
    close(cur, cur_line if cur is not None else len(lines))
    if not frames:
        raise MotionFileError(str(path), None, "no frames found (empty or not an AMC file?)")
    values = {k: np.asarray([f[k] for f in frames], dtype=float).reshape(len(frames), n)
              for k, n in needed.items()}
    return _frames_to_motion(sk, values, fps, str(path))


def _parse_amc_fast(lines: list[str], needed: dict[str, int], known: set[str]) -> dict[str, np.ndarray] | None:
    """Vectorised AMC parse for the common rigid layout (same bone lines in the same order each frame).

    Returns per-bone value arrays [N, k] (file DOF order, file units), or ``None`` when anything
    deviates from that layout or from what the careful parser would accept; the caller then
    runs the careful parser, which reports the exact error line. So this only changes speed.
    """
    start = 0
    while start < len(lines) and (not lines[start].split() or lines[start].lstrip()[0] in "#:"):
        start += 1
    data = [ln for ln in lines[start:] if ln and not ln.isspace()]
    if not data or not (data[0].strip().isascii() and data[0].strip().isdigit() and len(data[0].strip()) <= 12):
        return None
    first = int(data[0].strip())
    width = 1  # lines per frame, from the first frame
    while width < len(data) and not data[width].strip().isdigit():
        width += 1
    names = [data[j].split(None, 1)[0] for j in range(1, width)]
    if (len(set(names)) != len(names) or not set(names) <= known or not needed.keys() <= set(names)
            or len(data) % width):
        return None
    n_frames = len(data) // width
    grid = np.asarray(data, dtype=object).reshape(n_frames, width)
    if " ".join(grid[:, 0]).split() != [str(i) for i in range(first, first + n_frames)]:
        return None
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(names, start=1):
        k = needed.get(name, 0)
        toks = " ".join(grid[:, j]).split()
        # every line starts with a name and names are not numbers, so a name at every (k+1)-th
        # token and the right total mean every line holds exactly the name and k values
        if len(toks) != n_frames * (k + 1) or toks[:: k + 1].count(name) != n_frames:
            return None
        try:
            vals = np.asarray(toks, dtype=object).reshape(n_frames, k + 1)[:, 1:].astype(float)
        except ValueError:
            return None
        if not np.all(np.abs(vals) <= MAX_ABS_VALUE):
            return None
        if name in needed:
            out[name] = vals
    return out


def _frames_to_motion(sk: AsfSkeleton, values: dict[str, np.ndarray], fps: float, source: str) -> Motion:
    """Per-bone AMC values [N, k] (file DOF order, file units) to a Z-up, metric :class:`Motion`."""
    root = values["root"]
    n = root.shape[0]
    translation = np.zeros((n, 3))
    for axis, a in enumerate(("tx", "ty", "tz")):
        if a in sk.root_order:
            translation[:, axis] = root[:, sk.root_order.index(a)] * sk.to_metres
    rot_cols = [j for j, a in enumerate(sk.root_order) if a.startswith("r")]
    rot_order = "".join(sk.root_order[j][1] for j in rot_cols)
    m_root = euler_to_matrix(root[:, rot_cols] * sk.to_radians, rot_order)
    c = sk.root_axis
    r_world = Y_UP_TO_Z_UP @ c @ m_root @ c.T @ Y_UP_TO_Z_UP.T
    euler = {b.name: values[b.name] * sk.to_radians for b in sk.skeleton.bones if b.dofs}  # file dof order
    return motion_from_euler(sk.skeleton, fps, translation @ Y_UP_TO_Z_UP.T, r_world, euler, source)
