"""Data loading: HDM05 ASF/AMC and CMU BVH against independent reimplementations, units, angles,
state layout, resampling and corrupt-file handling.

The reference FK in this file is deliberately written from scratch (hand-written rotation matrices,
its own minimal parsers), so a convention error in the loaders cannot cancel out.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from _data import require_data
from scipy.spatial.transform import Rotation, Slerp

from trajopt_nlp.data import Motion, MotionFileError, Skeleton, StateBlock, StateLayout, asf_amc, load_motion
from trajopt_nlp.data.asf_amc import read_amc, read_asf
from trajopt_nlp.data.bvh import UNIT_SCALES, read_bvh
from trajopt_nlp.kinematics.skeleton_fk import skeleton_fk
from trajopt_nlp.rotations import Y_UP_TO_Z_UP, make_rotvec_continuous, matrix_to_rotvec

ACTORS = ("bd", "bk", "dg", "mm", "tr")
N_HDM05_CLIPS = 287
CMU_SCALE = 0.0254 / 0.45  # CMU's ASF length unit (inches / 0.45), in metres
FEET = ("lfoot", "ltoes", "rfoot", "rtoes")
GRAB = "hdm05/mm/HDM_mm_grabHighR_017_120.amc"

# ----------------------------------------------------------------------------- independent helpers


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_ELEM = {"x": _rx, "y": _ry, "z": _rz}


def _euler2mat_xyz(deg: np.ndarray) -> np.ndarray:
    """CalciferZh / transforms3d 'sxyz': R = Rz @ Ry @ Rx, degrees."""
    x, y, z = np.deg2rad(deg)
    return _rz(z) @ _ry(y) @ _rx(x)


def _mini_asf(path: Path) -> dict:
    """Just enough of ASF for FK: units, root order/orientation, bones and hierarchy (source units)."""
    out: dict = {"bones": {}, "children": {}, "length": 1.0}
    section, cur = None, None
    for line in path.read_text(encoding="latin-1").splitlines():
        t = line.split()
        if not t or t[0].startswith("#"):
            continue
        if t[0].startswith(":"):
            section = t[0]
            continue
        if section == ":units" and t[0] == "length":
            out["length"] = float(t[1])
        elif section == ":root" and t[0] == "order":
            out["root_order"] = [x.lower() for x in t[1:]]
        elif section == ":root" and t[0] == "orientation":
            out["root_orient"] = np.array([float(x) for x in t[1:4]])
        elif section == ":bonedata":
            if t[0] == "begin":
                cur = {"dof": []}
            elif t[0] == "end":
                out["bones"][cur["name"]] = cur
            elif t[0] == "name":
                cur["name"] = t[1]
            elif t[0] == "direction":
                cur["direction"] = np.array([float(x) for x in t[1:4]])
            elif t[0] == "length":
                cur["length"] = float(t[1])
            elif t[0] == "axis":
                assert t[4].upper() == "XYZ"
                cur["C"] = _euler2mat_xyz(np.array([float(x) for x in t[1:4]]))
            elif t[0] == "dof":
                cur["dof"] = [x.lower() for x in t[1:]]
        elif section == ":hierarchy" and t[0] not in ("begin", "end"):
            out["children"][t[0]] = t[1:]
    assert out["root_order"] == ["tx", "ty", "tz", "rx", "ry", "rz"]
    for b in out["bones"].values():
        # CalciferZh places values by axis (x, y, z) and applies Rz Ry Rx; that is the Acclaim
        # (extrinsic, listed-order) chain only when the dofs are listed in x, y, z order
        assert b["dof"] == sorted(b["dof"]), b
    return out


def _mini_amc(path: Path) -> list[dict[str, np.ndarray]]:
    frames: list[dict[str, np.ndarray]] = []
    for line in path.read_text(encoding="latin-1").splitlines():
        t = line.split()
        if not t or t[0][0] in "#:":
            continue
        if len(t) == 1 and t[0].isdigit():
            frames.append({})
        else:
            frames[-1][t[0]] = np.array([float(x) for x in t[1:]])
    return frames


def _mini_amc_fk(asf: dict, frame: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Bone end points in source units (Y up): matrix = parent @ C @ M @ C^-1, end = parent_end + l R d."""
    root = frame["root"]
    c_root = _euler2mat_xyz(asf["root_orient"])
    mats = {"root": c_root @ _euler2mat_xyz(root[3:6]) @ np.linalg.inv(c_root)}
    ends = {"root": root[0:3]}
    stack = ["root"]
    while stack:
        parent = stack.pop()
        for name in asf["children"].get(parent, []):
            b = asf["bones"][name]
            rot = np.zeros(3)
            for k, d in enumerate(b["dof"]):
                rot["xyz".index(d[1])] = frame[name][k]
            mats[name] = mats[parent] @ b["C"] @ _euler2mat_xyz(rot) @ np.linalg.inv(b["C"])
            ends[name] = ends[parent] + b["length"] * mats[name] @ (b["direction"] / np.linalg.norm(b["direction"]))
            stack.append(name)
    return ends


def _mini_bvh(path: Path) -> tuple[list[dict], np.ndarray]:
    """Joints (name, parent index, offset, channels, end site) and the [N, C] frame values."""
    text = path.read_text()
    head, motion = re.split(r"^\s*MOTION\s*$", text, maxsplit=1, flags=re.M)
    toks = head.split()
    joints: list[dict] = []
    stack: list[int] = []
    i = 1  # skip HIERARCHY
    while i < len(toks):
        t = toks[i]
        if t in ("ROOT", "JOINT"):
            joints.append({"name": toks[i + 1], "parent": stack[-1] if stack else None, "channels": [],
                           "end": None})
            i += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            off = np.array([float(x) for x in toks[i + 1:i + 4]])
            if toks[i - 3] == "Site" or toks[i - 2] == "Site":
                joints[stack[-1]]["end"] = off
            else:
                joints[stack[-1]]["offset"] = off
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            joints[stack[-1]]["channels"] = toks[i + 2:i + 2 + n]
            i += 2 + n
        elif t == "End":  # End Site { OFFSET ... }: the brace opens no joint
            i += 3
            stack.append(stack[-1])
        else:
            raise AssertionError(f"unexpected token {t!r}")
    lines = [ln for ln in motion.splitlines() if ln.strip()]
    values = np.array([[float(x) for x in ln.split()] for ln in lines[2:]])
    return joints, values


def _mini_bvh_fk(joints: list[dict], row: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Textbook BVH FK in file units: local R = product of the channel rotations in listed order."""
    pos: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    ends: dict[str, np.ndarray] = {}
    col = 0
    for j in joints:
        r_local = np.eye(3)
        p_local = j["offset"].copy()
        for ch in j["channels"]:
            v = row[col]
            col += 1
            if ch.endswith("rotation"):
                r_local = r_local @ _ELEM[ch[0].lower()](np.deg2rad(v))
            else:
                p_local["XYZ".index(ch[0])] += v
        if j["parent"] is None:
            pos[j["name"]], rot[j["name"]] = p_local, r_local
        else:
            pn = joints[j["parent"]]["name"]
            pos[j["name"]] = pos[pn] + rot[pn] @ p_local
            rot[j["name"]] = rot[pn] @ r_local
        if j["end"] is not None:
            ends[j["name"]] = pos[j["name"]] + rot[j["name"]] @ j["end"]
    return pos, ends


def _count_amc_frames(path: Path) -> int:
    """Frame-number lines (a lone integer), counted straight from the bytes."""
    return len(re.findall(rb"^[ \t]*\d+[ \t]*\r?$", path.read_bytes(), flags=re.M))


def _rot_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude()


def _all_points(skeleton: Skeleton, states: np.ndarray) -> tuple[dict, dict, np.ndarray]:
    joints, tips = skeleton_fk(skeleton, states)
    pts = np.stack([*joints.values(), *tips.values()], axis=1)  # [N, P, 3]
    return joints, tips, pts


# ----------------------------------------------------------------------------- HDM05: all clips


@pytest.fixture(scope="module")
def hdm05() -> dict[Path, Motion]:
    root = require_data("hdm05")
    paths = sorted(root.glob("*/*.amc"))
    t0 = time.perf_counter()
    motions = {p: read_amc(p) for p in paths}
    dt = time.perf_counter() - t0
    n_frames = sum(len(m) for m in motions.values())
    print(f"\nloaded {len(motions)} HDM05 clips ({n_frames} frames) in {dt:.2f} s")
    return motions


def test_all_hdm05_clips_load(hdm05: dict[Path, Motion], record_property) -> None:
    assert len(hdm05) == N_HDM05_CLIPS
    assert {p.parent.name for p in hdm05} == set(ACTORS)
    record_property("hdm05_clips", len(hdm05))


def test_hdm05_frame_counts_fps_and_dims(hdm05: dict[Path, Motion]) -> None:
    for p, m in hdm05.items():
        assert len(m) == _count_amc_frames(p), p
        assert m.fps == 120.0
        assert m.states.shape == (len(m), m.skeleton.layout().dim)
        assert np.all(np.isfinite(m.states))


def test_hdm05_dof_blocks_match_the_asf() -> None:
    for actor in ACTORS:
        path = require_data(f"hdm05/{actor}/HDM_{actor}.asf")
        text = path.read_text(encoding="latin-1")
        # independent count: each bone's "dof" line in the file
        dof = {m.group(1): len(m.group(2).split())
               for m in re.finditer(r"name\s+(\S+)\s+(?:(?!end\b).)*?dof\s+([^\n]+)", text, flags=re.S)}
        layout = read_asf(path).skeleton.layout()
        assert layout.dim == 6 + sum(dof.values())
        for name, n in dof.items():
            assert layout.block(name).size == n
            assert layout.block(name).kind == ("rotvec" if n == 3 else "angles")
        assert layout.block("rtibia").size == 1 and layout.block("rtibia").axes == ("x",)
        assert layout.block("rfoot").size == 2 and layout.block("rfoot").axes == ("x", "z")
        assert layout.block("rclavicle").size == 2 and layout.block("rclavicle").axes == ("y", "z")
        assert layout.block("rhumerus").kind == "rotvec"
        with pytest.raises(KeyError):
            layout.block("lhipjoint")  # 0 DOF: no state entries


# ----------------------------------------------------------------------------- units


@pytest.mark.parametrize("actor", ACTORS)
def test_hdm05_units(actor: str) -> None:
    sk = read_asf(require_data(f"hdm05/{actor}/HDM_{actor}.asf")).skeleton
    for femur in ("lfemur", "rfemur"):
        assert 0.35 <= sk.bone(femur).length <= 0.5
    rest = sk.rest_positions()
    pts = np.array([rest[b.name] + (0 if b.end_offset is None else b.end_offset) for b in sk.bones])
    assert 1.5 <= np.ptp(pts[:, 2]) <= 2.0  # rest pose (T-pose): Z extent is the body height
    # a standing frame: the first frame of a right-hand reach
    clip = sorted(require_data(f"hdm05/{actor}").glob("*grabHighR*.amc"))[0]
    m = read_amc(clip)
    joints, tips = skeleton_fk(m.skeleton, m.states[:1])
    feet = min(tips[f][0, 2] for f in FEET)
    assert -0.05 <= feet <= 0.12  # feet near the floor (z = 0)
    assert 1.5 <= tips["head"][0, 2] - feet <= 2.0
    assert 0.8 <= joints["base"][0, 2] <= 1.1
    assert tips["head"][0, 2] > joints["base"][0, 2] + 0.4


# ----------------------------------------------------------------------------- angles


def test_amc_matches_independent_fk() -> None:
    amc = require_data(GRAB)
    asf_path = require_data("hdm05/mm/HDM_mm.asf")
    asf = _mini_asf(asf_path)
    frames = _mini_amc(amc)
    m = read_amc(amc)
    assert len(frames) == len(m)
    _, tips = skeleton_fk(m.skeleton, m.states)
    to_m = 0.0254 / asf["length"]
    idx = range(0, len(m), 7)
    worst = 0.0
    for i in idx:
        ends = _mini_amc_fk(asf, frames[i])
        for name in asf["bones"]:
            ref = Y_UP_TO_Z_UP @ ends[name] * to_m
            worst = max(worst, float(np.abs(tips[name][i] - ref).max()))
    assert worst < 1e-9, worst
    # and the convention constant itself: +90 deg about X, Y-up source to Z-up world
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ [0, 0, 1], [0, -1, 0], atol=1e-15)


_ASF = """\
# synthetic test skeleton
:version 1.10
:name synthetic
:units
  mass 1.0
  length 0.45
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name hip
     direction 0.2 -1 0.1
     length 7
     axis 10 20 30 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 7
     axis 0 0 20 XYZ
    dof rx
    limits (-10.0 170.0)
  end
  begin
     id 3
     name foot
     direction 0 -0.3 1
     length 2
     axis -90 0 20 XYZ
    dof rx rz
    limits {limits_foot}
  end
  begin
     id 4
     name spine
     direction 0 1 0
     length 8
     axis 0 0 0 XYZ
  end
  begin
     id 5
     name neck
     direction 0.1 1 0
     length 3
     axis 5 0 0 XYZ
    dof rx ry rz
    limits (-60 60) (-60 60) (-60 60)
  end
:hierarchy
  begin
    root hip spine
    hip shin
    shin foot
    spine neck
  end
"""

_AMC_FRAMES = [  # root(6) hip(3) shin(1) foot(2) neck(3), degrees; beyond +-180 on purpose
    [1.0, 17.0, -2.0, -566.9, 168.3, 173.4, 370.0, -200.0, 540.0, 170.0, 268.7, -190.0, 407.9, 10.0, -359.0],
    [1.1, 17.1, -2.1, -565.0, 170.0, 175.0, 372.0, -198.0, 543.0, 179.0, 271.0, -185.0, 410.0, 12.0, -357.0],
    [1.2, 17.2, -2.2, -563.0, 172.0, 178.0, 374.0, -196.0, 546.0, 181.0, 274.0, -180.0, 412.0, 14.0, -355.0],
    [1.3, 17.3, -2.3, -561.0, 175.0, 181.0, 376.0, -194.0, 549.0, 190.0, 277.0, -175.0, 414.0, 16.0, -353.0],
]
_AMC_BONES = [("root", 6), ("hip", 3), ("shin", 1), ("foot", 2), ("neck", 3)]


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _amc_text(frames: list[list[float]], wrap: bool = False, order=None) -> str:
    out = ["# synthetic", ":FULLY-SPECIFIED", ":DEGREES"]
    for i, row in enumerate(frames, start=1):
        out.append(str(i))
        k = 0
        lines = []
        for name, n in _AMC_BONES:
            vals = row[k:k + n]
            if wrap and name != "root":
                vals = [_wrap_deg(v) for v in vals]
            if wrap and name == "root":
                vals = vals[:3] + [_wrap_deg(v) for v in vals[3:]]
            lines.append(f"{name} " + " ".join(f"{v:.6f}" for v in vals))
            k += n
        out += [lines[j] for j in (order or range(len(lines)))]
    return "\n".join(out) + "\n"


@pytest.fixture()
def synth(tmp_path: Path) -> dict[str, Path]:
    asf = tmp_path / "synth.asf"
    asf.write_text(_ASF.format(limits_foot="(-45.0 90.0)\n           (-70.0 20.0)"))
    amc = tmp_path / "synth_120.amc"
    amc.write_text(_amc_text(_AMC_FRAMES))
    return {"asf": asf, "amc": amc, "dir": tmp_path}


def test_amc_angles_beyond_180_equal_wrapped(synth: dict[str, Path]) -> None:
    wrapped = synth["dir"] / "wrapped_120.amc"
    wrapped.write_text(_amc_text(_AMC_FRAMES, wrap=True))
    a = read_amc(synth["amc"], asf=synth["asf"])
    b = read_amc(wrapped, asf=synth["asf"])
    assert len(a) == len(b) == len(_AMC_FRAMES)
    _, _, pa = _all_points(a.skeleton, a.states)
    _, _, pb = _all_points(b.skeleton, b.states)
    assert np.abs(pa - pb).max() < 1e-9
    # and both equal the independent FK of the raw (unwrapped) angles
    ref_asf = _mini_asf(synth["asf"])
    _, tips = skeleton_fk(a.skeleton, a.states)
    for i, frame in enumerate(_mini_amc(synth["amc"])):
        ends = _mini_amc_fk(ref_asf, frame)
        for name in ref_asf["bones"]:
            np.testing.assert_allclose(tips[name][i], Y_UP_TO_Z_UP @ ends[name] * 0.0254 / 0.45, atol=1e-9)
    # 1-/2-DOF angles: the same representative whatever the file wrote, first frame in (-pi, pi],
    # and continuous across +-180 deg (shin goes 170, 179, 181, 190)
    for name in ("shin", "foot"):
        blk = a.layout.block(name)
        np.testing.assert_allclose(a.states[:, blk.slice], b.states[:, blk.slice], atol=1e-12)
        assert np.all(np.abs(a.states[0, blk.slice]) <= np.pi)
        assert np.abs(np.diff(a.states[:, blk.slice], axis=0)).max() < 0.3
    np.testing.assert_allclose(a.states[:, a.layout.block("shin").slice].ravel(),
                               np.deg2rad([170.0, 179.0, 181.0, 190.0]), atol=1e-12)
    for blk in a.layout.blocks:
        if blk.kind == "rotvec":
            assert np.linalg.norm(np.diff(a.states[:, blk.slice], axis=0), axis=1).max() < 0.3


def test_amc_fast_and_careful_parsers_agree(synth: dict[str, Path], monkeypatch) -> None:
    """The vectorised parser is a shortcut only: same result as the line-by-line one."""
    amc = require_data(GRAB)
    fast = read_amc(amc)
    # a valid file the fast path cannot take (bone order changes, a comment inside)
    shuffled = synth["dir"] / "shuffled_120.amc"
    text = _amc_text(_AMC_FRAMES, order=[4, 3, 2, 1, 0]).replace("\n2\n", "\n# comment\n2\n")
    shuffled.write_text(text)
    s1 = read_amc(shuffled, asf=synth["asf"])
    s0 = read_amc(synth["amc"], asf=synth["asf"])
    np.testing.assert_array_equal(s1.states, s0.states)
    monkeypatch.setattr(asf_amc, "_parse_amc_fast", lambda *a: None)
    np.testing.assert_array_equal(read_amc(amc).states, fast.states)
    np.testing.assert_array_equal(read_amc(synth["amc"], asf=synth["asf"]).states, s0.states)


# ----------------------------------------------------------------------------- BVH


def test_bvh_cmu_loads_upright_walking() -> None:
    path = require_data("cmu/131_01.bvh")
    header = re.search(r"Frames:\s*(\d+)", path.read_text()).group(1)
    m = read_bvh(path)
    assert len(m) == int(header) == 994
    assert m.fps == 120.0
    assert m.layout.dim == 6 + 3 * len([b for b in m.skeleton.bones if b.dofs])
    joints, tips, pts = _all_points(m.skeleton, m.states)
    lowest = pts[:, :, 2].min(axis=1)
    assert np.all(lowest > -0.1) and np.all(lowest < 0.15)  # something always on the floor
    feet = np.minimum(tips["LeftToe"][:, 2], tips["RightToe"][:, 2])
    assert np.all(feet < 0.15)
    height = tips["Head"][0, 2] - lowest[0]
    assert 1.3 <= height <= 2.0, height
    assert np.all(tips["Head"][:, 2] > joints["base"][:, 2])
    assert np.all(joints["base"][:, 2] > joints["LeftKnee"][:, 2])
    assert 0.8 <= joints["base"][0, 2] <= 1.1
    # walks: the base travels more than a metre horizontally
    assert np.linalg.norm(joints["base"][-1, :2] - joints["base"][0, :2]) > 1.0
    # auto units chose CMU's unit (not metres as the data README claims)
    np.testing.assert_array_equal(read_bvh(path, units="cmu").states, m.states)
    big = read_bvh(path, units="m")
    np.testing.assert_allclose(big.states[:, :3], m.states[:, :3] / CMU_SCALE, rtol=1e-12)
    np.testing.assert_allclose(big.skeleton.bone("LeftKnee").offset,
                               m.skeleton.bone("LeftKnee").offset / CMU_SCALE, rtol=1e-12)


def test_bvh_matches_independent_fk() -> None:
    path = require_data("cmu/131_01.bvh")
    joints_ref, values = _mini_bvh(path)
    m = read_bvh(path)
    joints, tips = skeleton_fk(m.skeleton, m.states)
    worst = 0.0
    for i in range(0, len(m), 11):
        pos, ends = _mini_bvh_fk(joints_ref, values[i])
        for j in joints_ref[1:]:
            worst = max(worst, float(np.abs(joints[j["name"]][i] - Y_UP_TO_Z_UP @ pos[j["name"]] * CMU_SCALE).max()))
        for name, e in ends.items():
            worst = max(worst, float(np.abs(tips[name][i] - Y_UP_TO_Z_UP @ e * CMU_SCALE).max()))
        root = joints_ref[0]["name"]
        worst = max(worst, float(np.abs(joints["base"][i] - Y_UP_TO_Z_UP @ pos[root] * CMU_SCALE).max()))
    assert worst < 1e-9, worst


_BVH = """\
HIERARCHY
ROOT Pelvis
{{
  OFFSET 0.5 90.0 -1.0
  CHANNELS 6 Zrotation Xposition Yrotation Yposition Xrotation Zposition
  JOINT Knee
  {{
    OFFSET 10.0 -40.0 2.0
    CHANNELS 2 Xrotation Zrotation
    End Site
    {{
      OFFSET 0.0 -45.0 3.0
    }}
  }}
  JOINT Chest
  {{
    OFFSET 0.0 20.0 0.0
    CHANNELS 3 Yrotation Xrotation Zrotation
    JOINT Fixed
    {{
      OFFSET 0.0 30.0 1.0
      JOINT Head
      {{
        OFFSET 0.0 10.0 0.0
        CHANNELS 1 Yrotation
        End Site
        {{
          OFFSET 0.0 20.0 0.0
        }}
      }}
      JOINT Arm
      {{
        OFFSET 15.0 0.0 0.0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {{
          OFFSET 30.0 0.0 0.0
        }}
      }}
    }}
  }}
{close}
MOTION
Frames: {frames}
Frame Time: 0.0333333
{rows}
"""

_BVH_ROWS = [
    # Pelvis: Zr Xp Yr Yp Xr Zp | Knee: Xr Zr | Chest: Yr Xr Zr | Head: Yr | Arm: Zr Xr Yr
    "10 1.0 200 2.0 -30 3.0  40 170  0 20 -10  200  -90 5 400",
    "12 1.5 205 2.5 -28 3.5  42 179  5 22 -12  210  -92 8 405",
    "14 2.0 210 3.0 -26 4.0  44 181  10 24 -14  220  -94 11 410",
]


def _bvh_text(rows: list[str] | None = None, frames: int | None = None, close: str = "}") -> str:
    rows = _BVH_ROWS if rows is None else rows
    return _BVH.format(rows="\n".join(rows), frames=len(rows) if frames is None else frames, close=close)


def test_bvh_synthetic_channels_orders_and_units(tmp_path: Path) -> None:
    p = tmp_path / "synth.bvh"
    p.write_text(_bvh_text())
    m = read_bvh(p)  # the rest pose is 165 units tall: centimetres
    assert m.fps == 30.0 and len(m) == 3
    sk = m.skeleton
    assert sk.bone("Knee").dofs == ("z", "x") and sk.bone("Chest").dofs == ("z", "x", "y")
    assert sk.bone("Arm").dofs == ("y", "x", "z") and sk.bone("Fixed").dofs == ()
    assert sk.bone("Head").dofs == ("y",)
    assert sk.bone("Knee").parent is None and sk.bone("Head").parent == "Fixed"
    assert sk.bone("Fixed").end_offset is None  # two children, no End Site
    np.testing.assert_allclose(sk.bone("Chest").end_offset, Y_UP_TO_Z_UP @ [0.0, 0.30, 0.01])
    joints_ref, values = _mini_bvh(p)
    joints, tips = skeleton_fk(sk, m.states)
    for i in range(len(m)):
        pos, ends = _mini_bvh_fk(joints_ref, values[i])
        np.testing.assert_allclose(joints["base"][i], Y_UP_TO_Z_UP @ pos["Pelvis"] * 0.01, atol=1e-12)
        for j in joints_ref[1:]:
            np.testing.assert_allclose(joints[j["name"]][i], Y_UP_TO_Z_UP @ pos[j["name"]] * 0.01, atol=1e-12)
        for name, e in ends.items():
            np.testing.assert_allclose(tips[name][i], Y_UP_TO_Z_UP @ e * 0.01, atol=1e-12)
    # angles: continuous across 180 (Head 200, 210, 220 deg starts at -160 deg)
    head = m.states[:, m.layout.block("Head").slice].ravel()
    np.testing.assert_allclose(head, np.deg2rad([-160.0, -150.0, -140.0]), atol=1e-12)
    # explicit units
    np.testing.assert_allclose(read_bvh(p, units=0.01).states, m.states, atol=0)
    np.testing.assert_allclose(read_bvh(p, units="m").states[:, :3], m.states[:, :3] * 100, rtol=1e-12)
    # a size that fits no unit (165 * 0.03 ~ 5 units: 5 m, 5 cm or 0.28 m): ask for one
    tiny = tmp_path / "tiny.bvh"
    tiny.write_text(re.sub(r"OFFSET ([-\d. ]+)", lambda mo: "OFFSET " + " ".join(
        f"{0.03 * float(v):.6f}" for v in mo.group(1).split()), _bvh_text()))
    with pytest.raises(ValueError, match="units"):
        read_bvh(tiny)
    assert read_bvh(tiny, units="m").fps == 30.0
    for bad in ("furlong", -1.0, float("nan")):
        with pytest.raises(ValueError):
            read_bvh(p, units=bad)
    assert UNIT_SCALES["cmu"] == pytest.approx(CMU_SCALE)


@pytest.mark.parametrize("text, fps", [
    (".0083333", 120.0), ("0.008333", 120.0), ("8.3333e-03", 120.0), ("0.0333333", 30.0),
    ("0.0416667", 24.0), ("0.008342", 1 / 0.008342), ("0.03", 1 / 0.03),  # too coarse to snap
])
def test_bvh_fps_from_frame_time(tmp_path: Path, text: str, fps: float) -> None:
    p = tmp_path / "t.bvh"
    p.write_text(_bvh_text().replace("Frame Time: 0.0333333", f"Frame Time: {text}"))
    assert read_bvh(p).fps == pytest.approx(fps, rel=1e-12)


# ----------------------------------------------------------------------------- layout


def test_state_layout_pack_unpack_and_dict_round_trip() -> None:
    sk = read_asf(require_data("hdm05/bd/HDM_bd.asf")).skeleton
    layout = sk.layout()
    rng = np.random.default_rng(0)
    states = rng.normal(size=(4, 5, layout.dim))
    parts = layout.unpack(states)
    assert set(parts) == set(layout.names)
    np.testing.assert_array_equal(layout.pack(parts), states)
    assert len(layout.entry_names()) == layout.dim
    assert layout.angular_mask().sum() == layout.dim - 3
    with pytest.raises(ValueError):
        layout.pack({k: v for k, v in parts.items() if k != "rfoot"})
    with pytest.raises(ValueError):
        layout.unpack(states[..., :-1])
    with pytest.raises(ValueError):
        StateLayout((StateBlock("a", "translation", 0, 3), StateBlock("b", "rotvec", 4, 3)))
    # JSON round trips (as stored in checkpoints)
    layout2 = StateLayout.from_dict(json.loads(json.dumps(layout.to_dict())))
    assert layout2 == layout
    sk2 = Skeleton.from_dict(json.loads(json.dumps(sk.to_dict())))
    assert sk2.same_structure(sk) and sk2.layout() == layout
    for a, b in zip(sk.bones, sk2.bones, strict=True):
        assert a.limits == b.limits and a.name == b.name
        np.testing.assert_array_equal(a.end_offset, b.end_offset)
    m = read_amc(require_data("hdm05/bd/HDM_bd_squat1Reps_001_120.amc"))
    np.testing.assert_array_equal(skeleton_fk(sk2, m.states[:3])[1]["rhand"], skeleton_fk(sk, m.states[:3])[1]["rhand"])


# ----------------------------------------------------------------------------- exp-map continuity


def test_rotvec_continuity_over_one_actor(hdm05: dict[Path, Motion]) -> None:
    """Actor bd: no jump over 1 rad between frames in any exp-map block.

    (bk, dg, mm and tr contain one-frame ~180 deg femur/humerus twist flips in the AMC files
    themselves, e.g. HDM_bk_depositFloorR_007 frame 207, and 1-/2-DOF hand and thumb angles jump
    by 180 deg in places; the loader keeps what the files say, see the next test.)
    """
    clips = [m for p, m in hdm05.items() if p.parent.name == "bd"]
    assert len(clips) > 50
    worst = 0.0
    for m in clips:
        for blk in m.layout.blocks:
            if blk.kind == "rotvec":
                d = np.diff(m.states[:, blk.slice], axis=0)
                worst = max(worst, float(np.linalg.norm(d, axis=1).max()))
    assert worst < 1.0, worst


def test_no_removable_2pi_jumps_in_any_clip(hdm05: dict[Path, Motion]) -> None:
    """Every clip: each exp-map is the one of its 2 pi family closest to the previous frame's,
    and each 1-/2-DOF angle is within pi of the previous frame's."""
    for p, m in hdm05.items():
        for blk in m.layout.blocks:
            x = m.states[:, blk.slice]
            if blk.kind == "rotvec":
                prev, cur = x[:-1], x[1:]
                theta = np.linalg.norm(cur, axis=1, keepdims=True)
                n = np.where(theta > 1e-9, cur / np.maximum(theta, 1e-12), 0.0)
                d0 = np.linalg.norm(cur - prev, axis=1)
                for k in (-1.0, 1.0):
                    dk = np.linalg.norm(cur + 2 * np.pi * k * n - prev, axis=1)
                    assert np.all(d0 <= dk + 1e-9), (p.name, blk.name)
            elif blk.kind == "angles":
                assert np.abs(np.diff(x, axis=0)).max() <= np.pi, (p.name, blk.name)


def test_make_rotvec_continuous_crosses_pi() -> None:
    axis = np.array([1.0, 2.0, -3.0]) / np.sqrt(14.0)
    theta = np.linspace(2.5, 4.5, 41)
    truth = theta[:, None] * axis
    raw = matrix_to_rotvec(Rotation.from_rotvec(truth).as_matrix())
    assert np.linalg.norm(np.diff(raw, axis=0), axis=1).max() > 5.0  # the [0, pi] form jumps
    fixed = make_rotvec_continuous(raw)
    np.testing.assert_allclose(fixed, truth, atol=1e-9)
    # batched [N, B, 3], second sequence crossing 3 pi from far out, third passing through identity
    truth2 = np.stack([truth, (theta + 2 * np.pi)[:, None] * axis[::-1],
                       np.linspace(-0.5, 0.5, 41)[:, None] * axis], axis=1)
    raw2 = matrix_to_rotvec(Rotation.from_rotvec(truth2.reshape(-1, 3)).as_matrix()).reshape(truth2.shape)
    raw2[0] = truth2[0]
    np.testing.assert_allclose(make_rotvec_continuous(raw2), truth2, atol=1e-9)
    assert _rot_dist(fixed, raw).max() < 1e-9


# ----------------------------------------------------------------------------- resampling


def test_resample_integer_decimation() -> None:
    m = read_amc(require_data(GRAB))
    r = m.resample(24.0)
    assert r.fps == 24.0
    assert len(r) == (len(m) - 1) // 5 + 1
    np.testing.assert_array_equal(r.states, m.states[::5])


def test_resample_non_integer_is_slerp() -> None:
    m = read_amc(require_data("hdm05/mm/HDM_mm_rotateArmsBothBackward1Reps_011_120.amc"))
    r = m.resample(50.0)
    t_in = np.arange(len(m)) / 120.0
    t_out = np.arange(len(r)) / 50.0
    assert t_out[-1] <= t_in[-1] + 1e-12 and t_out[-1] + 1 / 50 > t_in[-1]
    for blk in m.layout.blocks:
        x, y = m.states[:, blk.slice], r.states[:, blk.slice]
        if blk.kind == "rotvec":
            ref = Slerp(t_in, Rotation.from_rotvec(x))(t_out).as_rotvec()
            assert _rot_dist(y, ref).max() < 1e-9
            assert np.linalg.norm(np.diff(y, axis=0), axis=1).max() < 1.0  # still continuous
            np.testing.assert_allclose(y[0], x[0], atol=1e-12)
        else:
            ref = np.stack([np.interp(t_out, t_in, x[:, k]) for k in range(blk.size)], axis=1)
            np.testing.assert_allclose(y, ref, atol=1e-12)
    _, _, p_in = _all_points(m.skeleton, m.states)
    _, _, p_out = _all_points(r.skeleton, r.states)
    lin = np.stack([np.stack([np.interp(t_out, t_in, p_in[:, j, k]) for k in range(3)], axis=1)
                    for j in range(p_in.shape[1])], axis=1)
    assert np.abs(p_out - lin).max() < 0.01  # 8 ms steps: slerped pose ~ interpolated positions


# ----------------------------------------------------------------------------- bad input


def _raises_at(exc_info: pytest.ExceptionInfo, path: Path, line: int | None) -> None:
    err = exc_info.value
    assert isinstance(err, MotionFileError)
    assert err.path == str(path) and str(path) in str(err)
    if line is not None:
        assert err.line == line and f"{path}:{line}:" in str(err)


def test_truncated_real_amc(tmp_path: Path) -> None:
    src = require_data(GRAB)
    lines = src.read_text(encoding="latin-1").splitlines()
    p = tmp_path / src.name
    p.write_text("\n".join(lines[:-5]) + "\n", encoding="latin-1")  # last frame loses 5 bones
    last_frame_line = max(i for i, ln in enumerate(lines) if ln.strip().isdigit()) + 1
    with pytest.raises(MotionFileError, match="missing") as e:
        read_amc(p, asf=require_data("hdm05/mm/HDM_mm.asf"))
    _raises_at(e, p, last_frame_line)


@pytest.mark.parametrize("damage, line, match", [
    (lambda t: t.replace("shin 179.000000", "shin 17x9"), 13, "expected numbers"),
    (lambda t: t.replace("shin 179.000000", "shin nan"), 13, "non-finite"),
    (lambda t: t.replace("\nshin 179.000000", "\nknee 179.000000"), 13, "unknown bone"),
    (lambda t: t.replace("shin 179.000000", "shin 179.0 3.0"), 13, "expected 1 numbers"),
    (lambda t: t.replace("\n3\n", "\n4\n"), 16, "frame number"),
    (lambda t: t.rsplit("\n", 3)[0] + "\n", 22, "missing"),
    (lambda t: t.replace("\nneck 410", "\nhip 1 2 3\nneck 410"), 15, "twice"),
])
def test_corrupt_amc(synth: dict[str, Path], damage, line: int, match: str) -> None:
    text = synth["amc"].read_text()
    assert text.splitlines()[12].startswith("shin 179")  # line 13 of the file
    bad = synth["dir"] / "bad_120.amc"
    bad.write_text(damage(text))
    with pytest.raises(MotionFileError, match=match) as e:
        read_amc(bad, asf=synth["asf"])
    _raises_at(e, bad, line)


def test_missing_files(synth: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_amc(synth["amc"], asf=tmp_path / "nope.asf")
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "x_120.amc").write_text(synth["amc"].read_text())
    with pytest.raises(FileNotFoundError, match="ASF"):
        load_motion(lone / "x_120.amc")
    with pytest.raises(FileNotFoundError):
        load_motion(tmp_path / "missing.amc", asf=synth["asf"])
    with pytest.raises(FileNotFoundError):
        load_motion(tmp_path / "missing.bvh")
    # the ASF beside the AMC is found by itself when it is the only one
    (lone / "skel.asf").write_text(synth["asf"].read_text())
    assert len(load_motion(lone / "x_120.amc")) == len(_AMC_FRAMES)


@pytest.mark.parametrize("damage, match", [
    (lambda t: t.split(":hierarchy")[0], "hierarchy"),
    (lambda t: t.replace("(-10.0 170.0)", "(-10.0 abc)"), "limits"),
    (lambda t: t.replace("(-10.0 170.0)", ""), "limits"),
    (lambda t: t.replace("    root hip spine", "    root hip spine tail"), "unknown bone"),
    (lambda t: t.replace("length 7\n     axis 0 0 20", "length seven\n     axis 0 0 20"), "numbers"),
    (lambda t: t.replace(":bonedata", ":bonedatum"), "section"),
])
def test_corrupt_asf(synth: dict[str, Path], damage, match: str) -> None:
    bad = synth["dir"] / "bad.asf"
    bad.write_text(damage(synth["asf"].read_text()))
    with pytest.raises(MotionFileError, match=match) as e:
        read_amc(synth["amc"], asf=bad)
    _raises_at(e, bad, None)


_BVH_ROW_LINE = 46  # line of the first frame in _bvh_text()


@pytest.mark.parametrize("make, line, match", [
    (lambda: _bvh_text(rows=[_BVH_ROWS[0], _BVH_ROWS[1].rsplit(" ", 1)[0], _BVH_ROWS[2]]), _BVH_ROW_LINE + 1,
     "14 values"),
    (lambda: _bvh_text(frames=5), None, "truncated"),
    (lambda: _bvh_text(frames=2), _BVH_ROW_LINE + 2, "more frame lines"),
    (lambda: _bvh_text(rows=[_BVH_ROWS[0], _BVH_ROWS[1].replace("205", "2o5"), _BVH_ROWS[2]]), _BVH_ROW_LINE + 1,
     "non-numeric"),
    (lambda: _bvh_text(rows=[_BVH_ROWS[0].replace("200", "inf"), *_BVH_ROWS[1:]]), _BVH_ROW_LINE, "non-finite"),
    (lambda: _bvh_text(close=""), 3, "never closed"),
    (lambda: _bvh_text(close="}\n}"), 43, "unbalanced"),
    (lambda: _bvh_text().split("MOTION")[0], None, "MOTION"),
    (lambda: _bvh_text().replace("Frame Time: 0.0333333", "Frame Time: fast"), 45, "Frame Time"),
    (lambda: _bvh_text().replace("Frames: 3", "Frames: three"), 44, "Frames"),
    (lambda: _bvh_text().replace("CHANNELS 2 Xrotation Zrotation", "CHANNELS 2 Xrotation Wrotation"), 9,
     "unknown channel"),
    (lambda: _bvh_text().replace("OFFSET 10.0 -40.0 2.0", "OFFSET 10.0 -40.0"), 9, "number"),
    (lambda: _bvh_text().replace("JOINT Arm", "JOINT Head"), 31, "duplicate"),
    (lambda: _bvh_text().replace("CHANNELS 1 Yrotation", "CHANNELS 1 Yposition"), 25, "position channels"),
    (lambda: "HIERARCHY\nROOT\n", 2, None),
])
def test_corrupt_bvh(tmp_path: Path, make, line: int | None, match: str | None) -> None:
    assert _bvh_text().splitlines()[_BVH_ROW_LINE - 1] == _BVH_ROWS[0]
    bad = tmp_path / "bad.bvh"
    bad.write_text(make())
    with pytest.raises(MotionFileError, match=match) as e:
        load_motion(bad)
    _raises_at(e, bad, line)


def test_truncated_real_bvh(tmp_path: Path) -> None:
    src = require_data("cmu/131_01.bvh")
    text = src.read_text()
    p = tmp_path / src.name
    p.write_text(text[: len(text) - 3000])  # ends in the middle of a frame line
    with pytest.raises(MotionFileError) as e:
        read_bvh(p)
    _raises_at(e, p, None)
    assert e.value.line is not None


def test_unsupported_extension_and_nan_states(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unsupported"):
        load_motion(tmp_path / "clip.c3d")
    sk = read_asf(require_data("hdm05/mm/HDM_mm.asf")).skeleton
    states = np.zeros((3, sk.layout().dim))
    Motion(sk, 120.0, states)
    states[1, 7] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        Motion(sk, 120.0, states)
    with pytest.raises(ValueError):
        Motion(sk, 120.0, np.zeros((3, sk.layout().dim + 1)))
    with pytest.raises(ValueError):
        Motion(sk, 0.0, np.zeros((3, sk.layout().dim)))
