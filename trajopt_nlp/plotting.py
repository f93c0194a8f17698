"""Skeleton pictures for eyeballing data and predictions (matplotlib, Agg, no display needed).

Bones are drawn as lines between the joint and tip positions of :func:`skeleton_fk`, one 3D
panel per frame, all panels with the same scale, view and equal aspect, Z up, floor grid at z = 0.
Limbs are coloured by side so a mirrored skeleton or swapped arms are obvious.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from trajopt_nlp.data.motion import Motion
from trajopt_nlp.data.skeleton import Skeleton
from trajopt_nlp.kinematics.skeleton_fk import semantic_positions, skeleton_fk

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


def bone_groups(skeleton: Skeleton) -> dict[str, str]:
    """Body group of every bone; unnamed bones below a limb bone inherit its group."""
    out: dict[str, str] = {}
    for b in skeleton.bones:
        g = _own_group(b.name)
        if g is None and b.parent is not None and out.get(b.parent, "trunk") != "trunk":
            g = out[b.parent]
        out[b.name] = g or "trunk"
    return out


def skeleton_segments(skeleton: Skeleton, states: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Line segments ``(group, start [N, 3], end [N, 3])`` that draw the skeleton at each state.

    Each bone gives joint → tip; a link parent joint → joint is added where the parent's tip is not
    already there (a parent with several children, e.g. BVH hips and chest).
    """
    joints, tips = skeleton_fk(skeleton, states)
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
    joints, _ = skeleton_fk(skeleton, states)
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


def plot_skeleton_frames(motion: Motion, frames: Sequence[int] | None, out: str | Path,
                         title: str | None = None, *, view: tuple[float, float] | None = None,
                         n_default: int = 4) -> Path:
    """Draw the skeleton at ``frames`` (default: ``n_default`` evenly spaced) as a row of 3D panels.

    ``view`` is ``(elevation, azimuth)`` in degrees; by default the camera is low, on the body's right
    and 10° towards its front (mean facing of the plotted frames), so a right-hand reach stands out
    against the sky and the right arm is on the near side.
    Negative frame indices count from the end. Returns the written path.
    """
    n = len(motion)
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
        # heights are worth reading; horizontal ticks only crowd the picture (the floor grid is 0.25 m)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zlabel("z [m]", fontsize=7, labelpad=-6)
        ax.tick_params(labelsize=6, pad=-2)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.pane.set_alpha(0.0)
    handles = [Line2D([], [], color=c, lw=2.5, label=g) for g, c in GROUP_COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(title if title is not None else Path(motion.source).name or "motion", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.08, top=0.88, wspace=0.08)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


#: Colours of the prediction plots (as in the paper's Figure 3).
TRUTH_COLOUR, GRU_COLOUR, OURS_COLOUR, GOAL_COLOUR = "#9a9a9a", "#1f5fd6", "#1a9a3a", "#e0a000"


def plot_prediction(skeleton: Skeleton, observed: np.ndarray, prediction, truth: np.ndarray | None,
                    out: str | Path, times: Sequence[float] = (0.25, 0.5, 0.75, 1.0),
                    hand_frame: str = "right_wrist") -> Path:
    """Panels at ``times`` after the last observed frame: ground truth grey (when known), GRU blue,
    goal-conditioned green, the goal as a star, and the hand paths up to that time."""
    fps = prediction.fps
    steps = len(prediction.states)
    idx = sorted({min(steps, max(1, int(round(t * fps)))) - 1 for t in times})
    layers = [("GRU", GRU_COLOUR, prediction.gru_states)]
    if prediction.goal is not None:
        layers.append(("goal-conditioned", OURS_COLOUR, prediction.states))
    if truth is not None:
        layers.insert(0, ("ground truth", TRUTH_COLOUR, np.asarray(truth)[:steps]))
    hand = prediction.hand_frame or hand_frame
    all_pts = []
    drawn = []
    for name, colour, st in layers:
        segs = skeleton_segments(skeleton, st)
        hand_path = semantic_positions(skeleton, st, (hand,))[:, 0]
        drawn.append((name, colour, st, segs, hand_path))
        all_pts += [np.concatenate([a, b]) for _, a, b in segs]
    pts = np.concatenate(all_pts)
    if prediction.goal is not None:
        pts = np.concatenate([pts, prediction.goal[None]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    z_lo = min(0.0, float(lo[2]))
    half = 0.5 * max(float((hi[:2] - lo[:2]).max()), float(hi[2]) - z_lo) * 1.05
    cx, cy = 0.5 * (lo[:2] + hi[:2])
    view = (12.0, facing_azimuth(skeleton, np.asarray(observed)[-1:]) - 70.0)
    k = len(idx)
    fig = Figure(figsize=(3.4 * k + 0.4, 4.8), dpi=110)
    for p, i in enumerate(idx):
        ax = fig.add_subplot(1, k, p + 1, projection="3d")
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_zlim(z_lo, z_lo + 2 * half)
        ax.set_box_aspect((1, 1, 1), zoom=1.1)
        ax.view_init(elev=view[0], azim=view[1])
        xx, yy = np.meshgrid([cx - half, cx + half], [cy - half, cy + half])
        ax.plot_surface(xx, yy, np.zeros_like(xx), color="#ececec", alpha=0.5, shade=False)
        for _name, colour, _, segs, hand_path in drawn:
            for _, a, b in segs:
                ax.plot(*np.stack([a[i], b[i]], axis=1), color=colour, lw=2.0, alpha=0.9)
            ax.plot(*hand_path[: i + 1].T, color=colour, lw=1.0, ls=":")
        if prediction.goal is not None:
            ax.scatter(*prediction.goal, marker="*", s=160, color=GOAL_COLOUR, edgecolor="black", zorder=10)
        ax.set_title(f"t = +{(i + 1) / fps:.2f} s", fontsize=9)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.tick_params(labelsize=6, pad=-2)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.pane.set_alpha(0.0)
    handles = [Line2D([], [], color=c, lw=2.5, label=n) for n, c, *_ in drawn]
    if prediction.goal is not None:
        handles.append(Line2D([], [], marker="*", ls="", color=GOAL_COLOUR, markeredgecolor="black", markersize=12,
                              label="goal"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    status = "" if prediction.goal is None else (
        f"  —  {prediction.solver}: {prediction.status}, goal error {100 * prediction.goal_error:.1f} cm, "
        f"{1e3 * prediction.wall_time_s:.0f} ms")
    fig.suptitle(f"Predicted motion{status}", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.1, top=0.88, wspace=0.06)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
