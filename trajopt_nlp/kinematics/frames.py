"""Semantic frame names shared by every human model, the one table that defines them, and their resolution.

A semantic frame (``right_wrist``, ``left_knee``, ...) names the same anatomical point on every
model, so costs and goals can be written once. Each naming scheme (convention) of
:data:`FRAME_SCHEMES` maps semantic names to a reference in the model:

* ``("bone", name)``: the joint (start) of skeleton bone ``name`` (ASF/AMC, BVH skeletons);
* ``("tip", name)``: the tip (end) of skeleton bone ``name``; only where the bone has one
  (``Bone.end_offset``: an End Site or a single child), never silently its joint;
* ``("joint", name)``: the frame of Pinocchio joint ``name`` (URDF models; ``root_joint`` is the
  free-flyer every model has, the base of a skeleton).

:func:`resolve_frames` (skeletons) and :func:`resolve_refs` (any set of references, URDF models)
are the one place a model's semantic frames are decided; the numeric FK
(:func:`~trajopt_nlp.kinematics.skeleton_fk.semantic_positions`), the torch FK and the Pinocchio
model (hence the CasADi FK built from it) all use them. The rule:

1. A user frame map (:func:`load_frame_map`, carried as ``Skeleton.frame_map``) wins for the
   frames it names.
2. The other frames come from the convention that resolves the most entries (the first on ties);
   entries it cannot resolve are absent (:meth:`KinematicModel.has_frame` is False). A whole
   convention is chosen, not entry by entry, because the sources reuse names for different points
   (CMU-BVH ``LeftShoulder`` is the clavicle in one naming and the humerus in another; bvh11's
   ``lhand`` starts at the wrist).
3. Names are matched exactly, else after :func:`canonical_name`: a ``namespace:`` prefix
   (Mixamo's ``mixamorig:``, Maya namespaces) is dropped and Blender's ``.L``/``.R`` suffixes read
   as ``_L``/``_R``.

Conventions: ``asf`` (Acclaim ASF: HDM05, CMU), ``bvh_cmu`` (CMU BVH as converted by B. Hahne),
``bvh_humanik`` (MotionBuilder / HumanIK, and Mixamo after its prefix), ``bvh_bvh11`` (the CMU BVH
of shared/data/cmu), ``unity`` (Unity-humanoid names with ``_L``/``_R`` suffixes), and the two URDF
humans. MotionBuilder and Hahne's CMU conversion share the body names (``RightArm`` = upper arm,
``RightForeArm``, ``RightHand`` = wrist, ``RightUpLeg``, ``RightLeg`` = shin, ``RightFoot``); they
differ at the hand (HumanIK: ``RightHandMiddle1`` starts at the knuckles; CMU: the tip of
``RightFingerBase``), so they are two tables and the count rule picks the one that fits.

Decisions for the URDF humans (they have no tip links):

* example-robot-data human: the last joint of each anatomical chain (``right_wrist_X``,
  ``right_elbow_Y``, ``right_shoulder_Y``, ``right_knee_Z``, ``right_ankle_X``); ``head`` and
  ``*_hand`` are absent (no head top or hand tip in the URDF).
* MoGaze human: the ``...RotZ`` joint of each chain; it sits after the chain's prismatic
  (bone-length) joints, i.e. at the anatomical joint. ``base`` is ``baseRotZ`` (the pelvis, after
  MoGaze's own base chain), not the free-flyer. ``head`` and ``*_hand`` are absent.

Frame map file (TOML), for a skeleton no convention fits (or to correct one)::

    # my_skeleton.frames.toml
    [frames]
    right_wrist = "R_Wrist"             # a string: the joint (start) of that bone
    right_elbow = { bone = "R_Elbow" }  # the same, explicit
    head = { tip = "HeadTop" }          # the tip (end) of bone HeadTop
    base = { bone = "Pelvis" }          # default: the skeleton's base (root_joint)

Keys are the semantic names of :data:`SEMANTIC_NAMES`; values a bone name (matched like the
conventions, so ``"RightHand"`` finds ``mixamorig:RightHand``) or a one-key table
``{bone|tip|joint = name}``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from trajopt_nlp.data.skeleton import Skeleton

#: Frames the motion model's costs and plots use, where a model has them.
KEY_FRAMES: tuple[str, ...] = (
    "base",
    "right_wrist",
    "left_wrist",
    "right_elbow",
    "left_elbow",
    "right_knee",
    "left_knee",
    "right_ankle",
    "left_ankle",
)

#: The frames that stand on the floor (the floor a window shows is their lowest height).
ANKLE_FRAMES: tuple[str, ...] = ("left_ankle", "right_ankle")

#: The goal point of a reach, per hand: the wrist (as in the paper).
HAND_FRAMES: dict[str, str] = {"right": "right_wrist", "left": "left_wrist"}

#: Every semantic frame name a model may define.
SEMANTIC_NAMES: tuple[str, ...] = KEY_FRAMES + (
    "right_hand",
    "left_hand",
    "right_shoulder",
    "left_shoulder",
    "head",
)

FrameRef = tuple[str, str]  # ("bone" | "tip" | "joint", name)
FRAME_KINDS = ("bone", "tip", "joint")
#: The Pinocchio free-flyer of every model; the base of a skeleton.
ROOT_JOINT = "root_joint"

#: scheme name -> {semantic name: reference}. The one place semantic frames are defined.
FRAME_SCHEMES: dict[str, dict[str, FrameRef]] = {
    # Acclaim ASF (HDM05, CMU): a bone starts at its joint; wrist = end of the radius.
    "asf": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "head"),
        "right_wrist": ("bone", "rwrist"),
        "left_wrist": ("bone", "lwrist"),
        "right_hand": ("tip", "rhand"),
        "left_hand": ("tip", "lhand"),
        "right_elbow": ("bone", "rradius"),
        "left_elbow": ("bone", "lradius"),
        "right_shoulder": ("bone", "rhumerus"),
        "left_shoulder": ("bone", "lhumerus"),
        "right_knee": ("bone", "rtibia"),
        "left_knee": ("bone", "ltibia"),
        "right_ankle": ("bone", "rfoot"),
        "left_ankle": ("bone", "lfoot"),
    },
    # CMU BVH, Hahne's conversion: RightArm = humerus, RightHand = wrist bone, RightFingerBase = hand.
    "bvh_cmu": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "RightHand"),
        "left_wrist": ("bone", "LeftHand"),
        "right_hand": ("tip", "RightFingerBase"),
        "left_hand": ("tip", "LeftFingerBase"),
        "right_elbow": ("bone", "RightForeArm"),
        "left_elbow": ("bone", "LeftForeArm"),
        "right_shoulder": ("bone", "RightArm"),
        "left_shoulder": ("bone", "LeftArm"),
        "right_knee": ("bone", "RightLeg"),
        "left_knee": ("bone", "LeftLeg"),
        "right_ankle": ("bone", "RightFoot"),
        "left_ankle": ("bone", "LeftFoot"),
    },
    # CMU BVH as released by bvh11 (shared/data/cmu): joints named after anatomical joints.
    "bvh_bvh11": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "RightWrist"),
        "left_wrist": ("bone", "LeftWrist"),
        "right_hand": ("tip", "RFingers"),
        "left_hand": ("tip", "LFingers"),
        "right_elbow": ("bone", "RightElbow"),
        "left_elbow": ("bone", "LeftElbow"),
        "right_shoulder": ("bone", "RightShoulder"),
        "left_shoulder": ("bone", "LeftShoulder"),
        "right_knee": ("bone", "RightKnee"),
        "left_knee": ("bone", "LeftKnee"),
        "right_ankle": ("bone", "RightAnkle"),
        "left_ankle": ("bone", "LeftAnkle"),
    },
    # MotionBuilder / HumanIK and Mixamo (after the 'mixamorig:' prefix): RightArm = upper arm,
    # RightHand = wrist, RightUpLeg = thigh, RightLeg = shin; the hand ends at the middle knuckle.
    "bvh_humanik": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "RightHand"),
        "left_wrist": ("bone", "LeftHand"),
        "right_hand": ("bone", "RightHandMiddle1"),
        "left_hand": ("bone", "LeftHandMiddle1"),
        "right_elbow": ("bone", "RightForeArm"),
        "left_elbow": ("bone", "LeftForeArm"),
        "right_shoulder": ("bone", "RightArm"),
        "left_shoulder": ("bone", "LeftArm"),
        "right_knee": ("bone", "RightLeg"),
        "left_knee": ("bone", "LeftLeg"),
        "right_ankle": ("bone", "RightFoot"),
        "left_ankle": ("bone", "LeftFoot"),
    },
    # Unity-humanoid names with _L/_R suffixes (Blender's .L/.R read the same). Shoulder_R is the
    # clavicle; no hand tip (Unity's finger names vary; map right_hand in a frame file if needed).
    "unity": {
        "base": ("joint", "root_joint"),
        "head": ("tip", "Head"),
        "right_wrist": ("bone", "Hand_R"),
        "left_wrist": ("bone", "Hand_L"),
        "right_elbow": ("bone", "LowerArm_R"),
        "left_elbow": ("bone", "LowerArm_L"),
        "right_shoulder": ("bone", "UpperArm_R"),
        "left_shoulder": ("bone", "UpperArm_L"),
        "right_knee": ("bone", "LowerLeg_R"),
        "left_knee": ("bone", "LowerLeg_L"),
        "right_ankle": ("bone", "Foot_R"),
        "left_ankle": ("bone", "Foot_L"),
    },
    # example-robot-data human_description/robots/human.urdf (Y up in its own frame).
    "urdf_example_robot_data": {
        "base": ("joint", "root_joint"),
        "right_wrist": ("joint", "right_wrist_X"),
        "left_wrist": ("joint", "left_wrist_X"),
        "right_elbow": ("joint", "right_elbow_Y"),
        "left_elbow": ("joint", "left_elbow_Y"),
        "right_shoulder": ("joint", "right_shoulder_Y"),
        "left_shoulder": ("joint", "left_shoulder_Y"),
        "right_knee": ("joint", "right_knee_Z"),
        "left_knee": ("joint", "left_knee_Z"),
        "right_ankle": ("joint", "right_ankle_X"),
        "left_ankle": ("joint", "left_ankle_X"),
    },
    # MoGaze human.urdf (humoro): revolute X/Y/Z chains after prismatic bone-length joints.
    "urdf_mogaze": {
        "base": ("joint", "baseRotZ"),
        "right_wrist": ("joint", "rWristRotZ"),
        "left_wrist": ("joint", "lWristRotZ"),
        "right_elbow": ("joint", "rElbowRotZ"),
        "left_elbow": ("joint", "lElbowRotZ"),
        "right_shoulder": ("joint", "rShoulderRotZ"),
        "left_shoulder": ("joint", "lShoulderRotZ"),
        "right_knee": ("joint", "rKneeRotZ"),
        "left_knee": ("joint", "lKneeRotZ"),
        "right_ankle": ("joint", "rAnkleRotZ"),
        "left_ankle": ("joint", "lAnkleRotZ"),
    },
}


def _limb_scheme(sides: tuple[str, str], wrist: str, elbow: str, shoulder: str, knee: str, ankle: str,
                 hand: FrameRef | None = None, head: FrameRef = ("tip", "Head")) -> dict[str, FrameRef]:
    """A convention whose limb bones are named by a pattern with ``{}`` for the side (``sides``: how it spells
    right and left): each bone starts at the joint it names (the wrist bone at the wrist, ...)."""
    table: dict[str, FrameRef] = {"base": ("joint", ROOT_JOINT), "head": head}
    for side, spelt in zip(("right", "left"), sides, strict=True):
        for sem, pattern in (("wrist", wrist), ("elbow", elbow), ("shoulder", shoulder), ("knee", knee),
                             ("ankle", ankle)):
            table[f"{side}_{sem}"] = ("bone", pattern.format(spelt))
        if hand is not None:
            table[f"{side}_hand"] = (hand[0], hand[1].format(spelt))
    return table


# Conventions of other capture systems and tools, matched after a prefix every bone shares is dropped
# (``Skeleton1_``, ``Bip01 ``, ``DEF-``, ...) and without case or separators (:func:`match_key`).
FRAME_SCHEMES.update({
    # OptiTrack Motive: Hip, Ab, Chest, RShoulder (clavicle), RUArm, RFArm, RHand, RThigh, RShin, RFoot, RToe.
    "optitrack": _limb_scheme(("R", "L"), "{}Hand", "{}FArm", "{}UArm", "{}Shin", "{}Foot", hand=("tip", "{}Hand")),
    # 3ds Max Biped: Bip01 R Clavicle, R UpperArm, R Forearm, R Hand, R Thigh, R Calf, R Foot.
    "biped": _limb_scheme(("R", "L"), "{} Hand", "{} Forearm", "{} UpperArm", "{} Calf", "{} Foot"),
    # Xsens MVN: RightShoulder is the clavicle; RightUpperArm, RightForeArm, RightHand, RightUpperLeg,
    # RightLowerLeg, RightFoot.
    "xsens": _limb_scheme(("Right", "Left"), "{}Hand", "{}ForeArm", "{}UpperArm", "{}LowerLeg", "{}Foot",
                          hand=("tip", "{}Hand")),
    # Rokoko Studio: RightShoulder (clavicle), RightArm, RightForeArm, RightHand, RightThigh, RightShin, RightFoot.
    "rokoko": _limb_scheme(("Right", "Left"), "{}Hand", "{}ForeArm", "{}Arm", "{}Shin", "{}Foot",
                           hand=("tip", "{}Hand")),
    # Kinect (v2 joint names): ShoulderRight, ElbowRight, WristRight, HandRight, KneeRight, AnkleRight.
    "kinect": _limb_scheme(("Right", "Left"), "Wrist{}", "Elbow{}", "Shoulder{}", "Knee{}", "Ankle{}",
                           hand=("bone", "Hand{}")),
    # SMPL / SMPL-X: R_Collar, R_Shoulder, R_Elbow, R_Wrist, R_Hand, R_Knee, R_Ankle.
    "smpl": _limb_scheme(("R", "L"), "{}_Wrist", "{}_Elbow", "{}_Shoulder", "{}_Knee", "{}_Ankle",
                         hand=("bone", "{}_Hand")),
    # Blender Rigify (and its DEF- deform bones): upper_arm.R, forearm.R, hand.R, thigh.R, shin.R, foot.R.
    "rigify": _limb_scheme(("R", "L"), "hand.{}", "forearm.{}", "upper_arm.{}", "shin.{}", "foot.{}",
                           hand=("tip", "hand.{}"), head=("tip", "head")),
})


def _check_schemes() -> None:
    for scheme, table in FRAME_SCHEMES.items():
        for sem, (kind, _) in table.items():
            if sem not in SEMANTIC_NAMES or kind not in ("bone", "tip", "joint"):
                raise AssertionError(f"frame scheme {scheme!r}: bad entry {sem!r} -> {kind!r}")


_check_schemes()


class MissingFrameError(KeyError, ValueError):
    """A semantic frame the model does not have; the message says what was found and how to map it.

    A ``KeyError`` (a failed lookup) and a ``ValueError`` (bad input, reported in one line by the CLI).
    """

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


_SIDE_SUFFIX = re.compile(r"\.([LR])$")


@lru_cache(maxsize=4096)
def canonical_name(name: str) -> str:
    """A bone name as the conventions spell it: ``namespace:`` prefixes dropped, ``.L``/``.R`` -> ``_L``/``_R``.

    ``mixamorig:RightHand`` -> ``RightHand``; ``rig:char:Hips`` -> ``Hips``; ``UpperArm.R`` -> ``UpperArm_R``.
    """
    return _SIDE_SUFFIX.sub(r"_\1", name.rsplit(":", 1)[-1])


@dataclass(frozen=True)
class FrameResolution:
    """Which point of a model each semantic frame is, and how that was decided.

    ``frames``: semantic name -> reference with the model's own names (e.g. ``("bone",
    "mixamorig:RightHand")``). ``scheme``: the convention that supplied the frames not in the
    user's map (``"frame_map"`` when the map supplied all). ``from_map``: the semantic names the map
    gave. ``tried``: every convention with the number of its entries this model resolves.
    ``names``: the model's bone (or joint) names, for error messages.
    """

    scheme: str
    frames: dict[str, FrameRef]
    from_map: tuple[str, ...] = ()
    tried: dict[str, int] = field(default_factory=dict)
    names: tuple[str, ...] = ()
    model: str = ""

    def ref(self, name: str) -> FrameRef:
        """The reference of semantic frame ``name``; :class:`MissingFrameError` (listing what was found)."""
        if name not in self.frames:
            raise MissingFrameError(self.missing_message(name))
        return self.frames[name]

    def missing_message(self, name: str) -> str:
        """Why ``name`` is not a frame of this model, and how to fix it."""
        if name not in SEMANTIC_NAMES:
            return f"{name!r} is not a semantic frame name; they are {', '.join(SEMANTIC_NAMES)}"
        tried = ", ".join(f"{k} ({n}/{len(FRAME_SCHEMES[k])})" for k, n in self.tried.items())
        return (f"{self.model or 'the model'} has no semantic frame {name!r}. Its bones are: "
                f"{', '.join(self.names) or '(none)'}. Naming conventions tried (entries matched): {tried}; "
                f"frames found: {', '.join(self.frames) or '(none)'}. Write a TOML frame map naming the bone, e.g. "
                f"'[frames]' then '{name} = \"<bone that starts at it>\"' (or '{name} = {{ tip = \"<bone>\" }}' for "
                "a bone's end), and pass it as frame_map= to load_motion or --frame-map on the command line")


_SEPARATORS = "_:- ."


def shared_prefix(names: Iterable[str]) -> str:
    """The prefix every name shares up to a separator (``Skeleton1_``, ``Bip01 ``, ``DEF-``), or before a
    capital in every name (``mixamorigHips``), else ``""``: a capture system's namespace for one actor."""
    names = [canonical_name(n) for n in names]
    if len(names) < 3:
        return ""
    p = os.path.commonprefix(names)
    cut = max(p.rfind(c) for c in _SEPARATORS)
    if cut >= 0:
        return p[:cut + 1]
    if p and p[-1].islower() and all(len(n) > len(p) and n[len(p)].isupper() for n in names):
        return p
    return ""


@lru_cache(maxsize=8192)
def match_key(name: str, prefix: str = "") -> str:
    """A name without the shared ``prefix``, case and separators: ``Skeleton1_RHand``, ``Bip01 R Hand`` and
    ``R_Hand`` all read ``rhand``; ``hand.R`` and ``Hand_R`` read ``handr``; ``rightHand`` reads ``righthand``."""
    c = canonical_name(name)
    if prefix and c.startswith(prefix):
        c = c[len(prefix):]
    return re.sub(r"[^0-9a-z]", "", c.lower())


def _index(available: Iterable[FrameRef]) -> dict[str, dict[str, str | None]]:
    """kind -> {exact, canonical and :func:`match_key` (``"\\0"``-marked) name: the model's name}; a key two names
    share maps to None (ambiguous: never matched). Exact names win over canonical ones, canonical ones over keys.
    A bone has two keys, with and without the prefix the bones share, so a convention's ``RHand`` and a frame
    map's ``skeleton1_rhand`` both find ``Skeleton1_RHand``."""
    idx: dict[str, dict[str, str | None]] = {k: {} for k in FRAME_KINDS}
    exact: set[FrameRef] = set(available)
    prefix = shared_prefix(name for kind, name in exact if kind == "bone")

    def add(table: dict[str, str | None], key: str, name: str) -> None:
        table[key] = None if key in table and table[key] != name else name

    keys: dict[str, dict[str, str | None]] = {k: {} for k in FRAME_KINDS}
    for kind, name in exact:
        for key in {match_key(name), match_key(name, prefix if kind != "joint" else "")}:
            add(keys[kind], "\0" + key, name)
    canon: dict[str, dict[str, str | None]] = {k: {} for k in FRAME_KINDS}
    for kind, name in exact:
        c = canonical_name(name)
        if c != name and (kind, c) not in exact:
            add(canon[kind], c, name)
    for kind in FRAME_KINDS:
        idx[kind].update(keys[kind])
        idx[kind].update(canon[kind])
    for kind, name in exact:
        idx[kind][name] = name
    return idx


def _lookup(idx: dict[str, dict[str, str | None]], ref: FrameRef) -> FrameRef | None:
    """The model's reference for ``ref``: its exact name, else canonical, else its :func:`match_key`."""
    kind, name = ref
    table = idx[kind]
    got = table.get(name)
    if got is None and name not in table:
        got = table.get(canonical_name(name))
    if got is None and canonical_name(name) not in table:
        got = table.get("\0" + match_key(name))
    return None if got is None else (kind, got)


def resolve_refs(available: Iterable[FrameRef], frame_map: Mapping[str, FrameRef] | None = None,
                 names: Iterable[str] = (), model: str = "") -> FrameResolution:
    """Resolve the semantic frames of a model that has the references ``available`` (see the module doc).

    ``frame_map`` entries must resolve (``ValueError`` listing ``names`` otherwise); convention
    entries that do not resolve are absent.
    """
    idx = _index(available)
    names = tuple(names)
    fixed: dict[str, FrameRef] = {}
    for sem, ref in (frame_map or {}).items():
        check_frame_ref(sem, ref)
        got = _lookup(idx, ref)
        if got is None:
            raise ValueError(f"frame map: {sem} = {ref[0]} {ref[1]!r}, but {model or 'the model'} has no such "
                             f"{'joint' if ref[0] == 'joint' else 'bone'} (and no tip there)"
                             f"; its {'joints' if ref[0] == 'joint' else 'bones'} are: {', '.join(names)}")
        fixed[sem] = got
    tried: dict[str, int] = {}
    found: dict[str, dict[str, FrameRef]] = {}
    for scheme, table in FRAME_SCHEMES.items():
        hits = {sem: got for sem, ref in table.items() if (got := _lookup(idx, ref)) is not None}
        found[scheme] = hits
        tried[scheme] = len(hits)
    best = max(FRAME_SCHEMES, key=lambda k: (len(set(found[k]) - set(fixed)), -list(FRAME_SCHEMES).index(k)))
    adds = {k: v for k, v in found[best].items() if k not in fixed}
    if fixed and all(sem == "base" for sem in adds):  # the convention adds only the base: the map decides
        best = "frame_map"
    frames = {sem: fixed[sem] if sem in fixed else adds[sem] for sem in SEMANTIC_NAMES if sem in fixed or sem in adds}
    return FrameResolution(best, frames, tuple(s for s in SEMANTIC_NAMES if s in fixed), tried, names, model)


def skeleton_refs(skeleton: Skeleton) -> set[FrameRef]:
    """The references a skeleton has: its base, every bone's joint, the tips of bones that have one."""
    refs: set[FrameRef] = {("joint", ROOT_JOINT)}
    for b in skeleton.bones:
        refs.add(("bone", b.name))
        if b.end_offset is not None:
            refs.add(("tip", b.name))
    return refs


def resolve_frames(skeleton: Skeleton) -> FrameResolution:
    """The semantic frames of a skeleton: its ``frame_map`` first, then the best convention (module doc)."""
    return resolve_refs(skeleton_refs(skeleton), getattr(skeleton, "frame_map", None), skeleton.bone_names,
                        f"skeleton {skeleton.name!r}")


def check_frame_ref(sem: str, ref: Any) -> FrameRef:
    """Validate one frame-map entry; returns it as a ``(kind, name)`` tuple."""
    if sem not in SEMANTIC_NAMES:
        raise ValueError(f"frame map: unknown semantic frame {sem!r}; the names are {', '.join(SEMANTIC_NAMES)}")
    if (not isinstance(ref, (tuple, list)) or len(ref) != 2 or ref[0] not in FRAME_KINDS
            or not isinstance(ref[1], str) or not ref[1]):
        raise ValueError(f"frame map: {sem} must be (kind, name) with kind one of {FRAME_KINDS}, got {ref!r}")
    return (str(ref[0]), str(ref[1]))


def parse_frame_map(data: Mapping[str, Any], where: str = "frame map") -> dict[str, FrameRef]:
    """A frame map from its TOML/dict form: ``{semantic: "bone" | {kind: name} | (kind, name)}``.

    Accepts the file's top level (with a ``[frames]`` table) or the ``frames`` table itself.
    """
    table = data.get("frames", data) if isinstance(data, Mapping) else data
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: expected a [frames] table, got {type(table).__name__}")
    out: dict[str, FrameRef] = {}
    for sem, val in table.items():
        if isinstance(val, str):
            ref: Any = ("bone", val)
        elif isinstance(val, Mapping):
            if len(val) != 1:
                raise ValueError(f"{where}: {sem} = {dict(val)!r}: give exactly one of bone, tip or joint")
            ref = next(iter(val.items()))
        else:
            ref = val
        try:
            out[sem] = check_frame_ref(sem, ref)
        except ValueError as e:
            raise ValueError(f"{where}: {str(e).removeprefix('frame map: ')}") from None
    return out


def load_frame_map(path: str | Path) -> dict[str, FrameRef]:
    """Read a TOML frame map (format in the module docstring): ``{semantic name: (kind, bone name)}``."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"frame map not found: {p}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p}: not a valid TOML frame map: {e}") from None
    if "frames" not in data:
        raise ValueError(f"{p}: no [frames] table (see trajopt_nlp.kinematics.frames for the format)")
    return parse_frame_map(data, str(p))


def as_frame_map(frame_map: str | Path | Mapping[str, Any] | None) -> dict[str, FrameRef] | None:
    """``None``, a TOML path or a dict (either form of :func:`parse_frame_map`) as a frame map."""
    if frame_map is None:
        return None
    if isinstance(frame_map, (str, Path)):
        return load_frame_map(frame_map)
    return parse_frame_map(frame_map)
