"""Evaluation protocol: key-joint position errors at 125 … 1000 ms on the HDM05 test actors (or test files).

``body`` is the mean Euclidean error over the key joints (base, wrists, elbows, knees, ankles),
averaged over windows; ``wrist`` is the right wrist alone (on the reaching set: the reach's hand,
``hand_frame``). The paper's Table I reports a "sum of mean distances" over joints: that is
``body_sum`` = number of key joints x ``body``. On your own data, ``test_files`` (glob patterns
relative to the data folder, :func:`trajopt_nlp.dataset.test_clips`) replace the HDM05 test actors;
each test clip's skeleton must have the model's topology, and no test file may be one the model
was trained or validated on (the checkpoint records them).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from trajopt_nlp.canonical import shorter_rotvecs
from trajopt_nlp.checkpoint import Checkpoint
from trajopt_nlp.data import Motion, continue_states
from trajopt_nlp.dataset import TEST_ACTORS, check_disjoint, load_resampled, short_clips, source_file, test_clips
from trajopt_nlp.kinematics.frames import KEY_FRAMES
from trajopt_nlp.kinematics.pinocchio_model import world_positions
from trajopt_nlp.plausibility import PlausibilityStats
from trajopt_nlp.plausibility import summarise as summarise_plausibility

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from trajopt_nlp.reaching import ReachWindow

HORIZONS_MS = (125, 250, 375, 500, 625, 750, 875, 1000)
WRIST = "right_wrist"
PLAUSIBILITY_RULE = ("out_of_range_frac: fraction of predicted frames with any DOF (base height, joints) outside its "
                     "0.5-99.5 percentile over the model's training clips (the train actors bd, bk, dg for the "
                     "shipped model); max_speed_ratio: largest |ds/dt| of a DOF over its 99.5-percentile training "
                     "speed (largest over windows; median_max_speed_ratio: median over windows); 'truth' is the "
                     "ground truth of the same windows")

Predictor = Callable[[np.ndarray, int], np.ndarray]  # (observed [t, D], steps) -> predicted [steps, D]


def horizon_frames(fps: float) -> list[int]:
    """Frame offsets (1-based steps) of the evaluation horizons; they must fall on frames."""
    frames = [h * fps / 1000.0 for h in HORIZONS_MS]
    if any(abs(f - round(f)) > 1e-9 for f in frames):
        raise ValueError(f"fps {fps} puts the 125 ms horizons between frames (use a multiple of 8)")
    return [int(round(f)) for f in frames]


def key_joint_positions(motion_or_skeleton, states: np.ndarray, frames: tuple[str, ...] = KEY_FRAMES) -> np.ndarray:
    """World positions [N, K, 3] of the key joints (:func:`~trajopt_nlp.kinematics.world_positions`)."""
    return world_positions(getattr(motion_or_skeleton, "skeleton", motion_or_skeleton), states, frames)


def zero_velocity(observed: np.ndarray, steps: int) -> np.ndarray:
    return np.repeat(observed[-1:], steps, axis=0)


def constant_velocity(observed: np.ndarray, steps: int) -> np.ndarray:
    v = observed[-1] - observed[-2]
    return observed[-1] + np.arange(1, steps + 1)[:, None] * v


def gru_batch(ck: Checkpoint, observed: np.ndarray, steps: int) -> np.ndarray:
    """Unconditioned GRU predictions for a batch of observed windows [B, t, D] → [B, steps, D] (world), as the
    predictor makes them: each window's joint exp-maps taken to the representatives the model reads
    (``canonical.shorter_rotvecs``), the prediction's continuing the window given."""
    observed = np.asarray(observed, dtype=float)
    short, changed = shorter_rotvecs(observed, ck.layout, -1)
    pred = ck.model.predict_world(short, steps)
    if changed:
        for i in np.flatnonzero(np.any(short != observed, axis=(1, 2))):
            pred[i] = continue_states(ck.layout, observed[i, -1], pred[i])
    return pred


def test_windows(motions: list[Motion], observed: int, predicted: int, stride: int) -> list[tuple[Motion, int]]:
    """(motion, start) of every window of ``observed + predicted`` frames, every ``stride`` frames."""
    out = []
    for m in motions:
        for start in range(0, len(m) - observed - predicted + 1, stride):
            out.append((m, start))
    return out


def position_errors(skeleton, pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean errors [steps, K] of the key joints between predicted and true states."""
    return np.linalg.norm(key_joint_positions(skeleton, pred) - key_joint_positions(skeleton, truth), axis=-1)


def summarise(errors: dict[str, list[np.ndarray]], hframes: list[int]) -> dict:
    """errors[row] = list of per-window [steps, K] → the JSON tables (mean and standard error)."""
    idx = [f - 1 for f in hframes]
    wrist_k = list(KEY_FRAMES).index(WRIST)
    out: dict = {"body": {}, "body_sum": {}, "wrist": {}, "body_sem": {}, "wrist_sem": {}}
    for row, errs in errors.items():
        e = np.stack(errs)[:, idx, :]  # [W, H, K]
        body, wrist = e.mean(axis=2).T, e[:, :, wrist_k].T  # [H, W]
        out["body"][row], out["body_sem"][row] = _mean_sem(body.tolist())
        out["body_sum"][row] = [v * e.shape[2] for v in out["body"][row]]
        out["wrist"][row], out["wrist_sem"][row] = _mean_sem(wrist.tolist())
    return out


def paired_margin(errors: dict[str, list[np.ndarray]], hframes: list[int], row: str = "gru",
                  baselines: tuple[str, ...] = ("zerovel", "constvel")) -> dict:
    """Per horizon, ``row`` minus the better baseline there (lower mean), paired over the same windows.

    Negative means ``row`` is better; the standard error is of the per-window differences, which
    is much smaller than the unpaired ones in the tables (the windows' difficulty cancels).
    """
    idx = [f - 1 for f in hframes]
    wrist_k = list(KEY_FRAMES).index(WRIST)
    out: dict = {}
    for key, pick in (("body", lambda e: e.mean(axis=2)), ("wrist", lambda e: e[:, :, wrist_k])):
        own = pick(np.stack(errors[row])[:, idx, :])  # [W, H]
        base = {b: pick(np.stack(errors[b])[:, idx, :]) for b in baselines}
        best = [min(baselines, key=lambda b: base[b][:, h].mean()) for h in range(len(idx))]
        diff = np.stack([own[:, h] - base[b][:, h] for h, b in enumerate(best)], axis=1)
        mean, sem = _mean_sem(diff.T.tolist())
        out[key] = {"against": best, "mean": mean, "sem": sem}
    return out


def model_clips(ck: Checkpoint) -> list[str]:
    """The files ``ck`` was trained or validated on: resolved paths, or, in checkpoints older than those
    (the shipped model's), the bare file names, which :func:`~trajopt_nlp.dataset.check_disjoint` matches
    by name."""
    paths = list(ck.info.get("train_files", [])) + list(ck.info.get("val_files", []))
    return paths or list(ck.info.get("train_clips", [])) + list(ck.info.get("val_clips", []))


def evaluate_all(ck: Checkpoint, data_root: str | Path, observed_s: float = 1.0, predicted_s: float = 1.0,
                 stride_s: float = 0.5, actors: tuple[str, ...] = TEST_ACTORS,
                 test_files: list[str] | None = None) -> dict:
    """Zero-velocity, constant-velocity and GRU errors on all clips of the test actors (or ``test_files``)."""
    fps = ck.fps
    hframes = horizon_frames(fps)
    n_obs, n_pred, stride = int(round(observed_s * fps)), int(round(predicted_s * fps)), int(round(stride_s * fps))
    if hframes[-1] > n_pred:
        raise ValueError("prediction shorter than the last horizon")
    clips = test_clips(data_root, test_files, actors=actors)
    check_disjoint(clips, model_clips(ck), "training or validation")
    motions = load_resampled(clips, fps, frame_map=ck.skeleton.frame_map)
    for m in motions:
        ck.check_skeleton(m.skeleton, m.source)
    wins = test_windows(motions, n_obs, n_pred, stride)
    short = [m for m in motions if len(m) < n_obs + n_pred]
    if not wins:
        raise ValueError("no evaluation window fits in the test clips: " + short_clips(motions, n_obs + n_pred))
    if short:
        log.warning("left out of the evaluation: %s", short_clips(motions, n_obs + n_pred))
    obs = np.stack([m.states[s:s + n_obs] for m, s in wins])
    truth = np.stack([m.states[s + n_obs:s + n_obs + n_pred] for m, s in wins])
    gru = gru_batch(ck, obs, n_pred)
    rows: dict[str, list[np.ndarray]] = {"zerovel": [], "constvel": [], "gru": []}
    for i, (m, _) in enumerate(wins):
        rows["zerovel"].append(position_errors(m.skeleton, zero_velocity(obs[i], n_pred), truth[i]))
        rows["constvel"].append(position_errors(m.skeleton, constant_velocity(obs[i], n_pred), truth[i]))
        rows["gru"].append(position_errors(m.skeleton, gru[i], truth[i]))
    res = {"horizons_ms": list(HORIZONS_MS), "n_windows": len(wins), "units": "m", "set": "all",
           "actors": [] if test_files else list(actors), "fps": fps, "observed_s": observed_s,
           "predicted_s": predicted_s, "stride_s": stride_s, "key_joints": list(KEY_FRAMES)}
    if test_files:
        res["data"], res["test_files"] = str(data_root), list(test_files)
        res["clips"] = [str(Path(c.path).relative_to(data_root)) for c in clips]
        res["clips_too_short"] = [str(Path(source_file(m)).relative_to(data_root)) for m in short]
    res.update(summarise(rows, hframes))
    res["gru_minus_best_baseline"] = paired_margin(rows, hframes)
    return res


def markdown_table(res: dict, title: str) -> str:
    """The JSON results as markdown tables (body mean, paper-style body sum, right wrist)."""
    hs = res["horizons_ms"]
    lines = [f"# {title}", "", f"{res['n_windows']} windows; errors in metres at each horizon (ms); "
             "± is the standard error over windows.", ""]
    for key, label in (("body", "Body: mean over the key joints"),
                       ("body_sum", f"Body, paper-style sum over the {len(res['key_joints'])} key joints"),
                       ("wrist", "Right wrist")):
        lines += [f"## {label}", "", "| method | " + " | ".join(str(h) for h in hs) + " |",
                  "| --- |" + " --- |" * len(hs)]
        sem = res.get(key + "_sem", {})
        for row, vals in res[key].items():
            cells = [_cell(v, sem[row][i] if row in sem else None, row in sem) for i, v in enumerate(vals)]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["Key joints: " + ", ".join(res["key_joints"]) + ". `body` is their mean distance, averaged over "
              "windows; the paper's Table I sums the per-joint mean distances, which is `body_sum` "
              f"= {len(res['key_joints'])} x `body`.", ""]
    margin = res.get("gru_minus_best_baseline")
    if margin:
        lines += ["## GRU minus the better baseline, paired over windows (mm; negative: the GRU is better)", "",
                  "| | " + " | ".join(str(h) for h in hs) + " |", "| --- |" + " --- |" * len(hs)]
        for key in ("body", "wrist"):
            m = margin[key]
            cells = [f"{1e3 * v:+.1f}" + (f" ± {1e3 * e:.1f}" if e is not None else " (n = 1)") + f" ({b})"
                     for v, e, b in zip(m["mean"], m["sem"], m["against"], strict=True)]
            lines.append(f"| {key} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_results(res: dict, json_path: str | Path | None, md_path: str | Path | None, title: str) -> None:
    """The results as JSON and markdown (either may be ``None``), each path printed once written."""
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(res, indent=1))
        print(f"wrote {json_path}")
    if md_path:
        Path(md_path).parent.mkdir(parents=True, exist_ok=True)
        md = markdown_reaching(res, title) if res.get("set") == "reaching" else markdown_table(res, title)
        Path(md_path).write_text(md)
        print(f"wrote {md_path}")


# ----------------------------------------------------------------------------- reaching set

#: A reaching row: window → predicted states [t_pred, D] (world) or right-wrist positions [t_pred, 3].
ReachRow = Callable[["ReachWindow"], np.ndarray]


def reaching_rows(ck: Checkpoint | None = None) -> dict[str, ReachRow]:
    """The standard reaching rows: zerovel, constvel, the GRU (with ``ck``), interp and minjerk."""
    from trajopt_nlp.reaching import interp_wrist, minjerk_wrist

    rows: dict[str, ReachRow] = {
        "zerovel": lambda w: zero_velocity(w.observed, w.n_pred),
        "constvel": lambda w: constant_velocity(w.observed, w.n_pred),
    }
    if ck is not None:
        rows["gru"] = lambda w: gru_batch(ck, w.observed[None], w.n_pred)[0]
    rows["interp"] = interp_wrist
    rows["minjerk"] = minjerk_wrist
    return rows


def _mean_sem(values: list[list[float]]) -> tuple[list[float | None], list[float | None]]:
    """Per horizon: mean and standard error of a ragged list (None where no window counts; the standard
    error is None, not 0, with one window: it is undefined, and a 0 would read as certainty)."""
    mean, sem = [], []
    for v in values:
        a = np.asarray(v, dtype=float)
        mean.append(float(a.mean()) if len(a) else None)
        sem.append(float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else None)
    return mean, sem


def evaluate_reaching(windows: list, rows: dict[str, ReachRow | list[np.ndarray]],
                      fps: float | None = None, stats: PlausibilityStats | None = None,
                      protocol: str | None = None) -> dict:
    """Body and right-wrist errors per horizon on the reaching windows (:mod:`trajopt_nlp.reaching`).

    ``rows[name]`` is a callable ``window -> array`` or a list of arrays (one per window, same order).
    An array [t_pred, D] is a state prediction (body and wrist tables); an array [t_pred, 3] is a
    wrist-only prediction (interp, minjerk: wrist table only); "wrist" is each window's ``hand_frame``
    (the right wrist unless the reaches are left-hand ones). Horizons count from the last observed
    frame; a window counts at a horizon only if its prediction covers it (``n_per_horizon``).
    Same JSON shape as :func:`evaluate_all`, plus ``n_per_horizon``, ``wrist_only_rows`` and ``windows``;
    with ``stats`` also ``plausibility: {row: {"out_of_range_frac", "max_speed_ratio", ...}}`` for every
    state row and the ground truth (:mod:`trajopt_nlp.plausibility`). ``protocol``: the text of how the
    windows were chosen (default: the HDM05 rule's, :data:`trajopt_nlp.reaching.PROTOCOL`).
    """
    from trajopt_nlp.reaching import PROTOCOL, wrist_positions

    if not windows:
        raise ValueError("no reaching windows to evaluate")
    fps = float(windows[0].fps if fps is None else fps)
    if any(abs(w.fps - fps) > 1e-9 for w in windows):
        raise ValueError("all reaching windows must have the same fps")
    hframes = horizon_frames(fps)
    n_per_h = [sum(w.n_pred >= f for w in windows) for f in hframes]
    hands = sorted({w.hand_frame for w in windows})
    body: dict[str, list[list[float]]] = {}
    wrist: dict[str, list[list[float]]] = {}
    wrist_only: list[str] = []
    plaus: dict[str, list] = {"truth": [(w.observed[-1], w.truth, fps) for w in windows]}
    for name, row in rows.items():
        if not callable(row) and len(row) != len(windows):
            raise ValueError(f"row {name!r}: {len(row)} predictions for {len(windows)} windows")
        kind = None
        b_h: list[list[float]] = [[] for _ in hframes]
        w_h: list[list[float]] = [[] for _ in hframes]
        for i, w in enumerate(windows):
            pred = np.asarray(row(w) if callable(row) else row[i], dtype=float)
            d = w.truth.shape[1]
            this = "wrist" if pred.ndim == 2 and pred.shape[1] == 3 and d != 3 else "state"
            if pred.shape != ((w.n_pred, 3) if this == "wrist" else (w.n_pred, d)):
                raise ValueError(f"row {name!r}, window {w.name}: prediction of shape {pred.shape}, expected "
                                 f"[{w.n_pred}, {d}] (states) or [{w.n_pred}, 3] ({w.hand_frame})")
            if kind is not None and this != kind:
                raise ValueError(f"row {name!r} mixes state and wrist-only predictions")
            kind = this
            if this == "state":
                plaus.setdefault(name, []).append((w.observed[-1], pred, fps))
                e = position_errors(w.skeleton, pred, w.truth)  # [t_pred, K]
                eb, ew = e.mean(axis=1), e[:, list(KEY_FRAMES).index(w.hand_frame)]
            else:
                eb, ew = None, np.linalg.norm(pred - wrist_positions(w.skeleton, w.truth, w.hand_frame), axis=1)
            for j, f in enumerate(hframes):
                if w.n_pred >= f:
                    w_h[j].append(float(ew[f - 1]))
                    if eb is not None:
                        b_h[j].append(float(eb[f - 1]))
        wrist[name] = w_h
        if kind == "state":
            body[name] = b_h
        else:
            wrist_only.append(name)
    res: dict = {"horizons_ms": list(HORIZONS_MS), "n_windows": len(windows), "units": "m", "set": "reaching",
                 "fps": fps, "n_per_horizon": n_per_h, "key_joints": list(KEY_FRAMES),
                 "wrist_only_rows": wrist_only, "protocol": PROTOCOL if protocol is None else protocol,
                 "hand_frame": ", ".join(hands),
                 "body": {}, "body_sum": {}, "wrist": {}, "body_sem": {}, "wrist_sem": {}}
    for name, vals in body.items():
        m, s = _mean_sem(vals)
        res["body"][name], res["body_sem"][name] = m, s
        res["body_sum"][name] = [None if v is None else v * len(KEY_FRAMES) for v in m]
    for name, vals in wrist.items():
        res["wrist"][name], res["wrist_sem"][name] = _mean_sem(vals)
    if stats is not None:
        res["plausibility"] = {name: summarise_plausibility(stats, items) for name, items in plaus.items()}
        res["plausibility_rule"] = PLAUSIBILITY_RULE
    res["windows"] = [w.summary() for w in windows]
    return res


def _cell(v: float | None, s: float | None, has_sem: bool = True) -> str:
    """A mean, ± its standard error; "(n = 1)" where that is undefined (one window), "–" with no window."""
    if v is None:
        return "–"
    if not has_sem:
        return f"{v:.3f}"
    return f"{v:.3f}" + (f" ± {s:.3f}" if s is not None else " (n = 1)")


def markdown_reaching(res: dict, title: str) -> str:
    """The reaching results as markdown tables, with the protocol and n per horizon in the caption."""
    hs = res["horizons_ms"]
    nk = len(res["key_joints"])
    head = ["| method | " + " | ".join(str(h) for h in hs) + " |", "| --- |" + " --- |" * len(hs)]
    n_row = "| n windows | " + " | ".join(str(n) for n in res["n_per_horizon"]) + " |"
    lines = [f"# {title}", "", res.get("protocol", ""), "",
             f"{res['n_windows']} windows; errors in metres at each horizon (ms) after the last observed frame; "
             "± is the standard error over the windows that count at that horizon (n windows row). "
             "Goal-informed wrist-only baselines (" + (", ".join(res.get("wrist_only_rows", [])) or "none")
             + ") appear in the wrist table only: interp = straight line at constant speed from the last observed "
             "wrist to the goal; minjerk = the same line with the minimum-jerk profile 10τ³−15τ⁴+6τ⁵.", ""]
    for key, label in (("body", "Body: mean over the key joints"),
                       ("body_sum", f"Body, paper-style sum over the {nk} key joints"),
                       ("wrist", res.get("hand_frame", WRIST).replace("_", " ").capitalize())):
        lines += [f"## {label}", ""] + head + [n_row]
        sem = res.get(key + "_sem", {})
        for row, vals in res[key].items():
            s = sem.get(row, [None] * len(vals))
            lines.append(f"| {row} | " + " | ".join(_cell(v, s[i], row in sem) for i, v in enumerate(vals)) + " |")
        lines.append("")
    lines += ["Key joints: " + ", ".join(res["key_joints"]) + f". `body_sum` = {nk} x `body`.", ""]
    if "plausibility" in res:
        lines += ["## Plausibility", "", res.get("plausibility_rule", ""), "",
                  "| row | out_of_range_frac | max_speed_ratio | median_max_speed_ratio |", "| --- | --- | --- | --- |"]
        for row, v in res["plausibility"].items():
            lines.append(f"| {row} | {v['out_of_range_frac']:.3f} | {v['max_speed_ratio']:.2f} | "
                         f"{v['median_max_speed_ratio']:.2f} |")
        lines.append("")
    if "goal_inference" in res:
        from trajopt_nlp.goal_inference import markdown_goal_inference

        lines.append(markdown_goal_inference(res["goal_inference"], "Goal inference").replace("# Goal", "## Goal", 1))
    return "\n".join(lines)
