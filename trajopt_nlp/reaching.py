"""The reaching test set (the paper's goal-conditioned evaluation) and goal-informed wrist baselines.

Selection
---------
All HDM05 clips of the **test actors** ``mm`` and ``tr`` in the classes ``grabHighR`` (reach up and
grab an object from a high shelf with the right hand) and ``depositFloorR`` (put an object down on
the floor with the right hand): 13 + 14 = 27 clips. These are the only HDM05 classes in our clip set
whose motion is a right-hand reach to a place, which is what the paper's Figure 3 / reaching table
evaluate; the classes with two-handed or rhythmic arm motion (``rotateArms…``, ``throwBasketball``,
``elbowToKnee…``) have no single target a wrist goal could stand for, and the others (hops, jogging,
kicks, sneaking, squats, lying down) are leg or whole-body motions. The train actors ``bd``, ``bk``,
``dg`` never appear here (the model is trained on them, reaching clips included).

Arrival detection (per clip, at the clip's own 120 Hz)
------------------------------------------------------
The right-wrist trajectory ``w(t)`` comes from the library's FK (:func:`~trajopt_nlp.kinematics.world_positions`,
semantic frame ``right_wrist`` = the joint of ASF bone ``rwrist``); its speed ``v(t)`` is the central-difference
speed smoothed by a 5-frame (42 ms) moving average.

1. **Height band**: ``t_band`` = the first frame where the wrist height is within 2 cm of its
   extreme over the clip (max z for ``grabHighR``, min z for ``depositFloorR``).
2. **Stop refinement**: arrival ``t_a`` = the first frame in ``[t_band, t_band + 0.5 s]`` where
   ``v < 0.2 m/s``; if the speed never drops that low there, the speed minimum in that interval.
3. **Hold**: ``hold`` = how long the wrist then stays within 5 cm of its position at ``t_a`` (from
   ``t_a`` to the first frame outside that ball; the clip end if it never leaves).

Why not simpler rules: a speed-only rule ("the speed minimum after the speed peak") picks, on
clips that end with the hand coming back, a minimum of the return motion or the clip end. The
height band alone fires on every ``grabHighR`` clip while the hand still moves at 0.5–1.6 m/s (the
last part of a shelf reach is horizontal, not vertical), so its "hold" is 0.08 s (median) and the
hand stops 5–18 cm (median 11 cm) further on; the stop refinement moves the arrival to where the
hand has actually stopped (0.12–0.34 s later on ``grabHighR``, 0.03–0.13 s on ``depositFloorR``).
Two ``depositFloorR`` clips (``mm_024``, ``tr_032``) put the hand down twice (a first stop 9–15 cm
higher, then a second, lower one after a sideways move); the height band picks the lower one.
Results (27 clips): ``grabHighR`` arrival 0.73–1.73 s after the clip start (median 0.97 s), hold
median 0.33 s; ``depositFloorR`` arrival 0.85–2.88 s (median 1.63 s), hold median 0.18 s; the
per-clip values are printed by :func:`arrival_table`.

General arrival rule (unlabelled clips, any fps, either hand)
--------------------------------------------------------------
For a folder of the user's own clips there are no class labels, so no height band: a **reach**
is a hand movement with a clear speed peak that ends in a stop (:func:`detect_reaches`). With
``v(t)`` the hand's (semantic frame ``right_wrist`` or ``left_wrist``, :data:`HAND_FRAMES`) speed,
smoothed over the same 42 ms as above:

1. **Stops**: the runs of frames with ``v < STOP_SPEED`` (0.2 m/s, as above) that last at least
   ``STOP_HOLD_S`` (0.05 s); a run cut off by the clip's end counts only if it is that long too.
2. **Reaches**: each stretch of movement between two stops (or the clip start and the first stop)
   whose speed peak is at least ``PEAK_SPEED`` (0.8 m/s) is a reach; its **arrival** is the first
   frame of the stop that ends it (the same "first frame below 0.2 m/s" as the HDM05 stop
   refinement), its hold as above (5 cm ball). A clip can hold several reaches (``#k`` in the name).

Why these numbers (measured on the *train* actors' 34 ``grabHighR``/``depositFloorR`` clips, never
on ``mm``/``tr``): the reaches' peak wrist speeds are 1.1–2.3 m/s (median 1.6 m/s), the other
movements between two stops in these clips (small hand adjustments) peak at 0.29–0.77 m/s, and a
minimum-jerk 0.3 m reach in 0.7 s peaks at 1.875 · 0.3 / 0.7 = 0.8 m/s; so 0.8 m/s keeps short
reaches and drops the adjustments. These reaches stop only briefly (below 0.2 m/s for 0.03–0.65 s, often under
0.1 s, since the hand grabs and returns), so the stop must hold only 0.05 s; 0.08 s already misses
one clip's reach. With these values the rule finds a reach on all 34 clips; the one nearest the
HDM05 rule's arrival is the same frame on 27 clips, within 0.1 s on 29, at most 0.92 s away (a
clip whose HDM05 arrival is a speed minimum above 0.2 m/s); 8 clips have a second reach (the hand
coming back to rest), which the general rule counts as a reach of its own. What it cannot see: a
reach that ends without a stop (a throw, or a hand that turns back at once) and a movement that
reaches twice without stopping in between (one reach, arriving at the final stop).

Window rule (at the model fps, default 24 Hz)
---------------------------------------------
With ``t_a`` the arrival and ``hold`` as above (120 Hz frames):

* ``end = max(t_a, 1.25 s)`` if the wrist is still inside the hold at that time (always true when
  ``t_a >= 1.25 s``); the prediction is then the 1 s before ``end`` and the observed part the up to
  1 s (24 frames, as in :func:`trajopt_nlp.evaluate.evaluate_all`) before that;
* otherwise (an early reach with a short hold) ``end = t_a`` and the prediction is shorter: it
  starts 0.25 s after the first frame, i.e. lasts ``t_a - 0.25 s`` (rounded down to frames), so that
  at least 0.25 s is observed; :func:`trajopt_nlp.evaluate.evaluate_reaching` counts such windows
  only at the horizons they cover and reports ``n_per_horizon``.

"At least 0.25 s observed" means the first and last observed frames are 0.25 s apart (7 frames
at 24 Hz). The window lands on the 24 Hz grid exactly: the 120 Hz clip is decimated with the phase
``end mod 5`` (``states[phase::5]``), which puts ``end`` on a frame, so the goal is the true wrist
position at an original capture frame, never an interpolated one (a clip whose fps is not a
multiple of the model's is resampled instead, and ``end`` rounded to the nearest model frame). The
**goal** is the true wrist position (world frame; the right wrist, or the reach's hand) at ``end``,
as in the paper. Horizons are counted from the last observed frame.

If fewer than ``min_windows`` (25) windows result, a second window per reach is added with
``end`` 0.25 s earlier (same phase; same observed/prediction rule, so at least 0.25 s observed; its
goal is the wrist at that earlier end) and labelled ``shift = "-0.25s"``. With the rules above the
27 clips give 27 windows, so no shifted window is added by default (``shifted=True`` forces them).

Baselines
---------
:func:`interp_wrist` (the paper's "interpolation" baseline) moves the wrist on a straight line at
constant speed from its last observed position to the goal; :func:`minjerk_wrist` uses the
minimum-jerk position profile ``10τ³ − 15τ⁴ + 6τ⁵`` (Flash & Hogan, rest to rest: zero velocity and
acceleration at both ends) on the same straight line. ``minjerk_wrist(..., match_velocity=True)`` is
the general quintic that starts with the observed wrist velocity (backward difference of the last
two observed frames) and zero acceleration and ends at rest at the goal; the default rows use the
rest-to-rest profile. Both produce wrist positions only (no body), step ``k = 1..n`` at
``τ = k / n``, so step ``n`` is exactly the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d

from trajopt_nlp.data import Motion, Skeleton, load_motion
from trajopt_nlp.dataset import REACH_CLASSES, TEST_ACTORS, ClipInfo, hdm05_clips, load_clip
from trajopt_nlp.kinematics.frames import HAND_FRAMES
from trajopt_nlp.kinematics.pinocchio_model import world_positions

#: +1: the reach goes up (arrival near max height); -1: down (near min height).
REACH_DIRECTION = {"grabHighR": 1, "depositFloorR": -1}
HEIGHT_BAND_M = 0.02  # arrival candidate: within this of the extreme height
STOP_SPEED = 0.2  # m/s: "the hand has stopped"
REFINE_S = 0.5  # look for the stop this long after the height-band frame
SPEED_SMOOTH_FRAMES = 5  # moving average of the 120 Hz speed
HOLD_RADIUS_M = 0.05  # the hold: wrist within this of its arrival position
MIN_END_S = 1.25  # = MIN_OBSERVED_S + PREDICTED_S
PREDICTED_S = 1.0
OBSERVED_S = 1.0
MIN_OBSERVED_S = 0.25
#: A window predicts at least this long, the first evaluation horizon (``evaluate.HORIZONS_MS[0]``): a shorter
#: prediction counts at no horizon, yet it would count in the number of windows and in goal inference.
MIN_PREDICTED_S = 0.125
SHIFT_S = 0.25
MIN_WINDOWS = 25
PEAK_SPEED = 0.8  # m/s: general rule, a movement is a reach if its speed peak reaches this
STOP_HOLD_S = 0.05  # general rule: a stop is speed < STOP_SPEED for at least this long
SPEED_SMOOTH_S = SPEED_SMOOTH_FRAMES / 120.0  # the 5 frames at HDM05's 120 Hz, for clips at any fps

#: One-paragraph protocol text for tables and JSON.
PROTOCOL = (
    "Reaching test set: HDM05 test actors mm, tr; classes grabHighR and depositFloorR (27 right-hand reaches). "
    "Arrival (120 Hz, right wrist from skeleton FK): first frame within 2 cm of the clip's extreme wrist height "
    "(max for grabHighR, min for depositFloorR), refined to the first frame within the next 0.5 s where the "
    "smoothed wrist speed is below 0.2 m/s (else the speed minimum there); the hold is how long the wrist then "
    "stays within 5 cm. Window end = max(arrival, 1.25 s) if still inside the hold, else the arrival with a "
    "shorter prediction (at least 0.25 s observed); the prediction is the (up to) 1 s before the end, the "
    "observed part the up to 1 s before that; the 24 Hz decimation phase puts the end on a frame. Goal = true "
    "right-wrist position at the end. Horizons count from the last observed frame; a window counts only at "
    "the horizons its prediction covers (n per horizon)."
)

#: The protocol text of reaching windows found by the general arrival rule (:func:`detect_reaches`).
SPEED_PROTOCOL = (
    "Reaching test set: every reach the general arrival rule finds in the test files. Reach (clip fps, the hand's "
    f"wrist from skeleton FK, speed smoothed over 42 ms): a movement between two stops (speed below {STOP_SPEED:g} "
    f"m/s for at least {STOP_HOLD_S:g} s) whose speed peak is at least {PEAK_SPEED:g} m/s; arrival = the first "
    "frame of the stop that ends it; the hold is how long the wrist then stays within 5 cm. Window end = "
    "max(arrival, 1.25 s) if still inside the hold, else the arrival with a shorter prediction (at least 0.25 s "
    "observed); the prediction is the (up to) 1 s before the end, the observed part the up to 1 s before that. Goal "
    "= true wrist position at the end. Horizons count from the last observed frame; a window counts only at the "
    "horizons its prediction covers (n per horizon)."
)


def wrist_positions(skeleton: Skeleton, states: np.ndarray, frame: str = "right_wrist") -> np.ndarray:
    """World positions [N, 3] of a semantic frame (default the right wrist)."""
    return world_positions(skeleton, states, (frame,))[:, 0]


def wrist_speed(wrist: np.ndarray, fps: float, smooth: int = SPEED_SMOOTH_FRAMES) -> np.ndarray:
    """Speed [N] (m/s): central differences, then a ``smooth``-frame moving average."""
    v = np.linalg.norm(np.gradient(np.asarray(wrist, dtype=float), axis=0), axis=1) * fps
    return uniform_filter1d(v, smooth, mode="nearest") if smooth > 1 else v


@dataclass(frozen=True)
class Arrival:
    """Detected arrival of one reach (frames at the clip's own fps)."""

    band_frame: int  # first frame within HEIGHT_BAND_M of the extreme height
    frame: int  # arrival (after the stop refinement)
    hold_frames: int  # frames from the arrival until the wrist leaves the HOLD_RADIUS_M ball
    fps: float
    extreme_z: float
    speed_at_band: float
    speed_at_arrival: float
    hold_to_clip_end: bool  # the wrist never left the ball before the clip ended
    #: "height": the HDM05 rule (:func:`detect_arrival`); "speed": the general rule (:func:`detect_reaches`),
    #: where ``band_frame``/``speed_at_band`` are the speed peak and ``extreme_z`` the wrist height at arrival
    rule: str = "height"

    @property
    def arrival_s(self) -> float:
        return self.frame / self.fps

    @property
    def band_s(self) -> float:
        return self.band_frame / self.fps

    @property
    def hold_s(self) -> float:
        return self.hold_frames / self.fps


def detect_arrival(wrist: np.ndarray, fps: float, motion_class: str) -> Arrival:
    """Arrival of a right-hand reach from the wrist trajectory [N, 3] (see the module docstring)."""
    if motion_class not in REACH_DIRECTION:
        raise ValueError(f"not a reaching class: {motion_class!r} (expected one of {sorted(REACH_DIRECTION)})")
    wrist = np.asarray(wrist, dtype=float)
    if wrist.ndim != 2 or wrist.shape[1] != 3 or len(wrist) < 3:
        raise ValueError(f"wrist trajectory must be [N >= 3, 3], got {wrist.shape}")
    sign = REACH_DIRECTION[motion_class]
    z = wrist[:, 2]
    z_ext = float(z.max() if sign > 0 else z.min())
    band = int(np.argmax(np.abs(z - z_ext) <= HEIGHT_BAND_M))
    speed = wrist_speed(wrist, fps)
    stop = min(len(wrist), band + int(round(REFINE_S * fps)) + 1)
    seg = speed[band:stop]
    slow = np.nonzero(seg < STOP_SPEED)[0]
    arr = band + int(slow[0] if len(slow) else np.argmin(seg))
    hold, to_end = _hold(wrist, arr)
    return Arrival(band, arr, hold, float(fps), z_ext, float(speed[band]), float(speed[arr]), to_end)


def _hold(wrist: np.ndarray, arr: int) -> tuple[int, bool]:
    """Frames from ``arr`` until the wrist leaves the HOLD_RADIUS_M ball, and whether it never does."""
    dist = np.linalg.norm(wrist[arr:] - wrist[arr], axis=1)
    out = np.nonzero(dist > HOLD_RADIUS_M)[0]
    return (int(out[0]), False) if len(out) else (len(wrist) - arr, True)


def detect_reaches(wrist: np.ndarray, fps: float, peak_speed: float = PEAK_SPEED, stop_speed: float = STOP_SPEED,
                   stop_hold_s: float = STOP_HOLD_S) -> list[Arrival]:
    """Every reach of the general arrival rule in a hand trajectory [N, 3] (see the module docstring).

    A stop is a run of at least ``stop_hold_s`` below ``stop_speed``; a reach is the movement before
    a stop (since the previous stop or the clip start) with a speed peak of at least ``peak_speed``.
    Returns one :class:`Arrival` (``rule="speed"``) per reach, in time order.
    """
    wrist = np.asarray(wrist, dtype=float)
    if wrist.ndim != 2 or wrist.shape[1] != 3 or len(wrist) < 3:
        raise ValueError(f"wrist trajectory must be [N >= 3, 3], got {wrist.shape}")
    if not (fps > 0 and peak_speed > stop_speed > 0 and stop_hold_s >= 0):
        raise ValueError(f"need fps > 0 and peak_speed > stop_speed > 0, got {fps}, {peak_speed}, {stop_speed}")
    speed = wrist_speed(wrist, fps, max(1, int(round(SPEED_SMOOTH_S * fps))))
    min_run = max(1, int(round(stop_hold_s * fps)))
    slow = np.concatenate([[False], speed < stop_speed, [False]])
    edges = np.diff(slow.astype(int))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]  # runs [start, end)
    out, prev_end = [], 0
    for a, b in zip(starts, ends, strict=True):
        if b - a < min_run:
            continue
        if a > prev_end:
            peak = prev_end + int(np.argmax(speed[prev_end:a]))
            if speed[peak] >= peak_speed:
                hold, to_end = _hold(wrist, int(a))
                out.append(Arrival(peak, int(a), hold, float(fps), float(wrist[a, 2]), float(speed[peak]),
                                   float(speed[a]), to_end, "speed"))
        prev_end = int(b)
    return out


@dataclass(frozen=True)
class Reach:
    """One reach at its clip's own fps, with its detected arrival (a clip may hold several)."""

    clip: ClipInfo
    motion: Motion
    wrist: np.ndarray  # [N, 3] at motion.fps, of ``frame``
    arrival: Arrival
    frame: str = "right_wrist"  # the hand's semantic frame (the goal point)
    index: int | None = None  # k-th reach of the clip (general rule); None: the clip's one HDM05 reach


def reaches(data_root: str | Path, actors: tuple[str, ...] = TEST_ACTORS,
            classes: tuple[str, ...] = REACH_CLASSES) -> list[Reach]:
    """Load the reaching clips (default: test actors, grabHighR + depositFloorR) and detect arrivals."""
    out = []
    for c in hdm05_clips(data_root, actors, classes):
        m = load_motion(c.path)
        w = wrist_positions(m.skeleton, m.states)
        out.append(Reach(c, m, w, detect_arrival(w, m.fps, c.motion_class)))
    return out


def speed_reaches(clips: list[ClipInfo], hand: str = "right", frame_map=None, units: str | float | None = None,
                  up: str | None = None) -> list[Reach]:
    """Load clips (with the user's ``frame_map``, if any; BVH ``units``/``up`` as in
    :func:`~trajopt_nlp.dataset.load_clip`) and find every reach of ``hand`` by the general arrival rule
    (:func:`detect_reaches`)."""
    if hand not in HAND_FRAMES:
        raise ValueError(f"hand must be one of {sorted(HAND_FRAMES)}, got {hand!r}")
    frame = HAND_FRAMES[hand]
    out = []
    for c in clips:
        m = load_clip(c.path, frame_map, units, up)
        w = wrist_positions(m.skeleton, m.states, frame)
        out += [Reach(c, m, w, a, frame, k) for k, a in enumerate(detect_reaches(w, m.fps))]
    return out


@dataclass
class ReachWindow:
    """One evaluation window: observed states, true continuation and the goal (world frame)."""

    path: Path
    actor: str
    motion_class: str
    skeleton: Skeleton
    observed: np.ndarray  # [t_obs, D]
    truth: np.ndarray  # [t_pred, D]; truth[-1] is the state at ``end_s``
    goal: np.ndarray  # (3,) true wrist (of ``hand_frame``) at ``end_s``
    fps: float
    arrival_s: float  # detected arrival (clip time, s)
    end_s: float  # window end (clip time, s)
    hold_s: float
    shift: str = "none"  # "none" or "-0.25s" (the second window per reach)
    end_rule: str = "hold"  # "hold": end = max(arrival, 1.25 s) inside the hold; "arrival": shortened
    phase: int = 0  # decimation phase at the source fps
    extra: dict = field(default_factory=dict)
    hand_frame: str = "right_wrist"  # the goal's semantic frame
    reach_index: int | None = None  # k-th reach of the clip (general rule), None for the HDM05 rule

    @property
    def name(self) -> str:
        k = "" if self.reach_index is None else f"#{self.reach_index}"
        return Path(self.path).stem + k + ("" if self.shift == "none" else f"@{self.shift}")

    @property
    def n_obs(self) -> int:
        return len(self.observed)

    @property
    def n_pred(self) -> int:
        return len(self.truth)

    @property
    def predicted_s(self) -> float:
        return self.n_pred / self.fps

    @property
    def observed_end_s(self) -> float:
        """Clip time of the last observed frame (horizons count from here)."""
        return self.end_s - self.predicted_s

    @property
    def last_observed_wrist(self) -> np.ndarray:
        return wrist_positions(self.skeleton, self.observed[-1:], self.hand_frame)[0]

    def truth_wrist(self) -> np.ndarray:
        """True wrist positions [t_pred, 3] (of ``hand_frame``) over the prediction."""
        return wrist_positions(self.skeleton, self.truth, self.hand_frame)

    def summary(self) -> dict:
        return {"clip": Path(self.path).name, "actor": self.actor, "class": self.motion_class, "shift": self.shift,
                "end_rule": self.end_rule, "arrival_s": round(self.arrival_s, 4), "hold_s": round(self.hold_s, 4),
                "end_s": round(self.end_s, 4), "observed_s": round(self.n_obs / self.fps, 4),
                "predicted_s": round(self.predicted_s, 4), "n_obs": self.n_obs, "n_pred": self.n_pred,
                "phase": self.phase, "goal": [round(float(g), 4) for g in self.goal],
                **({} if self.reach_index is None else {"reach": self.reach_index, "hand_frame": self.hand_frame})}


def _window(reach: Reach, end: int, fps: float, shift: str, end_rule: str) -> ReachWindow | None:
    """The window ending at source frame ``end`` (None where less than :data:`MIN_PREDICTED_S` fits)."""
    m = reach.motion
    ratio = m.fps / fps
    r = int(round(ratio))
    if abs(ratio - r) <= 1e-9 and r >= 1:
        phase = end % r
        s = m.states[phase::r]
        e = (end - phase) // r  # index of the end frame in the decimated sequence
        end_s = end / m.fps
    else:  # no integer decimation: resample, the end on the nearest model frame
        phase = 0
        s = m.resample(fps).states
        e = min(int(round(end * fps / m.fps)), len(s) - 1)
        end_s = e / fps
    min_last_obs = int(np.ceil(MIN_OBSERVED_S * fps - 1e-9))  # first/last observed frames >= 0.25 s apart
    n_pred = min(int(round(PREDICTED_S * fps)), e - min_last_obs)
    if n_pred < max(1, int(round(MIN_PREDICTED_S * fps))):
        return None
    last_obs = e - n_pred
    first_obs = max(0, last_obs - int(round(OBSERVED_S * fps)) + 1)
    truth = s[last_obs + 1:e + 1].copy()
    goal = wrist_positions(m.skeleton, truth[-1:], reach.frame)[0]
    a = reach.arrival
    return ReachWindow(reach.clip.path, reach.clip.actor, reach.clip.motion_class, m.skeleton,
                       s[first_obs:last_obs + 1].copy(), truth, goal, float(fps), a.arrival_s, end_s,
                       a.hold_s, shift, end_rule, phase,
                       {"end_frame_src": end, "src_fps": m.fps, "band_s": a.band_s, "arrival_rule": a.rule},
                       reach.frame, reach.index)


def window_end(reach: Reach) -> tuple[int, str]:
    """Source frame of the window end and the rule used ("hold" or "arrival")."""
    a = reach.arrival
    min_end = int(round(MIN_END_S * a.fps))
    if a.frame >= min_end:
        return a.frame, "hold"
    if min_end - a.frame < a.hold_frames:  # every frame from the arrival to min_end is inside the ball
        return min_end, "hold"
    return a.frame, "arrival"


def reaching_windows(data_root: str | Path, fps: float = 24.0, *, shifted: bool | None = None,
                     min_windows: int = MIN_WINDOWS, reach_list: list[Reach] | None = None) -> list[ReachWindow]:
    """The reaching evaluation windows (see the module docstring), sorted by clip.

    ``shifted``: add the second window per reach (end 0.25 s earlier); ``None`` (default) adds them only
    when fewer than ``min_windows`` main windows result. ``reach_list`` reuses already loaded reaches.
    A shifted window that cannot shift is not added: when a reach arrives early in its clip, both windows
    start predicting at the earliest allowed point (:data:`MIN_OBSERVED_S` observed) and so observe the
    same frames; the shifted one would only be a shorter copy of the main one (the same unconditioned
    prediction, its truth a prefix) and count one window twice in the means and their SEM.
    """
    rs = reaches(data_root) if reach_list is None else reach_list
    main: list[ReachWindow] = []
    ends: list[tuple[Reach, int, ReachWindow]] = []
    for r in rs:
        end, rule = window_end(r)
        w = _window(r, end, fps, "none", rule)
        if w is not None:
            main.append(w)
            ends.append((r, end, w))
    if shifted is None:
        shifted = len(main) < min_windows
    out = list(main)
    if shifted:
        for r, end, m in ends:
            w = _window(r, end - int(round(SHIFT_S * r.motion.fps)), fps, f"-{SHIFT_S:g}s", "shifted")
            if w is not None and not (w.phase == m.phase and w.observed.shape == m.observed.shape
                                      and np.array_equal(w.observed, m.observed)):
                out.append(w)
        out.sort(key=lambda w: (str(w.path), w.reach_index or 0, w.shift != "none"))
    return out


# ----------------------------------------------------------------------------- baselines


def minjerk_profile(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (0 → 1, rest to rest)."""
    t = np.asarray(tau, dtype=float)
    return t ** 3 * (10.0 - 15.0 * t + 6.0 * t ** 2)


def minjerk_velocity(tau: np.ndarray) -> np.ndarray:
    """ds/dτ = 30τ² (1 − τ)²."""
    t = np.asarray(tau, dtype=float)
    return 30.0 * t ** 2 * (1.0 - t) ** 2


def _steps(n: int) -> np.ndarray:
    if n < 1:
        raise ValueError(f"need at least one predicted step, got {n}")
    return np.arange(1, n + 1, dtype=float) / n


def interp_path(start: np.ndarray, goal: np.ndarray, n: int) -> np.ndarray:
    """Straight line at constant speed: [n, 3], step k at τ = k/n; the last row is exactly ``goal``."""
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    out = start + _steps(n)[:, None] * (goal - start)
    out[-1] = goal
    return out


def minjerk_path(start: np.ndarray, goal: np.ndarray, n: int, v0: np.ndarray | None = None,
                 duration_s: float | None = None) -> np.ndarray:
    """Minimum-jerk path [n, 3] from ``start`` to ``goal``, step k at τ = k/n; the last row is ``goal``.

    Without ``v0``: rest to rest, ``start + (goal - start) s(τ)``. With ``v0`` (m/s) and the prediction
    ``duration_s``: the quintic with p(0) = start, p'(0) = v0, p''(0) = 0, p(T) = goal, p'(T) = p''(T) = 0.
    """
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    tau = _steps(n)
    if v0 is None:
        out = start + minjerk_profile(tau)[:, None] * (goal - start)
    else:
        if duration_s is None or duration_s <= 0:
            raise ValueError("matching the initial velocity needs the prediction duration_s > 0")
        a1 = np.asarray(v0, dtype=float) * duration_s  # dp/dτ at τ = 0
        # c3 + c4 + c5 = goal - start - a1;  3c3 + 4c4 + 5c5 = -a1;  6c3 + 12c4 + 20c5 = 0
        m = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])
        rhs = np.stack([goal - start - a1, -a1, np.zeros(3)])
        c3, c4, c5 = np.linalg.solve(m, rhs)
        t = tau[:, None]
        out = start + a1 * t + c3 * t ** 3 + c4 * t ** 4 + c5 * t ** 5
    out[-1] = goal
    return out


def observed_wrist_velocity(w: ReachWindow) -> np.ndarray:
    """Wrist velocity (m/s) at the last observed frame, backward difference (zero for one frame)."""
    if w.n_obs < 2:
        return np.zeros(3)
    p = wrist_positions(w.skeleton, w.observed[-2:], w.hand_frame)
    return (p[1] - p[0]) * w.fps


def interp_wrist(w: ReachWindow) -> np.ndarray:
    """Paper baseline: the wrist [t_pred, 3] on a straight line from its last observed position to the goal."""
    return interp_path(w.last_observed_wrist, w.goal, w.n_pred)


def minjerk_wrist(w: ReachWindow, match_velocity: bool = False) -> np.ndarray:
    """Minimum-jerk wrist [t_pred, 3] to the goal (rest to rest, or starting with the observed velocity)."""
    v0 = observed_wrist_velocity(w) if match_velocity else None
    return minjerk_path(w.last_observed_wrist, w.goal, w.n_pred, v0, w.predicted_s)


def arrival_table(rs: list[Reach], windows: list[ReachWindow] | None = None) -> str:
    """Markdown table: per clip, the height-band frame, arrival, speeds, hold and the window."""
    by_clip = {}
    for w in windows or []:
        if w.shift == "none":
            by_clip[Path(w.path).name] = w
    lines = ["| clip | class | duration s | band s | v band m/s | arrival s | v arrival m/s | hold s | "
             "end s | rule | pred s | obs frames |", "| --- |" + " --- |" * 11]
    for r in rs:
        a = r.arrival
        w = by_clip.get(r.clip.path.name)
        win = f"{w.end_s:.3f} | {w.end_rule} | {w.predicted_s:.3f} | {w.n_obs}" if w else "- | - | - | -"
        lines.append(f"| {r.clip.path.stem} | {r.clip.motion_class} | {r.motion.duration:.2f} | {a.band_s:.3f} | "
                     f"{a.speed_at_band:.2f} | {a.arrival_s:.3f} | {a.speed_at_arrival:.2f} | {a.hold_s:.3f}"
                     f"{'+' if a.hold_to_clip_end else ''} | {win} |")
    for cls in sorted({r.clip.motion_class for r in rs}):
        arr = np.array([r.arrival.arrival_s for r in rs if r.clip.motion_class == cls])
        hold = np.array([r.arrival.hold_s for r in rs if r.clip.motion_class == cls])
        lines.append(f"\n{cls}: {len(arr)} clips, arrival {arr.min():.2f}–{arr.max():.2f} s (median "
                     f"{np.median(arr):.2f} s), hold median {np.median(hold):.2f} s")
    return "\n".join(lines)
