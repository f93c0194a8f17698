"""Clip selection (HDM05 actors or file patterns in any folder), resampling and training windows.

Clips are chosen in one of two ways, both giving a list of :class:`ClipInfo`:

* **HDM05** (the default): the cut clips of the given actors in ``DIR/<actor>/HDM_<actor>_<class>_<id>_120.amc``
  (:func:`hdm05_clips`; train on ``bd``, ``bk``, ``dg``, test on ``mm``, ``tr``);
* **files**: glob patterns relative to ``DIR`` (``**`` recursive, several allowed) that select
  ``.bvh`` and ``.amc`` files (an AMC's ASF is found beside it, :func:`trajopt_nlp.data.load_motion`),
  de-duplicated in pattern order (:func:`folder_clips`). A pattern that matches no motion file is an error.

:func:`training_clips` and :func:`test_clips` pick one of the two; :func:`check_disjoint` refuses a
test file the model was trained or validated on; :func:`check_topology` refuses clips whose skeleton
topology (bones, parents, DOF, rest frames) differs from the first clip's (bone lengths may differ per person).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from trajopt_nlp.data import Motion, Skeleton, load_motion
from trajopt_nlp.rotations import make_rotvec_continuous

TRAIN_ACTORS = ("bd", "bk", "dg")
TEST_ACTORS = ("mm", "tr")
REACH_CLASSES = ("grabHighR", "depositFloorR")
#: File suffixes a clip pattern selects (``.amc`` with its ``.asf`` beside it; ``.hdf5``/``.h5``: humoro / MoGaze
#: trajectories, with their URDF).
MOTION_SUFFIXES = (".bvh", ".amc", ".hdf5", ".h5")
_CLIP = re.compile(r"^HDM_(?P<actor>[a-z]+)_(?P<cls>[A-Za-z0-9]+)_(?P<id>\d+)_(?P<fps>\d+)\.amc$")


@dataclass(frozen=True)
class ClipInfo:
    """One motion file; ``actor``, ``motion_class`` and ``clip_id`` come from an HDM05 file name ("", -1 else)."""

    path: Path
    actor: str = ""
    motion_class: str = ""
    clip_id: int = -1

    @classmethod
    def of(cls, path: str | Path) -> ClipInfo:
        """The clip of ``path``, with actor, class and id parsed when it has an HDM05 name."""
        path = Path(path)
        m = _CLIP.match(path.name)
        if m is None:
            return cls(path)
        return cls(path, m.group("actor"), m.group("cls"), int(m.group("id")))


class TopologyError(ValueError):
    """Clips of one model whose skeletons differ in bones, hierarchy or DOF."""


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
        raise FileNotFoundError(f"no HDM05 clips for actors {list(actors)} classes {classes} under {root} "
                                f"(HDM_<actor>_<class>_<id>_120.amc in <actor>/ folders); for other files give "
                                "their glob patterns: --train-files 'GLOB' (train) or --test-files 'GLOB' (evaluate)")
    return out


def folder_clips(root: str | Path, patterns: str | list[str] | tuple[str, ...], what: str = "files") -> list[ClipInfo]:
    """The motion files (:data:`MOTION_SUFFIXES`) under ``root`` matched by glob ``patterns`` (relative to ``root``).

    ``**`` matches any number of folders (``"**/*.bvh"``: every BVH below ``root``). Files come in
    pattern order, sorted within a pattern, each once. Every pattern must match at least one motion
    file (else :class:`FileNotFoundError`, naming the pattern and ``what``, e.g. ``"--test-files"``).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"data folder not found: {root}")
    patterns = [patterns] if isinstance(patterns, str) else list(patterns)
    if not patterns:
        raise ValueError(f"{what}: no file pattern given")
    seen: set[Path] = set()
    out = []
    for pat in patterns:
        if Path(pat).is_absolute() or ".." in Path(pat).parts:
            raise ValueError(f"{what}: pattern {pat!r} must be relative to the data folder {root} (no '..')")
        files = sorted(p for p in root.glob(pat) if p.is_file())
        hits = [p for p in files if p.suffix.lower() in MOTION_SUFFIXES]
        if not hits:
            other = f" (only {len(files)} other files, e.g. {files[0].name})" if files else ""
            raise FileNotFoundError(f"{what}: pattern {pat!r} matches no {'/'.join(MOTION_SUFFIXES)} file under "
                                    f"{root}{other}")
        for p in hits:
            key = p.resolve()
            if key not in seen:
                seen.add(key)
                out.append(ClipInfo.of(p))
    return out


def split_clips(clips: list, val_fraction: float, seed: int) -> tuple[list, list]:
    """Seeded split of clips (not windows, so no window straddles both sides)."""
    if len(clips) < 2:
        raise ValueError(f"need at least 2 training clips to split off a validation set, got {len(clips)} "
                         "(give more files, or --val-files)")
    rng = np.random.default_rng(seed)
    idx = rng.permutation(len(clips))
    n_val = max(1, int(round(val_fraction * len(clips))))
    val = sorted(idx[:n_val].tolist())
    return [c for i, c in enumerate(clips) if i not in set(val)], [clips[i] for i in val]


def refuse_test_actors(clips: list[ClipInfo], what: str = "training") -> None:
    """The guard of the HDM05 protocol: no clip of the test actors ``mm``/``tr`` for training or tuning."""
    bad = sorted({c.actor for c in clips if c.actor in TEST_ACTORS})
    if bad:
        names = [c.path.name for c in clips if c.actor in TEST_ACTORS]
        raise ValueError(f"refusing to use HDM05 test actors {bad} for {what} ({len(names)} clips, e.g. {names[0]})")


def check_disjoint(test: list[ClipInfo], used: list[ClipInfo] | list[str], what: str = "training") -> None:
    """Refuse test clips that are also ``used`` clips (same file after resolving links; a bare file name,
    as older checkpoints list them, is the same file by name), naming them."""
    paths = [Path(getattr(u, "path", u)) for u in used]
    keys = {p.resolve() for p in paths if len(p.parts) > 1}
    names = {p.name for p in paths if len(p.parts) == 1}
    both = [c.path for c in test if c.path.resolve() in keys or c.path.name in names]
    if both:
        shown = ", ".join(str(p) for p in both[:5]) + (f" and {len(both) - 5} more" if len(both) > 5 else "")
        raise ValueError(f"{len(both)} test files are also {what} files: {shown}")


def training_clips(root: str | Path, train_files: list[str] | None = None, val_files: list[str] | None = None, *,
                   actors: tuple[str, ...] = TRAIN_ACTORS, classes: tuple[str, ...] | None = None,
                   val_fraction: float = 0.15, seed: int = 0) -> tuple[list[ClipInfo], list[ClipInfo]]:
    """(train, validation) clips: the files of the patterns, else the HDM05 ``actors`` (and ``classes``).

    Without ``val_files`` the validation clips are split off the training clips (:func:`split_clips`).
    Train and validation files must be disjoint, and no HDM05 test-actor clip may be among them.
    """
    if train_files:
        if classes:
            raise ValueError("classes select HDM05 clips by name; with file patterns choose the files by pattern")
        train = folder_clips(root, train_files, "--train-files")
    else:
        if val_files:
            raise ValueError("--val-files needs --train-files (the HDM05 default splits its train actors' clips)")
        train = hdm05_clips(root, actors, classes)
    if val_files:
        val = folder_clips(root, val_files, "--val-files")
        keys = {c.path.resolve() for c in val}
        both = [c.path.name for c in train if c.path.resolve() in keys]
        if both:
            raise ValueError(f"{len(both)} files are both training and validation files, e.g. {both[0]}")
    else:
        train, val = split_clips(train, val_fraction, seed)
    refuse_test_actors(train + val)
    return train, val


def test_clips(root: str | Path, test_files: list[str] | None = None, *, actors: tuple[str, ...] = TEST_ACTORS,
               classes: tuple[str, ...] | None = None) -> list[ClipInfo]:
    """The evaluation clips: the files of the patterns, else the HDM05 test ``actors`` (and ``classes``)."""
    if test_files:
        return folder_clips(root, test_files, "--test-files")
    return hdm05_clips(root, actors, classes)


def source_file(motion: Motion) -> str:
    """The file a (possibly resampled, phase- or tempo-tagged) motion came from."""
    return str(motion.source).split("#", 1)[0]


def check_topology(motions: list[Motion], what: str = "clips", reference: Skeleton | None = None) -> None:
    """Refuse motions whose skeleton topology differs from ``reference`` (default: the first motion's).

    The error names the first differing file and what differs (missing/extra bones, other parents or
    DOF or rest frames, :meth:`Skeleton.topology_difference`); bone lengths may differ (another person).
    """
    if not motions:
        return
    ref = reference or motions[0].skeleton
    ref_name = "the reference skeleton" if reference is not None else source_file(motions[0])
    checked: set[int] = {id(ref)}
    for m in motions:
        if id(m.skeleton) in checked:
            continue
        diff = ref.topology_difference(m.skeleton)
        if diff:
            raise TopologyError(f"{what}: {source_file(m)} has another skeleton topology than {ref_name} ({diff}); "
                                "all clips of one model must share one skeleton topology (bone names, hierarchy, "
                                "DOF and rest frames; bone lengths may differ)")
        checked.add(id(m.skeleton))


#: How BVH clips are read when the caller does not say (``units``/``up`` of :func:`read_bvh`), set by
#: :func:`reader_options` for everything below one call (the CLI's ``--units``/``--up``).
_READER: ContextVar[tuple[tuple[str, str | float], ...]] = ContextVar("trajopt_nlp_reader", default=())


@contextmanager
def reader_options(units: str | float = "auto", up: str = "auto", fps: float | None = None,
                   position_tolerance: float | None = None, root_position: str | None = None,
                   urdf: str | Path | None = None) -> Iterator[None]:
    """Within the block, :func:`load_clip` (so :func:`load_resampled`, the reaching loaders and
    everything built on them) reads BVH files with these ``units``, ``up``, ``position_tolerance`` and
    ``root_position`` (:func:`~trajopt_nlp.data.bvh.read_bvh`'s) unless given others, humoro (MoGaze) files on
    ``urdf`` (:func:`~trajopt_nlp.data.humoro.read_humoro`'s), and every file at
    ``fps`` (:func:`load_motion`'s); ``None``: the readers' defaults. The CLI wraps ``evaluate`` and
    training in it; from Python, pass them directly."""
    extra = (("fps", fps), ("position_tolerance", position_tolerance), ("root_position", root_position),
             ("urdf", None if urdf is None else str(urdf)))
    token = _READER.set((("units", units), ("up", up), *((k, v) for k, v in extra if v is not None)))
    try:
        yield
    finally:
        _READER.reset(token)


def training_reader_options(config) -> AbstractContextManager[None]:
    """:func:`reader_options` of a training config (a ``TrainConfig`` or its dict, as a checkpoint stores it under
    ``train_config``): its clips read again as the training read them."""
    get = config.get if isinstance(config, Mapping) else (lambda k, d=None: getattr(config, k, d))
    return reader_options(get("units", "auto"), get("up", "auto"), get("file_fps"), get("position_tolerance"),
                          get("root_position"), get("urdf"))


def load_clip(path: str | Path, frame_map=None, units: str | float | None = None, up: str | None = None,
              fps: float | None = None) -> Motion:
    """:func:`load_motion` of one clip with the user's ``frame_map``, BVH ``units``/``up`` (ASF/AMC files
    ignore them) and file ``fps`` (``None``: those of :func:`reader_options`, else ``"auto"`` and the file's rate)."""
    opts = dict(_READER.get())
    opts.update({k: v for k, v in (("units", units), ("up", up), ("fps", fps)) if v is not None})
    return load_motion(path, frame_map=frame_map, **opts)


def load_resampled(clips: list[ClipInfo], fps: float, phases: bool = False,
                   speeds: tuple[float, ...] = (1.0,), frame_map=None, units: str | float | None = None,
                   up: str | None = None, file_fps: float | None = None) -> list[Motion]:
    """Load clips (with the user's ``frame_map``, a TOML path or dict, if any; BVH ``units``/``up`` and the
    files' rate ``file_fps`` as in :func:`load_clip`) and resample to ``fps``.

    With ``phases``, integer decimation keeps every phase (120 → 24 Hz gives 5 sequences per clip),
    a free 5x data augmentation with exact frames. ``speeds`` replays each clip faster (> 1) or
    slower (< 1) before resampling, a tempo augmentation (1.2 at 120 → 24 Hz keeps every 6th frame).
    """
    if not speeds or any(not (0.25 <= v <= 4.0) for v in speeds):
        raise ValueError(f"speeds must be factors in [0.25, 4], got {speeds}")
    out = []
    for c in clips:
        m = load_clip(c.path, frame_map, units, up, file_fps)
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


class WindowIndex:
    """Every window of ``length`` frames, every ``stride`` frames, of ``motions``, as (motion, start) pairs over
    the motions' own state arrays: the windows are gathered when asked for (:meth:`take`), never all copied at
    once, so a training set of hours of mocap (MoGaze's three, tens of millions of window frames) fits in memory.
    Windows are in motion order, then start order (what :func:`sliding_windows` returns)."""

    def __init__(self, motions: list[Motion], length: int, stride: int = 1) -> None:
        self.length = int(length)
        self._states = [np.asarray(m.states, dtype=np.float64) for m in motions]
        starts = [np.arange(0, len(st) - self.length + 1, stride) for st in self._states]
        self.motion = np.concatenate([np.full(len(s), i, dtype=np.int64) for i, s in enumerate(starts)]) if starts \
            else np.zeros(0, dtype=np.int64)
        self.start = np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, dtype=np.int64)
        if len(self.start) == 0:
            raise ValueError(f"no window of {length} frames fits in the given motions: "
                             + short_clips(motions, length) + "; give longer clips, or fewer observed/predicted "
                             "frames (--observed-frames, --predicted-frames)")
        self.dim = self._states[0].shape[1]

    def __len__(self) -> int:
        return len(self.start)

    def take(self, idx: np.ndarray | list[int] | None = None) -> np.ndarray:
        """The windows ``idx`` (default: all) as a new array [len(idx), length, D]."""
        idx = np.arange(len(self)) if idx is None else np.asarray(idx, dtype=np.int64)
        out = np.empty((len(idx), self.length, self.dim))
        for j, (m, s) in enumerate(zip(self.motion[idx], self.start[idx], strict=True)):
            out[j] = self._states[m][s:s + self.length]
        return out

    def subset(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Indices of at most ``n`` windows: all of them (in order) when there are no more, else a seeded random
        choice without repeats, in order."""
        if len(self) <= n:
            return np.arange(len(self))
        return np.sort(rng.choice(len(self), size=n, replace=False))


def sliding_windows(motions: list[Motion], length: int, stride: int = 1) -> np.ndarray:
    """All windows [N, length, D] of ``length`` frames, every ``stride`` frames, from each motion (one array;
    :class:`WindowIndex` for data sets too large to copy)."""
    return WindowIndex(motions, length, stride).take()


def short_clips(motions: list[Motion], length: int, limit: int = 5) -> str:
    """Which ``motions`` are shorter than ``length`` frames, with their durations and the duration needed,
    for an error or warning (e.g. ``"3 of 3 clips are shorter than 2.00 s (48 frames at 24 Hz): a.bvh
    1.47 s, ..."``); one entry per source file (phases and tempo copies are one clip)."""
    files: dict[str, float] = {}
    for m in motions:
        if len(m) < length:
            key = source_file(m)
            files[key] = max(files.get(key, 0.0), len(m) / m.fps)
    n_all = len({source_file(m) for m in motions})
    fps = motions[0].fps if motions else float("nan")
    shown = ", ".join(f"{Path(f).name} {d:.2f} s" for f, d in list(files.items())[:limit])
    more = f" and {len(files) - limit} more" if len(files) > limit else ""
    return (f"{len(files)} of {n_all} clips are shorter than {length / fps:.2f} s ({length} frames at {fps:g} Hz, "
            f"observed + predicted): {shown}{more}")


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
