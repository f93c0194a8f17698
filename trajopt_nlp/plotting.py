"""Skeleton pictures for eyeballing data and predictions (matplotlib, Agg, no display needed).

Bones are drawn as lines between the joint and tip positions of
:func:`~trajopt_nlp.kinematics.bone_positions`, one 3D panel per frame, all panels with the same
scale, view and equal aspect, Z up, floor grid at z = 0. Limbs are coloured by side so a mirrored
skeleton or swapped arms are obvious.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from trajopt_nlp.data.motion import Motion
from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.pinocchio_model import bone_positions, world_positions

#: Colour per body group (right arm and left arm must stay distinct).
GROUP_COLOURS = {
    "right arm": "#d62728",
    "left arm": "#1f77b4",
    "right leg": "#ff9f4a",
    "left leg": "#6baed6",
    "trunk": "#404040",
}
_ARM = ("clavicle", "collar", "shoulder", "humerus", "uparm", "upperarm", "arm", "forearm", "radius", "elbow",
        "lowarm", "wrist", "hand", "finger", "thumb")
_LEG = ("hip", "femur", "upleg", "thigh", "tibia", "knee", "leg", "shin", "calf", "foot", "ankle", "toe")


def _own_group(name: str) -> str | None:
    """``'right arm'``, ``'left leg'``... from a bone name (ASF ``rhumerus``, BVH ``RightShoulder``)."""
    low = name.lower().replace("_", "").replace(".", "")
    for prefix, side in (("right", "right"), ("left", "left"), ("r", "right"), ("l", "left")):
        if low.startswith(prefix):
            rest = low[len(prefix):]
            if rest.startswith(_ARM):
                return f"{side} arm"
            if rest.startswith(_LEG):
                return f"{side} leg"
    return None


def _semantic_groups(skeleton: Skeleton) -> dict[str, str]:
    """Limb groups from the semantic frames (:func:`~trajopt_nlp.kinematics.frames.resolve_frames`: the
    skeleton's frame map or a naming convention, so Mixamo, Unity and mapped names too): an arm is the
    shoulder frame's bone and everything below it, a leg the knee frame's bone, its thigh (the parent,
    when the knee is its only child) and everything below."""
    from trajopt_nlp.kinematics.frames import resolve_frames

    try:
        frames = resolve_frames(skeleton).frames
    except ValueError:
        return {}
    children: dict[str | None, list[str]] = {}
    for b in skeleton.bones:
        children.setdefault(b.parent, []).append(b.name)
    out: dict[str, str] = {}
    for side in ("right", "left"):
        for limb, frame in (("arm", "shoulder"), ("leg", "knee")):
            ref = frames.get(f"{side}_{frame}")
            if ref is None or ref[0] not in ("bone", "tip"):
                continue
            top = ref[1] if ref[0] == "bone" else (children.get(ref[1]) or [ref[1]])[0]
            parent = skeleton.bone(top).parent
            stack = [parent] if limb == "leg" and parent is not None and len(children[parent]) == 1 else [top]
            while stack:
                name = stack.pop()
                out.setdefault(name, f"{side} {limb}")
                stack += children.get(name, [])
    return out


def bone_groups(skeleton: Skeleton) -> dict[str, str]:
    """Body group of every bone: from the semantic frames where the skeleton has them, else from the bone
    name (``rhumerus``, ``RightShoulder``); unnamed bones below a limb bone inherit its group."""
    semantic = _semantic_groups(skeleton)
    out: dict[str, str] = {}
    for b in skeleton.bones:
        g = semantic.get(b.name) or _own_group(b.name)
        if g is None and b.parent is not None and out.get(b.parent, "trunk") != "trunk":
            g = out[b.parent]
        out[b.name] = g or "trunk"
    return out


def skeleton_segments(skeleton: Skeleton, states: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Line segments ``(group, start [N, 3], end [N, 3])`` that draw the skeleton at each state.

    Each bone gives joint → tip; a link parent joint → joint is added where the parent's tip is not
    already there (a parent with several children, e.g. BVH hips and chest).
    """
    joints, tips = bone_positions(skeleton, states)
    groups = bone_groups(skeleton)
    segs = []
    for b in skeleton.bones:
        if b.length > 1e-9:
            segs.append((groups[b.name], joints[b.name], tips[b.name]))
        if np.linalg.norm(b.offset) > 1e-9:
            parent = skeleton.bone(b.parent) if b.parent is not None else None
            if parent is None or parent.end_offset is None or not np.allclose(parent.end_offset, b.offset):
                start = joints["base"] if b.parent is None else joints[b.parent]
                g = groups[b.name] if parent is None else groups[parent.name]
                segs.append((g, start, joints[b.name]))
    return segs


def facing_azimuth(skeleton: Skeleton, states: np.ndarray) -> float:
    """Azimuth (degrees from +x) the body faces, averaged over ``states``, from left minus right joints."""
    joints, _ = bone_positions(skeleton, states)
    groups = bone_groups(skeleton)
    left = [joints[n] for n, g in groups.items() if g.startswith("left")]
    right = [joints[n] for n, g in groups.items() if g.startswith("right")]
    if not left or not right:
        return 0.0
    lateral = np.mean(left, axis=0) - np.mean(right, axis=0)  # [N, 3], towards the body's left
    forward = np.cross(lateral, [0.0, 0.0, 1.0])[:, :2]  # left x up = forward (right-handed, Z up)
    norm = np.linalg.norm(forward, axis=1, keepdims=True)
    mean = (forward / np.maximum(norm, 1e-12)).sum(axis=0)
    if np.linalg.norm(mean) < 1e-9:
        return 0.0
    return float(np.degrees(np.arctan2(mean[1], mean[0])))


def shown_frames(n: int, frames: Sequence[int] | None, n_default: int = 4) -> list[int]:
    """The frame indices :func:`plot_skeleton_frames` draws of a clip of ``n`` frames: ``frames`` (negative ones
    counting from the end), or ``n_default`` evenly spaced."""
    if frames is None:
        idx = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n_default, n))})
    else:
        idx = []
        for f in frames:
            i = int(f)
            if not -n <= i < n:
                raise IndexError(f"frame {f} is outside the clip ({n} frames: 0..{n - 1})")
            idx.append(i % n)
    if not idx:
        raise ValueError("no frames to plot")
    return idx


def plot_skeleton_frames(motion: Motion, frames: Sequence[int] | None, out: str | Path,
                         title: str | None = None, *, view: tuple[float, float] | None = None,
                         n_default: int = 4) -> Path:
    """Write :func:`skeleton_frames_figure` to ``out``; returns the written path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    skeleton_frames_figure(motion, frames, title, view=view, n_default=n_default).savefig(out)
    return out


def skeleton_frames_figure(motion: Motion, frames: Sequence[int] | None, title: str | None = None, *,
                           view: tuple[float, float] | None = None, n_default: int = 4) -> Figure:
    """The skeleton at ``frames`` (default: ``n_default`` evenly spaced) as a row of 3D panels.

    ``view`` is ``(elevation, azimuth)`` in degrees; by default the camera is low, on the body's right
    and 10° towards its front (mean facing of the plotted frames), so a right-hand reach stands out
    against the sky and the right arm is on the near side.
    Negative frame indices count from the end.
    """
    idx = shown_frames(len(motion), frames, n_default)
    states = motion.states[idx]
    segs = skeleton_segments(motion.skeleton, states)
    pts = np.concatenate([np.stack([a, b], axis=1) for _, a, b in segs], axis=1) if segs else \
        states[:, None, 0:3]
    # one scale for all panels; each panel centred on the body in that frame
    lo, hi = pts.min(axis=1), pts.max(axis=1)  # [F, 3]
    z_lo = min(0.0, float(lo[:, 2].min()))
    half = 0.5 * max(float((hi[:, :2] - lo[:, :2]).max()), float(hi[:, 2].max()) - z_lo) * 1.04
    centre_xy = 0.5 * (lo[:, :2] + hi[:, :2])
    if view is None:
        view = (8.0, facing_azimuth(motion.skeleton, states) - 80.0)

    k = len(idx)
    fig = Figure(figsize=(3.3 * k + 0.4, 4.6), dpi=110)
    for p, i in enumerate(idx):
        ax = fig.add_subplot(1, k, p + 1, projection="3d")
        cx, cy = centre_xy[p]
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_zlim(z_lo, z_lo + 2 * half)
        ax.set_box_aspect((1, 1, 1), zoom=1.1)
        ax.view_init(elev=view[0], azim=view[1])
        # floor: a light square with a 0.25 m grid
        g = np.arange(np.floor((cx - half) * 4) / 4, cx + half + 1e-9, 0.25)
        h = np.arange(np.floor((cy - half) * 4) / 4, cy + half + 1e-9, 0.25)
        xx, yy = np.meshgrid([cx - half, cx + half], [cy - half, cy + half])
        ax.plot_surface(xx, yy, np.zeros_like(xx), color="#e8e8e8", alpha=0.5, shade=False, zorder=0)
        for x in g:
            ax.plot([x, x], [cy - half, cy + half], [0, 0], color="#c8c8c8", lw=0.5)
        for y in h:
            ax.plot([cx - half, cx + half], [y, y], [0, 0], color="#c8c8c8", lw=0.5)
        for group, a, b in segs:
            lw = 2.6 if group.endswith("arm") else 2.0
            ax.plot(*np.stack([a[p], b[p]], axis=1), color=GROUP_COLOURS[group], lw=lw, solid_capstyle="round")
        base = states[p, 0:3]
        ax.scatter(*base, color="black", s=10)
        ax.set_title(f"frame {i}  (t = {i / motion.fps:.2f} s)", fontsize=9)
        _plain_axes(ax)
    handles = [Line2D([], [], color=c, lw=2.5, label=g) for g, c in GROUP_COLOURS.items()]
    one_row = k >= 2  # a one-panel figure is too narrow for the five entries in one row
    fig.legend(handles=handles, loc="lower center", ncol=len(handles) if one_row else 3, fontsize=8, frameon=False)
    fig.suptitle(title if title is not None else Path(motion.source).name or "motion", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.08 if one_row else 0.13, top=0.88, wspace=0.08)
    fit_zoom(fig, [z for z in ZOOMS if z <= 1.1])  # the height labels inside the figure (they left the first panel)
    return fig


#: Colours of the prediction plots (as in the paper's Figure 3); the observed second is purple.
TRUTH_COLOUR, GRU_COLOUR, OURS_COLOUR, GOAL_COLOUR = "#9a9a9a", "#1f5fd6", "#1a9a3a", "#e0a000"
OBSERVED_COLOUR = "#7b4fa0"
#: Opacity of the oldest and the newest observed pose drawn behind a prediction (a linear ramp).
OBSERVED_ALPHA = (0.06, 0.35)
#: Observed poses drawn behind a prediction panel (evenly spaced, the last observed frame included).
OBSERVED_POSES = 5


def set_equal_axes(ax, lo: np.ndarray, hi: np.ndarray, *, pad: float = 0.05, min_span: float = 0.6,
                   zoom: float = 1.0) -> None:
    """Limits of the 3D axes ``ax`` that hold the box ``[lo, hi]`` (m), at one scale on all three axes.

    Each axis gets the data range plus ``pad`` (m) on both sides, horizontal ranges at least
    ``min_span`` and the floor (z = 0) always inside; the box aspect is set to the three spans, so
    a metre is as long along x, y and z and a standing person keeps their height in the picture.
    """
    lo = np.asarray(lo, dtype=float) - pad
    hi = np.asarray(hi, dtype=float) + pad
    lo[2] = min(lo[2], 0.0)
    for k in (0, 1):
        grow = max(0.0, min_span - (hi[k] - lo[k]))
        lo[k] -= 0.5 * grow
        hi[k] += 0.5 * grow
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo), zoom=zoom)


def _plain_axes(ax) -> None:
    """Heights are worth reading; horizontal ticks only crowd a 3D skeleton picture."""
    ax.set_xticklabels([])
    ax.set_yticklabels([])
    ax.zaxis.set_rotate_label(False)  # else it is drawn along the axis, upside down from some views
    ax.set_zlabel("z [m]", fontsize=7, labelpad=2, rotation=90)
    ax.tick_params(labelsize=6, pad=0)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.pane.set_alpha(0.0)


def _floor(ax) -> None:
    """A light floor at z = 0, drawn first (below every bone: depth sorting would put it over the feet)."""
    ax.computed_zorder = False
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    xx, yy = np.meshgrid([x0, x1], [y0, y1])
    ax.plot_surface(xx, yy, np.zeros_like(xx), color="#e4e4e4", alpha=0.6, shade=False, zorder=0)


@dataclass
class _Layer:
    """One drawn trajectory of a prediction plot."""

    name: str
    colour: str
    segs: list  # skeleton_segments of its states
    hand: np.ndarray  # [T, 3] hand path


def _draw_pose(ax, layer: _Layer, i: int, lw: float, alpha: float) -> None:
    """All bones of ``layer`` at frame ``i`` as one line collection (one artist: fast to draw)."""
    segs = np.stack([np.stack([a[i], b[i]]) for _, a, b in layer.segs])  # [S, 2, 3]
    ax.add_collection3d(Line3DCollection(segs, colors=layer.colour, linewidths=lw, alpha=alpha))


OBSTACLE_COLOUR = "#b03a2e"


class _PredictionScene:
    """What the prediction PNG and GIF draw: the observed second, the trajectories, the goal, the view."""

    def __init__(self, skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None,
                 hand_frame: str) -> None:
        observed = np.asarray(observed, dtype=float)
        self.fps = prediction.fps
        self.steps = len(prediction.states)
        self.goal = None if prediction.goal is None else np.asarray(prediction.goal, dtype=float)
        self.hand = prediction.hand_frame or hand_frame
        runs = [("GRU", GRU_COLOUR, prediction.gru_states)]
        if self.goal is not None:
            runs.append(("goal-conditioned", OURS_COLOUR, prediction.states))
        if truth is not None:
            runs.insert(0, ("ground truth", TRUTH_COLOUR, np.asarray(truth)[: self.steps]))
        self.layers = [self._layer(skeleton, n, c, st) for n, c, st in runs]
        from trajopt_nlp.terms import SHAPES, Obstacle

        self.obstacles = [Obstacle(o["kind"], tuple(o["values"]))
                          for o in prediction.extra.get("obstacles", {}).get("obstacles", [])]
        region = prediction.extra.get("goal_region")  # a goal box (trajopt_nlp.goal_region): a box's wireframe
        self.region = None if region is None else np.stack(SHAPES["box"].outline(  # flat boxes too (a table top)
            np.array([*region["lo"], *region["hi"]], dtype=float), 24))
        self.observed = self._layer(skeleton, "observed", OBSERVED_COLOUR, observed)
        self.n_obs = len(observed)
        pts = [np.concatenate([a, b]) for layer in (self.observed, *self.layers) for _, a, b in layer.segs]
        pts = np.concatenate(pts + ([self.goal[None]] if self.goal is not None else [])
                             + [o.outline().reshape(-1, 3) for o in self.obstacles]
                             + ([self.region.reshape(-1, 3)] if self.region is not None else []))
        self.lo, self.hi = pts.min(axis=0), pts.max(axis=0)
        self.view = (12.0, facing_azimuth(skeleton, observed[-1:]) - 70.0)

    def _layer(self, skeleton: Skeleton, name: str, colour: str, states: np.ndarray) -> _Layer:
        hand = world_positions(skeleton, states, (self.hand,))[:, 0]
        return _Layer(name, colour, skeleton_segments(skeleton, states), hand)

    def axes(self, ax, zoom: float) -> None:
        set_equal_axes(ax, self.lo, self.hi, zoom=zoom)
        ax.view_init(elev=self.view[0], azim=self.view[1])
        _floor(ax)
        _plain_axes(ax)

    def draw_observed(self, ax, upto: int | None = None, poses: int = OBSERVED_POSES,
                      alpha: tuple[float, float] = OBSERVED_ALPHA) -> None:
        """The observed poses up to frame ``upto`` (default: all), oldest faintest, and the hand's path."""
        last = self.n_obs - 1 if upto is None else upto
        idx = sorted({int(round(x)) for x in np.linspace(0, last, min(poses, last + 1))})
        ramp = np.linspace(alpha[0], alpha[1], len(idx)) if len(idx) > 1 else np.array([alpha[1]])
        for i, a in zip(idx, ramp, strict=True):
            _draw_pose(ax, self.observed, i, lw=1.6, alpha=float(a))
        ax.plot(*self.observed.hand[: last + 1].T, color=OBSERVED_COLOUR, lw=1.0, ls=":", alpha=alpha[1])

    def draw_step(self, ax, i: int) -> None:
        """Every trajectory at prediction step ``i`` (0-based) and the hand paths up to it."""
        for layer in self.layers:
            _draw_pose(ax, layer, i, lw=2.0, alpha=0.9)
            ax.plot(*np.concatenate([self.observed.hand[-1:], layer.hand[: i + 1]]).T, color=layer.colour, lw=1.0,
                    ls=":")
        self.draw_goal(ax)

    def draw_goal(self, ax) -> None:
        """The goal star, the goal region and the obstacles."""
        for o in self.obstacles:
            for line in o.outline():
                ax.plot(*line.T, color=OBSTACLE_COLOUR, lw=0.8, alpha=0.6)
        if self.region is not None:
            for line in self.region:
                ax.plot(*line.T, color=GOAL_COLOUR, lw=1.0, alpha=0.8)
        if self.goal is not None:
            ax.scatter(*self.goal, marker="*", s=160, color=GOAL_COLOUR, edgecolor="black", zorder=10)

    def legend(self, fig: Figure, ncol: int | None = None) -> None:
        handles = [Line2D([], [], color=OBSERVED_COLOUR, lw=2.5, alpha=0.5, label="observed (faded: older)")]
        handles += [Line2D([], [], color=layer.colour, lw=2.5, label=layer.name) for layer in self.layers]
        if self.goal is not None:
            handles.append(Line2D([], [], marker="*", ls="", color=GOAL_COLOUR, markeredgecolor="black",
                                  markersize=12, label="goal"))
        if self.region is not None:
            handles.append(Line2D([], [], color=GOAL_COLOUR, lw=1.5, label="goal region"))
        if self.obstacles:
            handles.append(Line2D([], [], color=OBSTACLE_COLOUR, lw=1.5, label="obstacle"))
        fig.legend(handles=handles, loc="lower center", ncol=ncol or len(handles), fontsize=9, frameon=False)


def _status_line(prediction) -> str:
    if prediction.goal is None:
        return "Predicted motion (no goal)"
    line = (f"Predicted motion  —  {prediction.solver}: {prediction.status}, goal error "
            f"{100 * prediction.goal_error:.1f} cm, {1e3 * prediction.wall_time_s:.0f} ms")
    gs = prediction.extra.get("goal_set")
    if gs:
        line += (f"  —  goal {gs['index']} of candidates 0–{gs['candidates'] - 1} (as printed and in the JSON), "
                 f"P = {gs['probability']:.2f}")
    from trajopt_nlp.terms import term_summaries

    extra = term_summaries(prediction.extra)
    return line + ("\n" + ";\n".join(extra) if extra else "")


#: The panels of the prediction PNG, as fractions of the horizon.
PANEL_FRACTIONS = (0.25, 0.5, 0.75, 1.0)
#: Zooms of the 3D boxes tried, largest first: the largest whose tick labels stay inside the panel is kept
#: (a tall, narrow scene fills its panel at 1.3; a wide one needs 1.0 or less, else its height labels overlap
#: the next panel or leave the figure).
ZOOMS = (1.3, 1.2, 1.1, 1.0, 0.9, 0.8)


def fit_zoom(fig: Figure, zooms: Sequence[float] = ZOOMS) -> float:
    """Set every 3D axes of ``fig`` to the largest of ``zooms`` at which each one's drawn width (box, ticks,
    labels, its short title) stays within its own panel, so that nothing overlaps the next panel or leaves the
    figure; returns it (the smallest if none fits). Only the width is checked: each title sits above its panel
    on purpose."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    axes = [ax for ax in fig.axes if ax.name == "3d"]
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    for zoom in zooms:
        for ax in axes:
            ax.set_box_aspect(ax.get_box_aspect(), zoom=zoom)
        canvas.draw()
        renderer = canvas.get_renderer()
        inside = True
        for ax in axes:
            box, pos = ax.get_tightbbox(renderer), ax.get_position().transformed(fig.transFigure)
            inside &= box.x0 >= pos.x0 - 1 and box.x1 <= pos.x1 + 1
        if inside:
            return zoom
    return zooms[-1]


def prediction_figure(skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None = None,
                      times: Sequence[float] | None = None, hand_frame: str = "right_wrist") -> Figure:
    """The prediction as a row of 3D panels at ``times`` (s) after the last observed frame (default: a quarter,
    half, three quarters and all of the horizon, so the last panel is where the hand meets the goal).

    Each panel shows the observed second faded (:data:`OBSERVED_POSES` poses, older ones fainter),
    the ground truth grey (when known), the GRU blue, the goal-conditioned prediction green, the
    goal as a star and the hand paths up to that time. All panels share one view and equal-scale
    axes (:func:`set_equal_axes`), so heights and distances read true.
    """
    scene = _PredictionScene(skeleton, observed, prediction, truth, hand_frame)
    if times is None:
        times = [f * scene.steps / scene.fps for f in PANEL_FRACTIONS]
    idx = sorted({min(scene.steps, max(1, int(round(t * scene.fps)))) - 1 for t in times})
    k = len(idx)
    fig = Figure(figsize=(3.0 * k + 0.4, 5.2), dpi=110)
    for p, i in enumerate(idx):
        ax = fig.add_subplot(1, k, p + 1, projection="3d")
        scene.axes(ax, zoom=ZOOMS[0])
        scene.draw_observed(ax)
        scene.draw_step(ax, i)
        ax.set_title(f"t = +{(i + 1) / scene.fps:.2f} s", fontsize=9, y=1.1)
    scene.legend(fig)
    title = _status_line(prediction)
    fig.suptitle(title, fontsize=11)
    # each summary line of a term (obstacles, limits, upright) takes about 0.04 of the height: keep the panels below
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.1, top=0.9 - 0.04 * title.count("\n"), wspace=0.0)
    fit_zoom(fig)
    return fig


def plot_prediction(skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None,
                    out: str | Path, times: Sequence[float] | None = None,
                    hand_frame: str = "right_wrist") -> Path:
    """Write :func:`prediction_figure` to the PNG ``out``; returns the path."""
    fig = prediction_figure(skeleton, observed, prediction, truth, times, hand_frame)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def prediction_animation(skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None = None,
                         hand_frame: str = "right_wrist", fps: float | None = None) -> FuncAnimation:
    """An animation of the observed frames, then the predicted ones (one frame each, ``fps``: the model's).

    While observed, the person is drawn solid over a faded trail of the earlier observed poses;
    while predicted, the trajectories as in :func:`prediction_figure` over the faded observed second.
    """
    scene = _PredictionScene(skeleton, observed, prediction, truth, hand_frame)
    fig = Figure(figsize=(4.6, 5.6), dpi=90)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    scene.legend(fig, ncol=2)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.14, top=0.93)
    n_obs = scene.n_obs
    scene.axes(ax, zoom=ZOOMS[0])
    zoom = fit_zoom(fig, [z for z in ZOOMS if z <= 1.1])  # one box for every frame

    def draw(f: int):
        ax.cla()
        scene.axes(ax, zoom=zoom)
        if f < n_obs:
            if f > 0:
                scene.draw_observed(ax, upto=f - 1)
            _draw_pose(ax, scene.observed, f, lw=2.0, alpha=1.0)
            scene.draw_goal(ax)
            ax.set_title(f"observed  t = {(f - n_obs + 1) / scene.fps:+.2f} s", fontsize=10)
        else:
            scene.draw_observed(ax)
            scene.draw_step(ax, f - n_obs)
            ax.set_title(f"predicted  t = +{(f - n_obs + 1) / scene.fps:.2f} s", fontsize=10)
        return []

    return FuncAnimation(fig, draw, frames=n_obs + scene.steps, interval=1000.0 / (fps or scene.fps),
                         blit=False)


def write_prediction_gif(skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None,
                         out: str | Path, hand_frame: str = "right_wrist", fps: float | None = None) -> Path:
    """Write :func:`prediction_animation` as an animated GIF (Pillow); one GIF frame per motion frame."""
    anim = prediction_animation(skeleton, observed, prediction, truth, hand_frame, fps)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(out, writer=PillowWriter(fps=fps or prediction.fps))
    return out
