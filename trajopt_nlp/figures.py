"""Paper figures: the equivalent of Figure 3 (reaching examples, ground truth vs GRU vs ours).

Rows are example windows, columns times after the last observed frame. Every panel of a row has
the same 3D view (Z up, equal aspect, camera on the body's right and slightly in front, as in
:func:`trajopt_nlp.plotting.plot_skeleton_frames`) and the same limits, so the motion across a row is
the motion of the person, not of the camera. Bones come from :func:`trajopt_nlp.plotting.skeleton_segments`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from trajopt_nlp.data import Skeleton
from trajopt_nlp.plotting import facing_azimuth, skeleton_segments

#: (colour, line width, z-order) per drawn trajectory.
STYLES = {
    "ground truth": ("#9a9a9a", 3.4, 1),
    "GRU": ("#1f77b4", 1.7, 3),
    "ours": ("#2ca02c", 1.9, 4),
}
GOAL_STYLE = {"marker": "*", "s": 260, "color": "#d62728", "edgecolors": "black", "linewidths": 0.6}

#: (skeleton, truth_states [T, D], gru_states [T, D] | None, ours_states [T, D] | None, goal (3,), fps)
Example = tuple[Skeleton, np.ndarray, "np.ndarray | None", "np.ndarray | None", np.ndarray, float]


def example_from_window(window, gru_states: np.ndarray | None, ours_states: np.ndarray | None) -> Example:
    """An :data:`Example` from a :class:`trajopt_nlp.reaching.ReachWindow` and its predictions."""
    return (window.skeleton, window.truth, gru_states, ours_states, window.goal, window.fps)


def _segment_points(segs) -> np.ndarray:
    return np.concatenate([np.stack([a, b], axis=1) for _, a, b in segs], axis=1)  # [F, 2S, 3]


def plot_reaching_examples(examples: Sequence[Example], out_png: str | Path,
                           times: Sequence[float] = (0.2, 0.4, 0.6, 0.8, 1.0), *,
                           labels: Sequence[str] | None = None, title: str | None = None,
                           view: tuple[float, float] | None = None) -> Path:
    """Figure 3: one row per example, one column per time (s) after the last observed frame.

    Each panel draws the ground truth (grey), the GRU (blue) and ours (green) at the frame nearest
    to that time (the panel title gives the frame's exact time) and the goal (red star). States are
    the predicted part only, step 1 = one frame after the last observed frame. A time beyond an
    example's prediction leaves its panel empty. ``view`` = (elevation, azimuth) in degrees for all
    rows; by default each row looks from the body's right, 10° to the front, 10° above.
    """
    if not examples:
        raise ValueError("no examples to plot")
    if not times:
        raise ValueError("no times to plot")
    labels = list(labels) if labels is not None else [None] * len(examples)
    if len(labels) != len(examples):
        raise ValueError(f"{len(labels)} labels for {len(examples)} examples")
    n_rows, n_cols = len(examples), len(times)
    fig = Figure(figsize=(2.7 * n_cols + 0.6, 3.0 * n_rows + 0.7), dpi=110)
    for r, (sk, truth, gru, ours, goal, fps) in enumerate(examples):
        truth = np.asarray(truth, dtype=float)
        goal = np.asarray(goal, dtype=float).reshape(3)
        preds = {"ground truth": truth, "GRU": gru, "ours": ours}
        for name, s in preds.items():
            if s is not None and np.shape(s) != truth.shape:
                raise ValueError(f"example {r}: {name} states {np.shape(s)} differ from the truth's {truth.shape}")
        steps = [int(round(t * fps)) for t in times]
        valid = [k for k in steps if 1 <= k <= len(truth)]
        if not valid:
            raise ValueError(f"example {r}: none of the times {list(times)} falls in its {len(truth)}-frame prediction")
        idx = np.array(valid) - 1
        segs = {name: skeleton_segments(sk, np.asarray(s, dtype=float)[idx])
                for name, s in preds.items() if s is not None}
        # one box per row, from the truth and the goal (predictions far off are clipped to it)
        pts = np.concatenate([_segment_points(segs["ground truth"]).reshape(-1, 3), goal[None]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        z_lo = min(0.0, float(lo[2]))
        half = 0.5 * max(float((hi[:2] - lo[:2]).max()), float(hi[2]) - z_lo) * 1.08 + 0.05
        cx, cy = 0.5 * (lo[:2] + hi[:2])
        v = view if view is not None else (10.0, facing_azimuth(sk, truth[idx]) - 80.0)
        for c, k in enumerate(steps):
            ax = fig.add_subplot(n_rows, n_cols, r * n_cols + c + 1, projection="3d")
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
            ax.set_zlim(z_lo, z_lo + 2 * half)
            ax.set_box_aspect((1, 1, 1), zoom=1.15)
            ax.view_init(elev=v[0], azim=v[1])
            for x in np.arange(np.ceil((cx - half) * 4) / 4, cx + half, 0.25):
                ax.plot([x, x], [cy - half, cy + half], [0, 0], color="#d0d0d0", lw=0.5, zorder=0)
            for y in np.arange(np.ceil((cy - half) * 4) / 4, cy + half, 0.25):
                ax.plot([cx - half, cx + half], [y, y], [0, 0], color="#d0d0d0", lw=0.5, zorder=0)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_zticks([])
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
                axis.pane.set_alpha(0.0)
                axis.line.set_alpha(0.0)
            ax.grid(False)
            ax.set_title(f"t = {k / fps:.2f} s" + ("" if 1 <= k <= len(truth) else " (beyond the prediction)"),
                         fontsize=9, pad=-2)
            if c == 0 and labels[r]:
                ax.text2D(-0.02, 0.5, labels[r], transform=ax.transAxes, rotation=90, va="center", ha="right",
                          fontsize=8)
            if not 1 <= k <= len(truth):
                continue
            p = valid.index(k)
            for name, ss in segs.items():
                colour, lw, zo = STYLES[name]
                alpha = 0.75 if name == "ground truth" else 0.95
                for _, a, b in ss:
                    ax.plot(*np.stack([a[p], b[p]], axis=1), color=colour, lw=lw, alpha=alpha, zorder=zo,
                            solid_capstyle="round", axlim_clip=True)
            ax.scatter(*goal, zorder=6, depthshade=False, **GOAL_STYLE)
    handles = [Line2D([], [], color=c, lw=max(lw, 2.0), label=n) for n, (c, lw, _) in STYLES.items()]
    handles.append(Line2D([], [], ls="", marker="*", markersize=13, color=GOAL_STYLE["color"],
                          markeredgecolor="black", label="goal (true wrist at the end)"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.03, right=0.995, bottom=0.6 / (3.0 * n_rows + 0.7),
                        top=1.0 - (0.8 if title else 0.15) / (3.0 * n_rows + 0.7), wspace=0.0, hspace=0.06)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
