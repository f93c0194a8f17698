"""HDM05 clip selection, resampling and training windows (with randomised base transforms)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from trajopt_nlp.data import Motion, load_motion
from trajopt_nlp.rotations import make_rotvec_continuous

TRAIN_ACTORS = ("bd", "bk", "dg")
TEST_ACTORS = ("mm", "tr")
REACH_CLASSES = ("grabHighR", "depositFloorR")
_CLIP = re.compile(r"^HDM_(?P<actor>[a-z]+)_(?P<cls>[A-Za-z0-9]+)_(?P<id>\d+)_(?P<fps>\d+)\.amc$")


@dataclass(frozen=True)
class ClipInfo:
    path: Path
    actor: str
    motion_class: str
    clip_id: int


def default_data_root() -> Path:
    """``../shared/data/hdm05`` beside the source checkout."""
    return Path(__file__).resolve().parents[2] / "shared" / "data" / "hdm05"


def hdm05_clips(root: str | Path, actors: tuple[str, ...] | list[str],
                classes: tuple[str, ...] | list[str] | None = None) -> list[ClipInfo]:
    """HDM05 cut clips of the given actors (and classes), sorted by path; errors if none are found."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"HDM05 folder not found: {root}")
    out = []
    for actor in actors:
        for p in sorted((root / actor).glob("*.amc")):
            m = _CLIP.match(p.name)
            if m is None or m.group("actor") != actor:
                continue
            if classes is not None and m.group("cls") not in classes:
                continue
            out.append(ClipInfo(p, actor, m.group("cls"), int(m.group("id"))))
    if not out:
        raise FileNotFoundError(f"no HDM05 clips for actors {list(actors)} classes {classes} under {root}")
    return out


def load_resampled(clips: list[ClipInfo], fps: float, phases: bool = False,
                   speeds: tuple[float, ...] = (1.0,)) -> list[Motion]:
    """Load clips and resample to ``fps``.

    With ``phases``, integer decimation keeps every phase (120 → 24 Hz gives 5 sequences per clip),
    a free 5x data augmentation with exact frames. ``speeds`` replays each clip faster (> 1) or
    slower (< 1) before resampling, a tempo augmentation (1.2 at 120 → 24 Hz keeps every 6th frame).
    """
    if not speeds or any(not (0.25 <= v <= 4.0) for v in speeds):
        raise ValueError(f"speeds must be factors in [0.25, 4], got {speeds}")
    out = []
    for c in clips:
        m = load_motion(c.path)
        for speed in speeds:
            fast = m if speed == 1.0 else Motion(m.skeleton, m.fps * speed, m.states, m.source)
            tag = "" if speed == 1.0 else f"#speed{speed:g}"
            ratio = fast.fps / fps
            if phases and abs(ratio - round(ratio)) < 1e-9 and round(ratio) > 1:
                k = int(round(ratio))
                out += [Motion(m.skeleton, fps, fast.states[i::k], f"{c.path}{tag}#phase{i}") for i in range(k)
                        if len(fast.states[i::k]) > 1]
            else:
                r = fast.resample(fps)
                out.append(Motion(r.skeleton, fps, r.states, f"{c.path}{tag}"))
    return out


def sliding_windows(motions: list[Motion], length: int, stride: int = 1) -> np.ndarray:
    """All windows [N, length, D] of ``length`` frames, every ``stride`` frames, from each motion."""
    wins = []
    for m in motions:
        s = m.states
        for start in range(0, len(s) - length + 1, stride):
            wins.append(s[start:start + length])
    if not wins:
        raise ValueError(f"no window of {length} frames fits in the given motions")
    return np.stack(wins).astype(np.float64)


def random_base_transform(windows: np.ndarray, rng: np.random.Generator, max_shift: float = 1.0) -> np.ndarray:
    """Apply one random yaw (about the world Z axis, through the origin) and horizontal shift per window.

    The base translation and the base rotation vector change; joint rotations are local and stay.
    The rotation vectors are kept continuous along each window.
    """
    w = np.array(windows, dtype=float, copy=True)
    n, t, _ = w.shape
    yaw = rng.uniform(-np.pi, np.pi, size=n)
    shift = rng.uniform(-max_shift, max_shift, size=(n, 2))
    rz = Rotation.from_euler("z", yaw[:, None])
    rz_m = rz.as_matrix()  # [n, 3, 3]
    w[:, :, 0:3] = np.einsum("nij,ntj->nti", rz_m, w[:, :, 0:3])
    w[:, :, 0:2] += shift[:, None, :]
    rot = Rotation.from_rotvec(w[:, :, 3:6].reshape(-1, 3))
    yaw_rep = Rotation.from_euler("z", np.repeat(yaw, t)[:, None])
    rv = (yaw_rep * rot).as_rotvec().reshape(n, t, 3)
    w[:, :, 3:6] = make_rotvec_continuous(np.swapaxes(rv, 0, 1)).swapaxes(0, 1)
    return w
